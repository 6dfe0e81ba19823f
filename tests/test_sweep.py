"""`hopper sweep`: grids, TOML, seeds, resume, shards, crash safety under SIGKILL."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from hopper.archive import open_archive
from hopper.cli.app import app
from hopper.sweep import (
    SEED_DERIVATION,
    SweepError,
    Task,
    build_spec,
    condition_base_seed,
    list_shards,
    merge_shards,
    parse_values,
    plan_campaigns,
    run_sweep,
    run_task,
    shard_folder,
    spec_from_toml,
    trial_seed,
)

runner = CliRunner()

# ~0.1-0.3 s per trial on one CPU core; w/d = 0.6 clogs (various N left), 2.0 drains
TINY = ["--particles", "20", "--half-width", "8", "--solver", "lagged"]
TINY_SETTINGS = {"scene.n_particles": (20,), "scene.half_width": (8.0,), "numerics.solver": ("lagged",)}


def tiny_spec(out, trials=2, w=(0.6, 2.0), g=(0.1,), seed=0, **settings):
    return build_spec(out=str(out), trials=trials, w_over_d=w, g=g, seed=seed, settings={**TINY_SETTINGS, **settings})


def by_key(path) -> dict:
    """Archive trials keyed by (w/d, g, seed): the values a replay must reproduce."""
    c = open_archive(path)
    out = {}
    for k in range(c.n_trials):
        r = c.result(k)
        key = (r.w_over_d, r.g, r.seed)
        assert key not in out, f"duplicate trial {key}"
        out[key] = (r.outcome, r.n_remaining, r.steps, r.exit_times.tobytes(), r.final_positions.tobytes(), r.arch_ids.tobytes())
    return out


def one_line_error(result, message):
    assert result.exit_code == 2, result.output
    assert "Traceback" not in result.output
    lines = [line for line in result.output.strip().splitlines() if line.strip()]
    assert len(lines) == 1 and message in lines[0], result.output


# -- grid values ----------------------------------------------------------------


def test_parse_values_lists_ranges_and_log_ranges():
    assert parse_values("0.6, 1.0,2", "float", "w") == (0.6, 1.0, 2.0)
    assert parse_values("0.6:1.0:5", "float", "w") == (0.6, 0.7, 0.8, 0.9, 1.0)
    assert parse_values("1e-4:1e-2:3:log", "float", "g") == (1e-4, 1e-3, 1e-2)
    assert parse_values("0.5,1:2:3", "float", "w") == (0.5, 1.0, 1.5, 2.0)
    assert parse_values("20,40", "int", "n") == (20, 40)
    assert parse_values("paper,weeks2017", "str", "preset") == ("paper", "weeks2017")
    from hopper.sweep import FIELD_KINDS

    assert parse_values("none,8", FIELD_KINDS["scene.half_width"], "X") == (None, 8.0)
    assert parse_values("true", FIELD_KINDS["scene.outlet_walls"], "o") == (True,)


@pytest.mark.parametrize(
    "text, kind, message",
    [
        ("", "float", "expected one or more values"),
        ("abc", "float", "expected a finite number"),
        ("nan", "float", "expected a finite number"),
        ("1,inf", "float", "expected a finite number"),
        ("0.6,0.6", "float", "listed twice"),
        ("1:2:1", "float", "a range needs 2 to"),
        ("1:2:2.5", "float", "expected an integer"),
        ("0:1:3:log", "float", "log range needs positive"),
        ("2.5", "int", "expected an integer"),
        ("20:40:3", "int", "ranges start:stop:num are for real-valued"),
        ("1:2:100000", "float", "a range needs 2 to"),
    ],
)
def test_parse_values_rejects(text, kind, message):
    with pytest.raises(SweepError, match=message):
        parse_values(text, kind, "--opt")


# -- seeds ----------------------------------------------------------------------


def test_seed_derivation_is_reproducible_distinct_and_independent_of_the_grid():
    a = tiny_spec("a.h5", trials=3, w=(0.6, 2.0), g=(0.1, 0.2), seed=5)
    b = tiny_spec("b.h5", trials=3, w=(2.0, 1.0), g=(0.1,), seed=5, **{"scene.n_particles": (40,)})
    seeds_a = {(w, g, s) for w, g, s in plan_campaigns(a)[0].planned(5, 3)}
    seeds_b = {(w, g, s) for w, g, s in plan_campaigns(b)[0].planned(5, 3)}
    # a condition's seeds depend only on (campaign seed, w/d, g, k): not on the grid or N
    assert {x for x in seeds_a if x[0] == 2.0 and x[1] == 0.1} == {x for x in seeds_b if x[0] == 2.0}
    all_seeds = [s for _, _, s in seeds_a]
    assert len(set(all_seeds)) == len(all_seeds) == 12  # distinct across conditions
    base = condition_base_seed(5, 0.6, 0.1)
    assert [trial_seed(5, 0.6, 0.1, k) for k in range(3)] == [base, base + 1, base + 2]
    assert 0 <= base < 2**61 and condition_base_seed(6, 0.6, 0.1) != base
    # the documented formula
    import hashlib

    key = f"hopper-sweep:{5}:{0.6!r}:{0.1!r}".encode()
    assert base == int.from_bytes(hashlib.sha256(key).digest()[:8], "big") >> 3


# -- TOML and archive axes ----------------------------------------------------------


def write(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


@pytest.mark.slow
def test_toml_with_archive_axes_makes_one_archive_per_value(tmp_path):
    toml = write(
        tmp_path / "grid.toml",
        f"""
out = "{tmp_path / "grid.h5"}"
seed = 7
trials = 1
w_over_d = [0.6, 2.0]
g = {{start = 0.1, stop = 0.2, num = 2}}

[scene]
n_particles = [20, 24]
half_width = 8

[numerics]
solver = "lagged"
""",
    )
    r = runner.invoke(app, ["sweep", "--config", str(toml), "--dry-run"], env={"COLUMNS": "200"})
    assert r.exit_code == 0, r.output
    assert "grid_N20.h5" in r.output and "grid_N24.h5" in r.output
    assert not list(tmp_path.glob("*.h5"))  # a dry run writes nothing
    r = runner.invoke(app, ["sweep", "--config", str(toml), "--workers", "1"])
    assert r.exit_code == 0, r.output
    for n in (20, 24):
        c = open_archive(tmp_path / f"grid_N{n}.h5")
        assert c.config.scene.n_particles == n and c.config.numerics.solver == "lagged"
        assert c.n_trials == 4
        assert sorted(set(zip(c.trials["w_over_d"].tolist(), c.trials["g"].tolist()))) == [
            (0.6, 0.1),
            (0.6, 0.2),
            (2.0, 0.1),
            (2.0, 0.2),
        ]
        assert json.loads(c.appends[-1]["sweep_axes"]) == {"scene.n_particles": n}
        assert c.provenance["seed_derivation"] == SEED_DERIVATION and c.provenance["sweep_campaign_seed"] == 7
        expected = {trial_seed(7, w, g, 0) for w in (0.6, 2.0) for g in (0.1, 0.2)}
        assert set(c.trials["seed"].tolist()) == expected
    # the same seeds in both archives: N is compared on common random numbers
    assert not list(tmp_path.glob("*.shards"))  # shard folders are removed once merged


def test_cli_options_override_the_toml_file(tmp_path):
    toml = write(
        tmp_path / "s.toml", 'trials = 5\nw_over_d = "0.6:1.0:3"\ng = [0.1]\n[scene]\nn_particles = 20\nhalf_width = 8\n'
    )
    spec = spec_from_toml(toml)
    assert spec["trials"] == 5 and spec["w_over_d"] == (0.6, 0.8, 1.0)
    r = runner.invoke(
        app,
        ["sweep", "-c", str(toml), "--trials", "2", "-n", "30", "-o", str(tmp_path / "x.h5"), "--dry-run"],
        env={"COLUMNS": "200"},
    )
    assert r.exit_code == 0, r.output
    row = next(line for line in r.output.splitlines() if "x.h5" in line)
    cells = [c.strip() for c in row.split("│") if c.strip()]
    assert cells[-4:] == ["3", "6", "0", "6"]  # 3 conditions x 2 trials (not 5)


@pytest.mark.parametrize(
    "text, message",
    [
        ("trial = 3\n", "unknown key(s) 'trial'"),
        ("trials = 0\n", "trials: expected an integer from 1"),
        ("trials = 2.5\n", "trials: expected an integer from 1"),
        ("trials = true\n", "trials: expected an integer from 1"),
        ("seed = -1\n", "seed: expected an integer from 0"),
        ("out = 'x.txt'\n", "must end in .h5"),
        ("w_over_d = []\n", "list of values is empty"),
        ("w_over_d = ['a']\n", "w_over_d[0]: expected a finite number"),
        ("w_over_d = [0.6, 0.6]\n", "listed twice"),
        ("w_over_d = -1\n", "w/d must be a positive number"),
        ("g = {start = 1, stop = 2}\n", "range table has keys"),
        ("g = {start = 0, stop = 1, num = 3, log = true}\n", "log range needs positive"),
        ("[scene]\nw_over_d = 1\n", "set w_over_d at the top level"),
        ("[physics]\ng = 0.1\n", "set g at the top level"),
        ("[scene]\nparticles = 5\n", "unknown field 'particles' in [scene]"),
        ("[scene]\nn_particles = 20.5\n", "scene.n_particles: expected an integer"),
        ("[scene]\nouter_walls = 1\n", "unknown field"),
        ("[scene]\noutlet_walls = 'no'\n", "expected true or false"),
        ("[scene]\nhalf_width = 1\n", "half width X = 1.0 must exceed"),
        ("[numerics]\nsolver = 'magic'\n", "unknown solver 'magic'"),
        ("[numerics]\nsolver = ['exact', 'magic']\n", "solver=magic: unknown solver"),
        ("[numerics]\ndt = 0\n", "dt must be a positive number"),
        ("[protocol]\nmax_time = 'never'\n", "expected a finite number or 'none'"),
        ("scene = 3\n", "[scene] must be a table"),
        ("preset = 'nope'\n", "unknown preset 'nope'"),
        ("trials = [\n", "is not valid TOML"),
    ],
)
def test_bad_toml_is_one_line_exit_2_and_no_file(tmp_path, monkeypatch, text, message):
    monkeypatch.chdir(tmp_path)
    base = 'out = "bad.h5"\n' if "out =" not in text else ""
    toml = write(tmp_path / "bad.toml", base + text)
    r = runner.invoke(app, ["sweep", "-c", str(toml), "--workers", "1", "--dry-run"])
    one_line_error(r, message)
    assert [p.name for p in tmp_path.iterdir()] == ["bad.toml"]


@pytest.mark.parametrize(
    "args, message",
    [
        (["--w-over-d", "0,1"], "w/d must be a positive number"),
        (["--w-over-d", "1:2:1"], "a range needs 2 to"),
        (["--g", "abc"], "--g: expected a finite number"),
        (["--g", "-0.1"], "g must be a positive number"),
        (["--trials", "0"], "--trials must be a positive integer"),
        (["--seed", "-3"], "--seed must be a non-negative integer"),
        (["--particles", "2.5"], "--particles: expected an integer"),
        (["--particles", "0"], "particles must be a positive integer"),
        (["--solver", "exact,magic"], "solver=magic: unknown solver"),
        (["--half-width", "1"], "must exceed the exit half-width"),
        (["--device", "tpu"], "unknown device 'tpu'"),
        (["--executor", "nope"], "unknown executor 'nope'"),
        (["--scheduler", "tcp://x:1", "--executor", "inline"], "--scheduler needs the dask executor"),
        (["--set", "foo=1"], "unknown configuration field 'foo'"),
        (["--set", "scene.w_over_d=1"], "the grid is given by --w-over-d"),
        (["--set", "protocol.clog_speed"], "--set expects section.field=VALUES"),
        (["--set", "protocol.clog_speed=-1"], "clog_speed must be a positive number"),
        (["--out", "x.txt"], "must end in .h5"),
        (["--out", "nowhere/x.h5"], "does not exist"),
        (["--config", "missing.toml"], "no such sweep file"),
        (["--batch", "0"], "--batch must be a positive integer"),
        (["--shard-dir", "nowhere"], "is not a folder"),
        (["--preset", "paper,paper"], "listed twice"),
    ],
)
def test_bad_options_are_one_line_exit_2_and_no_file(tmp_path, monkeypatch, args, message):
    monkeypatch.chdir(tmp_path)
    r = runner.invoke(app, ["sweep", *TINY, "--workers", "1", "--out", "s.h5", *args])
    one_line_error(r, message)
    assert list(tmp_path.iterdir()) == []


# -- running, resuming ----------------------------------------------------------------


def test_sweep_writes_exactly_the_plan_and_resume_runs_only_the_missing(tmp_path):
    out = tmp_path / "s.h5"
    first = run_sweep(tiny_spec(out, trials=2), command_line="test")
    assert first.complete and [o.ran for o in first.campaigns] == [4]
    c = open_archive(out)
    assert c.n_trials == 4
    assert set(zip(c.trials["w_over_d"].tolist(), c.trials["g"].tolist(), c.trials["seed"].tolist())) == {
        (w, 0.1, trial_seed(0, w, 0.1, k)) for w in (0.6, 2.0) for k in range(2)
    }
    assert {"seed_derivation", "sweep_campaign_seed", "sweep_grid", "sweep_trials_per_condition"} <= set(c.appends[-1])
    assert all(a["device"] == "cpu" for a in c.appends)
    before = by_key(out)
    # the same sweep again without --resume: refused, file untouched
    with pytest.raises(SweepError, match="pass --resume"):
        run_sweep(tiny_spec(out, trials=2))
    # resume with more trials: only the new ones run
    more = run_sweep(tiny_spec(out, trials=3), resume=True)
    assert more.campaigns[0].present_before == 4 and more.campaigns[0].ran == 2 and more.complete
    after = by_key(out)
    assert len(after) == 6 and all(after[k] == v for k, v in before.items())
    # a complete sweep resumed runs nothing
    again = run_sweep(tiny_spec(out, trials=3), resume=True)
    assert again.campaigns[0].ran == 0 and again.complete and open_archive(out).n_trials == 6
    # a different campaign seed would add other trials: refused
    with pytest.raises(SweepError, match="swept with --seed 0"):
        run_sweep(tiny_spec(out, trials=3, seed=1), resume=True)
    # a different configuration: refused by the archive
    from hopper.archive import ArchiveError

    with pytest.raises(ArchiveError, match="different configuration"):
        run_sweep(tiny_spec(out, trials=3, **{"numerics.dt": (0.05,)}), resume=True)
    assert open_archive(out).n_trials == 6


@pytest.mark.slow
def test_processes_executor_gives_the_same_trials_as_inline(tmp_path):
    inline = run_sweep(tiny_spec(tmp_path / "a.h5", trials=2), executor="inline")
    procs = run_sweep(tiny_spec(tmp_path / "b.h5", trials=2), executor="processes", workers=2)
    assert inline.complete and procs.complete and procs.executor == "processes"
    assert by_key(tmp_path / "a.h5") == by_key(tmp_path / "b.h5")


def test_resume_merges_leftover_shards_and_drops_duplicates(tmp_path):
    out = tmp_path / "s.h5"
    spec = tiny_spec(out, trials=2)
    run_sweep(tiny_spec(out, trials=1))
    plan = plan_campaigns(spec)[0]
    folder = shard_folder(out)
    folder.mkdir()
    (folder / "x.h5.tmp").write_bytes(b"half-written shard of a killed worker")
    # what a killed sweep leaves: a finished shard not merged yet (trial k = 1 of w/d = 0.6)
    # and a shard whose trial is already in the archive (merged, then killed before deleting it)
    new_seed, old_seed = trial_seed(0, 0.6, 0.1, 1), trial_seed(0, 0.6, 0.1, 0)
    for seed in (new_seed, old_seed):
        run_task(Task(0, plan.config.to_json(), ((0.6, 0.1, seed),), "cpu", str(folder), {"command_line": "killed"}))
    assert len(list_shards(folder)) == 2
    reference = by_key(out)
    summary = run_sweep(spec, resume=True)
    o = summary.campaigns[0]
    assert o.present_before == 3 and o.ran == 1 and o.duplicates == 1 and o.complete
    final = by_key(out)
    assert len(final) == 4 and all(final[k] == v for k, v in reference.items())
    assert not folder.exists()
    # the merged trial kept its own provenance
    c = open_archive(out)
    k = int(np.flatnonzero(c.trials["seed"] == new_seed)[0])
    assert c.appends[int(c.trials["append_index"][k])]["command_line"] == "killed"


def test_shards_without_resume_are_refused_and_foreign_shards_are_not_merged(tmp_path):
    out = tmp_path / "s.h5"
    spec = tiny_spec(out, trials=1)
    plan = plan_campaigns(spec)[0]
    folder = shard_folder(out)
    folder.mkdir()
    run_task(Task(0, plan.config.to_json(), ((2.0, 0.1, trial_seed(0, 2.0, 0.1, 0)),), "cpu", str(folder), {}))
    with pytest.raises(SweepError, match="holds shards of an interrupted sweep"):
        run_sweep(spec)
    other = plan_campaigns(tiny_spec(out, trials=1, **{"numerics.dt": (0.05,)}))[0]
    with pytest.raises(SweepError, match="another configuration"):
        merge_shards(tmp_path / "o.h5", other.config, list_shards(folder))
    assert len(list_shards(folder)) == 1


def test_a_second_sweep_on_the_same_archive_is_refused(tmp_path):
    import fcntl

    out = tmp_path / "s.h5"
    folder = shard_folder(out)
    folder.mkdir()
    fd = os.open(folder / "sweep.lock", os.O_RDWR | os.O_CREAT)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        with pytest.raises(SweepError, match="another hopper sweep or sim is writing"):
            run_sweep(tiny_spec(out, trials=1), resume=True)
    finally:
        os.close(fd)
    assert not out.exists()


@pytest.mark.slow
def test_writing_cost_is_small_next_to_simulation(tmp_path):
    """Even for trials of ~0.2 s, shards and merges cost a small fraction; merges
    are spaced so that they take at most ~1/merge_factor of the time."""
    summary = run_sweep(tiny_spec(tmp_path / "s.h5", trials=3, w=(0.6, 0.7)), merge_factor=20.0)
    assert summary.complete and summary.sim_seconds > 0
    assert summary.write_fraction < 0.35, (summary.shard_seconds, summary.merge_seconds, summary.sim_seconds)
    assert summary.merges < 6


def test_cli_sweep_end_to_end(tmp_path):
    out = tmp_path / "c.h5"
    args = ["sweep", *TINY, "-w", "0.6,2.0", "-g", "0.1", "--trials", "2", "--workers", "1", "--out", str(out)]
    wide = {"COLUMNS": "400"}
    r = runner.invoke(app, args, env=wide)
    assert r.exit_code == 0, r.output
    assert "4 of 4 planned trials (4 run now)" in r.output
    r = runner.invoke(app, args, env=wide)
    one_line_error(r, "pass --resume")
    r = runner.invoke(app, [*args, "--resume"], env=wide)
    assert r.exit_code == 0 and "(0 run now)" in r.output, r.output
    r = runner.invoke(app, ["info", str(out)])
    assert r.exit_code == 0 and "seed_derivation" in r.output


def test_sim_refuses_a_negative_seed_in_one_line(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    r = runner.invoke(app, ["sim", *TINY, "--workers", "1", "--seed", "-1", "--out", "s.h5"])
    one_line_error(r, "--seed must be a non-negative integer")
    assert list(tmp_path.iterdir()) == []


def test_unstable_trials_are_reported_and_not_archived(tmp_path):
    out = tmp_path / "u.h5"
    args = ["sweep", *TINY, "--integrator", "euler", "--dt", "4", "-w", "0.6", "-g", "0.05", "--workers", "1", "--out", str(out)]
    r = runner.invoke(app, args, env={"COLUMNS": "400"})
    assert r.exit_code == 1, r.output
    assert "dt = 4 is past euler's linear stability limit" in r.output  # warned before it ran
    assert f"trial seed {trial_seed(0, 0.6, 0.05, 0)} (w/d=0.6, g=0.05) was not archived" in r.output
    assert open_archive(out).n_trials == 0 and not shard_folder(out).exists()


# -- SIGKILL at random moments ---------------------------------------------------------------


def _sweeping(pid: int) -> bool:
    """Whether process pid holds a flock (the sweep lock: it is past start-up),
    read from /proc/locks so as not to disturb it; elsewhere, after 3 s."""
    try:
        with open("/proc/locks") as f:
            return any(line.split()[1] == "FLOCK" and line.split()[4] == str(pid) for line in f if len(line.split()) > 4)
    except OSError:
        time.sleep(3.0)
        return True


def _check_partial(out: Path, reference: dict) -> int:
    """Whatever a killed sweep left: the archive (if created) opens, its trials and
    those of its shards are trials of the reference, bit for bit, each once."""
    n = 0
    if out.exists():
        got = by_key(out)  # opens and validates; asserts no duplicate
        for key, value in got.items():
            assert reference[key] == value, key
        n = len(got)
    for shard in list_shards(shard_folder(out)):
        for key, value in by_key(shard).items():
            assert reference[key] == value, key
    return n


@pytest.mark.slow
def test_sigkill_at_random_moments_then_resume_equals_an_uninterrupted_sweep(tmp_path):
    w, g, trials = (0.6, 2.0), (0.1, 0.2), 3
    reference_path = tmp_path / "reference.h5"
    assert run_sweep(tiny_spec(reference_path, trials=trials, w=w, g=g)).complete
    reference = by_key(reference_path)
    assert len(reference) == 12

    out = tmp_path / "killed.h5"
    cmd = [sys.executable, "-m", "hopper.cli.app", "sweep", *TINY, "-w", "0.6,2.0", "-g", "0.1,0.2",
           "--trials", str(trials), "--workers", "1", "--out", str(out), "--resume"]  # fmt: skip
    rng = np.random.default_rng(20240611)
    counts = []
    for attempt in range(4):
        proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        if attempt == 0:
            time.sleep(float(rng.uniform(0.2, 1.0)))  # during start-up
        else:
            start = time.monotonic()  # wait until it is sweeping (holds the lock), then a random moment
            while not _sweeping(proc.pid) and proc.poll() is None and time.monotonic() - start < 60:
                time.sleep(0.01)
            time.sleep(float(rng.uniform(0.0, 1.2)))
        proc.send_signal(signal.SIGKILL)
        proc.wait()
        counts.append(_check_partial(out, reference))
    assert counts == sorted(counts)  # finished trials are never lost
    summary = run_sweep(tiny_spec(out, trials=trials, w=w, g=g), resume=True)
    assert summary.complete and summary.campaigns[0].present_after == 12
    assert by_key(out) == reference  # exactly the planned trials, once each, identical
    assert open_archive(out).n_trials == 12
    assert not shard_folder(out).exists()


@pytest.mark.slow
def test_one_launch_of_mixed_conditions_archives_as_trials_end(tmp_path, monkeypatch):
    """The CUDA task path (every missing trial of the archive, conditions mixed,
    in one launch, shard appended as trials end) gives the per-trial results of
    the one-trial-per-launch path; here on the CPU."""
    import hopper.archive as archive_module
    import hopper.sweep.worker as worker

    reference = tmp_path / "ref.h5"
    run_sweep(tiny_spec(reference, trials=3, w=(0.6, 2.0, 3.0)))
    appended = []
    original = archive_module.append_trials

    def counting_append(path, config, results, prov):
        if results and ".shards" in str(path):
            appended.append(len(results))
        return original(path, config, results, prov)

    monkeypatch.setattr(archive_module, "append_trials", counting_append)
    monkeypatch.setattr(worker, "_launches", lambda device, specs: [specs])
    monkeypatch.setattr(worker, "SHARD_FLUSH_SECONDS", 0.0)
    out = tmp_path / "mixed.h5"
    summary = run_sweep(tiny_spec(out, trials=3, w=(0.6, 2.0, 3.0)), batch=9)
    assert summary.campaigns[0].complete
    assert len(appended) >= 2 and sum(appended) == 9  # one shard, grown while the launch ran
    assert by_key(out) == by_key(reference)


def test_cuda_tasks_group_trials_by_g_largest_first(tmp_path, monkeypatch):
    """A launch lasts as long as its slowest trial: multi-trial tasks hold one g
    each where they can, largest g first, conditions round-robin inside."""
    import hopper.sweep.executors as executors
    from hopper.sweep import TaskReport

    seen = []
    monkeypatch.setattr(
        executors, "execute", lambda tasks, *a, **k: (seen.append(t.trials) or TaskReport(t.campaign, None) for t in tasks)
    )
    spec = tiny_spec(tmp_path / "g.h5", trials=2, w=(0.6, 2.0), g=(0.02, 0.1))
    run_sweep(spec, batch=4)
    assert [[(w, g) for w, g, _ in t] for t in seen] == [
        [(0.6, 0.1), (2.0, 0.1), (0.6, 0.1), (2.0, 0.1)],
        [(0.6, 0.02), (2.0, 0.02), (0.6, 0.02), (2.0, 0.02)],
    ]


@pytest.mark.slow
def test_a_launch_killed_midway_continues_its_trials_from_their_checkpoint(tmp_path, monkeypatch):
    """A worker saves its running trials' state; a resumed sweep continues them
    from there (not from the start), and the finished archive equals an
    uninterrupted sweep's, trial for trial, bit for bit."""
    import hopper.sweep.shards as shards
    import hopper.sweep.worker as worker
    from hopper.sweep import list_checkpoints

    reference = tmp_path / "ref.h5"
    run_sweep(tiny_spec(reference, trials=3, w=(0.6, 2.0)))
    monkeypatch.setattr(worker, "_launches", lambda device, specs: [specs])
    monkeypatch.setattr(shards, "CHECKPOINT_SECONDS", 0.0)
    original, calls = shards.Checkpointer.maybe, []

    def killed_after_three(self, sim):
        original(self, sim)
        calls.append(1)
        if len(calls) == 3:
            raise KeyboardInterrupt  # the machine went away

    monkeypatch.setattr(shards.Checkpointer, "maybe", killed_after_three)
    out = tmp_path / "killed.h5"
    with pytest.raises(KeyboardInterrupt):
        run_sweep(tiny_spec(out, trials=3, w=(0.6, 2.0)), batch=6)
    (saved,) = list_checkpoints(shard_folder(out))
    monkeypatch.setattr(shards.Checkpointer, "maybe", original)
    resumed_reports = []
    summary = run_sweep(tiny_spec(out, trials=3, w=(0.6, 2.0)), batch=6, resume=True, on_report=resumed_reports.append)
    assert summary.complete and summary.campaigns[0].checkpointed == 6
    assert sum(r.resumed for r in resumed_reports) == 6
    assert by_key(out) == by_key(reference)
    assert not shard_folder(out).exists()  # the spent checkpoint is gone with the shards


@pytest.mark.slow
def test_a_sim_killed_midway_is_continued_from_its_checkpoint_by_the_next_sim(tmp_path, monkeypatch):
    """`hopper sim` is a one-point sweep: its running trials are checkpointed too,
    and the next sim on the archive merges what the killed one left and continues
    its trial from the checkpoint (the lowest free k is that trial's), ending with
    the trials an uninterrupted sim archives, bit for bit."""
    import hopper.sweep.shards as shards
    from hopper.api import make_config
    from hopper.sweep import list_checkpoints, run_condition

    cfg = make_config(w_over_d=0.6, g=0.1, n_particles=20, half_width=8.0, solver="lagged")
    reference = tmp_path / "ref.h5"
    assert run_condition(cfg, reference, trials=2).complete
    monkeypatch.setattr(shards, "CHECKPOINT_SECONDS", 0.0)
    original, calls = shards.Checkpointer.maybe, []

    def killed_in_the_second_trial(self, sim):
        original(self, sim)
        calls.append(sim.trials[0].seed)
        if calls.count(trial_seed(0, 0.6, 0.1, 1)) == 3:
            raise KeyboardInterrupt  # the machine went away

    monkeypatch.setattr(shards.Checkpointer, "maybe", killed_in_the_second_trial)
    out = tmp_path / "killed.h5"
    with pytest.raises(KeyboardInterrupt):
        run_condition(cfg, out, trials=2)
    assert sorted(s for _, _, s in by_key(out)) == [trial_seed(0, 0.6, 0.1, 0)]  # the first trial was merged
    (saved,) = list_checkpoints(shard_folder(out))
    monkeypatch.setattr(shards.Checkpointer, "maybe", original)
    reports = []
    summary = run_condition(cfg, out, trials=1, on_report=reports.append)
    assert summary.complete and sum(r.resumed for r in reports) == 1
    assert by_key(out) == by_key(reference)
    assert not shard_folder(out).exists()
