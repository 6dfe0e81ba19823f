"""The client's side of a run: archives opened, tasks run, shards merged as they come.

One loop (:func:`drive`) serves `hopper sweep` (:func:`run_sweep`: a grid, one
exclusive run per archive), `hopper sim` (:func:`hopper.sweep.condition.run_condition`:
one condition, several runs at once) and explicit trial lists
(:func:`hopper.sweep.condition.run_trial_list`).  Each archive a run writes is a
:class:`Target`.  Reports come back as tasks end; the shards they name are merged
into their archives at most once per ``merge_factor`` x (duration of the previous
merge), so merges take at most ~1/``merge_factor`` of the time however large the
archive grows; when the tasks are done, or anything stops the run, every shard
the run owns is merged (the first error wins).
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from hopper.config import ConfigError
from hopper.seeds import OFFSET_DERIVATION, SEED_DERIVATION
from hopper.sweep import executors, shards
from hopper.sweep.plan import (
    CampaignOutcome, CampaignPlan, Key, TaskMaker, grid_tasks, interleave, missing_round_robin,
    plan_campaigns, task_size, task_slots,
)  # fmt: skip
from hopper.sweep.spec import SweepError, SweepSpec
from hopper.sweep.worker import TaskReport, TrialSummary


@dataclass
class SweepSummary:
    campaigns: list[CampaignOutcome] = field(default_factory=list)
    failures: list[TrialSummary] = field(default_factory=list)
    executor: str = ""
    wall_time: float = 0.0
    sim_seconds: float = 0.0
    """Summed over workers."""
    shard_seconds: float = 0.0
    """Summed over workers: writing shards."""
    merge_seconds: float = 0.0
    merges: int = 0
    particle_steps: int = 0
    provenance: dict[str, Any] = field(default_factory=dict)
    """The client's (package, commit, device, host, command line, ...)."""

    @property
    def complete(self) -> bool:
        return all(c.complete for c in self.campaigns)

    @property
    def write_fraction(self) -> float:
        """Archive writing (shards and merges) per second of simulation."""
        return (self.shard_seconds + self.merge_seconds) / max(self.sim_seconds, 1e-12)


@dataclass
class Target:
    """One archive a run writes, as the client keeps it."""

    plan: CampaignPlan
    folder: Path
    """Its shard folder."""
    outcome: CampaignOutcome
    present: set[Key] | None
    """The archive's trial keys, kept up to date by the merges (None: other runs
    write the archive too, so it is read at each merge)."""
    owner: str = ""
    """This run's id in its shards' names ('': the run owns the whole folder)."""
    on_merged: Callable[[set[Key]], None] | None = None
    """Told the keys of the trials each merge added."""
    live_runs: Callable[[], set[str]] = set
    """The ids of the other runs writing the archive now."""
    pending: list[str] = field(default_factory=list)
    """Shards reported and not merged yet."""

    def merge(self, paths: Sequence[str | Path], summary: SweepSummary) -> float:
        """Merge shards into the archive; returns the seconds it took (0: nothing to merge)."""
        if not paths:
            return 0.0
        stats = shards.merge_shards(self.plan.path, self.plan.config, paths, self.present)
        self.outcome.duplicates += stats.duplicates
        self.outcome.bad_shards.extend(stats.bad)
        summary.merge_seconds += stats.seconds
        summary.merges += 1
        if self.on_merged is not None:
            self.on_merged(stats.keys)
        return stats.seconds

    def finish(self, summary: SweepSummary) -> None:
        """Merge every shard this run owns, including any whose report was lost (a
        retried Dask task, an orphaned worker of a killed run), and drop the
        checkpoints whose trials are all archived."""
        mine = [p for p in shards.list_shards(self.folder) if not self.owner or shards.owner_of(p) == self.owner]
        self.merge(mine, summary)
        self.pending = []
        present = self.present if self.present is not None else archive_keys(self.plan.path)
        shards.drop_spent_checkpoints(self.folder, present, self.live_runs())


def archive_keys(path: Path) -> set[Key]:
    from hopper.archive import open_archive

    return shards.trial_keys(open_archive(path).trials) if path.exists() else set()


def _take_report(target: Target, report: TaskReport, summary: SweepSummary) -> None:
    if report.shard is not None:
        if not os.path.exists(report.shard):
            raise SweepError(
                f"shard {report.shard} written by worker {report.host} is not visible here: "
                "--shard-dir must be on a filesystem that the client and every worker share"
            )
        target.pending.append(report.shard)
    target.outcome.ran += len(report.trials)
    target.outcome.trials.extend(report.trials)
    summary.failures.extend(report.failures)
    summary.sim_seconds += report.sim_seconds
    summary.shard_seconds += report.write_seconds
    summary.particle_steps += sum(t.particle_steps for t in report.trials + report.failures)


def drive(targets: Sequence[Target], tasks: Iterable, summary: SweepSummary, *, executor: str, workers: int,
          client: Any = None, merge_factor: float = 20.0, on_report: Callable[[TaskReport], None] | None = None,
          on_progress=None, devices: Sequence[str] = ()) -> None:  # fmt: skip
    """Run the tasks, merging the shards they report into their archives as they
    come (spaced by `merge_factor`), then every shard the run owns; on any error
    (KeyboardInterrupt included) what finished is merged before it propagates."""
    last_end, last_cost = time.perf_counter(), 0.0
    try:
        todo = iter(tasks)
        first = next(todo, None)  # no executor (no worker pool) for a run with nothing to do
        if first is not None:
            for report in executors.execute(_chain(first, todo), executor, workers, client, on_progress, devices):
                _take_report(targets[report.campaign], report, summary)
                if on_report is not None:
                    on_report(report)
                if time.perf_counter() - last_end >= merge_factor * last_cost:
                    for target in targets:
                        last_cost = target.merge(target.pending, summary) or last_cost
                        target.pending = []
                    last_end = time.perf_counter()
    except BaseException:
        with contextlib.suppress(Exception):  # keep what finished; the first error wins
            for target in targets:
                target.finish(summary)
        raise
    for target in targets:
        target.finish(summary)


def _chain(first, rest):
    yield first
    yield from rest


# -- what every run checks and records ---------------------------------------------------------


def check_run_args(device: str, workers: int, batch: int | None) -> None:
    if not isinstance(workers, int) or workers < 1:
        raise SweepError(f"workers must be a positive integer, got {workers!r}")
    if batch is not None and (not isinstance(batch, int) or batch < 1):
        raise SweepError(f"batch must be a positive integer, got {batch!r}")
    if device not in ("cpu", "auto") and not re.fullmatch(r"cuda(:\d+)?", device):
        raise ConfigError(f"unknown device {device!r}; choose cpu, cuda, cuda:k or auto")


def client_provenance(device: str, precision: str, command_line: str) -> dict[str, Any]:
    from hopper.campaign import provenance

    if device == "auto":
        prov = provenance("cpu", precision, command_line)
        prov.update(device="auto", device_name="per worker (see each append)")
        return prov
    return provenance(device, precision, command_line)


def check_outputs(plans: Sequence[CampaignPlan], shard_root: str | os.PathLike | None = None) -> None:
    """Refuse, before anything runs, archives and shard folders that cannot be
    written (:mod:`hopper.outputs`): a missing folder, a file or /proc where a
    folder should be, a folder where the archive should be."""
    from hopper.outputs import check_output_file, check_output_folder

    for plan in plans:
        check_output_file(plan.path, "--out")
    if shard_root is not None:
        check_output_folder(shard_root, "--shard-dir")


# -- the sweep ---------------------------------------------------------------------------------


def _sweep_provenance(spec: SweepSpec, plan: CampaignPlan, executor: str, command_line: str,
                      devices: Sequence[str]) -> dict[str, Any]:  # fmt: skip
    return {
        **({"devices": ",".join(devices)} if devices else {}),
        "command_line": command_line,
        "seed_derivation": SEED_DERIVATION,
        "sweep_campaign_seed": spec.seed,
        "sweep_trials_per_condition": spec.trials,
        "sweep_grid": json.dumps(spec.to_dict(), sort_keys=True),
        "sweep_axes": json.dumps(plan.axis_values, sort_keys=True),
        "executor": executor,
    }


def _check_resumable(plan: CampaignPlan, spec: SweepSpec, resume: bool, leftovers: list[Path]) -> None:
    """A sweep writes a new archive, or with --resume continues its own sweep:
    the same configuration and campaign seed (trials of `hopper sim`'s ``seed + k``
    in it are kept as trials outside the plan)."""
    from hopper.archive import append_trials, open_archive

    path = plan.path
    if not path.exists():
        if leftovers and not resume:
            raise SweepError(f"{shards.shard_folder(path)} holds shards of an interrupted sweep; pass --resume to finish it")
        return
    if not resume:
        raise SweepError(f"{path} exists; pass --resume to continue its sweep, or choose another --out")
    append_trials(path, plan.config, [], {})  # the configuration must match (nothing is written)
    for prov in open_archive(path).appends:
        if "sweep_campaign_seed" not in prov or prov.get("seed_derivation") == OFFSET_DERIVATION:
            continue
        if prov.get("seed_derivation") != SEED_DERIVATION:
            raise SweepError(f"{path} was swept with another seed derivation ({prov.get('seed_derivation')!r}); use a new --out")
        if int(prov["sweep_campaign_seed"]) != spec.seed:
            raise SweepError(
                f"{path} was swept with --seed {prov['sweep_campaign_seed']}; resuming with --seed {spec.seed} "
                "would add other trials: use the same seed or another --out"
            )
        break


def _open_sweep_target(i: int, plan: CampaignPlan, folder: Path, spec: SweepSpec, *, device: str, batch: int | None,
                       executor: str, client_prov: dict[str, Any], run_prov: dict[str, Any], summary: SweepSummary,
                       devices: Sequence[str] = ()):  # fmt: skip
    """Create the archive (empty) or check it, merge what a killed run left, and
    plan the missing trials: (Target, tasks)."""
    from hopper.archive import append_trials

    append_trials(plan.path, plan.config, [], {**client_prov, **run_prov})  # the archive exists from the start
    for leftover in folder.glob("*.tmp"):
        with contextlib.suppress(OSError):
            leftover.unlink()
    present = archive_keys(plan.path)
    stats = shards.merge_shards(plan.path, plan.config, shards.list_shards(folder), present)
    summary.merge_seconds += stats.seconds
    planned = plan.planned(spec.seed, spec.trials)
    outcome = CampaignOutcome(plan, len(planned), len(set(planned) & present), duplicates=stats.duplicates, bad_shards=stats.bad)
    missing = missing_round_robin(planned, present)
    shards.drop_spent_checkpoints(folder, present)
    held = {str(path): set(shards.checkpoint_keys(path)) for path in shards.list_checkpoints(folder)}
    outcome.checkpointed = len(set().union(*held.values()) - present) if held else 0
    size = task_size(device, len(missing), plan.config.scene.n_particles, batch, executor, devices=devices)
    make = TaskMaker(i, plan.config.to_json(), device, str(folder), run_prov, slots=task_slots(device, batch, devices))
    return Target(plan, folder, outcome, present), grid_tasks(make, missing, size, held)


def placement(device: str, devices: tuple[str, ...], workers: int, batch: int | None, executor: str,
           scheduler: str | None) -> tuple[str, tuple[str, ...], int, str]:  # fmt: skip
    """(device, devices, workers, executor) of a sweep, checked: several devices run
    one worker each, whose tasks' 'auto' is the worker's own device; one is `device`."""
    from hopper.engine import resolve_device
    from hopper.warp_setup import init_warp

    init_warp()
    for name in devices:
        if name != "cpu" and not re.fullmatch(r"cuda(:\d+)?", name):
            raise ConfigError(f"unknown device {name!r} in devices; choose cpu, cuda or cuda:k")
        resolve_device(name)  # one worker per device of this machine (a LocalCluster's included)
    if devices and scheduler is not None:
        raise SweepError("devices are this machine's; a scheduler's workers own theirs (HOPPER_DEVICE, device 'auto')")
    if len(devices) == 1:
        device, devices = devices[0], ()
    if devices:
        device, workers = "auto", len(devices)
    check_run_args(device, workers, batch)
    executor = executors.resolve_executor(executor, device, workers, scheduler)
    if executor != "dask" and device != "auto":
        resolve_device(device)  # fail now if this machine lacks it (Dask workers check their own)
    if executor == "dask":
        executors.import_dask()
    return device, devices, workers, executor


def run_sweep(
    spec: SweepSpec,
    *,
    device: str = "cpu",
    devices: Sequence[str] = (),
    workers: int = 1,
    batch: int | None = None,
    executor: str = "auto",
    scheduler: str | None = None,
    shard_root: str | os.PathLike | None = None,
    resume: bool = False,
    command_line: str = "",
    merge_factor: float = 20.0,
    connect_timeout: float = 30.0,
    on_start: Callable[[list[CampaignOutcome]], None] | None = None,
    on_report: Callable[[TaskReport], None] | None = None,
    on_progress: Callable[[tuple[float, float, int], int, int, bool], None] | None = None,
) -> SweepSummary:
    """Run (or resume) a sweep; see :mod:`hopper.sweep`.

    Args:
        device: where workers run trials ('cpu', 'cuda', 'cuda:k', 'auto').
        devices: several devices (:func:`hopper.sweep.devices.parse_devices`),
            one worker each (processes executor or Dask LocalCluster; instead
            of `device` and `workers`).
        workers: processes for the processes executor or a Dask LocalCluster.
        batch: seeds per task; on CUDA trials per launch [see :func:`hopper.sweep.plan.task_size`].
        merge_factor: merge shards into the archive at most once per
            ``merge_factor`` x (duration of the previous merge).
        connect_timeout: seconds to wait for the Dask scheduler.
        on_start(outcomes): called once planning is done (before any trial runs).
        on_report(report): called as each task ends.
        on_progress: a :data:`hopper.progress.ProgressSink`, told the particles
            out of each running trial (inline and processes executors; not Dask).

    Raises SweepError, ConfigError, ArchiveError (one-line messages).
    """
    device, devices, workers, executor = placement(device, tuple(devices), workers, batch, executor, scheduler)
    plans = plan_campaigns(spec)
    check_outputs(plans, shard_root)

    t0 = time.perf_counter()
    summary = SweepSummary(executor=executor + (f" ({scheduler})" if scheduler else ""))
    folders = [shards.shard_folder(p.path, shard_root) for p in plans]
    for plan, folder in zip(plans, folders):
        _check_resumable(plan, spec, resume, shards.list_shards(folder))

    with contextlib.ExitStack() as stack:
        client = (
            stack.enter_context(executors.dask_client(workers, scheduler, connect_timeout, devices))
            if executor == "dask"
            else None
        )
        for plan, folder in zip(plans, folders):
            stack.enter_context(shards.holding_run_lock(folder, plan.path))
        targets, queues = [], []
        for i, (plan, folder) in enumerate(zip(plans, folders)):
            summary.provenance = client_provenance(device, plan.config.numerics.precision, command_line)
            run_prov = _sweep_provenance(spec, plan, summary.executor, command_line, devices)
            target, tasks = _open_sweep_target(i, plan, folder, spec, device=device, batch=batch, executor=executor,
                                               client_prov=summary.provenance, run_prov=run_prov, summary=summary,
                                               devices=devices)  # fmt: skip
            targets.append(target)
            queues.append(tasks)
        if on_start is not None:
            on_start([t.outcome for t in targets])
        drive(targets, interleave(queues), summary, executor=executor, workers=workers, client=client,
              merge_factor=merge_factor, on_report=on_report, on_progress=on_progress, devices=devices)  # fmt: skip
        for target in targets:
            present = archive_keys(target.plan.path)
            planned = set(target.plan.planned(spec.seed, spec.trials))
            target.outcome.present_after = len(planned & present)
            target.outcome.extra = len(present - planned)
    summary.campaigns = [t.outcome for t in targets]
    summary.wall_time = time.perf_counter() - t0
    return summary
