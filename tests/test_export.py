"""`hopper export`: a trial's frames to GSD (read back with gsd.hoomd) and extended
XYZ, and one-line errors without partial files."""

from __future__ import annotations

import shutil
from dataclasses import replace
from pathlib import Path

import gsd.hoomd
import h5py
import numpy as np
import pytest
from typer.testing import CliRunner

from hopper.archive import append_trials, open_archive
from hopper.cli.app import app
from hopper.config import Scene, SimConfig
from hopper.export import ExportError, export_trial
from hopper.outcomes import CLOGGED, DRAINED
from test_archive import PROVENANCE, SCHEMA_1_1_FRAMES, make_result, with_frames

runner = CliRunner()
N0 = 40
CONFIG = SimConfig(scene=Scene(n_particles=N0))


@pytest.fixture
def archive(tmp_path) -> Path:
    """Trial 0: clogged, 6 frames (particles leave frame by frame, NaN), an arch;
    trial 1: drained, no frames."""
    rng = np.random.default_rng(21)
    clog = with_frames(make_result(rng, 0, outcome=CLOGGED), rng, 6, CONFIG)
    assert len(clog.arch_ids) == 3
    path = tmp_path / "frames.h5"
    append_trials(path, CONFIG, [clog, make_result(rng, 1, outcome=DRAINED)], PROVENANCE)
    return path


def lines(result) -> list[str]:
    return [line for line in result.output.splitlines() if line.strip()]


def test_gsd_holds_every_frame_as_the_archive_does(archive, tmp_path):
    out = tmp_path / "t0.gsd"
    r = runner.invoke(app, ["export", str(archive), "--trial", "0", "--format", "gsd", "--out", str(out)])
    assert r.exit_code == 0, r.output
    assert "wrote" in r.output and "6 frames" in r.output
    c = open_archive(archive)
    positions, steps = c.frames(0)
    radii, times, arch = c.frame_radii(0), c.frame_times(0), c.arch_ids(0)
    with h5py.File(archive, "r") as f:
        edges = f["particles/trial_000000/box/edges"][...]
    with gsd.hoomd.open(str(out), "r") as trajectory:
        assert len(trajectory) == len(steps) == 6
        for frame, xy, step, time in zip(trajectory, positions, steps, times):
            present = np.flatnonzero(np.isfinite(xy).all(axis=1))
            assert frame.configuration.step == step and frame.configuration.dimensions == 2
            np.testing.assert_allclose(frame.configuration.box, [*edges, 0, 0, 0, 0], rtol=1e-6)
            assert frame.particles.N == len(present)
            np.testing.assert_array_equal(frame.log["particles/id"], present)
            np.testing.assert_array_equal(frame.particles.position[:, :2], xy[present])
            assert np.all(frame.particles.position[:, 2] == 0)
            np.testing.assert_allclose(frame.particles.diameter, 2 * radii[present], rtol=1e-6)
            assert frame.particles.types == ["disk", "arch"]
            np.testing.assert_array_equal(frame.particles.typeid, np.isin(present, arch).astype(int))
            assert frame.log["hopper/time"][0] == time
            # the box holds every disk
            half = np.array(edges) / 2
            assert np.all(np.abs(frame.particles.position[:, :2]) + frame.particles.diameter[:, None] / 2 <= half + 1e-4)
        assert trajectory[0].particles.N == N0 and trajectory[-1].particles.N < N0  # particles leave


def test_xyz_holds_every_frame_as_the_archive_does(archive, tmp_path):
    out = tmp_path / "t0.xyz"
    written = export_trial(archive, 0, out)  # the format from the suffix
    assert written.format == "xyz" and written.n_frames == 6
    c = open_archive(archive)
    positions, steps = c.frames(0)
    radii, times, arch = c.frame_radii(0), c.frame_times(0), c.arch_ids(0)
    text = out.read_text().splitlines()
    row = 0
    for xy, step, time in zip(positions, steps, times):
        present = np.flatnonzero(np.isfinite(xy).all(axis=1))
        assert int(text[row]) == len(present)
        comment = text[row + 1]
        assert "Properties=species:S:1:pos:R:3:radius:R:1:id:I:1" in comment and 'pbc="F F F"' in comment
        assert f"Step={step} " in comment and comment.endswith(f"Time={float(time)!r}")
        body = [line.split() for line in text[row + 2 : row + 2 + len(present)]]
        assert [int(b[5]) for b in body] == present.tolist()
        assert [b[0] for b in body] == ["arch" if i in arch else "disk" for i in present]
        got = np.array([[float(b[1]), float(b[2])] for b in body], dtype=np.float32)
        np.testing.assert_array_equal(got, xy[present])  # the float32 frames exactly
        np.testing.assert_array_equal([float(b[4]) for b in body], radii[present])
        assert all(b[3] == "0" for b in body)
        row += 2 + len(present)
    assert row == len(text)


def test_a_schema_1_1_archive_exports_too(tmp_path):
    path = tmp_path / "old.h5"
    shutil.copyfile(SCHEMA_1_1_FRAMES, path)
    out = tmp_path / "old.gsd"
    export_trial(path, 2, out, "gsd")
    positions, steps = open_archive(path).frames(2)
    with gsd.hoomd.open(str(out), "r") as trajectory:
        assert [f.configuration.step for f in trajectory] == steps.tolist()
        present = np.flatnonzero(np.isfinite(positions[0]).all(axis=1))
        np.testing.assert_array_equal(trajectory[0].particles.position[:, :2], positions[0][present])


@pytest.mark.parametrize(
    "args, message",
    [
        (["--trial", "1"], "trial 1 of {archive} holds no frames (trials with frames: 0)"),
        (["--trial", "7"], "trial 7 is not in {archive}: it holds 2 trial(s) (0 to 1)"),
        (["--trial", "-1"], "trial -1 is not in {archive}"),
        (["--trial", "0", "--format", "pdb"], "unknown format 'pdb'; choose one of: gsd, xyz"),
        (["--trial", "0", "--out", "{tmp}/t.dat"], "cannot tell the format from 't.dat'"),
        (["--trial", "0", "--out", "{tmp}/no/such/t.gsd"], "cannot write {tmp}/no/such/t.gsd: No such file or directory"),
        (["--trial", "0", "--out", "{tmp}/folder.gsd"], "cannot write {tmp}/folder.gsd: it is a folder"),
        (["--trial", "0", "--format", "xyz", "--out", "{tmp}/no/such/t.xyz"], "cannot write"),
    ],
)
def test_bad_requests_are_one_line_and_leave_no_file(archive, tmp_path, monkeypatch, args, message):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "folder.gsd").mkdir()
    before = sorted(p.name for p in tmp_path.iterdir())
    args = [a.replace("{tmp}", str(tmp_path)) for a in args]
    r = runner.invoke(app, ["export", str(archive), *args])
    assert r.exit_code == 2, r.output
    assert len(lines(r)) == 1 and "Traceback" not in r.output
    assert message.format(archive=archive, tmp=tmp_path) in " ".join(r.output.split()), r.output
    assert sorted(p.name for p in tmp_path.iterdir()) == before  # no partial or temporary file


def test_missing_archive_is_one_line(tmp_path):
    r = runner.invoke(app, ["export", str(tmp_path / "nope.h5"), "--trial", "0"])
    assert r.exit_code == 2 and len(lines(r)) == 1 and "no such archive" in r.output


def test_export_without_gsd_says_what_to_install(archive, tmp_path, monkeypatch):
    import sys

    monkeypatch.setitem(sys.modules, "gsd", None)
    monkeypatch.setitem(sys.modules, "gsd.hoomd", None)
    with pytest.raises(ExportError, match="needs the gsd package"):
        export_trial(archive, 0, tmp_path / "t.gsd")
    assert list(tmp_path.glob("t.gsd*")) == []


def test_sim_then_export_end_to_end(tmp_path, monkeypatch):
    """A real run: `hopper sim --save-every`, then `hopper export` with the default
    name; particles only leave, every disk stays in the box."""
    monkeypatch.chdir(tmp_path)
    tiny = [
        "--particles",
        "30",
        "--g",
        "0.05",
        "--half-width",
        "8",
        "--solver",
        "lagged",
        "--workers",
        "1",
        "--w-over-d",
        "3.0",
        "--save-every",
        "500",
        "--out",
        "run.h5",
    ]
    assert runner.invoke(app, ["sim", *tiny]).exit_code == 0
    r = runner.invoke(app, ["export", "run.h5", "--trial", "0"])
    assert r.exit_code == 0, r.output
    c = open_archive("run.h5")
    with gsd.hoomd.open("run_trial0.gsd", "r") as trajectory:
        assert len(trajectory) == c.trials["n_frames"][0] > 1
        counts = [f.particles.N for f in trajectory]
        assert counts[0] == 30 and all(a >= b for a, b in zip(counts, counts[1:]))
        for f in trajectory:
            half = np.array(f.configuration.box[:2]) / 2
            assert np.all(np.abs(f.particles.position[:, :2]) + f.particles.diameter[:, None] / 2 <= half + 1e-4)
            ids = f.log["particles/id"]
            assert np.all(np.diff(ids) > 0)  # id order, each particle once
            r_of = dict(zip(ids.tolist(), f.particles.diameter / 2))
            np.testing.assert_allclose([r_of[i] for i in ids], c.frame_radii(0)[ids], rtol=1e-6)


def test_a_trial_without_an_arch_is_all_disks(tmp_path):
    rng = np.random.default_rng(3)
    r = with_frames(make_result(rng, 0, outcome=DRAINED), rng, 2, CONFIG)
    r = replace(r, arch_ids=np.zeros(0, np.int32))
    path = tmp_path / "a.h5"
    append_trials(path, CONFIG, [r], PROVENANCE)
    export_trial(path, 0, tmp_path / "a.gsd")
    with gsd.hoomd.open(str(tmp_path / "a.gsd"), "r") as trajectory:
        assert all(np.all(f.particles.typeid == 0) for f in trajectory)
