"""A trial's frames for the field's viewers: GSD (HOOMD-blue's format, read by
OVITO and the `gsd` package) and extended XYZ (OVITO, ASE).

What both files hold, per frame: the particles still in the computation (those
that had left, NaN in the archive, are left out, so N falls as the hopper
drains), in id order, each with its id, its type ('disk', or 'arch' for the
particles of the trial's clogging arch), its radius R and its centre (x, y, 0)
[<R>], in the archive's coordinates (the exit on y = 0); the frame's step and
time; and a 2-D box centred on the origin, the one the archive stores as its H5MD
box edges (:func:`hopper.archive.frame_box`: it holds every disk of every frame,
the exit and the side walls).  The walls themselves are not in the file.

:func:`export_trial` writes to a temporary file beside ``out`` and renames it,
so a failed export leaves no partial file.  Errors are :class:`ExportError` with
one line.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hopper.archive import Campaign, frame_box, open_archive

FORMATS = ("gsd", "xyz")
SUFFIXES = {".gsd": "gsd", ".xyz": "xyz", ".extxyz": "xyz"}
TYPES = ("disk", "arch")
"""Particle types: 0 = 'disk', 1 = 'arch' (in the trial's clogging arch)."""


class ExportError(Exception):
    """The trial cannot be exported as asked (one-line message)."""


@dataclass(frozen=True)
class Export:
    """What :func:`export_trial` wrote."""

    path: Path
    format: str
    n_frames: int
    n_particles: int
    """N0; a frame holds those of them still in the computation."""


def format_of(out: str | os.PathLike, fmt: str | None) -> str:
    """``fmt`` checked, or the format ``out``'s suffix names."""
    if fmt is not None:
        if fmt not in FORMATS:
            raise ExportError(f"unknown format {fmt!r}; choose one of: {', '.join(FORMATS)}")
        return fmt
    suffix = Path(out).suffix.lower()
    if suffix not in SUFFIXES:
        raise ExportError(
            f"cannot tell the format from {Path(out).name!r}: give --format gsd or xyz "
            f"(or a file ending in {', '.join(SUFFIXES)})"
        )
    return SUFFIXES[suffix]


def export_trial(archive: Campaign | str | os.PathLike, k: int, out: str | os.PathLike, fmt: str | None = None) -> Export:
    """Write trial k's frames (``hopper sim --save-every``) to ``out`` as GSD or
    extended XYZ (``fmt``: 'gsd' or 'xyz'; None: from the suffix of ``out``).

    Raises ExportError for an unknown format, a trial index out of range, a trial
    without frames, a missing ``gsd`` package or an output that cannot be
    written; ArchiveError for an archive that cannot be read.
    """
    fmt = format_of(out, fmt)
    campaign = archive if isinstance(archive, Campaign) else open_archive(archive)
    n = campaign.n_trials
    if not isinstance(k, (int, np.integer)) or not 0 <= k < n:
        held = f"0 to {n - 1}" if n else "none"
        raise ExportError(f"trial {k} is not in {campaign.path}: it holds {n} trial(s) ({held})")
    positions, steps = campaign.frames(k)
    if len(steps) == 0:
        with_frames = np.flatnonzero(campaign.trials["n_frames"] > 0)
        listed = ", ".join(str(i) for i in with_frames[:10]) + (", ..." if len(with_frames) > 10 else "")
        hint = f"trials with frames: {listed}" if len(with_frames) else "the archive holds none; run hopper sim --save-every N"
        raise ExportError(f"trial {k} of {campaign.path} holds no frames ({hint})")
    radii, times = campaign.frame_radii(k), campaign.frame_times(k)
    typeid = np.zeros(len(radii), dtype=np.uint32)
    typeid[campaign.arch_ids(k)] = 1
    box = frame_box(positions, radii, campaign.config_of(k).scene)
    write = _write_gsd if fmt == "gsd" else _write_xyz
    if fmt == "gsd":
        try:
            import gsd.hoomd  # noqa: F401
        except ImportError:
            raise ExportError("the gsd format needs the gsd package: pip install gsd (or hopper's 'export' extra)") from None
    out = Path(out)
    if out.is_dir():
        raise ExportError(f"cannot write {out}: it is a folder")
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{out.name}.", suffix=".tmp", dir=out.parent)
        os.close(fd)
    except OSError as exc:
        raise ExportError(f"cannot write {out}: {exc.strerror or exc}") from None
    try:
        write(tmp, positions, steps, times, radii, typeid, box)
        os.chmod(tmp, 0o644)
        os.replace(tmp, out)
    except OSError as exc:
        raise ExportError(f"cannot write {out}: {exc.strerror or exc}") from None
    finally:
        with contextlib.suppress(FileNotFoundError):
            os.remove(tmp)
    return Export(out, fmt, len(steps), len(radii))


def _write_gsd(path, positions, steps, times, radii, typeid, box) -> None:
    """HOOMD schema: 2-D box (Lz = 0, dimensions 2), diameter = 2R, the ids and
    the time as per-frame logged quantities (log/particles/id, log/hopper/time)."""
    import gsd.hoomd

    lx, ly = box
    with gsd.hoomd.open(path, mode="w") as trajectory:
        for frame_positions, step, time in zip(positions, steps, times):
            present = np.flatnonzero(np.isfinite(frame_positions).all(axis=1))
            frame = gsd.hoomd.Frame()
            frame.configuration.step = int(step)
            frame.configuration.dimensions = 2
            frame.configuration.box = [lx, ly, 0.0, 0.0, 0.0, 0.0]
            frame.particles.N = len(present)
            frame.particles.types = list(TYPES)
            frame.particles.typeid = typeid[present]
            xyz = np.zeros((len(present), 3), dtype=np.float32)
            xyz[:, :2] = frame_positions[present]
            frame.particles.position = xyz
            frame.particles.diameter = (2.0 * radii[present]).astype(np.float32)
            frame.log["particles/id"] = present.astype(np.int32)
            frame.log["hopper/time"] = np.array([time], dtype=np.float64)
            trajectory.append(frame)


def _write_xyz(path, positions, steps, times, radii, typeid, box) -> None:
    """Extended XYZ: per frame the particle count, a comment line of key=value
    pairs (Lattice, Origin, Properties, Step, Time, pbc), one line per particle:
    species x y z radius id (x, y with 9 digits: the float32 frames exactly).  The cell's third vector is one mean diameter, 2<R>
    (the disks' thickness), as viewers want three non-zero cell vectors."""
    lx, ly = box
    header = (
        f'Lattice="{lx!r} 0.0 0.0 0.0 {ly!r} 0.0 0.0 0.0 2.0" Origin="{-lx / 2!r} {-ly / 2!r} -1.0" '
        'Properties=species:S:1:pos:R:3:radius:R:1:id:I:1 pbc="F F F"'
    )
    names = np.array(TYPES)
    with open(path, "w", encoding="ascii") as f:
        for frame_positions, step, time in zip(positions, steps, times):
            present = np.flatnonzero(np.isfinite(frame_positions).all(axis=1))
            f.write(f"{len(present)}\n{header} Step={int(step)} Time={float(time)!r}\n")
            xy = frame_positions[present].astype(np.float64)
            rows = zip(names[typeid[present]], xy[:, 0], xy[:, 1], radii[present], present)
            f.writelines(f"{name} {x:.9g} {y:.9g} 0 {r:.17g} {i}\n" for name, x, y, r, i in rows)
