"""Binomial statistics of clogging: Wilson intervals and sigmoid (logistic) fits.

The clogging probability of a condition is a binomial proportion; its curve
against the exit width w/d, or against ln g, is fitted by the sigmoid of the
paper (Tao, Wilson & Weeks, PRE 104, 044909 (2021), Figs. 2-4)

    P(x) = 1 / (1 + exp((x - a) / s)),

which is logistic regression, logit P = beta0 + beta1 x with beta0 = a/s and
beta1 = -1/s, fitted by binomial maximum likelihood.  docs/analysis.md has the
derivations and conventions.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import optimize, special, stats


class FitError(ValueError):
    """A fit is impossible for these data (one-line reason)."""


def wilson_interval(k: int, n: int, level: float = 0.95) -> tuple[float, float]:
    """Wilson score interval for a binomial proportion k / n.

    Wilson, J. Am. Stat. Assoc. 22, 209 (1927):
    (k + z^2/2)/(n + z^2) -/+ z/(n + z^2) sqrt(k (n - k)/n + z^2/4),
    z the (1 + level)/2 normal quantile; computed by
    scipy.stats.binomtest(...).proportion_ci(method="wilson").
    Returns (nan, nan) for n = 0.
    """
    if n == 0:
        return (float("nan"), float("nan"))
    ci = stats.binomtest(int(k), int(n)).proportion_ci(confidence_level=level, method="wilson")
    return (float(ci.low), float(ci.high))


@dataclass(frozen=True)
class SigmoidFit:
    """Maximum-likelihood sigmoid P(x) = 1/(1 + exp((x - a)/s)).

    `a` is the centre (P = 1/2), `s` the width (in the units of x; s > 0 when P
    falls with x).  Standard errors from the inverse Fisher information of the
    logistic-regression coefficients, carried to (a, s) by the delta method.
    """

    a: float
    s: float
    a_se: float
    s_se: float
    cov_as: float
    """Covariance of (a, s) [x units squared]."""
    n_points: int
    """Distinct x values."""
    n_trials: int
    loglik: float
    deviance: float
    """Residual deviance against the saturated (one P per x) model; ~ chi^2 with
    n_points - 2 degrees of freedom when the sigmoid describes the data."""
    pearson: float = math.nan
    """Pearson's X^2 = sum (k_i - n_i P_i)^2 / (n_i P_i (1 - P_i)), the quasi-
    likelihood estimate of the dispersion's numerator."""

    @property
    def dof(self) -> int:
        """Residual degrees of freedom: distinct x minus the two parameters."""
        return self.n_points - 2

    @property
    def deviance_p(self) -> float:
        """P(chi^2_dof >= deviance): small when the sigmoid misfits the P_clog points
        beyond their binomial noise (NaN with no degree of freedom)."""
        return float(stats.chi2.sf(self.deviance, self.dof)) if self.dof > 0 else math.nan

    @property
    def dispersion(self) -> float:
        """phi = X^2 / dof (McCullagh & Nelder, Generalized Linear Models, sec. 4.5):
        ~1 for binomial scatter, > 1 when the points scatter more (NaN with no dof)."""
        return self.pearson / self.dof if self.dof > 0 else math.nan

    @property
    def poor(self) -> bool:
        """The deviance rejects the fit at the 5 % level."""
        return self.dof > 0 and self.deviance_p < POOR_FIT_P

    @property
    def a_se_quasi(self) -> float:
        """The centre's standard error scaled for overdispersion, a_se sqrt(max(phi, 1))
        (quasi-binomial); a_se itself where the fit is not poor."""
        if not self.poor:
            return self.a_se
        return self.a_se * math.sqrt(max(self.dispersion, 1.0))

    def predict(self, x: np.ndarray) -> np.ndarray:
        """P(x), same shape as x."""
        return sigmoid(np.asarray(x, dtype=float), self.a, self.s)


def mean_and_se(values) -> tuple[float, float]:
    """(mean, standard error s / sqrt(n), s with n - 1 degrees of freedom) of
    values; the error is NaN for fewer than two values, both for none."""
    v = np.asarray(values, float)
    if len(v) == 0:
        return float("nan"), float("nan")
    se = float(v.std(ddof=1) / math.sqrt(len(v))) if len(v) > 1 else float("nan")
    return float(v.mean()), se


def proportion_se(p: float, n: int) -> float:
    """Standard error of a binomial proportion p of n, sqrt(p (1 - p) / n), kept
    above that of p(1 - p) = 1/(4n) (so that 0 of n and n of n still carry an
    error); NaN for n = 0."""
    return math.sqrt(max(p * (1 - p), 0.25 / max(n, 1)) / max(n, 1)) if n else float("nan")


def z_score(difference: float, se1: float, se2: float) -> float:
    """|difference| in units of the combined standard error sqrt(se1^2 + se2^2) of
    two independent estimates; without a finite, positive combined error, 0 for a
    zero difference and inf for any other."""
    s = math.hypot(se1, se2) if math.isfinite(se1) and math.isfinite(se2) else float("nan")
    return abs(difference) / s if s > 0 else (0.0 if difference == 0 else float("inf"))


def sigmoid(x: np.ndarray, a: float, s: float) -> np.ndarray:
    """P(x) = 1 / (1 + exp((x - a)/s)) (paper, Fig. 2 caption), via scipy.special.expit."""
    return special.expit(-(x - a) / s)


def _binomial_loglik(k: np.ndarray, n: np.ndarray, p: np.ndarray) -> float:
    """sum_i [k_i ln p_i + (n_i - k_i) ln(1 - p_i)] (binomial coefficients dropped)."""
    return float(np.sum(special.xlogy(k, p) + special.xlog1py(n - k, -p)))


POOR_FIT_P = 0.05
"""A sigmoid whose deviance has a chi^2 p-value below this misfits its points: its
centre's error is then scaled for overdispersion (SigmoidFit.a_se_quasi)."""

CENTRE_SLOPE_Z = 1.96
"""A fit's centre a = -beta0/beta1 is reported only where the slope beta1 is this many
standard errors from 0: below it the centre's 95 % confidence set (Fieller's, for a
ratio of two normal estimates; Fieller, J. R. Stat. Soc. B 16, 175 (1954)) is
unbounded, and the delta-method a_se a number without meaning (e.g. 6e5 +- 1e8 for
two g at which P_clog is 1/24 and 1/28)."""


def fit_sigmoid(x: np.ndarray, k: np.ndarray, n: np.ndarray) -> SigmoidFit:
    """Fit P(x) = 1/(1 + exp((x - a)/s)) to k_i clogs out of n_i trials at x_i.

    Args:
        x: (m,) float64, the condition (w/d, or ln g).
        k: (m,) int, clogs.
        n: (m,) int, decided trials (clogged + drained).

    The negative log-likelihood of the logistic model in beta = (beta0, beta1),
    logit P = beta0 + beta1 x, is convex with gradient X^T (P - k/n) n and Hessian
    X^T diag(n P (1-P)) X (McCullagh & Nelder, Generalized Linear Models, ch. 4);
    it is minimised by scipy's Newton-CG.  The MLE is finite only
    if clogs and non-clogs overlap in x in both directions (Albert & Anderson,
    Biometrika 71, 1 (1984)); otherwise FitError says why.

    Raises:
        FitError: fewer than two distinct x, no clog, no non-clog, separated
            data, or a P that does not change with x beyond its noise (slope
            within CENTRE_SLOPE_Z standard errors of 0).
    """
    x = np.asarray(x, dtype=float)
    k = np.asarray(k, dtype=float)
    n = np.asarray(n, dtype=float)
    keep = n > 0
    x, k, n = x[keep], k[keep], n[keep]
    if np.unique(x).size < 2:
        raise FitError("needs at least two conditions with decided trials")
    if k.sum() == 0:
        raise FitError("no clogs: P_clog = 0 everywhere")
    if k.sum() == n.sum():
        raise FitError("always clogged: P_clog = 1 everywhere")
    x_clog, x_flow = x[k > 0], x[k < n]
    if not (x_clog.max() > x_flow.min() and x_clog.min() < x_flow.max()):
        raise FitError("clogs and non-clogs are separated in x (the width would be 0); add trials near the transition")

    # Centre and scale x so the Hessian is well conditioned.
    xc, xs = float(np.mean(x)), float(np.std(x))
    X = np.column_stack([np.ones_like(x), (x - xc) / xs])

    def nll(beta):
        eta = X @ beta
        # -sum[k eta - n ln(1 + e^eta)]
        return float(np.sum(n * np.logaddexp(0.0, eta) - k * eta))

    def grad(beta):
        return X.T @ (n * special.expit(X @ beta) - k)

    def hess(beta):
        p = special.expit(X @ beta)
        return (X * (n * p * (1 - p))[:, None]).T @ X

    p0 = np.clip((k + 0.5) / (n + 1.0), 1e-3, 1 - 1e-3)
    beta0 = np.linalg.lstsq(X, special.logit(p0), rcond=None)[0]
    res = optimize.minimize(nll, beta0, jac=grad, hess=hess, method="Newton-CG", options={"xtol": 1e-12})
    if np.linalg.norm(grad(res.x)) > 1e-6 * n.sum():
        raise FitError(f"sigmoid fit did not converge: {res.message}")
    b0s, b1s = res.x
    cov_std = np.linalg.inv(hess(res.x))
    # Back to unscaled x: logit P = beta0 + beta1 x with beta1 = b1s/xs,
    # beta0 = b0s - b1s xc/xs; then a = -beta0/beta1, s = -1/beta1.
    beta1 = b1s / xs
    beta0 = b0s - b1s * xc / xs
    if abs(beta1) * np.ptp(x) < 1e-9:
        raise FitError("P_clog does not change with x: the width s is unbounded")
    to_unscaled = np.array([[1.0, -xc / xs], [0.0, 1.0 / xs]])
    cov_beta = to_unscaled @ cov_std @ to_unscaled.T
    slope_z = abs(beta1) / np.sqrt(cov_beta[1, 1])
    if slope_z < CENTRE_SLOPE_Z:
        raise FitError(
            f"P_clog's change with x is within its noise (slope {slope_z:.1f} standard errors "
            "from 0): the centre is not determined; add trials or widen the range of x"
        )
    a, s = -beta0 / beta1, -1.0 / beta1
    jac = np.array([[-1.0 / beta1, beta0 / beta1**2], [0.0, 1.0 / beta1**2]])
    cov_as = jac @ cov_beta @ jac.T

    p_fit = sigmoid(x, a, s)
    loglik = _binomial_loglik(k, n, p_fit)
    loglik_sat = _binomial_loglik(k, n, k / n)
    pearson = float(np.sum((k - n * p_fit) ** 2 / np.maximum(n * p_fit * (1 - p_fit), 1e-300)))
    return SigmoidFit(
        a=float(a),
        s=float(s),
        a_se=float(np.sqrt(cov_as[0, 0])),
        s_se=float(np.sqrt(cov_as[1, 1])),
        cov_as=float(cov_as[0, 1]),
        n_points=int(np.unique(x).size),
        n_trials=int(n.sum()),
        loglik=loglik,
        deviance=float(2 * (loglik_sat - loglik)),
        pearson=pearson,
    )
