"""GPU session suite: CPU-vs-CUDA agreement, determinism and batch invariance on
CUDA, and the speed benchmark.  Run on the GPU machine:

    python scripts/gpu_suite.py OUT_DIR [--quick]

Writes OUT_DIR/gpu_suite.json (and the bench report) incrementally, so a run cut
short still leaves what it measured.
"""

import json
import sys
import time
import traceback
from dataclasses import replace
from pathlib import Path

import numpy as np

out = Path(sys.argv[1])
quick = "--quick" in sys.argv
# --only a,b: run only these sections (e.g. --only bench_speed,bandwidth_probe)
only = next((a.split("=", 1)[1].split(",") for a in sys.argv if a.startswith("--only=")), None)
out.mkdir(parents=True, exist_ok=True)
report: dict = {"sections": {}}


def save():
    (out / "gpu_suite.json").write_text(json.dumps(report, indent=2, default=str))


def section(name):
    def wrap(fn):
        if only is not None and name not in only:
            return fn
        t0 = time.perf_counter()
        try:
            report["sections"][name] = {"result": fn(), "ok": True}
        except Exception:
            report["sections"][name] = {"ok": False, "error": traceback.format_exc()}
        report["sections"][name]["seconds"] = time.perf_counter() - t0
        print(name, json.dumps(report["sections"][name], default=str)[:2000], flush=True)
        save()
        return fn

    return wrap


import warp as wp  # noqa: E402

from hopper.bench import dense_batch, speed_point, speed_suite, write_report  # noqa: E402
from hopper.config import preset  # noqa: E402
from hopper.engine import Simulation, TrialSpec  # noqa: E402

wp.init()
report["device"] = wp.get_device("cuda").name
report["warp"] = wp.__version__
report["commit"] = (Path(__file__).resolve().parent.parent / ".commit").read_text().strip() if (Path(__file__).resolve().parent.parent / ".commit").exists() else "unknown"


def cfg_for(n, solver, half_width=12.0, **protocol):
    c = preset("paper")
    return replace(c, scene=replace(c.scene, n_particles=n, half_width=half_width),
                   numerics=replace(c.numerics, solver=solver), protocol=replace(c.protocol, **protocol))


def pile(rng, n):
    r = np.clip(1.0 + 0.1 * rng.standard_normal(n), 0.7, 1.3)
    x = np.column_stack([rng.uniform(-8, 8, n), rng.uniform(-1.5, 14, n)])
    return x, r


@section("cpu_vs_cuda_forces_and_velocity")
def _():
    rng = np.random.default_rng(1)
    piles = [pile(rng, 300) for _ in range(3)]
    init = (np.stack([p[0] for p in piles]), np.stack([p[1] for p in piles]))
    res = {}
    for solver in ("exact", "lagged"):
        cfg = cfg_for(300, solver)
        specs = [TrialSpec(1.3, 0.02, k) for k in range(3)]
        out_ = {}
        for dev in ("cpu", "cuda"):
            s = Simulation(cfg, specs, dev, initial=init)
            F, diag = s.force_and_diagonal()
            v = s.stage_velocity()
            out_[dev] = (F, diag, v)
        res[solver] = {
            "max_abs_force_diff": float(np.abs(out_["cpu"][0] - out_["cuda"][0]).max()),
            "max_abs_diag_diff": float(np.abs(out_["cpu"][1] - out_["cuda"][1]).max()),
            "max_abs_velocity_diff": float(np.abs(out_["cpu"][2] - out_["cuda"][2]).max()),
            "max_abs_velocity": float(np.abs(out_["cpu"][2]).max()),
        }
    return res


@section("cpu_vs_cuda_short_trajectory")
def _():
    res = {}
    for solver in ("exact", "lagged"):
        cfg = cfg_for(200, solver)
        specs = [TrialSpec(1.4, 0.05, 3)]
        pos = {}
        for dev in ("cpu", "cuda"):
            s = Simulation(cfg, specs, dev)
            s.run(max_steps=2000)
            pos[dev] = s.state.x.numpy()
        res[solver] = {"steps": 2000, "max_abs_position_diff": float(np.abs(pos["cpu"] - pos["cuda"]).max())}
    return res


@section("cuda_determinism_and_batch_invariance")
def _():
    res = {}
    for solver in ("exact", "lagged"):
        cfg = cfg_for(60, solver, half_width=8.0)
        alone = Simulation(cfg, [TrialSpec(1.5, 0.05, 5)], "cuda").run()[0]
        again = Simulation(cfg, [TrialSpec(1.5, 0.05, 5)], "cuda").run()[0]
        batch = Simulation(cfg, [TrialSpec(2.5, 0.05, 9), TrialSpec(1.5, 0.05, 5), TrialSpec(0.7, 0.08, 3)], "cuda").run()[1]
        cpu = Simulation(cfg, [TrialSpec(1.5, 0.05, 5)], "cpu").run()[0]
        res[solver] = {
            "outcome": [alone.outcome, again.outcome, batch.outcome, cpu.outcome],
            "steps": [alone.steps, again.steps, batch.steps, cpu.steps],
            "run_to_run_identical": bool(np.array_equal(alone.final_positions, again.final_positions)
                                         and np.array_equal(alone.exit_times, again.exit_times, equal_nan=True)),
            "batch_identical": bool(np.array_equal(alone.final_positions, batch.final_positions)
                                    and np.array_equal(alone.exit_times, batch.exit_times, equal_nan=True)),
            "cpu_same_outcome": alone.outcome == cpu.outcome,
            "n_remaining_cuda_cpu": [alone.n_remaining, cpu.n_remaining],
        }
    return res


@section("bench_speed")
def _():
    rows = []
    for solver, trials in (("lagged", [1, 16, 128, 1024, 4096]), ("exact", [1, 128, 1024])):
        particles = [800, 8000] if quick else [800, 8000, 80000]
        rows += speed_suite("cuda", particles, trials, [solver], 200,
                            progress=lambda r: print(json.dumps(r), flush=True))
        report["sections"]["bench_speed_rows"] = rows
        save()
    try:
        write_report(rows, out, report.get("commit", "unknown"))
    except ImportError as exc:  # no matplotlib on the GPU machine: chart drawn at home
        print("no chart:", exc)
    return rows


@section("bench_core")
def _():
    """The short re-measure of a later session: N = 800 only, lagged RK4 over the
    trials axis, the exact solver and the implicit method (dt 10) at 1024 trials."""
    rows = speed_suite("cuda", [800], [1, 16, 128, 1024, 4096], ["lagged"], 200,
                       progress=lambda r: print(json.dumps(r), flush=True))
    rows += speed_suite("cuda", [800], [1024], ["exact"], 100, progress=lambda r: print(json.dumps(r), flush=True))
    base = preset("paper")
    implicit = replace(base, numerics=replace(base.numerics, integrator="implicit", dt=10.0, solver="exact"))
    for t in (128, 1024):
        rows.append(speed_point(implicit, "cuda", 800, t, 50))
        print(json.dumps(rows[-1]), flush=True)
    report["sections"]["bench_core_rows"] = rows
    save()
    return rows


@section("bandwidth_probe")
def _():
    """The device's streaming bandwidth (a copy of 1 GiB), and the time of each
    kernel of one lagged RK4 step at 1024 x 800 (CUDA events per launch)."""
    n = 1 << 27
    a = wp.zeros(n, dtype=wp.float64, device="cuda")
    b = wp.zeros(n, dtype=wp.float64, device="cuda")
    wp.copy(b, a)
    wp.synchronize()
    t0 = time.perf_counter()
    for _ in range(20):
        wp.copy(b, a)
    wp.synchronize()
    copy_gbs = 20 * 2 * n * 8 / (time.perf_counter() - t0) / 1e9
    base = preset("paper")
    sim = dense_batch(replace(base, numerics=replace(base.numerics, solver="lagged")), "cuda", 800, 1024)
    sim.run(max_steps=20)
    with wp.ScopedDevice("cuda"):
        with wp.ScopedTimer("step", print=False, cuda_filter=wp.TIMING_KERNEL, synchronize=True) as timer:
            for _ in range(10):
                sim.step()
    per_kernel = {}
    for r in timer.timing_results:
        per_kernel.setdefault(r.name, []).append(r.elapsed)
    return {"copy_GB_per_s": copy_gbs, "particles": 1024 * 800,
            "kernel_ms_per_step": {k: sum(v) / 10 for k, v in per_kernel.items()},
            "launches_per_step": len(timer.timing_results) / 10}


@section("chunk_profile")
def _():
    """Where a lagged RK4 step's time goes at 1024 x 800 besides the kernels: the
    list rebuild of each chunk, the graph replay alone, and run() with its chunks
    (rebuild, snapshot, host checks), for two Verlet skins and two chunk reaches
    (hopper.engine.CHUNK_REACH).  Results depend on neither: sums run over sorted
    lists, extra entries add exact zeros, and a stale chunk is redone."""
    import hopper.engine as engine

    base = preset("paper")
    out = {}
    default_reach = engine.CHUNK_REACH
    for skin, reach in ((0.5, 0.2), (0.5, 0.4), (1.0, 0.2), (1.0, 0.4)):
        engine.CHUNK_REACH = reach
        cfg = replace(base, numerics=replace(base.numerics, solver="lagged", skin=skin))
        sim = dense_batch(cfg, "cuda", 800, 1024)
        sim.run(max_steps=40)
        with wp.ScopedDevice("cuda"):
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
        sim.run(max_steps=400)
        run_step = (time.perf_counter() - t0) / 400
        out[f"skin {skin} reach {reach}"] = {
            "rebuild_ms": 1e3 * rebuild, "graph_step_ms": 1e3 * graph_step, "run_step_ms": 1e3 * run_step,
            "chunks_in_400_steps": calls["rebuild"], "rolled_back": calls["restore"],
            "mean_list_length": float(sim.nbr_count.numpy().mean()),
            "graph_particle_steps_per_s": 1024 * 800 / graph_step, "run_particle_steps_per_s": 1024 * 800 / run_step,
        }
    engine.CHUNK_REACH = default_reach
    return out


@section("loop_profile")
def _():
    """run()'s wall time by part at 1024 x 800 (lagged RK4, 1,000 steps, as `hopper
    bench speed`), at the chunk reaches 0.2, 0.3 (the default since session 35) and 0.4."""
    import hopper.engine as engine
    from hopper.bench import loop_profile

    base = preset("paper")
    cfg = replace(base, numerics=replace(base.numerics, solver="lagged"))
    out = {}
    default_reach = engine.CHUNK_REACH
    for reach in (0.2, 0.3, 0.4):
        engine.CHUNK_REACH = reach
        out[f"reach {reach}"] = loop_profile(cfg, "cuda", 800, 1024, 1000)
    engine.CHUNK_REACH = default_reach
    return out


@section("bench_implicit_and_float32")
def _():
    rows = []
    base = preset("paper")
    for integ, dt, prec in (("implicit", 1.0, "float64"), ("rk4", 0.1, "float32")):
        cfg = replace(base, numerics=replace(base.numerics, integrator=integ, dt=dt, precision=prec, solver="lagged" if integ == "rk4" else "exact"))
        for t in (128, 1024):
            rows.append(speed_point(cfg, "cuda", 800, t, 50))
            print(json.dumps(rows[-1]), flush=True)
    return rows


save()
