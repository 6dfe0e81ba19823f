"""`hopper figures FILE... --out DIR`: the paper's simulation figures from archives.

The drawing is done by :func:`hopper.analysis.figures.make_figures`.
"""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from hopper.cli.common import (
    across_numerics_option,
    console,
    err_console,
    fail,
    leading_seeds_option,
    level_option,
    warn_seed_holes,
)

FORMATS = ("png", "pdf", "svg")


def figures(
    files: list[Path] = typer.Argument(
        ...,
        help="Campaign archives (.h5); those of one base configuration make one campaign, others are drawn apart (OUT/<label>/).",
    ),
    out: Path = typer.Option(..., "--out", "-o", help="Folder for the figures."),
    paper: bool = typer.Option(False, "--paper", help="Overlay the numbers the paper quotes (cited reference data)."),
    particles: Optional[int] = typer.Option(None, "--particles", help="Draw only trials with this N0."),
    formats: str = typer.Option("png,pdf", "--formats", help="Comma-separated: png, pdf, svg."),
    level: float = level_option(),
    leading_seeds: bool = leading_seeds_option(),
    across_numerics: bool = across_numerics_option(),
) -> None:
    """Draw the paper's simulation figures 3a-b, 4a-b, 5a-b (per g), 6a-b, 7a-b and 9a of Tao, Wilson & Weeks (2021)."""
    from hopper.analysis.figures import configurations_figure, make_figures
    from hopper.analysis.tables import AnalysisError, analyse
    from hopper.archive import ArchiveError, group_by_configuration, load_trials

    chosen = tuple(f.strip().lower() for f in formats.split(",") if f.strip())
    bad = [f for f in chosen if f not in FORMATS]
    if bad or not chosen:
        raise fail(f"unknown format(s) {', '.join(bad) or '(none)'}; choose from {', '.join(FORMATS)}")
    try:
        groups = group_by_configuration(files, across_numerics)
        warn_seed_holes(files, leading_seeds)
    except ArchiveError as exc:
        raise fail(str(exc)) from None
    drawn = 0
    analyses = []
    for label, members in groups:
        # archives of different base configurations are drawn apart, each in its own folder
        folder = out / label if label else out
        try:
            analysis = analyse(load_trials(members, across_numerics, leading_seeds), n_boot=0, level=level, n_particles=particles)
            written, skipped = make_figures(analysis, folder, paper=paper, formats=chosen)
            analyses.append((label, analysis))
        except (ArchiveError, AnalysisError) as exc:
            if len(groups) == 1:
                raise fail(str(exc)) from None
            err_console.print(f"[yellow]skipped[/] {label}: {exc}", highlight=False)
            continue
        except OSError as exc:
            raise fail(f"cannot write to {folder}: {exc.strerror or exc}") from None
        for reason in skipped:
            err_console.print(f"[yellow]skipped[/] {reason}", highlight=False)
        if written:
            drawn += 1
            names = sorted({p.stem for p in written})
            source = f" from {', '.join(Path(m).name for m in members)}" if label else ""
            console.print(
                f"wrote {len(names)} figures ({', '.join(chosen)}) to {folder}{source}: {', '.join(names)}", highlight=False
            )
    if not drawn:
        raise fail("the data support none of the figures (see above)")
    if len(analyses) > 1:
        try:
            both = configurations_figure(analyses, out, formats=chosen)
        except OSError as exc:
            raise fail(f"cannot write to {out}: {exc.strerror or exc}") from None
        if both:
            console.print(
                f"wrote p_clog_by_configuration ({', '.join(chosen)}) to {out}: the configurations side by side", highlight=False
            )


def register(app: typer.Typer) -> None:
    app.command("figures")(figures)
