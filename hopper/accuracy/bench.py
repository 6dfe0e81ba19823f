"""`hopper bench accuracy`: every method's error against its cost, on the opened
pile (a short trajectory) and in a campaign run to the end (its statistics)."""

from __future__ import annotations

import math
import os
import time
from dataclasses import asdict, dataclass, replace
from typing import Callable, Sequence

import numpy as np

from hopper.config import INTEGRATORS, ConfigError, SimConfig, validate
from hopper.engine import Simulation, TrialSpec
from hopper.analysis.stats import mean_and_se, proportion_se, wilson_interval, z_score
from hopper.accuracy.studies import (
    CAMPAIGN_REFERENCE,
    LIFT,
    REFERENCE,
    Method,
    _simulation,
    default_methods,
    float32_clog_speed,
    scene_config,
)


@dataclass(frozen=True)
class BenchSetting:
    """The scene and sizes of `hopper bench accuracy` (defaults: minutes on 2 CPU cores)."""

    n_particles: int = 60
    g: float = 0.05
    w_over_d: float = 0.9
    half_width: float = 8.0
    seeds: int = 16
    trajectory_seeds: int = 4
    trajectory_time: float = 100.0
    device: str = "cpu"
    campaign: bool = True
    max_time: float = 30000.0
    """Budget of simulated time after opening [b<R>/F0]; past it a trial is a timeout
    (a clog takes up to ~1e4 to reach max |v| / g < 1e-10 at g = 0.05)."""


def settle_method(g: float) -> Method:
    """How the bench settles its piles: RK4 dt = 0.1 for g >= 1e-2; below, where
    settling takes ~1e3 / g, the implicit integrator at a step of 0.02 / g (a
    falling disk moves 0.02 <R> a step)."""
    if g >= 1e-2 or "implicit" not in INTEGRATORS:
        return Method("rk4", 0.1, "exact", 1e-10)
    return Method("implicit", 0.02 / g, "exact", 1e-10)


def opened_piles(setting: BenchSetting, seeds: Sequence[int]) -> tuple[np.ndarray, np.ndarray]:
    """(positions (S, N, 2), radii (S, N)): each seed's fill settled on the floor
    (by settle_method(g), until max |v_y| / g < 0.01, the opening criterion), then
    lifted by LIFT."""
    settle = settle_method(setting.g)
    cfg = settle.configure(scene_config(setting.n_particles, setting.half_width, settle_speed=1e-300))
    sim = Simulation(cfg, [TrialSpec(setting.w_over_d, setting.g, int(s)) for s in seeds], setting.device)
    S, N = len(seeds), setting.n_particles
    t, limit = 0.0, 1e4 / setting.g
    while t < limit:
        sim.run(max_steps=200)
        t += 200 * settle.dt
        vy = np.abs(sim.state.v_step.numpy().astype(np.float64)[:, 1]).reshape(S, N)
        if vy.max() / setting.g < 0.01:
            break
    positions = sim.state.x.numpy().astype(np.float64).reshape(S, N, 2) + [0.0, LIFT]
    return positions, sim.initial_radii.copy()


def opened_config(setting: BenchSetting, method: Method) -> SimConfig:
    """The opened pile's configuration: open at the first step (settle_speed huge),
    the bench's time budget."""
    return method.configure(scene_config(setting.n_particles, setting.half_width, settle_speed=1e300, max_time=setting.max_time))


def _costs(sim: Simulation, results) -> dict:
    return {
        "force_evals": int(sum(r.force_evals for r in results)),
        "cg_iters": int(sum(r.cg_iters for r in results)),
        "steps": int(sum(r.steps for r in results)),
        "wall_s": float(sim.wall_time),
        "sweeps": int(sum(r.force_evals + r.cg_iters for r in results)),
    }


def trajectory_point(setting: BenchSetting, method: Method, piles) -> dict:
    """Positions of every seed's opened pile after trajectory_time (steps of dt),
    and what it cost.  Positions (S, N, 2); alive (S, N)."""
    positions, radii = piles
    cfg = opened_config(setting, method)
    if method.precision == "float32":
        # the lowest clog criterion float32 is allowed: never met while the pile flows
        cfg = replace(cfg, protocol=replace(cfg.protocol, clog_speed=float32_clog_speed(method.dt, setting.g)))
    steps = int(round(setting.trajectory_time / method.dt))
    t0 = time.perf_counter()
    sim = _simulation(cfg, positions, radii, setting.w_over_d, setting.g, setting.device)
    results = sim.run(max_steps=steps)
    out = _costs(sim, results)
    out["setup_s"] = time.perf_counter() - t0 - out["wall_s"]
    out["outcomes"] = [r.outcome for r in results]
    out["x"] = sim.state.x.numpy().astype(np.float64).reshape(positions.shape)
    out["alive"] = sim.state.alive.numpy().reshape(positions.shape[:2]).astype(bool)
    out["messages"] = sorted({r.message for r in results if r.message})
    return out


def trajectory_error(point: dict, ref: dict) -> dict:
    """Max and RMS distance between the method's and the reference's particles,
    over particles alive in both, per seed; the worst seed counts."""
    if any(o == "unstable" for o in point["outcomes"]):
        return {"max_error": float("nan"), "rms_error": float("nan"), "status": "unstable"}
    both = point["alive"] & ref["alive"]
    d = np.linalg.norm(point["x"] - ref["x"], axis=-1)
    per_seed_max = [float(d[k][both[k]].max()) if both[k].any() else float("nan") for k in range(len(d))]
    lost = int((point["alive"] != ref["alive"]).sum())
    return {
        "max_error": float(np.nanmax(per_seed_max)),
        "median_seed_error": float(np.nanmedian(per_seed_max)),
        "rms_error": float(np.sqrt(np.mean(d[both] ** 2))),
        "removed_mismatch": lost,
        "status": "ok",
    }


def campaign_point(setting: BenchSetting, method: Method, piles, seeds: Sequence[int]) -> dict:
    """Every seed's opened pile run to its end (clog, drain, timeout): outcomes and
    cost; arches as archived (:func:`hopper.campaign.archivable`)."""
    from hopper.campaign import archivable

    positions, radii = piles
    cfg = opened_config(setting, method)
    try:
        validate(cfg.with_condition(w_over_d=setting.w_over_d, g=setting.g))
    except ConfigError as exc:
        return {"status": "refused", "message": str(exc)}
    sim = _simulation(cfg, positions, radii, setting.w_over_d, setting.g, setting.device, seeds)
    results = sim.run()
    out = _costs(sim, results)
    trials = [{"seed": r.seed, "outcome": r.outcome, "n_out": r.n_out, "arch_size": r.arch_size, "t_end": r.t_end,
               "message": r.message} for r in archivable(results, cfg)]  # fmt: skip
    out["trials"] = trials
    out["status"] = "unstable" if any(t["outcome"] == "unstable" for t in trials) else "ok"
    return out


def campaign_statistics(trials: list[dict]) -> dict:
    """P_clog (Wilson 95%), mean n at clog (standard error), mean arch size (SE)."""
    outcomes = [t["outcome"] for t in trials]
    clogs = [t for t in trials if t["outcome"] == "clogged"]
    decided = len(clogs) + outcomes.count("drained")
    lo, hi = wilson_interval(len(clogs), decided) if decided else (float("nan"), float("nan"))

    n_mean, n_se = mean_and_se([t["n_out"] for t in clogs])
    arches = [t["arch_size"] for t in clogs if t["arch_size"] > 0]
    a_mean, a_se = mean_and_se(arches)
    return {
        "trials": len(trials),
        "clogged": len(clogs),
        "drained": outcomes.count("drained"),
        "timeout": outcomes.count("timeout"),
        "unstable": outcomes.count("unstable"),
        "p_clog": len(clogs) / decided if decided else float("nan"),
        "p_clog_ci95": [lo, hi],
        "mean_n_clog": n_mean,
        "se_n_clog": n_se,
        "mean_arch": a_mean,
        "se_arch": a_se,
    }


def compare_statistics(stats: dict, ref: dict, trials: list[dict], ref_trials: list[dict]) -> dict:
    """Differences from the reference, in units of their combined standard errors,
    and the paired agreement on the same seeds."""

    n1 = stats["clogged"] + stats["drained"]
    n2 = ref["clogged"] + ref["drained"]
    dp = stats["p_clog"] - ref["p_clog"]
    dn = stats["mean_n_clog"] - ref["mean_n_clog"]
    by_seed = {t["seed"]: t for t in ref_trials}
    same = [t["outcome"] == by_seed[t["seed"]]["outcome"] for t in trials if t["seed"] in by_seed]
    dn_paired = [abs(t["n_out"] - by_seed[t["seed"]]["n_out"]) for t in trials if t["seed"] in by_seed]
    both = [
        (t, by_seed[t["seed"]])
        for t in trials
        if t["outcome"] == "clogged" and by_seed.get(t["seed"], {}).get("outcome") == "clogged"
    ]

    pdn, pdn_se = mean_and_se([a["n_out"] - b["n_out"] for a, b in both])
    pda, pda_se = mean_and_se([a["arch_size"] - b["arch_size"] for a, b in both if a["arch_size"] and b["arch_size"]])
    zp = z_score(dp, proportion_se(stats["p_clog"], n1), proportion_se(ref["p_clog"], n2))
    zn = z_score(dn, stats["se_n_clog"], ref["se_n_clog"]) if math.isfinite(dn) else float("nan")
    da = stats["mean_arch"] - ref["mean_arch"]
    za = z_score(da, stats["se_arch"], ref["se_arch"]) if math.isfinite(da) else float("nan")
    return {
        "d_p_clog": dp,
        "z_p_clog": zp,
        "d_mean_n": dn,
        "z_mean_n": zn,
        "d_mean_arch": da,
        "z_mean_arch": za,
        "same_outcome_fraction": float(np.mean(same)) if same else float("nan"),
        "mean_abs_dn_paired": float(np.mean(dn_paired)) if dn_paired else float("nan"),
        "paired_clogs": len(both),
        "paired_dn": pdn,
        "paired_dn_se": pdn_se,
        "paired_darch": pda,
        "paired_darch_se": pda_se,
        "within_error_bars": bool(zp <= 2.0 and all(not math.isfinite(x) or x <= 2.0 for x in (zn, za))),
    }


def _worker(args):
    from hopper.warp_setup import init_warp

    init_warp()
    kind, setting, method, piles, seeds = args
    if kind == "trajectory":
        return trajectory_point(setting, method, piles)
    return campaign_point(setting, method, piles, seeds)


def _map(fn, jobs, workers: int, progress=None):
    if workers <= 1 or len(jobs) <= 1:
        out = []
        for job in jobs:
            out.append(fn(job))
            if progress:
                progress(job, out[-1])
        return out
    import concurrent.futures as futures
    import multiprocessing

    ctx = multiprocessing.get_context("spawn")
    out: list = [None] * len(jobs)
    with futures.ProcessPoolExecutor(max_workers=workers, mp_context=ctx) as pool:
        pending = {pool.submit(fn, job): k for k, job in enumerate(jobs)}
        for fut in futures.as_completed(pending):
            k = pending[fut]
            out[k] = fut.result()
            if progress:
                progress(jobs[k], out[k])
    return out


def accuracy_suite(
    setting: BenchSetting = BenchSetting(),
    methods: Sequence[Method] | None = None,
    reference: Method = REFERENCE,
    campaign_reference: Method = CAMPAIGN_REFERENCE,
    workers: int | None = None,
    progress: Callable[[str], None] | None = None,
    campaign_methods: Sequence[Method] | None = None,
) -> dict:
    """Run the trajectory comparison of every method and the campaign comparison of
    `campaign_methods` (default: all of `methods`) against the references.
    Returns a JSON-able dict (see write_accuracy_report)."""
    methods = list(methods or default_methods())
    in_campaign = set(methods if campaign_methods is None else campaign_methods)
    workers = workers or os.cpu_count() or 1
    say = progress or (lambda s: None)
    t_start = time.perf_counter()
    n_piles = max(setting.seeds if setting.campaign else 0, setting.trajectory_seeds)
    say(f"settling {n_piles} piles of {setting.n_particles} particles (g = {setting.g:g}, w/d = {setting.w_over_d:g})")
    all_seeds = list(range(n_piles))
    positions, radii = opened_piles(setting, all_seeds)
    traj_piles = (positions[: setting.trajectory_seeds], radii[: setting.trajectory_seeds])
    camp_seeds = all_seeds[: setting.seeds]
    camp_piles = (positions[: setting.seeds], radii[: setting.seeds])

    def report(job, result):
        kind, _, method = job[:3]
        if kind == "trajectory":
            say(f"trajectory {method.label}: {result['wall_s']:.1f} s, {result['force_evals']} force evaluations")
        else:
            say(f"campaign   {method.label}: {result.get('status')} {result.get('wall_s', 0):.1f} s")

    traj_jobs = [("trajectory", setting, m, traj_piles, None) for m in [reference, *methods]]
    traj = _map(_worker, traj_jobs, workers, report)
    ref_traj, traj = traj[0], traj[1:]
    rows = []
    for m, point in zip(methods, traj):
        row = {"method": asdict(m), "label": m.label}
        row["trajectory"] = {k: v for k, v in point.items() if k not in ("x", "alive", "outcomes")}
        row["trajectory"].update(trajectory_error(point, ref_traj))
        rows.append(row)
    out = {
        "setting": asdict(setting),
        "reference": {"method": asdict(reference), "label": reference.label,
                      "trajectory": {k: v for k, v in ref_traj.items() if k not in ("x", "alive", "outcomes")}},
    }  # fmt: skip
    if setting.campaign:
        chosen = [m for m in methods if m in in_campaign]
        camp_jobs = [("campaign", setting, m, camp_piles, camp_seeds) for m in [campaign_reference, *chosen]]
        camp = _map(_worker, camp_jobs, workers, report)
        ref_camp, camp = camp[0], dict(zip(chosen, camp[1:]))
        ref_stats = campaign_statistics(ref_camp["trials"])
        ref_camp["statistics"] = ref_stats
        out["campaign_reference"] = {"method": asdict(campaign_reference), "label": campaign_reference.label, **ref_camp}
        for row, m in zip(rows, methods):
            if m not in camp:
                continue
            point = camp[m]
            if point["status"] == "refused":
                row["campaign"] = point
                continue
            stats = campaign_statistics(point["trials"])
            point["statistics"] = stats
            point["comparison"] = compare_statistics(stats, ref_stats, point["trials"], ref_camp["trials"])
            row["campaign"] = point
    out["rows"] = rows
    out["wall_s"] = time.perf_counter() - t_start
    out["workers"] = workers
    return out
