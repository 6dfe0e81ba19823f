"""What a campaign can and cannot do here, told before it starts.

:func:`hopper.config.validate` checks each field on its own.  The limits here
follow from fields together, the model and the machine: a value can be valid and
the run still meaningless (every trial stops at its first step) or out of reach
(centuries, more memory than the machine has).  :func:`check_feasible` refuses
those with the reason (ConfigError, one line) and returns warnings for a run that
will go but may not go well (dt past the stability limit, days of work).

The estimates of a trial's length rest on one observation: a trial lasts a fixed
multiple of the time a free particle takes to fall the height of the pile.  An
isolated disk falls at v = rho g / c (gravity rho g R^2 against drag c R^2 v,
docs/model.md), and in the committed campaigns (archive/, 18 archives, N = 100-800,
g = 1e-4 to 5e-2, RK4 and implicit, 8,500 trials) settling alone took at least
0.86 H / v, a whole trial at least 2.2 H / v and a median of 5-26 H / v per
condition, H the height of the settled pile (:func:`pile_height`).  So a trial
needs at least ``LOWER_FALLS`` H / v of
simulated time (a bound, used to refuse) and typically ``TYPICAL_FALLS`` H / v
(an estimate, used to warn), both capped by the time budgets (``max_time``,
``max_settle_time``).  Speeds are those measured in BENCHMARKS.md.
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence

from hopper.config import ConfigError, SimConfig

LOWER_FALLS = 0.25
"""Simulated time of a trial, at least, in units of H / v (measured: >= 0.86 for settling alone)."""
TYPICAL_FALLS = 12.0
"""Simulated time of a trial, typically, in units of H / v (measured medians per condition: 5-26)."""
SETTLE_FALLS = 0.5
"""Settling time, at least, in units of H / v (measured: >= 0.86)."""
PACKING = 0.85
"""Area fraction of a settled pile (random close packing of the polydisperse disks)."""

CPU_RATE = {"lagged": 2.5e6, "exact": 2.5e5}
"""Particle-steps per second of one CPU worker (BENCHMARKS.md: 2-3e6 lagged, 2-4e5 exact, RK4)."""
CUDA_RATE = {"lagged": 2.0e9, "exact": 1.0e8}
"""Particle-steps per second of one GPU launch of many particles (H100: 2.0e9 lagged, 6.8e7-1.2e8 exact and implicit)."""
CUDA_HALF_PARTICLES = 2.0e5
"""A CUDA launch of P particles reaches rate P / (P + this) of CUDA_RATE (measured: 7.3e6 at 800, 9.3e7 at 12,800)."""
OPTIMISM = 10.0
"""Speed-up over the measured rates granted to the lower bound (faster hardware, better code)."""

BYTES_PER_PARTICLE = {"float64": 500, "float32": 300}
"""Memory of the engine per particle, at least (measured: 590 B in float64 at 200,000 particles)."""

REFUSE_LOWER_SECONDS = 365.25 * 86400.0
"""Refuse when one trial needs at least this long even at OPTIMISM x the measured speed."""
REFUSE_TYPICAL_SECONDS = 100 * 365.25 * 86400.0
"""Refuse when one trial typically takes longer than this."""
WARN_SECONDS = 86400.0
"""Warn when the campaign typically takes longer than this."""


def free_fall_speed(config: SimConfig) -> float:
    """v = rho g / c [<R> / (b<R>/F0)]: an isolated disk's speed, whatever its radius."""
    p = config.physics
    return p.rho * p.g / p.c


def pile_height(config: SimConfig) -> float:
    """Height [<R>] of the settled pile above the exit: the height H at which the
    hopper (the wedge from the exit up at the wall angle, then the side walls at
    +-X) holds the particles' area N pi <R^2> / PACKING."""
    s = config.scene
    area = s.n_particles * math.pi * (1.0 + s.polydispersity**2) / PACKING
    half = s.exit_half_width
    cot = 1.0 / math.tan(math.radians(s.wall_angle_deg))

    # below the join the width is 2 (w/2 + y cot): area(y) = 2 (w/2) y + cot y^2
    def wedge_height(a: float) -> float:
        return (-2.0 * half + math.sqrt(4.0 * half**2 + 4.0 * cot * a)) / (2.0 * cot)

    if s.half_width is None:
        return wedge_height(area)
    y_join = (s.half_width - half) / cot
    area_join = 2.0 * half * y_join + cot * y_join**2
    if area <= area_join:
        return wedge_height(area)
    return y_join + (area - area_join) / (2.0 * s.half_width)


def trial_steps(config: SimConfig, falls: float) -> float:
    """Steps of a trial lasting `falls` x H / v of simulated time, capped by the budgets."""
    pr, g = config.protocol, config.physics.g
    budget = pr.resolved_max_settle_time(g) + pr.resolved_max_time(g)
    return min(falls * max(pile_height(config), 1.0) / free_fall_speed(config), budget) / config.numerics.dt


def _kind(config: SimConfig) -> str:
    n = config.numerics
    return "lagged" if n.solver == "lagged" and n.integrator != "implicit" else "exact"


def particle_steps_per_second(config: SimConfig, device: str, parallel: int) -> float:
    """Measured speed of `parallel` trials in one CUDA launch, or of `parallel` CPU workers."""
    if device.startswith("cuda"):
        particles = parallel * config.scene.n_particles
        return CUDA_RATE[_kind(config)] * particles / (particles + CUDA_HALF_PARTICLES)
    return CPU_RATE[_kind(config)] * parallel


def _duration(seconds: float) -> str:
    for unit, size in (("years", 365.25 * 86400.0), ("days", 86400.0), ("hours", 3600.0), ("minutes", 60.0)):
        if seconds >= size:
            value = seconds / size
            if value >= 1e6:
                return f"{value:.1e} {unit}"
            return f"{value:,.0f} {unit}" if value >= 100 else f"{value:.3g} {unit}"
    return f"{seconds:.3g} s"


def _machine_memory(device: str) -> tuple[float, str] | None:
    """(bytes, what) of the memory the trials live in, or None if unknown."""
    if device.startswith("cuda"):
        try:
            from hopper.engine import resolve_device

            dev = resolve_device(device)
            return float(dev.total_memory), f"{dev.name}'s memory"
        except Exception:  # no CUDA here: resolve_device will say so when the run starts
            return None
    try:
        return float(os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")), "this machine's memory"
    except (ValueError, OSError, AttributeError):
        return None


def check_feasible(
    config: SimConfig,
    trials: int,
    device: str = "cpu",
    workers: int = 1,
    batch: int | None = None,
    conditions: Sequence[tuple[float, float]] | None = None,
) -> list[str]:
    """Refuse a run whose trials cannot work or cannot end, with the reason; return
    warnings (one line each) for one that may go badly.

    Args:
        config: the base configuration; each condition (w/d, g) of `conditions`
            (default: the configuration's own) is checked at its values.
        trials: trials per condition.
        device: 'cpu', 'cuda', 'cuda:k' or 'auto' (estimated as the CPU).
        workers: CPU worker processes running trials at once.
        batch: trials per launch (default: 1 on the CPU; on CUDA all, at most
            hopper.sweep.plan.launch_slots at once).

    Raises ConfigError (one line) when, at some condition:
      - a free particle falls farther in one step than the engine's blow-up test
        allows (half a radius, half the skin), so every trial would stop as
        unstable at its first step;
      - tol is below what conjugate gradients can reach in the precision;
      - the trials that run at once need more memory than the device has;
      - the pile cannot settle within the settling budget (every trial would
        end as a timeout before its exit opens);
      - one trial would take at least a year even at OPTIMISM x the measured
        speed, or typically more than a century.
    """
    if conditions is None:
        conditions = [(config.scene.w_over_d, config.physics.g)]
    cuda = device.startswith("cuda")
    total_trials = trials * len(conditions)
    n_workers = min(max(1, workers), total_trials)
    if cuda:
        from hopper.sweep.plan import launch_slots

        at_once = min(batch or launch_slots(config.scene.n_particles), total_trials)
    else:
        at_once = n_workers * min(batch or 1, -(-total_trials // n_workers))
    _check_first_step(config, conditions)
    warnings = _check_solver(config)
    _check_memory(config, at_once, device)
    warning = _check_durations(config, conditions, trials, device, at_once if cuda else n_workers, n_workers)
    return warnings + ([warning] if warning else [])


def _check_first_step(config: SimConfig, conditions: Sequence[tuple[float, float]]) -> None:
    """Refuse a condition whose free particle falls past the blow-up test in one step."""
    n = config.numerics
    step_limit = min(0.5, 0.5 * n.skin)  # the smallest disk's R/2 (R <= <R> = 1) or skin/2
    for w, g in conditions:
        v = free_fall_speed(config.with_condition(w, g))
        if v * n.dt >= step_limit:
            raise ConfigError(
                f"g = {g:g} with dt = {n.dt:g}: a free particle falls {v * n.dt:.3g} <R> in one step, past the "
                f"{step_limit:g} <R> (half the smallest radius or half the neighbour-list skin) at which the engine "
                f"stops a trial as unstable, so every trial would stop at its first step; use g * dt below "
                f"{step_limit * config.physics.c / config.physics.rho:.3g}"
            )


def _check_solver(config: SimConfig) -> list[str]:
    """Warn past the explicit stability limit; refuse a tol CG cannot reach."""
    n = config.numerics
    warnings = []
    from hopper.engine import explicit_dt_limit

    limit = explicit_dt_limit(config)
    if n.dt > limit:
        warnings.append(
            f"dt = {n.dt:g} is past {n.integrator}'s linear stability limit {limit:.3g} for the stiffest contact "
            "(a small disk on a wall); runs may chatter or stop as unstable"
        )
    if n.solver == "exact" or n.integrator == "implicit":
        eps = 2.0**-52 if n.precision == "float64" else 2.0**-23
        if n.tol < 8 * eps:
            raise ConfigError(
                f"tol = {n.tol:g} is below what conjugate gradients can reach in {n.precision} (relative residuals "
                f"bottom out near the machine epsilon {eps:.2g}): every solve would run to max_cg_iter and end "
                f"unconverged; use a tol of at least {8 * eps:.2g}"
            )
    return warnings


def _check_memory(config: SimConfig, at_once: int, device: str) -> None:
    """Refuse trials run at once that need more memory than the device has."""
    n, s = config.numerics, config.scene
    need = at_once * s.n_particles * BYTES_PER_PARTICLE[n.precision]
    memory = _machine_memory(device)
    if memory is not None and need > memory[0]:
        raise ConfigError(
            f"{at_once} trial(s) of {s.n_particles:,} particles at once need at least {need / 1e9:.3g} GB "
            f"({BYTES_PER_PARTICLE[n.precision]} bytes a particle), more than {memory[1]} ({memory[0] / 1e9:.3g} GB); "
            "use fewer particles, or fewer trials at once (--batch, --workers)"
        )


def _check_durations(config: SimConfig, conditions: Sequence[tuple[float, float]], trials: int, device: str,
                     parallel: int, n_workers: int) -> str | None:  # fmt: skip
    """Refuse a condition whose pile cannot settle in its budget, or whose one
    trial would take a year or more; warn (the returned line) of a long run.
    parallel: the trials that run at once (CUDA) or the CPU workers."""
    n, s = config.numerics, config.scene
    total_trials = trials * len(conditions)
    total_seconds, slowest = 0.0, None
    for w, g in conditions:
        cfg = config.with_condition(w, g)
        v = free_fall_speed(cfg)
        height = pile_height(cfg)
        fall = max(height, 1.0) / v  # simulated time for a free particle to fall the pile's height
        settle_budget = cfg.protocol.resolved_max_settle_time(g)
        if SETTLE_FALLS * fall > settle_budget:
            raise ConfigError(
                f"at g = {g:g}, w/d = {w:g}: a pile of {s.n_particles:,} particles stands {height:.3g} <R> high and "
                f"settles at about the free-fall speed g = {v:.3g} <R> per unit time, taking at least "
                f"~{SETTLE_FALLS * fall:.2g} time units, longer than the settling budget max_settle_time = "
                f"{settle_budget:.3g}: every trial would end as a timeout before its exit opened; use fewer "
                "particles or a wider hopper (half_width), or raise protocol.max_settle_time"
            )
        single = particle_steps_per_second(cfg, device, 1)
        lower = s.n_particles * trial_steps(cfg, LOWER_FALLS) / (OPTIMISM * single)
        typical = s.n_particles * trial_steps(cfg, TYPICAL_FALLS) / single
        if lower > REFUSE_LOWER_SECONDS or typical > REFUSE_TYPICAL_SECONDS:
            raise ConfigError(
                f"at g = {g:g}, w/d = {w:g}: one trial of {s.n_particles:,} particles would take ~{_duration(typical)} "
                f"(at least {_duration(lower)} at {OPTIMISM:g}x the measured speed): a pile {height:.3g} <R> high "
                f"settles and flows at about the free-fall speed g = {v:.3g} <R> per unit time, "
                f"~{trial_steps(cfg, TYPICAL_FALLS):.2g} steps of dt = {n.dt:g}; raise g or dt (--integrator implicit "
                "takes large steps), or use fewer particles"
            )
        rate = particle_steps_per_second(cfg, device, parallel)
        seconds = trials * s.n_particles * trial_steps(cfg, TYPICAL_FALLS) / rate
        total_seconds += seconds
        if slowest is None or seconds > slowest[0]:
            slowest = (seconds, w, g, height)
    if total_seconds > WARN_SECONDS and slowest is not None:
        _, w, g, height = slowest
        where = "the GPU" if device.startswith("cuda") else f"{n_workers} CPU worker(s)"
        return (
            f"expected cost ~{_duration(total_seconds)} on {where} for {total_trials:,} trial(s) of "
            f"{s.n_particles:,} particles (~{trial_steps(config.with_condition(w, g), TYPICAL_FALLS):.2g} steps a trial "
            f"at g = {g:g}: a pile {height:.3g} <R> high settles and flows at about the free-fall speed; "
            "speeds measured in BENCHMARKS.md)"
        )
    return None
