"""What a worker does with a task: run its trials, write them to a shard as they end.

A :class:`Task` is trials (w/d, g, seed) of one archive.  :func:`run_task` runs them
and appends each finished trial to a fresh *shard* in the archive's shard folder
(:mod:`hopper.sweep.shards`), returning a :class:`TaskReport` with the few numbers
the client shows.  On the CPU a task runs its trials one launch each (a CPU launch
runs on one thread), each appended to the shard as soon as it ends; on CUDA the
whole task is one launch of at most :attr:`Task.slots` trials at once, whose freed
slots take the task's next trials as trials end (smallest g first: the longest
trials start first and the short ones fill the last slots), and the trials that
have ended are appended while the others run on (at most every
:data:`SHARD_FLUSH_SECONDS`), so a launch killed midway loses only its running
trials.  A launch also checkpoints its running
trials (:class:`hopper.sweep.shards.Checkpointer`) and continues those a
checkpoint of the task holds; a task that stores frames does neither (frames are
not checkpointed, so a continued trial would lack its earlier ones).
"""

from __future__ import annotations

import os
import re
import time
import uuid
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from hopper.sweep.spec import SweepError

SHARD_FLUSH_SECONDS = 20.0
"""A CUDA worker appends the trials that ended to its shard at most this often."""

OWNER_SEPARATOR = "~"
"""Between a run's id and the rest of the name of its shards and checkpoints."""


@dataclass(frozen=True)
class Task:
    """A worker's unit of work: trials of one archive (conditions may differ)."""

    campaign: int
    """Index of the CampaignPlan."""
    config_json: str
    trials: tuple[tuple[float, float, int], ...]
    """(w/d, g, seed) of each trial."""
    device: str
    """'cpu', 'cuda', 'cuda:k', or 'auto' (the worker's own device: its HOPPER_DEVICE,
    else its GPU if it has one, else cpu; :func:`hopper.sweep.devices.worker_device`)."""
    shard_dir: str
    provenance: dict[str, Any]
    """Run-level provenance (command line, seed derivation, ...)."""
    checkpoints: tuple[str, ...] = ()
    """Checkpoint files that hold some of these trials mid-run (they continue from there)."""
    owner: str = ""
    """The id of the run whose shards these are, as the prefix of their names ('': a
    run that owns the whole shard folder, a sweep)."""
    save_every: int | None = None
    """Store frames every this many steps (None: none)."""
    slots: int | None = None
    """CUDA: trials in the launch at once, the rest starting in the slots of those
    that end (None: :func:`hopper.sweep.plan.launch_slots`; without frames only)."""


@dataclass
class TrialSummary:
    """The few numbers of a finished trial the client shows (the rest is in the shard)."""

    w_over_d: float
    g: float
    seed: int
    outcome: str
    n_out: int
    wall_time: float
    particle_steps: int
    message: str = ""


@dataclass
class TaskReport:
    """What a worker sends back: where its trials are, and a summary of each."""

    campaign: int
    shard: str | None
    trials: list[TrialSummary] = field(default_factory=list)
    failures: list[TrialSummary] = field(default_factory=list)
    """Unstable trials (not archived)."""
    sim_seconds: float = 0.0
    write_seconds: float = 0.0
    host: str = ""
    device: str = ""
    resumed: int = 0
    """Trials continued from a checkpoint."""


class ThrottledFlush:
    """The `on_finished` of :meth:`Simulation.run`: collects the trials that ended
    and hands them to `flush` at most every `seconds` (each write of a shard
    rewrites it), and the rest on :meth:`close`.  So a long launch killed midway
    keeps what finished, at a bounded cost."""

    def __init__(self, flush: Callable[[list], None], seconds: float):
        self._flush, self._seconds = flush, seconds
        self._ended: list = []
        self._last = time.perf_counter()

    def __call__(self, results: list) -> None:
        self._ended.extend(results)
        if time.perf_counter() - self._last >= self._seconds:
            self.close()

    def close(self) -> None:
        ended, self._ended = self._ended, []
        self._flush(ended)
        self._last = time.perf_counter()


_WORKER_PROVENANCE: dict[tuple[str, str], dict[str, Any]] = {}


def _worker_provenance(device: str, precision: str) -> dict[str, Any]:
    """This process's provenance, computed once (so that all its shards share one
    provenance and merge into one append)."""
    from hopper.campaign import provenance

    key = (device, precision)
    if key not in _WORKER_PROVENANCE:
        _WORKER_PROVENANCE[key] = provenance(device, precision, command_line="")
    return _WORKER_PROVENANCE[key]


def _resolve_task_device(device: str) -> str:
    if device != "auto":
        return device
    from hopper.sweep.devices import worker_device

    return worker_device()


def _launches(device: str, specs: list) -> list[list]:
    """How a worker splits its task into launches: on the CPU one trial each (a
    CPU launch runs on one thread; each trial is archived as it ends), on CUDA one
    (of :func:`_slots` trials at once)."""
    return [specs[i : i + 1] for i in range(len(specs))] if device == "cpu" else [specs]


def _slots(task: Task, device: str, n_particles: int, n_trials: int) -> int | None:
    """The trials a launch of `n_trials` holds at once: on CUDA Task.slots or
    launch_slots; all of them on the CPU and with frames (which need every trial
    from the launch's start)."""
    from hopper.sweep.plan import launch_slots

    if device == "cpu" or task.save_every is not None:
        return None
    return min(n_trials, task.slots or launch_slots(n_particles))


def _longest_first(batch: list) -> list:
    """A refilled launch's order: smallest g first (trial time grows as 1/g), so
    the longest trials start at once and the short ones fill the last slots."""
    return sorted(batch, key=lambda t: t.g)


def shard_name(task: Task) -> str:
    """A fresh shard file name for the task: its first trial, size, a random tag,
    after its run's id (if any)."""
    w0, g0, s0 = task.trials[0]
    name = re.sub(r"[^A-Za-z0-9._+-]", "-", f"w{w0!r}_g{g0!r}_s{s0}-{len(task.trials)}_{uuid.uuid4().hex[:12]}.h5")
    return f"{task.owner}{OWNER_SEPARATOR}{name}" if task.owner else name


class _ShardWriter:
    """Appends a task's finished trials to its shard (creating it with the first)
    and keeps the report's summaries; the `flush` of a :class:`ThrottledFlush`."""

    def __init__(self, path: str, config, provenance: dict[str, Any], report: TaskReport):
        self.path, self.config, self.provenance, self.report = path, config, provenance, report

    def __call__(self, results: list) -> None:
        from hopper.archive import append_trials
        from hopper.campaign import archivable
        from hopper.outcomes import UNSTABLE

        t1 = time.perf_counter()
        results = archivable(results, self.config)
        good = [r for r in results if r.outcome != UNSTABLE]
        if good:
            append_trials(self.path, self.config, good, self.provenance)
            self.report.shard = self.path
        for r in results:
            summary = TrialSummary(r.w_over_d, r.g, r.seed, r.outcome, r.n_out, r.wall_time, r.steps * r.n_particles, r.message)
            (self.report.failures if r.outcome == UNSTABLE else self.report.trials).append(summary)
        self.report.write_seconds += time.perf_counter() - t1


def run_task(task: Task) -> TaskReport:
    """Run a task's trials and write them to a fresh shard; CPU: one trial at a
    time, each appended to the shard as soon as it ends; CUDA: all in one batch,
    at most Task.slots at once."""
    import platform

    from hopper.config import SimConfig
    from hopper.engine import Simulation, TrialSpec
    from hopper.progress import TrialMeter, worker_sink
    from hopper.sweep.shards import CHECKPOINT_SUFFIX, Checkpointer, resume_from_checkpoints
    from hopper.warp_setup import init_warp

    init_warp()
    sink = worker_sink()
    if not os.path.isdir(task.shard_dir):
        raise SweepError(
            f"shard folder {task.shard_dir} does not exist on worker {platform.node()}: "
            "it must be on a filesystem that the client and every worker share (--shard-dir)"
        )
    config = SimConfig.from_json(task.config_json)
    device = _resolve_task_device(task.device)
    prov = {**_worker_provenance(device, config.numerics.precision), **task.provenance}
    shard = os.path.join(task.shard_dir, shard_name(task))
    report = TaskReport(task.campaign, None, host=platform.node(), device=prov.get("device", device))
    write = _ShardWriter(shard, config, prov, report)
    specs = [TrialSpec(w, g, s) for w, g, s in task.trials]

    t_start = time.perf_counter()
    for batch in _launches(device, specs):
        ended = ThrottledFlush(write, SHARD_FLUSH_SECONDS)  # the shard grows as trials end
        slots = _slots(task, device, config.scene.n_particles, len(batch))
        batch = _longest_first(batch) if slots is not None and slots < len(batch) else batch
        sim = Simulation(config, batch, device, save_every=task.save_every, slots=slots)
        # frames are not checkpointed: a trial that stores them runs from its start
        saver = None
        if task.save_every is None:
            report.resumed += resume_from_checkpoints(sim, task.checkpoints, task.config_json, device)
            saver = Checkpointer(shard[: -len(".h5")] + CHECKPOINT_SUFFIX, task.config_json, device, ended)
        meter = TrialMeter([(t.w_over_d, t.g, t.seed) for t in batch], config.scene.n_particles, sink) if sink else None

        def progress(status, remaining, sim=sim, saver=saver, meter=meter):
            if saver is not None:
                saver.maybe(sim)
            if meter is not None:
                meter(status, remaining, sim.origin)

        sim.run(on_finished=ended, progress=progress)
        ended.close()
        if saver is not None:
            saver.remove()
    report.sim_seconds = time.perf_counter() - t_start - report.write_seconds
    return report
