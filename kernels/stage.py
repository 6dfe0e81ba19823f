"""What the RK stages share: the method's tableau, the per-particle gather of
force, diagonal and neighbours' velocities, and a stage's bookkeeping.

Force balance on every particle i,

    sum_j [F_contact_ij + b (v_j - v_i)] + F_wall_i - rho g R_i^2 y - c R_i^2 v_i = 0,

is the sparse SPD system (C + b L) v = F with C = diag(c R_i^2) and L the graph
Laplacian of the viscous-coupling graph:

    (c R_i^2 + b n_i) v_i - b sum_{j coupled} v_j = F_i   (docs/design.md#model).

Its solvers: one Jacobi sweep a stage (lagged.py, the 2017 reference code), or
Jacobi-preconditioned conjugate gradients per trial (exact.py with cg.py, the
paper's model); implicit.py solves the linearly implicit Euler step instead.
Per-particle gathers run over sorted neighbour lists, with no float atomics: sums
are reproducible run to run and independent of the batch.
"""

import functools
from dataclasses import dataclass
from types import SimpleNamespace

import warp as wp

# Forward-only kernels: no adjoints compiled (half the build time).
wp.set_module_options({"enable_backward": False})

from hopper.kernels.forces import force_functions


@dataclass(frozen=True)
class Tableau:
    """An explicit Runge-Kutta method whose stage s+1 depends on stage s only:
    x_{s+1} = x0 + a[s+1] dt k_s, x_new = x0 + dt sum_s b[s] k_s."""

    name: str
    a: tuple[float, ...]
    b: tuple[float, ...]
    order: int

    @property
    def stages(self) -> int:
        return len(self.b)


STABILITY_BOUNDARY = {"euler": 2.0, "heun": 2.0, "rk4": 2.785293563405282}
"""Where the real negative axis leaves the stability region of each explicit method:
|R(z)| <= 1 for -boundary <= z <= 0 (R(z) = 1 + z, 1 + z + z^2/2, and the degree-4
Taylor polynomial).  A mode decaying at rate lambda is stable for lambda dt <= boundary.
The implicit method has none (A-stable on these modes)."""

TABLEAUX = {
    "euler": Tableau("euler", (0.0,), (1.0,), 1),
    "heun": Tableau("heun", (0.0, 1.0), (0.5, 0.5), 2),
    "rk4": Tableau("rk4", (0.0, 0.5, 0.5, 1.0), (1.0 / 6.0, 1.0 / 3.0, 1.0 / 3.0, 1.0 / 6.0), 4),
    # linearly implicit Euler: one force evaluation a step; solved, not staged
    "implicit": Tableau("implicit", (0.0,), (1.0,), 1),
}


def launch_block_dim(bounds: tuple[int, int] | None) -> int:
    """Threads a block for launching a kernel compiled with these __launch_bounds__
    (a launch with more threads than the bounds name fails on CUDA); Warp's
    default 256 for none.  The CPU ignores both."""
    return 256 if bounds is None else bounds[0]


@functools.cache
def stage_functions(scalar):
    """The stages' Warp functions for one scalar type (wp.float64 or wp.float32)."""
    ff = force_functions(scalar)
    vec2, Model = ff.vec2, ff.Model
    contact_force, wall_force, body_force = ff.contact_force, ff.wall_force, ff.body_force
    drag_coefficient, coupled = ff.drag_coefficient, ff.coupled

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
    def skip(
        i: int, alive: wp.array(dtype=wp.int32), trial_slot: wp.array(dtype=wp.int32), trial_running: wp.array(dtype=wp.int32)
    ) -> int:
        if alive[i] == 0 or trial_running[trial_slot[i]] == 0:
            return 1
        return 0

    @wp.func
    def rest_row(i: int, x0: wp.array(dtype=vec2), v_out: wp.array(dtype=vec2), x_out: wp.array(dtype=vec2)):
        """A particle not computed this stage (removed, or its trial ended): at rest where it is."""
        v_out[i] = vec2(scalar(0.0), scalar(0.0))
        x_out[i] = x0[i]

    return SimpleNamespace(gather=gather, advance=advance, skip=skip, rest_row=rest_row)
