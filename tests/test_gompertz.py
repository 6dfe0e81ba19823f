"""Censored Gompertz fits, profile intervals, KS bootstrap, and the hazard table."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import stats

from hopper.analysis.gompertz import (
    fit_gompertz,
    integrated_unit_hazard,
    ks_bootstrap,
    ks_distance,
    likelihood_ratio_test,
    sample_counts,
)
from hopper.analysis.hazard import hazard_table
from hopper.analysis.stats import FitError

# The paper's Fig. 5 fit at w/d = 1.6, g/F0 = 1e-2 (P_clog ~ 0.87).
N0 = 800
B_TRUE, H0_TRUE = 0.0067, 0.014
LAM0_TRUE = H0_TRUE * math.exp(-N0 * B_TRUE)
ETA_TRUE = LAM0_TRUE / B_TRUE


def _limits(rng, m, timeout_fraction=0.1):
    """Censoring limits: N0, except a fraction of 'timeouts' stopped early."""
    limit = np.full(m, float(N0))
    early = rng.random(m) < timeout_fraction
    limit[early] = rng.uniform(200, N0, early.sum()).round()
    return limit


def _continuous_draw(rng, limit, lam0=LAM0_TRUE, b=B_TRUE):
    """Continuous Gompertz draws (scipy.stats.gompertz), censored at `limit`."""
    n = stats.gompertz.rvs(lam0 / b, scale=1 / b, size=limit.shape, random_state=rng)
    clogged = n < limit
    return np.where(clogged, n, limit), clogged


def test_model_functions_agree_with_scipy_gompertz():
    fit = fit_gompertz(*_continuous_draw(np.random.default_rng(0), np.full(400, float(N0))), N0)
    n = np.linspace(0, N0, 17)
    dist = stats.gompertz(fit.eta, scale=1 / fit.b)
    assert fit.cdf(n) == pytest.approx(dist.cdf(n), rel=1e-10, abs=1e-15)
    assert fit.pdf(n) == pytest.approx(dist.pdf(n), rel=1e-10)
    assert fit.h0 == pytest.approx(fit.eta * fit.b * math.exp(N0 * fit.b), rel=1e-12)
    assert fit.p_clog == pytest.approx(dist.cdf(N0), rel=1e-12)
    assert integrated_unit_hazard(np.array([0.0, 5.0]), 0.0) == pytest.approx([0.0, 5.0])
    # hazard over the next 50: 1 - S(n + 50)/S(n), n = N0 - N
    N = np.array([800.0, 400.0, 50.0])
    want = 1 - dist.sf(N0 - N + 50) / dist.sf(N0 - N)
    assert fit.clog_probability_next(N, 50) == pytest.approx(want, rel=1e-9)


def test_censored_mle_agrees_with_scipy_censored_fit():
    rng = np.random.default_rng(11)
    limit = _limits(rng, 300)
    n, clogged = _continuous_draw(rng, limit)
    fit = fit_gompertz(n, clogged, N0)
    data = stats.CensoredData(uncensored=n[clogged], right=n[~clogged])
    # scipy needs good starting values (here: 30% off) and a fixed loc
    c, loc, scale = stats.gompertz.fit(data, 1.3 * fit.eta, floc=0, scale=0.7 / fit.b)
    assert loc == 0
    assert c == pytest.approx(fit.eta, rel=2e-3)
    assert 1 / scale == pytest.approx(fit.b, rel=2e-3)

    def loglik(eta, b):
        dist = stats.gompertz(eta, scale=1 / b)
        return dist.logpdf(n[clogged]).sum() + dist.logsf(n[~clogged]).sum()

    assert fit.loglik == pytest.approx(loglik(fit.eta, fit.b), rel=1e-10)
    assert fit.loglik >= loglik(c, 1 / scale) - 1e-7


def test_estimates_recover_the_truth_within_their_intervals():
    rng = np.random.default_rng(3)
    limit = _limits(rng, 1500)
    fit = fit_gompertz(*_continuous_draw(rng, limit), N0)
    for value, (lo, hi), truth in ((fit.b, fit.b_ci, B_TRUE), (fit.h0, fit.h0_ci, H0_TRUE), (fit.eta, fit.eta_ci, ETA_TRUE)):
        assert lo < value < hi
        assert lo < truth < hi
    assert fit.n_clogged + fit.n_censored == 1500 and not fit.b_at_bound


@pytest.mark.slow
def test_profile_intervals_cover_the_truth_90_percent_of_the_time():
    rng = np.random.default_rng(2021)
    reps, m = 200, 150
    hits = np.zeros(3)
    for _ in range(reps):
        fit = fit_gompertz(*_continuous_draw(rng, _limits(rng, m)), N0, level=0.90)
        for i, (ci, truth) in enumerate(((fit.b_ci, B_TRUE), (fit.h0_ci, H0_TRUE), (fit.eta_ci, ETA_TRUE))):
            hits[i] += ci[0] <= truth <= ci[1]
    coverage = hits / reps
    assert np.all(np.abs(coverage - 0.90) < 0.06), coverage


def test_profile_interval_is_the_likelihood_ratio_set():
    """At the interval ends the profile deviance equals chi^2_1(0.9)."""
    rng = np.random.default_rng(8)
    n, clogged = _continuous_draw(rng, np.full(200, float(N0)))
    fit = fit_gompertz(n, clogged, N0)
    q = stats.chi2.ppf(0.9, 1)
    for b_end in fit.b_ci:
        lam0 = clogged.sum() / integrated_unit_hazard(n, b_end).sum()  # profile MLE of lambda0
        ll = np.log(lam0) * clogged.sum() + b_end * n[clogged].sum() - lam0 * integrated_unit_hazard(n, b_end).sum()
        assert 2 * (fit.loglik - ll) == pytest.approx(q, rel=1e-6)


def test_constant_and_falling_hazards_are_fitted():
    """b = 0 (exponential) and b < 0 lie inside the family the fit searches;
    eta is reported only for b > 0."""
    rng = np.random.default_rng(4)
    limit = np.full(800, float(N0))
    n, clogged = sample_counts(2e-3, 0.0, limit, rng)
    flat = fit_gompertz(n, clogged, N0)
    assert flat.b_ci[0] < 0 < flat.b_ci[1]
    assert flat.lambda0 == pytest.approx(2e-3, rel=0.15)
    if flat.b > 0:
        assert flat.eta_ci[1] == math.inf  # eta -> inf as b -> 0 is not excluded
    n, clogged = sample_counts(5e-3, -4e-3, limit, rng)
    falling = fit_gompertz(n, clogged, N0)
    assert falling.b_ci[1] < 0 and math.isnan(falling.eta)


def test_fit_refuses_hopeless_data():
    with pytest.raises(FitError, match="no clogs"):
        fit_gompertz(np.full(5, 800.0), np.zeros(5, bool), N0)
    with pytest.raises(FitError, match="no trials"):
        fit_gompertz(np.zeros(0), np.zeros(0, bool), N0)
    with pytest.raises(FitError, match="before any particle"):
        fit_gompertz(np.zeros(3), np.ones(3, bool), N0)
    with pytest.raises(FitError, match=r"\[0, N0\]"):
        fit_gompertz(np.array([900.0]), np.ones(1, bool), N0)


def test_sample_counts_are_floored_and_censored():
    rng = np.random.default_rng(5)
    limit = _limits(rng, 2000, timeout_fraction=0.3)
    n, clogged = sample_counts(LAM0_TRUE, B_TRUE, limit, rng)
    assert np.all(n == np.floor(n)) and np.all(n <= limit)
    assert np.all(n[~clogged] == limit[~clogged]) and np.all(n[clogged] < limit[clogged])
    full = limit == N0
    p_model = 1 - math.exp(-LAM0_TRUE * math.expm1(B_TRUE * N0) / B_TRUE)
    assert clogged[full].mean() == pytest.approx(p_model, abs=0.03)


def test_ks_distance_without_timeouts_is_the_full_sample_ecdf_distance():
    rng = np.random.default_rng(6)
    n, clogged = sample_counts(LAM0_TRUE, B_TRUE, np.full(300, float(N0)), rng)
    fit = fit_gompertz(n, clogged, N0)
    # the empirical CDF of all trials (non-clogging mass at N0) against C(n),
    # at both one-sided limits of every step, and after the last clog
    x = np.sort(n[clogged])
    u = np.unique(x)
    right = np.searchsorted(x, u, "right") / n.size
    left = np.searchsorted(x, u, "left") / n.size
    c = fit.cdf(u)
    want = max(np.max(np.abs(right - c)), np.max(np.abs(left - c)), abs(clogged.mean() - fit.p_clog))
    assert ks_distance(fit, n, clogged) == pytest.approx(want, abs=1e-12)


@pytest.mark.slow
def test_ks_bootstrap_p_value_is_uniform_under_the_null():
    rng = np.random.default_rng(77)
    reps, m, n_boot = 60, 120, 49
    p = np.empty(reps)
    for r in range(reps):
        limit = _limits(rng, m)
        n, clogged = sample_counts(LAM0_TRUE, B_TRUE, limit, rng)
        fit = fit_gompertz(n, clogged, N0, intervals=False)
        p[r] = ks_bootstrap(fit, n, clogged, limit, n_boot, rng).ks_p
    assert 0.4 < p.mean() < 0.6
    assert 0.0 <= np.mean(p <= 0.1) <= 0.2
    assert stats.kstest(p, "uniform").pvalue > 0.01


def test_ks_bootstrap_rejects_a_non_gompertz_sample():
    rng = np.random.default_rng(9)
    n = np.concatenate([rng.normal(60, 10, 100).clip(0).round(), rng.normal(700, 10, 100).round(), np.full(50, 800.0)])
    clogged = n < N0
    fit = fit_gompertz(n, clogged, N0, intervals=False)
    res = ks_bootstrap(fit, n, clogged, np.full(n.size, float(N0)), 99, rng)
    assert res.ks_p == pytest.approx(0.01) and res.n_boot == 99 and res.ks_d > 0.1


def test_likelihood_ratio_p_is_uniform_under_the_true_parameters():
    """Wilks: data drawn from (h0, b) give p ~ U(0, 1); the fit's own MLE gives p = 1."""
    rng = np.random.default_rng(7)
    n0, h0, b = 800.0, 0.012, 0.009
    lam0 = h0 * math.exp(-n0 * b)
    ps = []
    for _ in range(300):
        n, clogged = sample_counts(lam0, b, np.full(150, n0), rng)
        fit = fit_gompertz(n, clogged, n0, intervals=False)
        ps.append(likelihood_ratio_test(fit, n, clogged, h0, b)[1])
        assert likelihood_ratio_test(fit, n, clogged, fit.h0, fit.b)[1] == pytest.approx(1.0, abs=1e-6)
    ps = np.array(ps)
    for q in (0.1, 0.5):  # binomial(300, q): 4 standard deviations
        assert abs(np.mean(ps < q) - q) < 4 * math.sqrt(q * (1 - q) / 300)
    # a point far from the truth is rejected
    assert likelihood_ratio_test(fit, n, clogged, 0.04, 0.0055)[1] < 1e-3


# -- hazard -------------------------------------------------------------------------------


def test_hazard_table_by_hand():
    # N0 = 100: clog at n = 10 and 60, one drained (n = 100), one timeout at n = 30
    n = np.array([10, 60, 100, 30])
    clogged = np.array([True, True, False, False])
    first, second = hazard_table(n, clogged, 100, 50)
    assert (first.n_left_start, first.n_left_end, second.n_left_start) == (100, 50, 50)
    assert first.at_risk == 3.5 and first.clogs == 1 and first.probability == pytest.approx(1 / 3.5)
    assert second.at_risk == 2 and second.clogs == 1 and second.probability == 0.5
    assert first.low < first.probability < first.high


def test_hazard_table_matches_the_gompertz_prediction():
    rng = np.random.default_rng(10)
    n, clogged = sample_counts(LAM0_TRUE, B_TRUE, np.full(20000, float(N0)), rng)
    fit = fit_gompertz(n, clogged, N0, intervals=False)
    bins = hazard_table(n, clogged, N0, 50)
    assert len(bins) == 16
    for b in bins:
        pred = fit.clog_probability_next(b.n_left_start, 50)
        assert b.low < pred < b.high or abs(b.probability - pred) < 0.1 * pred


def test_degenerate_sample_with_b_at_its_bound_gives_a_fit_not_a_crash():
    """All clogs at n = 0 but one at n = 1 (a narrow exit): b runs to its lower
    bound, h0 underflows; the fit must still return, with open h0 intervals."""
    from hopper.analysis.gompertz import fit_gompertz

    n = np.array([0.0] * 11 + [1.0])
    fit = fit_gompertz(n, np.ones(12, dtype=bool), 100)
    assert fit.b < 0
    assert fit.h0 == 0.0 and np.isnan(fit.h0_ci).all()  # underflowed: no interval to profile
    assert fit.b_ci[0] < fit.b < fit.b_ci[1]
