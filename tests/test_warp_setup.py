"""Warp starts without its CUDA-driver warning on a machine without a GPU, and
without hiding anything else written to stderr (hopper.warp_setup)."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

from hopper.warp_setup import has_nvidia_device


def test_stderr_filter_drops_only_the_driver_warning(capfd):
    from hopper.warp_setup import CUDA_DRIVER_WARNING, _stderr_without

    with _stderr_without(CUDA_DRIVER_WARNING):
        os.write(2, b"Warp CUDA warning: Could not find or load the NVIDIA CUDA driver. GPU execution will not be "
                    b"available.\n")  # fmt: skip
        os.write(2, b"a real error from C\n")
        print("and one from Python", file=sys.stderr)
    err = capfd.readouterr().err
    assert CUDA_DRIVER_WARNING not in err
    assert "a real error from C" in err and "and one from Python" in err


@pytest.mark.skipif(has_nvidia_device(), reason="a machine with a GPU shows the warning when its driver is missing")
def test_no_driver_warning_without_a_gpu():
    code = "from hopper.warp_setup import init_warp\ninit_warp()\nimport warp as wp\nprint(wp.get_device('cpu').alias)"
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip() == "cpu"
    assert "CUDA driver" not in result.stderr and "Warp" not in result.stderr, result.stderr
