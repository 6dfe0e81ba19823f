"""Jacobi-preconditioned conjugate gradients, one system per trial.

Each trial iterates until |r| <= tol |rhs|, both norms taken in the metric D^-1,
D = diag(A), or max_cg_iter; trials stop independently (batch invariance).  The
matrix-vector products are the solvers' (exact.py cg_matvec, implicit.py
implicit_matvec); the per-trial dot products are deterministic tile sums
(sum_per_trial).
"""

import functools
from types import SimpleNamespace

import warp as wp

# Forward-only kernels: no adjoints compiled (half the build time).
wp.set_module_options({"enable_backward": False})

from hopper.kernels.forces import force_functions

REDUCE_TILE = 256
"""Threads per trial in the per-trial reductions (one tile block per trial)."""


@functools.cache
def cg_kernels(scalar):
    """The CG kernels for one scalar type (wp.float64 or wp.float32)."""
    vec2 = force_functions(scalar).vec2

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
        start_cg_row=start_cg_row,
        cg_step=cg_step,
        cg_begin_trials=cg_begin_trials,
        cg_trials=cg_trials,
        cg_new_direction=cg_new_direction,
        sum_per_trial=sum_per_trial,
    )
