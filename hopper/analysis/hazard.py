"""Empirical clogging hazard: probability of a clog during the next 50 particles out.

Tao, Wilson & Weeks, PRE 104, 044909 (2021), Fig. 5(a): "at N = 600, we are
considering all the simulations which did not clog with more than 600
particles, and asking what is the probability that this subset of simulations
has a clogging event before reaching N = 550".  This is the life-table
(actuarial) estimator of the conditional probability of a clog in a bin.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hopper.analysis.stats import wilson_interval


@dataclass(frozen=True)
class HazardBin:
    """One bin N in (n_left_end, n_left_start] of particles left in the hopper."""

    n_left_start: int
    """N at the start of the bin (the x coordinate of Fig. 5a)."""
    n_left_end: int
    at_risk: float
    """Trials still flowing at N = n_left_start, minus half of those censored
    inside the bin (timeouts)."""
    clogs: int
    probability: float
    low: float
    high: float
    """Wilson 95% interval of the probability (at_risk rounded to trials)."""


def hazard_table(n_out: np.ndarray, clogged: np.ndarray, n0: int, width: int = 50) -> list[HazardBin]:
    """Conditional clog probability per `width` particles out, vs N.

    Args:
        n_out: (m,) int, n = N0 - N at the end of each trial: at the clog; N0
            for drained trials (even if a few particles stayed behind); the
            count so far for timeouts.
        clogged: (m,) bool.
        n0: N0.
        width: bin width in particles (50 in the paper).

    Bin j covers n in [j w, (j + 1) w), i.e. N in (N0 - (j+1) w, N0 - j w]; a
    trial is at risk in it if n_out >= j w.  Clogs in the bin count as events;
    a trial censored inside the bin (a timeout) counts as half a trial at risk
    (actuarial life table, e.g. Lawless, Statistical Models and Methods for
    Lifetime Data, 2nd ed., 2003, ch. 3); drained trials reach n_out = N0 and stay
    at risk in every bin.  Bins with no trial at risk are left out.
    """
    n_out = np.asarray(n_out)
    clogged = np.asarray(clogged, dtype=bool)
    rows = []
    for start in range(0, int(n0), width):
        end = min(start + width, int(n0))
        at_risk_all = n_out >= start
        inside = at_risk_all & (n_out < end)
        clogs = int(np.count_nonzero(inside & clogged))
        censored_inside = int(np.count_nonzero(inside & ~clogged))
        at_risk = np.count_nonzero(at_risk_all) - 0.5 * censored_inside
        if at_risk <= 0:
            continue
        lo, hi = wilson_interval(clogs, max(clogs, int(round(at_risk))))
        rows.append(
            HazardBin(
                n_left_start=int(n0) - start,
                n_left_end=int(n0) - end,
                at_risk=float(at_risk),
                clogs=clogs,
                probability=float(clogs / at_risk),
                low=lo,
                high=hi,
            )
        )
    return rows
