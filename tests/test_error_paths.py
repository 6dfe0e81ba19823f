"""Bad paths and absurd values: one line, a non-zero exit, nothing simulated, no file.

Each test drives the CLI in-process (Typer's CliRunner) and makes the work itself
fail loudly if it is ever reached (the runner's executor, which every sim and sweep
goes through, and the engine), so a check that came after the simulation would fail
the test instead of only wasting time.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from hopper.archive import ArchiveError, append_trials, open_archive
from hopper.cli.app import app

runner = CliRunner()
TINY = ["--particles", "20", "--half-width", "8", "--solver", "lagged", "--g", "0.05", "--workers", "1"]


def one_line(result, message: str, code: int = 2) -> str:
    assert result.exit_code == code, result.output
    assert "Traceback" not in result.output, result.output
    assert result.exception is None or isinstance(result.exception, SystemExit), repr(result.exception)
    lines = [line for line in result.output.strip().splitlines() if line.strip()]
    assert len(lines) == 1 and message in lines[0], result.output
    return lines[0]


@pytest.fixture
def no_simulation(monkeypatch):
    """Any trial that starts fails the test."""
    import hopper.engine as engine
    import hopper.sweep.executors as executors

    def refuse(*args, **kwargs):
        raise AssertionError("a simulation started before the bad input was refused")

    monkeypatch.setattr(executors, "execute", refuse)
    monkeypatch.setattr(engine, "Simulation", refuse)


@pytest.fixture
def a_file(tmp_path) -> Path:
    path = tmp_path / "FILE"
    path.write_text("not a folder")
    return path


# -- 2, 3: output paths are checked before anything runs ---------------------------------


@pytest.mark.parametrize("where", ["file-as-folder", "proc", "missing", "folder"])
def test_sim_refuses_an_unwritable_out_before_simulating(tmp_path, a_file, no_simulation, where):
    out, message = {
        "file-as-folder": (a_file / "x.h5", "is not a folder"),
        "proc": (Path("/proc/x.h5"), "cannot create files in /proc"),
        "missing": (tmp_path / "nowhere" / "x.h5", "the folder of --out does not exist"),
        "folder": (tmp_path / "dir.h5", "is a folder"),
    }[where]
    if where == "folder":
        out.mkdir()
    before = sorted(tmp_path.iterdir())
    one_line(runner.invoke(app, ["sim", *TINY, "--out", str(out)]), message)
    assert sorted(tmp_path.iterdir()) == before


@pytest.mark.parametrize(
    "args, message",
    [
        (["--out", "/proc/x.h5"], "cannot create files in /proc"),
        (["--out", "s.h5", "--shard-dir", "/proc"], "--shard-dir /proc: cannot create files in /proc"),
        (["--out", "FILE/x.h5"], "is not a folder"),
        (["--out", "dir.h5"], "--out dir.h5 is a folder; give a file name"),
        (["--out", "s.h5", "--shard-dir", "FILE"], "is not a folder"),
    ],
)
@pytest.mark.parametrize("dry_run", [False, True])
def test_sweep_refuses_unwritable_outputs_before_running_even_in_a_dry_run(
    tmp_path, monkeypatch, a_file, no_simulation, args, message, dry_run
):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "dir.h5").mkdir()
    before = sorted(tmp_path.iterdir())
    r = runner.invoke(app, ["sweep", *TINY, "-w", "0.6", *args, *(["--dry-run"] if dry_run else [])])
    one_line(r, message)
    assert sorted(tmp_path.iterdir()) == before


def test_a_failed_archive_write_reports_its_own_error(tmp_path, a_file):
    """append_trials' clean-up of its temporary file used to raise in its turn
    (the temporary file cannot exist where its folder is a file), hiding the error."""
    from test_archive import CONFIG, PROVENANCE, make_result

    with pytest.raises(ArchiveError, match=r"could not write archive .*FILE/x\.h5: .*[Nn]ot a directory"):
        append_trials(a_file / "x.h5", CONFIG, [make_result(np.random.default_rng(0), 0)], PROVENANCE)


@pytest.fixture
def small_archive(tmp_path) -> Path:
    from test_archive import CONFIG, PROVENANCE, make_result

    path = tmp_path / "c.h5"
    append_trials(path, CONFIG, [make_result(np.random.default_rng(1), 0)], PROVENANCE)
    return path


@pytest.mark.parametrize("where", ["missing", "file-as-folder", "proc"])
def test_show_refuses_an_unwritable_out_before_drawing(tmp_path, small_archive, a_file, monkeypatch, where):
    import hopper.render as render

    monkeypatch.setattr(render, "save_trial_picture", lambda *a, **k: pytest.fail("drew before checking --out"))
    out, message = {
        "missing": (tmp_path / "nowhere" / "s.png", "the folder of --out does not exist"),
        "file-as-folder": (a_file / "s.png", "is not a folder"),
        "proc": (Path("/proc/s.png"), "cannot create files in /proc"),
    }[where]
    one_line(runner.invoke(app, ["show", str(small_archive), "-k", "0", "--out", str(out)]), message)


def test_an_os_error_mid_run_is_one_line(tmp_path, monkeypatch):
    """Whatever OSError a command meets (a full disk, a folder removed mid-run) ends
    it with one line naming the error and the file."""
    import errno

    import hopper.sweep.executors as executors

    def disk_full(*args, **kwargs):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(tmp_path / "x.h5.tmp"))

    monkeypatch.setattr(executors, "execute", disk_full)
    line = one_line(runner.invoke(app, ["sim", *TINY, "--out", str(tmp_path / "x.h5")]), "No space left on device")
    assert "x.h5.tmp" in line


# -- 1: sim --trials is bounded, and its seeds are taken as the trials start ---------------


def test_sim_trials_are_bounded_like_a_sweeps(tmp_path, no_simulation):
    r = runner.invoke(app, ["sim", *TINY, "--trials", "1000000000000", "--out", str(tmp_path / "x.h5")])
    one_line(r, "--trials must be a positive integer of at most 10,000,000, got 1000000000000")
    assert list(tmp_path.iterdir()) == []


def test_seeds_are_taken_a_batch_at_a_time_skipping_archived_and_claimed_ones(tmp_path):
    """10 million trials cost no memory up front: the seeds come a block at a time
    as the campaign iterates, and skip the archive's seeds and those another live
    run has claimed; a claim left by a dead run is dropped once what it left
    (its shards) was handed to be merged."""
    import json

    from test_archive import CONFIG, PROVENANCE, make_result

    from hopper.claims import SeedClaims
    from hopper.sweep.plan import TaskMaker, claimed_tasks
    from hopper.sweep.shards import shard_folder

    path = tmp_path / "c.h5"
    rng = np.random.default_rng(0)
    append_trials(path, CONFIG, [make_result(rng, s, 0.6, 0.05) for s in (0, 2)], PROVENANCE)
    folder = shard_folder(path)
    folder.mkdir()
    (folder / "deadhost-1-0.seeds").write_text(json.dumps({"w_over_d": 0.6, "g": 0.05, "seeds": [1, 3]}))
    merged = []
    with SeedClaims(folder, path, (0.6, 0.05), lambda k: k, 10_000_000, on_leftovers=merged.append) as other:
        assert merged == [{other.run_id}]  # told to merge what no live run owns, before the dead claim went
        assert other.take(2) == [1, 3]  # the dead run's claim is gone
        assert not (folder / "deadhost-1-0.seeds").exists()
        with SeedClaims(folder, path, (0.6, 0.05), lambda k: k, 10_000_000) as mine:
            tasks = claimed_tasks(TaskMaker(0, "{}", "cpu", str(folder), {}, owner=mine.run_id), mine, 4, dict)
            first = [next(tasks).trials for _ in range(2)]
            assert [s for trials in first for _, _, s in trials] == [4, 5, 6, 7, 8, 9, 10, 11]  # not 0, 2 (archived) nor 1, 3
            held = [json.loads(p.read_text())["seeds"] for p in folder.glob("*.seeds") if p != other._path]
            assert held == [[4, 5, 6, 7, 8, 9, 10, 11]]  # two blocks of 4, nothing more
            assert mine.live_runs() == {other.run_id} and other.take(1) == [12]
            mine.archived([(0.6, 0.05, 4), (0.6, 0.05, 5)])
            assert mine.take(1) == [13]
        assert sorted(p.name for p in folder.iterdir()) == ["claims.lock", other._path.name]
    # a resume takes only k below its total, and stops when they are taken
    with SeedClaims(folder, path, (0.6, 0.05), lambda k: 100 + k, 10, below=3) as resumed:
        assert resumed.take(5) == [100, 101, 102] and resumed.take(5) == []


def test_a_sim_on_an_archive_a_sweep_is_writing_is_refused(tmp_path, no_simulation):
    """A sweep holds the archive's run lock alone; a sim waits a moment for it (a
    sim that is leaving holds it so for an instant), then stops with one line."""
    import fcntl

    import hopper.sweep.shards as shards

    out = tmp_path / "s.h5"
    folder = shards.shard_folder(out)
    folder.mkdir()
    fd = os.open(folder / "sweep.lock", os.O_RDWR | os.O_CREAT)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        r = runner.invoke(app, ["sim", *TINY, "--out", str(out)])
    finally:
        os.close(fd)
    one_line(r, f"a hopper sweep is writing {out}")
    assert not out.exists()


# -- 6: a refused sweep leaves no shard folder or lock behind -----------------------------


def test_a_refused_resume_leaves_no_shard_folder_or_lock(tmp_path, monkeypatch, no_simulation):
    from dataclasses import replace

    from hopper.config import preset
    from hopper.sweep import shard_folder

    monkeypatch.chdir(tmp_path)
    other = preset("paper")
    append_trials("s.h5", replace(other, scene=replace(other.scene, n_particles=30)), [], {"made": "by a test"})
    before = Path("s.h5").read_bytes()
    r = runner.invoke(app, ["sweep", *TINY, "-w", "0.6", "--out", "s.h5", "--resume"])
    one_line(r, "s.h5 was made with a different configuration")
    assert Path("s.h5").read_bytes() == before
    assert not shard_folder(Path("s.h5")).exists()


def test_a_sweep_stopped_before_writing_anything_removes_its_lock(tmp_path, monkeypatch):
    """Whatever stops a sweep after it took the lock, a shard folder holding nothing
    but the lock goes with it (a folder with shards stays for --resume)."""
    import hopper.sweep.shards as shards
    from hopper.sweep import run_sweep, shard_folder
    from test_sweep import tiny_spec

    def broken(*args, **kwargs):
        raise RuntimeError("stopped after taking the lock")

    monkeypatch.setattr(shards, "drop_spent_checkpoints", broken)
    out = tmp_path / "s.h5"
    with pytest.raises(RuntimeError, match="after taking the lock"):
        run_sweep(tiny_spec(out, trials=1))
    assert not shard_folder(out).exists()


# -- 5: physically meaningless g, tol, N are refused with the reason -----------------------


@pytest.mark.parametrize(
    "args, message",
    [
        (["--g", "1e300"], "a free particle falls 1e+299 <R> in one step, past the 0.25 <R>"),
        (["--g", "1", "--integrator", "implicit", "--dt", "1"], "so every trial would stop at its first step"),
        (["--g", "1e-300"], "one trial of 20 particles would take ~"),
        (["--tol", "1e-300", "--solver", "exact"], "tol = 1e-300 is below what conjugate gradients can reach in float64"),
        (["--particles", "5000000"], "every trial would end as a timeout before its exit opened"),
        (
            ["--particles", "10000000", "--trials", "4096", "--batch", "4096"],
            "4096 trial(s) of 10,000,000 particles at once need at least",
        ),
    ],
)
def test_sim_refuses_physically_meaningless_values_with_the_reason(tmp_path, no_simulation, args, message):
    r = runner.invoke(app, ["sim", *TINY, *args, "--out", str(tmp_path / "x.h5")], env={"COLUMNS": "1000"})
    one_line(r, message)
    assert list(tmp_path.iterdir()) == []


def test_sweep_refuses_them_too_naming_the_condition(tmp_path, monkeypatch, no_simulation):
    monkeypatch.chdir(tmp_path)
    r = runner.invoke(app, ["sweep", *TINY, "-w", "0.6", "-g", "0.05,1e-300", "--out", "s.h5"], env={"COLUMNS": "1000"})
    one_line(r, "at g = 1e-300, w/d = 0.6: one trial of 20 particles would take")
    assert list(tmp_path.iterdir()) == []


def test_the_trial_length_estimates_hold_for_every_committed_campaign():
    """The lower bound (used to refuse) is below every archived trial's step count,
    and the typical estimate (used to warn of the cost) is within a factor 3 of each
    condition's median, over every campaign in archive/ (N = 100-800, g = 1e-4 to
    5e-2, RK4 and implicit)."""
    import glob

    from hopper.limits import LOWER_FALLS, TYPICAL_FALLS, trial_steps

    paths = sorted(glob.glob(str(Path(__file__).parent.parent / "archive" / "*.h5")))
    assert len(paths) >= 10
    checked = 0
    for path in paths:
        c = open_archive(path)
        t = c.trials
        for w, g in sorted(set(zip(t["w_over_d"].tolist(), t["g"].tolist()))):
            steps = t["steps"][(t["w_over_d"] == w) & (t["g"] == g)]
            cfg = c.config.with_condition(w, g)
            assert trial_steps(cfg, LOWER_FALLS) < steps.min(), (path, w, g)
            ratio = trial_steps(cfg, TYPICAL_FALLS) / np.median(steps)
            assert 1 / 3 < ratio < 3, (path, w, g, ratio)
            checked += 1
    assert checked > 50


def test_days_of_work_are_announced_with_their_cost():
    from dataclasses import replace

    from hopper.config import preset
    from hopper.limits import check_feasible

    paper = preset("paper")
    assert check_feasible(paper, 1) == []  # one paper trial: minutes
    slow = paper.with_condition(g=1e-4)
    (warning,) = check_feasible(slow, 100, "cpu", workers=2)
    assert warning.startswith("expected cost ~") and "days on 2 CPU worker(s) for 100 trial(s) of 800 particles" in warning
    implicit = replace(slow, numerics=replace(slow.numerics, integrator="implicit", dt=50.0))
    assert check_feasible(implicit, 100, "cpu", workers=2) == []  # the implicit method's large steps: hours


def test_memory_beyond_the_device_is_refused(monkeypatch):
    import hopper.limits as limits
    from hopper.config import ConfigError, preset

    monkeypatch.setattr(limits, "_machine_memory", lambda device: (1e9, "a 1 GB test machine's memory"))
    limits.check_feasible(preset("paper"), 4096, "cuda", batch=2)  # 1,600 particles at once: 0.8 MB
    with pytest.raises(
        ConfigError,
        match=r"4096 trial\(s\) of 800 particles at once need at least 1.64 GB .*"
        r"more than a 1 GB test machine's memory",
    ):
        limits.check_feasible(preset("paper"), 4096, "cuda")


# -- 7: the smaller ones --------------------------------------------------------------------


def test_sweep_warns_of_dt_past_the_stability_limit_up_front(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    r = runner.invoke(
        app,
        ["sweep", *TINY, "-w", "0.6", "--dt", "1.0", "--integrator", "rk4", "--out", "s.h5", "--dry-run"],
        env={"COLUMNS": "1000"},
    )
    assert r.exit_code == 0, r.output
    assert "warning: dt = 1 is past rk4's linear stability limit" in r.output


@pytest.mark.parametrize(
    "args, message",
    [
        (["--out", "s.txt"], "--out s.txt: the picture is written as PNG and PDF; give a name ending in .png or .pdf"),
        (["--out", "s"], "give a name ending in .png or .pdf"),
    ],
)
def test_show_refuses_an_out_it_would_not_honour(tmp_path, small_archive, monkeypatch, args, message):
    monkeypatch.chdir(tmp_path)
    before = sorted(tmp_path.iterdir())
    one_line(runner.invoke(app, ["show", str(small_archive), "-k", "0", *args]), message)
    assert sorted(tmp_path.iterdir()) == before


def test_show_honours_a_pdf_out(tmp_path, small_archive):
    r = runner.invoke(app, ["show", str(small_archive), "-k", "0", "--out", str(tmp_path / "s.pdf"), "--no-forces"])
    assert r.exit_code == 0, r.output
    assert (tmp_path / "s.pdf").stat().st_size > 0 and (tmp_path / "s.png").stat().st_size > 0


def test_compare_of_campaigns_with_no_shared_condition_fails_in_one_line(tmp_path):
    from test_archive import CONFIG, PROVENANCE, make_result

    rng = np.random.default_rng(2)
    a, b = tmp_path / "a.h5", tmp_path / "b.h5"
    append_trials(a, CONFIG, [make_result(rng, s, 1.6, 1e-2) for s in range(2)], PROVENANCE)
    append_trials(b, CONFIG, [make_result(rng, s, 2.4, 1e-2) for s in range(2)], PROVENANCE)
    one_line(
        runner.invoke(app, ["compare", str(a), str(b)], env={"COLUMNS": "1000"}),
        "share no condition (w/d, g, N), so there is nothing to compare: A holds w/d=1.6 g=0.01 N=40; "
        "B holds w/d=2.4 g=0.01 N=40",
    )
    assert runner.invoke(app, ["compare", str(a), str(a)]).exit_code == 0
