"""`hopper sim`: run trials of one condition and append them to a campaign archive."""

from __future__ import annotations

import os
from dataclasses import replace
from pathlib import Path
from typing import Optional

import typer

from hopper.cli.common import TrialBar, command_line, console, err_console, fail, print_table, trial_progress, user_errors


def build_config(
    preset_name: str,
    particles: Optional[int],
    w_over_d: float,
    g: float,
    dt: Optional[float],
    solver: Optional[str],
    integrator: Optional[str],
    precision: Optional[str],
    tol: Optional[float],
    max_time: Optional[float],
    half_width: Optional[float],
    wall_angle: Optional[float] = None,
):
    """A validated SimConfig from a preset and the options given (None: preset's)."""
    from hopper.config import preset, validate

    cfg = preset(preset_name)
    scene = replace(cfg.scene, w_over_d=w_over_d)
    if particles is not None:
        scene = replace(scene, n_particles=particles)
    if half_width is not None:
        scene = replace(scene, half_width=half_width)
    if wall_angle is not None:
        scene = replace(scene, wall_angle_deg=wall_angle)
    numerics = cfg.numerics
    for name, value in (("dt", dt), ("solver", solver), ("integrator", integrator), ("precision", precision), ("tol", tol)):
        if value is not None:
            numerics = replace(numerics, **{name: value})
    protocol = cfg.protocol if max_time is None else replace(cfg.protocol, max_time=max_time)
    return validate(replace(cfg, scene=scene, physics=replace(cfg.physics, g=g), numerics=numerics, protocol=protocol))


def summary_table(results, title: str):
    """A rich Table of outcomes per condition of `results` (TrialResults or rows
    with w_over_d, g, outcome, n_out, wall_time)."""
    import numpy as np
    from rich.table import Table

    from hopper.analysis.stats import wilson_interval

    table = Table(title=title)
    for col in ("w/d", "g", "trials", "clog", "drain", "timeout", "P_clog [95% CI]", "<n> at clog", "s/trial"):
        table.add_column(col, justify="right")
    by_condition: dict = {}
    for r in results:
        by_condition.setdefault((r.w_over_d, r.g), []).append(r)
    for (w, g), rs in sorted(by_condition.items()):
        outcomes = [r.outcome for r in rs]
        clogs = outcomes.count("clogged")
        decided = clogs + outcomes.count("drained")
        if decided:
            lo, hi = wilson_interval(clogs, decided)
            p = f"{clogs / decided:.2f} [{lo:.2f}, {hi:.2f}]"
        else:
            p = "-"
        n_clog = [r.n_out for r in rs if r.outcome == "clogged"]
        table.add_row(
            f"{w:g}", f"{g:g}", str(len(rs)), str(clogs), str(outcomes.count("drained")), str(outcomes.count("timeout")),
            p, f"{np.mean(n_clog):.1f}" if n_clog else "-", f"{np.mean([r.wall_time for r in rs]):.2f}",
        )  # fmt: skip
    return table


@user_errors
def sim(
    w_over_d: float = typer.Option(1.6, "--w-over-d", "-w", help="Exit width w in mean diameters d = 2<R>."),
    g: float = typer.Option(1e-2, "--g", "-g", help="Gravity g/F0 (paper: 1e-4 to 3e-2)."),
    particles: Optional[int] = typer.Option(None, "--particles", "-n", help="Particles per trial [preset: 800]."),
    trials: int = typer.Option(1, "--trials", "-t", help="Trials to run (appended after the seeds the archive holds)."),
    seed: int = typer.Option(0, "--seed", help="Campaign seed: trial k gets seed + k."),
    out: Path = typer.Option(Path("campaign.h5"), "--out", "-o", help="Campaign archive (HDF5); appended to if it exists."),
    device: str = typer.Option("cpu", "--device", "-d", help="cpu, cuda or cuda:k."),
    preset_name: str = typer.Option("paper", "--preset", help="paper (the paper's model) or weeks2017 (the 2017 reference code)."),
    dt: Optional[float] = typer.Option(None, "--dt", help="Time step [b<R>/F0] [preset: 0.1]."),
    solver: Optional[str] = typer.Option(None, "--solver", help="exact (CG to --tol) or lagged (one Jacobi sweep)."),
    integrator: Optional[str] = typer.Option(None, "--integrator", help="euler, heun, rk4 or implicit (linearly implicit Euler, large dt) [preset: rk4]."),
    precision: Optional[str] = typer.Option(None, "--precision", help="float64 or float32 [float64]."),
    tol: Optional[float] = typer.Option(None, "--tol", help="Relative residual of the exact solve [1e-8]."),
    max_time: Optional[float] = typer.Option(None, "--max-time", help="Simulated time budget after opening [1e4/g]; past it: timeout."),
    half_width: Optional[float] = typer.Option(None, "--half-width", help="Side walls at x = +-X [<R>] [preset: 30]."),
    wall_angle: Optional[float] = typer.Option(None, "--wall-angle", help="Slanted walls' angle from the horizontal [degrees] [34]."),
    workers: int = typer.Option(0, "--workers", help="CPU worker processes [0: one per core]."),
    batch: Optional[int] = typer.Option(None, "--batch", help="Trials per launch [CPU: 1, CUDA: all]."),
    save_every: Optional[int] = typer.Option(
        None, "--save-every",
        help="Store every particle's position every N steps, for `hopper show --movie` (default: none). "
        "Large: n_frames x N x 8 bytes per trial (before gzip), and every later append copies the whole file.",
    ),
) -> None:
    """Simulate trials of one condition (w/d, g) and archive every finished trial."""
    from hopper.archive import append_trials, open_archive
    from hopper.campaign import next_seeds, provenance, run_campaign
    from hopper.engine import TrialSpec

    if trials < 1:
        raise fail(f"--trials must be a positive integer, got {trials}")
    if batch is not None and batch < 1:
        raise fail(f"--batch must be a positive integer, got {batch}")
    if workers < 0:
        raise fail(f"--workers must be >= 0, got {workers}")
    if save_every is not None and save_every < 1:
        raise fail(f"--save-every must be a positive number of steps, got {save_every}")
    if out.suffix not in (".h5", ".hdf5"):
        raise fail(f"--out must end in .h5 or .hdf5, got {out}")
    if not out.parent.exists():
        raise fail(f"the folder of --out does not exist: {out.parent}")
    cfg = build_config(preset_name, particles, w_over_d, g, dt, solver, integrator, precision, tol, max_time, half_width, wall_angle)
    from hopper.engine import explicit_dt_limit

    limit = explicit_dt_limit(cfg)
    if cfg.numerics.dt > limit:
        err_console.print(
            f"[yellow]warning:[/] dt = {cfg.numerics.dt:g} is past {cfg.numerics.integrator}'s linear stability limit "
            f"{limit:.3g} for the stiffest contact (a small disk on a wall); runs may chatter or stop as unstable",
            highlight=False, soft_wrap=True,
        )
    prov = provenance(device, cfg.numerics.precision, command_line())
    existing = None
    if out.exists():
        existing = open_archive(out).trials
        append_trials(out, cfg, [], prov)  # checks the archive's configuration only
    seeds = next_seeds(existing, w_over_d, g, seed, trials)
    specs = [TrialSpec(w_over_d, g, s) for s in seeds]
    n_workers = workers or os.cpu_count() or 1
    n_workers = min(n_workers, trials)

    with trial_progress() as progress:
        bar = TrialBar(progress, f"w/d={w_over_d:g} g={g:g} N={cfg.scene.n_particles}", trials)

        def on_done(results):
            bar.ended((r.w_over_d, r.g, r.seed) for r in results)

        summary = run_campaign(cfg, specs, device, n_workers, batch, out, prov, on_done, save_every=save_every,
                               on_progress=bar.in_trial)
    print_table(summary_table(summary.results, f"{out.name}: this run"), keep=2)
    console.print(f"{len(summary.results)} trials appended to {out}")
    rate = summary.particle_steps / max(summary.wall_time, 1e-9)
    console.print(f"{summary.particle_steps:.3g} particle-steps in {summary.wall_time:.1f} s: {rate:.3g} particle-steps/s on {prov['device_name']}")
    if summary.failures:
        for r in summary.failures:
            err_console.print(f"[bold red]error:[/] trial seed {r.seed} (w/d={r.w_over_d:g}, g={r.g:g}) was not archived: {r.message}")
        raise typer.Exit(1)


def register(app: typer.Typer) -> None:
    app.command("sim")(sim)
