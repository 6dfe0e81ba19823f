"""Gompertz distribution of the number of particles out at a clog, right-censored.

Model (Tao, Wilson & Weeks, PRE 104, 044909 (2021), Eqs. 4-7): the clogging
hazard per particle out grows exponentially with n = N0 - N, the number of
particles that have left,

    h(n) = eta b e^{b n} = lambda0 e^{b n},        lambda0 = eta b,
    S(n) = exp(-eta (e^{b n} - 1)),                 C(n) = 1 - S(n),
    P(n) = b eta exp(eta + b n) exp(-eta e^{b n}),
    h0   = eta b e^{N0 b},  so that  h(N) = h0 e^{-b N}.

This is scipy.stats.gompertz with c = eta and scale = 1/b.  n is an integer
count; like the paper we treat it as a continuous variable (a clog "at n" is
one that happens while the (n+1)-th particle is on its way out, so the observed
count is floor of the continuous variable; the bootstrap below draws it that
way).  Trials that never clogged are right-censored: drained ones at n = N0,
timeouts at their n_out (they had not clogged by then, and might have later).

Internally the fit uses (lambda0, b) with b allowed to be negative (a hazard
that falls as the hopper drains; for b < 0 the distribution is defective, which
censoring at N0 makes harmless).  For b > 0 this is exactly the paper's family;
b -> 0 is the exponential (constant hazard) limit, which (eta, b) cannot reach
with eta finite, and eta is reported only for b > 0.

Uncertainties are profile-likelihood intervals (Cox & Hinkley, Theoretical
Statistics, 1974, ch. 9): {psi : 2 [l_max - l_p(psi)] <= chi^2_1(level)}.
Goodness of fit is the Kolmogorov-Smirnov distance between the Kaplan-Meier
estimate of C and the fitted C on [0, max n], with a parametric-bootstrap
p-value (the parameters were fitted, so the KS table's p-value is too large).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from scipy import optimize, special, stats

from hopper.analysis.stats import FitError

_U_MAX = 50.0
"""|b| * max(n) is searched in [-_U_MAX, _U_MAX]."""
_LOG_SPAN = 50.0
"""Profile intervals of ln h0 and ln eta are searched within +-_LOG_SPAN of the MLE."""


def integrated_unit_hazard(n: np.ndarray, b: float) -> np.ndarray:
    """G_b(n) = int_0^n e^{b m} dm = (e^{b n} - 1)/b, = n at b = 0.

    Computed as n * exprel(b n) (scipy.special.exprel(x) = (e^x - 1)/x), exact
    through b = 0.  The cumulative hazard is lambda0 G_b(n).
    """
    n = np.asarray(n, dtype=float)
    return n * special.exprel(b * n)


@dataclass(frozen=True)
class GompertzFit:
    """Censored maximum-likelihood Gompertz fit of one condition.

    All rates are per particle out; intervals are (low, high) at `level`
    (profile likelihood); an end that the likelihood does not close within the
    search range is +-inf (0 for h0 and eta lower ends).
    """

    n0: float
    """N0, particles at the start."""
    n_trials: int
    n_clogged: int
    n_censored: int
    """Trials that never clogged (drained at N0, or timed out before)."""
    lambda0: float
    """Hazard at n = 0, eta b."""
    b: float
    b_ci: tuple[float, float]
    h0: float
    """Hazard as N -> 0, eta b e^{N0 b}."""
    h0_ci: tuple[float, float]
    eta: float
    """lambda0 / b; nan unless b > 0."""
    eta_ci: tuple[float, float]
    loglik: float
    level: float
    b_at_bound: bool
    """The MLE of b sits on the search bound |b| max(n) = 50 (degenerate data)."""
    ks_d: float = float("nan")
    """KS distance sup |C_KM(n) - C(n)| on [0, max n]."""
    ks_p: float = float("nan")
    """Parametric-bootstrap p-value of ks_d; nan when not computed."""
    n_boot: int = 0

    def survival(self, n: np.ndarray) -> np.ndarray:
        """S(n) = exp(-lambda0 G_b(n)); n: array [particles out]."""
        return np.exp(-self.lambda0 * integrated_unit_hazard(n, self.b))

    def cdf(self, n: np.ndarray) -> np.ndarray:
        """C(n) = 1 - S(n) (paper Eq. 5)."""
        return -np.expm1(-self.lambda0 * integrated_unit_hazard(n, self.b))

    def pdf(self, n: np.ndarray) -> np.ndarray:
        """P(n) = lambda0 e^{b n} S(n) (paper Eq. 4) [per particle]."""
        n = np.asarray(n, dtype=float)
        return self.lambda0 * np.exp(self.b * n) * self.survival(n)

    @property
    def p_clog(self) -> float:
        """Model clogging probability C(N0)."""
        return float(self.cdf(self.n0))

    def clog_probability_next(self, n_left: np.ndarray, width: float = 50.0) -> np.ndarray:
        """Probability of a clog while the next `width` particles leave, given
        none so far with N = n_left in the hopper: 1 - S(n + width)/S(n),
        n = N0 - N, n + width capped at N0 (the Gompertz hazard integrated over
        the next 50 particles, paper Fig. 5a)."""
        n = self.n0 - np.asarray(n_left, dtype=float)
        n_end = np.minimum(n + width, self.n0)
        dG = integrated_unit_hazard(n_end, self.b) - integrated_unit_hazard(n, self.b)
        return -np.expm1(-self.lambda0 * dG)


class _Likelihood:
    """l(lambda0, b) = k ln lambda0 + b sum_clog n_i - lambda0 sum_all G_b(t_i)

    for k clogs at n_i and censoring points t (all trials' observed n).
    Arrays: t (m,) float64 [particles out], clogged (m,) bool.
    """

    def __init__(self, t: np.ndarray, clogged: np.ndarray):
        self.t = np.asarray(t, dtype=float)
        self.k = int(np.count_nonzero(clogged))
        self.sum_n = float(self.t[clogged].sum())
        self.t_max = float(self.t.max())
        self.b_bound = _U_MAX / self.t_max

    def log_sum_g(self, b: float) -> float:
        return float(np.log(integrated_unit_hazard(self.t, b).sum()))

    def loglik(self, log_lambda0: float, b: float) -> float:
        return self.k * log_lambda0 + b * self.sum_n - np.exp(log_lambda0 + self.log_sum_g(b))

    def log_lambda0_hat(self, b: float) -> float:
        """Closed-form MLE of ln lambda0 at fixed b: lambda0 = k / sum G_b(t)."""
        return np.log(self.k) - self.log_sum_g(b)

    def profile_b(self, b: float) -> float:
        return self.loglik(self.log_lambda0_hat(b), b)

    def max_over_b(self, log_lambda0_of_b, b_lo: float) -> float:
        """max_b l(log_lambda0_of_b(b), b) over b in (b_lo, b_bound]; concave in b
        for the two reparametrisations used (ln h0 and ln eta fixed)."""
        res = optimize.minimize_scalar(
            lambda b: -self.loglik(log_lambda0_of_b(b), b),
            bounds=(b_lo, self.b_bound),
            method="bounded",
            options={"xatol": 1e-6 / self.t_max},
        )
        return -float(res.fun)


def _profile_end(deviance, psi_hat: float, direction: float, step: float, limit: float, q: float) -> float:
    """One end of {psi : deviance(psi) <= q}: walk from psi_hat towards `limit`
    in doubling steps until the deviance exceeds q, then refine by Brent's
    method; `limit` itself if the deviance stays below q up to it."""
    inner, h = psi_hat, step
    while True:
        outer = psi_hat + direction * h
        if direction * (outer - limit) >= 0:
            outer = limit
        if deviance(outer) > q:
            if not np.isfinite(deviance(inner)):
                return outer  # degenerate likelihood (b at its bound): report the bracket
            return optimize.brentq(lambda p: deviance(p) - q, inner, outer, xtol=1e-10 * max(1.0, abs(psi_hat)))
        if outer == limit:
            return limit
        inner, h = outer, 2.0 * h


def fit_gompertz(n: np.ndarray, clogged: np.ndarray, n0: float, level: float = 0.90, intervals: bool = True) -> GompertzFit:
    """Censored maximum-likelihood fit of the Gompertz distribution.

    Args:
        n: (m,) float64 [particles out]: n = N0 - N at the clog for clogged
            trials; the censoring point for the others (N0 if drained, n_out if
            timed out).
        clogged: (m,) bool, True for observed clogs.
        n0: N0, particles at the start.
        level: confidence level of the profile-likelihood intervals.
        intervals: False skips the intervals (used inside the bootstrap).

    The log-likelihood (clogs contribute ln P(n_i), censored trials ln S(t_j))
    is l(lambda0, b) = k ln lambda0 + b sum n_i - lambda0 sum_all G_b(t);
    at fixed b it is maximised by lambda0 = k / sum G_b(t), leaving the concave
    profile l_p(b), maximised by bounded Brent search.

    Raises:
        FitError: no trials, no clogs, n outside [0, N0], or every n = 0.
    """
    n = np.asarray(n, dtype=float)
    clogged = np.asarray(clogged, dtype=bool)
    if n.size == 0:
        raise FitError("no trials")
    if not clogged.any():
        raise FitError("no clogs: the Gompertz fit needs at least one")
    if not np.all(np.isfinite(n)) or np.any(n < 0) or np.any(n > n0):
        raise FitError("particles out must lie in [0, N0]")
    if n.max() == 0:
        raise FitError("every trial clogged before any particle left: b is not identifiable")
    like = _Likelihood(n, clogged)
    res = optimize.minimize_scalar(
        lambda b: -like.profile_b(b), bounds=(-like.b_bound, like.b_bound), method="bounded", options={"xatol": 1e-9 / like.t_max}
    )
    b = float(res.x)
    l_max = -float(res.fun)
    lam0 = float(np.exp(like.log_lambda0_hat(b)))
    at_bound = abs(b) > (1 - 1e-6) * like.b_bound
    h0 = lam0 * np.exp(n0 * b)
    eta = lam0 / b if b > 0 else float("nan")
    nan2 = (float("nan"), float("nan"))
    b_ci = h0_ci = eta_ci = nan2
    if intervals:
        q = float(stats.chi2.ppf(level, 1))

        def dev_b(bb):
            return 2 * (l_max - like.profile_b(bb))

        b_ci = tuple(_profile_end(dev_b, b, d, 0.5 / like.t_max, d * like.b_bound, q) for d in (-1.0, 1.0))
        b_ci = tuple(float(v) if abs(v) < like.b_bound else float(np.sign(v) * np.inf) for v in b_ci)

        def dev_log_h0(psi):  # ln lambda0 = ln h0 - N0 b
            return 2 * (l_max - like.max_over_b(lambda bb: psi - n0 * bb, -like.b_bound))

        # h0 = lambda0 e^{N0 b} under- or overflows when b sits at its bound (all
        # clogs at n ~ 0, say): no finite interval to profile then.
        if 0.0 < h0 < np.inf:
            log_h0 = float(np.log(h0))
            h0_ci = _exp_ends(
                *(_profile_end(dev_log_h0, log_h0, d, 0.25, log_h0 + d * _LOG_SPAN, q) for d in (-1.0, 1.0)), log_h0
            )
        if b > 0:

            def dev_log_eta(psi):  # ln lambda0 = ln eta + ln b, b > 0
                return 2 * (l_max - like.max_over_b(lambda bb: psi + np.log(bb), 1e-9 * b))

            log_eta = float(np.log(eta))
            lo = _profile_end(dev_log_eta, log_eta, -1.0, 0.25, log_eta - _LOG_SPAN, q)
            # As eta -> inf with eta b fixed the model tends to b = 0, so the
            # upper end is open exactly when b = 0 lies inside b's interval.
            hi = log_eta + _LOG_SPAN if b_ci[0] <= 0 else _profile_end(dev_log_eta, log_eta, 1.0, 0.25, log_eta + _LOG_SPAN, q)
            eta_ci = _exp_ends(lo, hi, log_eta)
    return GompertzFit(
        n0=float(n0),
        n_trials=int(n.size),
        n_clogged=like.k,
        n_censored=int(n.size - like.k),
        lambda0=lam0,
        b=b,
        b_ci=b_ci,
        h0=float(h0),
        h0_ci=h0_ci,
        eta=float(eta),
        eta_ci=eta_ci,
        loglik=l_max,
        level=level,
        b_at_bound=bool(at_bound),
    )


def loglik_at(n: np.ndarray, clogged: np.ndarray, n0: float, h0: float, b: float) -> float:
    """Censored Gompertz log-likelihood l(lambda0, b) of the data at a given (h0, b),
    lambda0 = h0 e^{-N0 b} (the likelihood of `fit_gompertz`, the same constant dropped).
    Arrays as for fit_gompertz: n (m,) float64 [particles out], clogged (m,) bool."""
    like = _Likelihood(n, np.asarray(clogged, dtype=bool))
    return float(like.loglik(np.log(h0) - n0 * b, b))


def likelihood_ratio_test(fit: GompertzFit, n: np.ndarray, clogged: np.ndarray, h0: float, b: float) -> tuple[float, float]:
    """Likelihood-ratio test of the point (h0, b) against the fit of the same data.

    Deviance D = 2 [l(MLE) - l(h0, b)]; by Wilks' theorem (Wilks, Ann. Math. Stat.
    9, 60 (1938)) D ~ chi^2 with 2 degrees of freedom when the data come from
    (h0, b), so p = P(chi^2_2 >= D) = e^{-D/2}.  A small p says the data reject the
    pair jointly, even where each of h0 and b lies inside its own interval (the
    two trade off).  `fit` must be fit_gompertz of (n, clogged); returns (D, p).
    """
    deviance = max(0.0, 2.0 * (fit.loglik - loglik_at(n, clogged, fit.n0, h0, b)))
    return float(deviance), float(stats.chi2.sf(deviance, 2))


def _exp_ends(lo: float, hi: float, centre: float) -> tuple[float, float]:
    """exp of log-scale interval ends; ends left at the search limit become 0 / inf."""
    return (
        0.0 if lo <= centre - _LOG_SPAN else float(np.exp(lo)),
        float("inf") if hi >= centre + _LOG_SPAN else float(np.exp(hi)),
    )


def ks_distance(fit: GompertzFit, n: np.ndarray, clogged: np.ndarray) -> float:
    """Kolmogorov-Smirnov distance D = sup_{0 <= n <= max n} |C_KM(n) - C(n)|.

    C_KM is the Kaplan-Meier estimate of the CDF (scipy.stats.ecdf of
    scipy.stats.CensoredData), which handles both censorings (drained at N0,
    timeouts earlier); without timeouts it is the empirical CDF of all trials
    with the non-clogging mass at N0, i.e. the full-sample comparison that also
    tests the predicted P_clog = C(N0).  C is continuous and C_KM a step
    function, so the supremum is at the steps (both one-sided limits) and at
    the end of the range.
    Arrays: n (m,) float64, clogged (m,) bool with at least one clog, as for
    fit_gompertz.
    """
    n = np.asarray(n, dtype=float)
    clogged = np.asarray(clogged, dtype=bool)
    km = stats.ecdf(stats.CensoredData(uncensored=n[clogged], right=n[~clogged])).cdf
    x, p = km.quantiles, km.probabilities
    c = fit.cdf(x)
    before = np.concatenate([[0.0], p[:-1]])
    d = max(np.max(np.abs(p - c)), np.max(np.abs(before - c)))
    return float(max(d, abs(p[-1] - fit.cdf(n.max()))))


def sample_counts(lambda0: float, b: float, limit: np.ndarray, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Draw one censored data set from the Gompertz model, as the data arise.

    The continuous clog point is n* = ln(1 + b E/lambda0)/b with E ~ Exp(1)
    (inverse of the cumulative hazard; n* = inf when b < 0 and 1 + bE/lambda0
    <= 0; E/lambda0 at b = 0); the count is floor(n*); a trial is censored at
    its limit if floor(n*) >= limit.
    Args: limit (m,) float64, each trial's censoring point (N0, or a timeout's n_out).
    Returns: (n, clogged), (m,) float64 and (m,) bool.
    """
    e = rng.standard_exponential(limit.shape)
    if b == 0:
        cont = e / lambda0
    else:
        x = b * e / lambda0
        with np.errstate(divide="ignore", invalid="ignore"):
            cont = np.where(x > -1.0, np.log1p(x) / b, np.inf)
    counts = np.floor(cont)
    clogged = counts < limit
    return np.where(clogged, counts, limit), clogged


def ks_bootstrap(
    fit: GompertzFit, n: np.ndarray, clogged: np.ndarray, limit: np.ndarray, n_boot: int, rng: np.random.Generator
) -> GompertzFit:
    """Parametric-bootstrap p-value of the KS distance (Stute, Gonzalez Manteiga
    & Presedo Quindimil, 'Bootstrap based goodness-of-fit tests', Metrika 40, 243
    (1993)).

    Each replicate draws a data set from the fitted model with the same
    censoring limits (sample_counts), refits it, and computes its KS distance
    the same way; p = (1 + #{D* >= D}) / (n_boot + 1).  A replicate that
    cannot be fitted (no clog, or all at n = 0: rare unless P_clog is ~0 or ~1)
    counts as D* = 0.
    Arrays: n, clogged, limit (m,), as for fit_gompertz and sample_counts.
    Returns the fit with ks_d, ks_p and n_boot filled in.
    """
    d_obs = ks_distance(fit, n, clogged)
    limit = np.asarray(limit, dtype=float)
    d_star = np.zeros(n_boot)
    for r in range(n_boot):
        n_r, c_r = sample_counts(fit.lambda0, fit.b, limit, rng)
        try:
            d_star[r] = ks_distance(fit_gompertz(n_r, c_r, fit.n0, intervals=False), n_r, c_r)
        except FitError:
            continue
    p = (1 + np.count_nonzero(d_star >= d_obs)) / (n_boot + 1) if n_boot else float("nan")
    return replace(fit, ks_d=d_obs, ks_p=float(p), n_boot=int(n_boot))
