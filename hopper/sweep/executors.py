"""Where tasks run: in this process, in worker processes, or on a Dask cluster.

``inline`` runs tasks in this process, one after another; ``processes`` in one
spawned worker process per core (Warp's CPU kernels are single-threaded); ``dask``
on a Dask cluster: the one at ``scheduler`` or a LocalCluster of ``workers``
single-threaded processes.  Given several devices (`--devices`,
:mod:`hopper.sweep.devices`), the processes executor and the LocalCluster start
one worker per device, each told its own.  :func:`execute` yields each task's report as it ends.
Tasks are taken from their iterable as workers need them (inline: one at a time;
processes: at most two per worker ahead), so a run whose tasks are made on demand
(`hopper sim` takes its seeds as its trials start) holds only those; Dask is
given every task at once.
"""

from __future__ import annotations

import contextlib
import itertools
import multiprocessing
from collections.abc import Iterable, Iterator, Sequence
from typing import Any

from hopper.sweep.spec import SweepError
from hopper.sweep.worker import Task, TaskReport, run_task

EXECUTORS = ("auto", "inline", "processes", "dask")


def resolve_executor(executor: str, device: str, workers: int, scheduler: str | None) -> str:
    if executor not in EXECUTORS:
        raise SweepError(f"unknown executor {executor!r}; choose one of: {', '.join(EXECUTORS)}")
    if scheduler is not None and executor not in ("auto", "dask"):
        raise SweepError(f"--scheduler needs the dask executor, not {executor!r}")
    if executor != "auto":
        return executor
    if scheduler is not None:
        return "dask"
    if workers <= 1 or device.startswith("cuda"):
        return "inline"
    return "processes"


def import_dask():
    try:
        import distributed
    except ImportError:
        raise SweepError("the dask executor needs Dask: pip install 'hopper[dask]'") from None
    return distributed


@contextlib.contextmanager
def dask_client(workers: int, scheduler: str | None, timeout: float, devices: Sequence[str] = ()) -> Iterator[Any]:
    """A Dask client: of the scheduler at `scheduler`, or of a LocalCluster of
    `workers` single-threaded worker processes (given `devices`: one per device,
    each with its device in its environment), closed on exit."""
    distributed = import_dask()
    import logging

    with contextlib.ExitStack() as stack:
        if scheduler is None and devices:
            cluster = stack.enter_context(_device_cluster(distributed, devices))
            client = stack.enter_context(distributed.Client(cluster))
        elif scheduler is None:
            cluster = stack.enter_context(distributed.LocalCluster(
                n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=":0",
                silence_logs=logging.WARNING,
            ))  # fmt: skip
            client = stack.enter_context(distributed.Client(cluster))
        else:
            try:
                client = distributed.Client(scheduler, timeout=f"{timeout}s")
            except (OSError, TimeoutError, ValueError) as exc:
                raise SweepError(f"cannot reach the Dask scheduler at {scheduler}: {' '.join(str(exc).split())}") from None
            stack.enter_context(client)
        yield client


def _device_cluster(distributed, devices: Sequence[str]):
    """A LocalCluster of one single-threaded worker per device, the worker's
    device in its environment (:data:`hopper.sweep.devices.DEVICE_ENV`)."""
    import logging

    from hopper.sweep.devices import DEVICE_ENV

    scheduler = {"cls": distributed.Scheduler, "options": {"host": "127.0.0.1", "dashboard_address": ":0"}}
    spec = {
        f"hopper-{k}-{device}": {
            "cls": distributed.Nanny,
            "options": {"nthreads": 1, "env": {DEVICE_ENV: device}, "silence_logs": logging.WARNING},
        }
        for k, device in enumerate(devices)
    }
    return distributed.SpecCluster(workers=spec, scheduler=scheduler, silence_logs=logging.WARNING)


def execute(tasks: Iterable[Task], executor: str, workers: int, client: Any = None, on_progress=None,
            devices: Sequence[str] = ()) -> Iterator[TaskReport]:  # fmt: skip
    """Run tasks, yielding each report as its task ends (any order); in-trial
    progress goes to `on_progress` (inline and processes executors).  Given
    `devices`, the processes executor runs one worker per device."""
    if executor == "inline":
        return _inline(tasks, on_progress)
    if executor == "processes":
        return _processes(tasks, workers, on_progress, devices)
    return _dask(tasks, client)


def _inline(tasks: Iterable[Task], on_progress) -> Iterator[TaskReport]:
    from hopper.progress import set_worker_sink, worker_sink

    before = worker_sink()
    set_worker_sink(on_progress)
    try:
        for task in tasks:
            yield run_task(task)
    finally:
        set_worker_sink(before)


def _init_worker(relay_init, relay_args, devices) -> None:
    """A pool worker's start: take the next device of the queue (if any) as its own,
    then the progress relay's."""
    if devices is not None:
        from hopper.sweep.devices import set_worker_device

        set_worker_device(devices.get(timeout=60))
    if relay_init is not None:
        relay_init(*relay_args)


def _processes(tasks: Iterable[Task], workers: int, on_progress, devices: Sequence[str] = ()) -> Iterator[TaskReport]:
    import concurrent.futures as futures

    from hopper.progress import ProgressRelay

    ctx = multiprocessing.get_context("spawn")
    relay = ProgressRelay(ctx, on_progress)
    queue = None
    if devices:  # one worker per device, each taking one at its start
        workers, queue = len(devices), ctx.Queue()
        for device in devices:
            queue.put(device)
    pool = futures.ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=_init_worker,
                                       initargs=(relay.initializer, relay.initargs, queue))  # fmt: skip
    todo = iter(tasks)
    try:
        waiting = {pool.submit(run_task, t) for t in itertools.islice(todo, 2 * workers)}
        while waiting:
            done, waiting = futures.wait(waiting, timeout=0.25, return_when=futures.FIRST_COMPLETED)
            relay.drain()
            for fut in done:
                yield fut.result()
            waiting |= {pool.submit(run_task, t) for t in itertools.islice(todo, 2 * workers - len(waiting))}
    finally:
        pool.shutdown(wait=True, cancel_futures=True)


def _dask(tasks: Iterable[Task], client: Any) -> Iterator[TaskReport]:
    distributed = import_dask()
    pending: list = []
    try:
        pending = client.map(run_task, list(tasks), pure=False)
        for fut in distributed.as_completed(pending):
            yield fut.result()
    finally:
        with contextlib.suppress(Exception):
            client.cancel(pending)
