"""`hopper bench`: speed, accuracy and stability benchmarks, and the device suite."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer
from rich.table import Table

from hopper.cli.common import command_line, console, fail, user_errors

bench_app = typer.Typer(
    help="Benchmarks: particle-steps per second, speed against accuracy, the device suite, movie rendering.",
    no_args_is_help=True,
    rich_markup_mode=None,
)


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
    integrator: str = typer.Option("rk4", "--integrator", help="euler, heun, rk4 or implicit."),
    out: Path = typer.Option(Path("bench"), "--out", "-o", help="Folder for bench_speed.json and bench_speed.png."),
) -> None:
    """Particle-steps per second against trials per launch and against N."""
    from hopper.warp_setup import init_warp

    init_warp()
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
    from hopper.config import INTEGRATORS

    if integrator not in INTEGRATORS:
        raise fail(f"unknown integrator {integrator!r}; choose one of: {', '.join(INTEGRATORS)}")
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


@bench_app.command("accuracy")
@user_errors
def accuracy(
    device: str = typer.Option("cpu", "--device", "-d", help="cpu, cuda or cuda:k."),
    particles: int = typer.Option(60, "--particles", "-n", help="Particles per trial."),
    g: float = typer.Option(0.05, "--g", "-g", help="Gravity g/F0."),
    w_over_d: float = typer.Option(0.9, "--w-over-d", "-w", help="Exit width in mean diameters."),
    half_width: float = typer.Option(8.0, "--half-width", help="Side walls at x = +-X [<R>]."),
    seeds: int = typer.Option(16, "--seeds", help="Seeds of the campaign (statistics); 0: no campaign."),
    trajectory_seeds: int = typer.Option(4, "--trajectory-seeds", help="Seeds of the trajectory comparison."),
    trajectory_time: float = typer.Option(100.0, "--trajectory-time", help="Length of the compared trajectory [b<R>/F0]."),
    methods: str = typer.Option(
        "",
        "--methods",
        "-m",
        help="Comma-separated integrator:dt[:solver[:tol[:precision]]] (e.g. rk4:0.1,rk4:0.1:lagged,implicit:1); "
        "empty: the built-in set.",
    ),  # fmt: skip
    campaign_methods: str = typer.Option(
        "",
        "--campaign-methods",
        help="Which methods also run the campaign: 'all', or a list like --methods; "
        "empty: all of --methods if given, else a key subset of the built-in set.",
    ),  # fmt: skip
    reference: str = typer.Option("rk4:0.00625:exact:1e-12", "--reference", help="Reference of the trajectory error."),
    campaign_reference: str = typer.Option("rk4:0.05:exact:1e-10", "--campaign-reference", help="Reference of the statistics."),
    max_time: float = typer.Option(30000.0, "--max-time", help="Simulated time budget per trial after opening."),
    workers: int = typer.Option(0, "--workers", help="Worker processes [0: one per core]."),
    out: Path = typer.Option(Path("bench"), "--out", "-o", help="Folder for bench_accuracy.json and bench_accuracy.png."),
) -> None:
    """Error against a converged reference (one short trajectory; a small campaign's
    P_clog, mean n at clog and arch size) against wall time and force evaluations."""
    import math
    import os

    from hopper.warp_setup import init_warp

    init_warp()
    from hopper.accuracy.bench import BenchSetting, accuracy_suite
    from hopper.accuracy.report import write_accuracy_report
    from hopper.accuracy.studies import Method, default_methods, key_campaign_methods
    from hopper.campaign import git_commit
    from hopper.engine import resolve_device

    dev = resolve_device(device)
    if particles < 2:
        raise fail(f"--particles must be at least 2, got {particles}")
    if seeds < 0 or trajectory_seeds < 1:
        raise fail("--seeds must be >= 0 and --trajectory-seeds >= 1")
    if not (trajectory_time > 0 and math.isfinite(trajectory_time)):
        raise fail(f"--trajectory-time must be positive, got {trajectory_time}")
    given = [Method.parse(m) for m in methods.split(",") if m.strip()]
    method_list = given or default_methods()
    if campaign_methods.strip() == "all":
        camp_list = method_list
    elif campaign_methods.strip():
        camp_list = [Method.parse(m) for m in campaign_methods.split(",") if m.strip()]
        missing = [m.label for m in camp_list if m not in method_list]
        if missing:
            raise fail(f"--campaign-methods must be among the methods compared; not there: {', '.join(missing)}")
    else:
        camp_list = given or [m for m in key_campaign_methods() if m in method_list]
    for m in method_list:
        steps = trajectory_time / m.dt
        if abs(steps - round(steps)) > 1e-6 * steps:
            raise fail(f"--trajectory-time {trajectory_time:g} is not a whole number of steps of {m.label}")
    setting = BenchSetting(particles, g, w_over_d, half_width, max(seeds, 1), trajectory_seeds, trajectory_time, device,
                           seeds > 0, max_time)  # fmt: skip
    report = accuracy_suite(setting, method_list, Method.parse(reference), Method.parse(campaign_reference),
                            workers or os.cpu_count() or 1, lambda line: console.print(line, highlight=False), camp_list)  # fmt: skip
    json_path, png_path = write_accuracy_report(report, out, git_commit(), dev.name)

    def fmt(x, spec):
        return "-" if x is None or not math.isfinite(x) else format(x, spec)

    lines = [f"hopper bench accuracy ({dev.name}; N={particles}, g={g:g}, w/d={w_over_d:g}; "
             f"trajectory t={trajectory_time:g} vs {report['reference']['label']})",
             f"{'method':<31} {'traj.err':>9} {'wall s':>7} {'evals':>8} {'sweeps':>9} | {'camp s':>7} "
             f"{'P_clog (95%)':>16} {'n (SE)':>11} {'arch':>5} {'same':>5} {'ok':>3}"]  # fmt: skip
    for r in report["rows"]:
        t, c = r["trajectory"], r.get("campaign", {})
        err = fmt(t.get("max_error"), ".2e") if t["status"] == "ok" else t["status"]
        mark = "*" if t.get("pareto_wall") or t.get("pareto_evals") else " "
        line = f"{r['label']:<31} {err:>9}{mark}{t['wall_s']:>7.2f} {t['force_evals']:>8} {t['sweeps']:>9} |"
        if "statistics" in c:
            st, cmp = c["statistics"], c["comparison"]
            lo, hi = st["p_clog_ci95"]
            line += (f" {c['wall_s']:>7.1f} {fmt(st['p_clog'], '.2f'):>4} ({fmt(lo, '.2f')}-{fmt(hi, '.2f')})"
                     f" {fmt(st['mean_n_clog'], '.1f'):>5} ({fmt(st['se_n_clog'], '.1f'):>3}) {fmt(st['mean_arch'], '.2f'):>5}"
                     f" {fmt(cmp['same_outcome_fraction'], '.2f'):>5} {'yes' if cmp['within_error_bars'] else 'NO':>3}"
                     + ("*" if c.get("pareto_wall") else ""))  # fmt: skip
        elif c:
            line += f" {c.get('status', '')}"
        lines.append(line)
    ref_c = report.get("campaign_reference")
    if ref_c is not None:
        st = ref_c["statistics"]
        lo, hi = st["p_clog_ci95"]
        lines.append(f"{'reference ' + ref_c['label']:<69} | {ref_c['wall_s']:>7.1f} {fmt(st['p_clog'], '.2f'):>4} "
                     f"({fmt(lo, '.2f')}-{fmt(hi, '.2f')}) {fmt(st['mean_n_clog'], '.1f'):>5} ({fmt(st['se_n_clog'], '.1f'):>3}) "
                     f"{fmt(st['mean_arch'], '.2f'):>5}")  # fmt: skip
    for line in lines:
        console.print(line, highlight=False, soft_wrap=True)
    console.print("evals/sweeps: force evaluations / neighbour sweeps (evaluations + CG iterations) of the trajectory; "
                  "same: fraction of seeds with the reference's outcome; ok: within 2 SE of the reference "
                  "(P_clog, mean n, mean arch); *: on a Pareto front", highlight=False)  # fmt: skip
    console.print(f"wrote {json_path} and {png_path}")


@bench_app.command("stability")
@user_errors
def stability(
    particles: int = typer.Option(100, "--particles", "-n", help="Particles in the settled pile."),
    g: float = typer.Option(0.02, "--g", "-g", help="Gravity g/F0 of the pile."),
    steps: int = typer.Option(1000, "--steps", help="Steps per stability probe."),
    float32: bool = typer.Option(True, "--float32/--no-float32", help="Also measure float32's speed floor."),
    out: Path = typer.Option(Path("bench"), "--out", "-o", help="Folder for bench_stability.json."),
) -> None:
    """Convergence orders on a smooth scene, the largest stable dt of every method
    on a settled pile and on a lone small particle, and float32's speed floor (CPU)."""
    import json

    from hopper.warp_setup import init_warp

    init_warp()
    from hopper.accuracy.report import json_safe
    from hopper.accuracy.studies import INTEGRATORS, convergence, float32_floor, stability_table
    from hopper.campaign import git_commit

    if particles < 2 or steps < 10:
        raise fail("--particles must be >= 2 and --steps >= 10")
    doc: dict = {"commit": git_commit(), "convergence": []}
    table = Table(title="convergence on the smooth scene (error at t = 2 against dt/64 of the same method)")
    for col in ("integrator", "solver", "errors at dt = 0.2, 0.1, 0.05, 0.025", "slope", "slope vs exact solution"):
        table.add_column(col, justify="right")
    for integ in INTEGRATORS:
        for solver in ("exact", "lagged") if integ != "implicit" else ("exact",):
            c = convergence(integ, solver)
            e = convergence(integ, solver, against="exact")
            doc["convergence"] += [c, e]
            table.add_row(integ, solver, " ".join(f"{x:.2e}" for x in c["errors"]), f"{c['slope']:.2f}", f"{e['slope']:.2f}")
    console.print(table)
    stab = stability_table(
        n=particles, g=g, steps=steps, progress=lambda row: console.print(f"{row['integrator']} {row['solver']}: done")
    )
    doc["stability"] = stab
    table = Table(title=f"largest stable dt: settled pile (N={particles}, g={g:g}, lambda={stab['pile']['rate']:.3f}) "
                        f"and a lone R=0.7 disk on the floor (lambda={stab['lone']['rate']:.3f})")  # fmt: skip
    for col in (
        "method",
        "pile: linear",
        "pile: stable",
        "pile: engine stops",
        "lone: linear",
        "lone: stable",
        "lone: engine stops",
    ):
        table.add_column(col, justify="right")

    def f(x):
        return "-" if x is None else f"{x:.3g}"

    for r in stab["rows"]:
        p, lone = r["pile"], r["lone"]
        table.add_row(f"{r['integrator']} {r['solver']}", f(p["linear_dt"]), f(p["stable_dt"]), f(p["flagged_dt"]),
                      f(lone["linear_dt"]), f(lone["stable_dt"]), f(lone["flagged_dt"]))  # fmt: skip
    console.print(table)
    if float32:
        fl = float32_floor()
        doc["float32"] = fl
        console.print(
            f"float32 floor (pile of {fl['n']} at rest, g={fl['g']:g}, dt={fl['dt']:g}): max|v|/g = "
            f"{fl['float32_from_fill_final']:.2e} from the fill, {fl['float32_from_equilibrium_final']:.2e} from a float64 "
            f"equilibrium; float64 reaches {fl['float64_final']:.2e} (and keeps decaying)"
        )
    out.mkdir(parents=True, exist_ok=True)
    (out / "bench_stability.json").write_text(json.dumps(json_safe(doc), indent=2))
    console.print(f"wrote {out / 'bench_stability.json'}")


@bench_app.command("trials")
@user_errors
def trials_(
    device: str = typer.Option("cpu", "--device", "-d", help="cpu, cuda or cuda:k."),
    particles: int = typer.Option(800, "--particles", "-n", help="Particles per trial."),
    w_over_d: str = typer.Option("1.6", "--w-over-d", "-w", help="Comma-separated w/d, one trial each."),
    repeat: int = typer.Option(1, "--repeat", help="Repeat the w/d list this many times (e.g. 1024 trials of one w/d)."),
    g: float = typer.Option(1e-2, "--g", "-g", help="Gravity g/F0."),
    max_steps: Optional[int] = typer.Option(
        None, "--max-steps", help="Stop the batch after this many steps [at the trials' end]."
    ),
    chunk_reach: Optional[float] = typer.Option(None, "--chunk-reach", help="Tuning.chunk_reach for this run [0.3]."),
    out: Path = typer.Option(Path("bench"), "--out", "-o", help="Folder for bench_trials.json."),
) -> None:
    """Real trials of the paper's scene (lagged RK4, from their initial state): the
    batch's particle-steps per second, list rebuilds, roll-backs and launched steps."""
    import json

    from hopper.bench import real_trials
    from hopper.campaign import git_commit

    try:
        wds = [float(w) for w in w_over_d.split(",") if w.strip()]
    except ValueError:
        raise fail(f"--w-over-d must be a comma-separated list of numbers, got {w_over_d!r}") from None
    if not wds or repeat < 1 or particles < 2:
        raise fail("--w-over-d must list a value, --repeat must be >= 1 and --particles >= 2")
    if max_steps is not None and max_steps < 1:
        raise fail(f"--max-steps must be positive, got {max_steps}")
    if chunk_reach is not None and not 0 < chunk_reach <= 2:
        raise fail(f"--chunk-reach must lie in (0, 2], got {chunk_reach}")
    row = real_trials(particles, wds * repeat, g, device, max_steps, chunk_reach)
    row["commit"] = git_commit()
    outcomes = {o: row["outcomes"].count(o) for o in sorted(set(row["outcomes"]))}
    console.print(f"{row['device_name']}: {row['trials']} trials x {particles}, reach {row['reach']:g}: "
                  f"{row['particle_steps_per_s']:.3g} particle-steps/s over {max(row['steps'])} steps, "
                  f"{row['rebuilds']} rebuilds, {row['rollbacks']} roll-backs, {row['launched_steps']} launched steps; "
                  f"{', '.join(f'{n} {o}' for o, n in outcomes.items())}", highlight=False, soft_wrap=True)  # fmt: skip
    out.mkdir(parents=True, exist_ok=True)
    (out / "bench_trials.json").write_text(json.dumps(row, indent=2))
    console.print(f"wrote {out / 'bench_trials.json'}")


@bench_app.command("suite")
@user_errors
def suite(
    device: str = typer.Option("cuda", "--device", "-d", help="cuda or cuda:k (cpu: a smoke run, CUDA comparisons skipped)."),
    out: Path = typer.Option(
        Path("bench/gpu_suite.json"),
        "--out",
        "-o",
        help="The report (JSON, rewritten after every section); bench_speed.json/.png beside it.",
    ),  # fmt: skip
    size: str = typer.Option("full", "--size", help="full, quick (no N = 80,000 in bench_speed) or tiny (seconds, on the CPU)."),
    only: str = typer.Option("", "--only", help="Comma-separated sections to run (default: all)."),
) -> None:
    """CPU against CUDA (forces, velocities, a short trajectory), determinism and
    batch invariance on the device, and its speed: bench speed, bench_core, the
    bandwidth probe, where a step's time goes.  Exits 1 if a section failed."""
    from hopper.bench import SUITE_SIZES, device_suite
    from hopper.campaign import git_commit

    if size not in SUITE_SIZES:
        raise fail(f"unknown --size {size!r}; choose one of: {', '.join(SUITE_SIZES)}")
    if out.suffix != ".json":
        raise fail(f"--out must name a .json file, got {str(out)!r}")
    sections = [s.strip() for s in only.split(",") if s.strip()] or None
    report = device_suite(device, out, SUITE_SIZES[size], sections, git_commit(),
                          lambda line: console.print(line, highlight=False, soft_wrap=True, markup=False))  # fmt: skip
    failed = [name for name, sec in report["sections"].items() if isinstance(sec, dict) and sec.get("ok") is False]
    console.print(f"wrote {out}")
    if failed:
        raise fail(f"section(s) failed: {', '.join(failed)} (tracebacks in {out})", code=1)


@bench_app.command("peers")
@user_errors
def peers(
    particles: int = typer.Option(800, "--particles", "-n", help="Disks in the pile."),
    steps: int = typer.Option(400, "--steps", help="Timed steps per engine and repeat."),
    repeat: int = typer.Option(5, "--repeat", help="Interleaved repeats of the timing."),
    dt: float = typer.Option(0.05, "--dt", help="Time step of the timing runs [b<R>/F0]."),
    t_end: float = typer.Option(20.0, "--time", help="Simulated time of the accuracy runs."),
    dts: str = typer.Option("0.4,0.2,0.1,0.05,0.025,0.0125", "--dts", help="Comma-separated dt of the accuracy runs."),
    reference_dt: float = typer.Option(0.003125, "--reference-dt", help="dt of the reference (hopper RK4)."),
    json_out: Path = typer.Option(None, "--json", help="Write the report here (JSON)."),
    png_out: Path = typer.Option(None, "--png", help="Write the chart here (PNG)."),
) -> None:
    """hopper beside jax-md and LAMMPS (pip install -e '.[peers]') on the same pile, on the
    CPU, drag-only model (b = 0): force evaluations per particle per second, and the
    error each reaches against a converged reference at several dt."""
    import math

    from hopper.bench_peers import missing_line, missing_peers, peers_suite, write_peers_report
    from hopper.campaign import git_commit

    try:
        dt_list = [float(v) for v in dts.split(",") if v.strip()]
    except ValueError:
        raise fail(f"--dts must be a comma-separated list of numbers, got {dts!r}") from None
    if particles < 2 or steps < 1 or repeat < 1:
        raise fail("--particles must be >= 2, --steps and --repeat >= 1")
    for name, value in [("--dt", dt), ("--time", t_end), ("--reference-dt", reference_dt)] + [("--dts", v) for v in dt_list]:
        if not (math.isfinite(value) and value > 0):
            raise fail(f"{name} must be positive, got {value:g}")
    if not dt_list:
        raise fail("--dts must list at least one dt")
    for v in dt_list + [reference_dt, 2 * reference_dt]:
        if abs(t_end / v - round(t_end / v)) > 1e-9 * t_end / v:
            raise fail(f"--time {t_end:g} is not a whole number of steps of dt = {v:g}")
    missing = missing_peers()
    if missing:
        console.print(missing_line(missing), markup=False, highlight=False, soft_wrap=True)
    report = peers_suite(particles, steps, repeat, dt, t_end, tuple(dt_list), reference_dt,
                         progress=lambda line: console.print(line, highlight=False))  # fmt: skip
    report["commit"] = git_commit()
    report["command"] = command_line()
    versions = {r["engine"]: r["version"] for r in report["throughput"]}
    console.print("versions: " + ", ".join(f"{k} {v}" for k, v in versions.items()), highlight=False, soft_wrap=True)
    table = Table(title=f"force evaluations per particle per second (N={particles}, dt={dt:g}, {steps} steps x {repeat})")
    for col in ("pile", "engine", "method", "median", "min", "max", "per CPU s"):
        table.add_column(col, justify="right")
    for r in report["throughput"]:
        table.add_row(r["window"], r["engine"], r["method"], f"{r['median']:.3g}", f"{r['min']:.3g}", f"{r['max']:.3g}",
                      f"{r['median_per_cpu_s']:.3g}")  # fmt: skip
    console.print(table)
    acc = report["accuracy"]
    ref = acc["reference"]
    table = Table(
        title=f"max |x - x_ref| at t = {t_end:g}; x_ref: hopper RK4 dt = {ref['dt']:g} (own error ~{ref['error_estimate']:.1e})"
    )
    for col in ("engine", "method", "dt", "evals", "error", "wall s", "to hopper euler"):
        table.add_column(col, justify="right")
    for r in acc["rows"]:
        err = f"{r['error']:.2e}" if r["error"] is not None else "unstable"
        same = f"{r['distance_to_hopper_euler']:.1e}" if "distance_to_hopper_euler" in r else ""
        table.add_row(r["engine"], r["method"], f"{r['dt']:g}", str(r["evals_per_particle"]), err, f"{r['wall_s']:.3f}", same)
    console.print(table)
    write_peers_report(report, json_out, png_out)
    for path in (json_out, png_out):
        if path is not None:
            console.print(f"wrote {path}")


@bench_app.command("movie")
@user_errors
def movie(
    frames: int = typer.Option(1000, "--frames", help="Frames to render."),
    particles: int = typer.Option(800, "--particles", "-n", help="Particles of the synthetic trial."),
    dpi: int = typer.Option(80, "--dpi", help="Resolution (hopper show --movie's default: 80)."),
    movie_format: str = typer.Option("gif", "--format", help="gif or mp4 (needs ffmpeg)."),
    out: Path = typer.Option(Path("bench"), "--out", "-o", help="Folder for bench_movie.json and the movie."),
) -> None:
    """Seconds to render a movie of FRAMES frames of a synthetic trial (the paper's
    scene draining, then clogged), as `hopper show --movie` does."""
    import json

    from hopper.campaign import git_commit
    from hopper.render import bench_movie

    if frames < 1 or particles < 1 or not 10 <= dpi <= 600:
        raise fail(f"--frames and --particles must be positive and --dpi in 10..600, got {frames}, {particles}, {dpi}")
    if movie_format not in ("gif", "mp4"):
        raise fail(f"unknown movie format {movie_format!r}; choose gif or mp4")
    out.mkdir(parents=True, exist_ok=True)
    try:
        row = bench_movie(out, particles, frames, dpi, "." + movie_format)
    except (ValueError, RuntimeError, OSError) as exc:
        raise fail(f"cannot write the movie: {' '.join(str(exc).split())}") from None
    row["commit"] = git_commit()
    (out / "bench_movie.json").write_text(json.dumps(row, indent=2))
    console.print(f"{row['n_frames']} frames of {row['n_particles']} particles at {row['dpi']} dpi ({row['format']}): "
                  f"{row['wall_s']:.2f} s, {row['frames_per_s']:.1f} frames/s, {row['bytes'] / 1e6:.2f} MB",
                  highlight=False)  # fmt: skip
    console.print(f"wrote {out / 'bench_movie.json'} and {row['path']}", highlight=False)


def register(app: typer.Typer) -> None:
    app.add_typer(bench_app, name="bench")
