"""`hopper export FILE --trial K --format gsd|xyz --out FILE`: a trial's frames for OVITO, HOOMD-blue's gsd, ASE."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from hopper.cli.common import console, fail


def export(
    file: Path = typer.Argument(..., help="Campaign archive (.h5)."),
    trial: int = typer.Option(..., "--trial", "-k", help="Trial index, 0 to n_trials - 1 (see hopper info)."),
    fmt: Optional[str] = typer.Option(
        None,
        "--format",
        "-f",
        help="gsd (HOOMD-blue's format; OVITO reads it; needs the gsd package) or xyz (extended XYZ; OVITO, ASE) "
        "[default: from --out's suffix, else gsd].",
    ),
    out: Optional[Path] = typer.Option(None, "--out", "-o", help="Output file [default: FILESTEM_trialK.gsd or .xyz here]."),
) -> None:
    """Write a trial's stored frames (hopper sim --save-every N) to a GSD or extended XYZ file:
    per frame the particles still in the computation, with id, type (disk or arch), radius and
    position, and a 2-D box holding the scene."""
    from hopper.archive import ArchiveError
    from hopper.export import ExportError, export_trial, format_of

    try:
        if fmt is None and out is None:
            fmt = "gsd"
        target = out if out is not None else Path(f"{file.stem}_trial{trial}.{fmt}")
        written = export_trial(file, trial, target, format_of(target, fmt))
    except (ArchiveError, ExportError) as exc:
        raise fail(str(exc)) from None
    console.print(
        f"wrote {written.path}: {written.n_frames} frames of up to {written.n_particles} particles ({written.format})",
        highlight=False,
        soft_wrap=True,
    )


def register(app: typer.Typer) -> None:
    app.command("export")(export)
