"""Brute-force NumPy reference of the model (O(N^2), float64), for kernel tests only.

Written independently from the Warp kernels, straight from DESIGN.md §1.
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
            if q @ along > 0:
                f += normal * wall_push(q @ normal, R, law=law)
            else:
                dist = np.linalg.norm(q)
                if 0 < dist < R:
                    f += q / dist * wall_push(dist, R, law=law)
        if half_width is not None:
            f[0] += wall_push(p[0] + half_width, R, law=law)
            f[0] -= wall_push(half_width - p[0], R, law=law)
        if outlet and p[1] < 0:
            f[0] += wall_push(p[0] + exit_half, R, law=law)
            f[0] -= wall_push(exit_half - p[0], R, law=law)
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
