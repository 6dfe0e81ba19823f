"""Frozen configuration of a simulation: scene, physics, numerics, protocol; presets.

Units throughout (docs/design.md#model): F0 = b = c = rho = 1, mean radius <R> = 1, so the
mean diameter d = 2 and time is measured in b<R>/F0.  An isolated particle falls at
speed g.

Every field is validated by :func:`validate`, which raises :class:`ConfigError`
with one line that names the field, so the CLI can print it and exit non-zero.
"""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass, field, fields, replace
from typing import Any

MEAN_DIAMETER = 2.0  # d = 2 <R>, <R> = 1


class ConfigError(ValueError):
    """A configuration value is out of range or unknown (one-line message)."""


@dataclass(frozen=True)
class Scene:
    """Geometry and particle population of one hopper (docs/design.md#scene)."""

    n_particles: int = 800
    w_over_d: float = 1.6
    """Exit width w in mean diameters d = 2<R>."""
    wall_angle_deg: float = 34.0
    """Angle of the slanted walls from the horizontal (paper: 34 degrees)."""
    half_width: float | None = None
    """X: vertical side walls at x = +-X above the wedge, or None: the slanted walls
    rise without side walls, as in the 2017 code that made the paper's data (its
    `narrow` option off).  Side walls confine a tall pile: with X = 30 an 800-particle
    pile stands ~60 <R> high and clogs much later in the drain (docs/model.md)."""
    polydispersity: float = 0.1
    """Standard deviation of R / <R>; radii Gaussian, clipped at +-clip_sigma."""
    clip_sigma: float = 3.0
    fill: str = "rows"
    """How the pile starts: 'rows', loose rows that overlap nothing (hopper/scene.py
    place_in_rows); 'weeks2017', the 2017 code's rows (x pitch 2 + U(-1, 1), rows 1.8
    apart, y jitter U(-1, 1), starting at y = 1), which overlap, and under which the
    temporary floor flings the lowest particles up before the pile settles."""
    outlet_walls: bool = True
    """Vertical walls x = +-w/2 below the exit (an exit channel), as the 2017 code
    always has (its `nooutlet` keyword only changes a clamp); False: an open bottom."""

    @property
    def exit_half_width(self) -> float:
        """w/2 in units of <R> (d = 2)."""
        return 0.5 * self.w_over_d * MEAN_DIAMETER


@dataclass(frozen=True)
class Physics:
    """Force law constants (docs/design.md#model)."""

    g: float = 1e-2
    """Gravity g/F0 (gravity force rho g R_i^2)."""
    F0: float = 1.0
    b: float = 1.0
    c: float = 1.0
    rho: float = 1.0
    wall_law: str = "linear"
    """'linear': F0 (1 - d/R_i) (the wall is a particle of radius 0, the paper);
    'inverse': F0 (1/d - 1/R_i) with d >= 0.01 (the 2017 reference code)."""
    coupling_range: float = 1.0
    """Viscous coupling between pairs closer than coupling_range (R_i + R_j); the
    paper couples overlapping pairs (1.0), the 2017 code within 1.1."""
    pair_list: str = "continuous"
    """Which pairs interact (contact force and viscous coupling).
    'continuous': every pair closer than coupling_range (R_i + R_j) at each force
    evaluation (the paper's equations).  'weeks2017': the pairs that were closer
    than coupling_range (R_i + R_j) when the 2017 code last refreshed its contact
    list: at a step's start, once the distance fallen g t since the last refresh
    exceeds 0.02 <R>, or since the last rebuild of its candidate list exceeds
    0.2 <R> while flowing (0.002 while settling), and at the step after a removal
    (docs/model.md)."""


@dataclass(frozen=True)
class Numerics:
    """How the equations are integrated (docs/design.md#numerics)."""

    dt: float = 0.1
    integrator: str = "rk4"
    """'euler' (1 stage), 'heun' (RK2, 2 stages), 'rk4' (the paper's), or
    'implicit': linearly implicit Euler, (C + bL + dt K) dx = dt F, one force
    evaluation and one SPD solve per step, stable for large dt (first order; the
    velocity solve is implied, so `solver` does not apply)."""
    solver: str = "exact"
    """'exact': (C + bL) v = F by conjugate gradients to `tol` (the paper's model);
    'lagged': one Jacobi sweep with neighbours' velocities from the previous stage
    (the 2017 reference code)."""
    lagged_start: str = "last_stage"
    """Neighbours' velocities in the first RK stage of the lagged solver:
    'last_stage': the previous step's last stage; 'step_mean': the previous step's
    mean velocity sum_s b_s k_s (the 2017 code: its stored velocity)."""
    tol: float = 1e-8
    """Relative residual |F - A v| <= tol |F| per trial for the exact solver."""
    max_cg_iter: int = 200
    precision: str = "float64"
    skin: float = 0.5
    """Verlet skin of the neighbour list, in <R>."""


@dataclass(frozen=True)
class Protocol:
    """Fill, settle, open, and end criteria (docs/design.md#protocol)."""

    floor_y: float = 0.5
    """Temporary floor holding the pile while it settles."""
    settle_speed: float = 0.01
    """Open the exit once max |v_y| / g < settle_speed."""
    clog_speed: float = 1e-10
    """Clogged once max speed / g over particles above the exit < clog_speed.
    float32 cannot resolve speeds below ~2^-18 (1/(2 dt) + 1/4) (its coordinates
    near y = 32-64 move in steps of 2^-18 <R>), so validate() refuses float32 with a
    clog_speed g under that floor, which includes the paper's 1e-10
    (docs/numerics.md)."""
    clog_component: str = "speed"
    """'speed': |v| (paper), where v is the larger of the step's mean velocity and
    its last stage's (so that a spurious fixed point of an unstable step is not
    taken for rest); 'vy': |v_y| of the step's mean velocity (the 2017 code, for
    the clog and the settle test alike)."""
    clog_test: str = "threshold"
    """How a clog is recognised: 'threshold', max metric / g < clog_speed at a check;
    'certified', that or, earlier, the certificate of kernels/clog_certificate.py
    (the metric fell geometrically, at one rate, below 1e-6, and no particle can
    still exit or move by 1e-3 of its radius): the same outcome, N and arch, the
    last three to four decades of the decay sooner (docs/design.md#certified-clogs).  The presets, and so every
    new run of the CLI and the API, use 'certified'; this default is for
    configurations recorded before the field existed, which used the threshold."""
    check_every: float | None = None
    """Distance fallen g t [<R>] between the tests for settling, clogging and
    draining and the removal of particles below removal_y.  None: after every
    step.  The 2017 code makes them only when it saves a frame, every
    `overflowmax` = 0.4 by default (its first frame after its first step)."""
    removal_y: float = -10.0
    """Particles below this height leave the computation (five diameters down)."""
    initial_state: str | None = None
    """A given start state for every trial instead of the seeded fill (positions,
    radii and velocities, encoded exactly: hopper/initial.py), or None."""
    start_opened: bool = False
    """Start with the exit open (no floor, no settling): a given state that has
    settled already, or the flowing phase of a comparison."""
    max_time: float | None = None
    """Budget of simulated time after opening; None: 1e4 / g.  Past it: timeout."""
    max_settle_time: float | None = None
    """Budget for settling; None: 1e4 / g.  Past it: timeout."""

    def resolved_max_time(self, g: float) -> float:
        return self.max_time if self.max_time is not None else 1e4 / g

    def resolved_max_settle_time(self, g: float) -> float:
        return self.max_settle_time if self.max_settle_time is not None else 1e4 / g


@dataclass(frozen=True)
class Tuning:
    """How fast the engine runs, never what it computes: every value gives the same
    trials to the last bit (tests/test_engine.py), so archives compare and append
    across them (hopper/archive.py ignores this section) and record them in each
    append's provenance."""

    chunk_reach: float = 0.3
    """A chunk of steps between neighbour-list rebuilds is sized so that the fastest
    particle of the last chunk would cover this fraction of the skin in it: a list
    goes stale at skin/2, and a stale chunk is rolled back and redone 4x shorter.
    Fewer rebuilds against more roll-backs; 0.3 is the fastest value measured on an
    H100 with a margin below the roll-back cliff (BENCHMARKS.md, "Optimisations
    tried"; `hopper bench trials` counts rebuilds and roll-backs in real trials)."""
    max_chunk_steps: int = 400
    """Most steps between two neighbour-list rebuilds."""
    alternate_sweeps: bool = True
    """Whether the lagged solver's RK stages walk the particles in alternating
    directions (stage s of a step from the last particle when s is odd): a stage
    then begins with the particles whose data the stage before touched last, which
    may still sit in the GPU's L2 cache (a stage streams ~150 MB at 1024 x 800, the
    L2 holds 50 MB).  Each particle's arithmetic is the same either way; only the
    order in which threads take particles changes (measured gain: BENCHMARKS.md,
    "Optimisations tried")."""
    compact_fraction: float = 0.25
    """When no more than this fraction of a batch's trials still run (and at least
    compact_min_trials slots would be freed), the batch is compacted to its running
    trials (Simulation.compact): a launch then spans only them, and the ended
    trials' slots stop costing threads.  0 turns it off (it never stops refilled
    slots)."""
    compact_min_trials: int = 8
    """The slots a compaction must free; while trials wait for a slot
    (Simulation's `slots`), the fewest free slots that take the next trials."""
    refill_fraction: float = 0.0625
    """While trials wait for a slot, the freed slots take the next trials once
    this fraction of the slots (and at least compact_min_trials) are free, or
    every waiting trial could start: each refill rebuilds the state through a
    checkpoint (every running trial to the host and back), so refills are
    spaced, and a launch a few percent short of full runs about as fast (the
    throughput plateaus: docs/gpu.md, "Batching")."""


TUNING_SECTION = "tuning"
"""The section of SimConfig that no result depends on."""


@dataclass(frozen=True)
class SimConfig:
    """Everything that determines a trial, apart from its seed."""

    scene: Scene = field(default_factory=Scene)
    physics: Physics = field(default_factory=Physics)
    numerics: Numerics = field(default_factory=Numerics)
    protocol: Protocol = field(default_factory=Protocol)
    preset: str = "paper"
    tuning: Tuning = field(default_factory=Tuning)
    """Speed only; archives made before it existed lack it and load with the defaults."""

    # -- (de)serialisation ------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), sort_keys=True)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "SimConfig":
        def build(klass, sub):
            names = {f.name for f in fields(klass)}
            unknown = set(sub) - names
            if unknown:
                raise ConfigError(f"unknown {klass.__name__} field(s): {', '.join(sorted(unknown))}")
            return klass(**sub)

        return cls(
            scene=build(Scene, d.get("scene", {})),
            physics=build(Physics, d.get("physics", {})),
            numerics=build(Numerics, d.get("numerics", {})),
            protocol=build(Protocol, d.get("protocol", {})),
            preset=d.get("preset", "paper"),
            tuning=build(Tuning, d.get("tuning", {})),
        )

    @classmethod
    def from_json(cls, s: str) -> "SimConfig":
        return cls.from_dict(json.loads(s))

    def with_condition(self, w_over_d: float | None = None, g: float | None = None) -> "SimConfig":
        scene = self.scene if w_over_d is None else replace(self.scene, w_over_d=w_over_d)
        physics = self.physics if g is None else replace(self.physics, g=g)
        return replace(self, scene=scene, physics=physics)


INTEGRATORS = ("euler", "heun", "rk4", "implicit")
SOLVERS = ("exact", "lagged")
PRECISIONS = ("float64", "float32")
WALL_LAWS = ("linear", "inverse")
PAIR_LISTS = ("continuous", "weeks2017")
FILLS = ("rows", "weeks2017")
LAGGED_STARTS = ("last_stage", "step_mean")
CLOG_COMPONENTS = ("speed", "vy")
CLOG_TESTS = ("threshold", "certified")


WEEKS2017_WALL_ANGLE = 34.0 * 3.14159265 / math.pi
"""The 2017 code's 34 degrees: it converts to radians with pi ~ 3.14159265, so its
walls stand at 33.99999996 degrees (sines and cosines 1e-9 off, which its
trajectories keep)."""


def preset(name: str) -> SimConfig:
    """Named model variants on the same code path.

    - ``paper``: the model as the paper's Simulation Methods state it, in the
      hopper the paper simulated: the 2017 code's (no side walls, an exit channel).
    - ``weeks2017``: the group's 2017 reference code, hopperbub16 (docs/model.md
      lists each detail and the test that pins it): lagged Jacobi velocities
      started from the step's mean velocity, pairs within 1.1 (R_i + R_j) from a
      contact list refreshed on the code's schedule, inverse wall law, |v_y| clog
      and settle tests made every 0.4 of distance fallen, the code's overlapping
      initial rows, slanted walls without side walls, an exit channel below the exit.
    """
    if name == "paper":
        return SimConfig(protocol=Protocol(clog_test="certified"), preset="paper")
    if name == "weeks2017":
        return SimConfig(
            scene=Scene(half_width=None, outlet_walls=True, wall_angle_deg=WEEKS2017_WALL_ANGLE, fill="weeks2017"),
            physics=Physics(wall_law="inverse", coupling_range=1.1, pair_list="weeks2017"),
            numerics=Numerics(solver="lagged", lagged_start="step_mean"),
            protocol=Protocol(clog_component="vy", check_every=0.4, clog_test="certified"),
            preset="weeks2017",
        )
    raise ConfigError(f"unknown preset {name!r}; choose one of: paper, weeks2017")


PRESETS = ("paper", "weeks2017")


def _finite_positive(name: str, value: float) -> None:
    if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
        raise ConfigError(f"{name} must be a positive number, got {value!r}")


_TYPE_CHECKS = {
    "int": ("an integer", lambda v: isinstance(v, int) and not isinstance(v, bool)),
    "float": ("a number", lambda v: isinstance(v, (int, float)) and not isinstance(v, bool)),
    "float | None": ("a number or None", lambda v: v is None or (isinstance(v, (int, float)) and not isinstance(v, bool))),
    "str": ("a string", lambda v: isinstance(v, str)),
    "str | None": ("a string or None", lambda v: v is None or isinstance(v, str)),
    "bool": ("true or false", lambda v: isinstance(v, bool)),
}


def _check_types(cfg: SimConfig) -> None:
    """Every field has its declared type (so that a wrong type is a ConfigError,
    not a TypeError or a silently truthy string)."""
    for section in ("scene", "physics", "numerics", "protocol", TUNING_SECTION):
        obj = getattr(cfg, section)
        for f in fields(obj):
            check = _TYPE_CHECKS.get(str(f.type))
            value = getattr(obj, f.name)
            if check is not None and not check[1](value):
                raise ConfigError(f"{section}.{f.name} must be {check[0]}, got {value!r}")


def validate(cfg: SimConfig) -> SimConfig:
    """Check every field; return cfg unchanged or raise ConfigError (one line)."""
    _check_types(cfg)
    _validate_scene(cfg.scene)
    _validate_physics(cfg.physics)
    _validate_numerics(cfg.numerics)
    _validate_protocol(cfg)
    _validate_tuning(cfg.tuning)
    if cfg.preset not in PRESETS:
        raise ConfigError(f"unknown preset {cfg.preset!r}; choose one of: {', '.join(PRESETS)}")
    return cfg


def _validate_scene(s: Scene) -> None:
    if not isinstance(s.n_particles, int) or isinstance(s.n_particles, bool) or s.n_particles < 1:
        raise ConfigError(f"particles must be a positive integer, got {s.n_particles!r}")
    if s.n_particles > 10_000_000:
        raise ConfigError(f"particles must be at most 10,000,000, got {s.n_particles}")
    _finite_positive("w/d", s.w_over_d)
    if not (0.0 < s.wall_angle_deg < 90.0):
        raise ConfigError(f"wall angle must lie strictly between 0 and 90 degrees, got {s.wall_angle_deg!r}")
    if s.half_width is not None:
        _finite_positive("half width X", s.half_width)
        if s.half_width <= s.exit_half_width + 1.0:
            raise ConfigError(
                f"half width X = {s.half_width} must exceed the exit half-width w/2 = {s.exit_half_width} by more than 1"
            )
    if s.fill not in FILLS:
        raise ConfigError(f"unknown fill {s.fill!r}; choose one of: {', '.join(FILLS)}")
    if not (0.0 <= s.polydispersity < 0.3):
        raise ConfigError(f"polydispersity must lie in [0, 0.3), got {s.polydispersity!r}")
    if not (0.0 < s.clip_sigma <= 5.0):
        raise ConfigError(f"clip_sigma must lie in (0, 5], got {s.clip_sigma!r}")
    if s.polydispersity * s.clip_sigma >= 0.9:
        raise ConfigError("polydispersity * clip_sigma must stay below 0.9 (radii must be positive)")


def _validate_physics(p: Physics) -> None:
    for name in ("g", "F0", "c", "rho"):
        _finite_positive(name, getattr(p, name))
    if not (math.isfinite(p.b) and p.b >= 0):  # b = 0: drag only; C + bL = C (c R^2 > 0) stays SPD
        raise ConfigError(f"b must be a non-negative number, got {p.b!r}")
    if p.wall_law not in WALL_LAWS:
        raise ConfigError(f"unknown wall law {p.wall_law!r}; choose one of: {', '.join(WALL_LAWS)}")
    if not (1.0 <= p.coupling_range <= 1.5):
        raise ConfigError(f"coupling_range must lie in [1, 1.5], got {p.coupling_range!r}")
    if p.pair_list not in PAIR_LISTS:
        raise ConfigError(f"unknown pair list {p.pair_list!r}; choose one of: {', '.join(PAIR_LISTS)}")


def _validate_numerics(n: Numerics) -> None:
    _finite_positive("dt", n.dt)
    if n.lagged_start not in LAGGED_STARTS:
        raise ConfigError(f"unknown lagged start {n.lagged_start!r}; choose one of: {', '.join(LAGGED_STARTS)}")
    if n.integrator not in INTEGRATORS:
        raise ConfigError(f"unknown integrator {n.integrator!r}; choose one of: {', '.join(INTEGRATORS)}")
    if n.solver not in SOLVERS:
        raise ConfigError(f"unknown solver {n.solver!r}; choose one of: {', '.join(SOLVERS)}")
    if n.precision not in PRECISIONS:
        raise ConfigError(f"unknown precision {n.precision!r}; choose one of: {', '.join(PRECISIONS)}")
    if not (0.0 < n.tol < 1.0):
        raise ConfigError(f"tol must lie in (0, 1), got {n.tol!r}")
    if not (isinstance(n.max_cg_iter, int) and n.max_cg_iter >= 1):
        raise ConfigError(f"max_cg_iter must be a positive integer, got {n.max_cg_iter!r}")
    _finite_positive("skin", n.skin)


def _validate_protocol(cfg: SimConfig) -> None:
    s, p, n, pr = cfg.scene, cfg.physics, cfg.numerics, cfg.protocol
    if pr.clog_component not in CLOG_COMPONENTS:
        raise ConfigError(f"unknown clog component {pr.clog_component!r}; choose one of: speed, vy")
    if pr.clog_test not in CLOG_TESTS:
        raise ConfigError(f"unknown clog test {pr.clog_test!r}; choose one of: {', '.join(CLOG_TESTS)}")
    _finite_positive("settle_speed", pr.settle_speed)
    _finite_positive("clog_speed", pr.clog_speed)
    if n.precision == "float32":
        # float32 keeps 24 bits: a coordinate y in [32, 64) (a paper-scale pile) moves
        # in steps of ulp = 2^-18 <R>, so a particle slower than ulp / (2 dt) stops
        # moving, and rounded forces leave speeds of ~ulp / 4 per unit time even at
        # rest.  Measured (docs/numerics.md): max|v|/g stalls at 1.1e-4 (g = 0.05,
        # dt = 0.1, 40 particles), 1e6 times above the paper's 1e-10.
        ulp = 2.0**-18
        floor = ulp * (0.5 / n.dt + 0.25)
        if pr.clog_speed * p.g < floor:
            raise ConfigError(
                f"float32 cannot reach the clog criterion max speed/g < {pr.clog_speed:g} at g = {p.g:g}, dt = {n.dt:g}: "
                f"float32 coordinates near y = 32-64 move in steps of {ulp:.1e}, so speeds stall near {floor:.1e} "
                f"(max speed/g ~ {floor / p.g:.1e}; measured in docs/numerics.md) and a clog would never be detected; "
                f"use --precision float64, or a clog_speed of at least {floor / p.g:.1e}"
            )
    if pr.check_every is not None:
        _finite_positive("check_every", pr.check_every)
    if pr.initial_state is not None:
        from hopper.initial import InitialState

        state = InitialState.decode(pr.initial_state)
        if state.n_particles != s.n_particles:
            raise ConfigError(f"the initial state holds {state.n_particles} particles, the scene {s.n_particles}")
    if pr.max_time is not None:
        _finite_positive("max-time", pr.max_time)
    if pr.max_settle_time is not None:
        _finite_positive("max-settle-time", pr.max_settle_time)
    if not (-math.inf < pr.removal_y < 0):
        raise ConfigError(f"removal_y must be a finite height below the exit (negative), got {pr.removal_y!r}")
    if not (0.0 < pr.floor_y < 5.0):
        raise ConfigError(f"floor_y must lie in (0, 5), got {pr.floor_y!r}")


def _validate_tuning(t: Tuning) -> None:
    if not (math.isfinite(t.chunk_reach) and 0 < t.chunk_reach <= 2):
        raise ConfigError(f"tuning.chunk_reach must lie in (0, 2], got {t.chunk_reach!r}")
    if t.max_chunk_steps < 1:
        raise ConfigError(f"tuning.max_chunk_steps must be a positive integer, got {t.max_chunk_steps!r}")
    if not (0.0 <= t.compact_fraction <= 1.0):
        raise ConfigError(f"tuning.compact_fraction must lie in [0, 1], got {t.compact_fraction!r}")
    if t.compact_min_trials < 1:
        raise ConfigError(f"tuning.compact_min_trials must be a positive integer, got {t.compact_min_trials!r}")
    if not (0.0 <= t.refill_fraction <= 1.0):
        raise ConfigError(f"tuning.refill_fraction must lie in [0, 1], got {t.refill_fraction!r}")
