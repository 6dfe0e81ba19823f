"""`hopper show FILE --trial K`: picture of a trial's final state, arch highlighted;
with --movie, an animation of the trial's stored frames."""

from __future__ import annotations

from pathlib import Path

from typing import TYPE_CHECKING

import typer

from hopper.cli.common import UserError, console, fail, frame_progress

if TYPE_CHECKING:
    import numpy as np

    from hopper.archive import Campaign

NO_FRAMES = "this archive holds no frames (run hopper sim --save-every N)"


def show(
    file: Path = typer.Argument(..., help="Campaign archive (.h5)."),
    trial: int = typer.Option(..., "--trial", "-k", help="Trial index, 0 to n_trials - 1 (see hopper info)."),
    out: Path | None = typer.Option(
        None,
        "--out",
        "-o",
        help="Output PNG or PDF (the other is written beside it); default FILESTEM_trialK.png here. "
        "With --movie: a .gif or .mp4 (needs ffmpeg); default FILESTEM_trialK.gif.",
    ),
    movie: bool = typer.Option(
        False, "--movie", help="Animate the trial's stored frames (hopper sim --save-every N) to GIF/MP4 instead."
    ),
    forces: bool = typer.Option(True, "--forces/--no-forces", help="Draw contact forces as lines."),
    fps: float = typer.Option(15.0, "--fps", help="With --movie: frames per second."),
    stride: int = typer.Option(1, "--stride", help="With --movie: every STRIDE-th stored frame (the last always)."),
) -> None:
    """Draw the hopper walls and the particles at the end of a trial, the clogging
    arch highlighted and contact forces as lines whose width follows the force;
    writes a PNG and a PDF.  With --movie: an animation of the stored frames, axes
    in <R>, the arch highlighted from the last particle out of a clogged trial on."""
    from hopper.archive import ArchiveError, open_archive
    from hopper.config import ConfigError
    from hopper.outputs import os_error_text

    if not (fps > 0 and fps < 1000):
        raise fail(f"--fps must be a positive number of frames per second below 1000, got {fps:g}")
    if stride < 1:
        raise fail(f"--stride must be a positive integer, got {stride}")
    try:
        campaign = open_archive(file)
        written = show_trial(campaign, trial, out, movie, forces, fps, stride)
    except (ArchiveError, ConfigError, UserError) as exc:
        raise fail(str(exc)) from None
    except OSError as exc:
        raise fail(os_error_text(exc)) from None
    console.print("wrote " + " and ".join(str(p) for p in written), highlight=False)


def show_trial(
    campaign: Campaign,
    k: int,
    out: Path | None,
    movie: bool = False,
    forces: bool = True,
    fps: float = 15.0,
    stride: int = 1,
) -> list[Path]:
    """Render trial k of a loaded campaign; return the files written.

    Raises UserError for a trial index out of range, a picture's `out` of
    another suffix than .png or .pdf, or for --movie on a trial without frames; OutputPathError for an output that cannot be written.  When the archive stores no arch for a clogged trial (an
    archive written before arches were stored), the arch is found anew from the
    final state.
    """
    from hopper.render import save_trial_picture
    from hopper.scene import HopperGeometry

    if not movie and out is not None and out.suffix.lower() not in (".png", ".pdf"):
        raise UserError(f"--out {out}: the picture is written as PNG and PDF; give a name ending in .png or .pdf")
    n = campaign.n_trials
    if not 0 <= k < n:
        raise UserError(f"trial {k} is out of range: {campaign.path} holds {n} trial(s), 0 to {n - 1}")
    if movie:
        return [show_movie(campaign, k, out, fps, stride)]
    cfg = campaign.config_of(k)
    geometry = HopperGeometry.from_scene(cfg.scene)
    ids, positions, radii = campaign.final_state(k)
    outcome = str(campaign.trials["outcome"][k])
    arch, note = _arch_rows(campaign, k, ids, positions, radii, geometry)
    title = (
        f"{Path(campaign.path).name}, trial {k}: {outcome}, w/d = {cfg.scene.w_over_d:g}, g = {cfg.physics.g:g}, "
        f"seed {int(campaign.trials['seed'][k])}, {len(ids)} particles left, arch size {len(arch)}{note}"
    )
    target = out if out is not None else Path(f"{Path(campaign.path).stem}_trial{k}.png")
    from hopper.outputs import check_output_file

    check_output_file(target, "--out")
    return list(save_trial_picture(target, geometry, positions, radii, arch, title, forces, cfg.physics.wall_law))


def _arch_rows(campaign: Campaign, k: int, ids, positions, radii, geometry) -> tuple[np.ndarray, str]:
    """Rows of trial k's clogging arch in its final state (ids, positions, radii),
    and a note when none was stored and it was found now from the final state."""
    import numpy as np

    from hopper.arch import arch_indices
    from hopper.outcomes import CLOGGED

    stored = campaign.arch_ids(k)
    row_of = {int(i): row for row, i in enumerate(ids)}
    missing = [int(i) for i in stored if int(i) not in row_of]
    if missing:
        raise UserError(f"{campaign.path} is inconsistent: trial {k}'s arch ids {missing} are not among its final particles")
    arch = np.array([row_of[int(i)] for i in stored], dtype=np.int64)
    if len(arch) == 0 and str(campaign.trials["outcome"][k]) == CLOGGED:
        return arch_indices(positions, radii, geometry), " (arch found now: none stored)"
    return arch, ""


def show_movie(campaign: Campaign, k: int, out: Path | None, fps: float = 15.0, stride: int = 1) -> Path:
    """Animate trial k's stored frames (the radii stored with them) to `out`
    (.gif, or .mp4 with ffmpeg; default FILESTEM_trialK.gif here), every
    `stride`-th frame and the last, at `fps` frames per second; return it.  A
    clogged trial's arch is highlighted from its last particle's exit on.  A
    progress bar runs on stderr.

    Raises UserError when the trial has no frames or the movie cannot be written.
    """
    import numpy as np

    from hopper.outcomes import CLOGGED
    from hopper.render import render_movie
    from hopper.scene import HopperGeometry

    positions, steps = campaign.frames(k)
    if len(steps) == 0:
        with_frames = np.flatnonzero(campaign.trials["n_frames"] > 0)
        if len(with_frames) == 0:
            raise UserError(NO_FRAMES)
        listed = ", ".join(str(i) for i in with_frames[:10]) + (", ..." if len(with_frames) > 10 else "")
        raise UserError(f"trial {k} of {campaign.path} holds no frames; trials with frames: {listed}")
    chosen = np.unique(np.append(np.arange(0, len(steps), stride), len(steps) - 1))
    positions, steps = positions[chosen], steps[chosen]
    cfg = campaign.config_of(k)
    geometry = HopperGeometry.from_scene(cfg.scene)
    dt, t_settle = cfg.numerics.dt, float(campaign.trials["t_settle"][k])
    after_opening = steps * dt - t_settle  # [b<R>/F0]
    labels = [
        f"settling, t = {step * dt:.4g}" if t <= 0.5 * dt else f"t = {t:.4g} after opening"
        for step, t in zip(steps.tolist(), after_opening.tolist())
    ]
    arch, arch_from = None, None
    if str(campaign.trials["outcome"][k]) == CLOGGED:
        ids, final_positions, final_radii = campaign.final_state(k)
        rows, _ = _arch_rows(campaign, k, ids, final_positions, final_radii, geometry)
        arch = ids[rows].astype(np.int64)  # frames hold every particle id, in order
        exits = campaign.exit_times(k)
        # the clog holds from the last particle's exit on (the opening if none left)
        last_exit = float(np.nanmax(exits)) if np.isfinite(exits).any() else 0.0
        arch_from = int(np.searchsorted(after_opening, last_exit - 0.5 * dt))
        arch_from = min(arch_from, len(steps) - 1)
    title = (
        f"trial {k}: {campaign.trials['outcome'][k]}, w/d = {cfg.scene.w_over_d:g}, g = {cfg.physics.g:g}, "
        f"seed {int(campaign.trials['seed'][k])}"
    )
    target = out if out is not None else Path(f"{Path(campaign.path).stem}_trial{k}.gif")
    from hopper.outputs import check_output_file

    check_output_file(target, "--out")
    try:
        with frame_progress(f"rendering {target.name}", len(steps)) as advance:
            return render_movie(
                positions,
                campaign.frame_radii(k),
                geometry,
                target,
                fps=fps,
                labels=labels,
                title=title,
                arch_idx=arch,
                arch_from=arch_from,
                progress=advance,
            )
    except (ValueError, RuntimeError, OSError) as exc:
        raise UserError(f"cannot write the movie {target}: {' '.join(str(exc).split())}") from None


def register(app: typer.Typer) -> None:
    app.command("show")(show)
