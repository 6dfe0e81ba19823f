"""`hopper sim` as a one-point sweep: trials of one condition appended to a shared archive.

:func:`run_condition` runs through the sweep's machinery (tasks, workers, shards,
merges, checkpoints, :func:`hopper.sweep.runner.drive`), with two differences
that come from appending to an archive other runs may be appending to as well:

- it holds the archive's run lock *shared* (a sweep holds it exclusively), and
  its shards and checkpoints carry its run id, so that it merges only its own
  and those of runs that died (:func:`hopper.sweep.shards.owner_of`);
- its trials are not a fixed plan: it takes the next free k of its condition a
  task at a time (:class:`hopper.claims.SeedClaims`), skipping those the archive
  holds and those live runs have taken, with the archive's own seed scheme
  (:func:`hopper.seeds.archive_seed_scheme`).  ``resume=True`` makes ``trials``
  the condition's total: only the k < trials the archive lacks run.

What a killed run left (its shards, its checkpoints) is picked up by the next
run on the archive, `hopper sim` or `hopper sweep --resume`: the shards are
merged, and a checkpointed trial continues from its checkpoint when its k is
taken again, which is next, as it is the lowest free one.

:func:`run_trial_list` runs given trials (explicit seeds) into an archive it
holds alone, for callers that choose the seeds themselves.
"""

from __future__ import annotations

import contextlib
import os
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from hopper.config import ConfigError, SimConfig
from hopper.seeds import MAX_SEED, OFFSET_DERIVATION, SeedScheme, archive_seed_scheme
from hopper.sweep import executors, shards
from hopper.sweep.plan import (
    CampaignOutcome, CampaignPlan, Key, TaskMaker, claimed_tasks, grid_tasks, task_size, task_slots,
)  # fmt: skip
from hopper.sweep.runner import SweepSummary, Target, archive_keys, check_run_args, client_provenance, drive, placement
from hopper.sweep.worker import TaskReport


def _open_archive(plan: CampaignPlan, seed: int | None, trials: int, client_prov: dict[str, Any]) -> SeedScheme:
    """Create the archive (empty, recording the seed scheme) or check its
    configuration; returns the scheme its trials take (the archive's own)."""
    from hopper.archive import append_trials, open_archive

    path = plan.path
    if not path.exists():
        new = archive_seed_scheme(path, [], 0, seed)
        append_trials(path, plan.config, [], {**client_prov, **new.provenance()})
    else:
        append_trials(path, plan.config, [], client_prov)  # the configuration must match (nothing is written)
    campaign = open_archive(path)  # another run may have created it first: its record counts
    scheme = archive_seed_scheme(path, campaign.appends, campaign.n_trials, seed)
    if scheme.derivation == OFFSET_DERIVATION and scheme.campaign_seed > MAX_SEED - trials:
        raise ConfigError(f"--seed must be a non-negative integer below 2**63 - trials, got {scheme.campaign_seed}")
    return scheme


class _Leftovers:
    """What runs that died left in the shard folder: their shards, merged into
    the archive when found (``on_leftovers`` of the claims), and their checkpoints,
    which this run continues trials from (keys read once per file version)."""

    def __init__(self, target: Target, summary: SweepSummary):
        self.target, self.summary = target, summary
        self._keys: dict[tuple[str, int], set[Key]] = {}

    def merge(self, live: set[str]) -> None:
        folder = self.target.folder
        stats = shards.merge_shards(self.target.plan.path, self.target.plan.config,
                                    [p for p in shards.list_shards(folder) if shards.owner_of(p) not in live])  # fmt: skip
        self.target.outcome.duplicates += stats.duplicates
        self.target.outcome.bad_shards.extend(stats.bad)
        self.summary.merge_seconds += stats.seconds

    def checkpoints(self, live: set[str]) -> dict[str, set[Key]]:
        held = {}
        for path in shards.list_checkpoints(self.target.folder):
            if shards.owner_of(path) in live:
                continue
            with contextlib.suppress(OSError):
                version = (str(path), os.stat(path).st_mtime_ns)
                if version not in self._keys:
                    self._keys[version] = set(shards.checkpoint_keys(path))
                held[str(path)] = self._keys[version]
        return held


def run_condition(
    config: SimConfig,
    out: str | os.PathLike,
    *,
    trials: int,
    seed: int | None = None,
    resume: bool = False,
    device: str = "cpu",
    devices: Sequence[str] = (),
    workers: int = 1,
    batch: int | None = None,
    save_every: int | None = None,
    command_line: str = "",
    merge_factor: float = 20.0,
    on_start: Callable[[], None] | None = None,
    on_report: Callable[[TaskReport], None] | None = None,
    on_progress=None,
) -> SweepSummary:
    """Run `trials` trials of `config`'s condition and append them to the archive
    `out` (created if missing); see the module docstring.

    seed: the campaign seed (None: the archive's, 0 for a new one).
    resume: `trials` is the condition's total; run only the missing k < trials.
    batch: trials per task; on CUDA trials per launch [:func:`hopper.sweep.plan.task_size`].
    devices: several devices, one worker process each (instead of `device` and `workers`).
    save_every: store frames every this many steps (such trials do not checkpoint).
    on_start(): called once the archive is checked, before any trial runs;
    on_report(report) as each task ends; on_progress: a
    :data:`hopper.progress.ProgressSink`.

    Returns a SweepSummary of one campaign, whose ``trials`` are those run now.
    Raises ConfigError, SweepError, ArchiveError (one line).
    """
    from hopper.claims import SeedClaims

    device, devices, workers, executor = placement(device, tuple(devices), workers, batch, "auto", None)
    path = Path(out)
    w, g = config.scene.w_over_d, config.physics.g
    plan = CampaignPlan(path, config, {}, ((w, g),))
    folder = shards.shard_folder(path)
    t0 = time.perf_counter()
    summary = SweepSummary(executor=executor, provenance=client_provenance(device, config.numerics.precision, command_line))
    with contextlib.ExitStack() as stack:
        stack.enter_context(shards.holding_run_lock(folder, path, shared=True))
        scheme = _open_archive(plan, seed, trials, summary.provenance)
        target = Target(plan, folder, CampaignOutcome(plan, 0, 0), present=None)
        leftovers = _Leftovers(target, summary)
        claims = stack.enter_context(SeedClaims(folder, path, (w, g), lambda k: scheme.seed(w, g, k), trials,
                                                below=trials if resume else None, on_leftovers=leftovers.merge))  # fmt: skip
        target.owner, target.on_merged, target.live_runs = claims.run_id, claims.archived, claims.live_runs
        run_prov = {"command_line": command_line, **scheme.provenance(), "executor": executor,
                    **({"devices": ",".join(devices)} if devices else {})}  # fmt: skip
        make = TaskMaker(0, config.to_json(), device, str(folder), run_prov, owner=claims.run_id, save_every=save_every,
                         slots=task_slots(device, batch, devices))  # fmt: skip
        size = task_size(device, trials, config.scene.n_particles, batch, executor, save_every is not None, devices)
        checkpoints = (
            (lambda: {}) if save_every is not None else (lambda: leftovers.checkpoints(claims.live_runs() | {claims.run_id}))
        )
        if on_start is not None:
            on_start()
        drive([target], claimed_tasks(make, claims, size, checkpoints), summary, executor=executor, workers=workers,
              merge_factor=merge_factor, on_report=on_report, on_progress=on_progress, devices=devices)  # fmt: skip
        target.outcome.planned = claims.given - len(summary.failures)
        target.outcome.present_after = len({(t.w_over_d, t.g, t.seed) for t in target.outcome.trials} & archive_keys(path))
    summary.campaigns = [target.outcome]
    summary.wall_time = time.perf_counter() - t0
    return summary


def run_trial_list(
    config: SimConfig,
    out: str | os.PathLike,
    keys: Sequence[Key],
    *,
    device: str = "cpu",
    workers: int = 1,
    batch: int | None = None,
    save_every: int | None = None,
    provenance: dict[str, Any] | None = None,
    on_report: Callable[[TaskReport], None] | None = None,
    on_progress=None,
) -> SweepSummary:
    """Run the trials (w/d, g, seed) `keys` of `config` and append them to `out`,
    holding it alone (as a sweep does): for callers that choose the seeds.
    ``provenance`` is recorded with every append (over the run's own)."""
    from hopper.engine import resolve_device
    from hopper.warp_setup import init_warp

    init_warp()
    resolve_device(device)
    check_run_args(device, workers, batch)
    executor = executors.resolve_executor("auto", device, workers, None)
    path = Path(out)
    plan = CampaignPlan(path, config, {}, tuple(dict.fromkeys((k[0], k[1]) for k in keys)))
    folder = shards.shard_folder(path)
    t0 = time.perf_counter()
    summary = SweepSummary(executor=executor, provenance=client_provenance(device, config.numerics.precision, ""))
    extra = dict(provenance or {})
    with shards.holding_run_lock(folder, path):
        from hopper.archive import append_trials

        append_trials(path, config, [], {**summary.provenance, **extra})
        target = Target(plan, folder, CampaignOutcome(plan, len(keys), 0), present=archive_keys(path))
        make = TaskMaker(0, config.to_json(), device, str(folder), {"executor": executor, **extra}, save_every=save_every,
                         slots=task_slots(device, batch))  # fmt: skip
        size = task_size(device, len(keys), config.scene.n_particles, batch, executor, frames=save_every is not None)
        drive([target], grid_tasks(make, list(keys), size, {}), summary, executor=executor, workers=workers,
              on_report=on_report, on_progress=on_progress)  # fmt: skip
        target.outcome.present_after = len(set(map(tuple, keys)) & archive_keys(path))
    summary.campaigns = [target.outcome]
    summary.wall_time = time.perf_counter() - t0
    return summary
