"""Discharge rates (hopper/analysis/discharge.py) on constructed exits."""

import numpy as np
import pytest

from hopper.analysis.discharge import pooled_rate, window_from_counts, window_from_exit_times


def test_a_steady_outflow_gives_its_rate_from_exit_times_and_from_counts():
    n0, q = 100, 0.04  # one particle every 25 time units
    exits = (np.arange(n0) + 1) / q
    out, span = window_from_exit_times(exits, n0)
    assert out == 60 and span == pytest.approx(60 / q)
    times = np.arange(0, 3000, 7.0)  # frames every 7 time units
    counts = n0 - np.floor(times * q)
    out2, span2 = window_from_counts(times, counts, n0)
    assert out2 / span2 == pytest.approx(q, rel=1e-2)


def test_a_trial_that_clogs_before_the_window_ends_has_no_rate():
    exits = np.full(100, np.nan)
    exits[:50] = np.arange(50) + 1.0  # clogged with 50 left: never below 30 %
    assert window_from_exit_times(exits, 100) is None
    assert window_from_counts(np.arange(60.0), np.maximum(100 - np.arange(60), 50), 100) is None


def test_pooled_rate_is_the_ratio_estimator_with_its_standard_error():
    rng = np.random.default_rng(1)
    spans = rng.uniform(900, 1100, 400)
    windows = [(60.0, s) for s in spans]
    r = pooled_rate(windows + [None])
    assert r.trials == 400 and r.rate == pytest.approx(60 * 400 / spans.sum())
    # delta method: se(Q) ~ Q sd(span) / (mean(span) sqrt(n))
    expected = r.rate * spans.std(ddof=1) / spans.mean() / np.sqrt(400)
    assert r.se == pytest.approx(expected, rel=0.05)
    assert np.isnan(pooled_rate([None]).rate) and np.isnan(pooled_rate([(60.0, 1000.0)]).se)
