"""The campaign archive: round trip, append rules, validation, corruption, crashes, `hopper info`."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from dataclasses import replace

import h5py
import numpy as np
import pytest
import typer
from typer.testing import CliRunner

import hopper.archive as archive
from hopper.archive import (
    CERTIFICATE_COLUMNS,
    FRAME_COLUMNS,
    INDEX_COLUMNS,
    SCHEMA_VERSION,
    TRAJECTORY_COLUMNS,
    TRIAL_COLUMNS,
    ArchiveError,
    append_trials,
    group_by_configuration,
    load_trials,
    open_archive,
    tuning_provenance,
)
from hopper.config import Numerics, Scene, SimConfig
from hopper.outcomes import CLOGGED, DRAINED, TIMEOUT, UNSTABLE, TrialResult
from hopper.scene import initial_state

N0 = 40
CONFIG = SimConfig(scene=Scene(n_particles=N0, half_width=30.0))
PROVENANCE = {
    "package_version": "0.1.0",
    "git_commit": "0123abcd",
    "warp_version": "1.19.0",
    "device": "cpu",
    "precision": "float64",
    "created": "2024-01-01T00:00:00Z",
    "command_line": "hopper sim --trials 3",
    "n_workers": 4,
    "wall_seconds": 12.5,
}


def make_result(
    rng: np.random.Generator, seed: int, w_over_d: float = 1.6, g: float = 1e-2, outcome: str = CLOGGED, n_particles: int = N0
) -> TrialResult:
    """A TrialResult with random but self-consistent arrays."""
    n_remaining = 0 if outcome == DRAINED else int(rng.integers(1, n_particles))
    exit_times = np.full(n_particles, np.nan)
    exited = rng.permutation(n_particles)[: n_particles - n_remaining]
    exit_times[exited] = np.sort(rng.uniform(0, 1e4, len(exited)))
    remaining = np.setdiff1d(np.arange(n_particles), exited).astype(np.int32)
    arch = (
        rng.choice(remaining, size=min(3, n_remaining), replace=False).astype(np.int32)
        if outcome == CLOGGED
        else np.zeros(0, np.int32)
    )
    return TrialResult(
        seed=seed,
        w_over_d=w_over_d,
        g=g,
        n_particles=n_particles,
        outcome=outcome,
        n_remaining=n_remaining,
        n_exited=len(exited),
        t_end=float(rng.uniform(1, 1e4)),
        t_settle=float(rng.uniform(1, 100)),
        steps=int(rng.integers(1, 10**9)),
        force_evals=int(rng.integers(1, 10**10)),
        cg_iters=int(rng.integers(0, 10**11)),
        wall_time=float(rng.uniform(0, 100)),
        exit_times=exit_times,
        final_ids=remaining,
        final_positions=rng.normal(size=(n_remaining, 2)) * 10,
        final_radii=rng.uniform(0.7, 1.3, n_remaining),
        arch_ids=arch,
        # where the clog certificate held first, in a threshold run that went on (clogs only)
        **(
            {
                "t_certified": float(rng.uniform(1, 1e4)),
                "steps_certified": int(rng.integers(1, 10**8)),
                "n_left_certified": n_remaining,
                "arch_certified": 1,
            }
            if outcome == CLOGGED
            else {}
        ),
    )


def two_conditions(seed: int = 0) -> list[TrialResult]:
    rng = np.random.default_rng(seed)
    outcomes = [CLOGGED, DRAINED, TIMEOUT, CLOGGED]
    return [make_result(rng, s, 1.6, 1e-2, outcomes[s]) for s in range(4)] + [
        make_result(rng, s, 2.4, 3e-3, outcomes[(s + 1) % 4]) for s in range(3)
    ]


def assert_same_result(a: TrialResult, b: TrialResult) -> None:
    for name in (
        "seed",
        "w_over_d",
        "g",
        "n_particles",
        "outcome",
        "n_remaining",
        "n_exited",
        "t_end",
        "t_settle",
        "steps",
        "force_evals",
        "cg_iters",
        "wall_time",
        "steps_certified",
        "n_left_certified",
        "arch_certified",
    ):
        assert getattr(a, name) == getattr(b, name), name
    np.testing.assert_array_equal(a.t_certified, b.t_certified)  # NaN (never) == NaN here
    np.testing.assert_array_equal(a.exit_times, b.exit_times)  # NaN == NaN here
    for name in ("final_ids", "final_positions", "final_radii", "arch_ids"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
    assert a.final_ids.dtype == np.int32 and a.arch_ids.dtype == np.int32
    assert a.final_positions.shape == (a.n_remaining, 2)


@pytest.fixture
def path(tmp_path):
    return str(tmp_path / "campaign.h5")


def test_round_trip_every_column_and_ragged_array(path):
    results = two_conditions()
    append_trials(path, CONFIG, results, PROVENANCE)
    c = open_archive(path)
    assert c.schema_version == SCHEMA_VERSION
    assert c.config == CONFIG
    assert c.provenance == PROVENANCE
    assert c.appends == [{**PROVENANCE, "n_trials": len(results), **tuning_provenance(CONFIG)}]
    assert c.creator == {"name": "hopper", "version": "0.1.0"}
    assert c.n_trials == len(results)
    assert set(c.trials) == set(TRIAL_COLUMNS) | set(INDEX_COLUMNS) | set(FRAME_COLUMNS) | set(TRAJECTORY_COLUMNS) | set(
        CERTIFICATE_COLUMNS
    )
    assert c.trials["n_frames"].tolist() == [0] * len(results)
    for k, r in enumerate(results):
        assert_same_result(c.result(k), r)
        np.testing.assert_array_equal(c.exit_times(k), r.exit_times)
        ids, pos, rad = c.final_state(k)
        np.testing.assert_array_equal(ids, r.final_ids)
        np.testing.assert_array_equal(pos, r.final_positions)
        np.testing.assert_array_equal(rad, r.final_radii)
        np.testing.assert_array_equal(c.arch_ids(k), r.arch_ids)
        assert c.trials["n_out"][k] == r.n_out and c.trials["arch_size"][k] == r.arch_size
        assert c.trials["outcome"][k] == r.outcome
        assert c.config_of(k) == CONFIG.with_condition(r.w_over_d, r.g)
    assert_same_result(c.result(-1), results[-1])
    with pytest.raises(IndexError):
        c.result(len(results))


def test_layout_readable_with_plain_h5py(path):
    results = two_conditions()
    append_trials(path, CONFIG, results, PROVENANCE)
    with h5py.File(path, "r") as f:
        assert list(f["h5md"].attrs["version"]) == [1, 1]
        # strings are fixed-length UTF-8: h5py returns bytes
        assert f["h5md/creator"].attrs["name"].decode() == "hopper"
        assert "name" in f["h5md/author"].attrs
        assert list(f["hopper"].attrs["schema_version"]) == [1, 3] == list(SCHEMA_VERSION)
        assert json.loads(f["hopper"].attrs["config_json"]) == CONFIG.to_dict()
        assert f["hopper"].attrs["scene.n_particles"] == N0
        assert f["hopper"].attrs["numerics.integrator"] == b"rk4"
        assert f["parameters/numerics"].attrs["dt"] == CONFIG.numerics.dt
        assert f["hopper/provenance"].attrs["git_commit"] == b"0123abcd"
        for name, (dtype, _) in {**TRIAL_COLUMNS, **INDEX_COLUMNS, **FRAME_COLUMNS}.items():
            ds = f["trials"][name]
            assert ds.shape == (len(results),) and ds.dtype == np.dtype(dtype), name
            assert ds.fletcher32 and ds.compression == "gzip"
        assert f["trials/outcome"][0] == b"clogged"
        # the recipe of docs/archive.md
        t = f["trials"]
        k = 1
        o, n = t["exit_times_offset"][k], t["n_particles"][k]
        np.testing.assert_array_equal(f["observables/exit_times"][o : o + n], results[k].exit_times)
        o, n = t["final_offset"][k], t["n_remaining"][k]
        np.testing.assert_array_equal(f["particles/final/position"][o : o + n], results[k].final_positions)
        o, n = t["arch_offset"][k], t["arch_size"][k]
        np.testing.assert_array_equal(f["particles/arch/ids"][o : o + n], results[k].arch_ids)


def test_append_to_existing_file_and_other_condition(path):
    results = two_conditions()
    append_trials(path, CONFIG, results[:4], PROVENANCE)
    later = {**PROVENANCE, "command_line": "hopper sim --resume"}
    # the condition of the config passed does not matter, only the base config
    append_trials(path, CONFIG.with_condition(2.4, 3e-3), results[4:], later)
    c = open_archive(path)
    assert c.n_trials == len(results)
    for k, r in enumerate(results):
        assert_same_result(c.result(k), r)
    assert c.provenance == PROVENANCE
    assert [a["command_line"] for a in c.appends] == ["hopper sim --trials 3", "hopper sim --resume"]
    assert c.trials["append_index"].tolist() == [0] * 4 + [1] * 3
    conditions = c.conditions()
    assert [(row["w_over_d"], row["g"], row["n_trials"]) for row in conditions] == [(1.6, 1e-2, 4), (2.4, 3e-3, 3)]
    first = conditions[0]
    assert (first["clogged"], first["drained"], first["timeout"]) == (2, 1, 1)
    assert first["mean_n_out_clogged"] == pytest.approx(np.mean([results[0].n_out, results[3].n_out]))


def test_appending_trial_by_trial_keeps_the_file_compact(tmp_path):
    """A sweep merges trial by trial; each append rewrites the file object by object,
    so the space freed when datasets grow does not pile up (it did: 16x)."""
    rng = np.random.default_rng(7)
    results = [make_result(rng, seed) for seed in range(40)]
    one_by_one, at_once = tmp_path / "a.h5", tmp_path / "b.h5"
    for r in results:
        append_trials(one_by_one, CONFIG, [r], PROVENANCE)
    append_trials(at_once, CONFIG, results, PROVENANCE)
    assert one_by_one.stat().st_size < 2.5 * at_once.stat().st_size, (one_by_one.stat().st_size, at_once.stat().st_size)
    a, b = open_archive(one_by_one), open_archive(at_once)
    assert a.n_trials == b.n_trials == 40 and len(a.appends) == 40
    for k in range(40):
        assert_same_result(a.result(k), b.result(k))


def test_refuses_duplicate_trial(path):
    results = two_conditions()
    append_trials(path, CONFIG, results[:2], PROVENANCE)
    before = open(path, "rb").read()
    with pytest.raises(ArchiveError, match=r"seed=1\).*already in archive"):
        append_trials(path, CONFIG, [results[2], results[1]], PROVENANCE)
    with pytest.raises(ArchiveError, match="given twice"):
        append_trials(path, CONFIG, [results[2], results[2]], PROVENANCE)
    assert open(path, "rb").read() == before
    # same seed at another condition is a different trial
    append_trials(path, CONFIG, [replace(results[1], w_over_d=3.0)], PROVENANCE)
    assert open_archive(path).n_trials == 3


def test_refuses_different_configuration(path):
    append_trials(path, CONFIG, two_conditions()[:1], PROVENANCE)
    other = replace(CONFIG, numerics=Numerics(dt=0.05))
    with pytest.raises(
        ArchiveError, match=r"made with a different configuration \(numerics.dt: 0.1 in the archive, 0.05 given\)"
    ):
        append_trials(path, other, [], PROVENANCE)
    with pytest.raises(ArchiveError, match="different configuration"):
        append_trials(path, other, two_conditions()[1:2], PROVENANCE)
    assert open_archive(path).n_trials == 1


def test_refuses_unstable_and_malformed_results(path):
    rng = np.random.default_rng(1)
    good = make_result(rng, 0)
    bad = replace(make_result(rng, 1), outcome=UNSTABLE, message="NaN in positions at step 12")
    with pytest.raises(ArchiveError, match="unstable.*NaN in positions"):
        append_trials(path, CONFIG, [good, bad], PROVENANCE)
    assert not os.path.exists(path)
    with pytest.raises(ArchiveError, match="unknown outcome"):
        append_trials(path, CONFIG, [replace(good, outcome="jammed")], PROVENANCE)
    with pytest.raises(ArchiveError, match="exit_times has shape"):
        append_trials(path, CONFIG, [replace(good, exit_times=good.exit_times[:-1])], PROVENANCE)
    with pytest.raises(ArchiveError, match="particles but the configuration has"):
        append_trials(path, CONFIG, [make_result(rng, 2, n_particles=N0 + 1)], PROVENANCE)
    assert not os.path.exists(path) and not os.path.exists(path + ".tmp")


def test_missing_file_and_non_hdf5(tmp_path):
    with pytest.raises(ArchiveError, match="no such archive"):
        open_archive(tmp_path / "nope.h5")
    text = tmp_path / "notes.h5"
    text.write_text("not hdf5 at all\n")
    with pytest.raises(ArchiveError, match="is not an HDF5 file"):
        open_archive(text)


def test_foreign_hdf5(tmp_path):
    foreign = str(tmp_path / "foreign.h5")
    with h5py.File(foreign, "w") as f:
        f["data"] = np.arange(10)
    with pytest.raises(ArchiveError, match="not a hopper archive"):
        open_archive(foreign)
    # and append_trials never overwrites it
    with pytest.raises(ArchiveError, match="not a hopper archive"):
        append_trials(foreign, CONFIG, two_conditions()[:1], PROVENANCE)
    with h5py.File(foreign, "r") as f:
        assert list(f) == ["data"]


def test_future_major_version_refused(path):
    append_trials(path, CONFIG, two_conditions()[:2], PROVENANCE)
    with h5py.File(path, "r+") as f:
        f["hopper"].attrs["schema_version"] = np.array([2, 0], dtype="<i4")
    with pytest.raises(ArchiveError, match=r"schema version 2\.0.*reads only major version 1"):
        open_archive(path)


def test_newer_minor_version_reads_but_is_not_appended(path):
    results = two_conditions()
    append_trials(path, CONFIG, results[:2], PROVENANCE)
    with h5py.File(path, "r+") as f:
        f["hopper"].attrs["schema_version"] = np.array([1, 4], dtype="<i4")
        # what a newer minor version might add: a column, a dataset, a config field
        f["trials"]["max_overlap"] = np.array([0.01, 0.02])
        f["observables/flow_rate"] = np.arange(5.0)
        config = json.loads(f["hopper"].attrs["config_json"])
        config["numerics"]["new_option"] = 7
        f["hopper"].attrs["config_json"] = json.dumps(config)
    c = open_archive(path)
    assert c.schema_version == (1, 4)
    assert c.config == CONFIG
    np.testing.assert_array_equal(c.trials["max_overlap"], [0.01, 0.02])
    assert_same_result(c.result(1), results[1])
    with pytest.raises(ArchiveError, match="newer than hopper"):
        append_trials(path, CONFIG, results[2:3], PROVENANCE)


@pytest.mark.parametrize(
    "missing",
    [
        "trials/n_out",
        "observables/exit_times",
        "particles/final/position",
        "trials/n_frames",
        "particles/frames/position",
        "particles/frames/radius",
        "trials/trajectory_frames",
        "trials/t_certified",
    ],
)
def test_missing_required_dataset(path, missing):
    append_trials(path, CONFIG, two_conditions()[:2], PROVENANCE)
    with h5py.File(path, "r+") as f:
        del f[missing]
    with pytest.raises(ArchiveError, match=f"missing the required dataset /{missing}"):
        open_archive(path)


def test_inconsistent_offsets(path):
    append_trials(path, CONFIG, two_conditions()[:2], PROVENANCE)
    with h5py.File(path, "r+") as f:
        f["trials/final_offset"][1] = 10**6
    with pytest.raises(ArchiveError, match="inconsistent: /trials/final_offset points past"):
        open_archive(path)


# -- frames: H5MD time series (schema 1.2), the flat layout of 1.1 --------------


def with_frames(r: TrialResult, rng: np.random.Generator, n_frames: int, config: SimConfig = CONFIG) -> TrialResult:
    """`r` with random frames, its final radii those drawn from its seed (as the
    engine's are), and some particles NaN (left) in the later frames."""
    cfg = config.with_condition(r.w_over_d, r.g)
    _, radii = initial_state(cfg.scene, cfg.protocol.floor_y, r.seed)
    frames = (rng.normal(size=(n_frames, r.n_particles, 2)) * 10).astype(np.float32)
    for i in range(n_frames):
        frames[i, : i * 2] = np.nan
    return replace(
        r, final_radii=radii[r.final_ids], frames=frames, frame_steps=(np.arange(1, n_frames + 1) * 250).astype(np.int64)
    )


def assert_same_frames(c, k: int, r: TrialResult, n0: int = N0) -> None:
    positions, steps = c.frames(k)
    assert positions.dtype == np.float32 and steps.dtype == np.int64
    assert positions.shape == (len(r.frame_steps), n0, 2) and steps.shape == (len(r.frame_steps),)
    np.testing.assert_array_equal(positions, np.asarray(r.frames, np.float32).reshape(-1, n0, 2))  # NaN == NaN
    np.testing.assert_array_equal(steps, r.frame_steps)
    got = c.result(k)
    np.testing.assert_array_equal(got.frames, positions)
    np.testing.assert_array_equal(got.frame_steps, steps)
    assert c.trials["n_frames"][k] == len(steps)
    radii = c.frame_radii(k)
    if len(steps):
        assert radii.shape == (n0,) and radii.dtype == np.float64
        np.testing.assert_array_equal(radii[r.final_ids], r.final_radii)
    else:
        assert radii.shape == (0,)


def test_round_trip_with_and_without_frames(path):
    rng = np.random.default_rng(5)
    results = two_conditions()
    results[0] = with_frames(results[0], rng, 7)
    results[2] = with_frames(results[2], rng, 1)
    results[5] = with_frames(results[5], rng, 12)
    append_trials(path, CONFIG, results[:3], PROVENANCE)
    append_trials(path, CONFIG, results[3:], PROVENANCE)  # rows (and group names) continue across appends
    c = open_archive(path)
    assert c.schema_version == SCHEMA_VERSION == (1, 3)
    assert c.trials["n_frames"].tolist() == [7, 0, 1, 0, 0, 12, 0]
    assert c.trials["trajectory_frames"].tolist() == [7, 0, 1, 0, 0, 12, 0]
    for k, r in enumerate(results):
        assert_same_result(c.result(k), r)
        assert_same_frames(c, k, r)
        np.testing.assert_array_equal(c.frame_times(k), r.frame_steps * CONFIG.numerics.dt)
    # the radii are those of the trial's seed, every particle id
    cfg = CONFIG.with_condition(results[5].w_over_d, results[5].g)
    np.testing.assert_array_equal(c.frame_radii(5), initial_state(cfg.scene, cfg.protocol.floor_y, results[5].seed)[1])
    # the recipe of docs/archive.md, with h5py only: one H5MD particles group per trial with frames
    with h5py.File(path, "r") as f:
        assert sorted(name for name in f["particles"] if name.startswith("trial_")) == [
            "trial_000000",
            "trial_000002",
            "trial_000005",
        ]
        g = f["particles/trial_000005"]
        assert g.attrs["trial"] == 5 and g.attrs["seed"] == results[5].seed
        np.testing.assert_array_equal(g["position/value"][...], results[5].frames)  # (n_frames, N0, 2), NaN: gone
        np.testing.assert_array_equal(g["position/step"][...], results[5].frame_steps)
        np.testing.assert_array_equal(g["position/time"][...], results[5].frame_steps * CONFIG.numerics.dt)
        np.testing.assert_array_equal(g["radius"][...][results[5].final_ids], results[5].final_radii)
        assert g["position/value"].attrs["unit"] == b"<R>" and g["position/time"].attrs["unit"] == b"b<R>/F0"
        for ds in (g["position/value"], g["position/step"], g["position/time"], g["radius"], g["box/edges"]):
            assert ds.fletcher32 and ds.compression == "gzip" and ds.shuffle
        assert g["position/value"].dtype == np.float32 and g["position/value"].maxshape == (None, N0, 2)
        assert g["position/step"].dtype == np.int64 and g["position/time"].dtype == np.float64
        # H5MD box: 2-D, no boundary; the edges (placeholders) bound every disk, the exit and the side walls
        assert g["box"].attrs["dimension"] == 2
        assert [b.decode() for b in g["box"].attrs["boundary"]] == ["none", "none"]
        lx, ly = g["box/edges"][...]
        pos, radii = results[5].frames.astype(np.float64), g["radius"][...]
        reach_x, reach_y = np.abs(pos[..., 0]) + radii, np.abs(pos[..., 1]) + radii
        assert lx / 2 == pytest.approx(max(np.nanmax(reach_x), CONFIG.scene.half_width))
        assert ly / 2 == pytest.approx(np.nanmax(reach_y))
        # the 1.1 layout stays empty, so a 1.1 reader sees trials without frames
        assert f["trials/n_frames"][...].tolist() == [0] * len(results)
        assert f["particles/frames/position"].shape == (0, N0, 2)
        assert f["h5md/creator"].attrs["name"] == b"hopper"


def test_h5md_box_edges_hold_the_exit_without_side_walls(path):
    """Without side walls (X = None) and with every particle near the axis, the
    placeholder box still holds the exit."""
    config = SimConfig(scene=Scene(n_particles=N0, half_width=None, w_over_d=9.0))
    rng = np.random.default_rng(12)
    r = make_result(rng, 0, w_over_d=9.0)
    r = with_frames(r, rng, 2, config)
    r = replace(r, frames=(r.frames * 0.01).astype(np.float32))
    append_trials(path, config, [r], PROVENANCE)
    with h5py.File(path, "r") as f:
        lx, ly = f["particles/trial_000000/box/edges"][...]
    assert lx / 2 == pytest.approx(config.scene.exit_half_width) and lx > 0 and ly > 0


def test_merge_keeps_frames(path, tmp_path):
    """A result read back (Campaign.result) archives again with its frames."""
    rng = np.random.default_rng(6)
    results = [with_frames(r, rng, 3) for r in two_conditions()[:2]]
    append_trials(path, CONFIG, results, PROVENANCE)
    c = open_archive(path)
    other = str(tmp_path / "other.h5")
    append_trials(other, CONFIG, [c.result(k) for k in range(c.n_trials)], PROVENANCE)
    d = open_archive(other)
    for k, r in enumerate(results):
        assert_same_frames(d, k, r)


def test_refuses_malformed_frames(path):
    rng = np.random.default_rng(8)
    good = with_frames(make_result(rng, 0), rng, 4)
    cases = [
        (replace(good, frames=good.frames[:, :-1]), "frames has shape"),
        (replace(good, frames=good.frames[..., :1]), "frames has shape"),
        (replace(good, frame_steps=good.frame_steps[:-1]), "frame_steps has shape"),
        (replace(good, frame_steps=good.frame_steps.astype(float)), "frame_steps must be integers"),
        # radii that are not the seed's: the frames' radii could not be stored
        (replace(good, final_radii=good.final_radii * 1.01), "not the radii drawn from its configuration and seed"),
    ]
    for bad, message in cases:
        with pytest.raises(ArchiveError, match=message):
            append_trials(path, CONFIG, [bad], PROVENANCE)
    assert not os.path.exists(path) and not os.path.exists(path + ".tmp")
    append_trials(path, CONFIG, [good], PROVENANCE)
    assert_same_frames(open_archive(path), 0, good)


SCHEMA_1_1_FRAMES = os.path.join(os.path.dirname(__file__), "data", "schema_1_1_frames.h5")
"""A file written by hopper's schema 1.1 writer: 3 trials of 12 particles, frames
(the flat 1.1 layout) for trials 0 (4 frames) and 2 (2 frames)."""


def schema_1_1_copy(tmp_path) -> str:
    import shutil

    target = str(tmp_path / "old.h5")
    shutil.copyfile(SCHEMA_1_1_FRAMES, target)
    return target


def flat_frames(path: str, k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Trial k's frames read from the 1.1 layout with h5py alone: positions, steps, radii."""
    with h5py.File(path, "r") as f:
        t = f["trials"]
        o, n = t["frames_offset"][k], t["n_frames"][k]
        positions, steps = f["particles/frames/position"][o : o + n], f["particles/frames/step"][o : o + n]
        o = t["frame_radii_offset"][k]
        radii = f["particles/frames/radius"][o : o + t["n_particles"][k]] if n else np.zeros(0)
    return positions, steps, radii


def test_schema_1_1_file_with_frames_reads(tmp_path):
    path = schema_1_1_copy(tmp_path)
    c = open_archive(path)
    assert c.schema_version == (1, 1)
    assert c.trials["n_frames"].tolist() == [4, 0, 2]
    assert c.trials["trajectory_frames"].tolist() == [0, 0, 0]
    for k in range(3):
        positions, steps, radii = flat_frames(path, k)
        got, got_steps = c.frames(k)
        assert got.dtype == np.float32 and got.shape == (len(steps), 12, 2)
        np.testing.assert_array_equal(got, positions)
        np.testing.assert_array_equal(got_steps, steps)
        np.testing.assert_array_equal(c.frame_radii(k), radii)
        np.testing.assert_array_equal(c.frame_times(k), steps * c.config.numerics.dt)
        np.testing.assert_array_equal(c.result(k).frames, positions)
        if len(steps):  # the stored radii are those of the trial's final particles
            ids, _, final_radii = c.final_state(k)
            np.testing.assert_array_equal(radii[ids], final_radii)
    assert c.trials["n_frames"][0] == 4 and np.isnan(c.frames(0)[0][-1]).any()


def test_appending_to_a_schema_1_1_file_upgrades_it_and_keeps_its_frames(tmp_path):
    path = schema_1_1_copy(tmp_path)
    before = open_archive(path)
    old = [before.result(k) for k in range(before.n_trials)]
    config = before.config
    rng = np.random.default_rng(13)
    new = with_frames(make_result(rng, 7, n_particles=12), rng, 3, config)
    append_trials(path, config, [new], PROVENANCE)
    c = open_archive(path)
    assert c.schema_version == (1, 3)
    assert c.appends[-1] == {**PROVENANCE, "n_trials": 1, "schema_upgrade": "1.1 -> 1.3", **tuning_provenance(config)}
    assert c.trials["n_frames"].tolist() == [4, 0, 2, 3]
    assert c.trials["trajectory_frames"].tolist() == [0, 0, 0, 3]
    for k, r in enumerate([*old, new]):
        assert_same_result(c.result(k), r)
        assert_same_frames(c, k, r, n0=12)
    with h5py.File(path, "r") as f:  # old trials' frames stay in the flat layout, the new one is H5MD
        assert f["trials/n_frames"][...].tolist() == [4, 0, 2, 0]
        assert f["particles/frames/position"].shape == (6, 12, 2)
        assert sorted(n for n in f["particles"] if n.startswith("trial_")) == ["trial_000003"]


def test_inconsistent_frame_offsets(tmp_path):
    path = schema_1_1_copy(tmp_path)
    with h5py.File(path, "r+") as f:
        f["trials/frames_offset"][2] = 5
    with pytest.raises(ArchiveError, match="inconsistent: /trials/frames_offset points past"):
        open_archive(path)


@pytest.mark.parametrize("damage", ["missing", "shape", "count"])
def test_inconsistent_trajectory_fails_to_open(path, damage):
    rng = np.random.default_rng(9)
    append_trials(path, CONFIG, [with_frames(r, rng, 2) for r in two_conditions()[:2]], PROVENANCE)
    with h5py.File(path, "r+") as f:
        if damage == "missing":
            del f["particles/trial_000001/position/time"]
        elif damage == "shape":
            f["particles/trial_000001/position/step"].resize((1,))
        else:
            f["trials/trajectory_frames"][0] = 5
    message = {
        "missing": "missing the required dataset /particles/trial_000001/position/time",
        "shape": r"inconsistent: /particles/trial_000001/position/step has shape \(1,\), expected \(2,\)",
        "count": r"inconsistent: /particles/trial_000000/position/value has shape",
    }[damage]
    with pytest.raises(ArchiveError, match=message):
        open_archive(path)


def before_1_3(r: TrialResult) -> TrialResult:
    """r as a file older than schema 1.3 reads it back: no certificate record."""
    return replace(r, **archive.CERTIFICATE_UNSET)


def make_schema_1_0(path: str) -> None:
    """Turn a file written by this hopper (no frames) into what schema 1.0 wrote."""
    with h5py.File(path, "r+") as f:
        assert f["trials/n_frames"][...].sum() == 0 and f["trials/trajectory_frames"][...].sum() == 0
        for name in (*FRAME_COLUMNS, *TRAJECTORY_COLUMNS, *CERTIFICATE_COLUMNS):
            del f["trials"][name]
        del f["particles/frames"]
        f["hopper"].attrs["schema_version"] = np.array([1, 0], dtype="<i4")


def test_schema_1_0_file_reads_with_empty_frames(path):
    results = two_conditions()
    append_trials(path, CONFIG, results, PROVENANCE)
    make_schema_1_0(path)
    c = open_archive(path)
    assert c.schema_version == (1, 0)
    assert set(c.trials) == set(TRIAL_COLUMNS) | set(INDEX_COLUMNS) | set(FRAME_COLUMNS) | set(TRAJECTORY_COLUMNS) | set(
        CERTIFICATE_COLUMNS
    )
    assert c.trials["n_frames"].tolist() == [0] * len(results)
    for k, r in enumerate(results):
        assert_same_result(c.result(k), before_1_3(r))
        assert_same_frames(c, k, r)
    assert c.result(0).frames.shape == (0, N0, 2)
    assert len(load_trials([path])["seed"]) == len(results)


def test_appending_to_a_schema_1_0_file_upgrades_it(path):
    rng = np.random.default_rng(10)
    results = two_conditions()
    append_trials(path, CONFIG, results[:3], PROVENANCE)
    make_schema_1_0(path)
    append_trials(path, CONFIG, [], PROVENANCE)  # an empty append writes nothing
    assert open_archive(path).schema_version == (1, 0)
    later = [with_frames(results[3], rng, 5), results[4]]
    append_trials(path, CONFIG, later, PROVENANCE)
    c = open_archive(path)
    assert c.schema_version == (1, 3)
    assert c.appends[0] == {**PROVENANCE, "n_trials": 3, **tuning_provenance(CONFIG)}
    assert c.appends[1] == {**PROVENANCE, "n_trials": 2, "schema_upgrade": "1.0 -> 1.3", **tuning_provenance(CONFIG)}
    assert c.trials["n_frames"].tolist() == [0, 0, 0, 5, 0]
    for k, r in enumerate([*map(before_1_3, results[:3]), *later]):
        assert_same_result(c.result(k), r)
        assert_same_frames(c, k, r)
    with h5py.File(path, "r") as f:
        assert f["trials/n_frames"].fletcher32 and f["particles/frames/position"].fletcher32
        assert f["trials/trajectory_frames"].fletcher32 and f["particles/trial_000003/position/value"].fletcher32
    last = with_frames(results[5], rng, 2)
    append_trials(path, CONFIG, [last], PROVENANCE)  # a plain 1.3 append now
    c = open_archive(path)
    assert "schema_upgrade" not in c.appends[2]
    assert c.trials["n_frames"].tolist() == [0, 0, 0, 5, 0, 2]
    assert_same_frames(c, 5, last)


def test_corrupted_frames_are_detected_when_read(path):
    """Frame positions are read on demand: a flipped byte in them passes open_archive
    (which does not read them) and makes frames(k) raise ArchiveError."""
    n0 = 2000
    config = SimConfig(scene=Scene(n_particles=n0))
    rng = np.random.default_rng(11)
    r = with_frames(make_result(rng, 0, n_particles=n0), rng, 40, config)
    append_trials(path, config, [r], PROVENANCE)
    with h5py.File(path, "r") as f:
        chunk = f["particles/trial_000000/position/value"].id.get_chunk_info(0)
    _flip(path, chunk.byte_offset + chunk.size // 2)
    c = open_archive(path)
    np.testing.assert_array_equal(c.exit_times(0), r.exit_times)
    with pytest.raises(ArchiveError, match=r"archive .* is corrupted: "):
        c.frames(0)


def _big_archive(path: str) -> dict[str, object]:
    """An archive whose bulk is a large exit_times dataset; returns everything read
    back from it, keyed by name."""
    n0 = 4000
    config = SimConfig(scene=Scene(n_particles=n0))
    rng = np.random.default_rng(7)
    results = [make_result(rng, s, n_particles=n0) for s in range(40)]
    append_trials(path, config, results, PROVENANCE)
    return _contents(open_archive(path))


def _contents(c) -> dict[str, object]:
    return {
        "config_json": c.config_json,
        "provenance": c.provenance,
        "appends": c.appends,
        "creator": c.creator,
        "author": c.author,
        **{f"ragged/{k}": v for k, v in c.ragged.items()},
        **{f"trials/{k}": v for k, v in c.trials.items()},
    }


def _flip(path: str, offset: int, n: int = 16) -> None:
    with open(path, "r+b") as f:
        f.seek(offset)
        data = bytearray(f.read(n))
        f.seek(offset)
        f.write(bytes(b ^ 0xFF for b in data))


def test_corruption_in_the_middle_is_detected(path):
    _big_archive(path)
    size = os.path.getsize(path)
    assert size > 500_000  # the exit-time chunks are the bulk of the file
    _flip(path, size // 2)
    with pytest.raises(ArchiveError, match=r"archive .* is corrupted: .*"):
        open_archive(path)


def test_corruption_anywhere_is_an_archive_error_or_harmless(path, tmp_path):
    """Flip bytes all over a file: reading either raises ArchiveError or returns
    exactly the original contents (the bytes hit padding/unused space), never a raw
    traceback nor silently different values.  Data chunks carry fletcher32, and
    groups keep attributes and strings in checksummed object headers."""
    original = _big_archive(path)
    pristine = open(path, "rb").read()
    size = len(pristine)
    probe = str(tmp_path / "probe.h5")
    outcomes = {"detected": 0, "harmless": 0}
    for offset in np.linspace(0, size - 16, 60).astype(int):
        with open(probe, "wb") as f:
            f.write(pristine)
        _flip(probe, int(offset))
        try:
            c = open_archive(probe)
        except ArchiveError as exc:
            assert "\n" not in str(exc)
            outcomes["detected"] += 1
            continue
        got = _contents(c)
        assert got.keys() == original.keys()
        for key, value in original.items():
            if isinstance(value, np.ndarray):
                np.testing.assert_array_equal(got[key], value, err_msg=f"offset {offset}: {key}")
            else:
                assert got[key] == value, f"offset {offset}: {key}"
        outcomes["harmless"] += 1
    assert outcomes["detected"] > 0


def test_failed_replace_leaves_old_file_and_no_tmp(path, monkeypatch):
    results = two_conditions()
    append_trials(path, CONFIG, results[:3], PROVENANCE)
    before = open(path, "rb").read()

    def crash(src, dst):
        raise RuntimeError("simulated crash before the rename")

    monkeypatch.setattr(archive.os, "replace", crash)
    with pytest.raises(RuntimeError, match="simulated crash"):
        append_trials(path, CONFIG, results[3:], PROVENANCE)
    assert open(path, "rb").read() == before
    assert not os.path.exists(path + ".tmp")
    monkeypatch.undo()
    assert open_archive(path).n_trials == 3


def test_leftover_tmp_is_ignored_and_overwritten(path):
    results = two_conditions()
    append_trials(path, CONFIG, results[:3], PROVENANCE)
    with open(path + ".tmp", "wb") as f:
        f.write(b"half-written garbage from a killed run")
    assert open_archive(path).n_trials == 3
    append_trials(path, CONFIG, results[3:], PROVENANCE)
    assert open_archive(path).n_trials == len(results)
    assert not os.path.exists(path + ".tmp")


WRITER = textwrap.dedent(
    """
    import os
    import sys
    import numpy as np
    from hopper.archive import append_trials, open_archive
    from hopper.config import Scene, SimConfig
    from hopper.outcomes import TrialResult

    path, n0, first_seed, n_batches = sys.argv[1], 2000, sys.argv[2], int(sys.argv[3])
    config = SimConfig(scene=Scene(n_particles=n0))
    if first_seed == "resume":  # continue after the last seed in the file
        seed = int(open_archive(path).trials["seed"].max()) + 1 if os.path.exists(path) else 0
    else:
        seed = int(first_seed)
    print("ready", flush=True)
    for _ in range(n_batches):
        batch = []
        for _ in range(5):
            rng = np.random.default_rng(seed)
            batch.append(TrialResult(
                seed=seed, w_over_d=1.6, g=0.01, n_particles=n0, outcome="clogged", n_remaining=n0 // 2,
                n_exited=n0 - n0 // 2, t_end=1.0, t_settle=1.0, steps=seed, force_evals=1, cg_iters=0,
                wall_time=0.0, exit_times=rng.random(n0), final_ids=np.arange(n0 // 2, dtype=np.int32),
                final_positions=rng.random((n0 // 2, 2)), final_radii=rng.random(n0 // 2),
                arch_ids=np.arange(3, dtype=np.int32)))
            seed += 1
        append_trials(path, config, batch, {"writer": "test"})
    """
)


def _check_written(path: str) -> int:
    """Every trial of a WRITER archive holds its seed's data; returns n_trials."""
    c = open_archive(path)
    assert c.n_trials % 5 == 0
    seeds = c.trials["seed"]
    assert len(set(seeds.tolist())) == len(seeds)
    for k in range(c.n_trials):
        np.testing.assert_array_equal(c.exit_times(k), np.random.default_rng(int(seeds[k])).random(2000))
    return c.n_trials


def test_sigkill_during_appends_never_corrupts_and_resumes(tmp_path):
    """Kill a process that appends in a loop at random moments (often mid-write: it
    leaves a .tmp behind): the file is always readable and holds whole batches with
    every trial's data intact; the next writer resumes after the last seed."""
    path = str(tmp_path / "killed.h5")
    script = tmp_path / "writer.py"
    script.write_text(WRITER)
    rng = np.random.default_rng(3)
    counts = []
    for k in range(6):
        proc = subprocess.Popen([sys.executable, str(script), path, "resume", "1000000"], stdout=subprocess.PIPE, text=True)
        assert proc.stdout.readline().strip() == "ready"
        if k == 5:
            # the last writer lives until it has written something (a loaded machine
            # may take longer than the random kills allow)
            deadline = time.monotonic() + 60.0
            while not os.path.exists(path) and time.monotonic() < deadline:
                time.sleep(0.05)
        time.sleep(float(rng.uniform(0.05, 0.6)))
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
        proc.stdout.close()
        counts.append(_check_written(path) if os.path.exists(path) else 0)
    assert counts == sorted(counts) and counts[-1] > 0
    assert open_archive(path).trials["seed"].tolist() == list(range(counts[-1]))


def test_concurrent_writers_lose_nothing(tmp_path):
    path = str(tmp_path / "shared.h5")
    script = tmp_path / "writer.py"
    script.write_text(WRITER)
    procs = [
        subprocess.Popen([sys.executable, str(script), path, str(first), "4"], stdout=subprocess.DEVNULL) for first in (0, 10_000)
    ]
    assert [p.wait() for p in procs] == [0, 0]
    assert _check_written(path) == 2 * 4 * 5


def test_load_trials(tmp_path):
    results = two_conditions()
    a, b = str(tmp_path / "a.h5"), str(tmp_path / "b.h5")
    append_trials(a, CONFIG, results[:4], PROVENANCE)
    append_trials(b, CONFIG, results[4:], PROVENANCE)
    table = load_trials([a, b])
    assert set(table) == set(TRIAL_COLUMNS)
    assert table["seed"].tolist() == [r.seed for r in results]
    assert table["outcome"].tolist() == [r.outcome for r in results]
    assert table["n_out"].tolist() == [r.n_out for r in results]
    with pytest.raises(ArchiveError, match="no archives given"):
        load_trials([])
    with pytest.raises(ArchiveError, match="is in both"):
        load_trials([a, a])
    empty = str(tmp_path / "empty.h5")
    append_trials(empty, CONFIG, [], PROVENANCE)
    assert open_archive(empty).n_trials == 0
    with pytest.raises(ArchiveError, match="no trials in"):
        load_trials([empty])
    other = str(tmp_path / "other.h5")
    append_trials(other, replace(CONFIG, preset="weeks2017"), results[:1], PROVENANCE)
    with pytest.raises(ArchiveError, match="different configurations"):
        load_trials([a, other])


def test_across_numerics_joins_a_g_sweep_run_with_two_methods_but_never_within_one_condition(tmp_path):
    results = two_conditions()
    implicit = replace(CONFIG, numerics=replace(CONFIG.numerics, integrator="implicit", dt=10.0))
    rk4, imp, clash = (str(tmp_path / f"{n}.h5") for n in ("rk4", "implicit", "clash"))
    append_trials(rk4, CONFIG, results[:4], PROVENANCE)  # w/d 1.6, g 1e-2
    append_trials(imp, implicit, results[4:], PROVENANCE)  # w/d 2.4, g 3e-3
    with pytest.raises(ArchiveError, match="numerics.dt"):
        load_trials([rk4, imp])
    assert [len(m) for _, m in group_by_configuration([rk4, imp])] == [1, 1]
    table = load_trials([rk4, imp], across_numerics=True)
    assert table["seed"].tolist() == [r.seed for r in results]
    assert group_by_configuration([rk4, imp], across_numerics=True) == [("", [rk4, imp])]
    # the same condition from both methods: refused even with a fresh seed
    append_trials(clash, implicit, [replace(results[0], seed=99)], PROVENANCE)
    with pytest.raises(ArchiveError, match="one condition must come from one method"):
        load_trials([rk4, clash], across_numerics=True)
    # and only the numerics may differ
    other = str(tmp_path / "other.h5")
    append_trials(other, replace(implicit, preset="weeks2017"), results[4:5], PROVENANCE)
    with pytest.raises(ArchiveError, match="different configurations"):
        load_trials([rk4, other], across_numerics=True)


def _info_app() -> typer.Typer:
    from hopper.cli import info

    app = typer.Typer()
    info.register(app)

    @app.callback()
    def _root() -> None:
        """Keep `info` a subcommand, as in the real app."""

    return app


def test_info_command(path):
    results = two_conditions()
    append_trials(path, CONFIG, results, PROVENANCE)
    result = CliRunner().invoke(_info_app(), ["info", path], env={"COLUMNS": "160"})
    assert result.exit_code == 0, result.output
    out = result.output
    assert "schema 1.3" in out and "hopper 0.1.0" in out
    assert "0123abcd" in out and "hopper sim --trials 3" in out
    assert "rk4" in out and str(N0) in out
    # per condition: trials, clogged, drained, timeout, mean n_out at clog
    clogged_n_out = np.mean([results[0].n_out, results[3].n_out])
    row = next(line for line in out.splitlines() if "1.6" in line and "0.01" in line)
    cells = [cell.strip() for cell in row.split("│") if cell.strip()]
    assert cells == ["1.6", "0.01", "4", "2", "1", "1", f"{clogged_n_out:.1f}"], row


def test_info_on_non_archive_fails_with_one_line(tmp_path):
    bad = tmp_path / "bad.h5"
    bad.write_text("hello")
    result = CliRunner().invoke(_info_app(), ["info", str(bad)])
    assert result.exit_code != 0
    assert result.exception is None or isinstance(result.exception, SystemExit)
    lines = [line for line in result.output.splitlines() if line.strip()]
    assert len(lines) == 1 and "not an HDF5 file" in lines[0], result.output
