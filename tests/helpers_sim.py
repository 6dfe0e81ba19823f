"""Small constructed scenes for engine tests."""

from dataclasses import replace

import numpy as np

from hopper.config import preset
from hopper.engine import Simulation, TrialSpec


def config(n, solver="exact", integrator="rk4", dt=0.1, half_width=12.0, tol=1e-10, preset_name="paper", **protocol):
    cfg = preset(preset_name)
    scene = replace(cfg.scene, n_particles=n, half_width=half_width if preset_name == "paper" else cfg.scene.half_width)
    numerics = replace(cfg.numerics, solver=solver, integrator=integrator, dt=dt, tol=tol)
    return replace(cfg, scene=scene, numerics=numerics, protocol=replace(cfg.protocol, **protocol))


def constructed(cfg, positions, radii, w_over_d=1.6, g=1e-2, device="cpu"):
    """A Simulation of given positions (T, n, 2) / radii (T, n) (or a single trial (n, 2) / (n,))."""
    positions = np.asarray(positions, float)
    radii = np.asarray(radii, float)
    if positions.ndim == 2:
        positions, radii = positions[None], radii[None]
    trials = [TrialSpec(w_over_d, g, k) for k in range(len(positions))]
    return Simulation(cfg, trials, device, initial=(positions, radii))


def random_pile(rng, n, spread=8.0, height=12.0):
    """Random, overlapping, polydisperse disks above and just below the exit."""
    r = np.clip(1.0 + 0.1 * rng.standard_normal(n), 0.7, 1.3)
    x = np.column_stack([rng.uniform(-spread, spread, n), rng.uniform(-1.5, height, n)])
    return x, r
