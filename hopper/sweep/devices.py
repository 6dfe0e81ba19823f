"""Several devices, one worker each: `--devices cuda:0,cuda:1`, and a worker's own device.

A run on several devices (:func:`parse_devices`) starts one worker per listed
device, each told its device through the :data:`DEVICE_ENV` environment variable
(the processes executor sets it in each worker process, a Dask LocalCluster in
each worker's environment); its tasks name the device ``'auto'``, which a worker
resolves to that variable, else to its GPU if it has one, else the CPU
(:func:`worker_device`).  A Dask worker started
by hand owns a GPU the same way: ``HOPPER_DEVICE=cuda:0 dask worker ...``.
Trials do not depend on where they run (the seeds are the plan's), and each
worker's shards record the device it ran on.
"""

from __future__ import annotations

import os
import re
from collections.abc import Sequence

from hopper.sweep.spec import SweepError

DEVICE_ENV = "HOPPER_DEVICE"
"""The environment variable naming a worker's own device ('cpu', 'cuda', 'cuda:k')."""


def parse_devices(text: str) -> list[str]:
    """The devices of `--devices`: a comma-separated list of cpu, cuda:k, and
    cuda (every visible CUDA device), each checked on this machine."""
    from hopper.engine import resolve_device

    names = [name.strip() for name in text.split(",")]
    if not any(names):
        raise SweepError("--devices needs a comma-separated list of devices, e.g. cuda:0,cuda:1")
    devices: list[str] = []
    for name in names:
        if name == "cuda":
            devices.extend(_every_cuda_device())
            continue
        if name != "cpu" and not re.fullmatch(r"cuda:\d+", name):
            raise SweepError(f"--devices: unknown device {name!r}; list cpu, cuda (every CUDA device) or cuda:k")
        resolve_device(name)  # a one-line ConfigError where this machine lacks it
        devices.append(name)
    return devices


def _every_cuda_device() -> list[str]:
    import warp as wp

    wp.init()
    count = wp.get_cuda_device_count()
    if count == 0:
        raise SweepError("--devices cuda: this machine has no CUDA device")
    return [f"cuda:{k}" for k in range(count)]


def check_devices_options(devices: Sequence[str], device: str | None, workers: int, executor: str,
                          scheduler: str | None) -> None:  # fmt: skip
    """Refuse what does not go with several devices (one worker per device)."""
    if device is not None:
        raise SweepError("give --device or --devices, not both")
    if workers:
        raise SweepError(f"--devices starts one worker per device ({len(devices)}); leave out --workers")
    if scheduler is not None:
        raise SweepError(
            "--devices names this machine's devices; a scheduler's workers own theirs: start each with "
            f"{DEVICE_ENV}=cuda:k and sweep with --device auto"
        )
    if executor == "inline" and len(devices) > 1:
        raise SweepError("--executor inline runs on one device; several --devices need processes or dask")


def worker_device() -> str:
    """This worker's own device: :data:`DEVICE_ENV`, else its GPU if it has one, else cpu."""
    name = os.environ.get(DEVICE_ENV, "").strip()
    if name:
        return name
    import warp as wp

    wp.init()
    return "cuda" if wp.is_cuda_available() else "cpu"


def set_worker_device(device: str) -> None:
    """Make `device` this process's own device (a worker process's initializer)."""
    os.environ[DEVICE_ENV] = device
