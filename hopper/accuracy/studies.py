"""The numerics studies of docs/numerics.md: convergence orders on the smooth scene,
stability limits on the settled pile, the float32 floor; and the methods and
scenes they share with the accuracy bench (:mod:`hopper.accuracy.bench`)."""

from __future__ import annotations

import functools
import math
import time
from dataclasses import dataclass, replace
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
    ms += [
        Method("rk4", 0.1, "lagged"),
        Method("rk4", 0.2, "lagged"),
        Method("heun", 0.1, "lagged"),
        Method("euler", 0.1, "lagged"),
    ]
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


def _simulation(
    cfg: SimConfig, positions: np.ndarray, radii: np.ndarray, w_over_d: float, g: float, device: str = "cpu", seeds=None
):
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
    ref_method = (
        Method(integrator, min(dts) / ref_factor, solver, tol)
        if against == "self"
        else Method("rk4", min(dts) / ref_factor, "exact", tol)
    )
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


def relaxation_rate(
    positions: np.ndarray, radii: np.ndarray, g: float, half_width: float, w_over_d: float = PILE_W, eps: float = 1e-6
) -> float:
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
                        if unstable
                        else None
                    ),
                }
            rows.append(row)
            if progress is not None:
                progress(row)
    return {"pile": {"n": n, "g": g, "half_width": half_width, "rate": lam, "steps": steps},
            "lone": {"radius": float(lone[1][0]), "g": g, "rate": lam_lone}, "rows": rows}  # fmt: skip


# -- float32 ------------------------------------------------------------------------------
def float32_floor(
    n: int = 40, g: float = 0.05, half_width: float = 8.0, seed: int = 11, dt: float = 0.1, time_units: float = 6000.0
) -> dict:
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
