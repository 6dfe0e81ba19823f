"""Speed benchmarks (`hopper bench speed`, `scaling`) and the device suite
(`hopper bench suite`).

A measurement starts from a dense pile (every particle touching ~4-6 others, as
in a settled hopper), runs a warm-up that compiles the kernels and captures the
step, then times whole steps through the engine's real loop (neighbour-list
rebuilds and per-chunk bookkeeping included).  It does not time the final
collection of every trial's result: a campaign does that once per trial, at its
end, a million steps later, so in a 1,000-step benchmark it would be an artefact
of the benchmark.  The figure of merit is particle-steps per second: (trials x
particles x steps) / wall seconds.  Measured numbers: BENCHMARKS.md.
"""

from __future__ import annotations

import datetime as _dt
import json
import math
import time
from dataclasses import dataclass, replace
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

    nl, st = sim.neighbors, sim.state
    parts = {
        "lift_points": lambda: nl.lift_points(st),
        "grid_build": lambda: nl.grid.build(nl.points, nl.cell),
        "build_lists": lambda: nl.build_lists(st),
        "read_back": lambda: int(nl.overflow.numpy()[0]),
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


def with_chunk_reach(cfg: SimConfig, reach: float) -> SimConfig:
    """cfg at Tuning.chunk_reach = reach (results never depend on it, only speed)."""
    return replace(cfg, tuning=replace(cfg.tuning, chunk_reach=reach))


def real_trials(
    n_particles: int, w_over_d: list[float], g: float = 1e-2, device: str = "cpu", max_steps: int | None = None,
    chunk_reach: float | None = None, seed: int = 1000,
) -> dict:  # fmt: skip
    """Run real trials of the paper's scene (lagged RK4, from their own initial
    state, settling included; trial k at w_over_d[k], seed seed + k) in one batch
    and count what the dense-pile benchmark cannot: neighbour-list rebuilds,
    roll-backs and launched steps, which depend only on the trajectories (not on
    the device), and the batch's particle-steps per second over max(steps).
    max_steps: stop the batch there (trials still running report "running"): on a
    GPU, the rate of a campaign's opening stretch.  chunk_reach: Tuning.chunk_reach
    for this run (None: the default)."""
    base = preset("paper")
    cfg = replace(base, scene=replace(base.scene, n_particles=n_particles), numerics=replace(base.numerics, solver="lagged"))
    reach = cfg.tuning.chunk_reach if chunk_reach is None else chunk_reach
    cfg = with_chunk_reach(cfg, reach)

    def measure() -> dict:
        sim = Simulation(cfg, [TrialSpec(w, g, seed + k) for k, w in enumerate(w_over_d)], device)
        count = {"rebuilds": 0, "rollbacks": 0, "launched_steps": 0}
        rebuild, restore, launch = sim.rebuild_lists, sim.state.restore, sim.launch_steps

        def counted_rebuild():
            count["rebuilds"] += 1
            return rebuild()

        def counted_restore(snap):
            count["rollbacks"] += 1
            return restore(snap)

        def counted_launch(n):
            count["launched_steps"] += n
            return launch(n)

        sim.rebuild_lists, sim.state.restore, sim.launch_steps = counted_rebuild, counted_restore, counted_launch
        t0 = time.perf_counter()
        results = sim.run(max_steps=max_steps)
        wall = time.perf_counter() - t0
        steps = [int(r.steps) for r in results]
        return count | {"reach": reach, "n_particles": n_particles, "g": g, "device": sim.device.alias,
                        "device_name": sim.device.name, "trials": len(w_over_d), "wall_s": wall,
                        "particle_steps_per_s": len(w_over_d) * n_particles * max(steps) / wall,
                        "outcomes": [r.outcome for r in results], "steps": steps}  # fmt: skip

    return measure()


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


# -- the device suite (`hopper bench suite`) ------------------------------------------------


@dataclass(frozen=True)
class SuiteSizes:
    """Sizes of the device suite's sections.  The defaults are the suite run on a
    GPU (1024 trials x 800 particles: the paper's scene, batched as a campaign
    batches it); :meth:`tiny` is a smoke run of every section on the CPU in
    seconds."""

    compare_particles: int = 300
    """Particles of each random pile whose forces and velocities CPU and device compare."""
    compare_piles: int = 3
    trajectory_particles: int = 200
    trajectory_steps: int = 2000
    determinism_particles: int = 60
    """Particles of the trials run to their end (alone, again, in a batch, on the CPU)."""
    determinism_max_steps: int | None = None
    """Stop those trials after this many steps (None: at their end)."""
    speed_particles: tuple[int, ...] = (800, 8000, 80000)
    lagged_trials: tuple[int, ...] = (1, 16, 128, 1024, 4096)
    exact_trials: tuple[int, ...] = (1, 128, 1024)
    speed_steps: int = 200
    exact_steps: int = 100
    """Timed steps of the exact solver in bench_core (each costs ~16 CG iterations a stage)."""
    short_steps: int = 50
    """Timed steps of the implicit and float32 points."""
    implicit_trials: tuple[int, ...] = (128, 1024)
    profile_particles: int = 800
    profile_trials: int = 1024
    chunk_profile_steps: int = 400
    loop_profile_steps: int = 1000
    copy_elements: int = 1 << 27
    """float64 elements of the bandwidth probe's device copy (1 GiB)."""

    @classmethod
    def quick(cls) -> "SuiteSizes":
        """The GPU suite without N = 80,000 in bench_speed (leaves device time for campaigns)."""
        return cls(speed_particles=(800, 8000))

    @classmethod
    def tiny(cls) -> "SuiteSizes":
        """Every section on a few dozen particles: a check that the suite runs, not a measurement."""
        return cls(compare_particles=40, compare_piles=2, trajectory_particles=30, trajectory_steps=40,
                   determinism_particles=12, determinism_max_steps=1500, speed_particles=(40, 80),
                   lagged_trials=(1, 2), exact_trials=(1, 2), speed_steps=10, exact_steps=5, short_steps=5,
                   implicit_trials=(1, 2), profile_particles=40, profile_trials=2, chunk_profile_steps=20,
                   loop_profile_steps=20, copy_elements=1 << 10)  # fmt: skip


SUITE_SIZES = {"full": SuiteSizes(), "quick": SuiteSizes.quick(), "tiny": SuiteSizes.tiny()}

SUITE_SECTIONS = (
    "cpu_vs_cuda_forces_and_velocity",
    "cpu_vs_cuda_short_trajectory",
    "cuda_determinism_and_batch_invariance",
    "bench_speed",
    "bench_core",
    "bandwidth_probe",
    "chunk_profile",
    "loop_profile",
    "bench_implicit_and_float32",
)
"""The suite's sections, in the order they run.  On the CPU the two that compare
the CPU with CUDA and the bandwidth probe (CUDA kernel timers) are skipped; the
determinism section then checks the CPU against itself."""

NEEDS_CUDA = frozenset({"cpu_vs_cuda_forces_and_velocity", "cpu_vs_cuda_short_trajectory", "bandwidth_probe"})


def _suite_config(n_particles: int, solver: str, half_width: float = 12.0) -> SimConfig:
    c = preset("paper")
    return replace(c, scene=replace(c.scene, n_particles=n_particles, half_width=half_width),
                   numerics=replace(c.numerics, solver=solver))  # fmt: skip


def _random_pile(rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray]:
    """(positions (n, 2), radii (n,)) [<R>]: overlapping disks scattered over the
    lower hopper, so that contacts, walls and corners all act."""
    r = np.clip(1.0 + 0.1 * rng.standard_normal(n), 0.7, 1.3)
    x = np.column_stack([rng.uniform(-8, 8, n), rng.uniform(-1.5, 14, n)])
    return x, r


class DeviceSuite:
    """The device suite: CPU against CUDA (forces, velocities, a short trajectory),
    determinism and batch invariance on the device, and its speed (bench_speed,
    bench_core, the bandwidth probe, where a step's time goes).

    Each section's result is written to `out` (JSON) as soon as it ends, so a run
    cut short still leaves what it measured; a section that raises is recorded
    with its traceback (``"ok": false``) and the others still run."""

    def __init__(self, device: str, out: Path, sizes: SuiteSizes, only=None, commit: str = "unknown", progress=None):
        import warp as wp

        from hopper.engine import resolve_device

        self.dev = resolve_device(device)
        self.device = self.dev.alias
        self.on_cuda = self.dev.is_cuda
        self.out, self.sizes, self.progress = Path(out), sizes, progress or (lambda line: None)
        self.only = None if only is None else set(only)
        self.report: dict = {"sections": {}, "device": self.dev.name, "warp": wp.__version__, "commit": commit}

    def save(self) -> None:
        """Write the report so far (whole or not at all: written beside, then renamed)."""
        self.out.parent.mkdir(parents=True, exist_ok=True)
        tmp = self.out.with_name(self.out.name + ".tmp")
        tmp.write_text(json.dumps(self.report, indent=2, default=str))
        tmp.replace(self.out)

    def run(self) -> dict:
        import traceback

        self.save()
        for name in SUITE_SECTIONS:
            if self.only is not None and name not in self.only:
                continue
            if name in NEEDS_CUDA and not self.on_cuda:
                self.report["sections"][name] = {"skipped": f"needs a CUDA device, ran on {self.device}"}
                self.progress(f"{name}: skipped (needs a CUDA device)")
                self.save()
                continue
            t0 = time.perf_counter()
            try:
                self.report["sections"][name] = {"result": getattr(self, name)(), "ok": True}
            except Exception:
                self.report["sections"][name] = {"ok": False, "error": traceback.format_exc()}
            self.report["sections"][name]["seconds"] = time.perf_counter() - t0
            self.progress(f"{name} {json.dumps(self.report['sections'][name], default=str)[:2000]}")
            self.save()
        return self.report

    def _row(self, row: dict) -> None:
        self.progress(json.dumps(row))

    # -- correctness -----------------------------------------------------------------
    def cpu_vs_cuda_forces_and_velocity(self) -> dict:
        """Forces, diagonals and one velocity solve of random piles, CPU against the device."""
        z = self.sizes
        rng = np.random.default_rng(1)
        piles = [_random_pile(rng, z.compare_particles) for _ in range(z.compare_piles)]
        init = (np.stack([p[0] for p in piles]), np.stack([p[1] for p in piles]))
        res = {}
        for solver in ("exact", "lagged"):
            cfg = _suite_config(z.compare_particles, solver)
            specs = [TrialSpec(1.3, 0.02, k) for k in range(z.compare_piles)]
            got = {}
            for dev in ("cpu", self.device):
                s = Simulation(cfg, specs, dev, initial=init)
                F, diag = s.force_and_diagonal()
                got[dev] = (F, diag, s.stage_velocity())
            cpu, other = got["cpu"], got[self.device]
            res[solver] = {
                "max_abs_force_diff": float(np.abs(cpu[0] - other[0]).max()),
                "max_abs_diag_diff": float(np.abs(cpu[1] - other[1]).max()),
                "max_abs_velocity_diff": float(np.abs(cpu[2] - other[2]).max()),
                "max_abs_velocity": float(np.abs(cpu[2]).max()),
            }
        return res

    def cpu_vs_cuda_short_trajectory(self) -> dict:
        """Positions after a short trajectory of one trial, CPU against the device."""
        z = self.sizes
        res = {}
        for solver in ("exact", "lagged"):
            cfg = _suite_config(z.trajectory_particles, solver)
            pos = {}
            for dev in ("cpu", self.device):
                s = Simulation(cfg, [TrialSpec(1.4, 0.05, 3)], dev)
                s.run(max_steps=z.trajectory_steps)
                pos[dev] = s.state.x.numpy()
            diff = float(np.abs(pos["cpu"] - pos[self.device]).max())
            res[solver] = {"steps": z.trajectory_steps, "max_abs_position_diff": diff}
        return res

    def cuda_determinism_and_batch_invariance(self) -> dict:
        """One trial run to its end twice alone and once in a batch of three with
        other conditions, on the device, and once on the CPU: the device repeats
        itself bit for bit, a trial does not depend on its batch, and the CPU
        reaches the same outcome."""
        z = self.sizes
        res = {}
        for solver in ("exact", "lagged"):
            cfg = _suite_config(z.determinism_particles, solver, half_width=8.0)

            def run(specs, device, k=0):
                return Simulation(cfg, specs, device).run(max_steps=z.determinism_max_steps)[k]

            alone = run([TrialSpec(1.5, 0.05, 5)], self.device)
            again = run([TrialSpec(1.5, 0.05, 5)], self.device)
            batch = run([TrialSpec(2.5, 0.05, 9), TrialSpec(1.5, 0.05, 5), TrialSpec(0.7, 0.08, 3)], self.device, 1)
            cpu = run([TrialSpec(1.5, 0.05, 5)], "cpu")

            def same(a, b) -> bool:
                return bool(np.array_equal(a.final_positions, b.final_positions)
                            and np.array_equal(a.exit_times, b.exit_times, equal_nan=True))  # fmt: skip

            res[solver] = {
                "outcome": [alone.outcome, again.outcome, batch.outcome, cpu.outcome],
                "steps": [alone.steps, again.steps, batch.steps, cpu.steps],
                "run_to_run_identical": same(alone, again),
                "batch_identical": same(alone, batch),
                "cpu_same_outcome": alone.outcome == cpu.outcome,
                "n_remaining_cuda_cpu": [alone.n_remaining, cpu.n_remaining],
            }
        return res

    # -- speed -----------------------------------------------------------------------
    def bench_speed(self) -> list[dict]:
        """`hopper bench speed` over trials per launch and N, both solvers; also
        writes bench_speed.json and its chart beside the report."""
        z = self.sizes
        rows: list[dict] = []
        for solver, trials in (("lagged", list(z.lagged_trials)), ("exact", list(z.exact_trials))):
            rows += speed_suite(self.device, list(z.speed_particles), trials, [solver], z.speed_steps, progress=self._row)
            self.report["sections"]["bench_speed_rows"] = rows
            self.save()
        try:
            write_report(rows, self.out.parent, self.report["commit"])
        except ImportError as exc:  # an install without matplotlib: the chart is drawn elsewhere from the rows
            self.progress(f"no chart: {exc}")
        return rows

    def bench_core(self) -> list[dict]:
        """The short re-measure: N = 800 only (profile_particles), lagged RK4 over the
        trials axis, the exact solver and the implicit method (dt 10) at 1024 trials."""
        z = self.sizes
        n = z.profile_particles
        rows = speed_suite(self.device, [n], list(z.lagged_trials), ["lagged"], z.speed_steps, progress=self._row)
        rows += speed_suite(self.device, [n], [z.profile_trials], ["exact"], z.exact_steps, progress=self._row)
        base = preset("paper")
        implicit = replace(base, numerics=replace(base.numerics, integrator="implicit", dt=10.0, solver="exact"))
        for t in z.implicit_trials:
            rows.append(speed_point(implicit, self.device, n, t, z.short_steps))
            self._row(rows[-1])
        self.report["sections"]["bench_core_rows"] = rows
        self.save()
        return rows

    def bandwidth_probe(self) -> dict:
        """The device's streaming bandwidth (a device copy), and the time of each
        kernel of one lagged RK4 step (CUDA events per launch, 10 steps outside the graph)."""
        import warp as wp

        z = self.sizes
        n = z.copy_elements
        a = wp.zeros(n, dtype=wp.float64, device=self.device)
        b = wp.zeros(n, dtype=wp.float64, device=self.device)
        wp.copy(b, a)
        wp.synchronize()
        t0 = time.perf_counter()
        for _ in range(20):
            wp.copy(b, a)
        wp.synchronize()
        copy_gbs = 20 * 2 * n * 8 / (time.perf_counter() - t0) / 1e9
        base = preset("paper")
        sim = dense_batch(replace(base, numerics=replace(base.numerics, solver="lagged")), self.device,
                          z.profile_particles, z.profile_trials)  # fmt: skip
        sim.run(max_steps=20)
        with wp.ScopedDevice(self.device):
            with wp.ScopedTimer("step", print=False, cuda_filter=wp.TIMING_KERNEL, synchronize=True) as timer:
                for _ in range(10):
                    sim.step()
        per_kernel: dict = {}
        for r in timer.timing_results:
            per_kernel.setdefault(r.name, []).append(r.elapsed)
        return {"copy_GB_per_s": copy_gbs, "particles": z.profile_trials * z.profile_particles,
                "kernel_ms_per_step": {k: sum(v) / 10 for k, v in per_kernel.items()},
                "launches_per_step": len(timer.timing_results) / 10}  # fmt: skip

    def chunk_profile(self) -> dict:
        """Where a lagged RK4 step's time goes besides the kernels: the list rebuild
        of each chunk, the graph replay alone, and run() with its chunks (rebuild,
        snapshot, host checks), for two Verlet skins and two chunk reaches
        (Tuning.chunk_reach).  Results depend on neither: sums run over
        sorted lists, extra entries add exact zeros, and a stale chunk is redone."""
        import warp as wp

        z = self.sizes
        P = z.profile_trials * z.profile_particles
        base = preset("paper")
        out = {}
        for skin, reach in ((0.5, 0.2), (0.5, 0.4), (1.0, 0.2), (1.0, 0.4)):

            def measure(skin=skin, reach=reach):
                cfg = with_chunk_reach(replace(base, numerics=replace(base.numerics, solver="lagged", skin=skin)), reach)
                sim = dense_batch(cfg, self.device, z.profile_particles, z.profile_trials)
                sim.run(max_steps=40)
                with wp.ScopedDevice(self.device):
                    wp.synchronize()
                    t0 = time.perf_counter()
                    for _ in range(10):
                        sim.rebuild_lists()
                    wp.synchronize()
                    rebuild = (time.perf_counter() - t0) / 10
                    t0 = time.perf_counter()
                    for _ in range(100):
                        sim.launch_step()
                    wp.synchronize()
                    graph_step = (time.perf_counter() - t0) / 100
                calls = {"rebuild": 0, "restore": 0}
                rebuild_lists, restore = sim.rebuild_lists, sim.state.restore

                def counted(fn, key):
                    def wrapped(*a):
                        calls[key] += 1
                        return fn(*a)

                    return wrapped

                sim.rebuild_lists = counted(rebuild_lists, "rebuild")
                sim.state.restore = counted(restore, "restore")
                t0 = time.perf_counter()
                sim.run(max_steps=z.chunk_profile_steps)
                run_step = (time.perf_counter() - t0) / z.chunk_profile_steps
                return {
                    "rebuild_ms": 1e3 * rebuild, "graph_step_ms": 1e3 * graph_step, "run_step_ms": 1e3 * run_step,
                    f"chunks_in_{z.chunk_profile_steps}_steps": calls["rebuild"], "rolled_back": calls["restore"],
                    "mean_list_length": float(sim.neighbors.nbr_count.numpy().mean()),
                    "graph_particle_steps_per_s": P / graph_step, "run_particle_steps_per_s": P / run_step,
                }  # fmt: skip

            out[f"skin {skin} reach {reach}"] = measure()
        return out

    def loop_profile(self) -> dict:
        """run()'s wall time by part (:func:`loop_profile`; lagged RK4, as `hopper
        bench speed`), at the chunk reaches 0.2, 0.3 (the default) and 0.4."""
        z = self.sizes
        base = preset("paper")
        cfg = replace(base, numerics=replace(base.numerics, solver="lagged"))
        out = {}
        for reach in (0.2, 0.3, 0.4):
            out[f"reach {reach}"] = loop_profile(with_chunk_reach(cfg, reach), self.device, z.profile_particles,
                                                 z.profile_trials, z.loop_profile_steps)  # fmt: skip
        return out

    def bench_implicit_and_float32(self) -> list[dict]:
        """The implicit method at dt = 1 (exact CG) and lagged RK4 in float32."""
        z = self.sizes
        rows = []
        base = preset("paper")
        for integ, dt, prec in (("implicit", 1.0, "float64"), ("rk4", 0.1, "float32")):
            solver = "lagged" if integ == "rk4" else "exact"
            cfg = replace(base, numerics=replace(base.numerics, integrator=integ, dt=dt, precision=prec, solver=solver))
            for t in z.implicit_trials:
                rows.append(speed_point(cfg, self.device, z.profile_particles, t, z.short_steps))
                self._row(rows[-1])
        return rows


def device_suite(device: str, out: Path, sizes: SuiteSizes | None = None, only=None, commit: str = "unknown",
                 progress=None) -> dict:  # fmt: skip
    """Run the device suite on `device` and write its report to `out` (JSON:
    {"sections": {name: {"result", "ok", "seconds"} | {"ok": false, "error"} |
    {"skipped"}}, "device", "warp", "commit"}); return the report.  only: the
    sections to run (default: all of SUITE_SECTIONS)."""
    if only is not None:
        unknown = sorted(set(only) - set(SUITE_SECTIONS))
        if unknown:
            from hopper.config import ConfigError

            raise ConfigError(f"unknown suite section(s) {', '.join(unknown)}; choose from: {', '.join(SUITE_SECTIONS)}")
    return DeviceSuite(device, out, sizes or SuiteSizes(), only, commit, progress).run()
