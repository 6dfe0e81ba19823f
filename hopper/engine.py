"""The batch engine: the state of many trials and the step loop (docs/design.md#devices-and-batching).

State layout: a batch of T trials with N particles each is one set of arrays over
P = T N particle slots; trial k owns slots [k N, (k + 1) N).  A single trial is a
batch of one.  Per-trial bookkeeping (status, clocks, reductions) lives in arrays
of length T on the device, and the per-trial state machine runs in a kernel, so a
trial's trajectory never depends on the host loop, the chunk length or the other
trials of its batch.

The host loop runs chunks of K steps between neighbour-list rebuilds.  A chunk in
which some particle moved more than skin/2 from where its list was built is
rolled back and rerun shorter, so the lists are always valid.
"""

from __future__ import annotations

import math
import os
import time
from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np
import warp as wp

from hopper.config import ConfigError, SimConfig, validate
from hopper.kernels.forces import PAIRS_CONTINUOUS, PAIRS_LISTED, WALL_INVERSE, WALL_LINEAR, force_functions
from hopper.kernels.integrate import (
    CHATTER,
    CHATTER_STEPS,
    CLOG_SPEED,
    CLOG_VY,
    FLOWING,
    LAST_STAGE_LAUNCH_BOUNDS,
    SETTLING,
    STABILITY_BOUNDARY,
    TABLEAUX,
    UNSTABLE,
    integrate_kernels,
)
from hopper.kernels.neighbors import neighbor_kernels
from hopper.kernels.solve import REDUCE_TILE, STAGE_LAUNCH_BOUNDS, launch_block_dim, solve_kernels
from hopper.outcomes import STATUS_NAMES, TrialResult
from hopper.scene import initial_state

wp.config.log_level = wp.LOG_WARNING  # no banner or module-load lines on the CLI

MAX_CHUNK_STEPS = 400
"""Most steps between two neighbour-list rebuilds."""
CHUNK_REACH = float(os.environ.get("HOPPER_CHUNK_REACH", "0.3"))
"""A chunk is sized so that the fastest particle of the last chunk would cover
this fraction of the skin in it: a list goes stale at skin/2, and a stale chunk
is rolled back and redone 4x shorter.  Results never depend on it (sums run over
sorted lists; a stale chunk is redone), only speed: fewer rebuilds against more
roll-backs.  0.3 is the fastest value measured on an H100 with a margin below the
roll-back cliff (BENCHMARKS.md, "Optimisations tried"; `hopper bench trials`
counts rebuilds and roll-backs in real trials).  The environment's
HOPPER_CHUNK_REACH sets it."""

ALTERNATE_SWEEPS = os.environ.get("HOPPER_ALTERNATE_SWEEPS", "1") == "1"
"""Whether the lagged solver's RK stages walk the particles in alternating
directions (stage s of a step from the last particle when s is odd): a stage then
begins with the particles whose data the stage before touched last, which may
still sit in the GPU's L2 cache (a stage streams ~150 MB at 1024 x 800, the L2
holds 50 MB).  Each particle's arithmetic is the same either way, so results are
bit-identical (tests/test_engine.py); only the order in which threads take
particles changes (measured gain: BENCHMARKS.md, "Optimisations tried").
HOPPER_ALTERNATE_SWEEPS=0 turns it off."""


@dataclass(frozen=True)
class TrialSpec:
    """One trial of a batch: its condition and seed."""

    w_over_d: float
    g: float
    seed: int


def explicit_dt_limit(config: SimConfig) -> float:
    """Largest dt at which every linear mode of the model is stable for the
    configured explicit integrator (inf for the implicit one):
    boundary / lambda_max, lambda_max = max(F0 / (2 b R_min), F0 / (c R_min^3)) —
    a touching pair against its coupling, and a disk touching only a wall against
    its drag (docs/numerics.md §2).  R_min is the clip 1 - clip_sigma * sd.  This
    bound is for the exact solver; the lagged one measured ~0.66 of it."""
    boundary = STABILITY_BOUNDARY.get(config.numerics.integrator)
    if boundary is None:
        return math.inf
    s, p = config.scene, config.physics
    r_min = 1.0 - s.clip_sigma * s.polydispersity
    rate = max(p.F0 / (2.0 * p.b * r_min), p.F0 / (p.c * r_min**3))
    return boundary / rate


def resolve_device(name: str) -> wp.context.Device:
    """The Warp device for 'cpu', 'cuda' or 'cuda:k', or a one-line ConfigError."""
    wp.init()
    try:
        device = wp.get_device(name)
    except Exception:
        available = ", ".join(d.alias for d in wp.get_devices())
        raise ConfigError(f"unknown or unavailable device {name!r}; available: {available}") from None
    return device


COMPACT_FRACTION = 0.25
"""When no more than this fraction of a batch's trials still run (and at least
COMPACT_MIN_TRIALS slots would be freed), the batch is compacted to its running
trials (Simulation.compact): a launch then spans only them.  Results never depend
on it (a trial's future depends on its own state only), only speed: the ended
trials' slots stop costing threads.  0 turns it off."""
COMPACT_MIN_TRIALS = 8

MAX_PAIRS = 32
"""Capacity of a particle's 2017-code contact list (pairs within 1.1 (R_i + R_j):
at most ~10 in a pile of these radii)."""


def first_check(check_every: float | None, g: float, dt: float) -> tuple[float, int]:
    """(timer, due) of Protocol.check_every before a trial's first step: the 2017
    code starts its frame timer at overflowmax + 1e-6, so its first step makes
    the tests; kernels/integrate.py next_check then carries it, in the same
    float64 arithmetic.  (0, 1) without check_every."""
    if check_every is None:
        return 0.0, 1
    timer = (check_every + 0.000001) + g * dt
    if timer > check_every:
        return timer - check_every, 1
    return timer, 0


class BatchState:
    """Arrays of one batch.  Per-particle arrays have shape (P,), per-trial (T,).

    Units: positions [<R>], velocities [<R> / (b<R>/F0)], times [b<R>/F0].
    """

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
        T = len(trials)
        P = positions.shape[0]
        vec2 = force_functions(scalar).vec2
        np_scalar = np.float64 if scalar == wp.float64 else np.float32
        self.T, self.P, self.N = T, P, P // T

        def zeros(dtype, n=P):
            return wp.zeros(n, dtype=dtype, device=device)

        def const(values, dtype):
            return wp.array(np.asarray(values), dtype=dtype, device=device)

        # particles
        self.x = wp.array(positions.astype(np_scalar), dtype=vec2, device=device)
        self.radius = const(radii.astype(np_scalar), scalar)
        # trial t owns slots t*N ... t*N + N - 1 for the whole run (particles that leave
        # are masked, never moved): the lagged stage kernels take i // N instead of
        # loading trial_slot[i]
        self.trial_slot = const(np.repeat(np.arange(T, dtype=np.int32), self.N), wp.int32)
        self.alive = const(np.ones(P, np.int32), wp.int32)
        self.exited = zeros(wp.int32)
        self.exit_time = const(np.full(P, np.nan), wp.float64)
        v0 = np.zeros((P, 2)) if velocities is None else np.asarray(velocities, dtype=np.float64).reshape(P, 2)
        self.v_last = wp.array(v0.astype(np_scalar), dtype=vec2, device=device)  # last stage velocity of the previous step
        self.v_step = wp.array(v0.astype(np_scalar), dtype=vec2, device=device)  # mean velocity of the previous step
        # the 2017 code's contact lists (Physics.pair_list = 'weeks2017'): slot indices, (P, MAX_PAIRS)
        self.pairs = wp.zeros((P, MAX_PAIRS), dtype=wp.int32, device=device)
        self.pair_count = zeros(wp.int32)
        self.reversals = zeros(wp.int32)  # consecutive reversals of v_step (chatter test)
        self.reversal_speed = zeros(scalar)  # |v_step| when they began
        # trials
        g = np.array([t.g for t in trials])
        self.trial_g = const(g.astype(np_scalar), scalar)
        self.trial_exit_half = const(np.array([t.w_over_d for t in trials], dtype=np_scalar), scalar)  # w/2 = w/d (d = 2)
        self.trial_status = const(np.full(T, FLOWING if opened else SETTLING, np.int32), wp.int32)
        self.trial_running = const(np.ones(T, np.int32), wp.int32)
        self.trial_floor = const(np.full(T, 0 if opened else 1, np.int32), wp.int32)
        # Protocol.check_every: whether the coming step makes the tests, and the timer
        dt = cfg.numerics.dt
        checks = [first_check(cfg.protocol.check_every, x, dt) for x in g]
        self.trial_check_timer = const([c[0] for c in checks], wp.float64)
        self.trial_check = const([c[1] for c in checks], wp.int32)
        # the 2017 code's list timers [<R> fallen], both started at 100: its first step
        # rebuilds (which zeroes the rebuild timer) and refreshes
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

    # Arrays that a rolled-back chunk must restore.
    EVOLVING = (
        "x", "alive", "exited", "exit_time", "v_last", "v_step", "reversals", "reversal_speed", "pairs", "pair_count",
        "trial_status", "trial_running", "trial_floor", "trial_time", "trial_settle_time",
        "trial_steps", "trial_evals", "trial_cg_iters", "trial_cg_fail", "trial_remaining",
        "trial_check", "trial_check_timer", "trial_rebuild_timer", "trial_refresh_timer", "trial_refresh", "trial_removed",
    )  # fmt: skip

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


class Simulation:
    """Runs a batch of trials of one configuration to their ends.

    Args:
        config: the resolved configuration (w/d and g are taken per trial).
        trials: the trials of the batch (conditions may differ; N is shared).
        device: 'cpu', 'cuda' or 'cuda:k'.
    """

    def __init__(
        self,
        config: SimConfig,
        trials: Sequence[TrialSpec],
        device: str = "cpu",
        initial: tuple[np.ndarray, ...] | None = None,
        save_every: int | None = None,
        opened: bool = False,
    ):
        """initial: optional (positions (T, N, 2), radii (T, N)[, velocities (T, N, 2)])
        float64 [<R>, <R>/time] instead of the seeded fill (a given start state;
        tests and replays of constructed configurations).  Velocities seed the
        lagged solver's first stage (zero without them).
        save_every: keep the positions every this many steps (for movies).
        opened: start with the exit open (the flowing phase, no floor, no settling)."""
        if not trials:
            raise ConfigError("a batch needs at least one trial")
        for t in trials:
            validate(config.with_condition(w_over_d=t.w_over_d, g=t.g))
        self.config = config
        self.trials = list(trials)
        self.device = resolve_device(device)
        n = config.numerics
        self.scalar = wp.float64 if n.precision == "float64" else wp.float32
        self.tableau = TABLEAUX[n.integrator]
        self.ff = force_functions(self.scalar)
        self.k_nbr = neighbor_kernels(self.scalar)
        self.k_solve = solve_kernels(self.scalar)
        self.k_int = integrate_kernels(self.scalar)

        if initial is None and config.protocol.initial_state is not None:
            from hopper.initial import InitialState

            given = InitialState.decode(config.protocol.initial_state)
            T = len(self.trials)
            initial = (np.repeat(given.position[None], T, 0), np.repeat(given.radius[None], T, 0),
                       np.repeat(given.velocity[None], T, 0))  # fmt: skip
        opened = opened or config.protocol.start_opened
        if initial is None:
            pos, rad = [], []
            for t in self.trials:
                p, r = initial_state(config.with_condition(w_over_d=t.w_over_d).scene, config.protocol.floor_y, t.seed)
                pos.append(p)
                rad.append(r)
        else:
            pos, rad = list(np.asarray(initial[0], dtype=np.float64)), list(np.asarray(initial[1], dtype=np.float64))
            if len(pos) != len(self.trials) or any(len(r) != config.scene.n_particles for r in rad):
                raise ConfigError("initial positions and radii must have shape (trials, particles, 2) and (trials, particles)")
        velocities = None
        if initial is not None and len(initial) > 2 and initial[2] is not None:
            velocities = np.asarray(initial[2], dtype=np.float64).reshape(-1, 2)
            if len(velocities) != len(self.trials) * config.scene.n_particles:
                raise ConfigError("initial velocities must have shape (trials, particles, 2)")
        self.initial_radii = np.stack(rad)  # (T, N) float64 [<R>]
        with wp.ScopedDevice(self.device):
            self.state = BatchState(self.scalar, self.device, np.concatenate(pos), np.concatenate(rad), self.trials, config,
                                    velocities=velocities, opened=opened)  # fmt: skip
            self._setup_model()
            self._setup_scratch()
        self.wall_time = 0.0
        self._step_graph = None
        if save_every is not None and save_every < 1:
            raise ConfigError(f"save_every must be a positive number of steps, got {save_every}")
        self.save_every = save_every
        self._frames: list[list[np.ndarray]] = [[] for _ in self.trials]
        self._frame_steps: list[list[int]] = [[] for _ in self.trials]
        self._reported = np.zeros(len(self.trials), dtype=bool)  # handed to on_finished, by trial
        self._origin = np.arange(len(self.trials))  # the trial in each slot of the state (compact())
        self._kept: dict[int, TrialResult] = {}  # results of trials compacted away, by trial
        self.compact_fraction = COMPACT_FRACTION
        self._chunk = 1  # steps per chunk (between list rebuilds and host checks); grows to MAX_CHUNK_STEPS
        self._snapshot: dict | None = None  # roll-back buffers, allocated once
        self.alternate_sweeps = ALTERNATE_SWEEPS  # set before the first step (the step graph captures it)

    # -- set-up -------------------------------------------------------------------
    def _setup_model(self) -> None:
        s, p, pr = self.config.scene, self.config.physics, self.config.protocol
        S = self.scalar
        m = self.ff.Model()
        m.F0, m.b, m.c, m.rho = S(p.F0), S(p.b), S(p.c), S(p.rho)
        m.coupling_range = S(p.coupling_range)
        angle = math.radians(s.wall_angle_deg)
        m.sin_a, m.cos_a = S(math.sin(angle)), S(math.cos(angle))
        m.half_width = S(s.half_width if s.half_width is not None else -1.0)
        m.outlet = 1 if s.outlet_walls else 0
        m.pair_list = PAIRS_LISTED if p.pair_list == "weeks2017" else PAIRS_CONTINUOUS
        self.listed_pairs = m.pair_list == PAIRS_LISTED
        m.wall_law = WALL_INVERSE if p.wall_law == "inverse" else WALL_LINEAR
        m.floor_y = S(pr.floor_y)
        m.removal_y = S(pr.removal_y)
        self.model = m
        rmax = float(self.initial_radii.max())
        self.cutoff = p.coupling_range * 2.0 * rmax + self.config.numerics.skin
        self.cell = self.cutoff * 1.001 + 1e-3

    def _setup_scratch(self) -> None:
        st, S, dev = self.state, self.scalar, self.device
        vec2 = self.ff.vec2
        P, T = st.P, st.T
        # stage positions / velocities, ping-pong rows (2, P)
        self.x_stage = wp.zeros((2, P), dtype=vec2)
        self.v_stage = wp.zeros((2, P), dtype=vec2)
        self.xbuf = [self.x_stage[0], self.x_stage[1]]
        self.vbuf = [self.v_stage[0], self.v_stage[1]]
        self.ksum = wp.zeros(P, dtype=vec2)
        self.x_ref = wp.zeros(P, dtype=vec2)
        self.points = wp.zeros(P, dtype=wp.vec3)
        self.max_nbr = 24
        # one row per particle: slot-major rows measured 7 % slower on the H100 (BENCHMARKS.md)
        self.nbr = wp.zeros((P, self.max_nbr), dtype=wp.int32)
        self.nbr_count = wp.zeros(P, dtype=wp.int32)
        self.overflow = wp.zeros(1, dtype=wp.int32)
        self.pair_overflow = wp.zeros(1, dtype=wp.int32)
        self.stale = wp.zeros(1, dtype=wp.int32)
        self.chunk_vmax = wp.zeros(1, dtype=S)
        # end of step: per-particle clog metric, |v_y| (both / g) and in-hopper flag,
        # (P,), reduced per trial by reduce_trials into the (T,) arrays below
        self.part_vmax = wp.zeros(P, dtype=S)
        self.part_vymax = wp.zeros(P, dtype=S)
        self.part_in_hopper = wp.zeros(P, dtype=S)
        self.trial_vmax = wp.zeros(T, dtype=S)
        self.trial_vymax = wp.zeros(T, dtype=S)
        self.trial_in_hopper = wp.zeros(T, dtype=S)  # an exact count, held in the scalar type
        self.trial_unstable = wp.zeros(T, dtype=wp.int32)
        # exact solver scratch
        self.diag = wp.zeros(P, dtype=S)
        self.res = wp.zeros(P, dtype=vec2)
        self.direction = wp.zeros(P, dtype=vec2)
        self.a_dir = wp.zeros(P, dtype=vec2)
        self.dx = wp.zeros(P, dtype=vec2)  # implicit step's displacement
        self.per_particle = [wp.zeros(P, dtype=S) for _ in range(2)]
        self.trial_res2 = wp.zeros(T, dtype=S)
        self.trial_force2 = wp.zeros(T, dtype=S)
        self.trial_new_res2 = wp.zeros(T, dtype=S)
        self.trial_p_a_p = wp.zeros(T, dtype=S)
        self.trial_beta = wp.zeros(T, dtype=S)
        self.cg_active = wp.zeros(T, dtype=wp.int32)
        self.any_active = wp.zeros(1, dtype=wp.int32)
        self.stage_iters = wp.zeros(T, dtype=wp.int32)
        # hash grid sized to the scene so that one trial rarely wraps onto itself
        # (the particles still computed: removed ones are parked far below)
        x = st.x.numpy()[st.alive.numpy() != 0]
        extent = (np.ptp(x, axis=0) if len(x) else np.zeros(2)) + 2 * self.cell + 20.0
        dims = [min(256, 1 << max(2, int(math.ceil(math.log2(e / self.cell + 1))))) for e in extent]
        self.grid = wp.HashGrid(dims[0], dims[1], 3 * T + 1, device=dev)  # + 1: removed particles' plane

    # -- neighbour lists ------------------------------------------------------------
    def lift_points(self) -> None:
        """A rebuild's first part: every particle's point in the hash grid (its trial's plane)."""
        st = self.state
        wp.launch(self.k_nbr.lift_points, dim=st.P, inputs=[st.x, st.alive, st.trial_slot, st.T, self.cell, self.points])

    def build_lists(self) -> None:
        """A rebuild's third part, after the grid's build: the lists from the grid, and
        the longest list seen into self.overflow."""
        st = self.state
        self.overflow.zero_()
        wp.launch(
            self.k_nbr.build_lists,
            dim=st.P,
            inputs=[self.grid.id, self.points, st.x, st.alive, st.trial_slot, st.trial_running,
                    self.scalar(self.cutoff), float(self.cutoff + 1e-3)],
            outputs=[self.nbr, self.nbr_count, self.x_ref, self.overflow],
        )  # fmt: skip

    def rebuild_lists(self) -> None:
        st = self.state
        while True:
            self.lift_points()
            self.grid.build(self.points, self.cell)
            self.build_lists()
            longest = int(self.overflow.numpy()[0])
            if longest <= self.max_nbr:
                return
            self.max_nbr = longest + 8
            self.nbr = wp.zeros((st.P, self.max_nbr), dtype=wp.int32, device=self.device)
            self._step_graph = None  # the captured step holds the old list's pointer

    # -- one step -------------------------------------------------------------------
    def _stage_buffers(self, s: int):
        st = self.state
        x_in = st.x if s == 0 else self.xbuf[(s - 1) % 2]
        if s > 0:
            v_in = self.vbuf[(s - 1) % 2]
        elif self.config.numerics.solver == "lagged" and self.config.numerics.lagged_start == "step_mean":
            v_in = st.v_step
        else:
            v_in = st.v_last
        return x_in, v_in, self.xbuf[s % 2], self.vbuf[s % 2]

    def _pairs(self):
        """The pair lists the force gathers walk: the 2017 code's contact lists
        (Physics.pair_list = 'weeks2017'), else the neighbour lists."""
        st = self.state
        return (st.pairs, st.pair_count) if self.listed_pairs else (self.nbr, self.nbr_count)

    def _refresh_pairs(self, every_trial: bool = False) -> None:
        """Refresh the contact lists of the trials due, or of all (diagnostics at
        the current positions; kernels/neighbors.py refresh_pairs)."""
        st = self.state
        due = wp.ones(st.T, dtype=wp.int32) if every_trial else st.trial_refresh
        wp.launch(
            self.k_nbr.refresh_pairs,
            dim=st.P,
            inputs=[st.x, st.radius, st.alive, st.N, st.trial_running, due,
                    self.scalar(self.config.physics.coupling_range), self.nbr, self.nbr_count],
            outputs=[st.pairs, st.pair_count, self.pair_overflow],
        )  # fmt: skip

    def _stage_coefficients(self, s: int):
        tab, S = self.tableau, self.scalar
        a_next = tab.a[s + 1] if s + 1 < tab.stages else 0.0
        return S(a_next), S(tab.b[s]), int(s == 0), int(s == tab.stages - 1)

    def _reverse(self, s: int) -> int:
        """1 where lagged stage s walks the particles from the last (ALTERNATE_SWEEPS)."""
        return int(self.alternate_sweeps and s % 2 == 1)

    def _lagged_stage(self, s: int) -> None:
        st = self.state
        x_in, v_in, x_out, v_out = self._stage_buffers(s)
        wp.launch(
            self.k_solve.lagged_stage,
            dim=st.P,
            inputs=[self.model, x_in, v_in, st.x, st.radius, st.alive, st.N, *self._pairs(),
                    st.trial_running, st.trial_g, st.trial_exit_half, st.trial_floor,
                    self.scalar(self.config.numerics.dt), *self._stage_coefficients(s), self._reverse(s)],
            outputs=[v_out, self.ksum, x_out],
            block_dim=launch_block_dim(STAGE_LAUNCH_BOUNDS),
        )  # fmt: skip

    def _sum_per_trial(self, values, out) -> None:
        st = self.state
        wp.launch_tiled(
            self.k_solve.sum_per_trial, dim=[st.T], inputs=[values.reshape((st.T, st.N)), st.N, out], block_dim=REDUCE_TILE
        )

    def _conjugate_gradients(self, matvec, iterate) -> None:
        """Per-trial Jacobi-preconditioned CG on a system set up by a *_begin
        kernel (residual, direction, per-particle r.D^-1 r in per_particle[0] and
        rhs.D^-1 rhs in per_particle[1]).

        matvec(): launches A p -> a_dir, p . A p -> per_particle[1].  Each trial
        iterates until |r| <= tol |rhs| or max_cg_iter; trials stop independently
        (batch invariance), and the loop runs while any trial is active, as a
        conditional node inside a captured graph."""
        st, k, S = self.state, self.k_solve, self.scalar
        num = self.config.numerics
        res2, other = self.per_particle
        tol2 = S(num.tol**2)
        self._sum_per_trial(res2, self.trial_res2)
        self._sum_per_trial(other, self.trial_force2)
        self.any_active.zero_()
        self.stage_iters.zero_()
        wp.launch(k.cg_begin_trials, dim=st.T, inputs=[st.trial_running, self.trial_res2, self.trial_force2, tol2],
                  outputs=[self.cg_active, self.any_active])  # fmt: skip

        def iteration():
            matvec()
            self._sum_per_trial(other, self.trial_p_a_p)
            wp.launch(
                k.cg_step,
                dim=st.P,
                inputs=[st.alive, st.trial_slot, self.cg_active, self.trial_res2, self.trial_p_a_p, self.direction,
                        self.a_dir, self.diag],
                outputs=[iterate, self.res, res2],
            )
            self._sum_per_trial(res2, self.trial_new_res2)
            self.any_active.zero_()
            wp.launch(
                k.cg_trials,
                dim=st.T,
                inputs=[self.trial_force2, tol2, num.max_cg_iter, self.trial_new_res2],
                outputs=[self.trial_res2, self.trial_beta, self.stage_iters, st.trial_cg_iters, st.trial_cg_fail,
                         self.cg_active, self.any_active],
            )  # fmt: skip
            wp.launch(
                k.cg_new_direction,
                dim=st.P,
                inputs=[st.alive, st.trial_slot, self.cg_active, self.trial_beta, self.res, self.diag],
                outputs=[self.direction],
            )

        wp.capture_while(self.any_active, iteration)

    def _topology(self):
        st = self.state
        return [st.radius, st.alive, st.trial_slot, *self._pairs()]

    def _exact_stage(self, s: int) -> None:
        st, k, S = self.state, self.k_solve, self.scalar
        x_in, v_in, x_out, v_out = self._stage_buffers(s)
        wp.launch(
            k.cg_begin,
            dim=st.P,
            inputs=[self.model, x_in, v_in, *self._topology(), st.trial_running, st.trial_g, st.trial_exit_half, st.trial_floor],
            outputs=[v_out, self.diag, self.res, self.direction, *self.per_particle],
        )  # fmt: skip
        self._conjugate_gradients(
            lambda: wp.launch(
                k.cg_matvec,
                dim=st.P,
                inputs=[self.model, x_in, *self._topology(), self.cg_active, self.diag, self.direction],
                outputs=[self.a_dir, self.per_particle[1]],
            ),
            v_out,
        )
        wp.launch(
            k.exact_advance,
            dim=st.P,
            inputs=[st.alive, st.trial_slot, st.trial_running, v_out, st.x, S(self.config.numerics.dt), *self._stage_coefficients(s)],
            outputs=[self.ksum, x_out],
        )

    def _implicit_step(self) -> None:
        """Linearly implicit Euler: (C + bL + dt K) dx = dt F(x0), x1 = x0 + dx."""
        st, k, S = self.state, self.k_solve, self.scalar
        dt = S(self.config.numerics.dt)
        trial_terms = [st.trial_g, st.trial_exit_half, st.trial_floor]
        wp.launch(
            k.implicit_begin,
            dim=st.P,
            inputs=[self.model, st.x, st.v_step, *self._topology(), st.trial_running, *trial_terms, dt],
            outputs=[self.dx, self.diag, self.res, self.direction, *self.per_particle],
        )  # fmt: skip
        self._conjugate_gradients(
            lambda: wp.launch(
                k.implicit_matvec,
                dim=st.P,
                inputs=[self.model, st.x, *self._topology(), self.cg_active, *trial_terms, dt, self.direction],
                outputs=[self.a_dir, self.per_particle[1]],
            ),
            self.dx,
        )
        wp.launch(
            k.implicit_finish,
            dim=st.P,
            inputs=[st.alive, st.trial_slot, st.trial_running, self.dx, st.x, dt],
            outputs=[self.xbuf[0], self.vbuf[0], self.ksum],
        )

    def launch_step(self) -> None:
        """One step through a captured graph: the step's launches are recorded once
        (with their data-dependent CG loop as a conditional node) and replayed,
        which removes Python's launch overhead on the CPU and CUDA alike."""
        if self._step_graph is None:
            with wp.ScopedCapture(device=self.device) as capture:
                self.step()
            self._step_graph = capture.graph
        wp.capture_launch(self._step_graph)

    def _step_end(self):
        """The end-of-step arrays and constants (kernels/integrate.py StepEnd)."""
        st, S = self.state, self.scalar
        num, pr = self.config.numerics, self.config.protocol
        end = self.k_int.StepEnd()
        end.dt, end.skin_half, end.removal_y = S(num.dt), S(0.5 * num.skin), S(pr.removal_y)
        end.clog_component = CLOG_VY if pr.clog_component == "vy" else CLOG_SPEED
        end.check_mode = int(pr.check_every is not None)
        end.settle_step_test = int(self.config.scene.fill != "weeks2017")
        for name in ("radius", "trial_status", "trial_time", "x", "v_last", "v_step", "reversals", "reversal_speed",
                     "alive", "exited", "exit_time", "trial_check", "trial_removed"):  # fmt: skip
            setattr(end, name, getattr(st, name))
        for name in ("x_ref", "part_vmax", "part_vymax", "part_in_hopper", "trial_unstable", "chunk_vmax", "stale"):
            setattr(end, name, getattr(self, name))
        return end

    def step(self) -> None:
        """Advance every running trial by one step of dt."""
        st, S = self.state, self.scalar
        num = self.config.numerics
        last = self.tableau.stages - 1
        end = self._step_end()
        if self.listed_pairs:
            self._refresh_pairs()
        if self.tableau.name != "implicit" and num.solver == "lagged" and last > 0:
            # the last stage and the end of step fused into one kernel (one pass over the
            # particles less; BENCHMARKS.md): stages 0 .. last-1 as usual, then that.
            # Not for one-stage methods: their stage reads the committed x and v_last,
            # which the fused kernel overwrites while neighbours still read them.
            for s in range(last):
                self._lagged_stage(s)
            x_in, v_in, _, _ = self._stage_buffers(last)
            wp.launch(
                self.k_int.lagged_last_stage,
                dim=st.P,
                inputs=[self.model, x_in, v_in, st.N, *self._pairs(), st.trial_running, st.trial_g,
                        st.trial_exit_half, st.trial_floor, self.ksum, S(self.tableau.b[last]), self._reverse(last), end],
                block_dim=launch_block_dim(LAST_STAGE_LAUNCH_BOUNDS),
            )  # fmt: skip
        else:
            if self.tableau.name == "implicit":
                self._implicit_step()
            else:
                stage = self._exact_stage if num.solver == "exact" else self._lagged_stage
                for s in range(self.tableau.stages):
                    stage(s)
            wp.launch(
                self.k_int.finalize_step,
                dim=st.P,
                inputs=[self.xbuf[last % 2], self.vbuf[last % 2], self.ksum, st.trial_slot, st.trial_running, st.trial_g, end],
            )  # fmt: skip
        per_trial = (st.T, st.N)
        wp.launch_tiled(
            self.k_int.reduce_trials,
            dim=[st.T],
            inputs=[self.part_in_hopper.reshape(per_trial), self.part_vmax.reshape(per_trial), self.part_vymax.reshape(per_trial), st.N,
                    self._trial_update()],
            block_dim=REDUCE_TILE,
        )  # fmt: skip

    def _trial_update(self):
        """The per-trial state machine's arrays and constants (kernels/integrate.py TrialUpdate)."""
        st, S = self.state, self.scalar
        num, pr = self.config.numerics, self.config.protocol
        u = self.k_int.TrialUpdate()
        u.dt, u.n_stages = float(num.dt), self.tableau.stages
        u.settle_speed, u.clog_speed = S(pr.settle_speed), S(pr.clog_speed)
        u.check_every = float(pr.check_every) if pr.check_every is not None else -1.0
        u.pair_list = self.model.pair_list
        for name in ("trial_max_time", "trial_max_settle", "trial_status", "trial_running", "trial_floor", "trial_time",
                     "trial_settle_time", "trial_steps", "trial_evals", "trial_remaining", "trial_g", "trial_check",
                     "trial_check_timer", "trial_rebuild_timer", "trial_refresh_timer", "trial_refresh",
                     "trial_removed"):  # fmt: skip
            setattr(u, name, getattr(st, name))
        for name in ("trial_vmax", "trial_vymax", "trial_in_hopper", "trial_unstable"):
            setattr(u, name, getattr(self, name))
        return u

    def launch_steps(self, n: int) -> None:
        """n steps of every running trial (n replays of the captured step)."""
        for _ in range(n):
            self.launch_step()

    # -- diagnostics (tests, analysis of states) -----------------------------------------
    def force_and_diagonal(self) -> tuple[np.ndarray, np.ndarray]:
        """At the current positions: the velocity-independent force F (P, 2)
        [F0] (contact + wall + gravity) and the diagonal c R_i^2 + b n_i (P,) of
        (C + b L), both float64 numpy arrays."""
        st = self.state
        with wp.ScopedDevice(self.device):
            self.rebuild_lists()
            if self.listed_pairs:
                self._refresh_pairs(every_trial=True)
            zero = wp.zeros_like(st.v_last)
            wp.launch(
                self.k_solve.cg_begin,
                dim=st.P,
                inputs=[self.model, st.x, zero, st.radius, st.alive, st.trial_slot, *self._pairs(),
                        st.trial_running, st.trial_g, st.trial_exit_half, st.trial_floor],
                outputs=[self.vbuf[0], self.diag, self.res, self.direction, *self.per_particle],
            )  # fmt: skip
            return self.res.numpy().astype(np.float64), self.diag.numpy().astype(np.float64)

    def stage_velocity(self) -> np.ndarray:
        """The velocities (P, 2) float64 that the configured solver gives at the
        current positions (lagged: one sweep from the state's last velocities)."""
        with wp.ScopedDevice(self.device):
            self.rebuild_lists()
            if self.listed_pairs:
                self._refresh_pairs(every_trial=True)
            (self._exact_stage if self.config.numerics.solver == "exact" else self._lagged_stage)(0)
            return self.vbuf[0].numpy().astype(np.float64)

    # -- the loop -------------------------------------------------------------------
    def run(
        self,
        progress: Callable[[np.ndarray, np.ndarray], None] | None = None,
        max_steps: int | None = None,
        on_finished: Callable[[list[TrialResult]], None] | None = None,
        collect: bool = True,
    ) -> list[TrialResult]:
        """Run until every trial has ended; return one result per trial, in order.

        progress(status (T,) int32, remaining (T,) int32) is called after every chunk.
        max_steps: stop after this many steps of the batch (for benchmarks).
        on_finished(results): called after a chunk with the trials that ended in it
        (each trial once), so that a long batch archives its early finishers
        while the rest run on (nothing finished is lost if the run is killed).
        collect: False returns [] instead of every trial's result (benchmarks: a
        campaign collects a trial's result once, at its end).
        """
        dt = self.config.numerics.dt
        chunk = self._chunk  # carried over from an earlier run() of this batch
        done_steps = 0
        t0 = time.perf_counter()
        with wp.ScopedDevice(self.device):
            while True:
                st = self.state
                running = st.trial_running.numpy()
                if on_finished is not None:
                    ended = self._origin[(running == 0) & ~self._reported[self._origin]]
                    if len(ended):
                        self._reported[ended] = True
                        self.wall_time += time.perf_counter() - t0
                        t0 = time.perf_counter()
                        on_finished(self.results(ended))
                if not running.any() or (max_steps is not None and done_steps >= max_steps):
                    break
                n_running = int(running.sum())
                if (self.save_every is None and n_running <= self.compact_fraction * st.T
                        and st.T - n_running >= COMPACT_MIN_TRIALS):  # fmt: skip
                    self.compact()
                    st = self.state
                    running = st.trial_running.numpy()
                self.rebuild_lists()
                snap = self._snapshot = self.state.snapshot(self._snapshot) if chunk > 1 else None
                self.stale.zero_()
                self.chunk_vmax.zero_()
                n = chunk if max_steps is None else min(chunk, max_steps - done_steps)
                if self.save_every is not None:
                    n = min(n, self.save_every - done_steps % self.save_every)
                self.launch_steps(n)
                if self.listed_pairs and int(self.pair_overflow.numpy()[0]) > 0:
                    raise RuntimeError(f"a contact list outgrew its {MAX_PAIRS} places (hopper/engine.py MAX_PAIRS)")
                stale = bool(self.stale.numpy()[0])
                if stale and snap is not None:
                    self.state.restore(snap)
                    chunk = max(1, chunk // 4)
                    continue
                done_steps += n
                if self.save_every is not None and done_steps % self.save_every == 0:
                    self._save_frame(running)
                vmax = float(self.chunk_vmax.numpy()[0])
                if stale:
                    # one step moved a particle past half the skin: finalize_step has
                    # flagged its trial unstable; the others go on one step a chunk
                    chunk = 1
                else:
                    reach = CHUNK_REACH * self.config.numerics.skin / max(vmax * dt, 1e-300)
                    chunk = int(max(1, min(MAX_CHUNK_STEPS, reach, 2 * chunk)))
                if progress is not None:
                    progress(st.trial_status.numpy(), st.trial_remaining.numpy())
            wp.synchronize_device(self.device)
        self._chunk = chunk
        self.wall_time += time.perf_counter() - t0
        return self.results() if collect else []

    def _save_frame(self, was_running: np.ndarray) -> None:
        st = self.state
        x = st.x.numpy().astype(np.float32).reshape(st.T, st.N, 2)
        alive = st.alive.numpy().reshape(st.T, st.N)
        steps = st.trial_steps.numpy()
        for k in np.flatnonzero(was_running):
            frame = x[k].copy()
            frame[alive[k] == 0] = np.nan
            self._frames[self._origin[k]].append(frame)
            self._frame_steps[self._origin[k]].append(int(steps[k]))

    # -- checkpoints ------------------------------------------------------------------
    def checkpoint(self) -> dict[str, np.ndarray]:
        """The state of the trials still running, one row per trial: what
        :meth:`resume_trials` needs to continue them.  Keys: 'w_over_d', 'g', 'seed'
        (K,), 'radius' (K, N) [<R>] (to check the fill against), and every array of
        BatchState.EVOLVING, per-particle ones as (K, N, ...), per-trial ones (K,).
        Taken between chunks (the loop's state lives on the device only then)."""
        st = self.state
        rows = np.flatnonzero(st.trial_running.numpy())
        out: dict[str, np.ndarray] = {
            "w_over_d": np.array([self.trials[self._origin[k]].w_over_d for k in rows], dtype=np.float64),
            "g": np.array([self.trials[self._origin[k]].g for k in rows], dtype=np.float64),
            "seed": np.array([self.trials[self._origin[k]].seed for k in rows], dtype=np.int64),
            "radius": self.initial_radii[self._origin[rows]],
        }
        for name in BatchState.EVOLVING:
            if name in ("pairs", "pair_count") and not self.listed_pairs:
                continue  # unused without the 2017 contact list (and the largest per-particle array)
            values = getattr(st, name).numpy()
            if not name.startswith("trial_"):
                values = values.reshape(st.T, st.N, *values.shape[1:])
            if name == "pairs":  # slot indices -> indices within the trial
                values = values - (np.arange(st.T, dtype=np.int32) * st.N)[:, None, None]
            out[name] = values[rows]
        return out

    ADDED_STATE = frozenset({"pairs", "pair_count", "trial_check", "trial_check_timer", "trial_rebuild_timer",
                             "trial_refresh_timer", "trial_refresh", "trial_removed"})  # fmt: skip
    """Evolving arrays that checkpoints written before them lack: used only by the
    2017-code options (Physics.pair_list, Protocol.check_every), which those
    checkpoints' configurations cannot have, so their fresh values are right."""

    def resume_trials(self, saved: dict[str, np.ndarray], rows: Sequence[int], slots: Sequence[int]) -> None:
        """Put rows `rows` of a :meth:`checkpoint` into trial slots `slots` of this
        batch (before :meth:`run`).  A trial's future depends only on its own state
        (sorted neighbour sums; lists rebuilt at every chunk start), so it goes on
        bit for bit as if never stopped, on the device that saved it.  Raises
        ConfigError if a row is not of the slot's trial (condition, seed, radii)."""
        st = self.state
        rows, slots = np.asarray(rows, dtype=np.intp), np.asarray(slots, dtype=np.intp)
        for r, k in zip(rows, slots):
            spec = self.trials[self._origin[k]]
            same = (float(saved["w_over_d"][r]), float(saved["g"][r]), int(saved["seed"][r])) == (spec.w_over_d, spec.g, spec.seed)
            if not same or not np.array_equal(saved["radius"][r], self.initial_radii[self._origin[k]]):
                raise ConfigError(
                    f"checkpoint row {r} is not trial (w/d {spec.w_over_d:g}, g {spec.g:g}, seed {spec.seed}) "
                    "of this configuration (another seed, or a fill made by another version)"
                )
        for name in BatchState.EVOLVING:
            target = getattr(st, name)
            values = target.numpy()
            view = values if name.startswith("trial_") else values.reshape(st.T, st.N, *values.shape[1:])
            if name not in saved and name in self.ADDED_STATE:
                continue  # a checkpoint from before this array existed: it keeps its fresh value
            rows_values = saved[name][rows]
            if name == "pairs":  # indices within the trial -> this batch's slot indices
                rows_values = rows_values + (slots.astype(np.int32) * st.N)[:, None, None]
            view[slots] = rows_values
            target.assign(values)

    def compact(self) -> None:
        """Drop the ended trials from the state: keep their results, move the
        running ones into a batch of their own (checkpoint -> resume_trials, so
        they go on bit for bit), and start the next chunk from fresh lists and a
        fresh step graph.  Trials keep their indices in results()."""
        st = self.state
        running = st.trial_running.numpy()
        slots = np.flatnonzero(running)
        ended = np.flatnonzero(running == 0)
        for k, result in zip(self._origin[ended], self._results_at_slots(ended)):
            self._kept.setdefault(int(k), result)
        saved = self.checkpoint()
        origin = self._origin[slots]
        specs = [self.trials[k] for k in origin]
        with wp.ScopedDevice(self.device):
            self.state = BatchState(self.scalar, self.device, saved["x"].reshape(-1, 2), self.initial_radii[origin].reshape(-1),
                                    specs, self.config)  # fmt: skip
            self._origin = origin
            self._setup_scratch()
            rows = np.arange(len(origin))
            self.resume_trials(saved, rows, rows)
        self._step_graph = None
        self._snapshot = None

    # -- results --------------------------------------------------------------------
    def results(self, indices: Sequence[int] | None = None) -> list[TrialResult]:
        """The trials' results (all, or those at `indices`, in that order)."""
        indices = range(len(self.trials)) if indices is None else [int(k) for k in indices]
        slot_of = {int(k): s for s, k in enumerate(self._origin)}
        live = [k for k in indices if k not in self._kept]
        computed = dict(zip(live, self._results_at_slots([slot_of[k] for k in live])))
        return [self._kept[k] if k in self._kept else computed[k] for k in indices]

    def _results_at_slots(self, slots: Sequence[int]) -> list[TrialResult]:
        """The results of the trials in these slots of the state, in that order."""
        st = self.state
        N = st.N
        status = st.trial_status.numpy()
        t_end = st.trial_time.numpy()
        t_settle = st.trial_settle_time.numpy()
        steps = st.trial_steps.numpy()
        evals = st.trial_evals.numpy()
        cg_iters = st.trial_cg_iters.numpy()
        cg_fail = st.trial_cg_fail.numpy()
        x = st.x.numpy().astype(np.float64).reshape(st.T, N, 2)
        exited = st.exited.numpy().reshape(st.T, N)
        exit_time = st.exit_time.numpy().reshape(st.T, N)
        cause = self.trial_unstable.numpy()
        out = []
        for k in slots:
            spec = self.trials[self._origin[k]]
            code = int(status[k])
            outcome = STATUS_NAMES.get(code, "running")
            keep = np.flatnonzero(exited[k] == 0).astype(np.int32)
            message = ""
            if code == UNSTABLE:
                what = (
                    f"a particle's step velocity reversed at each of {CHATTER_STEPS} steps without decaying (chatter)"
                    if cause[k] == CHATTER
                    else "a velocity became non-finite, or a particle moved more than half its radius in one step"
                )
                message = (
                    f"the integration blew up ({what}) {t_settle[k] + t_end[k]:.4g} time units into the trial, with integrator "
                    f"{self.tableau.name}"
                    + (f", solver {self.config.numerics.solver}" if self.tableau.name != "implicit" else "")
                    + f", dt = {self.config.numerics.dt:g}: "
                    + (
                        "the implicit step outran the motion it can follow; try a smaller --dt"
                        if self.tableau.name == "implicit"
                        else "dt is past this method's stability limit (measured: about 2.1 for euler and heun, 2.9 for "
                        "rk4, 1.8-2.0 with the lagged solver on a settled pile; 0.69 and 0.96 for a lone small disk on a "
                        "wall; docs/numerics.md); try a smaller --dt (the paper's is 0.1) or --integrator implicit"
                    )
                )
            elif cg_fail[k]:
                message = f"conjugate gradients hit max_cg_iter in {int(cg_fail[k])} stages"
            positions, radii = x[k, keep].copy(), self.initial_radii[self._origin[k], keep].copy()
            out.append(
                TrialResult(
                    seed=spec.seed,
                    w_over_d=spec.w_over_d,
                    g=spec.g,
                    n_particles=N,
                    outcome=outcome,
                    n_remaining=int(len(keep)),
                    n_exited=int(N - len(keep)),
                    t_end=float(t_end[k]),
                    t_settle=float(t_settle[k]),
                    steps=int(steps[k]),
                    force_evals=int(evals[k]),
                    cg_iters=int(cg_iters[k]),
                    wall_time=self.wall_time / len(self.trials),
                    exit_times=exit_time[k].copy(),
                    final_ids=keep,
                    final_positions=positions,
                    final_radii=radii,
                    message=message,
                    frames=np.array(self._frames[self._origin[k]], dtype=np.float32).reshape(-1, N, 2),
                    frame_steps=np.array(self._frame_steps[self._origin[k]], dtype=np.int64),
                )
            )
        return out


def simulate(config: SimConfig, trials: Sequence[TrialSpec], device: str = "cpu", progress=None) -> list[TrialResult]:
    """Run one batch of trials; see :class:`Simulation`."""
    return Simulation(config, trials, device).run(progress)
