"""Force laws of the overdamped Durian bubble model, as Warp functions (docs/design.md#model).

Every formula lives here once; the kernels of the solvers (`lagged.py`, `exact.py`,
`implicit.py`, through `stage.py`) call these functions.
All functions are built per precision by :func:`force_functions` (float64 or
float32), so one source serves both.

Sign convention: forces on particle i; the contact force pushes i away from j.
"""

import functools
from types import SimpleNamespace

import warp as wp

# Forward-only kernels: no adjoints compiled (half the build time).
wp.set_module_options({"enable_backward": False})

WALL_LINEAR = 0
"""Wall law F0 (1 - d/R_i): the wall is a particle of radius 0 (paper, Eq. 2)."""
WALL_INVERSE = 1
"""Wall law F0 (1/d - 1/R_i), d >= 0.01 (the 2017 reference code)."""

PAIRS_CONTINUOUS = 0
"""Model.pair_list: a listed pair interacts when it is closer than
coupling_range (R_i + R_j) at the force evaluation (the paper)."""
PAIRS_LISTED = 1
"""Model.pair_list: every pair of the contact list interacts (the 2017 code's list,
refreshed on its schedule: hopper/config.py Physics.pair_list)."""


@functools.cache
def force_functions(scalar):
    """Warp structs and functions for one scalar type (wp.float64 or wp.float32)."""
    vec2 = wp.types.vector(2, scalar)

    @wp.struct
    class Model:
        """Constants shared by every trial of a batch (units: F0 = b = c = rho = 1)."""

        F0: scalar  # contact stiffness [force]
        b: scalar  # viscous coupling between touching particles [force / speed]
        c: scalar  # plate drag coefficient per R^2 [force / (speed <R>^2)]
        rho: scalar  # density: gravity force rho g R^2
        coupling_range: scalar  # couple pairs with r < coupling_range (R_i + R_j)
        sin_a: scalar  # sine of the slanted-wall angle from the horizontal
        cos_a: scalar
        half_width: scalar  # side walls x = +-X; <= 0: none
        outlet: int  # 1: vertical exit-channel walls x = +-w/2 below y = 0
        pair_list: int  # 0: pairs judged at every evaluation; 1: listed pairs (PAIRS_LISTED)
        wall_law: int  # WALL_LINEAR or WALL_INVERSE
        floor_y: scalar  # temporary floor while settling [<R>]
        removal_y: scalar  # particles below leave the computation [<R>]

    @wp.func
    def contact_force(xi: vec2, xj: vec2, ri: scalar, rj: scalar, F0: scalar) -> vec2:
        """Repulsion on i from j (paper Eq. 2, sign read as repulsive):
        F0 (1 - |r_ij| / (R_i + R_j)) (x_i - x_j) / |r_ij| when |r_ij| < R_i + R_j."""
        d = xi - xj
        r = wp.length(d)
        s = ri + rj
        if r < s and r > scalar(0.0):
            return d * (F0 * (scalar(1.0) / r - scalar(1.0) / s))
        return vec2(scalar(0.0), scalar(0.0))

    @wp.func
    def wall_magnitude(dist: scalar, radius: scalar, F0: scalar, law: int) -> scalar:
        """Push of a wall at distance `dist` from a centre of radius R_i, along the
        wall normal: F0 (1 - d/R_i) (paper: wall = particle of radius 0) or
        F0 (1/d - 1/R_i) with d clamped at 0.01 (2017 code); zero when d >= R_i."""
        if dist >= radius:
            return scalar(0.0)
        if law == WALL_INVERSE:
            return F0 * (scalar(1.0) / wp.max(dist, scalar(0.01)) - scalar(1.0) / radius)
        return F0 * (scalar(1.0) - dist / radius)

    @wp.func
    def wall_stiffness(dist: scalar, radius: scalar, F0: scalar, law: int) -> scalar:
        """-d(push)/d(dist): F0 / R_i (linear law) or F0 / d^2 (inverse law, d >= 0.01);
        zero when d >= R_i.  Used by the implicit integrator's Jacobian."""
        if dist >= radius:
            return scalar(0.0)
        if law == WALL_INVERSE:
            d = wp.max(dist, scalar(0.01))
            return F0 / (d * d)
        return F0 / radius

    @wp.func
    def plane_terms(dist: scalar, normal: vec2, radius: scalar, u: vec2, m: Model):
        """One wall met along `normal` at distance `dist`: its force, and its
        stiffness applied to a displacement u, k (u . n) n."""
        force = normal * wall_magnitude(dist, radius, m.F0, m.wall_law)
        k = wall_stiffness(dist, radius, m.F0, m.wall_law)
        return force, normal * (k * wp.dot(u, normal))

    @wp.func
    def slanted_wall_terms(x: vec2, radius: scalar, corner: vec2, along: vec2, normal: vec2, corner_on: int, u: vec2, m: Model):
        """A slanted wall: the half-line from the exit corner `corner` in direction
        `along`, inward normal `normal`.  Where the foot of the perpendicular falls
        beyond the corner, the corner acts as a point wall (radius 0) if corner_on."""
        q = x - corner
        if wp.dot(q, along) > scalar(0.0):
            return plane_terms(wp.dot(q, normal), normal, radius, u, m)
        dist = wp.length(q)
        if corner_on != 0 and dist > scalar(0.0) and dist < radius:
            return plane_terms(dist, q / dist, radius, u, m)
        zero = vec2(scalar(0.0), scalar(0.0))
        return zero, zero

    @wp.func
    def wall_terms(x: vec2, radius: scalar, exit_half: scalar, floor_on: int, u: vec2, m: Model):
        """All walls on a particle centred at x: both slanted walls and their exit
        corners, the side walls, the exit channel and the temporary floor.
        Returns (force, K_wall u) with K_wall the walls' stiffness (normal part).

        With an exit channel, a corner is the meeting point of a slanted wall and
        a channel wall, and acts only on particles above the exit (y >= 0): below
        it the channel wall is the nearest part of the wall (the 2017 code: a
        corner acts only on a particle that touches neither wall of its side)."""
        zero = scalar(0.0)
        ex = vec2(scalar(1.0), zero)
        ey = vec2(zero, scalar(1.0))
        corner_on = 1
        if m.outlet != 0 and x[1] < zero:
            corner_on = 0
        f, ku = slanted_wall_terms(
            x, radius, vec2(-exit_half, zero), vec2(-m.cos_a, m.sin_a), vec2(m.sin_a, m.cos_a), corner_on, u, m
        )
        f2, ku2 = slanted_wall_terms(
            x, radius, vec2(exit_half, zero), vec2(m.cos_a, m.sin_a), vec2(-m.sin_a, m.cos_a), corner_on, u, m
        )
        f += f2
        ku += ku2
        if m.half_width > zero:
            f2, ku2 = plane_terms(x[0] + m.half_width, ex, radius, u, m)
            f += f2
            ku += ku2
            f2, ku2 = plane_terms(m.half_width - x[0], -ex, radius, u, m)
            f += f2
            ku += ku2
        if m.outlet != 0 and x[1] < zero:
            f2, ku2 = plane_terms(x[0] + exit_half, ex, radius, u, m)
            f += f2
            ku += ku2
            f2, ku2 = plane_terms(exit_half - x[0], -ex, radius, u, m)
            f += f2
            ku += ku2
        if floor_on != 0:
            f2, ku2 = plane_terms(x[1] - m.floor_y, ey, radius, u, m)
            f += f2
            ku += ku2
        return f, ku

    @wp.func
    def wall_force(x: vec2, radius: scalar, exit_half: scalar, floor_on: int, m: Model) -> vec2:
        """Sum of all wall forces on a particle centred at x (see wall_terms)."""
        f, ku = wall_terms(x, radius, exit_half, floor_on, vec2(scalar(0.0), scalar(0.0)), m)
        return f

    @wp.func
    def contact_stiffness(xi: vec2, xj: vec2, ri: scalar, rj: scalar, u: vec2, m: Model) -> vec2:
        """Radial stiffness of an overlapping pair applied to the relative
        displacement u = u_i - u_j: (F0 / (R_i + R_j)) (u . r_hat) r_hat, with
        F0 / (R_i + R_j) = -d|F_contact|/d|r_ij|.  The tangential part of the
        contact Hessian, -F0 (1/r - 1/(R_i+R_j)) (I - r_hat r_hat), is left out: it
        is small (it scales with the overlap) and would make the matrix indefinite."""
        d = xi - xj
        r = wp.length(d)
        s = ri + rj
        if r < s and r > scalar(0.0):
            n = d / r
            return n * ((m.F0 / s) * wp.dot(u, n))
        return vec2(scalar(0.0), scalar(0.0))

    @wp.func
    def body_force(radius: scalar, g: scalar, m: Model) -> vec2:
        """Gravity -rho g R_i^2 y_hat (paper, proportional to the particle area)."""
        return vec2(scalar(0.0), -m.rho * g * radius * radius)

    @wp.func
    def drag_coefficient(radius: scalar, m: Model) -> scalar:
        """Plate drag c R_i^2: the drag force is -c R_i^2 v_i (paper)."""
        return m.c * radius * radius

    @wp.func
    def coupled(xi: vec2, xj: vec2, ri: scalar, rj: scalar, m: Model) -> int:
        """1 when listed pair i, j feels the viscous force b (v_j - v_i):
        |r_ij| < range (R_i + R_j), or always with the 2017 code's contact list
        (PAIRS_LISTED: its pairs were chosen by that test when it was refreshed)."""
        if m.pair_list == PAIRS_LISTED:
            return 1
        s = m.coupling_range * (ri + rj)
        d = xi - xj
        if wp.dot(d, d) < s * s:
            return 1
        return 0

    return SimpleNamespace(
        scalar=scalar,
        vec2=vec2,
        Model=Model,
        contact_force=contact_force,
        wall_magnitude=wall_magnitude,
        wall_force=wall_force,
        wall_terms=wall_terms,
        contact_stiffness=contact_stiffness,
        body_force=body_force,
        drag_coefficient=drag_coefficient,
        coupled=coupled,
    )
