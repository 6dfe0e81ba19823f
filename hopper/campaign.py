"""Orchestration: trials -> batches -> devices/workers -> archive.

`hopper sim` is a thin shell over :func:`run_campaign`; `hopper sweep` (grids,
shards, resume, Dask) over :func:`hopper.sweep.run_sweep`, which shares
:func:`provenance` with it.

Seeds: in `hopper sim`, trial k of a condition gets seed = campaign seed + k.
Appending to an existing archive continues after the seeds it already holds for
that condition (and those other runs on the archive are running:
:mod:`hopper.claims`), so a trial (w/d, g, seed) is never run twice.  A sweep derives
each condition's seeds from the campaign seed and the condition instead (see
:data:`hopper.sweep.SEED_DERIVATION`, recorded in the archive's provenance), so
that the trials of different conditions are independent.
"""

from __future__ import annotations

import concurrent.futures as futures
import datetime as _dt
import itertools
import multiprocessing
import os
import platform
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Collection, Iterable, Iterator, Sequence

import numpy as np

import hopper
from hopper.config import SimConfig
from hopper.engine import Simulation, TrialSpec
from hopper.outcomes import UNSTABLE, TrialResult


@dataclass
class CampaignSummary:
    """What a run produced: archived trials, failures, cost."""

    results: list[TrialResult] = field(default_factory=list)
    failures: list[TrialResult] = field(default_factory=list)
    wall_time: float = 0.0
    particle_steps: int = 0
    """Sum over trials of steps x N (each trial's own steps)."""


def git_commit() -> str:
    """The package's git commit (with '+dirty' if the tree has changes), or 'unknown';
    HOPPER_GIT_COMMIT names it for an install without its git tree (a wheel
    carried to a GPU machine)."""
    if os.environ.get("HOPPER_GIT_COMMIT"):
        return os.environ["HOPPER_GIT_COMMIT"]
    here = Path(__file__).resolve().parent
    try:
        commit = subprocess.run(["git", "rev-parse", "HEAD"], cwd=here, capture_output=True, text=True, timeout=5)
        if commit.returncode != 0:
            return "unknown"
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=here, capture_output=True, text=True, timeout=5)
        return commit.stdout.strip() + ("+dirty" if dirty.stdout.strip() else "")
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def provenance(device: str, precision: str, command_line: str | None = None) -> dict:
    """Where and how trials were made (docs/design.md#archive)."""
    import warp as wp

    from hopper.warp_setup import init_warp

    init_warp()

    from hopper.engine import resolve_device

    dev = resolve_device(device)
    return {
        "package_version": hopper.__version__,
        "git_commit": git_commit(),
        "warp_version": wp.__version__,
        "numpy_version": np.__version__,
        "python_version": platform.python_version(),
        "device": dev.alias,
        "device_name": dev.name,
        "precision": precision,
        "host": platform.node(),
        "created": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        "command_line": command_line or " ".join(sys.argv),
    }


def _run_batch(config_json: str, specs: Sequence[TrialSpec], device: str, save_every: int | None = None) -> list[TrialResult]:
    """Worker entry point (a separate process on the CPU); reports in-trial
    progress to :func:`hopper.progress.worker_sink` when the pool set one."""
    from hopper.progress import worker_sink
    from hopper.warp_setup import init_warp

    init_warp()
    config = SimConfig.from_json(config_json)
    return Simulation(config, specs, device, save_every=save_every).run(progress=_meter(config, specs, worker_sink()))


def _meter(config: SimConfig, specs: Sequence[TrialSpec], sink):
    """Simulation.run's `progress` for a batch: particles out per trial to `sink` (None: no callback)."""
    if sink is None:
        return None
    from hopper.progress import TrialMeter

    return TrialMeter([(s.w_over_d, s.g, s.seed) for s in specs], config.scene.n_particles, sink)


FLUSH_SECONDS = 20.0
"""An in-process batch archives the trials that ended at most this often."""


class ThrottledFlush:
    """The `on_finished` of :meth:`Simulation.run`: collects the trials that ended
    and hands them to `flush` at most every `seconds` (an archive append rewrites
    the file), and the rest on :meth:`close`.  So a long launch killed midway keeps
    what finished, at a bounded cost."""

    def __init__(self, flush: Callable[[list[TrialResult]], None], seconds: float = FLUSH_SECONDS):
        self._flush, self._seconds = flush, seconds
        self._ended: list[TrialResult] = []
        self._last = time.perf_counter()

    def __call__(self, results: list[TrialResult]) -> None:
        self._ended.extend(results)
        if time.perf_counter() - self._last >= self._seconds:
            self.close()

    def close(self) -> None:
        ended, self._ended = self._ended, []
        self._flush(ended)
        self._last = time.perf_counter()


def default_batch_size(device: str, n_trials: int, workers: int) -> int:
    """CPU: one trial per task, so that workers stay busy and each finished trial
    is archived at once.  CUDA: every trial in one launch (up to 4096)."""
    if device.startswith("cuda"):
        return max(1, min(n_trials, 4096))
    return 1


def _batches(specs: Iterable[TrialSpec], size: int) -> Iterator[list[TrialSpec]]:
    it = iter(specs)
    while batch := list(itertools.islice(it, size)):
        yield batch


def run_campaign(
    config: SimConfig,
    specs: Collection[TrialSpec],
    device: str = "cpu",
    workers: int = 1,
    batch_size: int | None = None,
    archive_path: str | os.PathLike | None = None,
    provenance_info: dict | None = None,
    on_trials_done: Callable[[list[TrialResult]], None] | None = None,
    save_every: int | None = None,
    keep_results: bool = True,
    on_progress: Callable[[tuple[float, float, int], int, int, bool], None] | None = None,
) -> CampaignSummary:
    """Run trials in batches, archiving each finished batch at once.

    specs: any sized iterable; it is iterated lazily, one batch as a worker
    needs it (at most two batches per worker ahead), so its items may be made
    on demand (:class:`hopper.claims.ClaimedSpecs` takes seeds as they run).
    Unstable trials are never archived; they are returned in `failures`.
    save_every: store every particle's position every this many steps (frames,
    for `hopper show --movie`; see :class:`~hopper.engine.Simulation`).
    keep_results: keep every archived TrialResult in the summary's `results`
    (False: a long campaign's memory stays bounded; `on_trials_done` sees them).
    on_progress: a :data:`hopper.progress.ProgressSink`, told the particles out
    of each running trial, from worker processes too, about twice a second.
    """
    from hopper.archive import append_trials

    n_trials = len(specs)
    batch_size = batch_size or default_batch_size(device, n_trials, workers)
    batches = _batches(specs, batch_size)
    summary = CampaignSummary()
    t0 = time.perf_counter()
    prov = provenance_info or provenance(device, config.numerics.precision)

    def finish(results: list[TrialResult]) -> None:
        good = [r for r in results if r.outcome != UNSTABLE]
        summary.failures.extend(r for r in results if r.outcome == UNSTABLE)
        if archive_path is not None and good:
            append_trials(archive_path, config, good, prov)
        if keep_results:
            summary.results.extend(good)
        summary.particle_steps += sum(r.steps * r.n_particles for r in results)
        if on_trials_done is not None:
            on_trials_done(results)

    if workers <= 1 or device.startswith("cuda") or n_trials <= batch_size:
        for batch in batches:
            ended = ThrottledFlush(finish)  # archive trials as they end
            sim = Simulation(config, batch, device, save_every=save_every)
            sim.run(on_finished=ended, progress=_meter(config, batch, on_progress))
            ended.close()
    else:
        from hopper.progress import ProgressRelay

        ctx = multiprocessing.get_context("spawn")
        relay = ProgressRelay(ctx, on_progress)
        with futures.ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=relay.initializer,
                                         initargs=relay.initargs) as pool:  # fmt: skip
            pending: set = set()
            try:
                for batch in itertools.chain(batches, [None]):
                    while pending and (batch is None or len(pending) >= 2 * workers):
                        done, pending = futures.wait(pending, timeout=0.25, return_when=futures.FIRST_COMPLETED)
                        relay.drain()
                        for fut in done:
                            finish(fut.result())
                    if batch is not None:
                        pending.add(pool.submit(_run_batch, config.to_json(), batch, device, save_every))
            except BaseException:
                for fut in pending:
                    fut.cancel()
                raise
    summary.wall_time = time.perf_counter() - t0
    return summary
