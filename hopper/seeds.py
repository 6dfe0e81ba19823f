"""A sweep's trial seeds, and how an archive's trials sit in that sequence.

Trial k (k = 0, 1, ...) of condition (w/d, g) in a sweep gets
``condition_base_seed(campaign_seed, w/d, g) + k`` (:data:`SEED_DERIVATION`,
recorded in every append's provenance with ``sweep_campaign_seed``;
:mod:`hopper.sweep` explains the choice).  Knowing k for every archived trial
tells whether a condition's trials are its first k = 0 .. n-1 or have holes:
a launch stopped before its slowest trials ended keeps the quick ones (the early
clogs), and such a subset is biased (:func:`seed_coverage`).
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from typing import Any

import numpy as np

SEED_DERIVATION = (
    "sha256-v1: seed(k) = (int.from_bytes(sha256(f'hopper-sweep:{campaign_seed}:{w_over_d!r}:{g!r}'"
    ".encode()).digest()[:8], 'big') >> 3) + k, k = 0, 1, ... trials-1 per condition"
)
"""The seed derivation, as recorded in the provenance key ``seed_derivation``."""

MAX_TRIALS = 10_000_000
"""Per condition; with bases below 2**61 every seed fits in int64."""


def condition_base_seed(campaign_seed: int, w_over_d: float, g: float) -> int:
    """Seed of trial 0 of condition (w/d, g): 61 bits of SHA-256 (see SEED_DERIVATION)."""
    key = f"hopper-sweep:{int(campaign_seed)}:{float(w_over_d)!r}:{float(g)!r}".encode()
    return int.from_bytes(hashlib.sha256(key).digest()[:8], "big") >> 3


def trial_seed(campaign_seed: int, w_over_d: float, g: float, k: int) -> int:
    """Seed of trial k (k = 0, 1, ...) of condition (w/d, g) in a sweep."""
    return condition_base_seed(campaign_seed, w_over_d, g) + int(k)


def condition_seeds(campaign_seed: int, w_over_d: float, g: float, trials: int) -> list[int]:
    base = condition_base_seed(campaign_seed, w_over_d, g)
    return [base + k for k in range(trials)]


@dataclass(frozen=True)
class SeedCoverage:
    """Where one condition's archived trials sit in its sweep's sequence k = 0, 1, ...

    ``leading`` < ``held`` means holes: ``missing`` values of k below the highest
    held one are absent, either trials that had not ended when their launch
    stopped (then the held ones over-represent quick trials) or trials stopped
    as unstable (never archived; a resume reruns them).
    """

    w_over_d: float
    g: float
    held: int
    """Trials of the condition whose seed is in the sweep's sequence."""
    leading: int
    """k = 0 .. leading-1 are all held: the first missing k."""
    missing: int
    """Values of k below the highest held k that are not held."""
    outside: int
    """Trials of the condition with a seed outside the sequence (e.g. added by `hopper sim`)."""

    @property
    def has_holes(self) -> bool:
        return self.missing > 0


def trial_indices(trials: dict[str, np.ndarray], appends: list[dict[str, Any]]) -> np.ndarray:
    """k of every trial in its sweep's seed sequence, -1 where unknown.

    trials: an archive's per-trial table (``seed``, ``w_over_d``, ``g``,
    ``append_index``); appends: the provenance of each append.  A trial's k is
    known when its append records this module's derivation and a campaign seed
    and its seed lies in [base, base + MAX_TRIALS).  Returns int64, shape (n_trials,).
    """
    seeds, ws, gs = trials["seed"], trials["w_over_d"], trials["g"]
    index = np.full(len(seeds), -1, dtype=np.int64)
    campaign_of = [a.get("sweep_campaign_seed") if a.get("seed_derivation") == SEED_DERIVATION else None for a in appends]
    bases: dict[tuple[int, float, float], int] = {}
    for i, (s, w, g, a) in enumerate(zip(seeds.tolist(), ws.tolist(), gs.tolist(), trials["append_index"].tolist())):
        campaign = campaign_of[a] if 0 <= a < len(campaign_of) else None
        if campaign is None:
            continue
        key = (int(campaign), w, g)
        if key not in bases:
            bases[key] = condition_base_seed(*key)
        k = s - bases[key]
        if 0 <= k < MAX_TRIALS:
            index[i] = k
    return index


def seed_coverage(trials: dict[str, np.ndarray], appends: list[dict[str, Any]]) -> list[SeedCoverage]:
    """Per condition (sorted by w/d, g), how its trials cover k = 0, 1, ...

    Empty when no trial comes from a sweep (e.g. an archive of `hopper sim`, whose
    seeds continue from its --seed and have no holes to find)."""
    return _coverage(trials, trial_indices(trials, appends))


def _coverage(trials: dict[str, np.ndarray], index: np.ndarray) -> list[SeedCoverage]:
    if not (index >= 0).any():
        return []
    rows = []
    for w, g in sorted(set(zip(trials["w_over_d"].tolist(), trials["g"].tolist()))):
        sel = (trials["w_over_d"] == w) & (trials["g"] == g)
        ks = np.unique(index[sel][index[sel] >= 0])
        outside = int(sel.sum()) - int((index[sel] >= 0).sum())
        leading = next((j for j, k in enumerate(ks.tolist()) if k != j), len(ks))
        missing = int(ks[-1]) + 1 - len(ks) if len(ks) else 0
        rows.append(SeedCoverage(w, g, len(ks), leading, missing, outside))
    return rows


def leading_mask(trials: dict[str, np.ndarray], appends: list[dict[str, Any]]) -> np.ndarray:
    """True for the trials to keep when analysing only each condition's first
    complete run of k = 0 .. leading-1 (and every trial whose k is unknown).
    bool, shape (n_trials,)."""
    index = trial_indices(trials, appends)
    keep = np.ones(len(index), dtype=bool)
    for c in _coverage(trials, index):
        sel = (trials["w_over_d"] == c.w_over_d) & (trials["g"] == c.g) & (index >= 0)
        keep[sel & (index >= c.leading)] = False
    return keep
