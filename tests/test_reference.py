"""The `weeks2017` preset against the 2017 code itself (docs/reference.md).

archive/reference/trajectory_*.npz hold what the 2017 code computed (run under GDL
by scripts/reference/hopper_ref_traj.pro) from a given state: a 30-particle pile
in a hopper of w/d = 1.5 with side walls at +-6 <R>, g = 0.05, dt = 0.1, touching
the slanted walls, the exit corners, the side walls and, once flowing, the exit
channel.  hopper's preset, started from the same state, must follow it to 1e-9
(relative to the pile's size) at every stored step.  Where GDL and the code are
at hand, the stored data are recomputed too.
"""

import json
import math
import os
import shutil
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from hopper.config import WEEKS2017_WALL_ANGLE, preset
from hopper.engine import Simulation, TrialSpec
from hopper.initial import InitialState

REFERENCE = Path(__file__).resolve().parent.parent / "archive" / "reference"
SCRIPTS = Path(__file__).resolve().parent.parent / "scripts" / "reference"
FILES = sorted(REFERENCE.glob("trajectory_*.npz"))


def load(path: Path) -> dict:
    with np.load(path) as z:
        data = {k: z[k] for k in z.files}
    data["scene"] = json.loads(str(data["scene"]))
    return data


def hopper_positions(data: dict, steps, **overrides) -> dict[int, np.ndarray]:
    """hopper's weeks2017 preset from the file's start state: positions (N, 2) at `steps`, NaN once removed."""
    sc = data["scene"]
    cfg = preset("weeks2017")
    n = len(data["radius"])
    cfg = replace(
        cfg,
        scene=replace(cfg.scene, n_particles=n, w_over_d=sc["w_over_d"], half_width=sc["narrow"]),
        numerics=replace(cfg.numerics, dt=sc["dt"]),
        protocol=replace(cfg.protocol, check_every=sc["overflowmax"]),
    )
    for section, fields in overrides.items():
        cfg = replace(cfg, **{section: replace(getattr(cfg, section), **fields)})
    initial = (data["position0"][None], data["radius"][None], data["velocity0"][None])
    sim = Simulation(cfg, [TrialSpec(sc["w_over_d"], sc["g"], 0)], "cpu", initial=initial, opened=not bool(data["settling"]))
    out, done = {}, 0
    for k in steps:
        sim.run(max_steps=int(k) - done)
        done = int(k)
        x = sim.state.x.numpy().astype(np.float64)
        x[sim.state.alive.numpy() == 0] = np.nan
        out[int(k)] = x
    return out


def relative_difference(a: np.ndarray, b: np.ndarray) -> float:
    both = ~np.isnan(a[:, 0]) & ~np.isnan(b[:, 0])
    return float(np.abs(a[both] - b[both]).max() / np.abs(b[both]).max())


@pytest.mark.parametrize("path", FILES, ids=[p.stem for p in FILES])
def test_weeks2017_follows_the_2017_code_from_the_same_state(path):
    data = load(path)
    got = hopper_positions(data, data["steps"])
    for k, ref in zip(data["steps"], data["position"]):
        x = got[int(k)]
        np.testing.assert_array_equal(np.isnan(x[:, 0]), np.isnan(ref[:, 0]), err_msg=f"removals differ at step {k}")
        assert relative_difference(x, ref) <= 1e-9, f"step {k}: {relative_difference(x, ref):.2e}"


def test_the_flowing_file_exercises_removal_and_the_exit_channel():
    """The comparison must reach the parts of the model that differ from the paper's:
    particles in the exit channel below the corners, and removals below y = -10."""
    data = load(REFERENCE / "trajectory_N30_flowing.npz")
    final = data["position"][-1]
    assert np.isnan(final[:, 0]).sum() >= 3  # removed
    channel = [(p[:, 1] < 0) & (np.abs(p[:, 0]) < data["scene"]["w_over_d"]) for p in data["position"]]
    assert max(c.sum() for c in channel) >= 2


@pytest.mark.parametrize(
    "overrides",
    [
        {"numerics": {"lagged_start": "last_stage"}},
        {"physics": {"pair_list": "continuous"}},
        {"scene": {"wall_angle_deg": 34.0}},
    ],
    ids=["lagged-start", "pair-list", "wall-angle"],
)
def test_each_2017_detail_is_needed_to_follow_the_code(overrides):
    """Undo one detail of the preset: within 1,000 steps the trajectory leaves the
    code's by far more than rounding (the preset follows it to ~1e-15): 1e-4 to
    1e-2 for the lagged start and the pair list, ~3e-10 for the wall angle."""
    data = load(REFERENCE / "trajectory_N30_flowing.npz")
    steps = [k for k in data["steps"] if k <= 1000]
    got = hopper_positions(data, steps, **overrides)
    worst = max(relative_difference(got[int(k)], ref) for k, ref in zip(data["steps"], data["position"]) if k <= 1000)
    assert worst > 1e-11


def test_the_preset_keeps_the_codes_wall_angle():
    assert preset("weeks2017").scene.wall_angle_deg == WEEKS2017_WALL_ANGLE
    assert math.isclose(math.radians(WEEKS2017_WALL_ANGLE), 34.0 / 180.0 * 3.14159265, rel_tol=1e-15)


def test_an_initial_state_round_trips_exactly():
    rng = np.random.default_rng(1)
    state = InitialState(rng.standard_normal((7, 2)), 1.0 + 0.1 * rng.random(7), rng.standard_normal((7, 2)))
    back = InitialState.decode(state.encode())
    for name in ("position", "radius", "velocity"):
        np.testing.assert_array_equal(getattr(back, name), getattr(state, name))


REF_CODE = os.environ.get("HOPPER_REF2017")
needs_gdl = pytest.mark.skipif(
    not (shutil.which("gdl") and REF_CODE and (Path(REF_CODE) / "hopperbub16.pro").is_file()),
    reason="needs GDL and the 2017 code (HOPPER_REF2017); docs/reference.md",
)


@needs_gdl
@pytest.mark.slow
@pytest.mark.parametrize("path", FILES, ids=[p.stem for p in FILES])
def test_the_stored_reference_is_what_the_2017_code_computes(path):
    sys.path.insert(0, str(SCRIPTS))
    import reference

    data = load(path)
    sc = data["scene"]
    traj = reference.run_trajectory(
        data["position0"], data["radius"], velocities=data["velocity0"], settling=bool(data["settling"]),
        nsteps=int(data["steps"][-1]), **sc,
    )  # fmt: skip
    np.testing.assert_array_equal(traj.position[data["steps"]], data["position"])


@needs_gdl
@pytest.mark.slow
def test_the_driver_matches_hopperbub16_itself():
    """hopper_ref_traj.pro keeps hopperbub16's loop: from the same state (its
    startbub, frames every step) the two agree bit for bit."""
    sys.path.insert(0, str(SCRIPTS))
    import reference

    data = load(REFERENCE / "trajectory_N30_flowing.npz")
    sc = dict(data["scene"], overflowmax=data["scene"]["g"] * data["scene"]["dt"])
    _, frames = reference.run_from_state(data["position0"], data["radius"], velocities=data["velocity0"], maxframes=200, **sc)
    traj = reference.run_trajectory(
        data["position0"], data["radius"], velocities=data["velocity0"], settling=False, nsteps=200, **sc
    )
    for k in (1, 50, 200):
        f = frames[frames[:, 6] == k]
        np.testing.assert_array_equal(f[:, 0:2], traj.position[k][f[:, 7].astype(int)])


def test_missing_gdl_or_code_is_one_clear_line(tmp_path, monkeypatch, capsys):
    sys.path.insert(0, str(SCRIPTS))
    import reference

    monkeypatch.setenv("GDL", str(tmp_path / "no-gdl"))
    monkeypatch.setattr(shutil, "which", lambda name: None)
    assert reference.main(["--code", str(tmp_path), "stats", "--w-over-d", "1.5", "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: GNU Data Language (gdl) not found") and "\n" not in err
    monkeypatch.delenv("GDL")
    monkeypatch.setattr(shutil, "which", lambda name: "/bin/true")
    assert reference.main(["--code", str(tmp_path), "stats", "--w-over-d", "1.5", "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip()
    assert "does not hold hopperbub16.pro" in err and "\n" not in err


def test_the_2017_fill_places_rows_as_the_code_does():
    """hopperbub16's start: rows 1.8 apart from y = 1 (each particle jittered by
    U(-1, 1) in y), particles 2 + U(-1, 1) apart along a row, a row ending once x
    passes the right wall's x at the row's height less 1 (or the side wall), the
    next starting 1 + U(-1, 1) inside the left wall."""
    import math

    from hopper.scene import HopperGeometry, draw_radii, place_weeks2017_rows

    cfg = preset("weeks2017")
    scene = replace(cfg.scene, n_particles=300, half_width=None, w_over_d=1.5)
    geometry = HopperGeometry.from_scene(scene)
    rng = np.random.default_rng(3)
    radii = draw_radii(300, 0.1, 3.0, rng)
    pos = place_weeks2017_rows(radii, geometry, rng)
    steps = np.diff(pos[:, 0])
    starts = np.flatnonzero(steps < 0) + 1  # a row starts back at the left wall
    rows = np.zeros(len(pos), int)
    rows[starts] = 1
    rows = np.cumsum(rows)
    assert len(starts) >= 5
    assert np.all(np.abs(pos[:, 1] - (1.0 + 1.8 * rows)) <= 1.0)  # y jitter within +-1 of the row's height
    inside = np.ones(len(steps), bool)
    inside[starts - 1] = False
    assert np.all((steps[inside] >= 1.0) & (steps[inside] <= 3.0))  # 2 + U(-1, 1) along a row
    cot = math.cos(geometry.angle_rad) / math.sin(geometry.angle_rad)
    y0 = 1.0 + 1.8 * rows[starts]
    left = -geometry.exit_half_width - y0 * cot + 1.0  # the start before its jitter
    assert np.all(np.abs(pos[starts, 0] - left) <= 1.0)
    right = geometry.exit_half_width + (y0 - 1.8) * cot - 1.0  # the row before ends past this
    assert np.all(pos[starts - 1, 0] <= right + 1e-12)
    assert np.all(pos[starts - 1, 0] + 2.0 + 1.0 > right)  # ... and its next site would have passed it


def test_a_trial_settles_from_the_2017_fill_and_drains():
    """The 2017 fill overlaps the floor: its lowest particles are flung up by the
    inverse-law floor (up to 99 F0) in the first steps.  hopper follows that (no
    step-length test while settling from this fill) and the trial settles, opens
    and drains."""
    cfg = preset("weeks2017")
    cfg = replace(cfg, scene=replace(cfg.scene, n_particles=40, half_width=6.0, fill="weeks2017"))
    r = Simulation(cfg, [TrialSpec(3.0, 0.05, 1)], "cpu").run()[0]
    assert r.outcome == "drained" and r.t_settle > 0 and r.message == ""


RATES = REFERENCE / "weeks2017_idl.json"


@pytest.mark.slow
@pytest.mark.parametrize("w_over_d", [1.5, 3.0])
def test_weeks2017_drains_at_the_2017_codes_rate(w_over_d):
    """The discharge rate (90 % -> 30 % of the pile) of hopper's preset on the
    reference's scene (N = 100, g = 0.05, side walls at +-6), eight trials, against
    the 2017 code's stored rate (archive/reference/weeks2017_idl.json, run unchanged
    under GDL): within 2 % plus three combined standard errors."""
    from hopper.analysis.discharge import pooled_rate, window_from_exit_times

    reference = json.loads(RATES.read_text())
    ref = next(c for c in reference["conditions"] if c["w_over_d"] == w_over_d)
    cfg = preset("weeks2017")
    cfg = replace(cfg, scene=replace(cfg.scene, n_particles=ref["n_particles"], half_width=ref["narrow"]))
    specs = [TrialSpec(w_over_d, ref["g"], 9000 + k) for k in range(8)]
    results = Simulation(cfg, specs, "cpu").run()
    mine = pooled_rate([window_from_exit_times(r.exit_times, r.n_particles) for r in results])
    tolerance = 0.02 * ref["rate"] + 3.0 * math.hypot(mine.se, ref["rate_se"])
    assert abs(mine.rate - ref["rate"]) <= tolerance, (mine, ref["rate"], ref["rate_se"])
