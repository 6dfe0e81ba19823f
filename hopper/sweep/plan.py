"""What a run writes and what is left to run: archives, their trials done and missing, tasks.

A sweep's spec becomes one :class:`CampaignPlan` per archive (:func:`plan_campaigns`:
every other axis than w/d x g makes one archive per value, named
``STEM_N800_solver-lagged.h5``).  A plan's trials are (w/d, g, seed), trial k of a
condition having seed ``trial_seed(campaign_seed, w/d, g, k)``; those the archive and
its shards do not hold are *missing*, and :func:`grid_tasks` packs them into tasks.

Batching (one rule for `hopper sweep` and `hopper sim`, :func:`task_size` and
:func:`launch_slots`): on the CPU one trial per task (workers stay busy to the end
and each trial is archived as it ends); on CUDA every missing trial of the archive
in one launch of at most 4096 trials and :data:`CUDA_PARTICLES_PER_LAUNCH`
particles at once (or `--batch` trials), in one task whose launch's freed slots
take its next trials as trials end (hopper.engine.Simulation's `slots`) where one
process runs the tasks (inline), in tasks of one launch each for several GPU
workers.
Missing trials are taken round-robin over the conditions (a partial sweep has even
counts per point); tasks of several trials hold one g each where they can, largest
g first, because a launch lasts as long as its slowest trial and trial time grows
as 1/g.
"""

from __future__ import annotations

import contextlib
import itertools
import math
import os
import re
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from hopper.config import ConfigError, SimConfig, preset, validate
from hopper.seeds import condition_seeds
from hopper.sweep.spec import AXIS_LABELS, MAX_PLANNED, SECTIONS, SweepError, SweepSpec
from hopper.sweep.worker import Task, TrialSummary

Key = tuple[float, float, int]
"""A trial's (w/d, g, seed)."""


@dataclass(frozen=True)
class CampaignPlan:
    """One archive of a sweep: its file, base configuration, axis values and grid."""

    path: Path
    config: SimConfig
    """Validated base configuration (scene.w_over_d, physics.g: the first condition)."""
    axis_values: dict[str, Any]
    conditions: tuple[tuple[float, float], ...]
    """(w/d, g) pairs, w/d-major."""

    def planned(self, campaign_seed: int, trials: int) -> list[Key]:
        return [(w, g, s) for w, g in self.conditions for s in condition_seeds(campaign_seed, w, g, trials)]


def _format_axis_value(v: Any) -> str:
    if v is None:
        return "none"
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return format(v, ".12g")
    return str(v)


def _archive_path(out: str, axis_values: dict[str, Any]) -> Path:
    path = Path(out)
    if not axis_values:
        return path
    parts = []
    for key, v in axis_values.items():
        label = AXIS_LABELS.get(key)
        text = _format_axis_value(v)
        parts.append(f"{label}{text}" if label else f"{key.rsplit('.', 1)[-1]}-{text}")
    name = "_".join([path.stem, *parts])
    name = re.sub(r"[^A-Za-z0-9._+-]", "-", name)
    return path.with_name(name + path.suffix)


def _validate_at(cfg: SimConfig, w: float, g: float, prefix: str) -> None:
    """validate() at one condition; the message names the condition only when the
    error depends on it."""
    try:
        validate(cfg.with_condition(w, g))
    except ConfigError as exc:
        try:
            validate(cfg.with_condition(1.0, 1e-2))
            depends = True
        except ConfigError as neutral:
            depends = str(neutral) != str(exc)
        where = f"at w/d={w:g}, g={g:g}: " if depends else ""
        raise ConfigError(f"{prefix}{where}{exc}") from None


def _base_config(spec: SweepSpec, axis_values: dict[str, Any], prefix: str) -> SimConfig:
    """The preset with the fixed settings and one combination of axis values."""
    try:
        cfg = preset(axis_values.get("preset", spec.preset[0]))
    except ConfigError as exc:
        raise ConfigError(f"{prefix}{exc}") from None
    fixed = {k: v[0] for k, v in spec.settings if len(v) == 1}
    values = {**fixed, **{k: v for k, v in axis_values.items() if k != "preset"}}
    sections = {name: getattr(cfg, name) for name in SECTIONS}
    for key, value in values.items():
        section, name = key.split(".", 1)
        sections[section] = replace(sections[section], **{name: value})
    return replace(cfg, **sections)


def plan_campaigns(spec: SweepSpec) -> list[CampaignPlan]:
    """One plan per archive, every configuration and condition validated (a
    ConfigError names the archive axes and the condition it concerns)."""
    axes = spec.axes()
    n_points = len(spec.w_over_d) * len(spec.g)
    n_archives = math.prod(len(v) for _, v in axes) if axes else 1
    if n_points * n_archives * spec.trials > MAX_PLANNED:
        raise SweepError(
            f"the sweep plans {n_points * n_archives * spec.trials:,} trials "
            f"({n_archives} archive(s) x {n_points} conditions x {spec.trials} trials); at most {MAX_PLANNED:,}"
        )
    conditions = tuple((w, g) for w in spec.w_over_d for g in spec.g)
    plans, names = [], {}
    for combo in itertools.product(*(values for _, values in axes)):
        axis_values = dict(zip((k for k, _ in axes), combo))
        context = ", ".join(f"{k}={_format_axis_value(v)}" for k, v in axis_values.items())
        prefix = f"{context}: " if context else ""
        cfg = _base_config(spec, axis_values, prefix).with_condition(*conditions[0])
        for w, g in conditions:
            _validate_at(cfg, w, g, prefix)
        path = _archive_path(spec.out, axis_values)
        if path in names:
            raise SweepError(f"archive axes {names[path]} and {context} would both write {path}; make the values distinct")
        names[path] = context
        plans.append(CampaignPlan(path, cfg, axis_values, conditions))
    return plans


# -- how far an archive is -------------------------------------------------------------------


@dataclass
class CampaignOutcome:
    """How one archive of a run stands: planned, present before, run now, after."""

    plan: CampaignPlan
    planned: int
    present_before: int
    """Planned trials already in the archive (or its shards) before this run."""
    ran: int = 0
    present_after: int = 0
    extra: int = 0
    """Trials in the archive that are not in this sweep's plan (e.g. from `hopper sim`)."""
    duplicates: int = 0
    checkpointed: int = 0
    """Missing trials that a checkpoint holds mid-run (they continue from there)."""
    bad_shards: list[str] = field(default_factory=list)
    trials: list[TrialSummary] = field(default_factory=list)
    """Trials run now."""

    @property
    def missing(self) -> int:
        return self.planned - self.present_after

    @property
    def complete(self) -> bool:
        return self.missing == 0


def survey(spec: SweepSpec, shard_root: str | os.PathLike | None = None) -> list[CampaignOutcome]:
    """How far each archive of the sweep is, reading the archives and their shards
    (nothing is written): ``planned`` and ``present_before`` per archive."""
    from hopper.archive import ArchiveError, open_archive
    from hopper.sweep.shards import list_shards, shard_folder, trial_keys

    outcomes = []
    for plan in plan_campaigns(spec):
        present: set = set()
        if plan.path.exists():
            present |= trial_keys(open_archive(plan.path).trials)
        for shard in list_shards(shard_folder(plan.path, shard_root)):
            with contextlib.suppress(ArchiveError):
                present |= trial_keys(open_archive(shard).trials)
        planned = set(plan.planned(spec.seed, spec.trials))
        outcomes.append(CampaignOutcome(plan, len(planned), len(planned & present)))
    return outcomes


# -- tasks -------------------------------------------------------------------------------------

CUDA_PARTICLES_PER_LAUNCH = 4_000_000
"""Trials per CUDA launch: as many as keep it under this many particles (~0.5 GB
of float64 state; the throughput plateaus long before)."""

CUDA_TRIALS_PER_LAUNCH = 4096
"""At most this many trials in one CUDA launch."""


def launch_slots(n_particles: int) -> int:
    """Trials a CUDA launch holds at once: at most CUDA_TRIALS_PER_LAUNCH and
    CUDA_PARTICLES_PER_LAUNCH particles.  A task of more trials fills the slots
    of those that end with its next ones (hopper.engine.Simulation's `slots`)."""
    return max(1, min(CUDA_TRIALS_PER_LAUNCH, CUDA_PARTICLES_PER_LAUNCH // max(n_particles, 1)))


def default_batch(device: str, missing: int, n_particles: int = 800) -> int:
    """Trials per task: cpu 1 (workers stay busy to the end); cuda every missing
    trial of the archive up to one launch's :func:`launch_slots`; auto 64 (a CPU
    worker runs them one by one, a GPU worker in one launch)."""
    if device == "cpu":
        return 1
    if device == "auto":
        return max(1, min(missing, 64))
    return max(1, min(missing, launch_slots(n_particles)))


def task_size(device: str, missing: int, n_particles: int, batch: int | None, executor: str = "inline",
              frames: bool = False, devices: Sequence[str] = ()) -> int:  # fmt: skip
    """Trials per task.  On CUDA run inline (one process, one GPU), without
    frames: every missing trial, in one launch of :func:`task_slots` trials at
    once whose freed slots take the next ones.  Else `batch` (--batch) or
    :func:`default_batch` (tasks of one launch each, which several GPU workers
    share; frames need every trial of a launch from its start); on several
    `devices` (one worker each) with a GPU among them, tasks of one launch each,
    at least one per device."""
    if devices and batch is None and any(d.startswith("cuda") for d in devices):
        return max(1, min(launch_slots(n_particles), math.ceil(missing / len(devices))))
    if devices and batch is None:
        return 1
    if device.startswith("cuda") and executor == "inline" and not frames:
        return max(1, missing)
    return batch or default_batch(device, missing, n_particles)


def task_slots(device: str, batch: int | None, devices: Sequence[str] = ()) -> int | None:
    """The trials a CUDA task's launch holds at once (--batch; None: the worker
    takes :func:`launch_slots`)."""
    return batch if device.startswith("cuda") or any(d.startswith("cuda") for d in devices) else None


def missing_round_robin(planned: Sequence[Key], present: set[Key]) -> list[Key]:
    """The planned trials not in `present`, every condition's first missing seed,
    then every second one, ... (a partial sweep has even counts per point)."""
    missing: dict[tuple[float, float], list[int]] = {}
    for w, g, s in planned:
        if (w, g, s) not in present:
            missing.setdefault((w, g), []).append(s)
    queues, conditions = list(missing.values()), list(missing)
    return [(*conditions[c], q[j]) for j in range(max(map(len, queues), default=0)) for c, q in enumerate(queues) if j < len(q)]


@dataclass(frozen=True)
class TaskMaker:
    """Everything a Task of one archive shares but its trials and checkpoints."""

    campaign: int
    config_json: str
    device: str
    shard_dir: str
    provenance: dict[str, Any]
    owner: str = ""
    save_every: int | None = None
    slots: int | None = None

    def __call__(self, trials: Sequence[Key], checkpoints: dict[str, set[Key]]) -> Task:
        """A task of `trials`, with the checkpoint files (path -> keys held) that hold some of them."""
        held = tuple(p for p, keys in checkpoints.items() if not keys.isdisjoint(trials))
        return Task(self.campaign, self.config_json, tuple(trials), self.device, self.shard_dir, self.provenance, held,
                    self.owner, self.save_every, self.slots)  # fmt: skip


def grid_tasks(make: TaskMaker, missing: list[Key], size: int, checkpoints: dict[str, set[Key]]) -> list[Task]:
    """Tasks of `size` trials; of several trials, one g each where they can, largest g first."""
    pairs = sorted(missing, key=lambda p: -p[1]) if size > 1 else missing  # a stable sort: round-robin inside
    return [make(pairs[j : j + size], checkpoints) for j in range(0, len(pairs), size)]


def interleave(queues: Sequence[Sequence[Task]]) -> list[Task]:
    """Every archive's first task, then every second one, ..."""
    return [q[j] for j in range(max(map(len, queues), default=0)) for q in queues if j < len(q)]


def claimed_tasks(make: TaskMaker, claims, size: int, checkpoints) -> Iterator[Task]:
    """Tasks of `size` trials whose seeds are taken from `claims` (a
    :class:`hopper.claims.SeedClaims`) one task at a time, as the executor asks
    for the next, until it has no more to give.  ``checkpoints()`` gives the
    checkpoint files (path -> keys) this run may continue from."""
    w, g = claims.condition
    while seeds := claims.take(size):
        yield make([(w, g, s) for s in seeds], checkpoints())
