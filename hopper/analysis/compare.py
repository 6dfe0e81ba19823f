"""Two campaigns of the same conditions, compared trial by trial and per condition.

Made for checks such as CPU against CUDA, exact against lagged solver, or two
commits: where both archives hold a trial of the same (w/d, g, N, seed), the pair
is compared directly (same outcome? bit-identical?), and per condition the
clogging probabilities are tested for a difference: McNemar's exact test on the
discordant pairs when the trials are paired (same seeds), Fisher's exact test on
the 2 x 2 table otherwise.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy import stats as sps

from hopper.analysis.stats import wilson_interval
from hopper.archive import Campaign


@dataclass
class ConditionComparison:
    """One (w/d, g, N) condition in both campaigns."""

    w_over_d: float
    g: float
    n_particles: int
    trials_a: int
    clogged_a: int
    trials_b: int
    clogged_b: int
    paired: int
    """Trials with the same seed in both."""
    discordant: tuple[int, int]
    """Paired trials clogged in a only, in b only."""
    p_value: float
    """Two-sided: McNemar exact (paired trials) or Fisher exact (all trials)."""
    test: str

    @property
    def p_clog_a(self) -> float:
        return self.clogged_a / self.trials_a if self.trials_a else float("nan")

    @property
    def p_clog_b(self) -> float:
        return self.clogged_b / self.trials_b if self.trials_b else float("nan")


@dataclass
class Comparison:
    common: int = 0
    """Trials of the same (w/d, g, N, seed) in both archives."""
    same_outcome: int = 0
    same_n_remaining: int = 0
    identical: int = 0
    """Pairs equal in outcome, steps, exit times and final positions, bit for bit."""
    only_a: int = 0
    only_b: int = 0
    conditions: list[ConditionComparison] = field(default_factory=list)
    differing: list[tuple[float, float, int, int, str, str]] = field(default_factory=list)
    """(w/d, g, N, seed, outcome a, outcome b) of the pairs whose outcomes differ."""


def _keys(c: Campaign) -> dict[tuple[float, float, int, int], int]:
    t = c.trials
    return {
        (float(t["w_over_d"][k]), float(t["g"][k]), int(t["n_particles"][k]), int(t["seed"][k])): k for k in range(c.n_trials)
    }


def _clogged(c: Campaign, k: int) -> bool:
    o = c.trials["outcome"][k]
    return (o.decode() if isinstance(o, bytes) else str(o)) == "clogged"


def compare_campaigns(a: Campaign, b: Campaign) -> Comparison:
    ka, kb = _keys(a), _keys(b)
    out = Comparison(only_a=len(set(ka) - set(kb)), only_b=len(set(kb) - set(ka)))
    for key in sorted(set(ka) & set(kb)):
        ra, rb = a.result(ka[key]), b.result(kb[key])
        out.common += 1
        out.same_outcome += ra.outcome == rb.outcome
        out.same_n_remaining += ra.n_remaining == rb.n_remaining
        out.identical += bool(
            ra.outcome == rb.outcome
            and ra.steps == rb.steps
            and np.array_equal(ra.exit_times, rb.exit_times, equal_nan=True)
            and np.array_equal(ra.final_positions, rb.final_positions)
        )
        if ra.outcome != rb.outcome:
            out.differing.append((*key, ra.outcome, rb.outcome))
    conditions = sorted({k[:3] for k in ka} | {k[:3] for k in kb})
    for cond in conditions:
        in_a = {k[3]: _clogged(a, i) for k, i in ka.items() if k[:3] == cond}
        in_b = {k[3]: _clogged(b, i) for k, i in kb.items() if k[:3] == cond}
        both = sorted(set(in_a) & set(in_b))
        only_a = sum(in_a[s] and not in_b[s] for s in both)
        only_b = sum(in_b[s] and not in_a[s] for s in both)
        if both and len(both) == len(in_a) == len(in_b):
            test = "McNemar exact"
            p = 1.0 if only_a + only_b == 0 else float(sps.binomtest(only_a, only_a + only_b, 0.5).pvalue)
        else:
            test = "Fisher exact"
            ca, cb = sum(in_a.values()), sum(in_b.values())
            table = [[ca, len(in_a) - ca], [cb, len(in_b) - cb]]
            p = float(sps.fisher_exact(table).pvalue) if in_a and in_b else float("nan")
        out.conditions.append(ConditionComparison(
            cond[0], cond[1], cond[2], len(in_a), sum(in_a.values()), len(in_b), sum(in_b.values()),
            len(both), (only_a, only_b), p, test,
        ))  # fmt: skip
    return out


def interval_text(k: int, n: int) -> str:
    if n == 0:
        return "-"
    lo, hi = wilson_interval(k, n)
    return f"{k / n:.2f} [{lo:.2f}, {hi:.2f}]"
