"""Convergence orders of the integrators, through the full engine (docs/numerics.md).

The smooth scene (hopper.accuracy.studies.smooth_scene): a rhombus of four overlapping
disks relaxing under gravity plus one disk pressed into the floor; over t in [0, 2]
no contact opens or closes, so the right-hand side v(x) is smooth.  Errors are the
largest position difference at t = 2 against the same method at dt_min / 64, with
the exact solver at tol 1e-14; the slope of log error against log dt is the order.
"""

import numpy as np
import pytest

from hopper.accuracy.studies import Method, convergence, smooth_contacts_persist, smooth_run, smooth_scene
from hopper.config import INTEGRATORS
from hopper.kernels.stage import TABLEAUX

ORDERS = [("euler", 1), ("heun", 2), ("rk4", 4)] + ([("implicit", 1)] if "implicit" in INTEGRATORS else [])


def test_the_smooth_scene_keeps_its_contacts():
    """The premise of the order tests: along the reference trajectory every pair
    keeps its contact state (overlap or gap > 0.05 <R>), the floor disk stays pressed."""
    _, samples = smooth_run(Method("rk4", 0.025 / 64, "exact", 1e-14), sample_every=16)
    assert smooth_contacts_persist(samples, smooth_scene()[1])


@pytest.mark.parametrize("integrator, order", ORDERS)
def test_exact_solver_recovers_the_order(integrator, order):
    c = convergence(integrator, "exact")
    assert abs(c["slope"] - order) < 0.15, c
    assert TABLEAUX[integrator].order == order
    assert all(a > b for a, b in zip(c["errors"], c["errors"][1:])), c
    # well above the rounding floor, so the slope is the method's
    assert min(c["errors"]) > 1e-12


@pytest.mark.parametrize("integrator, order", ORDERS)
def test_exact_solver_converges_to_the_true_solution(integrator, order):
    """Against RK4 at dt/64 (the true solution), the same order."""
    c = convergence(integrator, "exact", against="exact")
    assert abs(c["slope"] - order) < 0.15, c


@pytest.mark.parametrize("integrator", ["euler", "heun", "rk4"])
def test_lagged_solver_is_first_order_whatever_the_integrator(integrator):
    """The lagged solve is not a function of x alone (neighbours' velocities come from
    the previous stage): it converges to the true solution, at first order, and
    caps Heun and RK4 at first order too."""
    own = convergence(integrator, "lagged")
    true = convergence(integrator, "lagged", against="exact")
    for c in (own, true):
        assert abs(c["slope"] - 1.0) < 0.15, c
    # at the paper's dt the lagged error dominates the integrator's: RK4 lagged is
    # no better than Euler exact
    rk4_exact = convergence("rk4", "exact", against="exact")
    assert true["errors"][1] > 100 * rk4_exact["errors"][1]


def test_lagged_and_exact_agree_where_one_sweep_is_exact():
    """Two equal disks, symmetric: one Jacobi sweep from the previous stage is not
    the exact solve, but both converge to the analytic s(t) = 2 - (2 - s0) e^{-t/3}."""
    import math

    from helpers_sim import config, constructed

    s0, T = 1.4, 3.0
    errs = {}
    for solver in ("exact", "lagged"):
        for dt in (0.1, 0.05):
            sim = constructed(
                config(2, solver=solver, dt=dt, tol=1e-14, settle_speed=1e-300),
                [[-s0 / 2, 60.0], [s0 / 2, 60.0]],
                [1.0, 1.0],
                g=1e-12,
            )
            sim.run(max_steps=int(round(T / dt)))
            p = sim.state.x.numpy()
            errs[solver, dt] = abs(p[1, 0] - p[0, 0] - (2 - (2 - s0) * math.exp(-T / 3)))
    assert errs["exact", 0.05] < 1e-7
    assert errs["lagged", 0.05] < 0.6 * errs["lagged", 0.1]
    assert np.isfinite(list(errs.values())).all()
