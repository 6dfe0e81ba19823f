"""One step of every running trial of a batch: the three solvers (docs/numerics.md).

- :class:`LaggedRK`: explicit Runge-Kutta whose stage velocities are one Jacobi
  sweep of (C + bL) v = F with the neighbours' velocities of the stage before (the
  2017 reference code).
- :class:`ExactRK`: explicit Runge-Kutta whose stage velocities solve
  (C + bL) v = F by :func:`conjugate_gradients` to Numerics.tol (the paper's model).
- :class:`ImplicitEuler`: linearly implicit Euler, (C + bL + dt K) dx = dt F(x0),
  x1 = x0 + dx, one CG solve a step.

Each ends its step in the same end-of-step kernels (kernels/step_end.py: commit,
exits, removals), then the per-trial state machine (kernels/trial_state.py,
:func:`end_trials`).
"""

from __future__ import annotations

from dataclasses import dataclass
from types import SimpleNamespace
from typing import Callable

import warp as wp

from hopper import certificate
from hopper.config import SimConfig, Tuning
from hopper.engine.neighbors import NeighborList
from hopper.engine.state import BatchState
from hopper.kernels.cg import REDUCE_TILE
from hopper.kernels.lagged import LAST_STAGE_LAUNCH_BOUNDS, STAGE_LAUNCH_BOUNDS
from hopper.kernels.stage import Tableau, launch_block_dim
from hopper.kernels.step_end import CLOG_SPEED, CLOG_VY


class StageBuffers:
    """The stages' positions and velocities, in ping-pong rows: stage s writes row
    s % 2 and reads row (s - 1) % 2.  x_stage, v_stage: vec2 (2, P) [<R>],
    [<R>/time]; ksum: vec2 (P,) [<R>/time], the running sum_s b_s k_s."""

    def __init__(self, vec2, P: int):
        self.x_stage = wp.zeros((2, P), dtype=vec2)
        self.v_stage = wp.zeros((2, P), dtype=vec2)
        self.xbuf = [self.x_stage[0], self.x_stage[1]]
        self.vbuf = [self.v_stage[0], self.v_stage[1]]
        self.ksum = wp.zeros(P, dtype=vec2)


class StepEndBuffers:
    """What the end of a step writes besides the state.  Per particle (P,), scalar:
    part_vmax (clog metric / g above the exit), part_vymax (|v_y| / g above the
    exit), part_in_hopper (1 or 0); per trial (T,): their reductions trial_vmax,
    trial_vymax, trial_in_hopper (an exact count held in the scalar type), and
    trial_unstable (int32, kernels/step_end.py BLOW_UP or CHATTER).  Per batch
    (1,): chunk_vmax (scalar, the fastest step speed of the chunk), stale (int32,
    some list went stale), pair_overflow (int32, the longest contact list that
    did not fit)."""

    def __init__(self, scalar, P: int, T: int):
        self.part_vmax = wp.zeros(P, dtype=scalar)
        self.part_vymax = wp.zeros(P, dtype=scalar)
        self.part_in_hopper = wp.zeros(P, dtype=scalar)
        self.trial_vmax = wp.zeros(T, dtype=scalar)
        self.trial_vymax = wp.zeros(T, dtype=scalar)
        self.trial_in_hopper = wp.zeros(T, dtype=scalar)
        self.trial_unstable = wp.zeros(T, dtype=wp.int32)
        self.chunk_vmax = wp.zeros(1, dtype=scalar)
        self.stale = wp.zeros(1, dtype=wp.int32)
        self.pair_overflow = wp.zeros(1, dtype=wp.int32)


class CGBuffers:
    """Conjugate-gradient work arrays.  Per particle (P,): diag (scalar, the Jacobi
    preconditioner c R^2 + b n), res, direction, a_dir (vec2: r, p, A p), dx (vec2
    [<R>], the implicit step's displacement), per_particle (two scalar arrays of
    per-particle terms of the per-trial dot products).  Per trial (T,): the scalar
    dot products trial_res2 (r.D^-1 r), trial_force2 (rhs.D^-1 rhs), trial_new_res2,
    trial_p_a_p, trial_beta; cg_active and stage_iters (int32).  any_active: int32
    (1,), the captured loop's condition."""

    def __init__(self, scalar, vec2, P: int, T: int):
        self.diag = wp.zeros(P, dtype=scalar)
        self.res = wp.zeros(P, dtype=vec2)
        self.direction = wp.zeros(P, dtype=vec2)
        self.a_dir = wp.zeros(P, dtype=vec2)
        self.dx = wp.zeros(P, dtype=vec2)
        self.per_particle = [wp.zeros(P, dtype=scalar) for _ in range(2)]
        self.trial_res2 = wp.zeros(T, dtype=scalar)
        self.trial_force2 = wp.zeros(T, dtype=scalar)
        self.trial_new_res2 = wp.zeros(T, dtype=scalar)
        self.trial_p_a_p = wp.zeros(T, dtype=scalar)
        self.trial_beta = wp.zeros(T, dtype=scalar)
        self.cg_active = wp.zeros(T, dtype=wp.int32)
        self.any_active = wp.zeros(1, dtype=wp.int32)
        self.stage_iters = wp.zeros(T, dtype=wp.int32)


@dataclass
class StepContext:
    """What a step reads: the configuration, the compiled kernels and model, and
    the batch's state, lists and work arrays."""

    config: SimConfig
    tuning: Tuning
    scalar: object
    tableau: Tableau
    model: object
    kernels: SimpleNamespace  # by module of kernels/: .nbr, .lagged, .exact, .implicit, .cg, .step_end, .trial_state
    state: BatchState
    neighbors: NeighborList
    stage: StageBuffers
    end: StepEndBuffers
    cg: CGBuffers
    listed_pairs: bool

    def pairs(self):
        """The pair lists the force gathers walk: the 2017 code's contact lists
        (Physics.pair_list = 'weeks2017'), else the neighbour lists."""
        st, nl = self.state, self.neighbors
        return (st.pairs, st.pair_count) if self.listed_pairs else (nl.nbr, nl.nbr_count)

    def topology(self):
        st = self.state
        return [st.radius, st.alive, st.trial_slot, *self.pairs()]

    def trial_terms(self):
        """Gravity, exit half-width and floor of each trial, (T,) each."""
        st = self.state
        return [st.trial_g, st.trial_exit_half, st.trial_floor]

    def stage_buffers(self, s: int):
        """(x_in, v_in, x_out, v_out) of RK stage s."""
        st, b = self.state, self.stage
        x_in = st.x if s == 0 else b.xbuf[(s - 1) % 2]
        if s > 0:
            v_in = b.vbuf[(s - 1) % 2]
        elif self.config.numerics.solver == "lagged" and self.config.numerics.lagged_start == "step_mean":
            v_in = st.v_step
        else:
            v_in = st.v_last
        return x_in, v_in, b.xbuf[s % 2], b.vbuf[s % 2]

    def stage_coefficients(self, s: int):
        """(a[s + 1], b[s], first, last) of stage s as the stage kernels take them."""
        tab, S = self.tableau, self.scalar
        a_next = tab.a[s + 1] if s + 1 < tab.stages else 0.0
        return S(a_next), S(tab.b[s]), int(s == 0), int(s == tab.stages - 1)

    def refresh_pairs(self, every_trial: bool = False) -> None:
        """Refresh the contact lists of the trials due, or of all (diagnostics at
        the current positions; kernels/neighbors.py refresh_pairs)."""
        st, nl = self.state, self.neighbors
        due = wp.ones(st.T, dtype=wp.int32) if every_trial else st.trial_refresh
        wp.launch(
            self.kernels.nbr.refresh_pairs,
            dim=st.P,
            inputs=[st.x, st.radius, st.alive, st.N, st.trial_running, due,
                    self.scalar(self.config.physics.coupling_range), nl.nbr, nl.nbr_count],
            outputs=[st.pairs, st.pair_count, self.end.pair_overflow],
        )  # fmt: skip


def sum_per_trial(ctx: StepContext, values, out) -> None:
    """out[t] = the sum of values over trial t's particles (one tile block per trial)."""
    st = ctx.state
    wp.launch_tiled(
        ctx.kernels.cg.sum_per_trial, dim=[st.T], inputs=[values.reshape((st.T, st.N)), st.N, out], block_dim=REDUCE_TILE
    )


def conjugate_gradients(ctx: StepContext, matvec: Callable[[], None], iterate) -> None:
    """Per-trial Jacobi-preconditioned CG on a system set up by a *_begin kernel
    (residual, direction, per-particle r.D^-1 r in per_particle[0] and rhs.D^-1 rhs
    in per_particle[1]).

    matvec(): launches A p -> a_dir, p . A p -> per_particle[1].  Each trial
    iterates until |r| <= tol |rhs| or max_cg_iter; trials stop independently
    (batch invariance), and the loop runs while any trial is active, as a
    conditional node inside a captured graph."""
    st, k, cg, S = ctx.state, ctx.kernels.cg, ctx.cg, ctx.scalar
    num = ctx.config.numerics
    res2, other = cg.per_particle
    tol2 = S(num.tol**2)
    sum_per_trial(ctx, res2, cg.trial_res2)
    sum_per_trial(ctx, other, cg.trial_force2)
    cg.any_active.zero_()
    cg.stage_iters.zero_()
    wp.launch(k.cg_begin_trials, dim=st.T, inputs=[st.trial_running, cg.trial_res2, cg.trial_force2, tol2],
              outputs=[cg.cg_active, cg.any_active])  # fmt: skip

    def iteration():
        matvec()
        sum_per_trial(ctx, other, cg.trial_p_a_p)
        wp.launch(
            k.cg_step,
            dim=st.P,
            inputs=[st.alive, st.trial_slot, cg.cg_active, cg.trial_res2, cg.trial_p_a_p, cg.direction, cg.a_dir, cg.diag],
            outputs=[iterate, cg.res, res2],
        )
        sum_per_trial(ctx, res2, cg.trial_new_res2)
        cg.any_active.zero_()
        wp.launch(
            k.cg_trials,
            dim=st.T,
            inputs=[cg.trial_force2, tol2, num.max_cg_iter, cg.trial_new_res2],
            outputs=[cg.trial_res2, cg.trial_beta, cg.stage_iters, st.trial_cg_iters, st.trial_cg_fail,
                     cg.cg_active, cg.any_active],
        )  # fmt: skip
        wp.launch(
            k.cg_new_direction,
            dim=st.P,
            inputs=[st.alive, st.trial_slot, cg.cg_active, cg.trial_beta, cg.res, cg.diag],
            outputs=[cg.direction],
        )

    wp.capture_while(cg.any_active, iteration)


def step_end_args(ctx: StepContext):
    """The end-of-step arrays and constants (kernels/step_end.py StepEnd)."""
    st, S = ctx.state, ctx.scalar
    num, pr = ctx.config.numerics, ctx.config.protocol
    end = ctx.kernels.step_end.StepEnd()
    end.dt, end.skin_half, end.removal_y = S(num.dt), S(0.5 * num.skin), S(pr.removal_y)
    end.clog_component = CLOG_VY if pr.clog_component == "vy" else CLOG_SPEED
    end.check_mode = int(pr.check_every is not None)
    end.settle_step_test = int(ctx.config.scene.fill != "weeks2017")
    for name in ("radius", "trial_status", "trial_time", "x", "v_last", "v_step", "reversals", "reversal_speed",
                 "alive", "exited", "exit_time", "trial_check", "trial_removed"):  # fmt: skip
        setattr(end, name, getattr(st, name))
    end.x_ref = ctx.neighbors.x_ref
    for name in ("part_vmax", "part_vymax", "part_in_hopper", "trial_unstable", "chunk_vmax", "stale"):
        setattr(end, name, getattr(ctx.end, name))
    return end


def trial_update_args(ctx: StepContext):
    """The per-trial state machine's arrays and constants (kernels/trial_state.py TrialUpdate)."""
    st, S = ctx.state, ctx.scalar
    num, pr = ctx.config.numerics, ctx.config.protocol
    u = ctx.kernels.trial_state.TrialUpdate()
    u.dt, u.n_stages = float(num.dt), ctx.tableau.stages
    u.settle_speed, u.clog_speed = S(pr.settle_speed), S(pr.clog_speed)
    u.check_every = float(pr.check_every) if pr.check_every is not None else -1.0
    u.pair_list = ctx.model.pair_list
    for name in ("trial_max_time", "trial_max_settle", "trial_status", "trial_running", "trial_floor", "trial_time",
                 "trial_settle_time", "trial_steps", "trial_evals", "trial_remaining", "trial_g", "trial_check",
                 "trial_check_timer", "trial_rebuild_timer", "trial_refresh_timer", "trial_refresh",
                 "trial_removed"):  # fmt: skip
        setattr(u, name, getattr(st, name))
    for name in ("trial_vmax", "trial_vymax", "trial_in_hopper", "trial_unstable"):
        setattr(u, name, getattr(ctx.end, name))
    u.cert = certificate.struct(st, ctx.config, S)
    return u


def end_trials(ctx: StepContext) -> None:
    """The per-trial reductions of the end of step and the trials' state machine."""
    st, e = ctx.state, ctx.end
    per_trial = (st.T, st.N)
    wp.launch_tiled(
        ctx.kernels.trial_state.reduce_trials,
        dim=[st.T],
        inputs=[e.part_in_hopper.reshape(per_trial), e.part_vmax.reshape(per_trial), e.part_vymax.reshape(per_trial), st.N,
                trial_update_args(ctx)],
        block_dim=REDUCE_TILE,
    )  # fmt: skip


def finalize_step(ctx: StepContext, end) -> None:
    """Commit the last stage's result (kernels/step_end.py finalize_step)."""
    st, b = ctx.state, ctx.stage
    last = ctx.tableau.stages - 1
    wp.launch(
        ctx.kernels.step_end.finalize_step,
        dim=st.P,
        inputs=[b.xbuf[last % 2], b.vbuf[last % 2], b.ksum, st.trial_slot, st.trial_running, st.trial_g, end],
    )


class Stepper:
    """One step of every running trial: refresh the 2017 contact lists when due,
    advance, then the per-trial state machine."""

    def __init__(self, ctx: StepContext):
        self.ctx = ctx

    def step(self) -> None:
        end = step_end_args(self.ctx)
        if self.ctx.listed_pairs:
            self.ctx.refresh_pairs()
        self.advance(end)
        end_trials(self.ctx)

    def advance(self, end) -> None:
        raise NotImplementedError

    def stage(self, s: int) -> None:
        """RK stage s: the stage velocity into v_out, the positions of stage s + 1
        into x_out, b_s k_s into ksum."""
        raise NotImplementedError


class LaggedRK(Stepper):
    """RK stages of one Jacobi sweep each, v_i = (F_i + b sum_j v_j) / (c R_i^2 + b n_i)
    with v_j of the stage before (kernels/lagged.py lagged_row)."""

    def reverse(self, s: int) -> int:
        """1 where stage s walks the particles from the last (Tuning.alternate_sweeps)."""
        return int(self.ctx.tuning.alternate_sweeps and s % 2 == 1)

    def stage(self, s: int) -> None:
        ctx = self.ctx
        st = ctx.state
        x_in, v_in, x_out, v_out = ctx.stage_buffers(s)
        wp.launch(
            ctx.kernels.lagged.lagged_stage,
            dim=st.P,
            inputs=[ctx.model, x_in, v_in, st.x, st.radius, st.alive, st.N, *ctx.pairs(), st.trial_running, *ctx.trial_terms(),
                    ctx.scalar(ctx.config.numerics.dt), *ctx.stage_coefficients(s), self.reverse(s)],
            outputs=[v_out, ctx.stage.ksum, x_out],
            block_dim=launch_block_dim(STAGE_LAUNCH_BOUNDS),
        )  # fmt: skip

    def advance(self, end) -> None:
        ctx = self.ctx
        last = ctx.tableau.stages - 1
        if last == 0:
            # a one-stage method's stage reads the committed x and v_last, which the
            # fused last stage would overwrite while neighbours still read them
            self.stage(0)
            finalize_step(ctx, end)
            return
        # the last stage and the end of step fused into one kernel (one pass over the
        # particles less; BENCHMARKS.md)
        for s in range(last):
            self.stage(s)
        st = ctx.state
        x_in, v_in, _, _ = ctx.stage_buffers(last)
        wp.launch(
            ctx.kernels.lagged.lagged_last_stage,
            dim=st.P,
            inputs=[ctx.model, x_in, v_in, st.N, *ctx.pairs(), st.trial_running, *ctx.trial_terms(),
                    ctx.stage.ksum, ctx.scalar(ctx.tableau.b[last]), self.reverse(last), end],
            block_dim=launch_block_dim(LAST_STAGE_LAUNCH_BOUNDS),
        )  # fmt: skip


class ExactRK(Stepper):
    """RK stages whose velocities solve (C + bL) v = F by conjugate gradients."""

    def stage(self, s: int) -> None:
        ctx = self.ctx
        st, k, cg = ctx.state, ctx.kernels.exact, ctx.cg
        x_in, v_in, x_out, v_out = ctx.stage_buffers(s)
        wp.launch(
            k.cg_begin,
            dim=st.P,
            inputs=[ctx.model, x_in, v_in, *ctx.topology(), st.trial_running, *ctx.trial_terms()],
            outputs=[v_out, cg.diag, cg.res, cg.direction, *cg.per_particle],
        )
        conjugate_gradients(
            ctx,
            lambda: wp.launch(
                k.cg_matvec,
                dim=st.P,
                inputs=[ctx.model, x_in, *ctx.topology(), cg.cg_active, cg.diag, cg.direction],
                outputs=[cg.a_dir, cg.per_particle[1]],
            ),
            v_out,
        )
        wp.launch(
            k.exact_advance,
            dim=st.P,
            inputs=[st.alive, st.trial_slot, st.trial_running, v_out, st.x, ctx.scalar(ctx.config.numerics.dt),
                    *ctx.stage_coefficients(s)],
            outputs=[ctx.stage.ksum, x_out],
        )  # fmt: skip

    def advance(self, end) -> None:
        for s in range(self.ctx.tableau.stages):
            self.stage(s)
        finalize_step(self.ctx, end)


class ImplicitEuler(Stepper):
    """Linearly implicit Euler: (C + bL + dt K) dx = dt F(x0), x1 = x0 + dx, with K
    the stiffness of the contact and wall forces at x0 (docs/numerics.md)."""

    def advance(self, end) -> None:
        ctx = self.ctx
        st, k, cg, b = ctx.state, ctx.kernels.implicit, ctx.cg, ctx.stage
        dt = ctx.scalar(ctx.config.numerics.dt)
        wp.launch(
            k.implicit_begin,
            dim=st.P,
            inputs=[ctx.model, st.x, st.v_step, *ctx.topology(), st.trial_running, *ctx.trial_terms(), dt],
            outputs=[cg.dx, cg.diag, cg.res, cg.direction, *cg.per_particle],
        )
        conjugate_gradients(
            ctx,
            lambda: wp.launch(
                k.implicit_matvec,
                dim=st.P,
                inputs=[ctx.model, st.x, *ctx.topology(), cg.cg_active, *ctx.trial_terms(), dt, cg.direction],
                outputs=[cg.a_dir, cg.per_particle[1]],
            ),
            cg.dx,
        )
        wp.launch(
            k.implicit_finish,
            dim=st.P,
            inputs=[st.alive, st.trial_slot, st.trial_running, cg.dx, st.x, dt],
            outputs=[b.xbuf[0], b.vbuf[0], b.ksum],
        )
        finalize_step(ctx, end)


def make_stepper(ctx: StepContext) -> Stepper:
    """The stepper of the configured integrator and solver."""
    if ctx.tableau.name == "implicit":
        return ImplicitEuler(ctx)
    return ExactRK(ctx) if ctx.config.numerics.solver == "exact" else LaggedRK(ctx)
