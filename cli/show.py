"""`hopper show FILE --trial K`: picture of a trial's final state, arch highlighted."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import typer

from hopper.archive import ArchiveError, Campaign, open_archive
from hopper.cli.common import UserError, console, fail
from hopper.outcomes import CLOGGED
from hopper.scene import HopperGeometry

NO_FRAMES = "this archive holds no frames (run hopper sim --save-every N)"


def show(
    file: Path = typer.Argument(..., help="Campaign archive (.h5)."),
    trial: int = typer.Option(..., "--trial", "-k", help="Trial index, 0 to n_trials - 1 (see hopper info)."),
    out: Path | None = typer.Option(
        None, "--out", "-o", help="Output PNG (a PDF is written beside it); default FILESTEM_trialK.png here."
    ),
    movie: bool = typer.Option(False, "--movie", help="Animate the trial's stored frames to GIF/MP4 instead."),
    forces: bool = typer.Option(True, "--forces/--no-forces", help="Draw contact forces as lines."),
) -> None:
    """Draw the hopper walls and the particles at the end of a trial, the clogging
    arch highlighted and contact forces as lines whose width follows the force;
    writes a PNG and a PDF."""
    try:
        campaign = open_archive(file)
        written = show_trial(campaign, trial, out, movie, forces)
    except (ArchiveError, UserError) as exc:
        raise fail(str(exc)) from None
    console.print("wrote " + " and ".join(str(p) for p in written), highlight=False)


def show_trial(campaign: Campaign, k: int, out: Path | None, movie: bool = False, forces: bool = True) -> list[Path]:
    """Render trial k of a loaded campaign; return the files written.

    Raises UserError for a trial index out of range, or for --movie on an archive
    without frames.  When the archive stores no arch for a clogged trial (an
    archive written before arches were stored), the arch is found anew from the
    final state.
    """
    from hopper.arch import arch_indices
    from hopper.render import save_trial_picture

    n = campaign.n_trials
    if not 0 <= k < n:
        raise UserError(f"trial {k} is out of range: {campaign.path} holds {n} trial(s), 0 to {n - 1}")
    if movie:
        raise UserError(NO_FRAMES)
    cfg = campaign.config_of(k)
    geometry = HopperGeometry.from_scene(cfg.scene)
    ids, positions, radii = campaign.final_state(k)
    outcome = str(campaign.trials["outcome"][k])
    stored = campaign.arch_ids(k)
    row_of = {int(i): row for row, i in enumerate(ids)}
    missing = [int(i) for i in stored if int(i) not in row_of]
    if missing:
        raise UserError(
            f"{campaign.path} is inconsistent: trial {k}'s arch ids {missing} are not among its final particles"
        )
    arch = np.array([row_of[int(i)] for i in stored], dtype=np.int64)
    note = ""
    if len(arch) == 0 and outcome == CLOGGED:
        arch = arch_indices(positions, radii, geometry)
        note = " (arch found now: none stored)"
    title = (
        f"{Path(campaign.path).name}, trial {k}: {outcome}, w/d = {cfg.scene.w_over_d:g}, g = {cfg.physics.g:g}, "
        f"seed {int(campaign.trials['seed'][k])}, {len(ids)} particles left, arch size {len(arch)}{note}"
    )
    target = out if out is not None else Path(f"{Path(campaign.path).stem}_trial{k}.png")
    return list(save_trial_picture(target, geometry, positions, radii, arch, title, forces, cfg.physics.wall_law))


def register(app: typer.Typer) -> None:
    app.command("show")(show)
