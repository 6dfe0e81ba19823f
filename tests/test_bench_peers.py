"""`hopper bench peers` (hopper/bench_peers.py): the peers' forces and trajectories
against hopper and a brute-force sum on a tiny pile (skipped without the `peers`
extras, which CI does not install), the drag-only model (b = 0) in hopper's two
solvers, and the command without peers."""

import importlib.util
import json
import sys
from dataclasses import replace

import numpy as np
import pytest
from typer.testing import CliRunner

from hopper.bench_peers import ENGINES, HopperEngine, missing_peers, peer_pile, pile_config, reference_forces
from hopper.cli.app import app
from hopper.config import ConfigError, preset, validate

PEER_MODULES = {"jax-md": "jax_md", "lammps": "lammps"}


def installed(peer):
    return importlib.util.find_spec(PEER_MODULES[peer]) is not None


@pytest.fixture(scope="module")
def pile():
    """50 disks of the dense pile, shaken by up to 0.2 <R> so that no two pairs share a
    distance (the lattice would hide an index mix-up)."""
    p = peer_pile(50)
    rng = np.random.default_rng(7)
    return replace(p, positions=p.positions + rng.uniform(-0.2, 0.2, p.positions.shape))


def test_pile_has_contacts_and_no_wall_in_reach(pile):
    """The test pile is dense (a force check on a pile without contacts proves nothing)
    and hopper's force on it is contacts + gravity only: the walls are out of reach."""
    x, r = pile.positions, pile.radii
    dist = np.linalg.norm(x[:, None] - x[None], axis=-1) + np.eye(pile.n) * 1e9
    overlapping = (dist < r[:, None] + r[None]).sum() // 2
    assert overlapping >= pile.n  # about two overlapping neighbours per disk or more
    force = HopperEngine(pile, "euler", 0.05).forces(x)
    np.testing.assert_allclose(force, reference_forces(pile), rtol=0, atol=1e-13)
    assert np.abs(force).max() > 0.05


@pytest.mark.parametrize("peer", ["jax-md", "lammps"])
def test_peer_forces_agree_with_hopper_and_brute_force(pile, peer):
    if not installed(peer):
        pytest.skip(f"{peer} not installed (pip install -e '.[peers]')")
    ref = reference_forces(pile)
    hopper = HopperEngine(pile, "euler", 0.05).forces(pile.positions)
    for method in ENGINES[peer].methods:
        force = ENGINES[peer](pile, method, 0.05).forces(pile.positions)
        np.testing.assert_allclose(force, ref, rtol=0, atol=1e-10)
        np.testing.assert_allclose(force, hopper, rtol=0, atol=1e-10)


@pytest.mark.parametrize("peer", ["jax-md", "lammps"])
def test_peer_euler_steps_are_hoppers(pile, peer):
    """Forward Euler in every engine is the same algorithm on the same forces: after
    40 steps (lists rebuilt on the way) the positions agree to rounding."""
    if not installed(peer):
        pytest.skip(f"{peer} not installed (pip install -e '.[peers]')")
    ours = HopperEngine(pile, "euler", 0.1)
    ours.advance(40)
    for method in ENGINES[peer].methods:
        engine = ENGINES[peer](pile, method, 0.1)
        engine.advance(40)
        moved = np.abs(ours.positions() - pile.positions).max()
        assert moved > 0.1
        np.testing.assert_allclose(engine.positions(), ours.positions(), rtol=0, atol=1e-10 * (1 + moved))


def test_b_zero_is_valid_and_negative_b_is_not():
    base = preset("paper")
    validate(replace(base, physics=replace(base.physics, b=0.0)))
    with pytest.raises(ConfigError, match="b must be a non-negative number"):
        validate(replace(base, physics=replace(base.physics, b=-0.5)))


def test_exact_solver_at_b_zero_is_the_drag_only_velocity(pile):
    """At b = 0 the velocity system C + bL is diagonal (c R_i^2 > 0, SPD): CG with its
    Jacobi preconditioner solves it at once, and the exact and lagged solvers give
    v = F / (c R^2) and the same RK4 trajectory."""
    from hopper.engine import Simulation, TrialSpec

    sims = {}
    for solver in ("exact", "lagged"):
        cfg = pile_config(pile, "rk4", 0.05)
        cfg = replace(cfg, numerics=replace(cfg.numerics, solver=solver))
        sims[solver] = Simulation(cfg, [TrialSpec(cfg.scene.w_over_d, pile.g, 0)], "cpu",
                                  initial=(pile.positions[None], pile.radii[None]))  # fmt: skip
    drag = reference_forces(pile) / pile.friction[:, None]
    for sim in sims.values():
        np.testing.assert_allclose(sim.stage_velocity(), drag, rtol=0, atol=1e-13)
    for sim in sims.values():
        sim.run(max_steps=30, collect=False)
    iters = int(sims["exact"].state.trial_cg_iters.numpy()[0])
    assert iters <= 2 * 4 * 30  # at most two iterations per stage (the residual test may ask for a second)
    assert int(sims["exact"].state.trial_cg_fail.numpy()[0]) == 0
    x = {k: s.state.x.numpy() for k, s in sims.items()}
    assert np.abs(x["lagged"] - pile.positions).max() > 0.05
    np.testing.assert_allclose(x["exact"], x["lagged"], rtol=0, atol=1e-11)


def test_without_peers_the_command_times_hopper_alone(tmp_path, monkeypatch):
    """With neither peer importable the command says so in one line and still measures
    hopper: throughput from the timed steps, Euler's error halving with dt, RK4's far
    below it."""
    for module in PEER_MODULES.values():
        monkeypatch.setitem(sys.modules, module, None)  # `import jax_md` now raises ImportError
    assert set(missing_peers()) == {"jax-md", "lammps"}
    out = tmp_path / "peers.json"
    r = CliRunner().invoke(app, ["bench", "peers", "--particles", "30", "--steps", "20", "--repeat", "2", "--time", "2",
                                 "--dts", "0.1,0.05", "--reference-dt", "0.00625", "--json", str(out)])  # fmt: skip
    assert r.exit_code == 0, r.output
    lines = [line for line in r.output.splitlines() if "not installed" in line]
    assert lines == ["peers not installed: jax-md, lammps (pip install -e '.[peers]'); timing hopper alone"]
    report = json.loads(out.read_text())
    assert {(row["engine"], row["window"]) for row in report["throughput"]} == {("hopper", "dense"), ("hopper", "relaxed")}
    for row in report["throughput"]:
        evals = 30 * 20 * row["stages"]
        np.testing.assert_allclose(row["evals_per_particle_per_s"], [evals / w for w in row["wall_s"]])
    errors = {(row["method"], row["dt"]): row["error"] for row in report["accuracy"]["rows"]}
    assert 1.7 < errors[("euler", 0.1)] / errors[("euler", 0.05)] < 2.3
    assert errors[("rk4", 0.05)] < 1e-2 * errors[("euler", 0.05)]
    assert report["accuracy"]["reference"]["error_estimate"] < errors[("rk4", 0.05)] / 2


def test_bad_input_is_one_line(tmp_path):
    r = CliRunner().invoke(app, ["bench", "peers", "--time", "1", "--dts", "0.3"])
    assert r.exit_code == 2
    assert "not a whole number of steps" in r.output
    assert "Traceback" not in r.output
