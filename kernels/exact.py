"""The exact solver's RK stage: (C + bL) v = F solved by conjugate gradients
(cg.py), warm-started from the previous stage's velocities (the paper's model)."""

import functools
from types import SimpleNamespace

import warp as wp

# Forward-only kernels: no adjoints compiled (half the build time).
wp.set_module_options({"enable_backward": False})

from hopper.kernels.cg import cg_kernels
from hopper.kernels.forces import force_functions
from hopper.kernels.stage import stage_functions


@functools.cache
def exact_kernels(scalar):
    """The exact stage's kernels for one scalar type (wp.float64 or wp.float32)."""
    ff = force_functions(scalar)
    vec2, Model, coupled = ff.vec2, ff.Model, ff.coupled
    sf = stage_functions(scalar)
    gather, advance, skip = sf.gather, sf.advance, sf.skip
    start_cg_row = cg_kernels(scalar).start_cg_row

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

    return SimpleNamespace(cg_begin=cg_begin, cg_matvec=cg_matvec, exact_advance=exact_advance)
