"""Binomial statistics (Wilson intervals, sigmoid MLE) and softness conventions."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import optimize, stats

from hopper.analysis import reference
from hopper.analysis.softness import (
    experimental_softness,
    hertz_delta_over_d,
    simulation_delta_over_d,
    wall_delta_over_d,
)
from hopper.analysis.stats import FitError, fit_sigmoid, sigmoid, wilson_interval

# -- Wilson ----------------------------------------------------------------------------


@pytest.mark.parametrize("k,n", [(0, 10), (3, 10), (10, 10), (57, 200)])
def test_wilson_matches_the_score_formula(k, n):
    z = stats.norm.ppf(0.975)
    centre = (k + z**2 / 2) / (n + z**2)
    half = z / (n + z**2) * math.sqrt(k * (n - k) / n + z**2 / 4)
    lo, hi = wilson_interval(k, n)
    assert lo == pytest.approx(max(0.0, centre - half), abs=1e-12)
    assert hi == pytest.approx(min(1.0, centre + half), abs=1e-12)


def test_wilson_of_no_trials_is_nan():
    assert all(math.isnan(v) for v in wilson_interval(0, 0))


# -- sigmoid ----------------------------------------------------------------------------

X = np.linspace(1.4, 2.2, 9)
A_TRUE, S_TRUE = 1.8, 0.15


def _draw(rng, n=30):
    n_arr = np.full(X.size, n)
    return rng.binomial(n_arr, sigmoid(X, A_TRUE, S_TRUE)), n_arr


def test_sigmoid_recovers_truth_and_matches_a_direct_fit():
    rng = np.random.default_rng(1)
    k, n = _draw(rng, n=200)
    fit = fit_sigmoid(X, k, n)
    assert abs(fit.a - A_TRUE) < 3 * fit.a_se
    assert abs(fit.s - S_TRUE) < 3 * fit.s_se

    # The same likelihood maximised directly in (a, s), with a numerical
    # Hessian: same estimates, and the delta-method errors equal the inverse
    # observed information in (a, s) (invariance at the MLE).
    def nll(p):
        q = np.clip(sigmoid(X, p[0], p[1]), 1e-300, 1 - 1e-16)
        return -np.sum(k * np.log(q) + (n - k) * np.log1p(-q))

    direct = optimize.minimize(nll, [1.7, 0.2], method="Nelder-Mead", options={"xatol": 1e-9, "fatol": 1e-12})
    assert direct.x == pytest.approx([fit.a, fit.s], rel=1e-5)
    h = np.zeros((2, 2))
    eps = np.array([1e-4, 1e-5])
    for i in range(2):
        for j in range(2):
            ei, ej = np.eye(2)[i] * eps[i], np.eye(2)[j] * eps[j]
            p = np.array([fit.a, fit.s])
            h[i, j] = (nll(p + ei + ej) - nll(p + ei - ej) - nll(p - ei + ej) + nll(p - ei - ej)) / (4 * eps[i] * eps[j])
    cov = np.linalg.inv(h)
    assert math.sqrt(cov[0, 0]) == pytest.approx(fit.a_se, rel=1e-3)
    assert math.sqrt(cov[1, 1]) == pytest.approx(fit.s_se, rel=1e-3)
    assert cov[0, 1] == pytest.approx(fit.cov_as, rel=1e-2, abs=1e-8)
    assert fit.n_trials == n.sum() and fit.n_points == X.size
    assert fit.deviance >= 0


def test_sigmoid_intervals_cover_the_truth():
    """90% Wald intervals (estimate +- 1.645 se) cover a and s ~90% of the time."""
    rng = np.random.default_rng(2024)
    z = stats.norm.ppf(0.95)
    reps, hits_a, hits_s = 300, 0, 0
    for _ in range(reps):
        k, n = _draw(rng)
        fit = fit_sigmoid(X, k, n)
        hits_a += abs(fit.a - A_TRUE) <= z * fit.a_se
        hits_s += abs(fit.s - S_TRUE) <= z * fit.s_se
    assert abs(hits_a / reps - 0.90) < 0.05
    assert abs(hits_s / reps - 0.90) < 0.05


def test_sigmoid_in_ln_g_and_rising_curves():
    """The fit is in any x: a curve rising with x has s < 0."""
    rng = np.random.default_rng(5)
    x = np.log(np.geomspace(1e-4, 3e-2, 7))
    a, s = math.log(3e-3), -0.5
    n = np.full(x.size, 400)
    fit = fit_sigmoid(x, rng.binomial(n, sigmoid(x, a, s)), n)
    assert fit.a == pytest.approx(a, abs=4 * fit.a_se)
    assert fit.s == pytest.approx(s, abs=4 * fit.s_se) and fit.s < 0
    assert fit.predict(np.array([a]))[0] == pytest.approx(0.5, abs=0.1)


@pytest.mark.parametrize(
    "x,k,n,message",
    [
        ([1.0, 1.0], [1, 2], [4, 4], "two conditions"),
        ([1.0, 2.0], [0, 0], [4, 4], "no clogs"),
        ([1.0, 2.0], [4, 4], [4, 4], "always clogged"),
        ([1.0, 2.0, 3.0], [4, 2, 0], [4, 4, 4], "separated"),
        ([1.0, 2.0, 3.0], [4, 0, 0], [4, 4, 4], "separated"),
        ([1.0, 2.0], [2, 2], [4, 4], "does not change"),
    ],
)
def test_sigmoid_refuses_data_without_a_finite_mle(x, k, n, message):
    with pytest.raises(FitError, match=message):
        fit_sigmoid(np.array(x), np.array(k), np.array(n))


def test_sigmoid_centre_needs_a_slope_beyond_its_noise():
    """Two g at which 1 of 24 and 1 of 28 trials clog (800 particles, w/d 3.4): the
    slope is 0.1 standard errors from 0 and the centre is refused, not reported as
    6e5 +- 1e8; the same two x with P_clog 2/24 and 20/24 give a centre between them."""
    x = np.log([3e-4, 1e-4])
    with pytest.raises(FitError, match="within its noise"):
        fit_sigmoid(x, np.array([1, 1]), np.array([24, 28]))
    fit = fit_sigmoid(x, np.array([2, 20]), np.array([24, 24]))
    assert x.min() < fit.a < x.max()


def test_flat_p_clog_is_refused_about_95_percent_of_the_time():
    """With a P_clog that truly does not change with x, the slope's Wald z exceeds
    1.96 in ~5 % of draws, so ~95 % of fits are refused (the criterion's calibration)."""
    rng = np.random.default_rng(77)
    x, n = np.array([2.4, 2.6, 2.8, 3.0]), np.full(4, 60)
    refused, reps = 0, 400
    for _ in range(reps):
        k = rng.binomial(n, 0.3)
        try:
            fit_sigmoid(x, k, n)
        except FitError:
            refused += 1
    assert abs(refused / reps - 0.95) < 0.03


# -- softness ----------------------------------------------------------------------------


def test_simulation_softness_convention():
    g = np.array([1e-4, 1e-2])
    assert simulation_delta_over_d(g) == pytest.approx(2 * g)
    # literal wall balance: overlap delta = g R^3/F0 with R = 1, d = 2
    assert wall_delta_over_d(g) == pytest.approx(g / 2)
    assert simulation_delta_over_d(g) == pytest.approx(4 * wall_delta_over_d(g))
    # the paper's 2g/F0 is the pair overlap over <R>: F0 (1 - r/2R) = rho g R^2 at R = 1
    r = 2 * (1 - g / 1.0)
    assert (2 - r) / 1.0 == pytest.approx(simulation_delta_over_d(g))


def test_hertz_softness_balances_the_weight():
    d, E, rho, theta = 13.8e-3, 54.0e3, 1000.0, 50.0
    delta = hertz_delta_over_d(d, E, rho, theta) * d
    hertz_force = 4 / 3 * E * math.sqrt(d / 2) * delta**1.5
    weight = rho * math.pi / 6 * d**3 * 9.80665 * math.sin(math.radians(theta))
    assert hertz_force == pytest.approx(weight, rel=1e-12)


def test_experimental_softness_table():
    rows = experimental_softness(reference.load())
    assert len(rows) == 4 * 5
    by = {(r.particle, r.theta_deg): r.delta_over_d for r in rows}
    # soft hydrogels near 1e-2, glass near 1e-6 (paper: glass extends delta/d by two decades)
    assert 5e-3 < by[("large hydrogel", 90.0)] < 2e-2
    assert 1e-7 < by[("glass", 10.0)] < by[("glass", 90.0)] < 1e-5
    # delta ~ (sin theta)^(2/3)
    ratio = by[("silicone rubber", 10.0)] / by[("silicone rubber", 90.0)]
    assert ratio == pytest.approx(math.sin(math.radians(10)) ** (2 / 3), rel=1e-12)


def test_reference_data_cites_the_paper():
    ref = reference.load()
    assert "044909" in ref["source"]["citation"] and ref["source"]["arxiv"] == "2104.01698"
    for key, entry in ref.items():
        if key != "source":
            assert entry["where"], key
    assert [r["g_centre"] for r in ref["fig3b_sigmoid_in_ln_g"]["rows"]] == [1.1e-3, 2.8e-3, 6.7e-3, 1.2e-2, 1.8e-2]
    assert [r["trials"] for r in ref["fig5_gompertz"]["rows"]] == [1579, 1697, 1454]


def test_sigmoid_goodness_of_fit_flags_overdispersed_points_and_scales_the_centre_error():
    """Points scattered far beyond binomial noise about a sigmoid: the deviance
    rejects the fit (chi^2 with m - 2 dof), and the quasi-binomial centre error is
    a_se sqrt(X^2 / dof); points drawn from the sigmoid itself pass."""
    import math

    from scipy import stats as sps

    from hopper.analysis.stats import fit_sigmoid, sigmoid

    x = np.linspace(1.0, 2.4, 8)
    n = np.full(8, 400)
    p = sigmoid(x, 1.7, 0.15)
    rng = np.random.default_rng(5)
    good = fit_sigmoid(x, rng.binomial(n, p), n)
    assert good.dof == 6 and not good.poor and good.a_se_quasi == good.a_se
    assert good.deviance_p == pytest.approx(sps.chi2.sf(good.deviance, 6))
    jitter = np.clip(p + np.array([0.12, -0.1, 0.15, -0.12, 0.1, -0.15, 0.12, -0.1]) * p * (1 - p) * 4, 0.01, 0.99)
    bad = fit_sigmoid(x, np.round(jitter * n), n)
    assert bad.poor and bad.deviance_p < 1e-6 and bad.dispersion > 3
    assert bad.a_se_quasi == pytest.approx(bad.a_se * math.sqrt(bad.dispersion))
