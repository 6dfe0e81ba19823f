"""Per-trial results (docs/design.md#outcomes)."""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field

import numpy as np


class Status(enum.IntEnum):
    """A trial's state, as the kernels keep it in ``trial_status`` (kernels/trial_state.py
    update_trial): settling, then flowing, then one of the outcomes."""

    SETTLING = 0
    FLOWING = 1
    CLOGGED = 2
    DRAINED = 3
    TIMEOUT = 4
    UNSTABLE = 5


CLOGGED = "clogged"
DRAINED = "drained"
TIMEOUT = "timeout"
UNSTABLE = "unstable"
STATUS_NAMES = {Status.CLOGGED: CLOGGED, Status.DRAINED: DRAINED, Status.TIMEOUT: TIMEOUT, Status.UNSTABLE: UNSTABLE}
"""The outcome of each final Status."""
OUTCOMES = tuple(STATUS_NAMES.values())
"""Physical outcomes are clogged, drained and timeout; unstable is an error and is
never archived as a trial."""
OUTCOME_CODES = {name: int(status) - Status.CLOGGED for status, name in STATUS_NAMES.items()}
"""The archive's outcome column: the final Status less CLOGGED (clogged 0, drained 1,
timeout 2, unstable 3)."""


@dataclass
class TrialResult:
    """What one trial produced.

    Arrays:
        exit_times: (n_particles,) float64 [b<R>/F0], time after opening at which
            particle id k's centre first fell below y = 0; NaN if it never did.
        final_ids: (n_remaining,) int32, ids of the particles still in the hopper.
        final_positions: (n_remaining, 2) float64 [<R>], their centres.
        final_radii: (n_remaining,) float64 [<R>], their radii.
        arch_ids: (k,) int32, ids of the clogging arch, lowest first from the left;
            empty unless clogged and an arch was found.
    """

    seed: int
    w_over_d: float
    g: float
    n_particles: int
    outcome: str
    n_remaining: int
    n_exited: int
    t_end: float
    """Simulated time from opening to the end of the trial [b<R>/F0]."""
    t_settle: float
    """Simulated time of the settling phase [b<R>/F0]."""
    steps: int
    """Integration steps, settling included."""
    force_evals: int
    """Velocity evaluations (RK stages) done for this trial."""
    cg_iters: int
    """Conjugate-gradient iterations summed over all stages (0 for lagged)."""
    wall_time: float
    """Wall-clock seconds of the batch this trial ran in, divided by its trials."""
    exit_times: np.ndarray
    final_ids: np.ndarray
    final_positions: np.ndarray
    final_radii: np.ndarray
    arch_ids: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int32))
    message: str = ""
    """For unstable trials: what blew up and what to try."""
    frames: np.ndarray = field(default_factory=lambda: np.zeros((0, 0, 2), dtype=np.float32))
    """(n_frames, n_particles, 2) float32 [<R>]: positions every `save_every` steps
    while the trial ran (NaN once a particle left the computation); empty unless
    the run saved frames."""
    frame_steps: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    """(n_frames,) int64: the trial's step count at each frame."""
    t_certified: float = math.nan
    """Time from opening of the first check at which the clog certificate held
    (kernels/clog_certificate.py) [b<R>/F0]; NaN: never.  A clog that the
    certificate ended (Protocol.clog_test = 'certified') has t_end = t_certified."""
    steps_certified: int = -1
    """The trial's steps (settling included) at that check; -1: never."""
    n_left_certified: int = -1
    """N, particles in the hopper, at that check; -1: never."""
    arch_certified: int = -1
    """1 if the arch of the state at that check is the final arch (same ids, same
    order), 0 if not; -1: not compared (never held, not clogged, or ended there).
    Set by :func:`hopper.campaign.archivable`."""
    certified_ids: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int32))
    """(k,) int32: ids of the particles in the hopper at that check, where the
    trial ran on past it; empty otherwise.  Not archived."""
    certified_positions: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    """(k, 2) float64 [<R>]: their positions then.  Not archived."""

    @property
    def n_out(self) -> int:
        """n = N0 - N, particles that flowed out."""
        return self.n_particles - self.n_remaining

    @property
    def arch_size(self) -> int:
        return int(len(self.arch_ids))
