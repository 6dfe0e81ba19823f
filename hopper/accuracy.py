"""Speed against accuracy (docs/design.md#numerics): convergence orders, stability limits,
the float32 floor, and `hopper bench accuracy` (error against cost, Pareto front).

Everything here drives the real engine (:class:`hopper.engine.Simulation`); no
physics is re-implemented.  The measurements and what they mean are written up in
``docs/numerics.md``.

Scenes (all constructed, so that every method integrates the same problem):

- *smooth scene* (:func:`smooth_scene`): a rhombus of four mutually overlapping
  disks relaxing in free space plus one disk pressed into the temporary floor, under
  gravity; over [0, 2] no contact opens or closes, so the right-hand side is smooth
  and the convergence orders of the integrators show.
- *settled pile* (:func:`settled_pile`): N disks settled on the temporary floor of
  the hopper (the floor stays), the standard scene for stability limits: the true
  dynamics only decays there, so any growth is the method's.
- *opened pile* (:func:`opened_piles`): settled piles (one per seed) lifted by
  ``LIFT`` so that no disk touches the floor, then released with the exit open at
  the first step: every method and every dt starts the same flow at t = 0
  (without the lift the floor would act for one step of dt, a dt-dependent
  delay).  Its short trajectory gives the per-trajectory error, its run to the end
  (clog or drain) the statistics.
"""

from __future__ import annotations

import functools
import math
import os
import time
from dataclasses import asdict, dataclass, replace
from typing import Callable, Sequence

import numpy as np

from hopper.config import INTEGRATORS, ConfigError, SimConfig, preset, validate
from hopper.engine import Simulation, TrialSpec
from hopper.kernels.stage import STABILITY_BOUNDARY

RK_STABILITY_BOUNDARY = STABILITY_BOUNDARY

LIFT = 1.0
"""[<R>] Opened piles are lifted by this much so that no disk touches the floor at
the first step (bottom disks rest on the floor with overlap < 0.1 <R>)."""

REST_GROWTH = 2.0
"""A state near rest is called unstable under a method once, after the probe's
steps, the model's speed max |v(x)| exceeds REST_GROWTH times its value at the
start (or REST_FLOOR g, whichever is larger): under the true dynamics it only
decays."""
REST_FLOOR = 1e-6


# -- methods -------------------------------------------------------------------------
@dataclass(frozen=True)
class Method:
    """One numerical method: integrator, step, velocity solver, tolerance, precision."""

    integrator: str = "rk4"
    dt: float = 0.1
    solver: str = "exact"
    tol: float = 1e-8
    precision: str = "float64"

    @property
    def label(self) -> str:
        parts = [self.integrator, f"dt={self.dt:g}"]
        if self.integrator != "implicit":
            parts.append(self.solver)
        if self.integrator == "implicit" or self.solver == "exact":
            parts.append(f"tol={self.tol:g}")
        if self.precision != "float64":
            parts.append("f32")
        return " ".join(parts)

    def configure(self, cfg: SimConfig) -> SimConfig:
        return replace(
            cfg,
            numerics=replace(
                cfg.numerics, integrator=self.integrator, dt=self.dt, solver=self.solver, tol=self.tol, precision=self.precision
            ),
        )

    @classmethod
    def parse(cls, text: str) -> "Method":
        """'integrator:dt[:solver[:tol[:precision]]]', e.g. 'rk4:0.1', 'rk4:0.1:lagged',
        'rk4:0.1:exact:1e-6:float32', 'implicit:2'."""
        parts = [p.strip() for p in text.split(":")]
        if len(parts) < 2 or len(parts) > 5:
            raise ConfigError(f"method {text!r}: write integrator:dt[:solver[:tol[:precision]]], e.g. rk4:0.1:exact")
        try:
            dt = float(parts[1])
            tol = float(parts[3]) if len(parts) > 3 else 1e-8
        except ValueError:
            raise ConfigError(f"method {text!r}: dt and tol must be numbers") from None
        m = cls(parts[0], dt, parts[2] if len(parts) > 2 else "exact", tol, parts[4] if len(parts) > 4 else "float64")
        validate(_loose_clog(m.configure(preset("paper"))))
        return m


def _loose_clog(cfg: SimConfig) -> SimConfig:
    """cfg with a clog criterion that float32 may use (for scenes that stay in the
    settling phase, where the clog test never runs)."""
    return replace(cfg, protocol=replace(cfg.protocol, clog_speed=1e6))


def float32_clog_speed(dt: float, g: float) -> float:
    """The smallest clog_speed that validate() lets float32 use (its speed floor / g,
    see hopper.config.validate and docs/numerics.md)."""
    return 2.0**-18 * (0.5 / dt + 0.25) / g * (1 + 1e-9)


def default_methods() -> list[Method]:
    """The methods `hopper bench accuracy` compares by default."""
    ms = [Method("rk4", dt) for dt in (0.05, 0.1, 0.2, 0.4, 0.8)]
    ms += [Method("rk4", 0.1, tol=tol) for tol in (1e-4, 1e-6, 1e-10)]
    ms += [Method("heun", dt) for dt in (0.05, 0.1, 0.2)]
    ms += [Method("euler", dt) for dt in (0.025, 0.05, 0.1)]
    ms += [Method("rk4", 0.1, "lagged"), Method("rk4", 0.2, "lagged"), Method("heun", 0.1, "lagged"), Method("euler", 0.1, "lagged")]
    ms += [Method("rk4", 0.1, tol=1e-6, precision="float32")]
    if "implicit" in INTEGRATORS:
        ms += [Method("implicit", dt) for dt in (0.1, 0.5, 1.0, 2.0, 5.0)]
    return ms


def key_campaign_methods() -> list[Method]:
    """The subset of default_methods() that `hopper bench accuracy` runs as a
    campaign by default (a campaign of 16 trials of 60 disks costs 1-10 CPU
    minutes per method at dt ~ 0.1: clogs take ~7000 time units to reach the
    paper's 1e-10)."""
    ms = [Method("rk4", 0.1), Method("rk4", 0.4), Method("rk4", 0.1, tol=1e-4), Method("heun", 0.1), Method("euler", 0.05)]
    ms += [Method("rk4", 0.1, "lagged"), Method("rk4", 0.1, tol=1e-6, precision="float32")]
    if "implicit" in INTEGRATORS:
        ms += [Method("implicit", 0.5), Method("implicit", 1.0)]
    return ms


REFERENCE = Method("rk4", 0.00625, "exact", 1e-12)
"""The converged reference of the trajectory error (dt/16 of the paper's 0.1)."""
CAMPAIGN_REFERENCE = Method("rk4", 0.05, "exact", 1e-10)
"""The reference of the statistics (their error bars dwarf its own error)."""


# -- small scenes ----------------------------------------------------------------------
def scene_config(n: int, half_width: float | None, **protocol) -> SimConfig:
    """The paper preset with n particles, side walls at +-half_width, and protocol overrides."""
    cfg = preset("paper")
    scene = replace(cfg.scene, n_particles=n, half_width=half_width)
    return replace(cfg, scene=scene, protocol=replace(cfg.protocol, **protocol))


def _simulation(cfg: SimConfig, positions: np.ndarray, radii: np.ndarray, w_over_d: float, g: float, device: str = "cpu", seeds=None):
    positions = np.asarray(positions, float)
    radii = np.asarray(radii, float)
    if positions.ndim == 2:
        positions, radii = positions[None], radii[None]
    seeds = range(len(positions)) if seeds is None else seeds
    return Simulation(cfg, [TrialSpec(w_over_d, g, int(s)) for s in seeds], device, initial=(positions, radii))


SMOOTH_G = 0.05
SMOOTH_T = 2.0


def smooth_scene() -> tuple[np.ndarray, np.ndarray]:
    """(positions (5, 2), radii (5,)) [<R>]: four disks in a rhombus, every edge
    overlapping by 0.35-0.51 <R> and both diagonals apart by > 0.18 <R>, high in the
    hopper (y = 30), and one disk of radius 1.2 pressed 0.35 <R> into the floor.
    Under g = 0.05 for t <= 2 every overlap stays above 0.16 <R> and every gap above
    0.18 <R> (checked by :func:`smooth_contacts_persist`)."""
    radii = np.array([1.0, 1.1, 0.95, 1.05, 1.2])
    cluster = np.array([[0.0, 0.0], [1.55, 0.35], [1.15, 1.95], [-0.45, 1.55]]) + [-1.0, 30.0]
    floor_y = preset("paper").protocol.floor_y
    positions = np.vstack([cluster, [[0.2, floor_y + 1.2 - 0.35]]])
    return positions, radii


def smooth_config(method: Method) -> SimConfig:
    """The smooth scene's configuration: the floor stays (settle_speed tiny)."""
    return method.configure(scene_config(5, 12.0, settle_speed=1e-300))


def smooth_run(method: Method, T: float = SMOOTH_T, sample_every: int | None = None):
    """Positions (5, 2) float64 at time T (T/dt steps); with sample_every, also the
    positions every that many steps, (k, 5, 2)."""
    pos, radii = smooth_scene()
    sim = _simulation(smooth_config(method), pos, radii, 1.6, SMOOTH_G)
    steps = int(round(T / method.dt))
    if abs(steps * method.dt - T) > 1e-9 * T:
        raise ValueError(f"T = {T} is not a whole number of steps of dt = {method.dt}")
    if sample_every is None:
        sim.run(max_steps=steps)
        return sim.state.x.numpy().astype(np.float64)
    samples = []
    done = 0
    while done < steps:
        k = min(sample_every, steps - done)
        sim.run(max_steps=k)
        done += k
        samples.append(sim.state.x.numpy().astype(np.float64))
    return samples[-1], np.stack(samples)


def smooth_contacts_persist(samples: np.ndarray, radii: np.ndarray, margin: float = 0.05) -> bool:
    """True when along the sampled trajectory (k, n, 2) every pair keeps its contact
    state with |overlap| > margin, and the floor disk stays pressed in by > margin."""
    floor_y = preset("paper").protocol.floor_y
    s = radii[:, None] + radii[None, :]
    iu = np.triu_indices(len(radii), 1)
    gaps = []
    for p in samples:
        d = np.linalg.norm(p[:, None] - p[None], axis=-1)
        gaps.append((s - d)[iu])
    gaps = np.array(gaps)
    same_sign = np.all(np.sign(gaps) == np.sign(gaps[0]), axis=0).all()
    floor_overlap = radii[-1] - (samples[:, -1, 1] - floor_y)
    return bool(same_sign and np.abs(gaps).min() > margin and floor_overlap.min() > margin)


def convergence(
    integrator: str,
    solver: str = "exact",
    dts: Sequence[float] = (0.2, 0.1, 0.05, 0.025),
    T: float = SMOOTH_T,
    ref_factor: int = 64,
    tol: float = 1e-14,
    against: str = "self",
) -> dict:
    """Errors at time T on the smooth scene against a reference, and the log-log slope.

    against='self': the same method at dt_min / ref_factor (the method's own order);
    'exact': RK4 with the exact solver at dt_min / ref_factor (the true solution:
    what a method converges to, and how fast).
    """
    dts = [float(d) for d in dts]
    ref_method = Method(integrator, min(dts) / ref_factor, solver, tol) if against == "self" else Method("rk4", min(dts) / ref_factor, "exact", tol)
    ref = smooth_run(ref_method, T)
    errors = [float(np.abs(smooth_run(Method(integrator, dt, solver, tol), T) - ref).max()) for dt in dts]
    slope = float(np.polyfit(np.log(dts), np.log(errors), 1)[0])
    return {"integrator": integrator, "solver": solver, "against": against, "T": T, "dts": dts, "errors": errors, "slope": slope}


# -- settled piles and stability ---------------------------------------------------------
PILE_N, PILE_G, PILE_X, PILE_W = 100, 0.02, 9.0, 1.6


@functools.lru_cache(maxsize=8)
def settled_pile(n: int = PILE_N, g: float = PILE_G, half_width: float = PILE_X, seed: int = 1, w_over_d: float = PILE_W):
    """(positions (n, 2), radii (n,)) float64 of a pile at rest on the temporary floor:
    the seeded fill, settled until max |v_y| / g < 0.01 (the protocol's opening
    criterion), then relaxed to equilibrium (max |v(x)| / g ~ 1e-13) by the
    implicit integrator at dt = 5 (its fixed points are the model's equilibria).
    Without the implicit integrator: RK4 dt = 0.1 for 5000 time units."""
    implicit = "implicit" in INTEGRATORS
    first = Method("implicit", 1.0) if implicit else Method("rk4", 0.1, "exact", 1e-10)
    cfg = first.configure(scene_config(n, half_width, settle_speed=1e-300))
    sim = Simulation(cfg, [TrialSpec(w_over_d, g, seed)], "cpu")
    t, limit = 0.0, 1e4 / g
    while t < limit:
        sim.run(max_steps=200)
        t += 200 * first.dt
        if np.abs(sim.state.v_step.numpy()[:, 1]).max() / g < 0.01:
            break
    positions = sim.state.x.numpy().astype(np.float64)
    radii = sim.initial_radii[0].copy()
    relax = Method("implicit", 5.0) if implicit else Method("rk4", 0.1, "exact", 1e-10)
    sim = _simulation(_loose_clog(relax.configure(cfg)), positions, radii, w_over_d, g)
    sim.run(max_steps=1000 if implicit else 50000)
    positions = sim.state.x.numpy().astype(np.float64)
    positions.setflags(write=False)
    radii.setflags(write=False)
    return positions, radii


def pile_config(method: Method, n: int, half_width: float) -> SimConfig:
    """A settled pile's configuration: floor kept (settle_speed tiny), clog test unused."""
    return _loose_clog(method.configure(scene_config(n, half_width, settle_speed=1e-300)))


def relaxation_rate(positions: np.ndarray, radii: np.ndarray, g: float, half_width: float, w_over_d: float = PILE_W, eps: float = 1e-6) -> float:
    """The fastest decay rate lambda of the linearised dynamics at a floor-supported
    state: the most negative eigenvalue of J = d v / d x (central differences of
    the engine's exact velocity solve, tol 1e-13).  J = -A^{-1} H (A = C + bL SPD,
    H the symmetric stiffness), so its eigenvalues are real."""
    n = len(radii)
    cfg = pile_config(Method("rk4", 0.1, "exact", 1e-13), n, half_width)
    sim = _simulation(cfg, positions, radii, w_over_d, g)
    dtype = sim.state.x.numpy().dtype
    x0 = np.asarray(positions, float).reshape(-1)

    def velocity(x):
        sim.state.x.assign(x.reshape(n, 2).astype(dtype))
        sim.state.v_last.zero_()
        return sim.stage_velocity().reshape(-1)

    J = np.empty((2 * n, 2 * n))
    for k in range(2 * n):
        e = np.zeros(2 * n)
        e[k] = eps
        J[:, k] = (velocity(x0 + e) - velocity(x0 - e)) / (2 * eps)
    return float(-np.linalg.eigvals(J).real.min())


def true_speed(positions, radii, g: float, half_width: float, w_over_d: float = PILE_W) -> np.ndarray:
    """|v| (n,) float64 that the model gives at these positions, floor on: the exact
    velocity solve (tol 1e-12), independent of any integrator."""
    cfg = pile_config(Method("rk4", 0.1, "exact", 1e-12), len(radii), half_width)
    return np.linalg.norm(_simulation(cfg, positions, radii, w_over_d, g).stage_velocity(), axis=1)


def stability_probe(
    method: Method, positions, radii, g: float, half_width: float, steps: int, limit: float, w_over_d: float = PILE_W
) -> dict:
    """Run `steps` steps from a floor-supported state near rest; report whether the
    engine stopped the trial (flagged) and, if not, whether the end state is at rest.

    At rest means the model's own speed at the final positions (exact solve, not
    the integrator's step), max |v(x)| / g, is below `limit`.  The integrator's mean step
    velocity is not enough: past the stability limit an explicit method may
    oscillate (bounded chatter) or sit on a spurious fixed point of its step map,
    sum_s b_s k_s = 0 with k_1 = v(x) far from 0, which looks like a clog."""
    sim = _simulation(pile_config(method, len(radii), half_width), positions, radii, w_over_d, g)
    (res,) = sim.run(max_steps=steps)
    step_speed = float(np.linalg.norm(sim.state.v_step.numpy().astype(np.float64), axis=1).max() / g)
    flagged = res.outcome == "unstable"
    x = sim.state.x.numpy().astype(np.float64)
    speed = float(true_speed(x, radii, g, half_width, w_over_d).max() / g) if np.isfinite(x).all() else float("inf")
    chatter = (not flagged) and not (speed < limit)
    return {
        "flagged": flagged,
        "chatter": chatter,
        "stable": not (flagged or chatter),
        "max_speed_over_g": speed,
        "step_speed_over_g": step_speed,
        "spurious_rest": bool(chatter and step_speed < 1e-6),
        "steps": res.steps,
        "message": res.message,
    }


def bisect_dt(bad: Callable[[float], bool], lo: float, hi: float, rel: float = 0.01) -> tuple[float, float | None]:
    """(largest dt found good, smallest found bad) by geometric bisection between a
    good `lo` and a bad `hi`; (hi, None) if hi is good, (None, lo) if lo is bad."""
    if bad(lo):
        return (None, lo)  # type: ignore[return-value]
    if not bad(hi):
        return (hi, None)
    while hi / lo > 1 + rel:
        mid = math.sqrt(lo * hi)
        if bad(mid):
            hi = mid
        else:
            lo = mid
    return (lo, hi)


def lone_particle(radius: float = 0.7, g: float = PILE_G, offset: float = 1e-4):
    """A single small disk on the floor (no neighbours: nothing damps it but the
    plate drag), pressed `offset` deeper than its equilibrium overlap.  The stiffest
    state of the model: decay rate F0 / (c R^3) (linear wall law)."""
    floor_y = preset("paper").protocol.floor_y
    d_eq = radius * (1 - g * radius**2)
    return np.array([[0.0, floor_y + d_eq - offset]]), np.array([radius])


def stability_table(
    integrators: Sequence[str] | None = None,
    solvers: Sequence[str] = ("exact", "lagged"),
    n: int = PILE_N,
    g: float = PILE_G,
    half_width: float = PILE_X,
    steps: int = 1000,
    rel: float = 0.01,
    dt_max: float = 1000.0,
    progress: Callable[[dict], None] | None = None,
) -> dict:
    """Largest stable dt of every method on the settled pile, and on the lone small
    particle, against linear theory (RK_STABILITY_BOUNDARY / lambda)."""
    integrators = list(integrators or INTEGRATORS)
    pile = settled_pile(n, g, half_width)
    lam = relaxation_rate(*pile, g, half_width)
    lone = lone_particle(g=g)
    lam_lone = 1.0 / lone[1][0] ** 3
    rows = []
    for integ in integrators:
        for solver in solvers if integ != "implicit" else ("exact",):
            row = {"integrator": integ, "solver": solver}
            for scene, (pos, rad), rate in (("pile", pile, lam), ("lone", lone, lam_lone)):
                w = half_width if scene == "pile" else 12.0
                limit = max(REST_GROWTH * float(true_speed(pos, rad, g, w).max()) / g, REST_FLOOR)
                boundary = RK_STABILITY_BOUNDARY.get(integ)
                linear = boundary / rate if boundary else None
                hi = min(dt_max, 4 * linear) if linear else dt_max
                lo = 0.05 * (linear or 1.0)

                def probe(dt, pos=pos, rad=rad, w=w):
                    return stability_probe(Method(integ, dt, solver), pos, rad, g, w, steps, limit)

                cache: dict[float, dict] = {}

                def result(dt):
                    if dt not in cache:
                        cache[dt] = probe(dt)
                    return cache[dt]

                stable, unstable = bisect_dt(lambda dt: not result(dt)["stable"], lo, hi, rel)
                _, flag_at = bisect_dt(lambda dt: result(dt)["flagged"], stable or lo, hi * 4, rel)
                row[scene] = {
                    "rate": rate,
                    "rest_limit_over_g": limit,
                    "linear_dt": linear,
                    "stable_dt": stable,
                    "unstable_dt": unstable,
                    "flagged_dt": flag_at,
                    "chatter_between": bool(unstable and (flag_at is None or flag_at > unstable * (1 + 2 * rel))),
                    "message_at_flag": result(flag_at)["message"] if flag_at else "",
                    "above_stable": (
                        {k: result(unstable)[k] for k in ("flagged", "max_speed_over_g", "step_speed_over_g", "spurious_rest")}
                        if unstable else None
                    ),
                }
            rows.append(row)
            if progress is not None:
                progress(row)
    return {"pile": {"n": n, "g": g, "half_width": half_width, "rate": lam, "steps": steps},
            "lone": {"radius": float(lone[1][0]), "g": g, "rate": lam_lone}, "rows": rows}  # fmt: skip


# -- float32 ------------------------------------------------------------------------------
def float32_floor(n: int = 40, g: float = 0.05, half_width: float = 8.0, seed: int = 11, dt: float = 0.1, time_units: float = 6000.0) -> dict:
    """The smallest max |v| / g that float32 reaches in a pile at rest on the floor
    (forces balanced by walls, as in a clog), against float64.

    Three runs of `time_units` after the seeded fill, RK4 exact: float64 (tol 1e-8);
    float32 (tol 1e-6) from the fill; float32 from the float64 end state (already in
    equilibrium to float64 accuracy).  Returns the histories and final values."""
    out = {"n": n, "g": g, "dt": dt, "half_width": half_width, "seed": seed, "time": time_units}
    base = scene_config(n, half_width, settle_speed=1e-300)
    steps, chunk = int(round(time_units / dt)), 500

    def history(sim):
        hist = []
        done = 0
        while done < steps:
            k = min(chunk, steps - done)
            sim.run(max_steps=k)
            done += k
            v = sim.state.v_step.numpy().astype(np.float64)
            hist.append(float(np.linalg.norm(v, axis=1).max() / g))
        return hist

    t0 = time.perf_counter()
    sim64 = Simulation(Method("rk4", dt, "exact", 1e-8).configure(base), [TrialSpec(1.6, g, seed)], "cpu")
    out["float64"] = history(sim64)
    out["float64_wall_s"] = time.perf_counter() - t0
    cfg32 = _loose_clog(Method("rk4", dt, "exact", 1e-6, "float32").configure(base))
    sim32 = Simulation(cfg32, [TrialSpec(1.6, g, seed)], "cpu")
    out["float32_from_fill"] = history(sim32)
    x64 = sim64.state.x.numpy().astype(np.float64)
    sim32b = _simulation(cfg32, x64, sim64.initial_radii[0], 1.6, g)
    out["float32_from_equilibrium"] = history(sim32b)
    out["y_max"] = float(x64[:, 1].max())
    ymax = out["y_max"]
    ulp = 2.0 ** (math.floor(math.log2(ymax)) - 23)
    out["stall_speed_estimate"] = 0.5 * ulp / dt  # half an ulp of the top coordinate per step: slower cannot move
    for key in ("float64", "float32_from_fill", "float32_from_equilibrium"):
        out[key + "_final"] = out[key][-1]
    return out


# -- the accuracy bench -------------------------------------------------------------------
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
    """Every seed's opened pile run to its end (clog, drain, timeout): outcomes and cost."""
    from hopper.arch import find_arch
    from hopper.scene import HopperGeometry

    positions, radii = piles
    cfg = opened_config(setting, method)
    try:
        validate(cfg.with_condition(w_over_d=setting.w_over_d, g=setting.g))
    except ConfigError as exc:
        return {"status": "refused", "message": str(exc)}
    sim = _simulation(cfg, positions, radii, setting.w_over_d, setting.g, setting.device, seeds)
    results = sim.run()
    out = _costs(sim, results)
    geometry = HopperGeometry.from_scene(cfg.with_condition(w_over_d=setting.w_over_d).scene)
    trials = []
    for r in results:
        arch = r.arch_ids
        if r.outcome == "clogged" and len(arch) == 0:
            arch = find_arch(r.final_positions, r.final_radii, r.final_ids, geometry)
        trials.append({"seed": r.seed, "outcome": r.outcome, "n_out": r.n_out, "arch_size": int(len(arch)), "t_end": r.t_end, "message": r.message})
    out["trials"] = trials
    out["status"] = "unstable" if any(t["outcome"] == "unstable" for t in trials) else "ok"
    return out


def campaign_statistics(trials: list[dict]) -> dict:
    """P_clog (Wilson 95%), mean n at clog (standard error), mean arch size (SE)."""
    from hopper.analysis.stats import wilson_interval

    outcomes = [t["outcome"] for t in trials]
    clogs = [t for t in trials if t["outcome"] == "clogged"]
    decided = len(clogs) + outcomes.count("drained")
    lo, hi = wilson_interval(len(clogs), decided) if decided else (float("nan"), float("nan"))

    def mean_se(values):
        values = np.asarray(values, float)
        if len(values) == 0:
            return float("nan"), float("nan")
        se = float(values.std(ddof=1) / math.sqrt(len(values))) if len(values) > 1 else float("nan")
        return float(values.mean()), se

    n_mean, n_se = mean_se([t["n_out"] for t in clogs])
    arches = [t["arch_size"] for t in clogs if t["arch_size"] > 0]
    a_mean, a_se = mean_se(arches)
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

    def z(d, s1, s2):
        s = math.hypot(s1, s2) if math.isfinite(s1) and math.isfinite(s2) else float("nan")
        return abs(d) / s if s > 0 else (0.0 if d == 0 else float("inf"))

    def p_se(p, n):
        return math.sqrt(max(p * (1 - p), 0.25 / max(n, 1)) / max(n, 1)) if n else float("nan")

    n1 = stats["clogged"] + stats["drained"]
    n2 = ref["clogged"] + ref["drained"]
    dp = stats["p_clog"] - ref["p_clog"]
    dn = stats["mean_n_clog"] - ref["mean_n_clog"]
    by_seed = {t["seed"]: t for t in ref_trials}
    same = [t["outcome"] == by_seed[t["seed"]]["outcome"] for t in trials if t["seed"] in by_seed]
    dn_paired = [abs(t["n_out"] - by_seed[t["seed"]]["n_out"]) for t in trials if t["seed"] in by_seed]
    both = [(t, by_seed[t["seed"]]) for t in trials if t["outcome"] == "clogged" and by_seed.get(t["seed"], {}).get("outcome") == "clogged"]

    def paired(values):
        v = np.asarray(values, float)
        if len(v) < 2:
            return (float(v.mean()) if len(v) else float("nan")), float("nan")
        return float(v.mean()), float(v.std(ddof=1) / math.sqrt(len(v)))

    pdn, pdn_se = paired([a["n_out"] - b["n_out"] for a, b in both])
    pda, pda_se = paired([a["arch_size"] - b["arch_size"] for a, b in both if a["arch_size"] and b["arch_size"]])
    zp = z(dp, p_se(stats["p_clog"], n1), p_se(ref["p_clog"], n2))
    zn = z(dn, stats["se_n_clog"], ref["se_n_clog"]) if math.isfinite(dn) else float("nan")
    da = stats["mean_arch"] - ref["mean_arch"]
    za = z(da, stats["se_arch"], ref["se_arch"]) if math.isfinite(da) else float("nan")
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


def pareto_front(costs: Sequence[float], errors: Sequence[float]) -> list[int]:
    """Indices of the points no other point beats on both cost and error (lower is
    better; NaN errors are never on the front), ordered by cost."""
    pts = [(c, e, i) for i, (c, e) in enumerate(zip(costs, errors)) if math.isfinite(c) and math.isfinite(e)]
    pts.sort()
    front, best = [], math.inf
    for c, e, i in pts:
        if e < best:
            front.append(i)
            best = e
    return front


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


def _finite(x) -> float:
    try:
        x = float(x)
    except (TypeError, ValueError):
        return float("nan")
    return x if math.isfinite(x) else float("nan")


def _json_safe(obj):
    if isinstance(obj, dict):
        return {k: _json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_json_safe(v) for v in obj]
    if isinstance(obj, (np.floating, float)):
        return float(obj) if math.isfinite(obj) else None
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, np.ndarray):
        return _json_safe(obj.tolist())
    return obj


def _style(method: dict):
    colours = {"euler": "tab:red", "heun": "tab:orange", "rk4": "tab:blue", "implicit": "tab:green"}
    colour = colours.get(method["integrator"], "tab:gray")
    marker = "o"
    if method["integrator"] != "implicit" and method["solver"] == "lagged":
        marker = "s"
    if method["precision"] == "float32":
        marker = "^"
    return colour, marker


def campaign_error(comparison: dict) -> float:
    """One number per campaign: the largest of |d P_clog|, |d mean n|, |d mean arch|
    from the reference, in combined standard errors (those that exist)."""
    zs = [_finite(comparison.get(k)) for k in ("z_p_clog", "z_mean_n", "z_mean_arch")]
    zs = [z for z in zs if math.isfinite(z)]
    return max(zs) if zs else float("nan")


def mark_pareto(report: dict) -> None:
    """Set pareto_wall / pareto_evals on every trajectory row and pareto_wall on every
    campaign row: on the front of lowest error for a given cost."""
    rows = report["rows"]
    for key, cost in (("pareto_wall", "wall_s"), ("pareto_evals", "force_evals")):
        idx = pareto_front([_finite(r["trajectory"][cost]) for r in rows], [_finite(r["trajectory"].get("max_error")) for r in rows])
        for k, r in enumerate(rows):
            r["trajectory"][key] = k in idx
    camp_rows = [r for r in rows if "comparison" in r.get("campaign", {})]
    errs = [campaign_error(r["campaign"]["comparison"]) for r in camp_rows]
    for r, e in zip(camp_rows, errs):
        r["campaign"]["error_z"] = e
    idx = pareto_front([_finite(r["campaign"]["wall_s"]) for r in camp_rows], errs)
    for k, r in enumerate(camp_rows):
        r["campaign"]["pareto_wall"] = k in idx


def write_accuracy_report(report: dict, out_dir, commit: str = "unknown", device_name: str = "cpu"):
    """bench_accuracy.json and bench_accuracy.png.

    The chart, 2 x 3 panels.  Top: trajectory error against wall time and against
    force evaluations, and the campaign's error (largest deviation of P_clog, mean n
    at clog, mean arch size from the reference, in combined standard errors) against
    its wall time -- each with its Pareto front (filled markers, black staircase).
    Bottom: P_clog (Wilson 95%), mean n at clog and mean arch size (+-2 SE) of every
    campaign against its wall time, over the reference's band."""
    import datetime as _dt
    import json
    from pathlib import Path

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import NullFormatter

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    stamp = report.get("date") or _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")
    mark_pareto(report)
    rows = report["rows"]
    doc = {**report, "date": stamp, "commit": report.get("commit", commit), "device_name": report.get("device_name", device_name)}
    commit, device_name = doc["commit"], doc["device_name"]
    json_path = out_dir / "bench_accuracy.json"
    json_path.write_text(json.dumps(_json_safe(doc), indent=2))

    ref_c = report.get("campaign_reference")
    if ref_c is None:
        fig, axes = plt.subplots(1, 2, figsize=(13, 5.8), squeeze=False)
    else:
        fig, axes = plt.subplots(2, 3, figsize=(18, 10.5))
    s = report["setting"]

    def staircase(ax, front):
        if front:
            front.sort()
            xs, ys = zip(*front)
            ax.step(xs, ys, where="post", color="k", lw=1, alpha=0.6, label="Pareto front (filled)")

    for ax, cost, key, xlabel in ((axes[0, 0], "wall_s", "pareto_wall", "wall time of the trajectory [s]"),
                                  (axes[0, 1], "force_evals", "pareto_evals", "force evaluations (RK stages; implicit: steps)")):  # fmt: skip
        front = []
        for r in rows:
            t = r["trajectory"]
            x, y = _finite(t[cost]), _finite(t.get("max_error"))
            if not math.isfinite(y):
                continue
            c, mk = _style(r["method"])
            ax.plot(x, y, mk, color=c, ms=7, mfc=c if t[key] else "none")
            ax.annotate(r["label"], (x, y), fontsize=6, xytext=(3, 2), textcoords="offset points")
            if t[key]:
                front.append((x, y))
        staircase(ax, front)
        unstable = [r["label"] for r in rows if r["trajectory"].get("status") == "unstable"]
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel(xlabel)
        ax.set_ylabel("max position error at t = %g [<R>]" % s["trajectory_time"])
        if unstable:
            ax.text(0.01, 0.01, "unstable (not shown): " + "; ".join(unstable), transform=ax.transAxes, fontsize=6, va="bottom")
        ax.legend(fontsize=7, loc="upper right")
    for ax in axes.flat:
        ax.grid(True, which="both", alpha=0.3)
        ax.xaxis.set_minor_formatter(NullFormatter())
    if ref_c is None:
        return _finish(fig, report, device_name, stamp, commit, out_dir, json_path)
    ax = axes[0, 2]
    front = []
    for r in rows:
        cp = r.get("campaign", {})
        if "error_z" not in cp or not math.isfinite(_finite(cp["error_z"])):
            continue
        x, y = _finite(cp["wall_s"]), max(_finite(cp["error_z"]), 1e-2)
        c, mk = _style(r["method"])
        ax.plot(x, y, mk, color=c, ms=7, mfc=c if cp.get("pareto_wall") else "none")
        ax.annotate(r["label"], (x, y), fontsize=6, xytext=(3, 2), textcoords="offset points")
        if cp.get("pareto_wall"):
            front.append((x, y))
    staircase(ax, front)
    ax.axhline(2.0, color="tab:red", lw=0.8, ls="--", label="2 standard errors")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("wall time of the campaign [s]")
    ax.set_ylabel("campaign error: max |difference| / combined SE\n(P_clog, mean n at clog, mean arch size)")
    ax.legend(fontsize=7, loc="upper right")
    if ref_c is None:
        ax.text(0.5, 0.5, "no campaign in this run", ha="center", transform=ax.transAxes)
    panels = ((axes[1, 0], "p_clog", "p_clog_ci95", "P_clog (Wilson 95%)"),
              (axes[1, 1], "mean_n_clog", "se_n_clog", "mean n at clog (+-2 SE)"),
              (axes[1, 2], "mean_arch", "se_arch", "mean arch size (+-2 SE)"))  # fmt: skip
    for ax, stat, err, ylabel in panels:
        ax.set_xlabel("wall time of the campaign [s]")
        ax.set_ylabel(ylabel)
        if ref_c is None:
            ax.text(0.5, 0.5, "no campaign in this run", ha="center", transform=ax.transAxes)
            continue
        rs = ref_c["statistics"]
        if stat == "p_clog":
            lo, hi = (_finite(v) for v in rs[err])
        else:
            lo, hi = _finite(rs[stat]) - 2 * _finite(rs[err]), _finite(rs[stat]) + 2 * _finite(rs[err])
        if math.isfinite(lo) and math.isfinite(hi):
            ax.axhspan(lo, hi, color="k", alpha=0.1, label=f"reference {ref_c['label']}")
        if math.isfinite(_finite(rs[stat])):
            ax.axhline(_finite(rs[stat]), color="k", lw=1)
        for r in rows:
            cp = r.get("campaign", {})
            if "statistics" not in cp:
                continue
            st = cp["statistics"]
            x, y = _finite(cp["wall_s"]), _finite(st[stat])
            if not math.isfinite(y):
                continue
            if stat == "p_clog":
                yerr = [[y - _finite(st[err][0])], [_finite(st[err][1]) - y]]
            else:
                yerr = 2 * _finite(st[err]) if math.isfinite(_finite(st[err])) else 0.0
            c, mk = _style(r["method"])
            ax.errorbar(x, y, yerr=yerr, fmt=mk, color=c, ms=6, mfc=c if cp.get("pareto_wall") else "none", capsize=2, lw=0.8)
            ax.annotate(r["label"], (x, y), fontsize=6, xytext=(3, 2), textcoords="offset points")
        ax.set_xscale("log")
        ax.legend(fontsize=7, loc="best")
    for ax in axes.flat:
        ax.grid(True, which="both", alpha=0.3)
        ax.xaxis.set_minor_formatter(NullFormatter())
    return _finish(fig, report, device_name, stamp, commit, out_dir, json_path)


def _finish(fig, report, device_name, stamp, commit, out_dir, json_path):
    import matplotlib.pyplot as plt

    s = report["setting"]
    ncamp = s["seeds"] if s["campaign"] else 0
    fig.suptitle(
        f"hopper bench accuracy: N = {s['n_particles']}, g = {s['g']:g}, w/d = {s['w_over_d']:g}, X = {s['half_width']:g}; "
        f"trajectory: {s['trajectory_seeds']} seeds, t = {s['trajectory_time']:g}, reference {report['reference']['label']}; "
        f"campaign: {ncamp} seeds; {device_name} ({stamp[:10]}, {commit[:8]})\n"
        "colour: integrator (red Euler, orange Heun, blue RK4, green implicit); o exact, s lagged, ^ float32; "
        "filled: on the Pareto front (lowest error for its cost)",
        fontsize=9,
    )
    fig.tight_layout()
    png_path = out_dir / "bench_accuracy.png"
    fig.savefig(png_path, dpi=110)
    plt.close(fig)
    return json_path, png_path


def replot(json_path, out_dir=None):
    """Rewrite bench_accuracy.png (and the JSON's Pareto flags) from a saved report."""
    import json
    from pathlib import Path

    json_path = Path(json_path)
    report = json.loads(json_path.read_text())
    return write_accuracy_report(report, out_dir or json_path.parent)
