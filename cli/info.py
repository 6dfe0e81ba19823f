"""`hopper info FILE`: what a campaign archive holds."""

from __future__ import annotations

import math
from pathlib import Path

from typing import TYPE_CHECKING

import typer

from hopper.cli.common import console, fail, print_table

if TYPE_CHECKING:
    from hopper.archive import Campaign


def info(file: Path = typer.Argument(..., help="Campaign archive (.h5).")) -> None:
    """Summarise a campaign archive: schema, provenance, configuration, outcomes per condition."""
    from hopper.archive import ArchiveError, open_archive

    try:
        campaign = open_archive(file)
    except ArchiveError as exc:
        raise fail(str(exc)) from None
    render(campaign)


def render(campaign: Campaign) -> None:
    """Print the summary of a loaded campaign on the console."""
    from rich.table import Table

    major, minor = campaign.schema_version
    console.print(f"[bold]{campaign.path}[/]", highlight=False)
    console.print(
        f"hopper schema {major}.{minor}, created by {campaign.creator['name']} {campaign.creator['version']}"
        f" (author {campaign.author}); {campaign.n_trials} trials in {len(campaign.appends)} append(s)",
        highlight=False,
    )

    provenance = Table(title="provenance (creation)", show_header=False, title_justify="left")
    for key, value in sorted(campaign.provenance.items()):
        provenance.add_row(key, str(value))
    console.print(provenance)

    cfg = campaign.config
    config = Table(title="configuration", show_header=False, title_justify="left")
    config.add_row("preset", cfg.preset)
    config.add_row("particles, polydispersity", f"{cfg.scene.n_particles}, {cfg.scene.polydispersity}")
    config.add_row("wall angle, half width X", f"{cfg.scene.wall_angle_deg}°, {cfg.scene.half_width}")
    config.add_row("wall law, coupling range", f"{cfg.physics.wall_law}, {cfg.physics.coupling_range}")
    config.add_row(
        "integrator, dt, solver",
        f"{cfg.numerics.integrator}, {cfg.numerics.dt}, {cfg.numerics.solver}"
        + (f" (tol {cfg.numerics.tol:g})" if cfg.numerics.solver == "exact" else ""),
    )
    config.add_row("precision", cfg.numerics.precision)
    config.add_row(
        "clog criterion",
        f"max {cfg.protocol.clog_component} / g < {cfg.protocol.clog_speed:g}"
        + (", or certified sooner" if cfg.protocol.clog_test == "certified" else ""),
    )
    max_time = cfg.protocol.max_time
    config.add_row("time budget after opening", "1e4 / g" if max_time is None else f"{max_time:g}")
    console.print(config)

    # holes in a sweep's seeds k = 0, 1, ...: trials unfinished when a launch stopped (the
    # held ones are then biased toward quick outcomes) or stopped as unstable
    coverage = {(c.w_over_d, c.g): c for c in campaign.seed_coverage()}
    conditions = Table(
        title="outcomes per condition" + (" (seeds: the sweep's trials k = 0, 1, ... held)" if coverage else ""),
        title_justify="left",
    )
    headers = ["w/d", "g", "trials", "clogged", "drained", "timeout", "mean n_out at clog"]
    for header in headers + (["complete", "holes"] if coverage else []):
        conditions.add_column(header, justify="right")
    for row in campaign.conditions():
        mean = row["mean_n_out_clogged"]
        c = coverage.get((row["w_over_d"], row["g"]))
        seeds = [f"k < {c.leading}" if c.held else "-", str(c.missing) if c.missing else "none"] if c else []
        conditions.add_row(
            f"{row['w_over_d']:g}",
            f"{row['g']:g}",
            str(row["n_trials"]),
            str(row["clogged"]),
            str(row["drained"]),
            str(row["timeout"]),
            "-" if math.isnan(mean) else f"{mean:.1f}",
            *seeds,
        )
    print_table(conditions, keep=2)


def register(app: typer.Typer) -> None:
    app.command("info")(info)
