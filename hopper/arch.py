"""The clogging arch of a final state, and the contact forces drawn with it (docs/design.md#outcomes).

Units: mean radius <R> = 1 (mean diameter d = 2), forces in F0.  Positions are
(n, 2) float64 centres [<R>], radii (n,) float64 [<R>].  ``docs/arch.md`` explains
the definitions below with pictures in words.

Contacts (the force law of docs/design.md#model, read off `kernels/forces.py`):

- two disks touch when |r_i - r_j| < R_i + R_j; the force is F0 (1 - |r_ij| / (R_i + R_j));
- a disk touches a wall when its centre is closer than R_i to it (the wall is a
  particle of radius 0); the force is F0 (1 - dist / R_i) (or the 2017 code's
  F0 (1/dist - 1/R_i)).  Each slanted wall is the half-line rising from its exit
  corner; where the foot of the perpendicular falls beyond the corner, the corner
  acts as a point.  Side walls x = +-X (if any) and, below y = 0, the exit channel
  x = +-w/2 (if any) are lines.

The arch.  Only disks whose centre is above the exit line (y > 0) can carry the
pile, so only they are candidates.  Their *contact network* is the graph of
touching pairs, kept only where the pair are also neighbours in the power diagram
of the disks (the weighted Delaunay triangulation): this drops, rarely, a pair
whose lens is buried in a third disk, keeps the connectivity of the union of the
disks, and makes the network a planar straight-line drawing (edges between
centres never cross).  Two virtual nodes stand for the sides: LEFT (left
slanted wall, left exit corner, left side wall) and RIGHT; a disk touching a
side has an edge to the point of that wall nearest to its centre.

The network and the exit bound one region of the plane, the *exit face*: the
points that can be reached from the exit opening without crossing a contact.
The arch is the part of that face's boundary that runs from the left side to the
right side, as a simple chain: the disks a walker meets who starts on the left
wall just above the corner and keeps the exit on its right hand.  Concretely:

1. Keep the connected components of the network that touch both sides.
2. Start at the disk of those components whose left-side contact is lowest along
   the left boundary (a corner contact ranks below every wall contact; among
   corner contacts, the disk nearest the exit direction ranks lowest).
3. At each disk, arriving from the previous node, leave along the first edge met
   turning counter-clockwise from the edge just used (the sharpest right turn:
   the right-hand rule, which follows the lower boundary of the network).
4. Stop on reaching RIGHT.  Erase loops (a disk hanging below the chain is
   walked round and back; it is not part of it).

So "lowest" means: no contact edge and no other spanning chain passes between the
arch and the exit; every other chain that spans the exit lies on or above it.  The
result is ordered from the left side to the right side.  A single disk touching
both corners is an arch of size 1.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import ConvexHull, cKDTree

from hopper.scene import HopperGeometry

LEFT = -1
RIGHT = 1
"""Codes of the two sides of the hopper (``Contacts.wall_side``): the sign of x."""

_LEFT_NODE, _RIGHT_NODE = -1, -2
"""The virtual nodes of the sides in :func:`_walk` (disks are numbered from 0)."""

SLANTED, CORNER, SIDE, OUTLET = 0, 1, 2, 3
"""Codes of ``Contacts.wall_kind``: slanted wall, exit corner (a point), vertical
side wall x = +-X, exit-channel wall x = +-w/2 below the exit."""


@dataclass(frozen=True)
class Contacts:
    """Touching pairs and wall contacts of a set of disks, with their forces.

    Indices refer to the rows of the positions given to :func:`contact_forces`.

    Attributes:
        pairs: (m, 2) int64, i < j, disks with |r_i - r_j| < R_i + R_j.
        pair_force: (m,) float64 [F0], F0 (1 - |r_ij| / (R_i + R_j)).
        wall_disk: (k,) int64, the disk of each wall contact.
        wall_side: (k,) int64, LEFT or RIGHT.
        wall_kind: (k,) int64, SLANTED, CORNER, SIDE or OUTLET.
        wall_point: (k, 2) float64 [<R>], the wall's point nearest to the centre
            (the foot of the perpendicular, or the corner).
        wall_distance: (k,) float64 [<R>], distance from the centre to the wall
            (negative for a centre beyond a line wall, as in the kernel).
        wall_force: (k,) float64 [F0], the wall law at that distance.
    """

    pairs: np.ndarray
    pair_force: np.ndarray
    wall_disk: np.ndarray
    wall_side: np.ndarray
    wall_kind: np.ndarray
    wall_point: np.ndarray
    wall_distance: np.ndarray
    wall_force: np.ndarray


def contact_forces(positions: np.ndarray, radii: np.ndarray, geometry: HopperGeometry, wall_law: str = "linear") -> Contacts:
    """Every disk-disk and disk-wall contact of a configuration, with its force in
    units of F0.

    Args:
        positions: (n, 2) float64 centres [<R>].
        radii: (n,) float64 [<R>].
        geometry: the hopper's walls.
        wall_law: 'linear', F0 (1 - dist/R_i) (paper), or 'inverse',
            F0 (1/max(dist, 0.01) - 1/R_i) (the 2017 reference code).
    """
    x = np.asarray(positions, dtype=np.float64).reshape(-1, 2)
    r = np.asarray(radii, dtype=np.float64).reshape(-1)
    pairs = _touching_pairs(x, r)
    dist = np.linalg.norm(x[pairs[:, 0]] - x[pairs[:, 1]], axis=1)
    pair_force = 1.0 - dist / (r[pairs[:, 0]] + r[pairs[:, 1]])

    disk, side, kind, point, wdist = [], [], [], [], []

    def add(mask: np.ndarray, side_code: int, kind_code: int, foot: np.ndarray, d: np.ndarray) -> None:
        touching = mask & (d < r)
        disk.append(np.flatnonzero(touching))
        side.append(np.full(int(touching.sum()), side_code))
        kind.append(np.full(int(touching.sum()), kind_code))
        point.append(foot[touching])
        wdist.append(d[touching])

    s, c = math.sin(geometry.angle_rad), math.cos(geometry.angle_rad)
    half = geometry.exit_half_width
    for code in (LEFT, RIGHT):
        corner = np.array([code * half, 0.0])
        along = np.array([code * c, s])  # up the slanted wall, away from the corner
        normal = np.array([-code * s, c])  # into the hopper
        q = x - corner
        t = q @ along
        on_wall = t > 0.0
        d_wall = q @ normal
        add(on_wall, code, SLANTED, x - d_wall[:, None] * normal, d_wall)
        add(~on_wall, code, CORNER, np.broadcast_to(corner, x.shape), np.linalg.norm(q, axis=1))
        if geometry.half_width is not None:
            wall_x = code * geometry.half_width
            foot = np.column_stack([np.full(len(x), wall_x), x[:, 1]])
            add(np.ones(len(x), bool), code, SIDE, foot, code * (wall_x - x[:, 0]))
        if geometry.outlet_walls:
            foot = np.column_stack([np.full(len(x), code * half), x[:, 1]])
            add(x[:, 1] < 0.0, code, OUTLET, foot, half - code * x[:, 0])

    wall_disk = np.concatenate(disk).astype(np.int64)
    wall_distance = np.concatenate(wdist)
    return Contacts(
        pairs=pairs,
        pair_force=pair_force,
        wall_disk=wall_disk,
        wall_side=np.concatenate(side).astype(np.int64),
        wall_kind=np.concatenate(kind).astype(np.int64),
        wall_point=np.concatenate(point).reshape(-1, 2),
        wall_distance=wall_distance,
        wall_force=_wall_magnitude(wall_distance, r[wall_disk], wall_law),
    )


def _wall_magnitude(dist: np.ndarray, radius: np.ndarray, wall_law: str) -> np.ndarray:
    """Wall push [F0] at centre distance `dist` < R_i (docs/design.md#model, #the-2017-reference-code)."""
    if wall_law == "linear":
        return 1.0 - dist / radius
    if wall_law == "inverse":
        return 1.0 / np.maximum(dist, 0.01) - 1.0 / radius
    raise ValueError(f"unknown wall law {wall_law!r}; choose linear or inverse")


def _touching_pairs(x: np.ndarray, r: np.ndarray) -> np.ndarray:
    """(m, 2) int64, i < j, sorted: pairs with |x_i - x_j| < r_i + r_j."""
    if len(x) < 2:
        return np.zeros((0, 2), dtype=np.int64)
    near = cKDTree(x).query_pairs(2.0 * float(r.max()), output_type="ndarray").astype(np.int64)
    near = near[np.linalg.norm(x[near[:, 0]] - x[near[:, 1]], axis=1) < r[near[:, 0]] + r[near[:, 1]]]
    near.sort(axis=1)
    return near[np.lexsort((near[:, 1], near[:, 0]))]


def _power_neighbours(x: np.ndarray, r: np.ndarray) -> np.ndarray:
    """(e, 2) int64, i < j: edges of the power diagram's dual (weighted Delaunay
    triangulation) of disks (x, r), a planar straight-line graph.

    Lifted points (x, y, x^2 + y^2 - r^2); the lower convex hull projects to the
    triangulation.  Three far points of weight 0 make the hull full-dimensional
    whatever the input (collinear centres, n < 4) and are dropped afterwards.
    """
    n = len(x)
    if n < 2:
        return np.zeros((0, 2), dtype=np.int64)
    centred = x - x.mean(axis=0)
    far = 1e2 * (float(np.abs(centred).max()) + float(r.max()) + 1.0)
    ghosts = far * np.array([[0.0, 2.0], [-math.sqrt(3.0), -1.0], [math.sqrt(3.0), -1.0]])
    pts = np.vstack([centred, ghosts])
    w = np.concatenate([r, np.zeros(3)])
    hull = ConvexHull(np.column_stack([pts, (pts**2).sum(axis=1) - w**2]))
    tri = hull.simplices[hull.equations[:, 2] < 0.0]
    edges = np.sort(np.vstack([tri[:, [0, 1]], tri[:, [1, 2]], tri[:, [0, 2]]]), axis=1)
    edges = np.unique(edges, axis=0)
    return edges[edges[:, 1] < n].astype(np.int64)


def _side_feet(contacts: Contacts, geometry: HopperGeometry, x: np.ndarray, side: int) -> dict[int, tuple[float, np.ndarray]]:
    """For each disk touching `side`: (rank along that side's boundary, wall point).

    The rank grows along the boundary from the bottom up: exit-channel walls by the
    height of their foot (below -pi); the corner by the angle in [0, pi] between
    the centre's direction from the corner and the exit direction, minus pi (so
    the disk nearest the exit ranks lowest); slanted walls by the distance of their
    foot from the corner (>= 0); side walls by the height of their foot above the
    slanted wall's length.  A disk touching the side twice (the pocket where a
    slanted wall meets a side wall) keeps its lowest contact.
    """
    corner = np.array([side * geometry.exit_half_width, 0.0])
    wall_length = geometry.join_height / math.sin(geometry.angle_rad)  # inf without side walls
    feet: dict[int, tuple[float, np.ndarray]] = {}
    for k in np.flatnonzero(contacts.wall_side == side):
        i, kind, p = int(contacts.wall_disk[k]), contacts.wall_kind[k], contacts.wall_point[k]
        if kind == CORNER:
            q = x[i] - corner
            rank = math.atan2(q[1], -side * q[0]) - math.pi
        elif kind == SLANTED:
            rank = float(np.linalg.norm(p - corner))
        elif kind == SIDE:
            rank = wall_length + (p[1] - geometry.join_height)
        else:  # OUTLET
            rank = p[1] - math.pi
        if i not in feet or rank < feet[i][0]:
            feet[i] = (rank, p)
    return feet


def arch_indices(positions: np.ndarray, radii: np.ndarray, geometry: HopperGeometry) -> np.ndarray:
    """Rows of the clogging arch in `positions`, ordered from left to right.

    Args:
        positions: (n, 2) float64 centres [<R>] of the particles in the hopper.
        radii: (n,) float64 [<R>].
        geometry: the hopper's walls.

    Returns:
        (k,) int64 row indices; empty when no chain of touching disks above the exit
        spans it from side to side.  See the module docstring for the definition.
    """
    x_all = np.asarray(positions, dtype=np.float64).reshape(-1, 2)
    r_all = np.asarray(radii, dtype=np.float64).reshape(-1)
    above = np.flatnonzero(x_all[:, 1] > 0.0)
    x, r = x_all[above], r_all[above]
    contacts = contact_forces(x, r, geometry)
    left = _side_feet(contacts, geometry, x, LEFT)
    right = _side_feet(contacts, geometry, x, RIGHT)
    if not left or not right:
        return np.zeros(0, dtype=np.int64)
    edges = _power_neighbours(x, r)
    edges = edges[np.linalg.norm(x[edges[:, 0]] - x[edges[:, 1]], axis=1) < r[edges[:, 0]] + r[edges[:, 1]]]
    n = len(x)
    graph = coo_matrix((np.ones(len(edges)), (edges[:, 0], edges[:, 1])), shape=(n, n))
    _, label = connected_components(graph, directed=False)
    spanning = set(label[list(left)].tolist()) & set(label[list(right)].tolist())
    starts = [i for i in left if label[i] in spanning]
    if not starts:
        return np.zeros(0, dtype=np.int64)
    start = min(starts, key=lambda i: left[i][0])
    neighbours: list[list[int]] = [[] for _ in range(n)]
    for i, j in edges.tolist():
        neighbours[i].append(j)
        neighbours[j].append(i)
    chain = _walk(start, x, neighbours, {i: p for i, (_, p) in left.items()}, {i: p for i, (_, p) in right.items()})
    return above[np.asarray(chain, dtype=np.int64)]


def _walk(
    start: int, x: np.ndarray, neighbours: list[list[int]], left: dict[int, np.ndarray], right: dict[int, np.ndarray]
) -> list[int]:
    """Right-hand-rule walk from the LEFT side through disk `start` to the RIGHT side.

    Args:
        start: the first disk (it touches the left side).
        x: (n, 2) float64 centres [<R>].
        neighbours: the contact network, as adjacency lists.
        left, right: wall point (2,) [<R>] of every disk touching that side.

    Returns:
        The loop-erased list of disks walked, or [] if RIGHT is never reached (the
        walk is bounded by the number of directed edges, which it cannot exceed
        without repeating itself).  Should the walk come back to the left side
        (possible only if a wall edge crosses a contact edge, i.e. with huge
        overlaps), the chain starts afresh from that disk.
    """
    chain = [start]
    current = start
    back = _angle(left[start] - x[start])
    n_directed = sum(len(a) for a in neighbours) + len(left) + len(right)
    for _ in range(n_directed + 1):
        targets = list(neighbours[current])
        points = [x[j] for j in targets]
        for node, feet in ((_LEFT_NODE, left), (_RIGHT_NODE, right)):
            if current in feet:
                targets.append(node)
                points.append(feet[current])
        turn = np.mod(_angle(np.asarray(points) - x[current]) - back, 2.0 * math.pi)
        turn[turn < 1e-12] = 2.0 * math.pi  # the edge just used comes last
        nxt = targets[int(np.argmin(turn))]
        if nxt == _RIGHT_NODE:
            return _erase_loops(chain)
        if nxt == _LEFT_NODE:
            chain = [current]
            back = _angle(left[current] - x[current])
            continue
        back = _angle(x[current] - x[nxt])
        current = nxt
        chain.append(current)
    return []


def _angle(v: np.ndarray) -> np.ndarray:
    """Direction angle(s) [rad] of vector(s) v (..., 2)."""
    return np.arctan2(v[..., 1], v[..., 0])


def _erase_loops(walk: list[int]) -> list[int]:
    """The simple path left after cutting every closed excursion out of `walk`."""
    path: list[int] = []
    for v in walk:
        if v in path:
            del path[path.index(v) + 1 :]
        else:
            path.append(v)
    return path


def find_arch(positions: np.ndarray, radii: np.ndarray, ids: np.ndarray, geometry: HopperGeometry) -> np.ndarray:
    """Ids of the clogging arch of a final state, ordered from left to right.

    Args:
        positions: (n, 2) float64 centres [<R>] of the particles left in the hopper.
        radii: (n,) float64 [<R>].
        ids: (n,) int particle ids of those rows.
        geometry: the hopper's walls.

    Returns:
        (k,) int32 ids; empty when no chain spans the exit (see :func:`arch_indices`).
    """
    return np.asarray(ids)[arch_indices(positions, radii, geometry)].astype(np.int32)


def arch_problems(positions: np.ndarray, radii: np.ndarray, geometry: HopperGeometry, arch: np.ndarray) -> list[str]:
    """What is wrong with `arch` as the clogging arch of a configuration; [] if nothing.

    Checks: the arch is a non-empty chain of distinct disks above the exit line
    (y > 0), consecutive disks touch, the first touches the left side and the last
    the right side, and no other disk's centre lies in the region below the arch:
    the polygon from the first disk's left wall point through the arch centres to
    the last disk's right wall point, closed by the exit.

    Args:
        positions: (n, 2) float64 centres [<R>]; radii: (n,) float64 [<R>].
        geometry: the hopper's walls.
        arch: (k,) int row indices into positions, left to right.
    """
    x = np.asarray(positions, dtype=np.float64).reshape(-1, 2)
    r = np.asarray(radii, dtype=np.float64).reshape(-1)
    arch = np.asarray(arch, dtype=np.int64).reshape(-1)
    if len(arch) == 0:
        return ["no arch"]
    problems = []
    if len(np.unique(arch)) != len(arch):
        problems.append(f"a disk appears twice in the arch {arch.tolist()}")
    for i in arch[x[arch, 1] <= 0.0]:
        problems.append(f"arch disk {i} is not above the exit (y = {x[i, 1]:.3g})")
    for i, j in zip(arch[:-1], arch[1:]):
        gap = np.linalg.norm(x[i] - x[j]) - r[i] - r[j]
        if gap >= 0.0:
            problems.append(f"consecutive arch disks {i} and {j} do not touch (gap {gap:.3g})")
    contacts = contact_forces(x, r, geometry)
    ends = []
    for side, i, name in ((LEFT, arch[0], "left"), (RIGHT, arch[-1], "right")):
        feet = _side_feet(contacts, geometry, x, side)
        if int(i) in feet:
            ends.append(feet[int(i)][1])
        else:
            problems.append(f"the {name} end of the arch, disk {i}, does not touch the {name} side")
    if len(ends) == 2:
        polygon = np.vstack([ends[0], x[arch], ends[1], geometry.right_corner, geometry.left_corner])
        others = np.setdiff1d(np.arange(len(x)), arch)
        for i in others[_inside(x[others], polygon)]:
            problems.append(f"disk {i} at {np.round(x[i], 3).tolist()} lies below the arch")
    return problems


def _inside(points: np.ndarray, polygon: np.ndarray) -> np.ndarray:
    """(m,) bool: points (m, 2) inside the closed polygon (k, 2), even-odd rule."""
    a, b = polygon, np.roll(polygon, -1, axis=0)
    px, py = points[:, :1], points[:, 1:]
    crosses = (a[:, 1] > py) != (b[:, 1] > py)
    with np.errstate(divide="ignore", invalid="ignore"):
        x_cross = a[:, 0] + (py - a[:, 1]) * (b[:, 0] - a[:, 0]) / (b[:, 1] - a[:, 1])
    return (crosses & (px < x_cross)).sum(axis=1) % 2 == 1


def mean_arch_sizes(trials: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Mean arch size per condition (w/d, g) over the clogged trials of a trial table.

    Args:
        trials: columns ``w_over_d``, ``g``, ``outcome`` (str) and ``arch_size``
            (as :attr:`hopper.archive.Campaign.trials`), each (n_trials,).

    Returns:
        Columns, one row per condition with at least one clog, sorted by (w/d, g):
        ``w_over_d``, ``g`` (float64), ``n_clogged`` (int64), ``mean`` (float64,
        over clogs whose arch was found), ``sem`` (float64, standard error of the
        mean; NaN below two arches), ``n_missing`` (int64, clogs without an arch).
    """
    clogged = np.asarray(trials["outcome"]).astype(str) == "clogged"
    w = np.asarray(trials["w_over_d"], dtype=np.float64)[clogged]
    g = np.asarray(trials["g"], dtype=np.float64)[clogged]
    size = np.asarray(trials["arch_size"], dtype=np.int64)[clogged]
    rows = sorted(set(zip(w.tolist(), g.tolist())))
    out = {k: [] for k in ("w_over_d", "g", "n_clogged", "mean", "sem", "n_missing")}
    for wd, gg in rows:
        sel = size[(w == wd) & (g == gg)]
        found = sel[sel > 0]
        out["w_over_d"].append(wd)
        out["g"].append(gg)
        out["n_clogged"].append(len(sel))
        out["mean"].append(found.mean() if len(found) else math.nan)
        out["sem"].append(found.std(ddof=1) / math.sqrt(len(found)) if len(found) > 1 else math.nan)
        out["n_missing"].append(len(sel) - len(found))
    dtypes = {"n_clogged": np.int64, "n_missing": np.int64}
    return {k: np.asarray(v, dtype=dtypes.get(k, np.float64)) for k, v in out.items()}
