"""The velocity solve of the overdamped model, per RK stage (docs/design.md#model).

Force balance on every particle i,

    sum_j [F_contact_ij + b (v_j - v_i)] + F_wall_i - rho g R_i^2 y - c R_i^2 v_i = 0,

is the sparse SPD system (C + b L) v = F with C = diag(c R_i^2) and L the graph
Laplacian of the viscous-coupling graph:

    (c R_i^2 + b n_i) v_i - b sum_{j coupled} v_j = F_i.

Two ways to solve it:
- lagged: one Jacobi sweep, v_i = (F_i + b sum_j v_j^prev) / (c R_i^2 + b n_i),
  neighbours' velocities from the previous stage (the 2017 reference code);
- exact: Jacobi-preconditioned conjugate gradients per trial, warm-started
  from the previous stage, until |F - A v| <= tol |F| for that trial, both norms
  taken in the metric D^-1, D = diag(A) (the paper's model).

Per-particle gathers over sorted neighbour lists, no float atomics: sums are
reproducible run to run and independent of the batch.
"""


import functools
from types import SimpleNamespace

import warp as wp

# Forward-only kernels: no adjoints compiled (half the build time).
wp.set_module_options({"enable_backward": False})

from hopper.kernels.forces import force_functions

REDUCE_TILE = 256
"""Threads per trial in the per-trial reductions (one tile block per trial)."""
STAGE_LAUNCH_BOUNDS = (128, 9)
"""CUDA __launch_bounds__ of the lagged RK stage kernel, (threads per block, min
blocks per SM), or None to let the compiler choose.  (128, 9) caps it at 56
registers a thread for float64 on sm_90: 1,152 threads an SM, so a 1024 x 800
launch is 5.39 waves (6) instead of 6.06 (7) at (256, 4)'s 64 registers, and a wave
begun is a wave paid for in this latency-bound kernel (measured gain:
BENCHMARKS.md, "Optimisations tried").  A register cap changes only speed, never
the arithmetic.  Launches use the bounds' threads a block (:func:`launch_block_dim`)."""


def launch_block_dim(bounds: tuple[int, int] | None) -> int:
    """Threads a block for launching a kernel compiled with these __launch_bounds__
    (a launch with more threads than the bounds name fails on CUDA); Warp's
    default 256 for none.  The CPU ignores both."""
    return 256 if bounds is None else bounds[0]


@functools.cache
def solve_kernels(scalar):
    ff = force_functions(scalar)
    vec2, Model = ff.vec2, ff.Model
    contact_force, wall_force, body_force = ff.contact_force, ff.wall_force, ff.body_force
    drag_coefficient, coupled = ff.drag_coefficient, ff.coupled
    wall_terms, contact_stiffness = ff.wall_terms, ff.contact_stiffness

    @wp.func
    def gather(
        i: int,
        x: wp.array(dtype=vec2),
        v_nbr: wp.array(dtype=vec2),
        radius: wp.array(dtype=scalar),
        nbr: wp.array2d(dtype=wp.int32),
        nbr_count: wp.array(dtype=wp.int32),
        g: scalar,
        exit_half: scalar,
        floor_on: int,
        m: Model,
    ):
        """Velocity-independent force F_i, diagonal c R_i^2 + b n_i and b sum_j v_j
        over the coupled neighbours j of particle i.  A listed neighbour that has
        left since the list was built is parked out of reach (finalize_step) and
        adds exact zeros, so no alive test is needed (measured: BENCHMARKS.md)."""
        xi = x[i]
        ri = radius[i]
        force = body_force(ri, g, m) + wall_force(xi, ri, exit_half, floor_on, m)
        diag = drag_coefficient(ri, m)
        vsum = vec2(scalar(0.0), scalar(0.0))
        for k in range(nbr_count[i]):
            j = nbr[i, k]
            xj = x[j]
            rj = radius[j]
            force += contact_force(xi, xj, ri, rj, m.F0)
            if coupled(xi, xj, ri, rj, m) != 0:
                diag += m.b
                vsum += m.b * v_nbr[j]
        return force, diag, vsum

    @wp.func
    def implicit_terms(
        i: int,
        x: wp.array(dtype=vec2),
        u: wp.array(dtype=vec2),
        radius: wp.array(dtype=scalar),
        nbr: wp.array2d(dtype=wp.int32),
        nbr_count: wp.array(dtype=wp.int32),
        g: scalar,
        exit_half: scalar,
        floor_on: int,
        dt: scalar,
        m: Model,
    ):
        """Force F_i, diagonal c R_i^2 + b n_i (the Jacobi preconditioner), and row
        i of the linearly implicit Euler matrix applied to u:
        (M u)_i = ((C + bL) u)_i + dt (K u)_i, K = radial contact and wall
        stiffness (see forces.contact_stiffness)."""
        xi = x[i]
        ri = radius[i]
        ui = u[i]
        force, ku = wall_terms(xi, ri, exit_half, floor_on, ui, m)
        force += body_force(ri, g, m)
        diag = drag_coefficient(ri, m)
        usum = vec2(scalar(0.0), scalar(0.0))
        for k in range(nbr_count[i]):
            j = nbr[i, k]
            xj = x[j]
            rj = radius[j]
            uj = u[j]
            force += contact_force(xi, xj, ri, rj, m.F0)
            ku += contact_stiffness(xi, xj, ri, rj, ui - uj, m)
            if coupled(xi, xj, ri, rj, m) != 0:
                diag += m.b
                usum += m.b * uj
        return force, diag, diag * ui - usum + dt * ku

    @wp.func
    def start_cg_row(
        i: int,
        guess: vec2,
        d: scalar,
        r: vec2,
        rhs: vec2,
        v: wp.array(dtype=vec2),
        diag: wp.array(dtype=scalar),
        res: wp.array(dtype=vec2),
        direction: wp.array(dtype=vec2),
        res2: wp.array(dtype=scalar),
        force2: wp.array(dtype=scalar),
    ):
        """Row i of a Jacobi-preconditioned CG start: iterate, diagonal d_i,
        residual r = rhs - A guess, first direction p = z = r / d_i, and the
        per-particle r.z and rhs.(rhs / d_i) (norms in the D^-1 metric)."""
        v[i] = guess
        diag[i] = d
        res[i] = r
        z = r / d
        direction[i] = z
        res2[i] = wp.dot(r, z)
        force2[i] = wp.dot(rhs, rhs) / d

    @wp.func
    def advance(
        i: int,
        v: vec2,
        x0: wp.array(dtype=vec2),
        ksum: wp.array(dtype=vec2),
        x_out: wp.array(dtype=vec2),
        dt: scalar,
        a_next: scalar,
        b_stage: scalar,
        first: int,
        last: int,
    ):
        """Explicit RK bookkeeping for stage velocity v = k_s: accumulate
        sum_s b_s k_s; write the next stage's positions x0 + a_{s+1} dt k_s, or on
        the last stage the step's result x0 + dt sum_s b_s k_s."""
        ks = b_stage * v
        if first == 0:
            ks = ksum[i] + ks
        ksum[i] = ks
        if last != 0:
            x_out[i] = x0[i] + dt * ks
        else:
            x_out[i] = x0[i] + (a_next * dt) * v

    @wp.func
    def skip(i: int, alive: wp.array(dtype=wp.int32), trial_slot: wp.array(dtype=wp.int32), trial_running: wp.array(dtype=wp.int32)) -> int:
        if alive[i] == 0 or trial_running[trial_slot[i]] == 0:
            return 1
        return 0

    @wp.func
    def rest_row(i: int, x0: wp.array(dtype=vec2), v_out: wp.array(dtype=vec2), x_out: wp.array(dtype=vec2)):
        """A particle not computed this stage (removed, or its trial ended): at rest where it is."""
        v_out[i] = vec2(scalar(0.0), scalar(0.0))
        x_out[i] = x0[i]

    @wp.func
    def lagged_row(
        i: int,
        m: Model,
        x_in: wp.array(dtype=vec2),
        v_nbr: wp.array(dtype=vec2),
        x0: wp.array(dtype=vec2),
        radius: wp.array(dtype=scalar),
        nbr: wp.array2d(dtype=wp.int32),
        nbr_count: wp.array(dtype=wp.int32),
        g: scalar,
        exit_half: scalar,
        floor_on: int,
        dt: scalar,
        a_next: scalar,
        b_stage: scalar,
        first: int,
        last: int,
        v_out: wp.array(dtype=vec2),
        ksum: wp.array(dtype=vec2),
        x_out: wp.array(dtype=vec2),
    ):
        """One lagged RK stage of running particle i (lagged_stage's body)."""
        force, diag, vsum = gather(i, x_in, v_nbr, radius, nbr, nbr_count, g, exit_half, floor_on, m)
        v = (force + vsum) / diag
        v_out[i] = v
        advance(i, v, x0, ksum, x_out, dt, a_next, b_stage, first, last)

    @wp.kernel(launch_bounds=STAGE_LAUNCH_BOUNDS)
    def lagged_stage(
        m: Model,
        x_in: wp.array(dtype=vec2),  # stage positions [<R>], (P,)
        v_nbr: wp.array(dtype=vec2),  # previous stage's velocities [<R>/time], (P,)
        x0: wp.array(dtype=vec2),  # positions at the start of the step, (P,)
        radius: wp.array(dtype=scalar),  # (P,)
        alive: wp.array(dtype=wp.int32),  # (P,)
        n_per_trial: int,  # N: particle i belongs to trial i // N
        nbr: wp.array2d(dtype=wp.int32),
        nbr_count: wp.array(dtype=wp.int32),
        trial_running: wp.array(dtype=wp.int32),  # (T,)
        trial_g: wp.array(dtype=scalar),  # (T,)
        trial_exit_half: wp.array(dtype=scalar),  # (T,)
        trial_floor: wp.array(dtype=wp.int32),  # (T,)
        dt: scalar,
        a_next: scalar,
        b_stage: scalar,
        first: int,
        last: int,
        reverse: int,  # 1: thread k takes particle P - 1 - k (hopper/config.py Tuning.alternate_sweeps)
        v_out: wp.array(dtype=vec2),  # out: this stage's velocities, (P,)
        ksum: wp.array(dtype=vec2),  # in/out: sum_s b_s k_s, (P,)
        x_out: wp.array(dtype=vec2),  # out: next stage's positions, (P,)
    ):
        i = wp.tid()
        if reverse != 0:
            i = x0.shape[0] - 1 - i
        t = i // n_per_trial
        if alive[i] == 0 or trial_running[t] == 0:
            rest_row(i, x0, v_out, x_out)
            return
        lagged_row(i, m, x_in, v_nbr, x0, radius, nbr, nbr_count, trial_g[t], trial_exit_half[t], trial_floor[t],
                   dt, a_next, b_stage, first, last, v_out, ksum, x_out)  # fmt: skip

    @wp.kernel
    def cg_begin(
        m: Model,
        x_in: wp.array(dtype=vec2),
        v_prev: wp.array(dtype=vec2),  # warm start: previous stage's velocities
        radius: wp.array(dtype=scalar),
        alive: wp.array(dtype=wp.int32),
        trial_slot: wp.array(dtype=wp.int32),
        nbr: wp.array2d(dtype=wp.int32),
        nbr_count: wp.array(dtype=wp.int32),
        trial_running: wp.array(dtype=wp.int32),
        trial_g: wp.array(dtype=scalar),
        trial_exit_half: wp.array(dtype=scalar),
        trial_floor: wp.array(dtype=wp.int32),
        v: wp.array(dtype=vec2),  # out: iterate, (P,)
        diag: wp.array(dtype=scalar),  # out: c R_i^2 + b n_i, (P,)
        res: wp.array(dtype=vec2),  # out: residual F - A v, (P,)
        direction: wp.array(dtype=vec2),  # out: search direction p = res, (P,)
        res2: wp.array(dtype=scalar),  # out: |res_i|^2, (P,)
        force2: wp.array(dtype=scalar),  # out: |F_i|^2, (P,)
    ):
        i = wp.tid()
        zero = vec2(scalar(0.0), scalar(0.0))
        if skip(i, alive, trial_slot, trial_running) != 0:
            start_cg_row(i, zero, scalar(1.0), zero, zero, v, diag, res, direction, res2, force2)
            return
        t = trial_slot[i]
        force, d, vsum = gather(i, x_in, v_prev, radius, nbr, nbr_count, trial_g[t], trial_exit_half[t], trial_floor[t], m)
        vi = v_prev[i]
        start_cg_row(i, vi, d, force - (d * vi - vsum), force, v, diag, res, direction, res2, force2)

    @wp.kernel
    def cg_matvec(
        m: Model,
        x_in: wp.array(dtype=vec2),
        radius: wp.array(dtype=scalar),
        alive: wp.array(dtype=wp.int32),
        trial_slot: wp.array(dtype=wp.int32),
        nbr: wp.array2d(dtype=wp.int32),
        nbr_count: wp.array(dtype=wp.int32),
        cg_active: wp.array(dtype=wp.int32),  # (T,)
        diag: wp.array(dtype=scalar),
        direction: wp.array(dtype=vec2),
        a_dir: wp.array(dtype=vec2),  # out: A p, (P,)
        p_a_p: wp.array(dtype=scalar),  # out: p_i . (A p)_i, (P,)
    ):
        i = wp.tid()
        if alive[i] == 0 or cg_active[trial_slot[i]] == 0:
            p_a_p[i] = scalar(0.0)
            return
        xi = x_in[i]
        ri = radius[i]
        s = vec2(scalar(0.0), scalar(0.0))
        for k in range(nbr_count[i]):
            j = nbr[i, k]
            if coupled(xi, x_in[j], ri, radius[j], m) != 0:
                s += direction[j]
        pi = direction[i]
        ap = diag[i] * pi - m.b * s
        a_dir[i] = ap
        p_a_p[i] = wp.dot(pi, ap)

    @wp.kernel
    def cg_step(
        alive: wp.array(dtype=wp.int32),
        trial_slot: wp.array(dtype=wp.int32),
        cg_active: wp.array(dtype=wp.int32),
        trial_res2: wp.array(dtype=scalar),  # (T,) sum r . z
        trial_p_a_p: wp.array(dtype=scalar),  # (T,) sum p . A p
        direction: wp.array(dtype=vec2),
        a_dir: wp.array(dtype=vec2),
        diag: wp.array(dtype=scalar),  # the Jacobi preconditioner D
        v: wp.array(dtype=vec2),  # in/out
        res: wp.array(dtype=vec2),  # in/out
        res2: wp.array(dtype=scalar),  # out: new r_i . z_i, z = D^-1 r
    ):
        i = wp.tid()
        t = trial_slot[i]
        if alive[i] == 0 or cg_active[t] == 0:
            res2[i] = scalar(0.0)
            return
        alpha = trial_res2[t] / trial_p_a_p[t]
        v[i] = v[i] + alpha * direction[i]
        r = res[i] - alpha * a_dir[i]
        res[i] = r
        res2[i] = wp.dot(r, r) / diag[i]

    @wp.kernel
    def cg_begin_trials(
        trial_running: wp.array(dtype=wp.int32),
        trial_res2: wp.array(dtype=scalar),
        trial_force2: wp.array(dtype=scalar),
        tol2: scalar,
        cg_active: wp.array(dtype=wp.int32),  # out
        any_active: wp.array(dtype=wp.int32),  # out (zeroed before)
    ):
        t = wp.tid()
        active = 0
        if trial_running[t] != 0 and trial_res2[t] > tol2 * trial_force2[t]:
            active = 1
            any_active[0] = 1
        cg_active[t] = active

    @wp.kernel
    def cg_trials(
        trial_force2: wp.array(dtype=scalar),
        tol2: scalar,
        max_iter: int,
        trial_new_res2: wp.array(dtype=scalar),  # (T,) after the step
        trial_res2: wp.array(dtype=scalar),  # in/out (T,)
        trial_beta: wp.array(dtype=scalar),  # out (T,)
        stage_iters: wp.array(dtype=wp.int32),  # in/out (T,) iterations this stage
        trial_cg_iters: wp.array(dtype=wp.int64),  # in/out (T,) all iterations
        trial_cg_fail: wp.array(dtype=wp.int32),  # in/out (T,) stages that hit max_iter
        cg_active: wp.array(dtype=wp.int32),  # in/out
        any_active: wp.array(dtype=wp.int32),  # out (zeroed before)
    ):
        t = wp.tid()
        if cg_active[t] == 0:
            return
        new = trial_new_res2[t]
        trial_beta[t] = new / trial_res2[t]
        trial_res2[t] = new
        n = stage_iters[t] + 1
        stage_iters[t] = n
        trial_cg_iters[t] = trial_cg_iters[t] + wp.int64(1)
        if new <= tol2 * trial_force2[t]:
            cg_active[t] = 0
        elif n >= max_iter:
            cg_active[t] = 0
            trial_cg_fail[t] = trial_cg_fail[t] + 1
        else:
            any_active[0] = 1

    @wp.kernel
    def cg_new_direction(
        alive: wp.array(dtype=wp.int32),
        trial_slot: wp.array(dtype=wp.int32),
        cg_active: wp.array(dtype=wp.int32),
        trial_beta: wp.array(dtype=scalar),
        res: wp.array(dtype=vec2),
        diag: wp.array(dtype=scalar),
        direction: wp.array(dtype=vec2),  # in/out: p = D^-1 r + beta p
    ):
        i = wp.tid()
        t = trial_slot[i]
        if alive[i] == 0 or cg_active[t] == 0:
            return
        direction[i] = res[i] / diag[i] + trial_beta[t] * direction[i]

    @wp.kernel
    def implicit_begin(
        m: Model,
        x: wp.array(dtype=vec2),  # positions at the start of the step
        v_guess: wp.array(dtype=vec2),  # warm start: previous step's velocity (dx = dt v)
        radius: wp.array(dtype=scalar),
        alive: wp.array(dtype=wp.int32),
        trial_slot: wp.array(dtype=wp.int32),
        nbr: wp.array2d(dtype=wp.int32),
        nbr_count: wp.array(dtype=wp.int32),
        trial_running: wp.array(dtype=wp.int32),
        trial_g: wp.array(dtype=scalar),
        trial_exit_half: wp.array(dtype=scalar),
        trial_floor: wp.array(dtype=wp.int32),
        dt: scalar,
        dx: wp.array(dtype=vec2),  # out: iterate of the step's displacement
        diag: wp.array(dtype=scalar),  # out
        res: wp.array(dtype=vec2),  # out: dt F - M dx
        direction: wp.array(dtype=vec2),  # out
        res2: wp.array(dtype=scalar),  # out
        force2: wp.array(dtype=scalar),  # out: |dt F_i|^2
    ):
        """Linearly implicit (Rosenbrock) Euler, (C + bL + dt K) dx = dt F(x0):
        set up conjugate gradients from the warm start."""
        i = wp.tid()
        zero = vec2(scalar(0.0), scalar(0.0))
        if skip(i, alive, trial_slot, trial_running) != 0:
            start_cg_row(i, zero, scalar(1.0), zero, zero, dx, diag, res, direction, res2, force2)
            return
        t = trial_slot[i]
        # M is linear: M (dt v) = dt (M v)
        force, d, mv = implicit_terms(i, x, v_guess, radius, nbr, nbr_count, trial_g[t], trial_exit_half[t], trial_floor[t], dt, m)
        start_cg_row(i, dt * v_guess[i], d, dt * (force - mv), dt * force, dx, diag, res, direction, res2, force2)

    @wp.kernel
    def implicit_matvec(
        m: Model,
        x: wp.array(dtype=vec2),
        radius: wp.array(dtype=scalar),
        alive: wp.array(dtype=wp.int32),
        trial_slot: wp.array(dtype=wp.int32),
        nbr: wp.array2d(dtype=wp.int32),
        nbr_count: wp.array(dtype=wp.int32),
        cg_active: wp.array(dtype=wp.int32),
        trial_g: wp.array(dtype=scalar),
        trial_exit_half: wp.array(dtype=scalar),
        trial_floor: wp.array(dtype=wp.int32),
        dt: scalar,
        direction: wp.array(dtype=vec2),
        a_dir: wp.array(dtype=vec2),  # out: M p
        p_a_p: wp.array(dtype=scalar),  # out: p_i . (M p)_i
    ):
        i = wp.tid()
        t = trial_slot[i]
        if alive[i] == 0 or cg_active[t] == 0:
            p_a_p[i] = scalar(0.0)
            return
        force, d, mp = implicit_terms(i, x, direction, radius, nbr, nbr_count, trial_g[t], trial_exit_half[t], trial_floor[t], dt, m)
        a_dir[i] = mp
        p_a_p[i] = wp.dot(direction[i], mp)

    @wp.kernel
    def implicit_finish(
        alive: wp.array(dtype=wp.int32),
        trial_slot: wp.array(dtype=wp.int32),
        trial_running: wp.array(dtype=wp.int32),
        dx: wp.array(dtype=vec2),
        x0: wp.array(dtype=vec2),
        dt: scalar,
        x_out: wp.array(dtype=vec2),  # out: x0 + dx
        v_out: wp.array(dtype=vec2),  # out: dx / dt
        ksum: wp.array(dtype=vec2),  # out: dx / dt, the step's velocity
    ):
        i = wp.tid()
        if skip(i, alive, trial_slot, trial_running) != 0:
            x_out[i] = x0[i]
            return
        v = dx[i] / dt
        x_out[i] = x0[i] + dx[i]
        v_out[i] = v
        ksum[i] = v

    @wp.kernel
    def exact_advance(
        alive: wp.array(dtype=wp.int32),
        trial_slot: wp.array(dtype=wp.int32),
        trial_running: wp.array(dtype=wp.int32),
        v: wp.array(dtype=vec2),  # the solved stage velocities
        x0: wp.array(dtype=vec2),
        dt: scalar,
        a_next: scalar,
        b_stage: scalar,
        first: int,
        last: int,
        ksum: wp.array(dtype=vec2),
        x_out: wp.array(dtype=vec2),
    ):
        i = wp.tid()
        if skip(i, alive, trial_slot, trial_running) != 0:
            x_out[i] = x0[i]
            return
        advance(i, v[i], x0, ksum, x_out, dt, a_next, b_stage, first, last)

    @wp.kernel
    def sum_per_trial(
        values: wp.array2d(dtype=scalar),  # (T, N) per-particle values of each trial
        n: int,
        out: wp.array(dtype=scalar),  # out: (T,) row sums
    ):
        """Deterministic per-trial sum: one tile block per trial, fixed tree order."""
        t, lane = wp.tid()
        acc = wp.tile_zeros(shape=1, dtype=scalar)
        for j in range(0, n, REDUCE_TILE):
            acc += wp.tile_sum(wp.tile_load(values[t], shape=REDUCE_TILE, offset=j))
        wp.tile_store(out, acc, offset=t)

    return SimpleNamespace(
        gather=gather,
        lagged_row=lagged_row,
        rest_row=rest_row,
        lagged_stage=lagged_stage,
        cg_begin=cg_begin,
        cg_begin_trials=cg_begin_trials,
        cg_matvec=cg_matvec,
        cg_step=cg_step,
        cg_trials=cg_trials,
        cg_new_direction=cg_new_direction,
        exact_advance=exact_advance,
        implicit_begin=implicit_begin,
        implicit_matvec=implicit_matvec,
        implicit_finish=implicit_finish,
        sum_per_trial=sum_per_trial,
    )
