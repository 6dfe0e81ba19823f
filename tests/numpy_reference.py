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


def wall_forces(x, r, exit_half, angle_deg, half_width=None, floor_y=None, outlet=False, law="linear"):
    a = math.radians(angle_deg)
    out = np.zeros_like(x)
    for i, (p, R) in enumerate(zip(x, r)):
        f = np.zeros(2)
        for sign in (-1.0, 1.0):
            corner = np.array([sign * exit_half, 0.0])
            along = np.array([sign * math.cos(a), math.sin(a)])
            normal = np.array([-sign * math.sin(a), math.cos(a)])
            q = p - corner
            # the 2017 code's rule: a corner acts on a particle that touches neither
            # the slanted wall nor (below the exit) the channel wall of its side
            touches = False
            if q @ along > 0 and q @ normal < R:
                f += normal * wall_push(q @ normal, R, law=law)
                touches = True
            if outlet and p[1] < 0:
                gap = exit_half - sign * p[0]  # distance to the channel wall of this side
                if gap < R:
                    f[0] -= sign * wall_push(gap, R, law=law)
                    touches = True
            dist = np.linalg.norm(q)
            if not touches and q @ along <= 0 and 0 < dist < R:
                f += q / dist * wall_push(dist, R, law=law)
        if half_width is not None:
            f[0] += wall_push(p[0] + half_width, R, law=law)
            f[0] -= wall_push(half_width - p[0], R, law=law)
        if floor_y is not None:
            f[1] += wall_push(p[1] - floor_y, R, law=law)
        out[i] = f
    return out


def velocity_system(x, r, g, exit_half, angle_deg, half_width=None, floor_y=None, coupling_range=1.0, c=1.0, b=1.0, outlet=False, law="linear"):
    """F (n, 2) and the dense matrix A = C + b L (n, n) of (C + b L) v = F."""
    contact, coupled = pair_forces(x, r, coupling_range)
    F = contact + wall_forces(x, r, exit_half, angle_deg, half_width, floor_y, outlet, law)
    F[:, 1] -= g * r**2
    L = -coupled.astype(float)
    np.fill_diagonal(L, coupled.sum(1))
    A = np.diag(c * r**2) + b * L
    return F, A


def implicit_matrix(x, r, g, exit_half, angle_deg, dt, half_width=None, floor_y=None, coupling_range=1.0):
    """F (n, 2) and the dense (2n, 2n) matrix (C + bL) x I2 + dt K of linearly
    implicit Euler, K = radial contact stiffness F0/(Ri+Rj) n n^T per overlapping
    pair plus the walls' normal stiffness F0/R_i n n^T (linear wall law)."""
    F, A = velocity_system(x, r, g, exit_half, angle_deg, half_width, floor_y, coupling_range)
    n = len(r)
    M = np.kron(A, np.eye(2))
    a = math.radians(angle_deg)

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
        p = x[i]
        for sign in (-1.0, 1.0):
            corner = np.array([sign * exit_half, 0.0])
            along = np.array([sign * math.cos(a), math.sin(a)])
            normal = np.array([-sign * math.sin(a), math.cos(a)])
            q = p - corner
            if q @ along > 0:
                add_wall(i, normal, q @ normal)
            elif 0 < np.linalg.norm(q) < r[i]:
                add_wall(i, q / np.linalg.norm(q), np.linalg.norm(q))
        if half_width is not None:
            add_wall(i, np.array([1.0, 0.0]), p[0] + half_width)
            add_wall(i, np.array([-1.0, 0.0]), half_width - p[0])
        if floor_y is not None:
            add_wall(i, np.array([0.0, 1.0]), p[1] - floor_y)
    return F, M
