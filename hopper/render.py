"""Pictures of a hopper: walls, particles, the clogging arch and the contact forces.

Matplotlib without pyplot: figures are :class:`matplotlib.figure.Figure` objects on
an Agg canvas, so nothing here touches the user's backend or opens a window.
Lengths are in <R> (mean radius 1), forces in F0.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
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
            ax.add_collection(LineCollection(segments, linewidths=widths, colors=FORCE_COLOUR, capstyle="round", zorder=4))
    ax.set_aspect("equal")
    return biggest


def _discs(ax: Axes, x: np.ndarray, r: np.ndarray, face: str, edge: str, width: float, zorder: int) -> EllipseCollection:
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


MOVIE_SCALE_BAR = 10.0
"""Length of a movie's scale bar [<R>] (five mean diameters)."""


def render_movie(
    frames_positions: Sequence[np.ndarray] | np.ndarray,
    radii: np.ndarray,
    geometry: HopperGeometry,
    path: str | os.PathLike,
    fps: float = 15,
    dpi: int = 80,
    labels: Sequence[str] | None = None,
    title: str = "",
    arch_idx: np.ndarray | None = None,
    arch_from: int | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> Path:
    """Animate stored frames of one trial to a GIF (Pillow) or MP4 (ffmpeg).

    Matplotlib draws what does not move once (walls, the exit, axes in <R> with
    equal aspect, a scale bar, the title); every frame then starts from those
    pixels, paints the particles as antialiased discs with numpy
    (:class:`_DiscPainter`) and the frame's label with Pillow, and goes straight
    to the writer: GIF frames on one fixed palette, or an ffmpeg pipe.  The file
    appears only once complete (it is written beside `path` and renamed).

    Args:
        frames_positions: (n_frames, n, 2) float centres [<R>] (or one (n, 2)
            array per frame), rows in the order of `radii`; NaN rows (particles
            that left) are not drawn.
        radii: (n,) float64 [<R>].
        geometry: the hopper's walls.
        path: output file; its suffix picks the format: .gif or .mp4.
        fps: frames per second (> 0).
        dpi: resolution [pixels per inch of a 5-inch-wide figure].
        labels: one text per frame (e.g. its time), shown after the frame counter.
        title: drawn above the hopper.
        arch_idx: (k,) int rows of the clogging arch, drawn orange-red from frame
            `arch_from` on (default: the last frame only); None: no arch.
        arch_from: index of the first frame that shows the arch.
        progress: called as progress(frames done, n_frames) after every frame.

    Returns:
        The path written.  Raises ValueError for no frames, frames of the wrong
        shape, a bad fps, arch rows or arch_from out of range, or an unknown
        suffix; RuntimeError for .mp4 without ffmpeg or when ffmpeg fails.
    """
    path = Path(path)
    r = np.asarray(radii, dtype=np.float64).reshape(-1)
    if isinstance(frames_positions, np.ndarray):
        frames = frames_positions.astype(np.float64, copy=False)
        if frames.ndim != 3 or frames.shape[1:] != (len(r), 2):
            raise ValueError(f"frames have shape {frames.shape}, expected (n_frames, {len(r)}, 2) to match the radii")
    else:
        frames = [np.asarray(f, dtype=np.float64) for f in frames_positions]
        for k, f in enumerate(frames):
            if f.shape != (len(r), 2):
                raise ValueError(f"frame {k} has shape {f.shape}, expected ({len(r)}, 2) to match the radii")
        frames = np.stack(frames) if frames else np.zeros((0, len(r), 2))
    n_frames = len(frames)
    if n_frames == 0:
        raise ValueError("no frames to render")
    if labels is not None and len(labels) != n_frames:
        raise ValueError(f"{len(labels)} labels for {n_frames} frames")
    if not (np.isfinite(fps) and fps > 0):
        raise ValueError(f"fps must be positive, got {fps}")
    arch = np.zeros(0, dtype=np.int64) if arch_idx is None else np.asarray(arch_idx, dtype=np.int64).reshape(-1)
    if len(arch) and (arch.min() < 0 or arch.max() >= len(r)):
        raise ValueError(f"arch rows {arch.tolist()} are out of range for {len(r)} particles")
    first_arch_frame = n_frames - 1 if arch_from is None else int(arch_from)
    if len(arch) and not 0 <= first_arch_frame < n_frames:
        raise ValueError(f"arch_from {arch_from} is out of range for {n_frames} frames")
    suffix = path.suffix.lower()
    if suffix not in (".gif", ".mp4"):
        raise ValueError(f"unknown movie format {path.suffix!r}; use .gif or .mp4")
    if suffix == ".mp4" and not animation.writers.is_available("ffmpeg"):
        raise RuntimeError("writing .mp4 needs ffmpeg on the PATH; write a .gif instead")

    scene = _MovieScene(geometry, frames[np.isfinite(frames).all(axis=2)], title, dpi)
    discs = _DiscPainter(scene, PARTICLE_FACE, PARTICLE_EDGE, edge_px=max(0.7, 0.4 * dpi / 72))
    arch_discs = _DiscPainter(scene, ARCH_FACE, ARCH_EDGE, edge_px=max(1.0, 0.8 * dpi / 72))

    def draw(k: int) -> np.ndarray:
        """Frame k: (height, width, 3) uint8 RGB."""
        f = frames[k]
        shown = np.isfinite(f).all(axis=1)
        image = scene.background.copy()
        discs.paint(image, f[shown], r[shown])
        text = f"frame {k + 1}/{n_frames}, {int(shown.sum())} particles"
        if labels is not None:
            text += f"\n{labels[k]}"
        if len(arch) and k >= first_arch_frame:
            arch_discs.paint(image, f[arch], r[arch])
            text += f"\nclogged: arch of {len(arch)} (orange)"
        scene.label(image, text)
        return image

    part = path.with_name(f".{path.name}.part")
    try:
        sink = _GifSink(part, fps) if suffix == ".gif" else _FFmpegSink(part, fps, scene.size)
        with sink:
            for k in range(n_frames):
                sink.add(draw(k))
                if progress is not None:
                    progress(k + 1, n_frames)
        os.replace(part, path)
    finally:
        part.unlink(missing_ok=True)
    return path


class _MovieScene:
    """What a movie's frames share: the static pixels drawn once by matplotlib
    (walls, exit, axes in <R>, scale bar, title), the map from data [<R>] to
    pixels, the axes' pixel rectangle (discs are clipped to it) and the label's
    font."""

    def __init__(self, geometry: HopperGeometry, finite: np.ndarray, title: str, dpi: int):
        from matplotlib import font_manager, rcParams
        from mpl_toolkits.axes_grid1.anchored_artists import AnchoredSizeBar
        from PIL import ImageFont

        x0, x1, y0, y1 = overview_window(geometry, finite)
        fig = Figure(figsize=(5.0, min(10.0, 5.0 * (y1 - y0) / (x1 - x0) + 1.0)), dpi=dpi, layout="constrained")
        canvas = FigureCanvasAgg(fig)
        ax = fig.subplots()
        for line in geometry.wall_polyline(y1):
            ax.plot(line[:, 0], line[:, 1], color=WALL_COLOUR, lw=1.5, zorder=1)
        half = geometry.exit_half_width
        ax.plot([-half, half], [0.0, 0.0], color=WALL_COLOUR, lw=0.6, ls=(0, (3, 3)), zorder=1)
        ax.set_xlim(x0, x1)
        ax.set_ylim(y0, y1)
        ax.set_aspect("equal")
        ax.set_xlabel("x / <R>", fontsize=8)
        ax.set_ylabel("y / <R>", fontsize=8)
        ax.tick_params(labelsize=7)
        bar = AnchoredSizeBar(
            ax.transData,
            MOVIE_SCALE_BAR,
            f"{MOVIE_SCALE_BAR:g} <R> = {MOVIE_SCALE_BAR / 2:g} d",
            "lower left",
            pad=0.4,
            frameon=False,
            size_vertical=0.25,
            fontproperties={"size": 7},
        )
        ax.add_artist(bar)
        if title:
            ax.set_title(title, fontsize=8)
        canvas.draw()
        full = np.asarray(canvas.buffer_rgba())[..., :3]
        # crop to what was drawn (constrained layout leaves a margin round an equal-aspect axes)
        tight = fig.get_tightbbox(canvas.get_renderer()).transformed(fig.dpi_scale_trans)
        n_rows, n_cols = full.shape[:2]
        c0, c1 = max(0, int(tight.x0) - 4), min(n_cols, int(np.ceil(tight.x1)) + 4)
        r0, r1 = max(0, n_rows - int(np.ceil(tight.y1)) - 4), min(n_rows, n_rows - int(tight.y0) + 4)
        self.background = np.array(full[r0:r1, c0:c1])
        height, width = self.background.shape[:2]
        self.size = (width, height)
        # display coordinates (pixels, origin bottom left) -> columns and rows of the cropped image
        (dx0, dy0), (dx1, _) = ax.transData.transform([[x0, y0], [x1, y1]])
        self.px_per_unit = (dx1 - dx0) / (x1 - x0)
        self.col_of = lambda x: dx0 - c0 + (x - x0) * self.px_per_unit
        self.row_of = lambda y: n_rows - r0 - (dy0 + (y - y0) * self.px_per_unit)
        bbox = ax.bbox
        self.clip = (
            max(0, int(round(n_rows - bbox.y1)) - r0),
            min(height, int(round(n_rows - bbox.y0)) - r0),
            max(0, int(round(bbox.x0)) - c0),
            min(width, int(round(bbox.x1)) - c0),
        )  # rows, cols: [r0, r1), [c0, c1)
        font = font_manager.findfont(font_manager.FontProperties(family=rcParams["font.family"]))
        self.font = ImageFont.truetype(font, size=max(6, int(round(7 * dpi / 72))))
        self.label_at = (self.clip[2] + 3, self.clip[0] + 3)

    def label(self, image: np.ndarray, text: str) -> None:
        """Black `text` on a white box at the axes' top left of `image` (in place)."""
        from PIL import Image, ImageDraw

        left, top, right, bottom = ImageDraw.Draw(Image.new("L", (1, 1))).multiline_textbbox(
            (0, 0), text, font=self.font, spacing=1
        )
        w, h = right + 4, bottom + 4
        col, row = self.label_at
        w, h = min(w, image.shape[1] - col), min(h, image.shape[0] - row)
        mask = Image.new("L", (w, h), 0)
        ImageDraw.Draw(mask).multiline_text((2, 2), text, fill=255, font=self.font, spacing=1)
        ink = np.asarray(mask, dtype=np.float32)[..., None] / 255.0
        box = image[row : row + h, col : col + w].astype(np.float32)
        box = 0.15 * box + 0.85 * 255.0  # the white box, 85% opaque
        image[row : row + h, col : col + w] = (box * (1.0 - ink)).astype(np.uint8)


class _DiscPainter:
    """Antialiased discs of one face and edge colour painted into an RGB image
    with numpy: each disc's pixel coverage is clip(R + 1/2 - distance, 0, 1) (and
    the same for its interior, R - edge), summed over discs with bincount and
    clipped at 1, then blended over the image.  Data units [<R>] map to pixels
    by the scene; discs are clipped to its axes."""

    def __init__(self, scene: _MovieScene, face: str, edge: str, edge_px: float):
        from matplotlib.colors import to_rgb

        self.scene, self.edge_px = scene, edge_px
        self.face = np.array(to_rgb(face), dtype=np.float32) * 255.0
        self.edge = np.array(to_rgb(edge), dtype=np.float32) * 255.0
        self.face_u8 = np.round(self.face).astype(np.uint8)

    def paint(self, image: np.ndarray, centres: np.ndarray, radii: np.ndarray) -> None:
        """Paint discs at `centres` (m, 2) [<R>] of `radii` (m,) [<R>] into
        `image` (height, width, 3) uint8, in place."""
        if len(radii) == 0:
            return
        sc = self.scene
        cols = sc.col_of(centres[:, 0]).astype(np.float32)
        rows = sc.row_of(centres[:, 1]).astype(np.float32)
        rp = (radii * sc.px_per_unit).astype(np.float32)
        side = int(np.ceil(2.0 * rp.max())) + 3
        steps = np.arange(side)
        pc = np.floor(cols - rp).astype(np.intp)[:, None] - 1 + steps  # (m, side) pixel columns
        pr = np.floor(rows - rp).astype(np.intp)[:, None] - 1 + steps  # (m, side) pixel rows
        # the rectangle the discs touch, within the axes
        top, bottom, left, right = sc.clip
        top, bottom = max(top, int(pr.min())), min(bottom, int(pr.max()) + 1)
        left, right = max(left, int(pc.min())), min(right, int(pc.max()) + 1)
        if top >= bottom or left >= right:
            return
        dx = (pc - cols[:, None]).astype(np.float32) + np.float32(0.5)
        dy = (pr - rows[:, None]).astype(np.float32) + np.float32(0.5)
        reach = rp[:, None, None] + np.float32(0.5) - np.sqrt(dy[:, :, None] ** 2 + dx[:, None, :] ** 2)
        # pixels outside the rectangle get no weight (their index is clamped onto its border)
        keep = ((pr >= top) & (pr < bottom))[:, :, None] & ((pc >= left) & (pc < right))[:, None, :]
        whole = np.where(keep, np.clip(reach, 0.0, 1.0), np.float32(0.0))
        inner = np.where(keep, np.clip(reach - np.float32(self.edge_px), 0.0, 1.0), np.float32(0.0))
        height, width = bottom - top, right - left
        flat = ((np.clip(pr, top, bottom - 1) - top) * width)[:, :, None] + (np.clip(pc, left, right - 1) - left)[:, None, :]
        flat = flat.reshape(-1)
        n_px = height * width
        cover = np.minimum(np.bincount(flat, weights=whole.reshape(-1), minlength=n_px), 1.0).astype(np.float32)
        interior = np.minimum(np.bincount(flat, weights=inner.reshape(-1), minlength=n_px), cover).astype(np.float32)
        region = image[top:bottom, left:right]
        # pixels inside a disc's interior take its face colour; the rest it touches
        # (its edge, antialiased borders) are blended over what is there
        solid = interior >= np.float32(1.0 - 1.0 / 512)
        region[solid.reshape(height, width)] = self.face_u8
        blend = np.flatnonzero((cover > 0) & ~solid)
        rows_hit, cols_hit = blend // width, blend % width
        a, i = cover[blend, None], interior[blend, None]
        under = region[rows_hit, cols_hit].astype(np.float32)
        region[rows_hit, cols_hit] = under * (1.0 - a) + self.face * i + self.edge * (a - i) + np.float32(0.5)


MOVIE_COLOURS = ("white", WALL_COLOUR, PARTICLE_FACE, PARTICLE_EDGE, ARCH_FACE, ARCH_EDGE)
"""The colours of a movie frame; its GIF palette holds them and blends of every pair."""


def _movie_palette(levels: int = 6) -> np.ndarray:
    """(k, 3) uint8 RGB: MOVIE_COLOURS and `levels`-step blends of every pair of
    them (antialiased edges, the label's box), duplicates removed."""
    from matplotlib.colors import to_rgb

    base = np.array([to_rgb(c) for c in MOVIE_COLOURS]) * 255.0
    t = np.linspace(0.0, 1.0, levels)[:, None]
    blends = [base[i] * (1 - t) + base[j] * t for i in range(len(base)) for j in range(i + 1, len(base))]
    return np.unique(np.round(np.concatenate(blends)).astype(np.uint8), axis=0)


class _GifSink:
    """Frames -> an animated GIF: every frame mapped to one fixed palette
    (:func:`_movie_palette`) through a lookup table of 5-bit colours, no
    per-frame quantisation; written by Pillow on close (it stores each frame as
    the rectangle that changed)."""

    def __init__(self, path: Path, fps: float):
        from PIL import Image

        self._image = Image
        self.path, self.duration = path, max(10, int(round(1000.0 / fps)))
        colours = _movie_palette().astype(np.float32)
        levels = ((np.arange(32) << 3) | 4).astype(np.float32)
        grid = np.stack(np.meshgrid(levels, levels, levels, indexing="ij"), axis=-1).reshape(-1, 1, 3)
        self.lut = np.argmin(((grid - colours[None]) ** 2).sum(axis=2), axis=1).astype(np.uint8)  # (32768,)
        self.palette = colours.astype(np.uint8).reshape(-1).tolist()
        self.frames: list = []

    def __enter__(self) -> "_GifSink":
        return self

    def add(self, rgb: np.ndarray) -> None:
        c = rgb >> 3
        key = (c[..., 0].astype(np.uint16) << 10) | (c[..., 1].astype(np.uint16) << 5) | c[..., 2]
        frame = self._image.frombytes("P", (rgb.shape[1], rgb.shape[0]), self.lut[key].tobytes())
        frame.putpalette(self.palette)
        self.frames.append(frame)

    def __exit__(self, exc_type, *exc) -> None:
        frames, self.frames = self.frames, []
        if exc_type is None and frames:
            frames[0].save(self.path, format="GIF", save_all=True, append_images=frames[1:], duration=self.duration, loop=0)


class _FFmpegSink:
    """Frames -> H.264 MP4 through an ffmpeg pipe of raw RGB pixels."""

    def __init__(self, path: Path, fps: float, size: tuple[int, int]):
        import subprocess

        from matplotlib import rcParams

        width, height = size
        command = [
            rcParams["animation.ffmpeg_path"], "-y", "-loglevel", "error", "-f", "rawvideo", "-pix_fmt", "rgb24",
            "-s", f"{width}x{height}", "-r", f"{fps:g}", "-i", "-",
            "-vf", "pad=ceil(iw/2)*2:ceil(ih/2)*2:color=white", "-vcodec", "libx264", "-pix_fmt", "yuv420p",
            "-f", "mp4", str(path),
        ]  # fmt: skip
        self.proc = subprocess.Popen(command, stdin=subprocess.PIPE, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)

    def __enter__(self) -> "_FFmpegSink":
        return self

    def add(self, rgb: np.ndarray) -> None:
        try:
            self.proc.stdin.write(np.ascontiguousarray(rgb).tobytes())
        except BrokenPipeError:
            self.proc.stdin = None  # ffmpeg stopped; __exit__ reports why

    def __exit__(self, exc_type, *exc) -> None:
        if self.proc.stdin is not None:
            self.proc.stdin.close()
        error = self.proc.stderr.read().decode(errors="replace")
        if self.proc.wait() != 0 and exc_type is None:
            raise RuntimeError(f"ffmpeg failed: {' '.join(error.split())[:300] or 'no message'}")


def synthetic_movie_frames(
    n_particles: int = 800, n_frames: int = 1000, seed: int = 0
) -> tuple[np.ndarray, np.ndarray, HopperGeometry, np.ndarray, int]:
    """A rendering workload like a stored trial's, without simulating one: the
    paper's scene's initial placement of `n_particles` (seed `seed`), of which the
    lowest quarter leave one by one over the first 80% of `n_frames` frames while
    the rest sink slowly, the last 20% at rest with the three lowest particles as
    the arch.  Not physics; for `hopper bench movie`.

    Returns (frames (n_frames, n, 2) float32 [<R>], NaN once gone; radii (n,)
    float64 [<R>]; geometry; arch rows (3,) int64; first frame of the clog).
    """
    from dataclasses import replace

    from hopper.config import preset
    from hopper.scene import initial_state

    cfg = preset("paper")
    scene = replace(cfg.scene, n_particles=n_particles)
    x, r = initial_state(scene, cfg.protocol.floor_y, seed)
    order = np.argsort(x[:, 1], kind="stable")
    flowing = int(0.8 * n_frames)
    leave_at = np.full(n_particles, n_frames, dtype=np.int64)
    n_leave = n_particles // 4
    leave_at[order[:n_leave]] = np.linspace(0, max(flowing - 1, 0), n_leave).astype(np.int64)
    frames = np.empty((n_frames, n_particles, 2), dtype=np.float32)
    for k in range(n_frames):
        f = x.copy()
        f[:, 1] -= 0.01 * min(k, flowing)
        f[leave_at <= k] = np.nan
        frames[k] = f
    arch = order[n_leave : n_leave + 3].astype(np.int64)
    return frames, r, HopperGeometry.from_scene(scene), arch, flowing


def bench_movie(
    out_dir: str | os.PathLike, n_particles: int = 800, n_frames: int = 1000, dpi: int = 80, suffix: str = ".gif"
) -> dict:
    """Time :func:`render_movie` on :func:`synthetic_movie_frames` (the frames
    made beforehand, not timed); the movie is written to `out_dir`.  Returns
    {n_particles, n_frames, dpi, format, wall_s, frames_per_s, bytes, path}."""
    import time

    frames, r, geometry, arch, arch_from = synthetic_movie_frames(n_particles, n_frames)
    path = Path(out_dir) / f"bench_movie{suffix}"
    t0 = time.perf_counter()
    render_movie(
        frames, r, geometry, path, dpi=dpi, title=f"synthetic trial, N = {n_particles}", arch_idx=arch, arch_from=arch_from
    )
    wall = time.perf_counter() - t0
    return {
        "n_particles": n_particles,
        "n_frames": n_frames,
        "dpi": dpi,
        "format": suffix.lstrip("."),
        "wall_s": wall,
        "frames_per_s": n_frames / wall,
        "bytes": path.stat().st_size,
        "path": str(path),
    }
