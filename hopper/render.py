"""Pictures of a hopper: walls, particles, the clogging arch and the contact forces.

Matplotlib without pyplot: figures are :class:`matplotlib.figure.Figure` objects on
an Agg canvas, so nothing here touches the user's backend or opens a window.
Lengths are in <R> (mean radius 1), forces in F0.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from matplotlib import animation
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.collections import EllipseCollection, LineCollection
from matplotlib.figure import Figure

from hopper.arch import contact_forces
from hopper.scene import HopperGeometry

PARTICLE_FACE = "#d9d9d9"
PARTICLE_EDGE = "#7f7f7f"
ARCH_FACE = "#e8491d"
ARCH_EDGE = "#7a1c00"
FORCE_COLOUR = "#1f3b73"
WALL_COLOUR = "black"


def draw_trial(
    ax: Axes,
    geometry: HopperGeometry,
    positions: np.ndarray,
    radii: np.ndarray,
    arch_idx: np.ndarray | None = None,
    forces: bool = True,
    wall_law: str = "linear",
    max_force_width: float = 3.0,
) -> float:
    """Draw walls, particles, the arch and the contact forces on `ax` (data units <R>).

    Particles are grey discs, the arch's particles solid orange-red with a dark rim;
    the exit is a dashed line between the corners.  Every contact (disk-disk,
    centre to centre; disk-wall, centre to the wall's nearest point) is a line whose
    width is proportional to its force, `max_force_width` points for the largest.

    Args:
        ax: matplotlib axes; their limits are left to the caller (aspect is set equal).
        geometry: the hopper's walls.
        positions: (n, 2) float64 centres [<R>].
        radii: (n,) float64 [<R>].
        arch_idx: (k,) int rows of the arch in `positions`, or None.
        forces: draw the contact force lines.
        wall_law: 'linear' or 'inverse' (:func:`hopper.arch.contact_forces`).
        max_force_width: line width [points] of the largest force.

    Returns:
        The largest contact force drawn [F0] (0 when none or `forces` is off).
    """
    x = np.asarray(positions, dtype=np.float64).reshape(-1, 2)
    r = np.asarray(radii, dtype=np.float64).reshape(-1)
    top = float(x[:, 1].max(initial=6.0) + 3.0)
    for line in geometry.wall_polyline(top):
        ax.plot(line[:, 0], line[:, 1], color=WALL_COLOUR, lw=2.0, solid_capstyle="round", zorder=1)
    half = geometry.exit_half_width
    ax.plot([-half, half], [0.0, 0.0], color=WALL_COLOUR, lw=0.8, ls=(0, (3, 3)), zorder=1)

    in_arch = np.zeros(len(x), dtype=bool)
    if arch_idx is not None:
        in_arch[np.asarray(arch_idx, dtype=np.int64)] = True
    for mask, face, edge, width, z in (
        (~in_arch, PARTICLE_FACE, PARTICLE_EDGE, 0.5, 2),
        (in_arch, ARCH_FACE, ARCH_EDGE, 1.2, 3),
    ):
        if mask.any():
            ax.add_collection(_discs(ax, x[mask], r[mask], face, edge, width, z))

    biggest = 0.0
    if forces and len(x):
        c = contact_forces(x, r, geometry, wall_law=wall_law)
        segments = np.concatenate(
            [np.stack([x[c.pairs[:, 0]], x[c.pairs[:, 1]]], axis=1), np.stack([x[c.wall_disk], c.wall_point], axis=1)]
        )
        magnitude = np.concatenate([c.pair_force, c.wall_force])
        if len(magnitude):
            biggest = float(magnitude.max())
            widths = max_force_width * magnitude / biggest if biggest > 0 else np.zeros_like(magnitude)
            ax.add_collection(
                LineCollection(segments, linewidths=widths, colors=FORCE_COLOUR, capstyle="round", zorder=4)
            )
    ax.set_aspect("equal")
    return biggest


def _discs(
    ax: Axes, x: np.ndarray, r: np.ndarray, face: str, edge: str, width: float, zorder: int
) -> EllipseCollection:
    """Circles of radii r [<R>] at centres x (m, 2), sized in data units."""
    return EllipseCollection(
        2.0 * r, 2.0 * r, np.zeros(len(r)), units="xy", offsets=x, offset_transform=ax.transData,
        facecolors=face, edgecolors=edge, linewidths=width, zorder=zorder,
    )  # fmt: skip


def overview_window(geometry: HopperGeometry, positions: np.ndarray) -> tuple[float, float, float, float]:
    """(x0, x1, y0, y1) [<R>] showing every particle of `positions` (m, 2) with a
    margin, the exit region, and the side walls when the particles reach them."""
    x = np.asarray(positions, dtype=np.float64).reshape(-1, 2)
    reach = max(float(np.abs(x[:, 0]).max(initial=0.0)) + 4.0, geometry.exit_half_width + 8.0)
    if geometry.half_width is not None:
        reach = min(reach, geometry.half_width + 2.0)
    return -reach, reach, -6.0, float(x[:, 1].max(initial=6.0) + 3.0)


def exit_window(
    geometry: HopperGeometry, positions: np.ndarray, arch_idx: np.ndarray | None
) -> tuple[float, float, float, float]:
    """(x0, x1, y0, y1) [<R>] of a close-up of the exit: the exit and the arch with
    four mean diameters (8 <R>) around them."""
    half = geometry.exit_half_width
    x0, x1, y1 = -half, half, 0.0
    if arch_idx is not None and len(arch_idx):
        a = np.asarray(positions)[np.asarray(arch_idx, dtype=np.int64)]
        x0, x1, y1 = min(x0, a[:, 0].min()), max(x1, a[:, 0].max()), max(y1, a[:, 1].max())
    return x0 - 8.0, x1 + 8.0, -4.0, y1 + 8.0


def trial_figure(
    geometry: HopperGeometry,
    positions: np.ndarray,
    radii: np.ndarray,
    arch_idx: np.ndarray | None = None,
    title: str = "",
    forces: bool = True,
    wall_law: str = "linear",
) -> Figure:
    """A two-panel figure: the whole hopper (left) and a close-up of the exit with
    the arch (right), both drawn by :func:`draw_trial`."""
    x = np.asarray(positions, dtype=np.float64).reshape(-1, 2)
    limits = (overview_window(geometry, x), exit_window(geometry, x, arch_idx))
    aspect = max((y1 - y0) / (x1 - x0) for x0, x1, y0, y1 in limits)
    fig = Figure(figsize=(12.0, min(12.0, 6.0 * aspect + 1.2)), layout="constrained")
    FigureCanvasAgg(fig)
    whole, close = fig.subplots(1, 2)
    draw_trial(whole, geometry, x, radii, arch_idx, forces, wall_law, max_force_width=1.2)
    biggest = draw_trial(close, geometry, x, radii, arch_idx, forces, wall_law, max_force_width=4.0)
    for ax, (x0, x1, y0, y1) in zip((whole, close), limits):
        ax.set_xlim(x0, x1)
        ax.set_ylim(y0, y1)
    whole.set_title("whole hopper", fontsize=10)
    n_arch = 0 if arch_idx is None else len(arch_idx)
    close.set_title(
        f"exit: arch of {n_arch} particle{'s' if n_arch != 1 else ''} (orange)"
        + (f"; line width ∝ contact force, max {biggest:.3g} F0" if forces else ""),
        fontsize=10,
    )
    for ax in (whole, close):
        ax.set_xlabel("x / <R>")
    whole.set_ylabel("y / <R>")
    if title:
        fig.suptitle(title, fontsize=12)
    return fig


def save_trial_picture(
    path_png: str | os.PathLike,
    geometry: HopperGeometry,
    positions: np.ndarray,
    radii: np.ndarray,
    arch_idx: np.ndarray | None = None,
    title: str = "",
    forces: bool = True,
    wall_law: str = "linear",
    dpi: int = 150,
) -> tuple[Path, Path]:
    """Write :func:`trial_figure` as PNG at `path_png` and as PDF beside it
    (same name, suffix .pdf); return both paths.  Arguments as for
    :func:`draw_trial`."""
    png = Path(path_png).with_suffix(".png")
    pdf = png.with_suffix(".pdf")
    fig = trial_figure(geometry, positions, radii, arch_idx, title, forces, wall_law)
    fig.savefig(png, dpi=dpi)
    fig.savefig(pdf)
    return png, pdf


def render_movie(
    frames_positions: Sequence[np.ndarray],
    radii: np.ndarray,
    geometry: HopperGeometry,
    path: str | os.PathLike,
    fps: int = 15,
    dpi: int = 80,
    labels: Sequence[str] | None = None,
    title: str = "",
) -> Path:
    """Animate stored frames of one trial to a GIF (Pillow) or MP4 (ffmpeg).

    Args:
        frames_positions: one (n, 2) float64 array of centres [<R>] per frame, rows
            in the order of `radii`; NaN rows (particles that left) are not drawn.
        radii: (n,) float64 [<R>].
        geometry: the hopper's walls.
        path: output file; its suffix picks the format: .gif or .mp4.
        fps: frames per second.
        dpi: resolution.
        labels: one text per frame (e.g. its time), shown after the frame counter.
        title: drawn above the hopper.

    Returns:
        The path written.  Raises ValueError for no frames, frames of the wrong
        shape or an unknown suffix, RuntimeError for .mp4 without ffmpeg.
    """
    path = Path(path)
    r = np.asarray(radii, dtype=np.float64).reshape(-1)
    frames = [np.asarray(f, dtype=np.float64) for f in frames_positions]
    if not frames:
        raise ValueError("no frames to render")
    for k, f in enumerate(frames):
        if f.shape != (len(r), 2):
            raise ValueError(f"frame {k} has shape {f.shape}, expected ({len(r)}, 2) to match the radii")
    if labels is not None and len(labels) != len(frames):
        raise ValueError(f"{len(labels)} labels for {len(frames)} frames")
    suffix = path.suffix.lower()
    if suffix == ".gif":
        writer: animation.AbstractMovieWriter = animation.PillowWriter(fps=fps)
    elif suffix == ".mp4":
        if not animation.writers.is_available("ffmpeg"):
            raise RuntimeError("writing .mp4 needs ffmpeg on the PATH; write a .gif instead")
        writer = animation.FFMpegWriter(fps=fps)
    else:
        raise ValueError(f"unknown movie format {path.suffix!r}; use .gif or .mp4")

    stacked = np.concatenate(frames)
    finite = stacked[np.isfinite(stacked).all(axis=1)]
    x0, x1, y0, y1 = overview_window(geometry, finite)
    fig = Figure(figsize=(5.0, min(10.0, 5.0 * (y1 - y0) / (x1 - x0) + 0.3)), layout="constrained")
    FigureCanvasAgg(fig)
    ax = fig.subplots()
    for line in geometry.wall_polyline(y1):
        ax.plot(line[:, 0], line[:, 1], color=WALL_COLOUR, lw=1.5)
    ax.set_xlim(x0, x1)
    ax.set_ylim(y0, y1)
    ax.set_aspect("equal")
    ax.set_axis_off()
    if title:
        ax.set_title(title, fontsize=8)
    label = ax.text(0.02, 0.98, "", transform=ax.transAxes, va="top", fontsize=8, zorder=5,
                    bbox={"facecolor": "white", "edgecolor": "none", "alpha": 0.85, "pad": 1.5})
    discs = None
    with writer.saving(fig, str(path), dpi):
        for k, f in enumerate(frames):
            shown = np.isfinite(f).all(axis=1)
            if discs is not None:
                discs.remove()
            discs = ax.add_collection(_discs(ax, f[shown], r[shown], PARTICLE_FACE, PARTICLE_EDGE, 0.4, 2))
            text = f"frame {k + 1}/{len(frames)}, {int(shown.sum())} particles"
            label.set_text(text if labels is None else f"{text}\n{labels[k]}")
            writer.grab_frame()
    return path
