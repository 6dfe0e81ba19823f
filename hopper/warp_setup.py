"""Starting Warp without its CUDA-driver warning on a machine without an NVIDIA GPU.

Warp's native library prints "Warp CUDA warning: Could not find or load the
NVIDIA CUDA driver. GPU execution will not be available." on stderr from C
(``init_cuda_driver`` in ``warp/native/cuda_util.cpp``), whenever ``wp.init()``
runs where ``libcuda.so`` cannot be loaded; Warp 1.19 has no setting that skips
the CUDA probe.  On a CPU-only machine that line is noise before every command,
so :func:`init_warp` runs ``wp.init()`` with file descriptor 2 sent to a
temporary file and passes on everything written there except that one line.
Where the machine has an NVIDIA device (Linux: ``/dev/nvidia0``, ...) nothing is
filtered: there a driver that cannot be loaded is worth the warning.

Every process that runs kernels calls :func:`init_warp` before anything else
touches Warp (the CLI commands that simulate, and the worker entry points);
``wp.init()`` does nothing once Warp is initialised, so the first call decides.
"""

from __future__ import annotations

import contextlib
import glob
import os
import sys
import tempfile
from collections.abc import Iterator

CUDA_DRIVER_WARNING = "Could not find or load the NVIDIA CUDA driver"
"""The part of Warp's warning line that :func:`init_warp` drops."""


def has_nvidia_device() -> bool:
    """Whether the operating system shows an NVIDIA GPU (Linux: a /dev/nvidiaN
    device node; elsewhere assumed, so that nothing is filtered)."""
    if sys.platform.startswith("linux"):
        return bool(glob.glob("/dev/nvidia[0-9]*"))
    return sys.platform != "darwin"


def init_warp() -> None:
    """``wp.init()`` with hopper's Warp log level (:mod:`hopper.engine`: no banner),
    without the CUDA-driver warning on a machine without an NVIDIA GPU."""
    import warp as wp

    import hopper.engine  # noqa: F401  (sets Warp's log level before wp.init)

    if _initialised(wp) or has_nvidia_device():
        wp.init()
        return
    with _stderr_without(CUDA_DRIVER_WARNING):
        wp.init()


def _initialised(wp) -> bool:
    context = getattr(getattr(wp, "_src", None), "context", None)
    return getattr(context, "runtime", None) is not None


@contextlib.contextmanager
def _stderr_without(text: str) -> Iterator[None]:
    """Run the body with file descriptor 2 (C and Python stderr) captured; then
    write what it wrote back to stderr, less the lines containing `text`."""
    sys.stderr.flush()
    saved = os.dup(2)
    with tempfile.TemporaryFile() as captured:
        os.dup2(captured.fileno(), 2)
        try:
            yield
        finally:
            with contextlib.suppress(Exception):
                sys.stderr.flush()
            os.dup2(saved, 2)
            os.close(saved)
            captured.seek(0)
            kept = [line for line in captured.read().decode(errors="replace").splitlines(keepends=True) if text not in line]
            if kept:
                sys.stderr.write("".join(kept))
                sys.stderr.flush()
