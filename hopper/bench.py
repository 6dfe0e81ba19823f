"""Speed benchmarks (`hopper bench speed`).

A measurement starts from a dense pile (every particle touching ~4-6 others, as
in a settled hopper), runs a warm-up that compiles the kernels and captures the
step, then times whole steps through the engine's real loop (neighbour-list
rebuilds and per-chunk bookkeeping included; not the final collection of every
trial's result, which a campaign does once per trial, at its end; BENCHMARKS.md,
session 24).  The figure of merit is particle-steps per second: (trials x
particles x steps) / wall seconds.
"""

from __future__ import annotations

import datetime as _dt
import json
import math
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from hopper.config import SimConfig, preset
from hopper.engine import Simulation, TrialSpec
from hopper.scene import HopperGeometry, draw_radii, trial_rng


def dense_pile(config: SimConfig, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """(positions (N, 2), radii (N,)) [<R>]: rows at one mean diameter pitch,
    triangular stacking, filling the hopper from the floor up."""
    s = config.scene
    rng = trial_rng(seed)
    radii = draw_radii(s.n_particles, s.polydispersity, s.clip_sigma, rng)
    geometry = HopperGeometry.from_scene(s)
    pos = np.empty((s.n_particles, 2))
    i, row = 0, 0
    y = config.protocol.floor_y + 1.0
    while i < s.n_particles:
        half = float(geometry.inner_half_width(y, margin=1.0))
        if half >= 0:
            k = min(int(half) + 1, s.n_particles - i)
            xs = np.arange(k) * 2.0 - (k - 1) + 0.5 * (row % 2)
            pos[i : i + k] = np.column_stack([xs, np.full(k, y)])
            i += k
            row += 1
        y += math.sqrt(3.0)
    return pos, radii


def scaled_scene(config: SimConfig, n_particles: int) -> SimConfig:
    """The scene with N particles and side walls widened as sqrt(N/800), so the
    pile keeps its aspect ratio."""
    X = config.scene.half_width or 30.0
    return replace(config, scene=replace(config.scene, n_particles=n_particles, half_width=X * math.sqrt(n_particles / 800)))


def dense_batch(config: SimConfig, device: str, n_particles: int, n_trials: int) -> Simulation:
    """A batch of n_trials dense piles (seeds 0 … n_trials - 1) of the scaled
    scene, held in one phase: settling, so the clog test never runs (clog_speed 1
    lets float32 validate)."""
    cfg = scaled_scene(config, n_particles)
    cfg = replace(cfg, protocol=replace(cfg.protocol, settle_speed=1e-300, clog_speed=1.0))
    piles = [dense_pile(cfg, seed) for seed in range(n_trials)]
    specs = [TrialSpec(cfg.scene.w_over_d, cfg.physics.g, seed) for seed in range(n_trials)]
    return Simulation(cfg, specs, device, initial=(np.stack([p for p, _ in piles]), np.stack([r for _, r in piles])))


def speed_point(
    config: SimConfig, device: str, n_particles: int, n_trials: int, steps: int, warmup: int = 20, before_timing=None
) -> dict:
    """Time `steps` steps of `n_trials` trials of `n_particles` particles.
    before_timing(): called after the warm-up (e.g. a barrier across workers)."""
    t0 = time.perf_counter()
    sim = dense_batch(config, device, n_particles, n_trials)
    cfg = sim.config
    sim.run(max_steps=warmup)
    t_setup = time.perf_counter() - t0
    if before_timing is not None:
        before_timing()
    t0 = time.perf_counter()
    sim.run(max_steps=steps, collect=False)  # the steps, not the 1,000s of results a campaign takes once each
    wall = time.perf_counter() - t0
    iters = sim.state.trial_cg_iters.numpy()
    stages = sim.tableau.stages * (steps + warmup)
    return {
        "device": sim.device.alias,
        "device_name": sim.device.name,
        "n_particles": n_particles,
        "trials_per_launch": n_trials,
        "solver": cfg.numerics.solver,
        "integrator": cfg.numerics.integrator,
        "precision": cfg.numerics.precision,
        "dt": cfg.numerics.dt,
        "steps": steps,
        "wall_s": wall,
        "setup_s": t_setup,
        "particle_steps_per_s": n_trials * n_particles * steps / wall,
        "cg_iters_per_stage": float(iters.mean() / stages) if cfg.numerics.solver == "exact" else 0.0,
    }


def loop_profile(config: SimConfig, device: str, n_particles: int, n_trials: int, steps: int) -> dict:
    """Where run()'s wall time goes for `steps` steps of a dense batch: seconds in
    the list rebuilds, roll-back snapshots, the steps' launches (to their end on
    the device), the final results, and the rest (host checks, read-backs), with
    the chunk count.  Each timed part ends with a device synchronisation, which
    run() does at the next read-back anyway."""
    import collections

    import warp as wp

    sim = dense_batch(config, device, n_particles, n_trials)
    sim.run(max_steps=20)
    seconds: collections.Counter = collections.Counter()
    calls: collections.Counter = collections.Counter()

    def timed(owner, name: str) -> None:
        fn = getattr(owner, name)

        def wrapped(*args, **kwargs):
            t0 = time.perf_counter()
            out = fn(*args, **kwargs)
            wp.synchronize_device(sim.device)
            seconds[name] += time.perf_counter() - t0
            calls[name] += 1
            return out

        setattr(owner, name, wrapped)

    for owner, name in ((sim, "rebuild_lists"), (sim.state, "snapshot"), (sim, "launch_steps"), (sim, "results")):
        timed(owner, name)
    wp.synchronize_device(sim.device)
    t0 = time.perf_counter()
    sim.run(max_steps=steps)
    wall = time.perf_counter() - t0
    return {
        "device_name": sim.device.name, "n_particles": n_particles, "trials_per_launch": n_trials, "steps": steps,
        "wall_s": wall, "seconds": dict(seconds), "other_s": wall - sum(seconds.values()),
        "chunks": calls["launch_steps"], "steps_per_s_in_launches": steps / seconds["launch_steps"],
        "rebuild_parts_ms": rebuild_parts(sim),
    }  # fmt: skip


def rebuild_parts(sim, repeats: int = 20) -> dict:
    """Median milliseconds of each part of a neighbour-list rebuild (Simulation.rebuild_lists's
    own calls, each timed to its end on the device): lifting the points, the hash grid's
    build (sort and cell ranges), the lists' build, and reading the longest list back."""
    import warp as wp

    parts = {
        "lift_points": sim.lift_points,
        "grid_build": lambda: sim.grid.build(sim.points, sim.cell),
        "build_lists": sim.build_lists,
        "read_back": lambda: int(sim.overflow.numpy()[0]),
    }
    times: dict = {name: [] for name in parts}
    with wp.ScopedDevice(sim.device):
        for _ in range(repeats):
            for name, part in parts.items():
                wp.synchronize_device(sim.device)
                t0 = time.perf_counter()
                part()
                wp.synchronize_device(sim.device)
                times[name].append(1e3 * (time.perf_counter() - t0))
    return {name: float(np.median(v)) for name, v in times.items()}


def _timed_point(args) -> dict:
    """Worker body for :func:`worker_scaling`: one speed point, with wall-clock
    stamps of its timed region so concurrent workers can be aggregated."""
    from hopper.warp_setup import init_warp

    init_warp()
    config_json, device, n_particles, steps, barrier = args
    row = speed_point(SimConfig.from_json(config_json), device, n_particles, 1, steps, before_timing=barrier.wait)
    row["end_time"] = time.time()
    row["start_time"] = row["end_time"] - row["wall_s"]
    return row


def worker_scaling(n_particles: int, steps: int, workers: list[int], solver: str = "lagged") -> list[dict]:
    """CPU throughput with k worker processes running one trial each at once
    (Warp runs a CPU launch on one thread, so cores are used by processes).
    Aggregate = all particle-steps / (last end - first start of the timed regions)."""
    import concurrent.futures as futures
    import multiprocessing

    base = preset("paper")
    cfg = replace(base, numerics=replace(base.numerics, solver=solver))
    rows = []
    ctx = multiprocessing.get_context("spawn")
    manager = ctx.Manager()
    for k in workers:
        barrier = manager.Barrier(k)  # all workers start timing together
        with futures.ProcessPoolExecutor(max_workers=k, mp_context=ctx) as pool:
            parts = list(pool.map(_timed_point, [(cfg.to_json(), "cpu", n_particles, steps, barrier)] * k))
        span = max(p["end_time"] for p in parts) - min(p["start_time"] for p in parts)
        total = sum(p["trials_per_launch"] * p["n_particles"] * p["steps"] for p in parts)
        rows.append({
            "device": "cpu", "workers": k, "n_particles": n_particles, "solver": solver, "steps": steps,
            "aggregate_particle_steps_per_s": total / span,
            "per_worker_particle_steps_per_s": [p["particle_steps_per_s"] for p in parts],
        })  # fmt: skip
    base_rate = rows[0]["aggregate_particle_steps_per_s"]
    for r in rows:
        r["speedup_vs_first"] = r["aggregate_particle_steps_per_s"] / base_rate
    return rows


def speed_suite(
    device: str,
    particles: list[int],
    trials: list[int],
    solvers: list[str],
    steps: int,
    precision: str = "float64",
    integrator: str = "rk4",
    progress=None,
) -> list[dict]:
    """Every (solver, N, trials) combination; N and trials vary one at a time
    around the first value of the other list."""
    base = preset("paper")
    rows = []
    combos = []
    for solver in solvers:
        combos += [(solver, particles[0], t) for t in trials]
        combos += [(solver, n, trials[0]) for n in particles[1:]]
    for solver, n, t in combos:
        cfg = replace(base, numerics=replace(base.numerics, solver=solver, precision=precision, integrator=integrator))
        # fewer steps for the largest systems keep the suite's time bounded
        k = max(5, int(steps * min(1.0, 8e5 / (n * t)))) if device == "cpu" else steps
        row = speed_point(cfg, device, n, t, k)
        rows.append(row)
        if progress is not None:
            progress(row)
    return rows


def write_report(rows: list[dict], out_dir: Path, commit: str) -> tuple[Path, Path]:
    """JSON of every measurement and a PNG chart (throughput vs trials and vs N)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir.mkdir(parents=True, exist_ok=True)
    stamp = _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")
    json_path = out_dir / "bench_speed.json"
    json_path.write_text(json.dumps({"date": stamp, "commit": commit, "rows": rows}, indent=2))
    device = rows[0]["device_name"] if rows else "?"
    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    for solver in sorted({r["solver"] for r in rows}):
        sel = [r for r in rows if r["solver"] == solver]
        n0 = min(r["n_particles"] for r in sel)
        t0 = min(r["trials_per_launch"] for r in sel)
        by_t = sorted((r["trials_per_launch"], r["particle_steps_per_s"]) for r in sel if r["n_particles"] == n0)
        by_n = sorted((r["n_particles"], r["particle_steps_per_s"]) for r in sel if r["trials_per_launch"] == t0)
        if by_t:
            axes[0].plot(*zip(*by_t), "o-", label=f"{solver}, N = {n0}")
        if by_n:
            axes[1].plot(*zip(*by_n), "s-", label=f"{solver}, {t0} trial(s)")
    axes[0].set_xlabel("trials per launch")
    axes[1].set_xlabel("particles per trial N")
    for ax in axes:
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_ylabel("particle-steps per second")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend()
    prec = rows[0]["precision"] if rows else ""
    fig.suptitle(f"hopper bench speed: {device}, {prec}, RK4, dense pile ({stamp[:10]}, {commit[:8]})")
    fig.tight_layout()
    png_path = out_dir / "bench_speed.png"
    fig.savefig(png_path, dpi=120)
    plt.close(fig)
    return json_path, png_path
