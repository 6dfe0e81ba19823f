"""Where each method fails (docs/numerics.md): stability limits, the engine's stop
past them, and float32's speed floor.

Scene: 40 disks at rest on the temporary floor (hopper.accuracy.studies.settled_pile,
relaxed to max |v(x)| / g ~ 1e-10), g = 0.05.  Linear theory: a mode decaying at
rate lambda is stable under an explicit Runge-Kutta method while lambda dt stays
inside the method's real stability interval (2 for Euler and Heun, 2.785 for RK4);
lambda is the pile's fastest decay rate (the most negative eigenvalue of dv/dx).
"""

from dataclasses import replace

import numpy as np
import pytest
from typer.testing import CliRunner

from hopper.accuracy.studies import (
    RK_STABILITY_BOUNDARY,
    Method,
    bisect_dt,
    float32_clog_speed,
    lone_particle,
    relaxation_rate,
    scene_config,
    settled_pile,
    stability_probe,
    true_speed,
)
from hopper.config import INTEGRATORS, ConfigError, preset, validate

N, G, X, STEPS = 40, 0.05, 6.0, 1000
EXPLICIT = ["euler", "heun", "rk4"]


@pytest.fixture(scope="module")
def pile():
    pos, rad = settled_pile(N, G, X)
    lam = relaxation_rate(pos, rad, G, X)
    limit = max(2 * true_speed(pos, rad, G, X).max() / G, 1e-6)
    return pos, rad, lam, limit


def probe(pile, integrator, dt, solver="exact"):
    pos, rad, _, limit = pile
    return stability_probe(Method(integrator, dt, solver), pos, rad, G, X, STEPS, limit)


def test_the_pile_is_at_rest_and_its_fastest_rate_is_of_order_one(pile):
    pos, rad, lam, limit = pile
    assert true_speed(pos, rad, G, X).max() / G < 1e-8
    # an isolated contact relaxes at F0 / (c R^2 + b n) ~ 1/3 .. 1
    assert 0.3 < lam < 1.5


@pytest.mark.parametrize("integrator", [pytest.param(i, marks=pytest.mark.slow) if i == "rk4" else i for i in EXPLICIT])
def test_largest_stable_dt_is_the_linear_stability_limit(pile, integrator):
    linear = RK_STABILITY_BOUNDARY[integrator] / pile[2]
    stable, unstable = bisect_dt(lambda dt: not probe(pile, integrator, dt)["stable"], 0.5 * linear, 1.5 * linear, rel=0.02)
    assert stable is not None and unstable is not None
    assert 0.97 < stable / linear and unstable / linear < 1.05, (stable, unstable, linear)


@pytest.mark.parametrize("integrator, factor", [("euler", 0.99), ("heun", 0.99), ("rk4", 0.9)])
def test_lagged_solver_is_stable_only_to_a_smaller_dt(pile, integrator, factor):
    """Measured on this pile: the lagged limit is 0.97 (Euler, Heun) and 0.79 (RK4)
    of the exact solver's; on the 100-disk pile 0.85, 0.84, 0.66 (docs/numerics.md)."""
    linear = RK_STABILITY_BOUNDARY[integrator] / pile[2]
    assert probe(pile, integrator, factor * linear, "exact")["stable"]
    assert not probe(pile, integrator, factor * linear, "lagged")["stable"]
    assert probe(pile, integrator, 0.6 * linear, "lagged")["stable"]


@pytest.mark.parametrize("solver", ["exact", "lagged"])
@pytest.mark.parametrize("integrator", EXPLICIT)
def test_far_past_the_limit_the_engine_stops_with_a_clear_message(pile, integrator, solver):
    dt = 3 * RK_STABILITY_BOUNDARY[integrator] / pile[2]
    r = probe(pile, integrator, dt, solver)
    assert r["flagged"], r
    msg = r["message"]
    assert "blew up" in msg and integrator in msg and f"solver {solver}" in msg and f"dt = {dt:g}" in msg
    assert "try a smaller --dt" in msg and "implicit" in msg


@pytest.mark.skipif("implicit" not in INTEGRATORS, reason="no implicit integrator")
def test_implicit_is_stable_far_past_the_explicit_limits(pile):
    dt = 100 * RK_STABILITY_BOUNDARY["rk4"] / pile[2]
    r = probe(pile, "implicit", dt)
    assert r["stable"] and not r["flagged"], r


def test_a_lone_small_disk_on_a_wall_is_the_stiffest_state():
    """Rate F0 / (c R^3): 2.9 for the smallest disk (R = 0.7 <R>), so Euler and Heun
    are limited to dt < 0.69 and RK4 to dt < 0.96 there (the paper's dt = 1 at
    g = 1e-4 is past the RK4 limit for such a disk)."""
    pos, rad = lone_particle(g=G)
    rate = 1.0 / rad[0] ** 3
    limit = 2 * true_speed(pos, rad, G, 12.0).max() / G
    for integ in EXPLICIT:
        linear = RK_STABILITY_BOUNDARY[integ] / rate
        below = stability_probe(Method(integ, 0.95 * linear), pos, rad, G, 12.0, STEPS, limit)
        above = stability_probe(Method(integ, 1.1 * linear), pos, rad, G, 12.0, STEPS, limit)
        assert below["stable"] and not above["stable"], (integ, below, above)


@pytest.mark.parametrize("solver", ["exact", "lagged"])
def test_just_past_the_limit_euler_chatter_is_stopped_and_named(pile, solver):
    """5 % past Euler's limit the fastest mode grows from rounding noise and then
    saturates into a bounded two-cycle (contacts open and close): no blow-up, no
    rest, a timeout if nothing named it.  The chatter test stops it."""
    dt = 1.05 * RK_STABILITY_BOUNDARY["euler"] / pile[2]
    r = probe(pile, "euler", dt, solver)  # the lagged limit is lower still (0.97 of it on this pile)
    assert not r["stable"]
    assert r["flagged"], r
    assert "chatter" in r["message"]


@pytest.mark.parametrize("integrator", EXPLICIT)
def test_just_inside_the_limit_nothing_is_flagged(pile, integrator):
    """Euler at 0.97 of its limit alternates (R = 1 - lambda dt < 0) but decays: no chatter."""
    r = probe(pile, integrator, 0.97 * RK_STABILITY_BOUNDARY[integrator] / pile[2])
    assert r["stable"] and not r["flagged"], r


@pytest.mark.parametrize("integrator, dt", [("rk4", 2.2), ("heun", 1.5)])
def test_a_spurious_rest_past_the_limit_is_not_reported_as_a_clog(integrator, dt):
    """A disk (R = 0.7) on both exit corners (w/d = 0.6), opened at once.  Past the
    stability limit of its vertical mode the method settles on a fixed point of its
    step map, sum_s b_s k_s = 0, hovering out of contact while the model's own
    velocity there is free fall at g."""
    from hopper.engine import Simulation, TrialSpec

    R = 0.7
    cfg = Method(integrator, dt).configure(scene_config(1, 8.0, settle_speed=1e300))
    y0 = np.sqrt(R**2 - 0.6**2) + 0.001
    sim = Simulation(cfg, [TrialSpec(0.6, 0.02, 0)], "cpu", initial=(np.array([[[0.0, y0]]]), np.array([[R]])))
    sim.state.trial_floor.assign(np.zeros(1, np.int32))  # open at once: the floor would sit inside the disk
    sim.state.trial_status.assign(np.ones(1, np.int32))
    (res,) = sim.run(max_steps=2000)
    check = Simulation(Method("rk4", 0.1, "exact", 1e-12).configure(cfg), [TrialSpec(0.6, 0.02, 0)], "cpu",
                       initial=(sim.state.x.numpy().astype(float)[None], np.array([[R]])))  # fmt: skip
    check.state.trial_floor.assign(np.zeros(1, np.int32))
    speed = np.linalg.norm(check.stage_velocity(), axis=1).max() / 0.02
    assert speed > 0.5  # not at rest: the model says it falls
    assert res.outcome != "clogged"


# -- end to end: hopper sim with a dt far past the limit ---------------------------------
@pytest.mark.parametrize("integrator", list(INTEGRATORS))
def test_sim_with_a_huge_dt_exits_1_and_archives_nothing_false(tmp_path, integrator):
    """Explicit methods at dt = 12 blow up; the implicit one at dt = 50, g = 0.05 is
    refused before it runs (a free particle would fall 2.5 <R> a step, past the
    engine's blow-up test: hopper/limits.py)."""
    from hopper.archive import open_archive
    from hopper.cli.app import app

    out = tmp_path / "c.h5"
    g, dt = ("0.05", "50") if integrator == "implicit" else ("0.02", "12")
    args = ["sim", "--particles", "30", "--g", g, "--half-width", "8", "--w-over-d", "0.8", "--workers", "1",
            "--trials", "2", "--integrator", integrator, "--dt", dt, "--out", str(out)]  # fmt: skip
    r = CliRunner().invoke(app, args)
    text = " ".join(r.output.split())  # the console wraps long lines
    if integrator == "implicit":
        assert r.exit_code == 2 and "every trial would stop at its first step" in text, r.output
        assert not out.exists()
        return
    assert r.exit_code == 1, r.output
    assert text.count("was not archived") == 2
    assert "blew up" in text and f"integrator {integrator}" in text and f"dt = {dt}" in text and "try a smaller --dt" in text
    if out.exists():
        trials = open_archive(out).trials
        outcomes = set(np.asarray(trials["outcome"]).astype(str)) if len(trials.get("seed", [])) else set()
        assert "unstable" not in outcomes
        for key, values in trials.items():
            if np.asarray(values).dtype.kind == "f":
                assert np.isfinite(np.asarray(values)[~np.isnan(np.asarray(values))]).all(), key


# -- float32 --------------------------------------------------------------------------------
def float32(cfg, **protocol):
    return replace(cfg, numerics=replace(cfg.numerics, precision="float32"), protocol=replace(cfg.protocol, **protocol))


def test_float32_is_refused_with_the_paper_clog_criterion():
    with pytest.raises(ConfigError, match="float32 cannot reach the clog criterion") as err:
        validate(float32(preset("paper")))
    assert "float64" in str(err.value) and "\n" not in str(err.value)
    # at any g and dt the paper's 1e-10 is out of reach
    for g in (1e-4, 1e-2, 3e-2):
        for dt in (0.1, 1.0, 100.0):
            cfg = float32(preset("paper")).with_condition(g=g)
            with pytest.raises(ConfigError):
                validate(replace(cfg, numerics=replace(cfg.numerics, dt=dt)))


def test_float32_is_accepted_with_a_clog_criterion_above_its_floor():
    cfg = float32(preset("paper"), clog_speed=float32_clog_speed(0.1, 1e-2))
    assert validate(cfg) is cfg
    with pytest.raises(ConfigError):
        validate(float32(preset("paper"), clog_speed=0.9 * float32_clog_speed(0.1, 1e-2)))
    assert validate(preset("paper")) is not None  # float64 unaffected


def test_sim_refuses_float32_in_one_line(tmp_path):
    from hopper.cli.app import app

    out = tmp_path / "c.h5"
    r = CliRunner().invoke(app, ["sim", "--particles", "20", "--precision", "float32", "--out", str(out)])
    assert r.exit_code == 2
    assert "float32 cannot reach the clog criterion" in r.output and "float64" in r.output
    assert not out.exists()


def test_float32_cannot_hold_a_pile_at_rest(pile):
    """The float64 equilibrium, rounded to float32 and integrated: rounding of the
    forces leaves speeds ~1e-6 g, 1e4 times above the paper's clog criterion, while
    float64 stays at its 1e-10 g.  (Started from a fill, float32 stalls higher still:
    docs/numerics.md.)"""
    from hopper.accuracy.studies import _loose_clog, _simulation, pile_config

    pos, rad, _, _ = pile
    speeds = {}
    for precision, tol in (("float64", 1e-10), ("float32", 1e-6)):
        cfg = pile_config(Method("rk4", 0.1, "exact", tol, precision), N, X)
        sim = _simulation(_loose_clog(cfg), pos, rad, 1.6, G)
        sim.run(max_steps=300)
        speeds[precision] = np.linalg.norm(sim.state.v_step.numpy().astype(float), axis=1).max() / G
    assert speeds["float64"] < 1e-9
    assert speeds["float32"] > 1e-8
