"""`hopper bench suite` (hopper/bench.py DeviceSuite) run on the CPU with tiny sizes:
every section runs or says why not, its report is whole after every section, and
its checks hold on the CPU.  The sections that compare the CPU with CUDA, and the
bandwidth probe, need a GPU (tests/test_cuda.py covers the device itself)."""

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from hopper.bench import NEEDS_CUDA, SUITE_SECTIONS, DeviceSuite, SuiteSizes
from hopper.cli.app import app

TINY = SuiteSizes.tiny()


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    out = tmp_path_factory.mktemp("suite") / "suite.json"
    result = CliRunner().invoke(app, ["bench", "suite", "--device", "cpu", "--size", "tiny", "--out", str(out)])
    assert result.exit_code == 0, result.output
    return out, json.loads(out.read_text())


def test_every_section_runs_or_is_skipped_for_want_of_cuda(report):
    out, doc = report
    sections = doc["sections"]
    assert doc["device"] == "CPU" and doc["warp"] and doc["commit"]
    for name in SUITE_SECTIONS:
        if name in NEEDS_CUDA:
            assert "cuda" in sections[name]["skipped"].lower()
        else:
            assert sections[name]["ok"] is True, sections[name].get("error")
            assert sections[name]["seconds"] > 0
    assert (out.parent / "bench_speed.json").exists() and (out.parent / "bench_speed.png").exists()
    assert not list(out.parent.glob("*.tmp"))


def test_a_trial_repeats_itself_and_does_not_depend_on_its_batch(report):
    det = report[1]["sections"]["cuda_determinism_and_batch_invariance"]["result"]
    for solver in ("exact", "lagged"):
        r = det[solver]
        assert r["run_to_run_identical"] and r["batch_identical"] and r["cpu_same_outcome"]
        assert len(set(r["steps"])) == 1 and r["steps"][0] == TINY.determinism_max_steps


def test_speed_rows_cover_the_grid_and_count_particle_steps(report):
    sections = report[1]["sections"]
    rows = sections["bench_speed"]["result"]
    # N and trials vary one at a time around the first value of the other list
    expected = {("lagged", 40, 1), ("lagged", 40, 2), ("lagged", 80, 1), ("exact", 40, 1), ("exact", 40, 2), ("exact", 80, 1)}
    assert {(r["solver"], r["n_particles"], r["trials_per_launch"]) for r in rows} == expected
    for r in rows + sections["bench_core"]["result"] + sections["bench_implicit_and_float32"]["result"]:
        assert r["particle_steps_per_s"] == pytest.approx(r["trials_per_launch"] * r["n_particles"] * r["steps"] / r["wall_s"])
    assert sections["bench_speed_rows"] == rows
    assert {(r["integrator"], r["precision"]) for r in sections["bench_implicit_and_float32"]["result"]} == {
        ("implicit", "float64"), ("rk4", "float32")}  # fmt: skip
    exact = [r for r in rows if r["solver"] == "exact"]
    assert all(r["cg_iters_per_stage"] > 0 for r in exact)


def test_profiles_run_at_every_skin_and_chunk_reach(report):
    sections = report[1]["sections"]
    chunks = sections["chunk_profile"]["result"]
    assert set(chunks) == {"skin 0.5 reach 0.2", "skin 0.5 reach 0.4", "skin 1.0 reach 0.2", "skin 1.0 reach 0.4"}
    for c in chunks.values():
        assert c[f"chunks_in_{TINY.chunk_profile_steps}_steps"] >= 1 and c["mean_list_length"] > 0
    # a larger skin holds longer lists
    assert chunks["skin 1.0 reach 0.2"]["mean_list_length"] > chunks["skin 0.5 reach 0.2"]["mean_list_length"]
    loops = sections["loop_profile"]["result"]
    assert set(loops) == {"reach 0.2", "reach 0.3", "reach 0.4"}
    assert all(p["steps"] == TINY.loop_profile_steps for p in loops.values())


def test_cpu_against_cuda_sections_compute_their_differences(tmp_path):
    """Run on the CPU against itself, the comparison sections' code runs and finds
    the two runs identical (the CPU is deterministic); on a GPU the same code
    compares the CPU with CUDA."""
    suite = DeviceSuite("cpu", tmp_path / "s.json", TINY)
    forces = suite.cpu_vs_cuda_forces_and_velocity()
    for solver in ("exact", "lagged"):
        f = forces[solver]
        assert f["max_abs_force_diff"] == f["max_abs_diag_diff"] == f["max_abs_velocity_diff"] == 0.0
        assert np.isfinite(f["max_abs_velocity"]) and f["max_abs_velocity"] > 0
    traj = suite.cpu_vs_cuda_short_trajectory()
    assert traj["lagged"] == {"steps": TINY.trajectory_steps, "max_abs_position_diff": 0.0}


def test_a_failing_section_is_recorded_and_the_rest_still_run(tmp_path, monkeypatch):
    def broken(self):
        raise RuntimeError("kernel exploded")

    monkeypatch.setattr(DeviceSuite, "bench_core", broken)
    out = tmp_path / "suite.json"
    r = CliRunner().invoke(app, ["bench", "suite", "-d", "cpu", "--size", "tiny", "--only", "bench_core,loop_profile",
                                 "--out", str(out)])  # fmt: skip
    assert r.exit_code == 1 and "bench_core" in r.output
    doc = json.loads(out.read_text())
    assert set(doc["sections"]) == {"bench_core", "loop_profile"}
    assert doc["sections"]["bench_core"]["ok"] is False and "kernel exploded" in doc["sections"]["bench_core"]["error"]
    assert doc["sections"]["loop_profile"]["ok"] is True


@pytest.mark.parametrize(
    "args, message",
    [
        (["--only", "bench_speed,warp_drive"], "unknown suite section"),
        (["--size", "huge"], "unknown --size"),
        (["--device", "tpu"], "device"),
    ],
)
def test_bad_input_is_one_line_and_writes_nothing(tmp_path, args, message):
    out = tmp_path / "suite.json"
    r = CliRunner().invoke(app, ["bench", "suite", "-d", "cpu", "--size", "tiny", *args, "--out", str(out)])
    assert r.exit_code == 2 and message in r.output
    assert "Traceback" not in r.output
    assert not out.exists()


def test_real_trials_count_rebuilds_and_do_not_depend_on_the_chunk_reach():
    """`hopper bench trials`' counts: a larger reach takes fewer list rebuilds for the
    same trajectories (outcomes and steps identical), and every launched step is a
    step of the batch or a redone one."""
    from hopper.bench import real_trials

    near = real_trials(16, [1.4, 2.4], g=0.05, max_steps=600, chunk_reach=0.1)
    far = real_trials(16, [1.4, 2.4], g=0.05, max_steps=600, chunk_reach=0.6)
    assert (near["outcomes"], near["steps"]) == (far["outcomes"], far["steps"])
    assert far["rebuilds"] < near["rebuilds"]
    for row in (near, far):
        assert row["launched_steps"] >= max(row["steps"]) == 600
        if row["rollbacks"] == 0:
            assert row["launched_steps"] == 600
        assert row["rebuilds"] >= row["rollbacks"] + 1
    assert near["reach"] == 0.1


def test_cli_trials_writes_its_row_and_refuses_bad_input(tmp_path):
    runner = CliRunner()
    r = runner.invoke(app, ["bench", "trials", "-n", "12", "-w", "2.4", "--repeat", "2", "-g", "0.05", "--max-steps", "200",
                            "--out", str(tmp_path)])  # fmt: skip
    assert r.exit_code == 0, r.output
    row = json.loads((tmp_path / "bench_trials.json").read_text())
    assert row["trials"] == 2 and row["steps"] == [200, 200] and row["n_particles"] == 12
    r = runner.invoke(app, ["bench", "trials", "-w", "wide", "--out", str(tmp_path / "x")])
    assert r.exit_code == 2 and "--w-over-d" in r.output and not (tmp_path / "x").exists()
