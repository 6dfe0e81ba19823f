"""`hopper sim`: run trials of one condition and append them to a campaign archive (a one-point sweep)."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from types import SimpleNamespace
from typing import Optional

import typer
from rich.markup import escape

from hopper.cli.common import TrialBar, command_line, console, err_console, fail, print_table, trial_progress, user_errors


CLOG_TEST_HELP = (
    "How a clog is recognised: certified (the speeds provably only decay: the same outcome, N and arch, "
    "sooner) or threshold (max speed / g < protocol.clog_speed, 1e-10) [preset: certified]."
)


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
    clog_test: Optional[str] = None,
):
    """A validated SimConfig from a preset and the options given (None: preset's)."""
    from hopper.api import make_config

    given = {
        "half_width": half_width,
        "wall_angle_deg": wall_angle,
        "dt": dt,
        "solver": solver,
        "integrator": integrator,
        "precision": precision,
        "tol": tol,
        "max_time": max_time,
        "clog_test": clog_test,
    }
    return make_config(
        preset_name,
        w_over_d=w_over_d,
        g=g,
        n_particles=particles,
        **{name: value for name, value in given.items() if value is not None},
    )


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
    trials: int = typer.Option(1, "--trials", "-t", help="Trials to run (the next k of the condition that the archive lacks)."),
    seed: Optional[int] = typer.Option(
        None,
        "--seed",
        help="Campaign seed; trial k's seed derives from it and the condition (docs/campaigns.md) [the archive's; 0 for a new one].",
    ),
    resume: bool = typer.Option(
        False, "--resume", help="--trials is the condition's total: run only the k < TRIALS the archive lacks."
    ),
    out: Path = typer.Option(Path("campaign.h5"), "--out", "-o", help="Campaign archive (HDF5); appended to if it exists."),
    device: Optional[str] = typer.Option(None, "--device", "-d", help="cpu (default), cuda or cuda:k."),
    devices: Optional[str] = typer.Option(
        None, "--devices", help="Several devices, one worker each: cuda:0,cuda:1, cuda (every CUDA device here), cpu,cpu."
    ),
    preset_name: str = typer.Option(
        "paper", "--preset", help="paper (the paper's model) or weeks2017 (the 2017 reference code)."
    ),
    dt: Optional[float] = typer.Option(None, "--dt", help="Time step [b<R>/F0] [preset: 0.1]."),
    solver: Optional[str] = typer.Option(None, "--solver", help="exact (CG to --tol) or lagged (one Jacobi sweep)."),
    integrator: Optional[str] = typer.Option(
        None, "--integrator", help="euler, heun, rk4 or implicit (linearly implicit Euler, large dt) [preset: rk4]."
    ),
    precision: Optional[str] = typer.Option(None, "--precision", help="float64 or float32 [float64]."),
    tol: Optional[float] = typer.Option(None, "--tol", help="Relative residual of the exact solve [1e-8]."),
    max_time: Optional[float] = typer.Option(
        None, "--max-time", help="Simulated time budget after opening [1e4/g]; past it: timeout."
    ),
    half_width: Optional[float] = typer.Option(None, "--half-width", help="Side walls at x = +-X [<R>] [default: none]."),
    wall_angle: Optional[float] = typer.Option(
        None, "--wall-angle", help="Slanted walls' angle from the horizontal [degrees] [34]."
    ),
    clog_test: Optional[str] = typer.Option(None, "--clog-test", help=CLOG_TEST_HELP),
    workers: int = typer.Option(0, "--workers", help="CPU worker processes [0: one per core]."),
    batch: Optional[int] = typer.Option(
        None,
        "--batch",
        help="Trials per task on the CPU [1]; on CUDA trials per launch at once [up to 4096 trials and 4e6 "
        "particles], the slots of ended trials taking the next ones.",
    ),
    initial: Optional[Path] = typer.Option(
        None,
        "--initial",
        help="Start from this state (NPZ or HDF5: position (N, 2), radius (N,), optional velocity (N, 2)) "
        "instead of the seeded fill; sets --particles; one trial.",
    ),
    opened: bool = typer.Option(False, "--opened", help="Start with the exit open (no floor, no settling)."),
    save_every: Optional[int] = typer.Option(
        None,
        "--save-every",
        help="Store every particle's position every N steps, for `hopper show --movie` and `hopper export` (default: none). "
        "Large: n_frames x N x 8 bytes per trial (before gzip), and every later append copies the whole file.",
    ),
) -> None:
    """Simulate trials of one condition (w/d, g) and archive every finished trial."""
    import contextlib

    from hopper.api import run_trials
    from hopper.outputs import check_output_file

    _check_options(seed, trials, batch, workers, save_every, out)
    device_list = _device_list(devices, device, workers)
    check_output_file(out, "--out")  # before any trial runs
    state = _initial_state(initial, particles, trials)
    if state is not None:
        particles = state.n_particles
    cfg = build_config(
        preset_name, particles, w_over_d, g, dt, solver, integrator, precision, tol, max_time, half_width, wall_angle, clog_test
    )
    if state is not None or opened:
        from hopper.config import validate

        cfg = validate(replace(cfg, protocol=replace(cfg.protocol, initial_state=state.encode() if state else None,
                                                     start_opened=opened)))  # fmt: skip
    rows = []  # what the summary table shows of each archived trial (not its arrays)
    with contextlib.ExitStack() as stack:
        progress = {}

        def on_start():  # once the archive, the output and the seed are checked
            progress["bar"] = TrialBar(stack.enter_context(trial_progress()),
                                       f"w/d={w_over_d:g} g={g:g} N={cfg.scene.n_particles}", trials)  # fmt: skip

        def on_done(results):
            rows.extend(SimpleNamespace(w_over_d=r.w_over_d, g=r.g, outcome=r.outcome, n_out=r.n_out, wall_time=r.wall_time)
                        for r in results if r.outcome != "unstable")  # fmt: skip
            progress["bar"].ended((r.w_over_d, r.g, r.seed) for r in results)

        def on_progress(*args):
            progress["bar"].in_trial(*args)

        def on_warning(text):
            err_console.print(f"[yellow]warning:[/] {escape(text)}", highlight=False, soft_wrap=True)

        run = run_trials(cfg, trials=trials, seed=seed, out=out, device=device or "cpu", devices=device_list,
                         workers=workers, batch=batch,
                         save_every=save_every, resume=resume, command_line=command_line(), on_start=on_start,
                         on_trials_done=on_done, on_warning=on_warning, on_progress=on_progress,
                         keep_results=False)  # fmt: skip
    _print_run(rows, run, out, ",".join(device_list))


def _check_options(
    seed: Optional[int], trials: int, batch: Optional[int], workers: int, save_every: Optional[int], out: Path
) -> None:
    from hopper.seeds import MAX_TRIALS

    if seed is not None and seed < 0:
        raise fail(f"--seed must be a non-negative integer, got {seed}")
    if not 1 <= trials <= MAX_TRIALS:
        raise fail(f"--trials must be a positive integer of at most {MAX_TRIALS:,}, got {trials}")
    if batch is not None and batch < 1:
        raise fail(f"--batch must be a positive integer, got {batch}")
    if workers < 0:
        raise fail(f"--workers must be >= 0, got {workers}")
    if save_every is not None and save_every < 1:
        raise fail(f"--save-every must be a positive number of steps, got {save_every}")
    if out.suffix not in (".h5", ".hdf5"):
        raise fail(f"--out must end in .h5 or .hdf5, got {out}")


def _device_list(devices: Optional[str], device: Optional[str], workers: int) -> list[str]:
    """The devices of --devices, checked ([] without it)."""
    from hopper.sweep.devices import check_devices_options, parse_devices

    if devices is None:
        return []
    listed = parse_devices(devices)
    check_devices_options(listed, device, workers, "auto", None)
    return listed


def _initial_state(initial: Optional[Path], particles: Optional[int], trials: int):
    """The --initial state (None without it), checked against --particles and --trials."""
    if initial is None:
        return None
    from hopper.initial import read_state_file

    state = read_state_file(initial)
    if particles is not None and particles != state.n_particles:
        raise fail(f"--particles {particles} disagrees with the {state.n_particles} particles of --initial {initial}")
    if trials != 1:
        raise fail("--initial gives every trial the same start, so the trials would be identical: use --trials 1")
    return state


def _print_run(rows, run, out: Path, on: str = "") -> None:
    """The run's table, its cost, and its unstable trials (exit 1)."""
    summary, prov = run.summary, run.provenance
    print_table(summary_table(rows, f"{out.name}: this run"), keep=2)
    console.print(f"{len(rows)} trials appended to {out}")
    rate = summary.particle_steps / max(summary.wall_time, 1e-9)
    console.print(
        f"{summary.particle_steps:.3g} particle-steps in {summary.wall_time:.1f} s: {rate:.3g} particle-steps/s on {on or prov['device_name']}"
    )
    if summary.failures:
        for r in summary.failures:
            err_console.print(
                f"[bold red]error:[/] trial seed {r.seed} (w/d={r.w_over_d:g}, g={r.g:g}) was not archived: {r.message}"
            )
        raise typer.Exit(1)


def register(app: typer.Typer) -> None:
    app.command("sim")(sim)
