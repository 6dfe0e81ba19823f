"""The time-varying arrays of one batch (docs/design.md#devices-and-batching).

A batch of T trials with N particles each is one set of arrays over P = T N
particle slots; trial k owns slots [k N, (k + 1) N) for the whole run (particles
that leave are masked, never moved).  Per-particle arrays have shape (P,), per-trial
arrays (T,).  `scalar` is the configured precision (wp.float64 or wp.float32),
`vec2` the 2-vector of it.

Units: positions [<R>], velocities [<R> / (b<R>/F0)], times [b<R>/F0], gravity [F0].
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np
import warp as wp

from hopper import certificate
from hopper.config import SimConfig
from hopper.kernels.forces import force_functions
from hopper.outcomes import Status

MAX_PAIRS = 32
"""Capacity of a particle's 2017-code contact list (pairs within 1.1 (R_i + R_j):
at most ~10 in a pile of these radii)."""


@dataclass(frozen=True)
class TrialSpec:
    """One trial of a batch: its condition and seed."""

    w_over_d: float
    g: float
    seed: int


def first_check(check_every: float | None, g: float, dt: float) -> tuple[float, int]:
    """(timer, due) of Protocol.check_every before a trial's first step: the 2017
    code starts its frame timer at overflowmax + 1e-6, so its first step makes
    the tests; kernels/trial_state.py next_check then carries it, in the same
    float64 arithmetic.  (0, 1) without check_every."""
    if check_every is None:
        return 0.0, 1
    timer = (check_every + 0.000001) + g * dt
    if timer > check_every:
        return timer - check_every, 1
    return timer, 0


class BatchState:
    """The arrays of one batch that evolve from step to step.

    Particles, (P,) unless noted:
        x: vec2 [<R>], committed positions.
        radius: scalar [<R>], constant.
        trial_slot: int32, the trial of each slot (i // N), constant.
        alive: int32, 1 while the particle is computed (0 once below removal_y).
        exited: int32, 1 once the particle's centre fell below y = 0 after opening.
        exit_time: float64 [b<R>/F0], time after opening of that exit; NaN before.
        v_last: vec2 [<R>/time], the last stage velocity of the previous step.
        v_step: vec2 [<R>/time], the mean velocity sum_s b_s k_s of the previous step.
        pairs: int32 (P, MAX_PAIRS), the 2017 code's contact lists (slot indices;
            Physics.pair_list = 'weeks2017').
        pair_count: int32, the length of each contact list.
        reversals: int32, consecutive reversals of v_step (chatter test).
        reversal_speed: scalar [<R>/time], |v_step| when they began.

    Trials, (T,):
        trial_g: scalar [F0], gravity; trial_exit_half: scalar [<R>], w/2.
        trial_status: int32, a :class:`hopper.outcomes.Status`.
        trial_running: int32, 1 while the trial steps; trial_floor: int32, 1 while
            the settling floor stands.
        trial_time, trial_settle_time: float64 [b<R>/F0], time since opening and
            time spent settling.
        trial_steps, trial_evals, trial_cg_iters: int64, steps, velocity
            evaluations and CG iterations so far; trial_cg_fail: int32, stages
            that hit max_cg_iter.
        trial_remaining: int32, particles still in the hopper.
        trial_max_time, trial_max_settle: float64 [b<R>/F0], the time budgets.
        trial_check: int32, 1 when the coming step makes the end tests;
            trial_check_timer: float64 [<R> fallen] (Protocol.check_every).
        trial_rebuild_timer, trial_refresh_timer: float64 [<R> fallen], the 2017
            code's list timers; trial_refresh: int32, 1: refresh the contact list
            before the coming step; trial_removed: int32, 1 after a removal.

    The clog certificate's window and record (hopper/certificate.py
    STATE_ARRAYS; kernels/clog_certificate.py Certificate documents each).
    """

    EVOLVING = (
        "x", "alive", "exited", "exit_time", "v_last", "v_step", "reversals", "reversal_speed", "pairs", "pair_count",
        "trial_status", "trial_running", "trial_floor", "trial_time", "trial_settle_time",
        "trial_steps", "trial_evals", "trial_cg_iters", "trial_cg_fail", "trial_remaining",
        "trial_check", "trial_check_timer", "trial_rebuild_timer", "trial_refresh_timer", "trial_refresh", "trial_removed",
        *certificate.STATE_ARRAYS,
    )  # fmt: skip
    """The arrays that a rolled-back chunk restores and a checkpoint saves."""

    def __init__(
        self,
        scalar,
        device,
        positions: np.ndarray,
        radii: np.ndarray,
        trials: Sequence[TrialSpec],
        cfg: SimConfig,
        velocities: np.ndarray | None = None,
        opened: bool = False,
    ):
        """positions (P, 2), radii (P,), velocities (P, 2) or None (zero): float64."""
        self.T, self.P = len(trials), positions.shape[0]
        self.N = self.P // self.T
        self._device = device
        self._scalar = scalar
        self._np_scalar = np.float64 if scalar == wp.float64 else np.float32
        self._vec2 = force_functions(scalar).vec2
        self._particles(positions, radii, velocities)
        self._trials(trials, cfg, opened)

    def _zeros(self, dtype, n: int):
        return wp.zeros(n, dtype=dtype, device=self._device)

    def _const(self, values, dtype):
        return wp.array(np.asarray(values), dtype=dtype, device=self._device)

    def _particles(self, positions: np.ndarray, radii: np.ndarray, velocities: np.ndarray | None) -> None:
        P, vec2, device = self.P, self._vec2, self._device
        self.x = wp.array(positions.astype(self._np_scalar), dtype=vec2, device=device)
        self.radius = self._const(radii.astype(self._np_scalar), self._scalar)
        # the lagged stage kernels take i // N instead of loading trial_slot[i]
        self.trial_slot = self._const(np.repeat(np.arange(self.T, dtype=np.int32), self.N), wp.int32)
        self.alive = self._const(np.ones(P, np.int32), wp.int32)
        self.exited = self._zeros(wp.int32, P)
        self.exit_time = self._const(np.full(P, np.nan), wp.float64)
        v0 = np.zeros((P, 2)) if velocities is None else np.asarray(velocities, dtype=np.float64).reshape(P, 2)
        self.v_last = wp.array(v0.astype(self._np_scalar), dtype=vec2, device=device)
        self.v_step = wp.array(v0.astype(self._np_scalar), dtype=vec2, device=device)
        self.pairs = wp.zeros((P, MAX_PAIRS), dtype=wp.int32, device=device)
        self.pair_count = self._zeros(wp.int32, P)
        self.reversals = self._zeros(wp.int32, P)
        self.reversal_speed = self._zeros(self._scalar, P)

    def _trials(self, trials: Sequence[TrialSpec], cfg: SimConfig, opened: bool) -> None:
        T, const, zeros = self.T, self._const, self._zeros
        g = np.array([t.g for t in trials])
        self.trial_g = const(g.astype(self._np_scalar), self._scalar)
        self.trial_exit_half = const(
            np.array([t.w_over_d for t in trials], dtype=self._np_scalar), self._scalar
        )  # w/2 = w/d (d = 2)
        self.trial_status = const(np.full(T, Status.FLOWING if opened else Status.SETTLING, np.int32), wp.int32)
        self.trial_running = const(np.ones(T, np.int32), wp.int32)
        self.trial_floor = const(np.full(T, 0 if opened else 1, np.int32), wp.int32)
        checks = [first_check(cfg.protocol.check_every, x, cfg.numerics.dt) for x in g]
        self.trial_check_timer = const([c[0] for c in checks], wp.float64)
        self.trial_check = const([c[1] for c in checks], wp.int32)
        # both 2017-code timers start at 100: its first step rebuilds (which zeroes the
        # rebuild timer) and refreshes
        self.trial_rebuild_timer = zeros(wp.float64, T)
        self.trial_refresh_timer = const(np.full(T, 100.0), wp.float64)
        self.trial_refresh = const(np.ones(T, np.int32), wp.int32)
        self.trial_removed = zeros(wp.int32, T)
        self.trial_time = zeros(wp.float64, T)
        self.trial_settle_time = zeros(wp.float64, T)
        self.trial_steps = zeros(wp.int64, T)
        self.trial_evals = zeros(wp.int64, T)
        self.trial_cg_iters = zeros(wp.int64, T)
        self.trial_cg_fail = zeros(wp.int32, T)
        self.trial_remaining = const(np.full(T, self.N, np.int32), wp.int32)
        self.trial_max_time = const([cfg.protocol.resolved_max_time(x) for x in g], wp.float64)
        self.trial_max_settle = const([cfg.protocol.resolved_max_settle_time(x) for x in g], wp.float64)
        certificate.allocate(self, self._vec2, self._device)

    def snapshot(self, into: dict | None = None) -> dict:
        """Copies of the evolving arrays; into: the buffers of an earlier snapshot
        to overwrite (no allocation per chunk)."""
        if into is None:
            return {name: wp.clone(getattr(self, name)) for name in self.EVOLVING}
        for name, buf in into.items():
            wp.copy(buf, getattr(self, name))
        return into

    def restore(self, snap: dict) -> None:
        for name, arr in snap.items():
            wp.copy(getattr(self, name), arr)
