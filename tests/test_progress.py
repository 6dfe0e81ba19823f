"""Progress within trials: particles out of each running trial, from the engine's
per-chunk callback (hopper.progress) to the CLI's bar (TrialBar, LogProgress)."""

from __future__ import annotations

import io

import numpy as np
import pytest
from rich.console import Console


def test_trial_meter_reports_running_trials_at_most_every_interval():
    from hopper.kernels.trial_state import CLOGGED, FLOWING, SETTLING
    from hopper.progress import TrialMeter

    now = [0.0]
    seen = []
    meter = TrialMeter([(1.5, 0.01, 0), (1.5, 0.01, 1)], 50, lambda *a: seen.append(a), every=0.5, clock=lambda: now[0])
    meter(np.array([SETTLING, FLOWING], np.int32), np.array([50, 41], np.int32))
    now[0] = 0.2
    meter(np.array([FLOWING, FLOWING], np.int32), np.array([48, 40], np.int32))  # too soon: dropped
    now[0] = 0.6
    meter(np.array([FLOWING, CLOGGED], np.int32), np.array([47, 30], np.int32))  # an ended trial: not reported
    assert seen == [((1.5, 0.01, 0), 0, 50, True), ((1.5, 0.01, 1), 9, 50, False), ((1.5, 0.01, 0), 3, 50, False)]
    now[0] = 1.2
    meter(np.array([FLOWING], np.int32), np.array([45], np.int32), origin=np.array([0]))  # a compacted state
    now[0] = 1.8
    meter(np.array([SETTLING, FLOWING], np.int32), np.array([50, 44], np.int32), origin=np.array([1, 0]))  # refilled
    assert seen[3:] == [((1.5, 0.01, 0), 5, 50, False), ((1.5, 0.01, 1), 0, 50, True), ((1.5, 0.01, 0), 6, 50, False)]


def test_trial_bar_counts_particles_out_in_its_progress_and_time_left():
    from hopper.cli.common import LogProgress, TrialBar

    now = [0.0]
    out = io.StringIO()
    log = LogProgress(Console(file=out, width=200), every=60.0, clock=lambda: now[0])
    bar = TrialBar(log, "sim", 4)
    now[0] = 30.0
    bar.in_trial((1.5, 0.01, 0), 0, 100, True)
    now[0] = 61.0
    bar.in_trial((1.5, 0.01, 1), 50, 100, False)  # half of one trial in 61 s: 3.5 more in 427 s
    now[0] = 70.0
    bar.ended([(1.5, 0.01, 1)])
    bar.in_trial((1.5, 0.01, 1), 60, 100, False)  # late, after its end: ignored
    assert bar.running == {(1.5, 0.01, 0): (0, 100, True)}
    now[0] = 200.0
    bar.ended([(1.5, 0.01, 0), (1.5, 0.01, 2), (1.5, 0.01, 3)])
    bar.ended([])  # completion is reported once
    assert out.getvalue().splitlines() == [
        "sim: 0/4 trials (1 flowing: 50/100 out, 1 settling), 0:01:01 elapsed, ~0:07:07 left",
        "sim: 4/4 trials, 0:03:20 elapsed",
    ]


@pytest.mark.parametrize("workers", [1, 2])
def test_run_campaign_reports_particles_out_while_trials_run(tmp_path, monkeypatch, workers):
    """In-process and from worker processes: each trial's particles out, never
    decreasing, within [0, N], for the trials of the run only."""
    import hopper.progress
    from hopper.campaign import run_campaign
    from hopper.cli.sim import build_config
    from hopper.engine import TrialSpec

    monkeypatch.setattr(hopper.progress, "REPORT_SECONDS", 0.0)  # in this process; workers report every 0.5 s
    cfg = build_config("paper", 30, 3.0, 0.05, None, "lagged", None, None, None, None, 8.0)
    specs = [TrialSpec(3.0, 0.05, s) for s in (0, 1)]
    seen: dict = {}
    summary = run_campaign(
        cfg,
        specs,
        "cpu",
        workers=workers,
        provenance_info={"test": 1},
        on_progress=lambda key, n, n0, settling: seen.setdefault(key, []).append((n, n0, settling)),
    )
    assert set(seen) <= {(3.0, 0.05, 0), (3.0, 0.05, 1)} and seen
    for key, reports in seen.items():
        outs = [n for n, _, _ in reports]
        assert outs == sorted(outs) and 0 <= outs[0] and outs[-1] <= 30
        assert all(n0 == 30 for _, n0, _ in reports)
        result = next(r for r in summary.results if (r.w_over_d, r.g, r.seed) == key)
        assert outs[-1] <= result.n_out
