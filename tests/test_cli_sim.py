"""`hopper sim` / `hopper info` / `hopper bench` through Typer's CliRunner, on tiny scenes."""

import json

import pytest
from typer.testing import CliRunner

from hopper.archive import open_archive
from hopper.cli.app import app
from hopper.seeds import OFFSET_DERIVATION, SEED_DERIVATION, trial_seed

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
    seeds = [trial_seed(0, 0.6, 0.05, k) for k in range(3)]  # the sweep's derivation, campaign seed 0
    assert sorted(camp.trials["seed"]) == seeds[:2]
    assert set(camp.trials["outcome"].astype(str)) <= {"clogged", "drained", "timeout"}
    assert camp.provenance["device"] == "cpu"
    assert camp.provenance["seed_derivation"] == SEED_DERIVATION and camp.provenance["sweep_campaign_seed"] == 0
    # appending continues after the seeds already there
    r = runner.invoke(app, ["sim", *TINY, "--w-over-d", "0.6", "--trials", "1", "--out", str(out)])
    assert r.exit_code == 0, r.output
    assert sorted(open_archive(out).trials["seed"]) == seeds
    assert not (tmp_path / "c.h5.shards").exists()
    r = runner.invoke(app, ["info", str(out)])
    assert r.exit_code == 0, r.output
    assert "0.6" in r.output


def test_sim_is_a_one_point_sweep_of_the_same_trials(tmp_path):
    """`hopper sim --trials 2` and `hopper sweep` of its condition with 2 trials
    archive the same trials, bit for bit; `--resume` makes --trials the total."""
    from test_sweep import by_key

    sim, sweep = tmp_path / "sim.h5", tmp_path / "sweep.h5"
    assert runner.invoke(app, ["sim", *TINY, "-w", "2.0", "--trials", "1", "--seed", "4", "--out", str(sim)]).exit_code == 0
    r = runner.invoke(app, ["sim", *TINY, "-w", "2.0", "--trials", "2", "--resume", "--out", str(sim)])
    assert r.exit_code == 0 and "1 trials appended" in r.output, r.output  # k = 1 only; the campaign seed is the archive's
    r = runner.invoke(app, ["sweep", *TINY, "-w", "2.0", "-g", "0.05", "--trials", "2", "--seed", "4", "--out", str(sweep)])
    assert r.exit_code == 0, r.output
    assert by_key(sim) == by_key(sweep)
    r = runner.invoke(app, ["sim", *TINY, "-w", "2.0", "--resume", "--trials", "2", "--out", str(sim)])
    assert r.exit_code == 0 and "0 trials appended" in r.output, r.output
    # a sweep resumed on the sim's archive finds its trials done
    r = runner.invoke(app, ["sweep", *TINY, "-w", "2.0", "-g", "0.05", "--trials", "2", "--seed", "4", "--out", str(sim),
                            "--resume"], env={"COLUMNS": "400"})  # fmt: skip
    assert r.exit_code == 0 and "2 of 2 planned trials (0 run now)" in r.output, r.output
    # another campaign seed would start a second seed sequence in the archive
    r = runner.invoke(app, ["sim", *TINY, "-w", "2.0", "--seed", "5", "--out", str(sim)], env={"COLUMNS": "1000"})
    assert r.exit_code == 2 and "holds the trials of campaign seed 4; --seed 5 would start another" in r.output, r.output


def test_an_archive_of_seed_plus_k_keeps_its_scheme_and_replays(tmp_path):
    """An archive whose trials have seeds 0, 1 and no recorded derivation (made
    with seed = --seed + k): `hopper verify` replays it from the stored seeds, and
    `hopper sim` appends to it with the same scheme (the next free seed + k, any
    --seed), recording it."""
    from hopper.campaign import run_campaign
    from hopper.cli.sim import build_config
    from hopper.engine import TrialSpec

    out = tmp_path / "old.h5"
    cfg = build_config("paper", 30, 0.6, 0.05, None, "lagged", None, None, None, None, 8.0)
    run_campaign(cfg, [TrialSpec(0.6, 0.05, k) for k in (0, 1)], archive_path=out,
                 provenance_info={"command_line": "hopper sim --trials 2"})  # fmt: skip
    assert all("seed_derivation" not in a for a in open_archive(out).appends)
    r = runner.invoke(app, ["verify", str(out)])
    assert r.exit_code == 0 and "verified: all 2 trials" in r.output, r.output
    assert runner.invoke(app, ["sim", *TINY, "-w", "0.6", "--out", str(out)]).exit_code == 0
    assert runner.invoke(app, ["sim", *TINY, "-w", "0.6", "--seed", "10", "--out", str(out)]).exit_code == 0
    camp = open_archive(out)
    assert sorted(camp.trials["seed"]) == [0, 1, 2, 10]
    assert [camp.appends[a].get("seed_derivation") for a in camp.trials["append_index"][-2:]] == [OFFSET_DERIVATION] * 2
    r = runner.invoke(app, ["verify", str(out), "-k", "-1"])
    assert r.exit_code == 0, r.output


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
    r = runner.invoke(
        app, ["bench", "speed", "--particles", "100", "--solvers", "lagged", "--steps", "20", "--out", str(tmp_path)]
    )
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
    limits = {
        i: explicit_dt_limit(replace(cfg, numerics=replace(cfg.numerics, integrator=i)))
        for i in ("euler", "heun", "rk4", "implicit")
    }
    assert limits["euler"] == pytest.approx(2.0 * 0.7**3) and limits["heun"] == limits["euler"]
    assert limits["rk4"] == pytest.approx(2.785293563405282 * 0.7**3)
    assert limits["implicit"] == float("inf")
    r = runner.invoke(
        app, ["sim", *TINY, "--w-over-d", "3", "--dt", "1.0", "--integrator", "rk4", "--out", str(tmp_path / "w.h5")]
    )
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
