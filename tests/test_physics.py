"""Analytic solutions and force balance, through the full engine."""

import math

import numpy as np
import pytest

import numpy_reference as ref
from helpers_sim import config, constructed


@pytest.mark.parametrize("solver", ["exact", "lagged"])
def test_isolated_particle_falls_at_speed_g(solver):
    cfg = config(1, solver=solver, settle_speed=1e-300)  # keep the floor: never opens
    sim = constructed(cfg, [[0.3, 40.0]], [1.17], g=0.02)
    results = sim.run(max_steps=500)
    x = sim.state.x.numpy()[0]
    v = sim.state.v_step.numpy()[0]
    np.testing.assert_allclose(v, [0.0, -0.02], rtol=0, atol=1e-15)
    np.testing.assert_allclose(x, [0.3, 40.0 - 0.02 * 500 * 0.1], rtol=0, atol=1e-11)
    # falling at speed g it never comes to rest, so the floor never opens: the trial
    # is still settling after all 500 steps, its settling clock at 500 dt, no exit time
    r = results[0]
    assert (r.outcome, r.steps, r.n_exited, r.t_end) == ("running", 500, 0, 0.0)
    assert r.t_settle == pytest.approx(500 * 0.1, rel=1e-12)


@pytest.mark.parametrize("law", ["linear", "inverse"])
def test_particle_on_flat_floor_settles_at_predicted_overlap(law):
    """Weight rho g R^2 balances the wall push: linear F0 (1 - d/R) = g R^2 gives
    d = R (1 - g R^2); inverse F0 (1/d - 1/R) = g R^2 gives d = 1 / (g R^2 + 1/R)."""
    g, R = 0.05, 1.2
    cfg = config(1, settle_speed=1e-300, dt=0.2)
    if law == "inverse":
        from dataclasses import replace

        cfg = replace(cfg, physics=replace(cfg.physics, wall_law="inverse"))
    sim = constructed(cfg, [[0.0, cfg.protocol.floor_y + R + 0.5]], [R], g=g)
    sim.run(max_steps=3000)
    d = sim.state.x.numpy()[0, 1] - cfg.protocol.floor_y
    expect = R * (1 - g * R**2) if law == "linear" else 1.0 / (g * R**2 + 1.0 / R)
    assert abs(d - expect) < 1e-10


def test_two_overlapping_particles_separate_as_the_two_body_ode():
    """Equal radii R, exact solve: (c R^2 + 2b) v = F0 (1 - s/2R) along the line of
    centres, so ds/dt = 2 F0 (1 - s/2R) / (c R^2 + 2b); with R = c = b = F0 = 1,
    s(t) = 2 - (2 - s0) exp(-t/3)."""
    s0, dt, steps = 1.4, 0.01, 300
    cfg = config(2, solver="exact", dt=dt, tol=1e-14, settle_speed=1e-300)
    x = np.array([[-s0 / 2, 60.0], [s0 / 2, 60.0]])
    sim = constructed(cfg, x, [1.0, 1.0], g=1e-12)
    sim.run(max_steps=steps)
    p = sim.state.x.numpy()
    s = p[1, 0] - p[0, 0]
    t = dt * steps
    assert abs(s - (2 - (2 - s0) * math.exp(-t / 3))) < 1e-9


@pytest.mark.slow
def test_clogged_configuration_is_in_force_balance():
    # the 1e-10 threshold: the certified test ends a clog at speeds up to 1e-6 g
    cfg = config(40, solver="exact", half_width=8.0, clog_test="threshold")
    sim = constructed_from_seed(cfg, w_over_d=0.6, g=0.05)
    (res,) = sim.run()
    assert res.outcome == "clogged"
    F, A_diag = sim.force_and_diagonal()
    keep = res.final_ids
    x, r = res.final_positions, res.final_radii
    g = 0.05
    # every particle: net force tiny compared with its weight
    assert np.abs(F[keep]).max() < 1e-8 * g
    # the whole pile: the walls carry its weight (contact forces cancel in pairs)
    walls = ref.wall_forces(x, r, 0.6, cfg.scene.wall_angle_deg, cfg.scene.half_width)
    total_weight = g * (r**2).sum()
    assert abs(walls[:, 1].sum() - total_weight) < 1e-8 * total_weight
    assert abs(walls[:, 0].sum()) < 1e-8 * total_weight


def constructed_from_seed(cfg, w_over_d, g, seed=11):
    from hopper.engine import Simulation, TrialSpec

    return Simulation(cfg, [TrialSpec(w_over_d, g, seed)], "cpu")
