"""Linearly implicit (Rosenbrock) Euler: (C + bL + dt K) dx = dt F(x0),
x1 = x0 + dx, with K the radial stiffness of the contact and wall forces at x0
(docs/numerics.md), solved by conjugate gradients (cg.py)."""

import functools
from types import SimpleNamespace

import warp as wp

# Forward-only kernels: no adjoints compiled (half the build time).
wp.set_module_options({"enable_backward": False})

from hopper.kernels.cg import cg_kernels
from hopper.kernels.forces import force_functions
from hopper.kernels.stage import stage_functions


@functools.cache
def implicit_kernels(scalar):
    """The implicit step's kernels for one scalar type (wp.float64 or wp.float32)."""
    ff = force_functions(scalar)
    vec2, Model = ff.vec2, ff.Model
    contact_force, body_force, drag_coefficient, coupled = ff.contact_force, ff.body_force, ff.drag_coefficient, ff.coupled
    wall_terms, contact_stiffness = ff.wall_terms, ff.contact_stiffness
    skip = stage_functions(scalar).skip
    start_cg_row = cg_kernels(scalar).start_cg_row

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
        force, d, mv = implicit_terms(
            i, x, v_guess, radius, nbr, nbr_count, trial_g[t], trial_exit_half[t], trial_floor[t], dt, m
        )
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
        force, d, mp = implicit_terms(
            i, x, direction, radius, nbr, nbr_count, trial_g[t], trial_exit_half[t], trial_floor[t], dt, m
        )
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

    return SimpleNamespace(
        implicit_terms=implicit_terms,
        implicit_begin=implicit_begin,
        implicit_matvec=implicit_matvec,
        implicit_finish=implicit_finish,
    )
