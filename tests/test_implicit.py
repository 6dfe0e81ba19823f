"""The linearly implicit Euler integrator: against a dense solve, and analytic limits."""

import math

import numpy as np

import numpy_reference as ref
from helpers_sim import config, constructed, random_pile


def test_one_implicit_step_matches_the_dense_linear_solve():
    rng = np.random.default_rng(8)
    n, dt = 120, 2.0
    cfg = config(n, integrator="implicit", dt=dt, tol=1e-14, settle_speed=1e-300)
    x, r = random_pile(rng, n)
    sim = constructed(cfg, x, r, w_over_d=1.2, g=0.01)
    sim.run(max_steps=1)
    F, M = ref.implicit_matrix(
        x, r, 0.01, 1.2, cfg.scene.wall_angle_deg, dt, cfg.scene.half_width, cfg.protocol.floor_y, outlet=cfg.scene.outlet_walls
    )
    assert np.allclose(M, M.T) and np.linalg.eigvalsh(M).min() > 0  # SPD: CG applies
    dx_ref = np.linalg.solve(M, dt * F.ravel()).reshape(n, 2)
    np.testing.assert_allclose(sim.state.x.numpy() - x, dx_ref, rtol=0, atol=1e-11 * np.abs(dx_ref).max())


def test_implicit_is_exact_for_free_fall_and_the_floor_equilibrium_at_large_dt():
    cfg = config(2, integrator="implicit", dt=20.0, tol=1e-14, settle_speed=1e-300)
    R, g = 1.2, 0.01
    sim = constructed(cfg, [[-5.0, 60.0], [0.0, cfg.protocol.floor_y + R + 0.3]], [1.0, R], g=g)
    sim.run(max_steps=100)
    x = sim.state.x.numpy()
    assert abs(x[0, 1] - (60.0 - g * 20.0 * 100)) < 1e-9  # falls at speed g
    assert abs(x[1, 1] - cfg.protocol.floor_y - R * (1 - g * R**2)) < 1e-10  # F0 (1 - d/R) = g R^2


def test_implicit_euler_is_first_order_on_two_body_relaxation():
    s0, T = 1.4, 3.0

    def separation(dt):
        cfg = config(2, integrator="implicit", dt=dt, tol=1e-14, settle_speed=1e-300)
        sim = constructed(cfg, np.array([[-s0 / 2, 60.0], [s0 / 2, 60.0]]), [1.0, 1.0], g=1e-12)
        sim.run(max_steps=int(round(T / dt)))
        p = sim.state.x.numpy()
        return p[1, 0] - p[0, 0]

    exact = 2 - (2 - s0) * math.exp(-T / 3)
    dts = [0.3, 0.15, 0.075]
    errors = [abs(separation(dt) - exact) for dt in dts]
    slope = np.polyfit(np.log(dts), np.log(errors), 1)[0]
    assert 0.9 < slope < 1.1
