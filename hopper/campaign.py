"""The campaign layer: what every archived result passes through, and what records it.

Runs are made by :mod:`hopper.sweep` (`hopper sweep`: :func:`hopper.sweep.run_sweep`;
`hopper sim`: :func:`hopper.sweep.run_condition`, a one-point sweep); this module
holds what they share with the rest of hopper:

- :func:`archivable`: every result the engine returns passes through it before it
  is archived (a worker's shard) or compared with an archived one (`hopper verify`);
- :func:`provenance` and :func:`git_commit`: where and how trials were made;
- :func:`run_campaign`: given trials (explicit seeds) through the same runner.
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import os
import platform
import subprocess
import sys
import tempfile
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Callable, Collection, Sequence

import numpy as np

import hopper
from hopper.config import SimConfig
from hopper.outcomes import CLOGGED, TrialResult


def archivable(results: Sequence[TrialResult], config: SimConfig) -> list[TrialResult]:
    """The engine's results of one launch, as they are archived: the one place
    where the campaign layer completes a result before it is written to a shard
    (:mod:`hopper.sweep.worker`; merges copy archived results as they are) or
    compared with an archived one (:mod:`hopper.verify`).

    config: the launch's base configuration; each result carries its own
    condition (``config.with_condition(r.w_over_d, r.g)`` is the one it ran with).
    Unstable results pass too (they are reported, never archived).

    A clogged trial gets its clogging arch (:func:`hopper.arch.find_arch` on its
    final state), which the engine does not look for; where it ran on past the
    check at which the clog certificate held, arch_certified says whether the arch
    of the state then was already that arch (kernels/clog_certificate.py).
    """
    from hopper.arch import find_arch
    from hopper.scene import HopperGeometry

    out = []
    for r in results:
        if r.outcome == CLOGGED and len(r.arch_ids) == 0:
            scene = config.with_condition(w_over_d=r.w_over_d).scene
            geometry = HopperGeometry.from_scene(scene)
            r = replace(r, arch_ids=find_arch(r.final_positions, r.final_radii, r.final_ids, geometry))
            if len(r.certified_ids):
                # a particle that left after the check already makes it a mismatch
                same = np.array_equal(r.certified_ids, r.final_ids)
                then = find_arch(r.certified_positions, r.final_radii, r.final_ids, geometry) if same else None
                r = replace(r, arch_certified=int(same and np.array_equal(then, r.arch_ids)))
        out.append(r)
    return out


@dataclass
class CampaignSummary:
    """What a run produced: archived trials, failures, cost."""

    results: list[TrialResult] = field(default_factory=list)
    """The archived trials (when kept), by seed."""
    failures: list = field(default_factory=list)
    """Trials stopped as unstable (:class:`hopper.sweep.TrialSummary`: condition, seed, message)."""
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
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no"], cwd=here, capture_output=True, text=True, timeout=5
        )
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


def read_results(path: str | os.PathLike, keys: Collection[tuple[float, float, int]]) -> list[TrialResult]:
    """The archived trials (w/d, g, seed) `keys` of an archive, by seed."""
    from hopper.archive import open_archive

    campaign = open_archive(path)
    t = campaign.trials
    wanted = set(keys)
    rows = [k for k, key in enumerate(zip(t["w_over_d"].tolist(), t["g"].tolist(), t["seed"].tolist())) if key in wanted]
    return sorted((campaign.result(k) for k in rows), key=lambda r: (r.seed, r.w_over_d, r.g))


def run_campaign(
    config: SimConfig,
    specs: Collection,
    device: str = "cpu",
    workers: int = 1,
    batch_size: int | None = None,
    archive_path: str | os.PathLike | None = None,
    provenance_info: dict | None = None,
    on_trials_done: Callable[[list], None] | None = None,
    save_every: int | None = None,
    keep_results: bool = True,
    on_progress: Callable[[tuple[float, float, int], int, int, bool], None] | None = None,
) -> CampaignSummary:
    """Run the trials `specs` (:class:`hopper.engine.TrialSpec`: condition and
    seed) through the sweep's runner (:func:`hopper.sweep.run_trial_list`: tasks,
    workers, shards) and append them to `archive_path` (None: a temporary
    archive, read back and removed).

    provenance_info: recorded with every append.  on_trials_done(trials): the
    :class:`hopper.sweep.TrialSummary` of trials as they end (unstable ones
    included).  keep_results: return the archived TrialResults in the summary's
    `results`.  on_progress: a :data:`hopper.progress.ProgressSink`.
    Unstable trials are never archived; they are returned in `failures`.
    """
    from hopper.sweep import run_trial_list

    keys = [(float(s.w_over_d), float(s.g), int(s.seed)) for s in specs]
    with tempfile.TemporaryDirectory(prefix="hopper-") if archive_path is None else contextlib.nullcontext() as tmp:
        path = Path(tmp) / "trials.h5" if archive_path is None else Path(archive_path)

        def report(rep) -> None:
            if on_trials_done is not None:
                on_trials_done(rep.trials + rep.failures)

        sweep = run_trial_list(config, path, keys, device=device, workers=max(1, min(workers, len(keys))),
                               batch=batch_size, save_every=save_every, provenance=provenance_info, on_report=report,
                               on_progress=on_progress)  # fmt: skip
        ran = {(t.w_over_d, t.g, t.seed) for t in sweep.campaigns[0].trials}
        results = read_results(path, ran) if keep_results and ran else []
    return CampaignSummary(results, list(sweep.failures), sweep.wall_time, sweep.particle_steps)
