"""`hopper sweep`: a grid of conditions x trials, crash-safe, resumable, on many workers."""

from __future__ import annotations

import os
from pathlib import Path
from types import SimpleNamespace
from typing import List, Optional

import typer
from rich.table import Table

from hopper.cli.common import TrialBar, command_line, console, err_console, fail, print_table, trial_progress, user_errors
from hopper.cli.sim import CLOG_TEST_HELP

LIST_HELP = "'a,b,c', a range 'start:stop:num' or 'start:stop:num:log'"


def spec_from_options(
    config_file: Optional[Path],
    options: dict[str, Optional[str]],
    set_values: List[str],
    **sweep_options,
):
    """The SweepSpec of a TOML file (if any) with the options given overriding it."""
    from hopper.sweep import CLI_FIELDS, FIELD_KINDS, GRID_FIELDS, SweepError, build_spec, parse_values, spec_from_toml

    given = spec_from_toml(config_file) if config_file is not None else {"settings": {}}
    settings = dict(given.get("settings", {}))
    for name, value in sweep_options.items():
        if value is not None:
            given[name] = value
    for name in ("w_over_d", "g"):
        text = options.pop(name)
        if text is not None:
            given[name] = parse_values(text, "float", f"--{name.replace('_', '-')}")
    text = options.pop("preset")
    if text is not None:
        given["preset"] = parse_values(text, "str", "--preset")
    for name, text in options.items():
        if text is not None:
            key = CLI_FIELDS[name]
            settings[key] = parse_values(text, FIELD_KINDS[key], f"--{name.replace('_', '-')}")
    for item in set_values:
        key, sep, text = item.partition("=")
        key = key.strip()
        if not sep:
            raise SweepError(f"--set expects section.field=VALUES, got {item!r}")
        if key in GRID_FIELDS:
            raise SweepError(f"--set {key}: the grid is given by --{GRID_FIELDS[key].replace('_', '-')}")
        if key not in FIELD_KINDS:
            raise SweepError(
                f"--set: unknown configuration field {key!r}; known: {', '.join(k for k in FIELD_KINDS if k not in GRID_FIELDS)}"
            )
        settings[key] = parse_values(text, FIELD_KINDS[key], f"--set {key}")
    given["settings"] = settings
    return build_spec(**given)


def _plan_table(spec, outcomes) -> Table:
    table = Table(title=f"sweep: {spec.trials} trials per condition, campaign seed {spec.seed}", title_justify="left")
    for col in ("archive", "axes", "conditions", "planned", "done", "to run"):
        table.add_column(col, justify="left" if col in ("archive", "axes") else "right")
    for o in outcomes:
        axes = ", ".join(f"{k}={v}" for k, v in o.plan.axis_values.items()) or "-"
        table.add_row(
            str(o.plan.path),
            axes,
            str(len(o.plan.conditions)),
            str(o.planned),
            str(o.present_before),
            str(o.planned - o.present_before),
        )
    return table


def _archive_rows(outcome, spec):
    """Rows of the archive's planned trials, in the shape summary_table reads."""
    from hopper.archive import open_archive

    trials = open_archive(outcome.plan.path).trials
    planned = set(outcome.plan.planned(spec.seed, spec.trials))
    rows = []
    for k, key in enumerate(zip(trials["w_over_d"].tolist(), trials["g"].tolist(), trials["seed"].tolist())):
        if key in planned:
            rows.append(
                SimpleNamespace(
                    w_over_d=key[0],
                    g=key[1],
                    outcome=str(trials["outcome"][k]),
                    n_out=int(trials["n_out"][k]),
                    wall_time=float(trials["wall_time"][k]),
                )
            )
    return rows


def _warn_feasibility(plans, trials: int, device: str, workers: int, batch: Optional[int]) -> None:
    """Refuse archives whose trials cannot work or end (hopper.limits); print the
    warnings of the others (dt past the stability limit, days of work), once each."""
    from rich.markup import escape

    from hopper.limits import check_feasible

    shown = set()
    for plan in plans:
        for warning in check_feasible(plan.config, trials, device, workers, batch, plan.conditions):
            if warning in shown:
                continue
            shown.add(warning)
            where = f"{plan.path.name}: " if len(plans) > 1 and warning.startswith("expected cost") else ""
            err_console.print(f"[yellow]warning:[/] {escape(where + warning)}", highlight=False, soft_wrap=True)


@user_errors
def sweep(
    config_file: Optional[Path] = typer.Option(
        None, "--config", "-c", help="TOML sweep file (see docs/campaigns.md); options given here override it."
    ),
    w_over_d: Optional[str] = typer.Option(None, "--w-over-d", "-w", help=f"Exit widths w/d: {LIST_HELP} (default 1.6)."),
    g: Optional[str] = typer.Option(None, "--g", "-g", help=f"Gravities g/F0: {LIST_HELP} (default 0.01)."),
    trials: Optional[int] = typer.Option(None, "--trials", "-t", help="Trials per condition (default 1)."),
    seed: Optional[int] = typer.Option(
        None, "--seed", help="Campaign seed; each trial's seed derives from it and its condition (docs/campaigns.md) (default 0)."
    ),
    out: Optional[str] = typer.Option(
        None, "--out", "-o", help="Campaign archive (default sweep.h5); with archive axes one file per value, e.g. sweep_N800.h5."
    ),
    resume: bool = typer.Option(
        False, "--resume", help="Continue the sweep in --out: merge leftover shards, run only the missing trials."
    ),
    dry_run: bool = typer.Option(False, "--dry-run", help="Print the plan (archives, trials done and to run) and exit."),
    preset_name: Optional[str] = typer.Option(
        None, "--preset", help="paper or weeks2017 (default paper); several: one archive each."
    ),
    particles: Optional[str] = typer.Option(
        None, "--particles", "-n", help="Particles per trial (preset: 800); several: one archive each."
    ),
    dt: Optional[str] = typer.Option(None, "--dt", help="Time step in b<R>/F0 (preset: 0.1); several: one archive each."),
    solver: Optional[str] = typer.Option(None, "--solver", help="exact or lagged; several: one archive each."),
    integrator: Optional[str] = typer.Option(None, "--integrator", help="Integrator (preset: rk4); several: one archive each."),
    precision: Optional[str] = typer.Option(
        None, "--precision", help="float64 or float32 (default float64); several: one archive each."
    ),
    tol: Optional[str] = typer.Option(None, "--tol", help="Relative residual of the exact solve (default 1e-8)."),
    max_time: Optional[str] = typer.Option(
        None, "--max-time", help="Simulated time budget after opening (default 1e4/g); past it: timeout."
    ),
    half_width: Optional[str] = typer.Option(
        None, "--half-width", help="Side walls at x = +-X in <R> (default: none); 'none': no side walls."
    ),
    wall_angle: Optional[str] = typer.Option(
        None, "--wall-angle", help="Slanted walls' angle from the horizontal in degrees (default 34)."
    ),
    clog_test: Optional[str] = typer.Option(
        None, "--clog-test", help=CLOG_TEST_HELP.replace("[preset: certified]", "(preset: certified); several: one archive each")
    ),
    set_values: Optional[List[str]] = typer.Option(
        None, "--set", help="Any configuration field: section.field=VALUES, e.g. protocol.clog_speed=1e-9 (repeatable)."
    ),
    device: Optional[str] = typer.Option(
        None,
        "--device",
        "-d",
        help="cpu (default), cuda, cuda:k, or auto (each worker its HOPPER_DEVICE, else its GPU if it has one, else cpu).",
    ),
    devices: Optional[str] = typer.Option(
        None,
        "--devices",
        help="Several devices, one worker each: cuda:0,cuda:1, cuda (every CUDA device here), cpu,cpu (instead of --device and --workers).",
    ),
    workers: int = typer.Option(
        0, "--workers", help="Worker processes (processes executor, Dask LocalCluster) (0: one per core)."
    ),
    batch: Optional[int] = typer.Option(
        None,
        "--batch",
        help="Trials per task (cpu: 1; auto: 64); on CUDA trials per launch at once (default: up to 4096 trials or 4e6 particles); run inline, a CUDA launch holds every missing trial of the archive, the slots of ended trials taking the next ones.",
    ),
    executor: str = typer.Option(
        "auto",
        "--executor",
        help="auto, inline, processes or dask (default auto: dask with --scheduler, else inline for one worker or CUDA, else processes).",
    ),
    scheduler: Optional[str] = typer.Option(
        None, "--scheduler", help="Address of a Dask scheduler (tcp://host:8786): run the tasks on its workers."
    ),
    shard_dir: Optional[Path] = typer.Option(
        None,
        "--shard-dir",
        help="Where workers write shards (default beside the archive); must be shared by the client and every worker.",
    ),
) -> None:
    """Sweep a grid of w/d x g (and other axes) with TRIALS trials per point; crash-safe and resumable."""
    from hopper.sweep import check_outputs, plan_campaigns, run_sweep, survey

    if trials is not None and trials < 1:
        raise fail(f"--trials must be a positive integer, got {trials}")
    if seed is not None and seed < 0:
        raise fail(f"--seed must be a non-negative integer, got {seed}")
    if workers < 0:
        raise fail(f"--workers must be >= 0, got {workers}")
    if batch is not None and batch < 1:
        raise fail(f"--batch must be a positive integer, got {batch}")
    if config_file is not None and not config_file.is_file():
        raise fail(f"no such sweep file: {config_file}")
    if shard_dir is not None and not shard_dir.is_dir():
        raise fail(f"--shard-dir {shard_dir} is not a folder")
    device_list = _device_list(devices, device, workers, executor, scheduler)
    device = device or "cpu"
    options = {
        "w_over_d": w_over_d, "g": g, "preset": preset_name, "particles": particles, "dt": dt, "solver": solver,
        "integrator": integrator, "precision": precision, "tol": tol, "max_time": max_time,
        "half_width": half_width, "wall_angle": wall_angle, "clog_test": clog_test,
    }  # fmt: skip
    spec = spec_from_options(config_file, options, set_values or [], out=out, seed=seed, trials=trials)
    n_workers = len(device_list) if device_list else workers or os.cpu_count() or 1
    plans = plan_campaigns(spec)
    check_outputs(plans, shard_dir)
    _warn_feasibility(plans, spec.trials, device_list[0] if device_list else device, n_workers, batch)

    if dry_run:
        console.print(_plan_table(spec, survey(spec, shard_dir)))
        return

    with trial_progress() as progress:
        state = {}

        def on_start(outcomes):
            total = sum(o.planned - o.present_before for o in outcomes)
            state["bar"] = TrialBar(progress, f"sweep {Path(spec.out).name}", total)
            for o in outcomes:
                if o.checkpointed:
                    progress.console.print(
                        f"{o.plan.path.name}: {o.checkpointed} trials continue from checkpoints", highlight=False
                    )

        def on_report(report):
            state["bar"].ended((t.w_over_d, t.g, t.seed) for t in report.trials + report.failures)

        def on_progress(*report):
            if "bar" in state:
                state["bar"].in_trial(*report)

        summary = run_sweep(
            spec, device=device, devices=device_list, workers=n_workers, batch=batch, executor=executor, scheduler=scheduler,
            shard_root=shard_dir, resume=resume, command_line=command_line(), on_start=on_start, on_report=on_report,
            on_progress=on_progress,
        )  # fmt: skip

    _print_summary(summary, spec)


def _device_list(devices: Optional[str], device: Optional[str], workers: int, executor: str,
                 scheduler: Optional[str]) -> list[str]:  # fmt: skip
    """The devices of --devices, checked here (a single one is --device); [] without it."""
    from hopper.sweep.devices import check_devices_options, parse_devices

    if devices is None:
        return []
    listed = parse_devices(devices)
    check_devices_options(listed, device, workers, executor, scheduler)
    return listed


def _print_summary(summary, spec) -> None:
    """Each archive's table and count, the cost, and what is wrong (exit 1)."""
    from hopper.cli.sim import summary_table

    for o in summary.campaigns:
        rows = _archive_rows(o, spec)
        if rows:
            print_table(summary_table(rows, f"{o.plan.path.name}: this sweep's trials"), keep=2)
        note = f"; {o.extra} other trials in the file" if o.extra else ""
        console.print(f"{o.plan.path}: {o.present_after} of {o.planned} planned trials ({o.ran} run now{note})", highlight=False)
        for bad in o.bad_shards:
            err_console.print(
                f"[bold yellow]warning:[/] unreadable shard set aside, its trials will rerun: {bad}", highlight=False
            )
    writes = summary.shard_seconds + summary.merge_seconds
    # the share only means something when trials ran (a resume that merges only has none)
    share = f"{100 * writes / summary.sim_seconds:.1f}% of it; " if summary.sim_seconds > 0 else ""
    console.print(
        f"{summary.particle_steps:.3g} particle-steps, {summary.sim_seconds:.1f} s of simulation on {summary.executor}; "
        f"archive writes {writes:.2f} s ({share}{summary.merges} merges); wall {summary.wall_time:.1f} s",
        highlight=False,
    )
    if summary.failures:
        for r in summary.failures:
            err_console.print(
                f"[bold red]error:[/] trial seed {r.seed} (w/d={r.w_over_d:g}, g={r.g:g}) was not archived: {r.message}",
                highlight=False,
            )
        raise typer.Exit(1)
    if not summary.complete:
        raise fail("the sweep is incomplete; run it again with --resume", code=1)


def register(app: typer.Typer) -> None:
    app.command("sweep")(sweep)
