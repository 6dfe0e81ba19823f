"""Frames as H5MD 1.1 time series: a tiny `hopper sim --save-every` run, read back
as a time-dependent element with pyh5md and with h5py alone (docs/archive.md)."""

from __future__ import annotations

import h5py
import numpy as np
import pyh5md
import pytest
from typer.testing import CliRunner

from hopper.archive import open_archive
from hopper.cli.app import app

SAVE_EVERY = 200
TINY = [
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
    "--trials",
    "2",
    "--save-every",
    str(SAVE_EVERY),
]


@pytest.fixture(scope="module")
def archive(tmp_path_factory):
    """Two trials of 30 particles that drain, frames every 200 steps."""
    path = tmp_path_factory.mktemp("h5md") / "frames.h5"
    r = CliRunner().invoke(app, ["sim", *TINY, "--out", str(path)])
    assert r.exit_code == 0, r.output
    return path


def test_pyh5md_reads_each_trial_as_a_time_dependent_element(archive):
    c = open_archive(archive)
    dt = c.config.numerics.dt
    with pyh5md.File(str(archive), "r") as f:
        assert list(f["h5md"].attrs["version"]) == [1, 1]
        for k in range(c.n_trials):
            group = f.particles_group(f"trial_{k:06d}")
            position = pyh5md.element(group, "position")
            assert position.element_type == "TimeElement"
            n_frames = int(c.trials["n_frames"][k])
            assert n_frames == int(c.trials["steps"][k]) // SAVE_EVERY > 1
            assert position.value.shape == (n_frames, 30, 2)
            steps = position.step[...]
            np.testing.assert_array_equal(steps, SAVE_EVERY * np.arange(1, n_frames + 1))
            np.testing.assert_allclose(position.time[...], steps * dt, rtol=1e-15)
            # the same frames as hopper's own reader
            positions, archived_steps = c.frames(k)
            np.testing.assert_array_equal(position.value[...], positions)
            np.testing.assert_array_equal(steps, archived_steps)
            box = group["box"]
            assert box.attrs["dimension"] == 2
            assert [b.decode() for b in box.attrs["boundary"]] == ["none", "none"]
            radius = pyh5md.element(group, "radius")
            assert radius.element_type == "FixedElement" and radius.shape == (30,)


def test_frames_with_h5py_alone_follow_the_flow(archive):
    """The docs/archive.md recipe: the frames show a pile that falls and drains
    through the exit, every disk inside the box."""
    with h5py.File(archive, "r") as f:
        t = {name: ds[...] for name, ds in f["trials"].items()}
        assert tuple(f["hopper"].attrs["schema_version"]) == (1, 3)
        for k in range(len(t["seed"])):
            assert t["trajectory_frames"][k] > 0 and t["n_frames"][k] == 0  # on disk: not the 1.1 layout
            g = f[f"particles/trial_{k:06d}"]
            assert g.attrs["trial"] == k and g.attrs["seed"] == t["seed"][k]
            value, time = g["position/value"][...], g["position/time"][...]
            radii, (lx, ly) = g["radius"][...], g["box/edges"][...]
            assert np.all(np.diff(time) > 0)
            assert np.isfinite(value[0]).all()  # every particle is there at the first frame
            finite = np.isfinite(value).all(axis=2)
            assert np.all(np.abs(value[..., 0])[finite] + np.broadcast_to(radii, finite.shape)[finite] <= lx / 2 + 1e-9)
            assert np.all(np.abs(value[..., 1])[finite] + np.broadcast_to(radii, finite.shape)[finite] <= ly / 2 + 1e-9)
            # the trials drained: by the last frame most particles have left the computation
            assert t["outcome"][k] == b"drained"
            assert finite[-1].sum() < 30 // 2 < finite[0].sum()
            # and those still there at the last frame are lower than the pile's start, on average
            assert np.nanmean(value[-1, :, 1]) < np.mean(value[0, :, 1])
