"""Brute-force NumPy reference of the model (O(N^2), float64), for kernel tests only.

Written independently from the Warp kernels, straight from docs/design.md#model.
"""

import math

import numpy as np


def pair_forces(x, r, coupling_range=1.0, F0=1.0, b=1.0):
    """Contact force sum (n, 2) and coupled-neighbour matrix (n, n) bool."""
    d = x[:, None, :] - x[None, :, :]
    dist = np.sqrt((d**2).sum(-1))
    s = r[:, None] + r[None, :]
    np.fill_diagonal(dist, np.inf)
    touching = dist < s
    mag = np.where(touching, F0 * (1.0 - dist / s), 0.0)
    with np.errstate(invalid="ignore", divide="ignore"):
        unit = np.where(touching[..., None], d / dist[..., None], 0.0)
    force = (mag[..., None] * unit).sum(1)
    coupled = dist < coupling_range * s
    return force, coupled


def wall_push(dist, radius, F0=1.0, law="linear"):
    if dist >= radius:
        return 0.0
    if law == "inverse":
        return F0 * (1.0 / max(dist, 0.01) - 1.0 / radius)
    return F0 * (1.0 - dist / radius)


def wall_contacts(p, R, exit_half, angle_deg, half_width=None, floor_y=None, outlet=False):
    """Every wall particle centre p of radius R meets: (inward unit normal, distance)
    pairs.  The corners follow the 2017 code's rule literally: a corner acts on a
    particle that touches neither the slanted wall nor (below the exit) the channel
    wall of its side."""
    a = math.radians(angle_deg)
    contacts = []
    for sign in (-1.0, 1.0):
        corner = np.array([sign * exit_half, 0.0])
        along = np.array([sign * math.cos(a), math.sin(a)])
        normal = np.array([-sign * math.sin(a), math.cos(a)])
        q = p - corner
        touches = False
        if q @ along > 0 and q @ normal < R:
            contacts.append((normal, q @ normal))
            touches = True
        if outlet and p[1] < 0:
            gap = exit_half - sign * p[0]  # distance to the channel wall of this side
            if gap < R:
                contacts.append((np.array([-sign, 0.0]), gap))
                touches = True
        dist = np.linalg.norm(q)
        if not touches and q @ along <= 0 and 0 < dist < R:
            contacts.append((q / dist, dist))
    if half_width is not None:
        contacts.append((np.array([1.0, 0.0]), p[0] + half_width))
        contacts.append((np.array([-1.0, 0.0]), half_width - p[0]))
    if floor_y is not None:
        contacts.append((np.array([0.0, 1.0]), p[1] - floor_y))
    return [(n, d) for n, d in contacts if d < R]


def wall_forces(x, r, exit_half, angle_deg, half_width=None, floor_y=None, outlet=False, law="linear"):
    out = np.zeros_like(x)
    for i, (p, R) in enumerate(zip(x, r)):
        for normal, dist in wall_contacts(p, R, exit_half, angle_deg, half_width, floor_y, outlet):
            out[i] += normal * wall_push(dist, R, law=law)
    return out


def velocity_system(
    x, r, g, exit_half, angle_deg, half_width=None, floor_y=None, coupling_range=1.0, c=1.0, b=1.0, outlet=False, law="linear"
):
    """F (n, 2) and the dense matrix A = C + b L (n, n) of (C + b L) v = F."""
    contact, coupled = pair_forces(x, r, coupling_range)
    F = contact + wall_forces(x, r, exit_half, angle_deg, half_width, floor_y, outlet, law)
    F[:, 1] -= g * r**2
    L = -coupled.astype(float)
    np.fill_diagonal(L, coupled.sum(1))
    A = np.diag(c * r**2) + b * L
    return F, A


def implicit_matrix(x, r, g, exit_half, angle_deg, dt, half_width=None, floor_y=None, coupling_range=1.0, outlet=False):
    """F (n, 2) and the dense (2n, 2n) matrix (C + bL) x I2 + dt K of linearly
    implicit Euler, K = radial contact stiffness F0/(Ri+Rj) n n^T per overlapping
    pair plus the walls' normal stiffness F0/R_i n n^T (linear wall law)."""
    F, A = velocity_system(x, r, g, exit_half, angle_deg, half_width, floor_y, coupling_range, outlet=outlet)
    n = len(r)
    M = np.kron(A, np.eye(2))

    def add_wall(i, normal, dist):
        if dist < r[i]:
            M[2 * i : 2 * i + 2, 2 * i : 2 * i + 2] += dt * (1.0 / r[i]) * np.outer(normal, normal)

    for i in range(n):
        for j in range(n):
            if i == j:
                continue
            d = x[i] - x[j]
            dist = np.linalg.norm(d)
            s = r[i] + r[j]
            if dist < s:
                nn = np.outer(d / dist, d / dist) / s
                M[2 * i : 2 * i + 2, 2 * i : 2 * i + 2] += dt * nn
                M[2 * i : 2 * i + 2, 2 * j : 2 * j + 2] -= dt * nn
        for normal, dist in wall_contacts(x[i], r[i], exit_half, angle_deg, half_width, floor_y, outlet):
            add_wall(i, normal, dist)
    return F, M
