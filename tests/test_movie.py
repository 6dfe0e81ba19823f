"""Movies end to end: `hopper sim --save-every N` stores frames, `hopper show --movie`
animates them (CliRunner on the real app, tiny scenes on the CPU)."""

from __future__ import annotations

import numpy as np
import pytest
from PIL import Image, ImageSequence
from typer.testing import CliRunner

from hopper.archive import open_archive
from hopper.campaign import run_campaign
from hopper.cli.app import app
from hopper.cli.show import NO_FRAMES
from hopper.engine import TrialSpec
from hopper.outcomes import TrialResult
from hopper.scene import initial_state

runner = CliRunner()
TINY = ["--particles", "30", "--g", "0.05", "--half-width", "8", "--solver", "lagged", "--workers", "1", "--w-over-d", "3.0"]


def error_lines(result) -> list[str]:
    return [line for line in result.output.splitlines() if line.strip()]


@pytest.fixture(scope="module")
def with_frames(tmp_path_factory):
    """An archive of one trial with frames every 200 steps."""
    path = tmp_path_factory.mktemp("movie") / "X.h5"
    r = runner.invoke(app, ["sim", *TINY, "--save-every", "200", "--out", str(path)])
    assert r.exit_code == 0, r.output
    return path


def test_sim_stores_frames(with_frames):
    c = open_archive(with_frames)
    assert c.schema_version == (1, 3)
    positions, steps = c.frames(0)
    n_frames = int(c.trials["n_frames"][0])
    assert n_frames == int(c.trials["steps"][0]) // 200 > 1
    assert positions.shape == (n_frames, 30, 2) and positions.dtype == np.float32
    np.testing.assert_array_equal(steps, 200 * np.arange(1, n_frames + 1))
    # every particle is in the first frame; those that left the computation are NaN later
    assert np.isfinite(positions[0]).all()
    gone = np.isnan(positions[-1]).any(axis=1)
    assert np.isnan(positions[-1][gone]).all()
    # the radii stored with the frames are the trial's (drawn from its seed), every particle id
    cfg = c.config_of(0)
    np.testing.assert_array_equal(c.frame_radii(0), initial_state(cfg.scene, cfg.protocol.floor_y, int(c.trials["seed"][0]))[1])
    ids, _, radii = c.final_state(0)
    np.testing.assert_array_equal(c.frame_radii(0)[ids], radii)


def test_show_movie_writes_a_gif_with_every_stored_frame(with_frames, tmp_path):
    out = tmp_path / "m.gif"
    r = runner.invoke(app, ["show", str(with_frames), "--trial", "0", "--movie", "--out", str(out)])
    assert r.exit_code == 0, r.output
    assert "wrote" in r.output and out.exists()
    n_frames = int(open_archive(with_frames).trials["n_frames"][0])
    with Image.open(out) as gif:
        assert gif.format == "GIF"
        assert gif.n_frames == n_frames
        first, last = (np.asarray(f.convert("L"), dtype=float) for f in (gif, ImageSequence.all_frames(gif)[-1]))
    # particles were drawn (grey discs on white) and they moved between the first and last frames
    assert (np.abs(first - 217) < 12).mean() > 0.05
    assert np.abs(first - last).mean() > 1.0


@pytest.mark.slow
def test_show_movie_default_name(with_frames, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    r = runner.invoke(app, ["show", str(with_frames), "-k", "0", "--movie"])
    assert r.exit_code == 0, r.output
    assert (tmp_path / "X_trial0.gif").exists()


def test_show_movie_without_frames_is_one_line(tmp_path):
    path = tmp_path / "plain.h5"
    r = runner.invoke(app, ["sim", *TINY, "--out", str(path)])
    assert r.exit_code == 0, r.output
    assert open_archive(path).trials["n_frames"].tolist() == [0]
    r = runner.invoke(app, ["show", str(path), "--trial", "0", "--movie", "--out", str(tmp_path / "m.gif")])
    assert r.exit_code != 0
    lines = error_lines(r)
    assert len(lines) == 1 and NO_FRAMES in lines[0], r.output
    assert not (tmp_path / "m.gif").exists()


def test_show_movie_of_a_trial_without_frames_names_those_with(with_frames, tmp_path):
    path = tmp_path / "mixed.h5"
    path.write_bytes(with_frames.read_bytes())
    r = runner.invoke(app, ["sim", *TINY, "--out", str(path)])  # trial 1 (the next seed): no frames
    assert r.exit_code == 0, r.output
    r = runner.invoke(app, ["show", str(path), "--trial", "1", "--movie"])
    assert r.exit_code != 0
    lines = error_lines(r)
    assert len(lines) == 1 and "trial 1" in lines[0] and "trials with frames: 0" in lines[0], r.output


def test_show_movie_bad_suffix_is_one_line(with_frames, tmp_path):
    r = runner.invoke(app, ["show", str(with_frames), "--trial", "0", "--movie", "--out", str(tmp_path / "m.avi")])
    assert r.exit_code != 0
    lines = error_lines(r)
    assert len(lines) == 1 and "unknown movie format" in lines[0], r.output


def test_sim_refuses_a_bad_save_every(tmp_path):
    r = runner.invoke(app, ["sim", *TINY, "--save-every", "0", "--out", str(tmp_path / "c.h5")])
    assert r.exit_code != 0
    lines = error_lines(r)
    assert len(lines) == 1 and "--save-every must be a positive number of steps" in lines[0], r.output
    assert not (tmp_path / "c.h5").exists()


def test_worker_processes_pass_save_every_through(tmp_path):
    """The worker-process path of run_campaign saves frames too."""
    from hopper.cli.sim import build_config

    cfg = build_config("paper", 30, 3.0, 0.05, None, "lagged", None, None, None, None, 8.0)
    path = tmp_path / "pool.h5"
    specs = [TrialSpec(3.0, 0.05, s) for s in (0, 1)]
    summary = run_campaign(cfg, specs, "cpu", workers=2, archive_path=path, provenance_info={"test": 1}, save_every=500)
    assert len(summary.results) == 2
    c = open_archive(path)
    for k in range(2):
        assert c.trials["n_frames"][k] == c.trials["steps"][k] // 500 > 0
        positions, steps = c.frames(k)
        assert positions.shape == (len(steps), 30, 2)


# -- a clogged trial with frames, made without simulating: --fps, --stride, the arch --------

N_CLOG = 10
CLOG_CONFIG_W = 1.5


def clogged_result_with_frames() -> "TrialResult":
    """Trial seed 0 of N_CLOG particles: particles 0-3 leave at t = 5, 10, 20 and 40
    after opening (t_settle = 30, dt = 0.1, a frame every 100 steps: t = -20 ... 90),
    6 stay, ids 4-6 the stored arch."""
    from hopper.config import Scene, SimConfig
    from hopper.outcomes import CLOGGED, TrialResult

    cfg = SimConfig(scene=Scene(n_particles=N_CLOG, w_over_d=CLOG_CONFIG_W))
    _, radii = initial_state(cfg.scene, cfg.protocol.floor_y, 0)
    steps = 100 * np.arange(1, 13)
    after_opening = steps * cfg.numerics.dt - 30.0
    exits = np.full(N_CLOG, np.nan)
    exits[:4] = [5.0, 10.0, 20.0, 40.0]
    rest = np.array([[-1.2, 1.0], [0.0, 1.6], [1.2, 1.0], [0.0, 3.6], [-2.0, 3.8], [2.0, 3.8]])
    frames = np.empty((len(steps), N_CLOG, 2), dtype=np.float32)
    for k, t in enumerate(after_opening):
        drop = max(0.0, 40.0 - t) * 0.2
        frames[k, 4:] = rest + [0.0, drop]
        frames[k, :4] = [[0.0, 8.0 + drop - 1.5 * j] for j in range(4)]
        frames[k, :4][exits[:4] <= t] = np.nan
    return cfg, TrialResult(
        seed=0, w_over_d=CLOG_CONFIG_W, g=1e-2, n_particles=N_CLOG, outcome=CLOGGED, n_remaining=6, n_exited=4,
        t_end=90.0, t_settle=30.0, steps=int(steps[-1]), force_evals=4, cg_iters=0, wall_time=1.0, exit_times=exits,
        final_ids=np.arange(4, N_CLOG, dtype=np.int32), final_positions=rest, final_radii=radii[4:],
        arch_ids=np.array([4, 5, 6], dtype=np.int32), frames=frames, frame_steps=steps,
    )  # fmt: skip


@pytest.fixture(scope="module")
def clogged_with_frames(tmp_path_factory):
    from hopper.archive import append_trials

    cfg, result = clogged_result_with_frames()
    path = tmp_path_factory.mktemp("clog") / "C.h5"
    append_trials(path, cfg, [result], {"command_line": "test"})
    return path


def arch_pixel_counts(path) -> list[int]:
    from matplotlib.colors import to_rgb

    from hopper.render import ARCH_FACE

    with Image.open(path) as gif:
        frames = [np.asarray(f.convert("RGB"), dtype=float) / 255.0 for f in ImageSequence.Iterator(gif)]
    return [int((np.abs(f - np.array(to_rgb(ARCH_FACE))).max(axis=2) < 0.06).sum()) for f in frames]


def test_show_movie_fps_stride_and_the_arch_from_the_last_exit(clogged_with_frames, tmp_path):
    out = tmp_path / "clog.gif"
    r = runner.invoke(app, ["show", str(clogged_with_frames), "-k", "0", "--movie", "--stride", "5", "--fps", "4",
                            "--out", str(out)])  # fmt: skip
    assert r.exit_code == 0, r.output
    with Image.open(out) as gif:
        assert gif.info["duration"] == 250
    # stored frames 0, 5, 10 and the last (11): t = -20, 30, 80, 90 after opening; the last
    # particle left at t = 40, so the arch shows from the third movie frame on
    counts = arch_pixel_counts(out)
    assert len(counts) == 4
    assert counts[:2] == [0, 0] and min(counts[2:]) > 30, counts
    r = runner.invoke(app, ["show", str(clogged_with_frames), "-k", "0", "--movie", "--out", str(tmp_path / "all.gif")])
    assert r.exit_code == 0, r.output
    counts = arch_pixel_counts(tmp_path / "all.gif")
    assert len(counts) == 12 and [c > 30 for c in counts] == [False] * 6 + [True] * 6, counts


@pytest.mark.parametrize(
    "args, message",
    [(["--fps", "0"], "--fps must be a positive number"), (["--stride", "0"], "--stride must be a positive integer")],
)
def test_show_movie_bad_fps_or_stride_is_one_line(clogged_with_frames, tmp_path, args, message):
    r = runner.invoke(app, ["show", str(clogged_with_frames), "-k", "0", "--movie", *args, "--out", str(tmp_path / "m.gif")])
    assert r.exit_code == 2
    lines = error_lines(r)
    assert len(lines) == 1 and message in lines[0], r.output
    assert not (tmp_path / "m.gif").exists()
