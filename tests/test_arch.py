"""Arch detection on constructed configurations with known answers, and on piles.

Units: <R> = 1, d = 2, so an exit of w/d has half-width w/2 = w/d (numerically).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from hopper.arch import (
    CORNER,
    LEFT,
    RIGHT,
    SIDE,
    SLANTED,
    OUTLET,
    _walk,
    arch_indices,
    arch_problems,
    contact_forces,
    find_arch,
    mean_arch_sizes,
)
from hopper.scene import HopperGeometry, draw_radii, place_in_rows

A34 = math.radians(34.0)


def geometry(w_over_d: float, angle: float = A34, half_width: float | None = 30.0, outlet: bool = False):
    return HopperGeometry(exit_half_width=w_over_d, angle_rad=angle, half_width=half_width, outlet_walls=outlet)


def on_wall(g: HopperGeometry, side: int, t: float, dist: float) -> np.ndarray:
    """Centre at distance `dist` from the `side` slanted wall, foot `t` up the wall from the corner."""
    s, c = math.sin(g.angle_rad), math.cos(g.angle_rad)
    corner = g.left_corner if side == LEFT else g.right_corner
    normal = g.left_normal if side == LEFT else g.right_normal
    return corner + t * np.array([side * c, s]) + dist * normal


def touching(a: np.ndarray, ra: float, rb: float, direction_deg: float, overlap: float = 0.05) -> np.ndarray:
    """Centre of a disk of radius rb touching disk (a, ra) with the given overlap, in a direction."""
    phi = math.radians(direction_deg)
    return a + (ra + rb - overlap) * np.array([math.cos(phi), math.sin(phi)])


def three_disk_arch(g: HopperGeometry, t: float = 0.3) -> np.ndarray:
    """Unit disks: left on the left wall, middle on the axis, right mirrored; overlaps 0.05."""
    left = on_wall(g, LEFT, t, 0.95)
    middle = np.array([0.0, left[1] + math.sqrt(1.95**2 - left[0] ** 2)])
    return np.array([left, middle, left * [-1.0, 1.0]])


def shuffled(x: np.ndarray, r: np.ndarray, seed: int = 0):
    """Rows in a random order, with ids that are not row numbers: (x, r, ids)."""
    rng = np.random.default_rng(seed)
    order = rng.permutation(len(x))
    ids = (1000 + 7 * np.arange(len(x)))[order].astype(np.int32)
    return x[order], r[order], ids


# -- the four known answers the issue asks for -----------------------------------------


def test_one_particle_plugs_an_exit_narrower_than_itself():
    g = geometry(0.9)  # w = 1.8 < 2 R
    plug = np.array([0.0, math.sqrt(1.0 - 0.9**2) - 0.05])  # touches both corners
    above = [touching(plug, 1.0, 1.0, 55.0), touching(plug, 1.0, 1.0, 125.0)]
    x = np.vstack([plug, above])
    r = np.ones(3)
    xs, rs, ids = shuffled(x, r)
    arch = find_arch(xs, rs, ids, g)
    assert arch.dtype == np.int32
    assert arch.tolist() == [ids[np.flatnonzero((xs == plug).all(axis=1))[0]]]
    assert arch_problems(x, r, g, arch_indices(x, r, g)) == []
    c = contact_forces(x, r, g)
    plug_walls = c.wall_kind[c.wall_disk == 0]
    assert sorted(plug_walls.tolist()) == [CORNER, CORNER]


def test_three_disks_bridge_an_exit_of_one_and_a_half_diameters():
    g = geometry(1.5)
    x = three_disk_arch(g)
    x = np.vstack([x, touching(x[1], 1.0, 1.0, 90.0)])  # one more on top of the middle disk
    r = np.ones(len(x))
    xs, rs, ids = shuffled(x, r, seed=3)
    arch = find_arch(xs, rs, ids, g)
    expected = [ids[np.flatnonzero((xs == p).all(axis=1))[0]] for p in x[:3]]
    assert arch.tolist() == expected  # left to right
    assert arch_problems(x, r, g, arch_indices(x, r, g)) == []


def lattice_rows(g: HopperGeometry, rows: int, first: int, spacing: float = 1.96) -> list[np.ndarray]:
    """Rows of a triangular lattice of unit disks in a 60 degree hopper: row k has
    first + k disks and its end disks touch both slanted walls (overlap 0.02)."""
    s, c = math.sin(g.angle_rad), math.cos(g.angle_rad)
    out = []
    for k in range(rows):
        m = first + k
        half_span = 0.5 * (m - 1) * spacing
        # height where a centre at |x| = half_span is 0.98 from the wall
        y = ((half_span - g.exit_half_width) * s + 0.98) / c
        out.append(np.column_stack([(np.arange(m) - 0.5 * (m - 1)) * spacing, np.full(m, y)]))
    return out


def test_the_lowest_of_several_spanning_chains_is_chosen():
    g = geometry(2.2256, angle=math.radians(60.0))
    rows = lattice_rows(g, rows=4, first=3)
    assert np.allclose(np.diff([row[0, 1] for row in rows]), 1.96 * math.sin(math.radians(60.0)))
    x = np.vstack(rows)
    r = np.ones(len(x))
    # every row spans the hopper on its own
    for row in rows:
        ends = arch_indices(row, np.ones(len(row)), g)
        assert len(ends) == len(row)
    for seed in range(5):  # the answer does not depend on the order of the rows
        xs, rs, ids = shuffled(x, r, seed)
        expected = [ids[np.flatnonzero((xs == p).all(axis=1))[0]] for p in rows[0]]
        assert find_arch(xs, rs, ids, g).tolist() == expected
    assert arch_problems(x, r, g, arch_indices(x, r, g)) == []
    # without the bottom row, the next row up is the arch
    upper = np.vstack(rows[1:])
    assert arch_indices(upper, np.ones(len(upper)), g).tolist() == list(range(4))


def test_an_arch_ending_on_a_corner():
    g = geometry(1.1)
    left = g.left_corner + 0.95 * np.array([math.cos(math.radians(40.0)), math.sin(math.radians(40.0))])
    # the right disk: on the right wall, touching the left one (bisect along the wall)
    lo, hi = 0.0, 3.0
    for _ in range(60):
        t = 0.5 * (lo + hi)
        gap = np.linalg.norm(on_wall(g, RIGHT, t, 0.95) - left) - 1.95
        lo, hi = (t, hi) if gap < 0 else (lo, t)
    right = on_wall(g, RIGHT, t, 0.95)
    x = np.array([left, right, touching(left, 1.0, 1.0, 100.0)])
    r = np.ones(3)
    assert arch_indices(x, r, g).tolist() == [0, 1]
    c = contact_forces(x, r, g)
    assert c.wall_kind[(c.wall_disk == 0) & (c.wall_side == LEFT)].tolist() == [CORNER]
    assert c.wall_kind[(c.wall_disk == 1) & (c.wall_side == RIGHT)].tolist() == [SLANTED]
    assert arch_problems(x, r, g, [0, 1]) == []


# -- more degenerate and tricky cases -----------------------------------------------------


def test_nothing_spans_no_arch():
    g = geometry(1.5)
    empty = np.zeros((0, 2))
    assert find_arch(empty, np.zeros(0), np.zeros(0, np.int32), g).tolist() == []
    lone = on_wall(g, LEFT, 1.0, 0.95)[None]
    assert arch_indices(lone, np.ones(1), g).tolist() == []
    # a chain on the left wall that does not reach the right side
    chain = np.array([on_wall(g, LEFT, t, 0.95) for t in (0.5, 2.45, 4.4)])
    assert arch_indices(chain, np.ones(3), g).tolist() == []
    assert arch_problems(chain, np.ones(3), g, []) == ["no arch"]


def test_particles_below_the_exit_are_not_an_arch():
    """A disk under the exit line touching both corners is falling, not bearing."""
    g = geometry(0.9)
    x = np.array([[0.0, -0.3]])
    assert arch_indices(x, np.ones(1), g).tolist() == []
    assert arch_problems(x, np.ones(1), g, [0])[0].startswith("arch disk 0 is not above the exit")


def test_a_disk_hanging_under_the_arch_is_not_part_of_it():
    g = geometry(2.2)
    x = three_disk_arch(g, t=0.2)
    spur = touching(x[1], 1.0, 0.5, -90.0)  # hangs from the middle disk only
    assert np.linalg.norm(spur - x[0]) > 1.5 and np.linalg.norm(spur - x[2]) > 1.5 and spur[1] > 0
    x = np.vstack([x, spur])
    r = np.array([1.0, 1.0, 1.0, 0.5])
    assert arch_indices(x, r, g).tolist() == [0, 1, 2]
    problems = arch_problems(x, r, g, [0, 1, 2])
    assert len(problems) == 1 and problems[0].startswith("disk 3 ") and problems[0].endswith("lies below the arch")


def test_a_foot_wedged_below_the_arch_is_part_of_the_lowest_chain():
    """A small disk in the left corner under the arch's left foot, touching only
    it and the wall: the lowest chain starts on it."""
    g = geometry(1.5)
    a = on_wall(g, LEFT, 1.95, 0.95)
    b = np.array([-0.975, a[1] + math.sqrt(1.95**2 - (a[0] + 0.975) ** 2)])
    foot = on_wall(g, LEFT, 0.2, 0.78)
    x = np.array([a, b, b * [-1.0, 1.0], a * [-1.0, 1.0], foot])
    r = np.array([1.0, 1.0, 1.0, 1.0, 0.8])
    assert np.linalg.norm(foot - a) < 1.8 and np.linalg.norm(foot - b) > 1.8
    assert arch_indices(x, r, g).tolist() == [4, 0, 1, 2, 3]
    assert arch_problems(x, r, g, [4, 0, 1, 2, 3]) == []
    assert any(p.startswith("disk 4 ") for p in arch_problems(x, r, g, [0, 1, 2, 3]))


def test_arch_problems_reports_broken_chains():
    g = geometry(1.5)
    x = three_disk_arch(g)
    r = np.ones(3)
    assert any("do not touch" in p for p in arch_problems(x, r, g, [0, 2]))
    assert any("does not touch the right side" in p for p in arch_problems(x, r, g, [0, 1]))
    assert any("does not touch the left side" in p for p in arch_problems(x, r, g, [1, 2]))
    assert any("appears twice" in p for p in arch_problems(x, r, g, [0, 1, 0, 1, 2]))


def test_walk_starts_afresh_when_it_returns_to_the_left_side():
    """On a drawing with crossing edges (not a planar contact network) the walk can
    meet the left side again; the chain then starts from that disk."""
    x = np.array([[0.0, 0.0], [0.0, 1.0], [-0.5, 1.0 - math.sqrt(0.75)]])
    neighbours = [[1], [0, 2], [1]]
    left = {0: np.array([-1.0, 0.0]), 1: np.array([-1.0, 0.5])}
    right = {2: x[2] + [1.0, 0.0]}
    assert _walk(0, x, neighbours, left, right) == [1, 2]


# -- contact forces ------------------------------------------------------------------------


def test_contact_forces_follow_the_force_law():
    g = geometry(1.5, half_width=10.0, outlet=True)
    x = np.array([
        [5.0, 12.0], [6.8, 12.0],        # a pair at distance 1.8: force 0.1
        on_wall(g, LEFT, 2.0, 0.75),     # slanted wall at distance 0.75
        [-9.5, 20.0],                    # side wall x = -10 at distance 0.5
        [1.5 - 0.4, -3.0],               # exit channel wall x = +1.5 at distance 0.4 (y < 0)
        [0.0, 2.0],                      # touches nothing
    ])  # fmt: skip
    r = np.ones(len(x))
    c = contact_forces(x, r, g)
    assert c.pairs.tolist() == [[0, 1]]
    assert c.pair_force == pytest.approx([0.1])
    walls = {(int(i), int(k)): (float(f), int(s)) for i, k, f, s in zip(c.wall_disk, c.wall_kind, c.wall_force, c.wall_side)}
    assert walls == {
        (2, SLANTED): (pytest.approx(0.25), LEFT),
        (3, SIDE): (pytest.approx(0.5), LEFT),
        (4, OUTLET): (pytest.approx(0.6), RIGHT),
    }
    inverse = contact_forces(x, r, g, wall_law="inverse")
    assert inverse.wall_force[inverse.wall_disk == 2] == pytest.approx([1 / 0.75 - 1.0])
    assert np.allclose(np.linalg.norm(x[c.wall_disk] - c.wall_point, axis=1), c.wall_distance)
    with pytest.raises(ValueError, match="unknown wall law"):
        contact_forces(x, r, g, wall_law="cubic")


def test_corner_acts_where_the_foot_falls_beyond_it():
    g = geometry(1.0, half_width=None)
    x = np.array([g.left_corner + [0.6, 0.3]])  # over the exit, 0.67 from the corner
    c = contact_forces(x, np.ones(1), g)
    assert c.wall_kind.tolist() == [CORNER]
    assert c.wall_point.tolist() == [g.left_corner.tolist()]
    assert c.wall_force == pytest.approx([1.0 - math.hypot(0.6, 0.3)])


# -- piles made by relaxation ---------------------------------------------------------------


def net_force(x: np.ndarray, r: np.ndarray, g: HopperGeometry, gravity: float) -> np.ndarray:
    """Contact + wall + gravity force (n, 2) [F0] from contact_forces (test helper)."""
    c = contact_forces(x, r, g)
    f = np.zeros_like(x)
    d = x[c.pairs[:, 0]] - x[c.pairs[:, 1]]
    push = c.pair_force[:, None] * d / np.linalg.norm(d, axis=1)[:, None]
    np.add.at(f, c.pairs[:, 0], push)
    np.add.at(f, c.pairs[:, 1], -push)
    away = (x[c.wall_disk] - c.wall_point) / c.wall_distance[:, None]
    np.add.at(f, c.wall_disk, c.wall_force[:, None] * away)
    f[:, 1] -= gravity * r**2
    return f


def relaxed_pile(n: int, w_over_d: float, seed: int, gravity: float = 0.01, dt: float = 0.5, steps: int = 8000):
    """Disks dropped into an open hopper and relaxed with overdamped dynamics
    (v = F / R^2, no viscous coupling; disks leave once below the exit).

    Returns (geometry, x, r, clogged): clogged when disks are left and all are at
    rest (max |v| < 1e-4 g)."""
    g = geometry(w_over_d, half_width=10.0)
    rng = np.random.default_rng(seed)
    r = draw_radii(n, 0.1, 3.0, rng)
    x = place_in_rows(r, g, 0.5, rng)
    for step in range(steps):
        v = net_force(x, r, g, gravity) / r[:, None] ** 2
        x = x + dt * v
        keep = x[:, 1] > 0.0
        x, r = x[keep], r[keep]
        if len(x) == 0:
            return g, x, r, False
        if step % 100 == 0 and np.abs(v[keep]).max() < 1e-4 * gravity:
            return g, x, r, True
    return g, x, r, False


@pytest.mark.parametrize("w_over_d, seeds", [(0.9, (0, 1, 2)), (1.4, (1, 2, 3)), (1.9, (3, 0, 1))])
def test_arches_of_relaxed_piles_are_valid(w_over_d, seeds):
    """The first seed clogs here; the others stand by should rounding differ."""
    for seed in seeds:
        g, x, r, at_rest = relaxed_pile(30, w_over_d, seed)
        if at_rest:
            assert arch_problems(x, r, g, arch_indices(x, r, g)) == [], (w_over_d, seed)
            return
    pytest.fail(f"no pile clogged at w/d = {w_over_d}")


def test_mean_arch_sizes_per_condition():
    trials = {
        "w_over_d": np.array([1.0, 1.0, 1.0, 2.0, 2.0, 3.0]),
        "g": np.array([0.01] * 6),
        "outcome": np.array(["clogged", "clogged", "drained", "clogged", "clogged", "timeout"]),
        "arch_size": np.array([1, 2, 0, 3, 0, 0]),
    }
    m = mean_arch_sizes(trials)
    assert m["w_over_d"].tolist() == [1.0, 2.0]
    assert m["n_clogged"].tolist() == [2, 2]
    assert m["mean"].tolist() == [1.5, 3.0]
    assert m["sem"][0] == pytest.approx(0.5) and math.isnan(m["sem"][1])
    assert m["n_missing"].tolist() == [0, 1]
