"""The campaign archive: one versioned, self-describing HDF5 file per campaign.

A campaign is a set of trials that share one base configuration (a
:class:`~hopper.config.SimConfig`); the trials may differ in their condition
(w/d, g) and seed.  The layout follows H5MD 1.1 where it fits and adds a
``/hopper`` group with its own schema version; ``docs/archive.md`` documents it
for readers that only have h5py.

Writing (:func:`append_trials`) is crash-safe: the new version of the file is
built in memory, written beside the old one as ``path + ".tmp"``, fsynced and
moved over the old one with :func:`os.replace`, so a process killed at any moment
(or a disk that fills) leaves the old file or the new file, never a mixture.
Each append costs O(file size) of time and memory (the old file is copied);
campaign files stay small unless their trials stored frames
(``hopper sim --save-every``), which cost n_frames x N x 8 bytes per trial.

Reading (:func:`open_archive`) validates the file and loads it into memory, except
the frames' positions, which :meth:`Campaign.frames` reads on demand; every error
is an :class:`ArchiveError` with a one-line message.

Frames (schema 1.2) are H5MD 1.1 time series, one particles group per trial with
frames: ``/particles/trial_<k>/position/{value,step,time}`` (k: the trial's row in
``/trials``, six digits or more), its ``box`` and the ``radius`` of every particle,
so that H5MD readers (pyh5md) find a trajectory.  Files of schema 1.1 kept frames
in flat datasets, ``/particles/frames/*``; those still read, and a 1.1 file
upgraded by an append keeps its old trials' frames there.
"""

from __future__ import annotations

import contextlib
import getpass
import io
import json
import math
import os
import re
from collections.abc import Iterator, Sequence
from dataclasses import asdict, dataclass, field, fields
from typing import Any

import h5py
import numpy as np

from hopper import __version__
from hopper.config import TUNING_SECTION, Numerics, Physics, Protocol, Scene, SimConfig, Tuning
from hopper.outcomes import CLOGGED, DRAINED, TIMEOUT, UNSTABLE, TrialResult
from hopper.scene import initial_state
from hopper.seeds import SeedCoverage, leading_mask, seed_coverage

SCHEMA_VERSION = (1, 3)
"""(major, minor) of the layout written here.  Readers refuse another major
version; a newer minor version only adds to the layout and reads fine.
1.1 added the frames (:data:`FRAME_COLUMNS`, ``/particles/frames``); 1.2 the
frames as H5MD time series (:data:`TRAJECTORY_COLUMNS`, ``/particles/trial_<k>``),
which is where it writes new trials' frames (their 1.1 columns say: no frames, so
a 1.1 reader reads a 1.2 file, without its trajectories); 1.3 the clog
certificate's record (:data:`CERTIFICATE_COLUMNS`).  An older file reads as if its
trials had no frames of the newer layouts and no certificate record, and the
first append to it upgrades it to 1.3."""

H5MD_VERSION = (1, 1)

ARCHIVED_OUTCOMES = (CLOGGED, DRAINED, TIMEOUT)
"""Outcomes stored as trials; ``unstable`` results are refused."""

# HDF5 >= 1.10 object headers carry checksums, so corrupted metadata is detected
# too, not only corrupted chunks (fletcher32); see also _group and _set_attrs.
# Files need HDF5 >= 1.10 to read.
_LIBVER = ("v110", "v110")

TRIAL_COLUMNS: dict[str, tuple[str, str]] = {
    "seed": ("<i8", "seed of the trial's random numbers"),
    "w_over_d": ("<f8", "exit width w in mean diameters d = 2<R>"),
    "g": ("<f8", "gravity g/F0"),
    "n_particles": ("<i4", "N0, particles at the start"),
    "outcome": ("S8", "'clogged', 'drained' or 'timeout' (ASCII, NUL-padded)"),
    "n_remaining": ("<i4", "N, particles left in the hopper at the end"),
    "n_exited": ("<i4", "particles whose centre fell below the exit (finite exit time)"),
    "n_out": ("<i4", "n = N0 - N, particles that flowed out"),
    "t_end": ("<f8", "simulated time from opening to the end [b<R>/F0]"),
    "t_settle": ("<f8", "simulated time of the settling phase [b<R>/F0]"),
    "steps": ("<i8", "integration steps, settling included"),
    "force_evals": ("<i8", "velocity evaluations (RK stages)"),
    "cg_iters": ("<i8", "conjugate-gradient iterations, all stages (0 for lagged)"),
    "wall_time": ("<f8", "wall-clock seconds of the batch divided by its trials [s]"),
    "arch_size": ("<i4", "particles in the clogging arch (0: none)"),
}
"""Per-trial physical columns of ``/trials``: name -> (dtype, description)."""

INDEX_COLUMNS: dict[str, tuple[str, str]] = {
    "exit_times_offset": ("<i8", "first row of the trial in /observables/exit_times (n_particles rows)"),
    "final_offset": ("<i8", "first row of the trial in /particles/final/* (n_remaining rows)"),
    "arch_offset": ("<i8", "first row of the trial in /particles/arch/ids (arch_size rows)"),
    "append_index": ("<i4", "which /hopper/appends/<NNNNNN> group wrote the trial"),
}
"""Per-trial bookkeeping columns of ``/trials``: name -> (dtype, description)."""

FRAME_COLUMNS: dict[str, tuple[str, str]] = {
    "n_frames": ("<i4", "frames stored for the trial (0: none; hopper sim --save-every)"),
    "frames_offset": ("<i8", "first row of the trial in /particles/frames/position and /step (n_frames rows)"),
    "frame_radii_offset": (
        "<i8",
        "first row of the trial in /particles/frames/radius (n_particles rows if n_frames > 0, else none)",
    ),
}
"""Per-trial columns of ``/trials`` added by schema 1.1 (frames in the flat 1.1
layout): name -> (dtype, description).  Reading a 1.0 file fills them with 0.
Schema 1.2 writes no frames there (``n_frames`` = 0 on disk for its trials)."""

TRAJECTORY_COLUMNS: dict[str, tuple[str, str]] = {
    "trajectory_frames": (
        "<i4",
        "frames in /particles/trial_<row>/position, an H5MD time series (0: none; hopper sim --save-every)",
    ),
}
"""Per-trial columns of ``/trials`` added by schema 1.2 (frames as H5MD time
series): name -> (dtype, description).  Reading an older file fills them with 0."""

CERTIFICATE_COLUMNS: dict[str, tuple[str, str]] = {
    "t_certified": (
        "<f8",
        "time from opening of the first check at which the clog certificate held "
        "(kernels/clog_certificate.py) [b<R>/F0]; NaN: never",
    ),
    "steps_certified": ("<i8", "the trial's steps (settling included) at that check; -1: never"),
    "n_left_certified": ("<i4", "N, particles in the hopper, at that check; -1: never"),
    "arch_certified": (
        "<i4",
        "1: the arch of the state at that check is the final arch, 0: it is not; "
        "-1: not compared (never held, not clogged, or the trial ended there)",
    ),
}
"""Per-trial columns of ``/trials`` added by schema 1.3: where the clog certificate
held first (a trial with ``protocol.clog_test = "threshold"`` runs on past it, so
these validate the certificate on it).  Reading an older file fills them with
:data:`CERTIFICATE_UNSET` (its trials did not record it)."""

CERTIFICATE_UNSET = {"t_certified": math.nan, "steps_certified": -1, "n_left_certified": -1, "arch_certified": -1}
"""The value of each certificate column for a trial that did not record it."""

TRAJECTORY_PREFIX = "particles/trial_"
"""Trial k's H5MD particles group is ``TRAJECTORY_PREFIX + f"{k:06d}"``."""


def trajectory_group(k: int) -> str:
    """HDF5 path of the H5MD particles group holding trial k's frames (schema 1.2)."""
    return f"{TRAJECTORY_PREFIX}{k:06d}"


@dataclass(frozen=True)
class _Ragged:
    """A flat dataset holding a variable number of rows per trial."""

    path: str
    result_field: str
    """The TrialResult attribute holding the trial's rows."""
    dtype: str
    row_shape: tuple[int, ...]
    offset_column: str
    count_column: str
    unit: str
    description: str
    gate_column: str | None = None
    """If set, a trial has count_column rows only where this column is > 0, else none."""
    since_minor: int = 0
    """The schema minor version that added the dataset (absent from older files)."""
    lazy: bool = False
    """Not loaded by open_archive; read on demand (the frames' positions)."""

    def counts(self, trials: dict[str, np.ndarray]) -> np.ndarray:
        count = trials[self.count_column].astype(np.int64)
        return count if self.gate_column is None else np.where(trials[self.gate_column] > 0, count, 0)

    def shape_of_row(self, n_particles: int) -> tuple[int, ...]:
        """row_shape with -1 (one row per particle) replaced by n_particles."""
        return tuple(n_particles if n == -1 else n for n in self.row_shape)


_RAGGED = (
    _Ragged(
        "observables/exit_times",
        "exit_times",
        "<f8",
        (),
        "exit_times_offset",
        "n_particles",
        "b<R>/F0",
        "time after opening at which each particle's centre first fell below y = 0, in particle-id order; NaN: never",
    ),
    _Ragged(
        "particles/final/ids",
        "final_ids",
        "<i4",
        (),
        "final_offset",
        "n_remaining",
        "",
        "ids of the particles left in the hopper at the end",
    ),
    _Ragged(
        "particles/final/position", "final_positions", "<f8", (2,), "final_offset", "n_remaining", "<R>", "their centres (x, y)"
    ),
    _Ragged("particles/final/radius", "final_radii", "<f8", (), "final_offset", "n_remaining", "<R>", "their radii"),
    _Ragged(
        "particles/arch/ids",
        "arch_ids",
        "<i4",
        (),
        "arch_offset",
        "arch_size",
        "",
        "ids of the clogging arch, lowest first from the left",
    ),
    _Ragged(
        "particles/frames/position",
        "frames",
        "<f4",
        (-1, 2),
        "frames_offset",
        "n_frames",
        "<R>",
        "centres (x, y) of every particle, in id order, at each stored frame; NaN: the particle had left the computation",
        since_minor=1,
        lazy=True,
    ),
    _Ragged(
        "particles/frames/step",
        "frame_steps",
        "<i8",
        (),
        "frames_offset",
        "n_frames",
        "",
        "the trial's integration step count (settling included) at each stored frame",
        since_minor=1,
    ),
    _Ragged(
        "particles/frames/radius",
        "",
        "<f8",
        (),
        "frame_radii_offset",
        "n_particles",
        "<R>",
        "radii of every particle, in id order, for the trials with frames (drawn from the configuration and seed when archived)",
        gate_column="n_frames",
        since_minor=1,
    ),
)
_RAGGED_BY_PATH = {spec.path: spec for spec in _RAGGED}
_COLUMNS = {**TRIAL_COLUMNS, **INDEX_COLUMNS, **FRAME_COLUMNS, **TRAJECTORY_COLUMNS, **CERTIFICATE_COLUMNS}
"""Every /trials column this hopper writes."""
_FRAME_RADII = "particles/frames/radius"
_PARTICLE_GROUPS = ("particles/final", "particles/arch", "particles/frames")
_POSITION_CHUNK_BYTES = 1 << 18  # target chunk size of /particles/frames/position

_CHUNK_ROWS = 16384  # rows per chunk of the flat ragged datasets
_MAX_COMPACT = 60000  # links/attributes a group keeps in its object header (see _group)
_TRIAL_CHUNK_ROWS = 1024  # rows per chunk of the /trials columns


class ArchiveError(Exception):
    """The archive cannot be read or written as asked (one-line message)."""


# -- reading ------------------------------------------------------------------


@dataclass(frozen=True)
class _Trajectory:
    """What :func:`open_archive` loads of one trial's H5MD time series."""

    steps: np.ndarray
    """(n_frames,) int64: the trial's step count at each frame, settling included."""
    times: np.ndarray
    """(n_frames,) float64 [b<R>/F0]: step x dt."""
    radii: np.ndarray
    """(n_particles,) float64 [<R>]."""


@dataclass(frozen=True, eq=False)
class Campaign:
    """A campaign archive loaded into memory (the file is closed; the frames'
    positions, the bulk of a file with frames, are read on demand by :meth:`frames`).

    Attributes:
        path: the file it was read from.
        schema_version: (major, minor) of the file.
        config: the campaign's base configuration; ``scene.w_over_d`` and
            ``physics.g`` are those of the first append, each trial's own condition
            is in ``trials`` (see :meth:`config_of`).
        config_json: the configuration exactly as stored.
        provenance: who/what created the file (the first append's provenance).
        appends: provenance of every append, in order; ``trials["append_index"]``
            points into it.
        creator: H5MD creator, ``{"name": "hopper", "version": ...}``.
        author: H5MD author name.
        trials: the per-trial table, one 1-D array of length ``n_trials`` per
            column (:data:`TRIAL_COLUMNS`, :data:`INDEX_COLUMNS`,
            :data:`FRAME_COLUMNS` (all 0 for a schema 1.0 file),
            :data:`TRAJECTORY_COLUMNS` (all 0 before 1.2), :data:`CERTIFICATE_COLUMNS`
            (:data:`CERTIFICATE_UNSET` before 1.3) and any column a newer
            minor version added); ``outcome`` is decoded to str (``<U8``).
            Here ``n_frames`` counts the trial's frames in either layout (on
            disk, ``/trials/n_frames`` counts those of the 1.1 layout only).
    """

    path: str
    schema_version: tuple[int, int]
    config: SimConfig
    config_json: str
    provenance: dict[str, Any]
    appends: list[dict[str, Any]]
    creator: dict[str, str]
    author: str
    trials: dict[str, np.ndarray] = field(repr=False)
    ragged: dict[str, np.ndarray] = field(repr=False)
    """Flat ragged datasets by HDF5 path (e.g. ``observables/exit_times``), all but
    ``particles/frames/position`` (see :meth:`frames`)."""
    trajectories: dict[int, "_Trajectory"] = field(default_factory=dict, repr=False)
    """Trial row -> steps, times and radii of its H5MD time series (schema 1.2);
    the positions are read by :meth:`frames`."""

    @property
    def n_trials(self) -> int:
        return int(len(self.trials["seed"]))

    def _rows(self, k: int, ragged_path: str) -> np.ndarray:
        k = range(self.n_trials)[k]  # IndexError when out of range; negative k allowed
        spec = _RAGGED_BY_PATH[ragged_path]
        start = int(self.trials[spec.offset_column][k])
        count = int(self.trials[spec.count_column][k])
        if spec.gate_column is not None and int(self.trials[spec.gate_column][k]) <= 0:
            count = 0
        stop = start + count
        return self.ragged[ragged_path][start:stop].copy()

    def exit_times(self, k: int) -> np.ndarray:
        """(n_particles,) float64 [b<R>/F0]: exit time of each particle id of trial
        k after opening; NaN if it never left."""
        return self._rows(k, "observables/exit_times")

    def final_state(self, k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Particles left in the hopper at the end of trial k: ids (n_remaining,)
        int32, positions (n_remaining, 2) float64 [<R>], radii (n_remaining,)
        float64 [<R>]."""
        return (
            self._rows(k, "particles/final/ids"),
            self._rows(k, "particles/final/position"),
            self._rows(k, "particles/final/radius"),
        )

    def arch_ids(self, k: int) -> np.ndarray:
        """(arch_size,) int32: ids of trial k's clogging arch (empty: none)."""
        return self._rows(k, "particles/arch/ids")

    def frames(self, k: int) -> tuple[np.ndarray, np.ndarray]:
        """Trial k's stored frames: positions (n_frames, n_particles, 2) float32
        [<R>] (every particle id, NaN once it had left the computation) and steps
        (n_frames,) int64 (the trial's step count, settling included, at each
        frame); n_frames = 0 when the trial stored none.

        The positions are read from the file now (``self.path``), not at open.
        """
        k = range(self.n_trials)[k]
        if k in self.trajectories:
            return self._trajectory_positions(k), self.trajectories[k].steps.copy()
        steps = self._rows(k, "particles/frames/step")
        n_particles = int(self.trials["n_particles"][k])
        if len(steps) == 0:
            return np.zeros((0, n_particles, 2), dtype=np.float32), steps
        start, stop = int(self.trials["frames_offset"][k]), int(self.trials["frames_offset"][k]) + len(steps)
        try:
            with h5py.File(self.path, "r") as f:
                ds = f["particles/frames/position"]
                if (
                    ds.shape[0] < stop
                    or ds.shape[1:] != (n_particles, 2)
                    or len(f["trials/seed"]) <= k
                    or int(f["trials/seed"][k]) != int(self.trials["seed"][k])
                    or not np.array_equal(f["particles/frames/step"][start:stop], steps)
                ):
                    raise ArchiveError(f"archive {self.path} changed since it was opened; open it again")
                positions = ds[start:stop]
        except ArchiveError:
            raise
        except (OSError, RuntimeError, KeyError, ValueError) as exc:
            raise ArchiveError(f"archive {self.path} is corrupted: {_one_line(exc)}") from exc
        return positions.astype(np.float32, copy=False), steps

    def _trajectory_positions(self, k: int) -> np.ndarray:
        """Trial k's ``position/value`` (n_frames, n_particles, 2) float32, read now."""
        group, steps = trajectory_group(k), self.trajectories[k].steps
        try:
            with h5py.File(self.path, "r") as f:
                element = f.get(f"{group}/position")
                if (
                    not isinstance(element, h5py.Group)
                    or len(f["trials/seed"]) <= k
                    or int(f["trials/seed"][k]) != int(self.trials["seed"][k])
                    or not np.array_equal(element["step"][...], steps)
                ):
                    raise ArchiveError(f"archive {self.path} changed since it was opened; open it again")
                positions = element["value"][...]
        except ArchiveError:
            raise
        except (OSError, RuntimeError, KeyError, ValueError) as exc:
            raise ArchiveError(f"archive {self.path} is corrupted: {_one_line(exc)}") from exc
        return positions.astype(np.float32, copy=False)

    def frame_radii(self, k: int) -> np.ndarray:
        """(n_particles,) float64 [<R>]: radius of every particle id of trial k,
        stored with its frames (the rows of :meth:`frames`); empty when the trial
        stored no frames."""
        k = range(self.n_trials)[k]
        if k in self.trajectories:
            return self.trajectories[k].radii.copy()
        return self._rows(k, _FRAME_RADII)

    def frame_times(self, k: int) -> np.ndarray:
        """(n_frames,) float64 [b<R>/F0]: simulated time of each of trial k's frames
        since the trial started, settling included (step x ``numerics.dt``; the exit
        opened at ``t_settle``); empty when the trial stored no frames."""
        k = range(self.n_trials)[k]
        if k in self.trajectories:
            return self.trajectories[k].times.copy()
        return self._rows(k, "particles/frames/step") * float(self.config_of(k).numerics.dt)

    def config_of(self, k: int) -> SimConfig:
        """The full configuration trial k ran with (base config at its condition)."""
        k = range(self.n_trials)[k]
        return self.config.with_condition(float(self.trials["w_over_d"][k]), float(self.trials["g"][k]))

    def result(self, k: int) -> TrialResult:
        """Trial k as the engine produced it (``message`` is empty; ``frames`` and
        ``frame_steps`` as :meth:`frames` returns them, read from the file)."""
        k = range(self.n_trials)[k]
        t = self.trials
        ids, positions, radii = self.final_state(k)
        frames, frame_steps = self.frames(k)
        return TrialResult(
            seed=int(t["seed"][k]),
            w_over_d=float(t["w_over_d"][k]),
            g=float(t["g"][k]),
            n_particles=int(t["n_particles"][k]),
            outcome=str(t["outcome"][k]),
            n_remaining=int(t["n_remaining"][k]),
            n_exited=int(t["n_exited"][k]),
            t_end=float(t["t_end"][k]),
            t_settle=float(t["t_settle"][k]),
            steps=int(t["steps"][k]),
            force_evals=int(t["force_evals"][k]),
            cg_iters=int(t["cg_iters"][k]),
            wall_time=float(t["wall_time"][k]),
            exit_times=self.exit_times(k),
            final_ids=ids,
            final_positions=positions,
            final_radii=radii,
            arch_ids=self.arch_ids(k),
            frames=frames,
            frame_steps=frame_steps,
            t_certified=float(t["t_certified"][k]),
            steps_certified=int(t["steps_certified"][k]),
            n_left_certified=int(t["n_left_certified"][k]),
            arch_certified=int(t["arch_certified"][k]),
        )

    def seed_coverage(self) -> list[SeedCoverage]:
        """Per condition, how its trials cover their sweep's seeds k = 0, 1, ...
        (holes: trials unfinished when a launch stopped, or stopped as unstable);
        empty for an archive made by `hopper sim` (:func:`hopper.seeds.seed_coverage`)."""
        return seed_coverage(self.trials, self.appends)

    def conditions(self) -> list[dict[str, Any]]:
        """Per-condition counts, sorted by (w/d, g).

        Each entry: ``w_over_d``, ``g``, ``n_trials``, one count per archived
        outcome (``clogged``, ``drained``, ``timeout``) and ``mean_n_out_clogged``
        (mean n = N0 - N over the clogged trials; NaN if none clogged).
        """
        t = self.trials
        pairs = sorted(set(zip(t["w_over_d"].tolist(), t["g"].tolist())))
        rows = []
        for w, g in pairs:
            sel = (t["w_over_d"] == w) & (t["g"] == g)
            outcome = t["outcome"][sel]
            row: dict[str, Any] = {"w_over_d": w, "g": g, "n_trials": int(sel.sum())}
            for name in ARCHIVED_OUTCOMES:
                row[name] = int((outcome == name).sum())
            n_out_clogged = t["n_out"][sel][outcome == CLOGGED]
            row["mean_n_out_clogged"] = float(n_out_clogged.mean()) if len(n_out_clogged) else math.nan
            rows.append(row)
        return rows


def open_archive(path: str | os.PathLike) -> Campaign:
    """Read and validate a campaign archive.

    Raises ArchiveError for a missing file, a file that is not HDF5, an HDF5 file
    that is not a hopper archive, an unknown major schema version, a missing
    required group/dataset/attribute, inconsistent tables, or corrupted data
    (failed checksums).
    """
    path = os.fspath(path)
    if not os.path.exists(path):
        raise ArchiveError(f"no such archive: {path}")
    try:
        is_hdf5 = os.path.isfile(path) and h5py.is_hdf5(path)
    except OSError as exc:
        raise ArchiveError(f"cannot read {path}: {_one_line(exc)}") from exc
    if not is_hdf5:
        raise ArchiveError(f"{path} is not an HDF5 file")
    try:
        with h5py.File(path, "r") as f:
            return _read(f, path)
    except ArchiveError:
        raise
    except (OSError, RuntimeError, KeyError, ValueError) as exc:
        raise ArchiveError(f"archive {path} is corrupted: {_one_line(exc)}") from exc


#: The configuration fields that ``across_numerics`` lets differ between archives
#: analysed together: how the equations are integrated, not what they are.
NUMERICS_PREFIX = "numerics."
#: The configuration fields that never change a result (:class:`hopper.config.Tuning`):
#: archives compare and append across them.
TUNING_PREFIX = TUNING_SECTION + "."


def load_trials(
    paths: Sequence[str | os.PathLike], across_numerics: bool = False, leading_seeds: bool = False
) -> dict[str, np.ndarray]:
    """Concatenate the per-trial tables (:data:`TRIAL_COLUMNS`) of several archives.

    The archives must share one base configuration, and no (w/d, g, seed) may
    appear twice (the same trial counted twice would bias every estimate).
    across_numerics: the archives may differ in their numerics (integrator, dt,
    solver, ...) too, e.g. RK4 at g = 1e-2 and the implicit method at g = 1e-3 in
    one g-sweep, but each condition (w/d, g) must then come from archives of one
    numerics (a point averaged over two methods would hide their difference).
    leading_seeds: keep of each archive's conditions only the trials k = 0 .. n-1
    before the first hole in its sweep's seed sequence (:meth:`Campaign.seed_coverage`):
    an unbiased subset of a campaign whose launch stopped before its slow trials ended.
    ``outcome`` is decoded to str.  Raises ArchiveError on an empty list, zero
    trials in total, mismatched configurations or a repeated trial.
    """
    if not paths:
        raise ArchiveError("no archives given")
    campaigns = [open_archive(p) for p in paths]
    first = campaigns[0]
    ignore = (NUMERICS_PREFIX,) if across_numerics else ()
    for other in campaigns[1:]:
        diff = _config_difference(first.config, other.config, ignore)
        if diff:
            raise ArchiveError(
                f"{first.path} and {other.path} were made with different configurations ({diff}); analyse them separately"
            )
    if across_numerics:
        numerics_of: dict[tuple[float, float], Campaign] = {}
        for c in campaigns:
            for cond in set(zip(c.trials["w_over_d"].tolist(), c.trials["g"].tolist())):
                holder = numerics_of.setdefault(cond, c)
                if holder is not c and holder.config.numerics != c.config.numerics:
                    raise ArchiveError(
                        f"w/d = {cond[0]:g}, g = {cond[1]:g} is in {holder.path} and in {c.path}, made with different numerics "
                        f"({_config_difference(holder.config, c.config)}); one condition must come from one method"
                    )
    keep = [leading_mask(c.trials, c.appends) if leading_seeds else slice(None) for c in campaigns]
    table = {name: np.concatenate([c.trials[name][k] for c, k in zip(campaigns, keep)]) for name in TRIAL_COLUMNS}
    if len(table["seed"]) == 0:
        raise ArchiveError(f"no trials in {', '.join(c.path for c in campaigns)}")
    seen: dict[tuple[float, float, int], str] = {}
    for c in campaigns:
        for key in _trial_keys(c.trials):
            if key in seen:
                raise ArchiveError(f"trial {_describe_key(key)} is in both {seen[key]} and {c.path}")
            seen[key] = c.path
    return table


def group_by_configuration(paths: Sequence[str | os.PathLike], across_numerics: bool = False) -> list[tuple[str, list[str]]]:
    """Split archives into groups of one base configuration (those that
    :func:`load_trials` can analyse together), in the order first seen.  Each
    group gets a label naming its values of the fields that differ between the
    groups, e.g. 'n_particles-100_half_width-10' ('' for a single group).
    across_numerics: archives that differ only in their numerics share a group."""
    campaigns = [open_archive(p) for p in paths]
    ignore = (NUMERICS_PREFIX,) if across_numerics else ()
    groups: list[tuple[SimConfig, list[str]]] = []
    for c in campaigns:
        for config, members in groups:
            if not _config_difference(config, c.config, ignore):
                members.append(c.path)
                break
        else:
            groups.append((c.config, [c.path]))
    if len(groups) == 1:
        return [("", groups[0][1])]
    flat = [_flatten(cfg.to_dict(), keep_none=True) for cfg, _ in groups]
    differing = [k for k in sorted(set().union(*flat)) if k not in ("scene.w_over_d", "physics.g")
                 and not k.startswith(ignore) and len({repr(f.get(k)) for f in flat}) > 1]  # fmt: skip
    labels = []
    for f in flat:
        parts = [f"{k.split('.')[-1]}-{f.get(k)!s}" for k in differing[:3]]
        labels.append(re.sub(r"[^A-Za-z0-9._-]+", "-", "_".join(parts)))
    labels = [lab if labels.count(lab) == 1 else f"{lab}_{k}" for k, lab in enumerate(labels)]
    return [(label, members) for label, (_, members) in zip(labels, groups)]


def _read(f: h5py.File, path: str) -> Campaign:
    if "hopper" not in f or "schema_version" not in f["hopper"].attrs:
        raise ArchiveError(f"{path} is an HDF5 file but not a hopper archive (no /hopper group with a schema_version)")
    hopper = f["hopper"]
    version = np.asarray(hopper.attrs["schema_version"]).ravel()
    if version.shape != (2,) or not np.issubdtype(version.dtype, np.integer):
        raise ArchiveError(f"archive {path} has an invalid schema_version {version.tolist()!r}")
    major, minor = int(version[0]), int(version[1])
    if major != SCHEMA_VERSION[0]:
        raise ArchiveError(
            f"archive {path} has schema version {major}.{minor}; hopper {__version__} reads only "
            f"major version {SCHEMA_VERSION[0]} (use a matching hopper release)"
        )
    for group in ("h5md", "h5md/creator", "h5md/author", "hopper/provenance", "hopper/appends", "trials"):
        if not isinstance(f.get(group), h5py.Group):
            raise ArchiveError(f"archive {path} is missing the required group /{group}")
    if "config_json" not in hopper.attrs:
        raise ArchiveError(f"archive {path} is missing the required attribute /hopper config_json")
    required_columns = (
        *TRIAL_COLUMNS,
        *INDEX_COLUMNS,
        *(FRAME_COLUMNS if minor >= 1 else ()),
        *(TRAJECTORY_COLUMNS if minor >= 2 else ()),
        *(CERTIFICATE_COLUMNS if minor >= 3 else ()),
    )
    for name in required_columns:
        if not isinstance(f["trials"].get(name), h5py.Dataset):
            raise ArchiveError(f"archive {path} is missing the required dataset /trials/{name}")
    present = [spec for spec in _RAGGED if spec.since_minor <= minor]
    for spec in present:
        if not isinstance(f.get(spec.path), h5py.Dataset):
            raise ArchiveError(f"archive {path} is missing the required dataset /{spec.path}")

    config_json = _attr_to_python(hopper.attrs["config_json"])
    try:
        config = _config_from_json(config_json, lenient=minor > SCHEMA_VERSION[1])
    except (ValueError, TypeError) as exc:  # json.JSONDecodeError and ConfigError are ValueErrors
        raise ArchiveError(f"archive {path} has an invalid configuration: {_one_line(exc)}") from exc

    trials: dict[str, np.ndarray] = {}
    for name, ds in f["trials"].items():
        if isinstance(ds, h5py.Dataset) and ds.ndim == 1:
            trials[name] = ds[...]
    lengths = {len(a) for a in trials.values()}
    if len(lengths) != 1:
        raise ArchiveError(f"archive {path} is inconsistent: /trials columns differ in length")
    trials["outcome"] = trials["outcome"].astype("U8")
    n_trials = lengths.pop()
    older = {**(FRAME_COLUMNS if minor < 1 else {}), **(TRAJECTORY_COLUMNS if minor < 2 else {}),
             **(CERTIFICATE_COLUMNS if minor < 3 else {})}  # fmt: skip
    for name, (dtype, _) in older.items():  # frames of a layout the file predates: none; no certificate record
        trials[name] = np.full(n_trials, CERTIFICATE_UNSET.get(name, 0), dtype=dtype)

    n_particles = config.scene.n_particles
    ragged: dict[str, np.ndarray] = {}
    shapes: dict[str, tuple[int, ...]] = {}
    for spec in _RAGGED:
        row_shape = spec.shape_of_row(n_particles)
        if spec.since_minor > minor:  # an older file: the dataset is empty
            shape = shapes[spec.path] = (0, *row_shape)
            if not spec.lazy:
                ragged[spec.path] = np.zeros(shape, dtype=spec.dtype)
        else:
            shape = shapes[spec.path] = f[spec.path].shape
            if not spec.lazy:
                ragged[spec.path] = f[spec.path][...]
        if shape[1:] != row_shape:
            raise ArchiveError(f"archive {path} is inconsistent: /{spec.path} has shape {shape}")
        start, count = trials[spec.offset_column], spec.counts(trials)
        if len(start) and (start.min() < 0 or count.min() < 0 or (start + count).max() > shape[0]):
            raise ArchiveError(f"archive {path} is inconsistent: /trials/{spec.offset_column} points past /{spec.path}")
    if shapes["particles/frames/position"][0] != shapes["particles/frames/step"][0]:
        raise ArchiveError(f"archive {path} is inconsistent: /particles/frames/position and /step differ in length")
    trajectories = _read_trajectories(f, path, trials, n_particles)
    trials["n_frames"] = trials["n_frames"] + trials["trajectory_frames"]  # either layout

    appends = [_attrs_to_dict(f["hopper/appends"][name].attrs) for name in sorted(f["hopper/appends"])]
    creator = f["h5md/creator"].attrs
    return Campaign(
        path=path,
        schema_version=(major, minor),
        config=config,
        config_json=config_json,
        provenance=_attrs_to_dict(f["hopper/provenance"].attrs),
        appends=appends,
        creator={
            "name": str(_attr_to_python(creator.get("name", ""))),
            "version": str(_attr_to_python(creator.get("version", ""))),
        },
        author=str(_attr_to_python(f["h5md/author"].attrs.get("name", ""))),
        trials=trials,
        ragged=ragged,
        trajectories=trajectories,
    )


def _read_trajectories(f: h5py.File, path: str, trials: dict[str, np.ndarray], n_particles: int) -> dict[int, _Trajectory]:
    """Steps, times and radii of every trial's H5MD time series, checked against
    ``/trials/trajectory_frames`` (the positions are read on demand)."""
    out: dict[int, _Trajectory] = {}
    for k in np.flatnonzero(trials["trajectory_frames"]).tolist():
        n_frames, group = int(trials["trajectory_frames"][k]), trajectory_group(k)
        if n_frames < 0 or int(trials["n_frames"][k]) != 0:
            raise ArchiveError(f"archive {path} is inconsistent: /trials/trajectory_frames[{k}] = {n_frames}")
        expected = {
            "position/value": (n_frames, n_particles, 2),
            "position/step": (n_frames,),
            "position/time": (n_frames,),
            "radius": (n_particles,),
        }
        for name, shape in expected.items():
            ds = f.get(f"{group}/{name}")
            if not isinstance(ds, h5py.Dataset):
                raise ArchiveError(f"archive {path} is missing the required dataset /{group}/{name}")
            if ds.shape != shape:
                raise ArchiveError(f"archive {path} is inconsistent: /{group}/{name} has shape {ds.shape}, expected {shape}")
        out[k] = _Trajectory(
            steps=f[f"{group}/position/step"][...].astype(np.int64, copy=False),
            times=f[f"{group}/position/time"][...].astype(np.float64, copy=False),
            radii=f[f"{group}/radius"][...].astype(np.float64, copy=False),
        )
    return out


def _config_from_json(text: str, lenient: bool) -> SimConfig:
    """SimConfig from stored JSON; ``lenient`` drops fields this hopper does not know
    (a newer minor schema may have added some)."""
    d = json.loads(text)
    if not isinstance(d, dict):
        raise ValueError("config_json is not a JSON object")
    if lenient:
        sections = {"scene": Scene, "physics": Physics, "numerics": Numerics, "protocol": Protocol, TUNING_SECTION: Tuning}
        trimmed = {"preset": d["preset"]} if "preset" in d else {}
        for key, klass in sections.items():
            if isinstance(d.get(key), dict):
                names = {f.name for f in fields(klass)}
                trimmed[key] = {k: v for k, v in d[key].items() if k in names}
        d = trimmed
    return SimConfig.from_dict(d)


# -- writing ------------------------------------------------------------------


def tuning_provenance(config: SimConfig) -> dict[str, str]:
    """What an append records of the configuration's Tuning: how fast its trials
    ran, never what they are (appends of other tunings share one archive)."""
    return {"tuning": json.dumps(asdict(config.tuning), sort_keys=True)}


def _check_append(path: str, config: SimConfig, results: Sequence[TrialResult]) -> Campaign:
    """The archive at path, if these results may be appended to it: a schema this
    hopper writes, the same configuration, none of its trials again."""
    campaign = open_archive(path)
    if campaign.schema_version[1] > SCHEMA_VERSION[1]:
        raise ArchiveError(
            f"archive {path} has schema version {campaign.schema_version[0]}.{campaign.schema_version[1]}, "
            f"newer than hopper {__version__} writes ({SCHEMA_VERSION[0]}.{SCHEMA_VERSION[1]}); "
            "append with a newer hopper"
        )
    diff = _config_difference(campaign.config, config)
    if diff:
        raise ArchiveError(f"archive {path} was made with a different configuration ({diff}); use a new file")
    present = set(_trial_keys(campaign.trials))
    for r in results:
        key = _key(r)
        if key in present:
            raise ArchiveError(f"trial {_describe_key(key)} is already in archive {path}")
    return campaign


def append_trials(
    path: str | os.PathLike,
    config: SimConfig,
    results: Sequence[TrialResult],
    provenance: dict[str, Any],
) -> None:
    """Add finished trials to a campaign archive, creating it if missing.

    Args:
        path: the campaign file.
        config: the base configuration the trials ran with; must match the file's
            (scene.w_over_d and physics.g aside: each result carries its own).
        results: trials with outcome clogged, drained or timeout; an ``unstable``
            result is refused, so is a (w/d, g, seed) already in the file or given
            twice.  A result's ``frames``/``frame_steps`` are stored when not
            empty, with the radii of every particle drawn anew from the
            configuration and seed (:func:`hopper.scene.initial_state`, as the
            engine does); a result with frames whose ``final_radii`` are not those
            radii (a run from a constructed initial state) is refused.
        provenance: str/int/float/bool values (package version, git commit, Warp
            version, device, precision, creation time, command line, ...); other
            values are stored as their JSON text.  Recorded for every append in
            ``/hopper/appends``; the first one also in ``/hopper/provenance``.

    Nothing is written unless every check passes; the write itself is atomic
    (module docstring).  Appending an empty list to an existing file only checks
    the configuration.  Appending trials to a file of an older schema (1.0, 1.1)
    upgrades it to 1.2 (the new columns 0 for the trials already there, whose
    frames, if any, stay where they are); that append's ``/hopper/appends`` entry
    records e.g. ``schema_upgrade = "1.1 -> 1.2"``.  A result's frames are written
    as an H5MD time series, ``/particles/trial_<row>`` (module docstring).
    """
    path = os.fspath(path)
    results = list(results)
    frame_radii = _check_results(config, results)
    with _directory_guard(path) as dir_fd:
        exists = os.path.exists(path)
        if exists:
            campaign = _check_append(path, config, results)
            if not results:
                return
        tmp = path + ".tmp"
        try:
            # The new file is built in memory and reaches the disk in one plain
            # write: a full disk fails that write with an OSError.  HDF5 itself
            # never writes to the disk, as it does not recover from a failed write
            # (a failed flush left the file open in the library, with tracebacks
            # at every later clean-up, and then crashed the process).
            image = io.BytesIO()
            with h5py.File(image, "w", libver=_LIBVER) as f:
                extra: dict[str, Any] = tuning_provenance(config)
                if not exists:
                    _create_layout(f, config, provenance)
                else:
                    _compact_copy(path, f)
                    if campaign.schema_version[1] < SCHEMA_VERSION[1]:
                        _upgrade_layout(f, config, campaign.n_trials, campaign.schema_version[1])
                        extra["schema_upgrade"] = (
                            f"{campaign.schema_version[0]}.{campaign.schema_version[1]} -> "
                            f"{SCHEMA_VERSION[0]}.{SCHEMA_VERSION[1]}"
                        )
                _write_trials(f, config, results, frame_radii, {**provenance, **extra})
            with open(tmp, "wb") as out:
                out.write(image.getbuffer())
            del image
            _fsync(tmp)
            os.replace(tmp, path)
        except BaseException as exc:
            # the clean-up must not replace the error: where tmp could not be
            # created (its folder is a file, or gone) removing it fails too
            with contextlib.suppress(OSError):
                os.remove(tmp)
            if isinstance(exc, OSError):
                raise ArchiveError(f"could not write archive {path}: {_one_line(exc)}") from exc
            raise
        if dir_fd is not None:
            with contextlib.suppress(OSError):  # makes the rename durable; not every filesystem can
                os.fsync(dir_fd)


def _compact_copy(src: str, g: h5py.File) -> None:
    """Copy an archive into the empty file g object by object (HDF5's H5Ocopy:
    chunks as stored, no free space).  A byte copy would carry the space that
    earlier appends freed when they grew the datasets, and a sweep that merges
    trial by trial grew 16x larger than its data (8.7 MB for 210 trials of 100
    particles, 0.55 MB compact)."""
    with h5py.File(src, "r") as f:
        for key, value in f.attrs.items():
            g.attrs[key] = value
        for name in f:
            f.copy(f[name], g, name=name)


def _check_results(config: SimConfig, results: list[TrialResult]) -> list[np.ndarray | None]:
    """Refuse results that are not archivable, before anything touches the disk.

    Returns, per result, the radii (n_particles,) float64 to store with its frames
    (None: the result has no frames)."""
    n0 = config.scene.n_particles
    seen = set()
    frame_radii: list[np.ndarray | None] = []
    for r in results:
        where = f"trial {_describe_key(_key(r))}"
        if r.outcome == UNSTABLE:
            raise ArchiveError(f"{where} is unstable ({r.message or 'no message'}); unstable trials are not archived")
        if r.outcome not in ARCHIVED_OUTCOMES:
            raise ArchiveError(f"{where} has unknown outcome {r.outcome!r}; expected one of {', '.join(ARCHIVED_OUTCOMES)}")
        if not -(2**63) <= int(r.seed) < 2**63:
            raise ArchiveError(f"{where}: seed does not fit in int64")
        if r.n_particles != n0:
            raise ArchiveError(f"{where} has {r.n_particles} particles but the configuration has {n0}")
        if not 0 <= r.n_remaining <= r.n_particles:
            raise ArchiveError(f"{where} has n_remaining = {r.n_remaining} outside [0, {r.n_particles}]")
        expected = {
            "exit_times": (np.shape(r.exit_times), (r.n_particles,)),
            "final_ids": (np.shape(r.final_ids), (r.n_remaining,)),
            "final_positions": (np.shape(r.final_positions), (r.n_remaining, 2)),
            "final_radii": (np.shape(r.final_radii), (r.n_remaining,)),
        }
        for name, (shape, want) in expected.items():
            if shape != want:
                raise ArchiveError(f"{where}: {name} has shape {shape}, expected {want}")
        if np.ndim(r.arch_ids) != 1:
            raise ArchiveError(f"{where}: arch_ids must be 1-D, got shape {np.shape(r.arch_ids)}")
        frame_radii.append(_check_frames(config, r, where))
        if _key(r) in seen:
            raise ArchiveError(f"{where} is given twice")
        seen.add(_key(r))
    return frame_radii


def _check_frames(config: SimConfig, r: TrialResult, where: str) -> np.ndarray | None:
    """Check a result's frames; return the radii to store with them (None: no frames)."""
    frames, steps = np.shape(r.frames), np.shape(r.frame_steps)
    if len(frames) != 3 or frames[2] != 2 or (frames[0] and frames[1] != r.n_particles):
        raise ArchiveError(f"{where}: frames has shape {frames}, expected (n_frames, {r.n_particles}, 2)")
    if steps != frames[:1]:
        raise ArchiveError(f"{where}: frame_steps has shape {steps}, expected ({frames[0]},) like frames")
    if frames[0] == 0:
        return None
    if not np.issubdtype(np.asarray(r.frame_steps).dtype, np.integer):
        raise ArchiveError(f"{where}: frame_steps must be integers, got {np.asarray(r.frame_steps).dtype}")
    cfg = config.with_condition(r.w_over_d, r.g)
    _, radii = initial_state(cfg.scene, cfg.protocol.floor_y, int(r.seed))
    ids = np.asarray(r.final_ids, dtype=np.int64)
    if len(ids) and (ids.min() < 0 or ids.max() >= r.n_particles):
        raise ArchiveError(f"{where}: final_ids outside [0, {r.n_particles})")
    if not np.allclose(radii[ids], np.asarray(r.final_radii, dtype=np.float64), rtol=1e-12, atol=0.0):
        raise ArchiveError(
            f"{where}: its final radii are not the radii drawn from its configuration and seed, so the "
            "radii of its frames cannot be stored (a run from a constructed initial state?)"
        )
    return radii


def _create_layout(f: h5py.File, config: SimConfig, provenance: dict[str, Any]) -> None:
    """Groups, attributes and empty resizable datasets of a new archive."""
    h5md = _group(f, "h5md")
    _set_attrs(h5md, {"version": np.array(H5MD_VERSION, dtype="<i4")})
    _set_attrs(_group(h5md, "author"), {"name": str(provenance.get("author") or _user_name())})
    _set_attrs(_group(h5md, "creator"), {"name": "hopper", "version": __version__})

    hopper = _group(f, "hopper")
    flat = _flatten(config.to_dict())
    _set_attrs(
        hopper,
        {
            "schema_version": np.array(SCHEMA_VERSION, dtype="<i4"),
            "config_json": config.to_json(),
            **flat,
        },
    )
    _set_attrs(_group(hopper, "provenance"), provenance)
    _group(hopper, "appends")

    parameters = _group(f, "parameters")
    for key, value in flat.items():
        group_name, _, attr = key.rpartition(".")
        _set_attrs(_group(parameters, group_name) if group_name else parameters, {attr: value})

    trials = _group(f, "trials")
    for name, (dtype, description) in _COLUMNS.items():
        ds = _create_resizable(trials, name, dtype, (), _TRIAL_CHUNK_ROWS)
        _set_attrs(ds, {"description": description})
    _create_ragged(f, _RAGGED, config.scene.n_particles)


def _upgrade_layout(f: h5py.File, config: SimConfig, n_trials: int, minor: int) -> None:
    """Turn a file of schema 1.``minor`` (open for writing) into the current one:
    the columns it lacks, 0 for the trials already there, and the empty datasets."""
    added = {**(FRAME_COLUMNS if minor < 1 else {}), **(TRAJECTORY_COLUMNS if minor < 2 else {}),
             **(CERTIFICATE_COLUMNS if minor < 3 else {})}  # fmt: skip
    for name, (dtype, description) in added.items():
        ds = _create_resizable(f["trials"], name, dtype, (), _TRIAL_CHUNK_ROWS)
        _set_attrs(ds, {"description": description})
        _extend(ds, np.full(n_trials, CERTIFICATE_UNSET.get(name, 0), dtype=dtype))
    _create_ragged(f, [spec for spec in _RAGGED if spec.since_minor > minor], config.scene.n_particles)
    f["hopper"].attrs["schema_version"] = np.array(SCHEMA_VERSION, dtype="<i4")


def _create_ragged(f: h5py.File, specs: Sequence[_Ragged], n_particles: int) -> None:
    """Empty resizable ragged datasets (and the H5MD box of each particles group)."""
    for spec in specs:
        parent, _, name = spec.path.rpartition("/")
        row_shape = spec.shape_of_row(n_particles)
        row_bytes = np.dtype(spec.dtype).itemsize * math.prod(row_shape)
        chunk_rows = _CHUNK_ROWS if not row_shape else max(1, min(_CHUNK_ROWS, _POSITION_CHUNK_BYTES // row_bytes))
        ds = _create_resizable(_group(f, parent), name, spec.dtype, row_shape, chunk_rows)
        _set_attrs(
            ds,
            {
                "description": spec.description,
                "offset_column": f"/trials/{spec.offset_column}",
                "count_column": f"/trials/{spec.count_column}",
                **({"gate_column": f"/trials/{spec.gate_column}"} if spec.gate_column else {}),
                **({"unit": spec.unit} if spec.unit else {}),
            },
        )
        group = parent if parent.startswith("particles/") else None
        if group in _PARTICLE_GROUPS and "box" not in f[group]:  # H5MD: every particles group has a box
            _set_attrs(
                _group(f, f"{group}/box"),
                {
                    "dimension": np.int32(2),
                    "boundary": np.array([b"none", b"none"], dtype="S4"),
                },
            )


def _group(parent: h5py.Group, path: str) -> h5py.Group:
    """Open or create the group ``path`` (and its parents) below ``parent``.

    New groups keep their links and attributes in the object header, which HDF5
    >= 1.10 checksums, rather than in unchecksummed heaps, so corrupted metadata
    is detected on read instead of being read back as wrong values (or making
    HDF5 loop forever).
    """
    group = parent
    for name in path.split("/"):
        if name in group:
            group = group[name]
            continue
        gcpl = h5py.h5p.create(h5py.h5p.GROUP_CREATE)
        gcpl.set_attr_phase_change(_MAX_COMPACT, _MAX_COMPACT - 1)
        group = h5py.Group(h5py.h5g.create(group.id, name.encode(), gcpl=gcpl))
    return group


def _create_resizable(parent: h5py.Group, name: str, dtype: str, row_shape: tuple[int, ...], chunk_rows: int) -> h5py.Dataset:
    return parent.create_dataset(
        name,
        shape=(0, *row_shape),
        maxshape=(None, *row_shape),
        dtype=dtype,
        chunks=(chunk_rows, *row_shape),
        compression="gzip",
        compression_opts=4,
        shuffle=True,
        fletcher32=True,
    )


def _write_trials(
    f: h5py.File,
    config: SimConfig,
    results: list[TrialResult],
    frame_radii: list[np.ndarray | None],
    provenance: dict[str, Any],
) -> None:
    """Append one /hopper/appends entry and the results' rows to every table
    (``frame_radii`` as :func:`_check_results` returns them)."""
    appends = f["hopper/appends"]
    append_index = len(appends)
    _set_attrs(_group(appends, f"{append_index:06d}"), {**provenance, "n_trials": np.int64(len(results))})

    n_particles = int(config.scene.n_particles)
    offsets = {spec.offset_column: f[spec.path].shape[0] for spec in _RAGGED}
    columns: dict[str, list] = {name: [] for name in _COLUMNS}
    first_row = f["trials/seed"].shape[0]
    for row_index, (r, radii) in enumerate(zip(results, frame_radii), start=first_row):
        if radii is not None:
            _write_trajectory(f, trajectory_group(row_index), config, r, radii, row_index)
        row = {
            "seed": r.seed,
            "w_over_d": r.w_over_d,
            "g": r.g,
            "n_particles": r.n_particles,
            "outcome": r.outcome.encode("ascii"),
            "n_remaining": r.n_remaining,
            "n_exited": r.n_exited,
            "n_out": r.n_out,
            "t_end": r.t_end,
            "t_settle": r.t_settle,
            "steps": r.steps,
            "force_evals": r.force_evals,
            "cg_iters": r.cg_iters,
            "wall_time": r.wall_time,
            "arch_size": r.arch_size,
            "append_index": append_index,
            "exit_times_offset": offsets["exit_times_offset"],
            "final_offset": offsets["final_offset"],
            "arch_offset": offsets["arch_offset"],
            "n_frames": 0,  # the 1.1 layout's; this writer's frames are H5MD time series
            "frames_offset": offsets["frames_offset"],
            "frame_radii_offset": offsets["frame_radii_offset"],
            "trajectory_frames": 0 if radii is None else len(r.frame_steps),
            **{name: getattr(r, name) for name in CERTIFICATE_COLUMNS},
        }
        for name, value in row.items():
            columns[name].append(value)
        offsets["exit_times_offset"] += r.n_particles
        offsets["final_offset"] += r.n_remaining
        offsets["arch_offset"] += r.arch_size
    for name, (dtype, _) in _COLUMNS.items():
        _extend(f["trials"][name], np.asarray(columns[name], dtype=dtype))

    for spec in _RAGGED:
        if spec.since_minor >= 1:  # the 1.1 frames: not written any more
            continue
        row_shape = spec.shape_of_row(n_particles)
        parts = [np.asarray(getattr(r, spec.result_field), dtype=spec.dtype).reshape((-1, *row_shape)) for r in results]
        _extend(f[spec.path], np.concatenate([np.empty((0, *row_shape), spec.dtype), *parts]))


def _write_trajectory(f: h5py.File, group_path: str, config: SimConfig, r: TrialResult, radii: np.ndarray, row: int) -> None:
    """Trial ``row``'s frames as an H5MD 1.1 particles group: ``box``, the
    time-dependent element ``position/{value,step,time}`` and the fixed ``radius``."""
    cfg = config.with_condition(r.w_over_d, r.g)
    positions = np.asarray(r.frames, dtype=np.float32).reshape(-1, r.n_particles, 2)
    steps = np.asarray(r.frame_steps, dtype=np.int64)
    group = _group(f, group_path)
    _set_attrs(
        group,
        {
            "description": "frames of one trial (hopper sim --save-every): an H5MD particles group",
            "trial": np.int64(row),
            "seed": np.int64(r.seed),
            "w_over_d": float(r.w_over_d),
            "g": float(r.g),
        },
    )
    box = _group(group, "box")
    _set_attrs(box, {"dimension": np.int32(2), "boundary": np.array([b"none", b"none"], dtype="S4")})
    edges = _fixed(box, "edges", np.asarray(frame_box(positions, radii, cfg.scene), dtype=np.float64))
    _set_attrs(
        edges,
        {
            "unit": "<R>",
            "description": "placeholders (boundary none): the sides of the rectangle "
            "centred on the origin that holds the walls and every particle of every frame",
        },
    )
    element = _group(group, "position")
    row_bytes = 4 * 2 * r.n_particles
    chunk_rows = max(1, min(len(steps), _POSITION_CHUNK_BYTES // row_bytes))
    value = _create_resizable(element, "value", "<f4", (r.n_particles, 2), chunk_rows)
    _extend(value, positions)
    _set_attrs(
        value,
        {
            "unit": "<R>",
            "description": "centres (x, y) of every particle, in id order, at each frame; "
            "NaN: the particle had left the computation",
        },
    )
    step = _create_resizable(element, "step", "<i8", (), _CHUNK_ROWS)
    _extend(step, steps)
    _set_attrs(step, {"description": "the trial's integration step count at each frame, settling included"})
    time = _create_resizable(element, "time", "<f8", (), _CHUNK_ROWS)
    _extend(time, steps * float(cfg.numerics.dt))
    _set_attrs(
        time,
        {
            "unit": "b<R>/F0",
            "description": "simulated time since the trial started, settling "
            "included (step x numerics.dt); the exit opened at /trials/t_settle",
        },
    )
    radius = _fixed(group, "radius", np.asarray(radii, dtype=np.float64))
    _set_attrs(
        radius,
        {
            "unit": "<R>",
            "description": "radius of every particle, in id order (drawn from the configuration and seed when archived)",
        },
    )


def _fixed(parent: h5py.Group, name: str, data: np.ndarray) -> h5py.Dataset:
    """A time-independent H5MD element: a chunked, checksummed dataset of ``data``."""
    return parent.create_dataset(
        name, data=data, chunks=data.shape, compression="gzip", compression_opts=4, shuffle=True, fletcher32=True
    )


def frame_box(positions: np.ndarray, radii: np.ndarray, scene: Scene) -> tuple[float, float]:
    """(Lx, Ly) [<R>]: the sides of the smallest rectangle centred on the origin
    that holds every disk of ``positions`` (n_frames, N, 2) with ``radii`` (N,)
    where finite, the exit and, where there are side walls, the walls x = +-X (the
    box of an export, and the H5MD box's placeholder edges)."""
    xy = np.asarray(positions, dtype=np.float64).reshape(-1, len(radii), 2)
    rim = np.broadcast_to(np.asarray(radii, dtype=np.float64), xy.shape[:2])
    finite = np.isfinite(xy).all(axis=2)
    reach_x = np.abs(xy[..., 0])[finite] + rim[finite]
    reach_y = np.abs(xy[..., 1])[finite] + rim[finite]
    half_x = max(float(reach_x.max(initial=0.0)), scene.exit_half_width, scene.half_width or 0.0)
    return 2.0 * half_x, 2.0 * float(reach_y.max(initial=1.0))


def _extend(ds: h5py.Dataset, data: np.ndarray) -> None:
    if len(data) == 0:
        return
    n = ds.shape[0]
    ds.resize(n + len(data), axis=0)
    ds[n:] = data


@contextlib.contextmanager
def _directory_guard(path: str) -> Iterator[int | None]:
    """Hold an exclusive flock on the archive's directory (so two processes
    appending to one file do not lose each other's trials); yield its descriptor
    for fsync, or None where directories cannot be opened (Windows).  On
    filesystems without flock the append runs unlocked."""
    try:
        fd = os.open(os.path.dirname(os.path.abspath(path)), os.O_RDONLY)
    except OSError:
        yield None
        return
    try:
        try:
            import fcntl

            fcntl.flock(fd, fcntl.LOCK_EX)
        except (ImportError, OSError):
            pass
        yield fd
    finally:
        os.close(fd)  # releases the lock


def _fsync(path: str) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


# -- helpers ------------------------------------------------------------------


def _key(r: TrialResult) -> tuple[float, float, int]:
    return (float(r.w_over_d), float(r.g), int(r.seed))


def _trial_keys(trials: dict[str, np.ndarray]) -> Iterator[tuple[float, float, int]]:
    return zip(trials["w_over_d"].tolist(), trials["g"].tolist(), trials["seed"].tolist())


def _describe_key(key: tuple[float, float, int]) -> str:
    w, g, seed = key
    return f"(w/d={w!r}, g={g!r}, seed={seed})"


def _config_difference(stored: SimConfig, given: SimConfig, ignore: tuple[str, ...] = ()) -> str:
    """'' if the configurations agree apart from the condition (w/d, g), the
    tuning (speed only) and the fields starting with a prefix in ignore, else the first differing fields, e.g.
    'numerics.dt: 0.1 in the archive, 0.05 given'."""
    a = _flatten(stored.to_dict(), keep_none=True)
    b = _flatten(given.to_dict(), keep_none=True)
    diffs = [
        f"{k}: {a.get(k)!r} in the archive, {b.get(k)!r} given"
        for k in sorted(set(a) | set(b))
        if k not in ("scene.w_over_d", "physics.g") and not k.startswith((*ignore, TUNING_PREFIX)) and a.get(k) != b.get(k)
    ]
    if len(diffs) > 3:
        diffs = [*diffs[:3], f"and {len(diffs) - 3} more"]
    return "; ".join(diffs)


def _flatten(d: dict[str, Any], prefix: str = "", keep_none: bool = False) -> dict[str, Any]:
    """{'scene': {'n_particles': 800}} -> {'scene.n_particles': 800}; None values
    are dropped unless keep_none (HDF5 attributes cannot hold None)."""
    out: dict[str, Any] = {}
    for key, value in d.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict):
            out.update(_flatten(value, f"{name}.", keep_none))
        elif value is not None or keep_none:
            out[name] = value
    return out


def _set_attrs(obj: h5py.Group | h5py.Dataset, values: dict[str, Any]) -> None:
    """Write attributes: numbers and arrays as they are, str as fixed-length UTF-8
    (stored inline in the checksummed object header; variable-length strings
    would live in the unchecksummed global heap), anything else as its JSON text."""
    for key, value in values.items():
        if not isinstance(value, (str, bool, int, float, np.generic, np.ndarray)):
            value = json.dumps(value, default=str)
        if isinstance(value, str):
            encoded = value.encode("utf-8")
            value = np.array(encoded, dtype=h5py.string_dtype("utf-8", max(1, len(encoded))))
        obj.attrs[str(key)] = value


def _attr_to_python(value: Any) -> Any:
    if isinstance(value, bytes):
        return value.decode("utf-8", "replace")
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    return value


def _attrs_to_dict(attrs: h5py.AttributeManager) -> dict[str, Any]:
    return {key: _attr_to_python(attrs[key]) for key in attrs}


def _user_name() -> str:
    try:
        return getpass.getuser()
    except (KeyError, OSError):
        return "unknown"


def _one_line(exc: BaseException) -> str:
    return " ".join(str(exc).split()) or type(exc).__name__
