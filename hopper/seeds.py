"""Trial seeds: how each run derives them, and how an archive's trials sit in that sequence.

New archives, of `hopper sweep` and `hopper sim` alike, give trial k (k = 0, 1, ...)
of condition (w/d, g) the seed ``condition_base_seed(campaign_seed, w/d, g) + k``
(:data:`SEED_DERIVATION`, ``sha256-v1``), recorded in every append's provenance
(``seed_derivation``, ``sweep_campaign_seed``); docs/campaigns.md explains the
choice.  Archives whose trials were made with ``seed = campaign seed + k`` at every
condition (:data:`OFFSET_DERIVATION`, ``offset-v0``: provenance without
``seed_derivation``, or with that value) keep that scheme when `hopper sim`
appends to them (:func:`archive_seed_scheme`), so that a campaign holds one
scheme; replaying any trial needs only its stored seed.  Knowing k for every
archived trial tells whether a condition's trials are its first k = 0 .. n-1 or
have holes: a launch stopped before its slowest trials ended keeps the quick ones
(the early clogs), and such a subset is biased (:func:`seed_coverage`).
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from typing import Any

import numpy as np

from hopper.config import ConfigError

SEED_DERIVATION = (
    "sha256-v1: seed(k) = (int.from_bytes(sha256(f'hopper-sweep:{campaign_seed}:{w_over_d!r}:{g!r}'"
    ".encode()).digest()[:8], 'big') >> 3) + k, k = 0, 1, ... trials-1 per condition"
)
"""The seed derivation of new archives, as recorded in the provenance key ``seed_derivation``."""

OFFSET_DERIVATION = "offset-v0: seed(k) = campaign_seed + k, k = 0, 1, ... at every condition"
"""The seeds of archives whose appends record no ``seed_derivation`` (or this one)."""

MAX_SEED = 2**63 - 1
"""Seeds are int64."""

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
class SeedScheme:
    """How a run derives its trials' seeds: a derivation and a campaign seed."""

    derivation: str
    """:data:`SEED_DERIVATION` or :data:`OFFSET_DERIVATION`."""
    campaign_seed: int

    def seed(self, w_over_d: float, g: float, k: int) -> int:
        """Seed of trial k (k = 0, 1, ...) of condition (w/d, g)."""
        if self.derivation == OFFSET_DERIVATION:
            return self.campaign_seed + int(k)
        return trial_seed(self.campaign_seed, w_over_d, g, k)

    def provenance(self) -> dict[str, Any]:
        """What every append of the run records of it."""
        return {"seed_derivation": self.derivation, "sweep_campaign_seed": self.campaign_seed}


def archive_seed_scheme(path: Any, appends: list[dict[str, Any]], n_trials: int, seed: int | None) -> SeedScheme:
    """The scheme by which trials appended to an archive get their seeds, the
    archive's own: an archive whose appends record :data:`SEED_DERIVATION` keeps
    its campaign seed (``seed``, if given, must be it: two campaigns in one archive
    would share no seed sequence); one holding trials but no derivation, or
    :data:`OFFSET_DERIVATION`, keeps ``seed + k`` (``seed`` None: 0); a new or
    empty one takes :data:`SEED_DERIVATION` with ``seed`` (None: 0).

    Raises ConfigError (one line) for a derivation this module does not know or a
    ``seed`` other than the archive's campaign seed.
    """
    known = (SEED_DERIVATION, OFFSET_DERIVATION)
    for a in appends:
        derivation = a.get("seed_derivation")
        if derivation is not None and derivation not in known:
            raise ConfigError(f"{path} derives its seeds by {derivation!r}, which this hopper does not know; "
                              "append with the hopper that made it, or use another --out")  # fmt: skip
    hashed = [a for a in appends if a.get("seed_derivation") == SEED_DERIVATION and "sweep_campaign_seed" in a]
    if hashed:
        campaign = int(hashed[0]["sweep_campaign_seed"])
        if seed is not None and seed != campaign:
            raise ConfigError(f"{path} holds the trials of campaign seed {campaign}; --seed {seed} would start another "
                              f"seed sequence in it: leave --seed out (or give {campaign}), or use another --out")  # fmt: skip
        return SeedScheme(SEED_DERIVATION, campaign)
    if n_trials > 0 or any(a.get("seed_derivation") == OFFSET_DERIVATION for a in appends):
        return SeedScheme(OFFSET_DERIVATION, seed or 0)
    return SeedScheme(SEED_DERIVATION, seed or 0)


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
    """Trials of the condition with a seed outside the sequence (e.g. of `seed + k`, or another campaign seed)."""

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

    Empty when no trial's seed has a known k (an archive of :data:`OFFSET_DERIVATION`,
    whose appends record no campaign seed)."""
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
