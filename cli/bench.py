"""`hopper bench`: speed (and, later, accuracy) benchmarks."""

from __future__ import annotations

from pathlib import Path

import typer
from rich.table import Table

from hopper.cli.common import console, fail, user_errors

bench_app = typer.Typer(help="Benchmarks: particle-steps per second, speed against accuracy.", no_args_is_help=True)


def _int_list(text: str, name: str) -> list[int]:
    try:
        values = [int(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise fail(f"{name} must be a comma-separated list of integers, got {text!r}") from None
    if not values or min(values) < 1:
        raise fail(f"{name} must list positive integers, got {text!r}")
    return values


@bench_app.command("speed")
@user_errors
def speed(
    device: str = typer.Option("cpu", "--device", "-d", help="cpu, cuda or cuda:k."),
    particles: str = typer.Option("800", "--particles", "-n", help="Comma-separated N values, e.g. 800,8000,80000."),
    trials: str = typer.Option("1", "--trials", "-t", help="Comma-separated trials per launch, e.g. 1,16,128,1024,4096."),
    solvers: str = typer.Option("lagged,exact", "--solvers", help="Comma-separated: lagged, exact."),
    steps: int = typer.Option(200, "--steps", help="Timed steps per measurement."),
    precision: str = typer.Option("float64", "--precision", help="float64 or float32."),
    integrator: str = typer.Option("rk4", "--integrator", help="euler, heun or rk4."),
    out: Path = typer.Option(Path("bench"), "--out", "-o", help="Folder for bench_speed.json and bench_speed.png."),
) -> None:
    """Particle-steps per second against trials per launch and against N."""
    from hopper.bench import speed_suite, write_report
    from hopper.campaign import git_commit
    from hopper.engine import resolve_device

    resolve_device(device)
    solver_list = [s.strip() for s in solvers.split(",") if s.strip()]
    for s in solver_list:
        if s not in ("lagged", "exact"):
            raise fail(f"unknown solver {s!r}; choose lagged or exact")
    if precision not in ("float64", "float32"):
        raise fail(f"unknown precision {precision!r}; choose float64 or float32")
    if integrator not in ("euler", "heun", "rk4"):
        raise fail(f"unknown integrator {integrator!r}; choose euler, heun or rk4")
    if steps < 1:
        raise fail(f"--steps must be positive, got {steps}")
    table = Table(title=f"hopper bench speed ({device}, {precision}, {integrator})")
    for col in ("solver", "N", "trials", "steps", "wall s", "particle-steps/s", "CG iters/stage"):
        table.add_column(col, justify="right")

    def show(row):
        console.print(
            f"{row['solver']:>6} N={row['n_particles']:<6} trials={row['trials_per_launch']:<5} "
            f"{row['particle_steps_per_s']:.3g} particle-steps/s"
        )
        table.add_row(
            row["solver"], str(row["n_particles"]), str(row["trials_per_launch"]), str(row["steps"]),
            f"{row['wall_s']:.2f}", f"{row['particle_steps_per_s']:.3g}", f"{row['cg_iters_per_stage']:.1f}",
        )  # fmt: skip

    rows = speed_suite(device, _int_list(particles, "--particles"), _int_list(trials, "--trials"), solver_list, steps,
                       precision, integrator, show)  # fmt: skip
    console.print(table)
    json_path, png_path = write_report(rows, out, git_commit())
    console.print(f"wrote {json_path} and {png_path}")


@bench_app.command("scaling")
@user_errors
def scaling(
    particles: int = typer.Option(800, "--particles", "-n", help="Particles per trial."),
    workers: str = typer.Option("1,2", "--workers", help="Comma-separated worker counts, measured in one run."),
    steps: int = typer.Option(300, "--steps", help="Timed steps per worker."),
    solver: str = typer.Option("lagged", "--solver", help="lagged or exact."),
    out: Path = typer.Option(Path("bench"), "--out", "-o", help="Folder for bench_scaling.json."),
) -> None:
    """CPU throughput with 1, 2, ... worker processes (one trial each, concurrently)."""
    import json

    from hopper.bench import worker_scaling

    if solver not in ("lagged", "exact"):
        raise fail(f"unknown solver {solver!r}; choose lagged or exact")
    rows = worker_scaling(particles, steps, _int_list(workers, "--workers"), solver)
    table = Table(title=f"hopper bench scaling (cpu, N={particles}, {solver}, rk4)")
    for col in ("workers", "aggregate particle-steps/s", "per worker", "speed-up"):
        table.add_column(col, justify="right")
    for r in rows:
        per = ", ".join(f"{v:.3g}" for v in r["per_worker_particle_steps_per_s"])
        table.add_row(str(r["workers"]), f"{r['aggregate_particle_steps_per_s']:.3g}", per, f"{r['speedup_vs_first']:.2f}")
    console.print(table)
    out.mkdir(parents=True, exist_ok=True)
    (out / "bench_scaling.json").write_text(json.dumps(rows, indent=2))
    console.print(f"wrote {out / 'bench_scaling.json'}")


def register(app: typer.Typer) -> None:
    app.add_typer(bench_app, name="bench")
