"""Campaigns: grids of conditions, reproducible seeds, crash-safe execution, resume, Dask.

Every run that writes a campaign archive goes through this package: `hopper sweep`
(:func:`run_sweep`: ``trials`` trials at every point of a grid over w/d x g, with
every other field of the configuration fixed or itself a grid axis) and `hopper
sim` (:func:`run_condition`: trials of one condition, a one-point sweep).
``docs/campaigns.md`` is the user's guide; the modules:

- :mod:`~hopper.sweep.spec` — the grid and its values, from options or a TOML file, checked;
- :mod:`~hopper.sweep.plan` — archives (one per value of each axis but w/d and g),
  their trials done and missing, tasks, the batching rule;
- :mod:`~hopper.sweep.worker` — a task run by a worker, its trials written to a shard as they end;
- :mod:`~hopper.sweep.shards` — shards, merges, checkpoints, the locks of the shard folder;
- :mod:`~hopper.sweep.executors` — inline, worker processes, Dask;
- :mod:`~hopper.sweep.devices` — several devices, one worker each (`--devices`),
  and a worker's own device (``HOPPER_DEVICE``);
- :mod:`~hopper.sweep.runner` — the client's loop and :func:`run_sweep`;
- :mod:`~hopper.sweep.condition` — :func:`run_condition` (`hopper sim`) and
  :func:`run_trial_list` (given seeds).

The decisions:

Archives.  One archive holds one base configuration (``append_trials`` refuses
another), so the w/d x g grid lives inside an archive and every other axis (N,
preset, solver, dt, ...) produces one archive per value combination, named
``STEM_N800_solver-lagged.h5`` after the axes that have more than one value.

Seeds (:func:`trial_seed`).  Trial k of condition (w/d, g) gets
``condition_base_seed(campaign_seed, w/d, g) + k``, the base being 61 bits of a
SHA-256 of the campaign seed and the condition's exact values.  So a trial's seed
depends only on (campaign seed, w/d, g, k): not on the grid's other points or
order, nor on N, preset or solver (archives of one sweep that differ only in a
model axis are compared on the same seeds), and the trials of different conditions
are independent (base + k per condition would give trial k of every condition the
same radii).  The derivation is recorded in every append's provenance
(``seed_derivation``, ``sweep_campaign_seed``); `hopper sim` uses it for new
archives and keeps an older archive's ``seed + k`` (:mod:`hopper.seeds`).

Crash safety (:mod:`~hopper.sweep.shards`).  Workers write each finished trial at
once to a shard; the client merges shards into the campaign archive (one atomic
``append_trials`` per worker provenance, dropping any trial the campaign already
holds) and deletes them afterwards; merges are spaced so that they take at most
~1/``merge_factor`` of the time.  A run killed at any moment leaves the campaign
archive as of its last merge plus whole shards and checkpoints of its running
trials; the next run merges the shards, then runs only the trials still missing,
continuing checkpointed ones bit for bit.  Deduplication at the merge makes a
trial that was run twice (a Dask retry, an orphaned worker) harmless.

Execution.  Tasks are batches of (w/d, g, seed) trials of one archive
(:func:`~hopper.sweep.plan.default_batch`: one trial on the CPU; on CUDA every
missing trial, in a launch of :func:`~hopper.sweep.plan.launch_slots` trials whose
freed slots take the next ones), run inline, on worker processes or on Dask
(:mod:`~hopper.sweep.executors`).
"""

from hopper.seeds import MAX_TRIALS, SEED_DERIVATION, condition_base_seed, condition_seeds, trial_seed
from hopper.sweep.spec import (
    AXIS_LABELS, CLI_FIELDS, FIELD_KINDS, GRID_FIELDS, MAX_AXIS_VALUES, MAX_CAMPAIGN_SEED, MAX_PLANNED, SECTIONS,
    TOP_LEVEL_KEYS, FieldKind, SweepError, SweepSpec, build_spec, parse_values, spec_from_toml, toml_values,
)  # fmt: skip
from hopper.sweep.worker import SHARD_FLUSH_SECONDS, Task, TaskReport, TrialSummary, run_task
from hopper.sweep.plan import (
    CUDA_PARTICLES_PER_LAUNCH, CampaignOutcome, CampaignPlan, default_batch, launch_slots, plan_campaigns, survey,
)  # fmt: skip
from hopper.sweep.shards import (
    CHECKPOINT_SECONDS, CHECKPOINT_SUFFIX, MergeStats, checkpoint_keys, list_checkpoints, list_shards, merge_shards,
    read_checkpoint, shard_folder, write_checkpoint,
)  # fmt: skip
from hopper.sweep.executors import EXECUTORS, resolve_executor
from hopper.sweep.runner import SweepSummary, check_outputs, run_sweep
from hopper.sweep.condition import run_condition, run_trial_list

__all__ = [
    "AXIS_LABELS", "CHECKPOINT_SECONDS", "CHECKPOINT_SUFFIX", "CLI_FIELDS", "CUDA_PARTICLES_PER_LAUNCH", "EXECUTORS",
    "FIELD_KINDS", "GRID_FIELDS", "MAX_AXIS_VALUES", "MAX_CAMPAIGN_SEED", "MAX_PLANNED", "MAX_TRIALS", "SECTIONS",
    "SEED_DERIVATION", "SHARD_FLUSH_SECONDS", "TOP_LEVEL_KEYS", "CampaignOutcome", "CampaignPlan", "FieldKind",
    "MergeStats", "SweepError", "SweepSpec", "SweepSummary", "Task", "TaskReport", "TrialSummary", "build_spec",
    "check_outputs", "checkpoint_keys", "condition_base_seed", "condition_seeds", "default_batch", "launch_slots",
    "list_checkpoints", "list_shards", "merge_shards", "parse_values", "plan_campaigns", "read_checkpoint", "resolve_executor",
    "run_condition", "run_sweep", "run_task", "run_trial_list", "shard_folder", "spec_from_toml", "survey",
    "toml_values", "trial_seed", "write_checkpoint",
]  # fmt: skip


# -- the Python API's hopper.sweep(...) -----------------------------------------

import sys  # noqa: E402  (here, beside their only use)
import types  # noqa: E402
from typing import Any  # noqa: E402


class _CallableModule(types.ModuleType):
    """This package, callable: ``hopper.sweep(w_over_d=..., g=..., ...)`` is
    :func:`hopper.api.sweep` (the Python API), ``hopper.sweep.run_sweep`` etc. as
    usual.  The package attribute ``hopper.sweep`` is this module once imported, so
    the API's function of that name lives here."""

    def __call__(self, *args: Any, **kwargs: Any):
        from hopper.api import sweep

        return sweep(*args, **kwargs)


sys.modules[__name__].__class__ = _CallableModule
