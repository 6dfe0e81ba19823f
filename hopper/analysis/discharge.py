"""Discharge rate: particles out per unit time while the hopper drains.

The rate of one trial is taken while the hopper holds between `upper` N0 and
`lower` N0 particles (90 % -> 30 % by default, away from the start-up and the
last particles): the (upper - lower) N0 particles that leave in that window over
the time they take,

    Q = (upper - lower) N0 / (t(lower N0) - t(upper N0)),

t(n) the time at which the hopper first holds n particles or fewer.  Trials that
clog before the hopper holds lower N0 have no rate.  Over trials the rates are
pooled as a ratio estimator (all particles out / all time taken), with its
standard error from the spread between trials.  Used to compare hopper with the
2017 code (docs/reference.md), whose runs give the count in the hopper at saved
frames rather than exit times (:func:`window_from_counts`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

UPPER = 0.9
LOWER = 0.3


def window_from_exit_times(
    exit_times: np.ndarray, n0: int, upper: float = UPPER, lower: float = LOWER
) -> tuple[float, float] | None:
    """(particles out, time taken) of one trial from its particles' exit times
    (NaN: never left), or None when fewer than (1 - lower) N0 left."""
    t = np.sort(np.asarray(exit_times, dtype=np.float64)[np.isfinite(exit_times)])
    k_hi, k_lo = int(np.ceil((1.0 - upper) * n0 - 1e-9)), int(np.ceil((1.0 - lower) * n0 - 1e-9))
    # the hopper holds n0 - k particles once k have left: t(upper N0) is the k_hi-th exit
    if k_lo > len(t) or k_lo <= k_hi or k_hi < 1:
        return None
    return float(k_lo - k_hi), float(t[k_lo - 1] - t[k_hi - 1])


def window_from_counts(
    times: np.ndarray, in_hopper: np.ndarray, n0: int, upper: float = UPPER, lower: float = LOWER
) -> tuple[float, float] | None:
    """(particles out, time taken) from the count in the hopper at sampled times
    (the 2017 code's saved frames): the crossing times of upper N0 and lower N0,
    interpolated linearly between samples; None when the count never falls to lower N0."""
    times, counts = np.asarray(times, dtype=np.float64), np.asarray(in_hopper, dtype=np.float64)

    def crossing(level: float) -> float | None:
        below = np.flatnonzero(counts <= level)
        if not len(below):
            return None
        k = below[0]
        if k == 0:
            return float(times[0])
        n1, n2 = counts[k - 1], counts[k]
        return float(times[k - 1] + (times[k] - times[k - 1]) * (n1 - level) / (n1 - n2))

    hi, lo = upper * n0, lower * n0
    t_hi, t_lo = crossing(hi), crossing(lo)
    if t_hi is None or t_lo is None or t_lo <= t_hi:
        return None
    return hi - lo, t_lo - t_hi


@dataclass(frozen=True)
class DischargeRate:
    """Pooled discharge rate over trials [particles / (b<R>/F0)]."""

    rate: float
    se: float  # standard error over trials (ratio estimator); NaN with fewer than 2 trials
    trials: int  # trials that drained through the window

    def as_dict(self) -> dict:
        return {"rate": self.rate, "rate_se": self.se, "rate_trials": self.trials}


def pooled_rate(windows: list[tuple[float, float] | None]) -> DischargeRate:
    """Ratio estimator sum(out) / sum(time) over the trials with a window, and its
    standard error sqrt(sum (out_k - Q time_k)^2 / (n (n - 1))) / mean(time)."""
    got = [w for w in windows if w is not None]
    n = len(got)
    if n == 0:
        return DischargeRate(float("nan"), float("nan"), 0)
    out = np.array([w[0] for w in got])
    span = np.array([w[1] for w in got])
    q = float(out.sum() / span.sum())
    if n < 2:
        return DischargeRate(q, float("nan"), n)
    resid = out - q * span
    se = float(np.sqrt(np.sum(resid**2) / (n * (n - 1))) / span.mean())
    return DischargeRate(q, se, n)


def campaign_rates(campaign, upper: float = UPPER, lower: float = LOWER) -> dict[tuple[float, float], DischargeRate]:
    """The pooled discharge rate of each condition (w/d, g) of an archive
    (:class:`hopper.archive.Campaign`), from its trials' exit times."""
    t = campaign.trials
    windows: dict[tuple[float, float], list] = {}
    for k in range(campaign.n_trials):
        key = (float(t["w_over_d"][k]), float(t["g"][k]))
        n0 = int(t["n_particles"][k])
        windows.setdefault(key, []).append(window_from_exit_times(campaign.exit_times(k), n0, upper, lower))
    return {key: pooled_rate(w) for key, w in sorted(windows.items())}
