"""`hopper sim` / `hopper info` / `hopper bench` through Typer's CliRunner, on tiny scenes."""

import json

import pytest
from typer.testing import CliRunner

from hopper.archive import open_archive
from hopper.cli.app import app

runner = CliRunner()
TINY = ["--particles", "30", "--g", "0.05", "--half-width", "8", "--solver", "lagged", "--workers", "1"]


def test_sim_writes_an_archive_that_info_reads_and_appends(tmp_path):
    out = tmp_path / "c.h5"
    r = runner.invoke(app, ["sim", *TINY, "--w-over-d", "0.6", "--trials", "2", "--out", str(out)])
    assert r.exit_code == 0, r.output
    assert "2 trials appended" in r.output
    # stderr is not a terminal here: plain progress lines, the last at completion
    assert "2/2 trials" in r.output
    camp = open_archive(out)
    assert camp.n_trials == 2
    assert list(camp.trials["seed"]) == [0, 1]
    assert set(camp.trials["outcome"].astype(str)) <= {"clogged", "drained", "timeout"}
    assert camp.provenance["device"] == "cpu"
    # appending continues after the seeds already there
    r = runner.invoke(app, ["sim", *TINY, "--w-over-d", "0.6", "--trials", "1", "--out", str(out)])
    assert r.exit_code == 0, r.output
    assert sorted(open_archive(out).trials["seed"]) == [0, 1, 2]
    r = runner.invoke(app, ["info", str(out)])
    assert r.exit_code == 0, r.output
    assert "0.6" in r.output


def test_sim_refuses_an_archive_of_another_configuration(tmp_path):
    out = tmp_path / "c.h5"
    assert runner.invoke(app, ["sim", *TINY, "--w-over-d", "0.6", "--out", str(out)]).exit_code == 0
    before = out.read_bytes()
    r = runner.invoke(app, ["sim", *TINY, "--dt", "0.05", "--w-over-d", "0.6", "--out", str(out)])
    assert r.exit_code != 0
    assert out.read_bytes() == before


@pytest.mark.parametrize(
    "args, message",
    [
        (["--particles", "0"], "particles"),
        (["--particles", "-5"], "particles"),
        (["--w-over-d", "0"], "w/d"),
        (["--w-over-d", "-1"], "w/d"),
        (["--dt", "0"], "dt"),
        (["--g", "-0.01"], "g must"),
        (["--wall-angle", "95"], "angle"),
        (["--wall-angle", "0"], "angle"),
        (["--preset", "nope"], "preset"),
        (["--device", "tpu"], "device"),
        (["--solver", "magic"], "solver"),
        (["--trials", "0"], "trials"),
        (["--out", "x.txt"], ".h5"),
    ],
)
def test_bad_input_is_one_line_nonzero_and_no_file(tmp_path, monkeypatch, args, message):
    monkeypatch.chdir(tmp_path)
    base = {"--out": str(tmp_path / "bad.h5")}
    given = dict(zip(args[::2], args[1::2]))
    argv = ["sim", "--particles", "30", "--half-width", "8", "--workers", "1"]
    merged = {**{"--particles": "30"}, **base, **given}
    argv = ["sim", "--half-width", "8", "--workers", "1"] + [x for kv in merged.items() for x in kv]
    r = runner.invoke(app, argv)
    assert r.exit_code != 0
    assert "Traceback" not in r.output
    err = [line for line in r.output.strip().splitlines() if line.strip()]
    assert len(err) == 1 and message in err[0], r.output
    assert list(tmp_path.iterdir()) == []


def test_bench_speed_prints_particle_steps_and_writes_json(tmp_path):
    r = runner.invoke(app, ["bench", "speed", "--particles", "100", "--solvers", "lagged", "--steps", "20", "--out", str(tmp_path)])
    assert r.exit_code == 0, r.output
    assert "particle-steps/s" in r.output
    rows = json.loads((tmp_path / "bench_speed.json").read_text())["rows"]
    assert rows[0]["n_particles"] == 100 and rows[0]["particle_steps_per_s"] > 0
    assert (tmp_path / "bench_speed.png").stat().st_size > 0


def test_explicit_dt_limit_matches_linear_theory_and_sim_warns_past_it(tmp_path):
    """boundary / max(F0/(2 b R_min), F0/(c R_min^3)), R_min = 0.7: the lone small
    disk on a wall, 1/R_min^3 = 2.915 (measured in docs/numerics.md: 0.686, 0.955)."""
    from dataclasses import replace

    from hopper.config import preset
    from hopper.engine import explicit_dt_limit

    cfg = preset("paper")
    limits = {i: explicit_dt_limit(replace(cfg, numerics=replace(cfg.numerics, integrator=i))) for i in ("euler", "heun", "rk4", "implicit")}
    assert limits["euler"] == pytest.approx(2.0 * 0.7**3) and limits["heun"] == limits["euler"]
    assert limits["rk4"] == pytest.approx(2.785293563405282 * 0.7**3)
    assert limits["implicit"] == float("inf")
    r = runner.invoke(app, ["sim", *TINY, "--w-over-d", "3", "--dt", "1.0", "--integrator", "rk4", "--out", str(tmp_path / "w.h5")])
    assert "stability limit" in r.output
    r = runner.invoke(app, ["sim", *TINY, "--w-over-d", "3", "--out", str(tmp_path / "ok.h5")])
    assert r.exit_code == 0 and "stability limit" not in r.output


def test_log_progress_prints_at_most_every_interval_and_at_completion():
    """Progress for a log file (nohup): a line when `every` seconds have passed or
    the task completed, with done/total, elapsed time and a linear time left."""
    import io

    from rich.console import Console

    from hopper.cli.common import LogProgress

    now = [0.0]
    out = io.StringIO()
    bar = LogProgress(Console(file=out, width=200), every=60.0, clock=lambda: now[0])
    task = bar.add_task("sweep c.h5", total=10)
    for t, n in [(10.0, 1), (59.0, 1), (61.0, 2), (100.0, 1), (130.0, 5)]:
        now[0] = t
        bar.advance(task, n)
    lines = out.getvalue().splitlines()
    # 61 s: 4 done in 61 s, 6 left at that rate -> 92 s; 100 s is within 60 s of it; 130 s completes
    assert lines == ["sweep c.h5: 4/10 trials, 0:01:01 elapsed, ~0:01:32 left", "sweep c.h5: 10/10 trials, 0:02:10 elapsed"]


def test_sim_starts_from_a_given_state_and_the_archive_replays_it(tmp_path):
    """--initial: the state travels in the archived configuration, so `hopper
    verify` replays the trial bit for bit; --opened starts it flowing."""
    import numpy as np

    from hopper.initial import InitialState

    data = np.load("archive/reference/trajectory_N30_flowing.npz")
    state = tmp_path / "state.npz"
    np.savez(state, position=data["position0"], radius=data["radius"], velocity=data["velocity0"])
    out = tmp_path / "given.h5"
    args = ["sim", "--preset", "weeks2017", "--initial", str(state), "--opened", "--half-width", "6", "--w-over-d", "1.5",
            "--g", "0.05", "--max-time", "50", "--workers", "1", "--out", str(out)]  # fmt: skip
    r = runner.invoke(app, args)
    assert r.exit_code == 0, r.output
    camp = open_archive(out)
    given = InitialState.decode(camp.config.protocol.initial_state)
    np.testing.assert_array_equal(given.position, data["position0"])
    assert camp.config.protocol.start_opened and camp.config.scene.n_particles == 30
    assert camp.trials["t_settle"][0] == 0.0  # no settling phase
    r = runner.invoke(app, ["verify", str(out)])
    assert r.exit_code == 0 and "identical trial 0" in r.output, r.output


@pytest.mark.parametrize(
    "arrays, message",
    [
        ({"position": [[0.0, 1.0, 2.0]], "radius": [1.0]}, "position must be (N, 2)"),
        ({"position": [[0.0, 1.0]], "radius": [-1.0]}, "every radius must be positive"),
        ({"radius": [1.0]}, "no 'position' array"),
    ],
)
def test_sim_refuses_a_bad_initial_state_in_one_line(tmp_path, arrays, message):
    import numpy as np

    state = tmp_path / "bad.npz"
    np.savez(state, **{k: np.asarray(v) for k, v in arrays.items()})
    r = runner.invoke(app, ["sim", "--initial", str(state), "--out", str(tmp_path / "x.h5")])
    assert r.exit_code == 2 and message in r.output and "Traceback" not in r.output, r.output
    assert not (tmp_path / "x.h5").exists()
