"""`hopper verify`: replaying archived trials passes on a fresh campaign and fails loudly on a tampered one."""

from __future__ import annotations

import shutil
from pathlib import Path

import h5py
import numpy as np
import pytest
from typer.testing import CliRunner

from hopper.archive import open_archive
from hopper.cli.app import app
from hopper.sweep import build_spec, run_sweep
from hopper.verify import MISMATCH, OK, SKIPPED, compare, verify_archive

COMMITTED = Path(__file__).resolve().parents[1] / "archive"

runner = CliRunner()
WIDE = {"COLUMNS": "400"}


@pytest.fixture(scope="module")
def fresh(tmp_path_factory):
    """A small campaign of clogged and drained trials (a sweep, on the CPU)."""
    path = tmp_path_factory.mktemp("verify") / "fresh.h5"
    spec = build_spec(
        out=str(path),
        trials=2,
        w_over_d=(0.6, 2.0),
        g=(0.1,),
        seed=3,
        settings={"scene.n_particles": (20,), "scene.half_width": (8.0,), "numerics.solver": ("lagged",)},
    )
    assert run_sweep(spec).complete
    c = open_archive(path)
    assert set(c.trials["outcome"]) == {"clogged", "drained"}
    return path


@pytest.fixture
def copy(fresh, tmp_path):
    path = tmp_path / "copy.h5"
    shutil.copyfile(fresh, path)
    return path


def trial_with(path, outcome: str) -> int:
    return int(np.flatnonzero(open_archive(path).trials["outcome"] == outcome)[0])


def test_verify_passes_on_a_fresh_campaign(fresh):
    r = runner.invoke(app, ["verify", str(fresh)], env=WIDE)
    assert r.exit_code == 0, r.output
    assert "verified: all 4 trials" in r.output and r.output.count("identical trial") == 4
    report = verify_archive(fresh, trials=[0, -1])
    assert report.passed and [c.status for c in report.checks] == [OK, OK] and [c.index for c in report.checks] == [0, 3]


def _tamper(path, dataset: str, row: int, change) -> None:
    with h5py.File(path, "r+") as f:  # h5py rewrites the chunk checksums: only a replay can tell
        ds = f[dataset]
        ds[row] = change(ds[row])


@pytest.mark.parametrize(
    "what, outcome, expected",
    [
        ("steps", "clogged", "steps: archived"),
        ("outcome", "drained", "outcome: archived 'timeout', replayed 'drained'"),
        ("n_remaining", "clogged", "n_remaining: archived"),
        ("exit_times", "drained", "exit_times: 1 of 20 rows differ"),
        ("position", "clogged", "final_positions: 1 of"),
        ("t_end", "clogged", "t_end: archived"),
    ],
)
def test_verify_fails_loudly_on_a_tampered_campaign(copy, what, outcome, expected):
    k = trial_with(copy, outcome)
    t = open_archive(copy).trials
    if what == "exit_times":
        _tamper(copy, "observables/exit_times", int(t["exit_times_offset"][k]) + 3, lambda v: np.nextafter(v, np.inf))
    elif what == "position":
        _tamper(copy, "particles/final/position", int(t["final_offset"][k]), lambda v: v + [1e-12, 0.0])
    elif what == "outcome":
        _tamper(copy, "trials/outcome", k, lambda v: b"timeout")
    elif what == "t_end":
        _tamper(copy, "trials/t_end", k, lambda v: np.nextafter(v, np.inf))
    else:
        _tamper(copy, f"trials/{what}", k, lambda v: v + 1)
    other = (k + 1) % 4
    r = runner.invoke(app, ["verify", str(copy), "--trial", str(k), "--trial", str(other)], env=WIDE)
    assert r.exit_code == 1, r.output
    assert f"MISMATCH trial {k} " in r.output and expected in r.output, r.output
    assert "1 of 2 trials" in r.output and "did not replay identically" in r.output.splitlines()[-1]
    assert f"identical trial {other} " in r.output  # the others still pass


def test_a_cuda_trial_on_a_machine_without_cuda_is_not_claimed_verified(copy):
    import warp as wp

    wp.init()
    if wp.is_cuda_available():
        pytest.skip("this machine has CUDA")
    c = open_archive(copy)
    k = 1
    append = int(c.trials["append_index"][k])
    with h5py.File(copy, "r+") as f:
        group = f[f"hopper/appends/{append:06d}"]
        group.attrs["device"] = np.array(b"cuda:0", dtype=h5py.string_dtype("utf-8", 6))
        group.attrs["device_name"] = np.array(b"NVIDIA H100", dtype=h5py.string_dtype("utf-8", 11))
    cuda_trials = [j for j in range(c.n_trials) if int(c.trials["append_index"][j]) == append]
    r = runner.invoke(app, ["verify", str(copy)], env=WIDE)
    assert r.exit_code == 3, r.output
    assert "no CUDA device" in r.output and "not verified" in r.output.splitlines()[-1]
    assert "verified: all" not in r.output
    report = verify_archive(copy)
    assert {c.index for c in report.checks if c.status == SKIPPED} == set(cuda_trials)
    assert not report.passed


def test_verify_errors_are_one_line(fresh, tmp_path):
    for args, message in [
        ([str(fresh), "--trial", "4"], "trial 4 is out of range: "),
        ([str(fresh), "--trial", "-5"], "trial -5 is out of range"),
        ([str(tmp_path / "none.h5")], "no such archive"),
        ([str(fresh), "--workers", "-1"], "--workers must be >= 0"),
    ]:
        r = runner.invoke(app, ["verify", *args], env=WIDE)
        assert r.exit_code == 2, r.output
        lines = [line for line in r.output.strip().splitlines() if line.strip()]
        assert len(lines) == 1 and message in lines[0], r.output
    foreign = tmp_path / "foreign.h5"
    with h5py.File(foreign, "w") as f:
        f["x"] = np.arange(3)
    r = runner.invoke(app, ["verify", str(foreign)], env=WIDE)
    assert r.exit_code == 2 and "not a hopper archive" in r.output


@pytest.mark.slow
def test_verify_in_worker_processes(copy):
    _tamper(copy, "trials/steps", 2, lambda v: v - 1)
    report = verify_archive(copy, workers=2)
    assert [c.status for c in report.checks] == [OK, OK, MISMATCH, OK] and not report.passed


def test_compare_is_bitwise():
    from test_archive import make_result

    rng = np.random.default_rng(0)
    a = make_result(rng, 1)
    b = make_result(np.random.default_rng(0), 1)
    assert compare(a, b) == []
    b.exit_times = b.exit_times.copy()
    finite = np.flatnonzero(np.isfinite(b.exit_times))[0]
    b.exit_times[finite] = np.nextafter(b.exit_times[finite], np.inf)
    b.t_settle = -0.0 if a.t_settle == 0.0 else np.nextafter(a.t_settle, 0)
    diffs = compare(a, b)
    assert any(d.startswith("exit_times: 1 of") for d in diffs) and any(d.startswith("t_settle") for d in diffs)


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(p.name for p in COMMITTED.glob("cpu_N[12]00_*.h5")))
def test_committed_cpu_archives_replay_bit_for_bit(name):
    """The first and last trials of each committed 100- and 200-particle CPU
    archive replay bit for bit with today's engine (the 800-particle ones take
    minutes a trial; `hopper verify` replays them on demand)."""
    report = verify_archive(COMMITTED / name, trials=[0, -1])
    assert [c.status for c in report.checks] == [OK, OK], [c.differences for c in report.checks]
