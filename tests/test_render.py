"""Pictures and movies (`hopper.render`) and the `hopper show` command."""

from __future__ import annotations

import math

import numpy as np
import pytest
import typer
from matplotlib import animation
from matplotlib.collections import LineCollection
from matplotlib.colors import to_rgb
from matplotlib.figure import Figure
from PIL import Image, ImageSequence
from typer.testing import CliRunner

from hopper.archive import append_trials, open_archive
from hopper.arch import arch_indices, contact_forces, find_arch
from hopper.cli.show import NO_FRAMES, register, show_trial
from hopper.config import Scene, SimConfig
from hopper.outcomes import CLOGGED, DRAINED, TrialResult
from hopper.render import ARCH_FACE, draw_trial, render_movie, save_trial_picture
from hopper.scene import HopperGeometry

W_OVER_D = 1.5
GEOMETRY = HopperGeometry.from_scene(Scene(w_over_d=W_OVER_D))


def clogged_state() -> tuple[np.ndarray, np.ndarray]:
    """A three-disk arch over an exit of w/d = 1.5 with three disks resting on it:
    positions (6, 2) [<R>], radii (6,)."""
    g = GEOMETRY
    s, c = math.sin(g.angle_rad), math.cos(g.angle_rad)
    left = g.left_corner + 0.3 * np.array([-c, s]) + 0.95 * g.left_normal
    middle = np.array([0.0, left[1] + math.sqrt(1.95**2 - left[0] ** 2)])
    top = middle + [0.0, 1.95]
    x = np.array([left, middle, left * [-1.0, 1.0], top, top + [-1.95, 0.3], top + [1.95, 0.3]])
    return x, np.ones(len(x))


def arch_colour_pixels(png) -> int:
    rgb = np.asarray(Image.open(png).convert("RGB"), dtype=float) / 255.0
    return int((np.abs(rgb - np.array(to_rgb(ARCH_FACE))).max(axis=2) < 0.04).sum())


def test_picture_png_and_pdf_show_the_arch(tmp_path):
    x, r = clogged_state()
    arch = arch_indices(x, r, GEOMETRY)
    assert len(arch) == 3
    png, pdf = save_trial_picture(tmp_path / "trial.png", GEOMETRY, x, r, arch, title="test")
    assert png.exists() and pdf.read_bytes().startswith(b"%PDF")
    assert arch_colour_pixels(png) > 2000  # three bold discs in the close-up
    plain, _ = save_trial_picture(tmp_path / "plain.png", GEOMETRY, x, r, None)
    assert arch_colour_pixels(plain) == 0


def test_force_lines_are_as_wide_as_the_force():
    x, r = clogged_state()
    c = contact_forces(x, r, GEOMETRY)
    ax = Figure().subplots()
    biggest = draw_trial(ax, GEOMETRY, x, r, forces=True, max_force_width=5.0)
    magnitudes = np.concatenate([c.pair_force, c.wall_force])
    assert biggest == pytest.approx(magnitudes.max())
    (lines,) = [col for col in ax.collections if isinstance(col, LineCollection)]
    assert np.asarray(lines.get_linewidths()) == pytest.approx(5.0 * magnitudes / magnitudes.max())
    assert len(lines.get_segments()) == len(c.pairs) + len(c.wall_disk)
    bare = Figure().subplots()
    assert draw_trial(bare, GEOMETRY, x, r, forces=False) == 0.0
    assert not any(isinstance(col, LineCollection) for col in bare.collections)


def test_picture_of_an_empty_hopper(tmp_path):
    png, _ = save_trial_picture(tmp_path / "empty.png", GEOMETRY, np.zeros((0, 2)), np.zeros(0))
    assert png.exists()


def falling_frames(n_frames: int = 6) -> tuple[list[np.ndarray], np.ndarray]:
    x, r = clogged_state()
    frames = []
    for k in range(n_frames):
        f = x + [0.0, 10.0 - 2.0 * k]
        if k >= 3:
            f[0] = np.nan  # particle 0 has left
        frames.append(f)
    return frames, r


def test_render_movie_writes_a_gif_with_every_frame(tmp_path):
    frames, r = falling_frames()
    path = render_movie(frames, r, GEOMETRY, tmp_path / "movie.gif", fps=5)
    with Image.open(path) as gif:
        assert gif.format == "GIF"
        assert sum(1 for _ in ImageSequence.Iterator(gif)) == len(frames)


def test_render_movie_refuses_bad_input(tmp_path):
    frames, r = falling_frames()
    with pytest.raises(ValueError, match="no frames"):
        render_movie([], r, GEOMETRY, tmp_path / "m.gif")
    with pytest.raises(ValueError, match="frame 1 has shape"):
        render_movie([frames[0], frames[1][:-1]], r, GEOMETRY, tmp_path / "m.gif")
    with pytest.raises(ValueError, match="unknown movie format"):
        render_movie(frames, r, GEOMETRY, tmp_path / "m.avi")
    if not animation.writers.is_available("ffmpeg"):
        with pytest.raises(RuntimeError, match="ffmpeg"):
            render_movie(frames, r, GEOMETRY, tmp_path / "m.mp4")


# -- hopper show -------------------------------------------------------------------------

N0 = 10
CONFIG = SimConfig(scene=Scene(n_particles=N0, w_over_d=W_OVER_D))


def result(seed: int, outcome: str, store_arch: bool = True) -> TrialResult:
    x, r = clogged_state() if outcome == CLOGGED else (np.zeros((0, 2)), np.zeros(0))
    ids = np.arange(N0 - len(x), N0, dtype=np.int32)
    exit_times = np.full(N0, np.nan)
    exit_times[: N0 - len(x)] = np.arange(N0 - len(x), dtype=float)
    arch = find_arch(x, r, ids, GEOMETRY) if store_arch else np.zeros(0, np.int32)
    return TrialResult(
        seed=seed, w_over_d=W_OVER_D, g=1e-2, n_particles=N0, outcome=outcome, n_remaining=len(x),
        n_exited=N0 - len(x), t_end=100.0, t_settle=10.0, steps=1000, force_evals=4000, cg_iters=0,
        wall_time=1.0, exit_times=exit_times, final_ids=ids, final_positions=x, final_radii=r, arch_ids=arch,
    )  # fmt: skip


@pytest.fixture
def campaign_file(tmp_path):
    path = tmp_path / "camp.h5"
    results = [result(0, CLOGGED), result(1, DRAINED), result(2, CLOGGED, store_arch=False)]
    append_trials(path, CONFIG, results, {"package_version": "test"})
    return path


def cli() -> typer.Typer:
    app = typer.Typer()

    @app.callback()
    def main() -> None:
        """Test app."""

    register(app)
    return app


def test_show_writes_png_and_pdf(campaign_file, tmp_path):
    out = tmp_path / "pic.png"
    res = CliRunner().invoke(cli(), ["show", str(campaign_file), "--trial", "0", "--out", str(out)])
    assert res.exit_code == 0, res.output
    assert out.exists() and out.with_suffix(".pdf").exists()
    assert "wrote" in res.output


def test_show_default_output_name(campaign_file, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    res = CliRunner().invoke(cli(), ["show", str(campaign_file), "-k", "1", "--no-forces"])
    assert res.exit_code == 0, res.output
    assert (tmp_path / "camp_trial1.png").exists() and (tmp_path / "camp_trial1.pdf").exists()


@pytest.mark.parametrize(
    "args, message",
    [
        (["--trial", "3"], "trial 3 is out of range"),
        (["--trial", "-1"], "trial -1 is out of range"),
        (["--trial", "0", "--movie"], NO_FRAMES),
    ],
)
def test_show_errors_are_one_line(campaign_file, args, message):
    res = CliRunner().invoke(cli(), ["show", str(campaign_file), *args])
    assert res.exit_code == 2
    assert message in res.output
    assert "Traceback" not in res.output


def test_show_missing_archive(tmp_path):
    res = CliRunner().invoke(cli(), ["show", str(tmp_path / "nope.h5"), "--trial", "0"])
    assert res.exit_code == 2
    assert "no such archive" in res.output


def test_show_uses_the_stored_arch_and_finds_a_missing_one(campaign_file, tmp_path, monkeypatch):
    drawn = []
    monkeypatch.setattr("hopper.render.save_trial_picture", lambda *args: drawn.append(args) or (args[0], args[0]))
    campaign = open_archive(campaign_file)
    for k in (0, 2):
        show_trial(campaign, k, tmp_path / f"t{k}.png")
    stored, found = drawn
    assert stored[4].tolist() == [0, 1, 2] and found[4].tolist() == [0, 1, 2]
    assert "arch found now" not in stored[5] and "arch found now" in found[5]


# -- movies: the fast renderer -------------------------------------------------------------


def test_movie_discs_cover_their_area():
    """A painted disc darkens as many pixels as its area: the sum over pixels of
    the blended coverage is pi (R px)^2 (the analytic area) to within one pixel
    (antialiasing by the distance of pixel centres), for radii from 2 to 12 pixels
    and an off-grid centre."""
    from hopper.render import _DiscPainter, _MovieScene

    frames, r = falling_frames(1)
    scene = _MovieScene(GEOMETRY, frames[0], "", 80)
    black = _DiscPainter(scene, "black", "black", edge_px=1.0)
    top, bottom, left, right = scene.clip
    centre = np.array([[0.31, 5.17]])
    for radius_px in (2.0, 5.5, 12.0):
        image = np.full_like(scene.background, 255)
        black.paint(image, centre, np.array([radius_px / scene.px_per_unit]))
        coverage = 1.0 - image[top:bottom, left:right, 0].astype(float) / 255.0
        assert coverage.sum() == pytest.approx(math.pi * radius_px**2, abs=1.0)
        # centred where the data-to-pixel map puts it
        rows, cols = np.nonzero(coverage > 0.5)
        assert cols.mean() + left + 0.5 == pytest.approx(scene.col_of(0.31), abs=0.2)
        assert rows.mean() + top + 0.5 == pytest.approx(scene.row_of(5.17), abs=0.2)


def test_movie_discs_are_clipped_to_the_axes():
    from hopper.render import _DiscPainter, _MovieScene

    frames, r = falling_frames(1)
    scene = _MovieScene(GEOMETRY, frames[0], "", 80)
    image = scene.background.copy()
    far = np.array([[500.0, 500.0], [-500.0, -3.0]])  # outside the axes
    _DiscPainter(scene, "black", "black", 1.0).paint(image, far, np.array([3.0, 3.0]))
    assert np.array_equal(image, scene.background)


def arch_frames(n_frames: int = 8):
    """Frames of the six-disk clog falling into place; rows 0-2 are the arch."""
    x, r = clogged_state()
    frames = np.stack([x + [0.0, 3.0 * max(0, 4 - k)] for k in range(n_frames)])
    return frames, r, arch_indices(x, r, GEOMETRY)


def gif_frames(path) -> list[np.ndarray]:
    with Image.open(path) as gif:
        return [np.asarray(f.convert("RGB"), dtype=float) / 255.0 for f in ImageSequence.Iterator(gif)]


def arch_pixels(rgb: np.ndarray) -> int:
    return int((np.abs(rgb - np.array(to_rgb(ARCH_FACE))).max(axis=2) < 0.06).sum())


def test_movie_highlights_the_arch_from_arch_from_on(tmp_path):
    frames, r, arch = arch_frames()
    done = []
    path = render_movie(
        frames, r, GEOMETRY, tmp_path / "clog.gif", fps=10, arch_idx=arch, arch_from=5, progress=lambda k, n: done.append((k, n))
    )
    assert done == [(k, len(frames)) for k in range(1, len(frames) + 1)]
    shown = gif_frames(path)
    assert len(shown) == len(frames)
    counts = [arch_pixels(f) for f in shown]
    assert all(c == 0 for c in counts[:5]) and all(c > 50 for c in counts[5:]), counts
    with Image.open(path) as gif:
        assert gif.info["duration"] == 100  # ms at 10 fps
    # the arch's default: the last frame only
    counts = [arch_pixels(f) for f in gif_frames(render_movie(frames, r, GEOMETRY, tmp_path / "d.gif", arch_idx=arch))]
    assert counts[-1] > 50 and max(counts[:-1]) == 0


def test_movie_without_arch_has_no_arch_colour(tmp_path):
    frames, r, _ = arch_frames(4)
    assert max(arch_pixels(f) for f in gif_frames(render_movie(frames, r, GEOMETRY, tmp_path / "m.gif"))) == 0


def test_movie_is_written_whole_or_not_at_all(tmp_path):
    frames, r, _ = arch_frames(4)

    def interrupted(k, n):
        if k == 2:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        render_movie(frames, r, GEOMETRY, tmp_path / "m.gif", progress=interrupted)
    assert list(tmp_path.iterdir()) == []


def test_movie_refuses_bad_arch_and_fps(tmp_path):
    frames, r, arch = arch_frames(4)
    with pytest.raises(ValueError, match="fps must be positive"):
        render_movie(frames, r, GEOMETRY, tmp_path / "m.gif", fps=0)
    with pytest.raises(ValueError, match="arch rows"):
        render_movie(frames, r, GEOMETRY, tmp_path / "m.gif", arch_idx=[len(r)])
    with pytest.raises(ValueError, match="arch_from"):
        render_movie(frames, r, GEOMETRY, tmp_path / "m.gif", arch_idx=arch, arch_from=4)
    assert list(tmp_path.iterdir()) == []


def test_bench_movie_times_the_renderer(tmp_path):
    from hopper.render import bench_movie, synthetic_movie_frames

    frames, r, geometry, arch, arch_from = synthetic_movie_frames(60, 10)
    assert frames.shape == (10, 60, 2) and np.isnan(frames[arch_from - 1]).any(axis=1).sum() == 15
    assert np.isfinite(frames[:, arch]).all()
    row = bench_movie(tmp_path, n_particles=60, n_frames=10)
    assert row["n_frames"] == 10 and row["wall_s"] > 0 and row["bytes"] == (tmp_path / "bench_movie.gif").stat().st_size
    assert len(gif_frames(tmp_path / "bench_movie.gif")) == 10
