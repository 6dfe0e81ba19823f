"""`hopper bench peers`: hopper beside jax-md and LAMMPS on the same pile, on the CPU.

The model all three engines integrate is the drag-only Durian model (b = 0):

    c R_i^2 dx_i/dt = F_i,
    F_i = sum_j F0 (1 - r_ij/(R_i + R_j)) r_hat_ji - rho g R_i^2 y_hat       (r_ij < R_i + R_j)

(docs/model.md with b = 0).  The viscous coupling b (v_j - v_i) of the Durian model
has no counterpart in either peer (both integrate x' = F_i / gamma_i with a
per-particle friction), so the comparison sets b = 0; hopper's lagged solver is
then exact (v_i = F_i / (c R_i^2), no Jacobi lag: the sum over neighbours'
velocities is multiplied by b).

The pile: the dense pile of `hopper bench speed` (hopper/bench.py dense_pile: rows
one mean diameter apart, triangular stacking, radii of the paper's distribution,
polydispersity 0.1, <R> = 1), lifted LIFT <R> above the exit and with the side walls
moved out to +-WALL_X, so that no wall is within reach: the pile relaxes its
overlaps in free space, under gravity.  The walls stay out because LAMMPS has no
wall with the paper's law F0 (1 - d/R_i) (its wall fixes take one cut-off for all
particles), and the contact law is where the time goes.

The engines:
- hopper: the `lagged` solver with its Euler, Heun and RK4 integrators (Warp, CPU,
  one thread), through the engine's real loop (hopper/engine/loop.py).
- jax-md: `energy.soft_sphere_neighbor_list` with alpha = 2, sigma_i = 2 R_i and
  epsilon_i = 2 F0 R_i (combined as (p_i + p_j)/2: sigma_ij = R_i + R_j,
  epsilon_ij = F0 sigma_ij, so -dU/dr = F0 (1 - r/sigma_ij)), gravity as the energy
  rho g R_i^2 y_i, forces by autodiff, lists in its default format for soft spheres
  (OrderedSparse).  Two steppers, both forward Euler x += dt F_i / (c R_i^2):
  'euler', written over jax-md's force and shift functions, and 'brownian', its own
  overdamped integrator `simulate.brownian` at kT = 0 with mass_i = c R_i^2 and
  gamma = 1, which still draws (and multiplies by 0) a Gaussian at every step.
  float64, one XLA CPU thread, the whole loop in one jitted `lax.fori_loop`.
- LAMMPS: `pair_style lepton/sphere` with U = F0 s/2 (1 - r/s)^2 step(s - r),
  s = radi + radj (its only pair style that takes a law in the per-atom radii),
  `fix setforce` with atom-style variables turning F_i into the velocity
  F_i / (c R_i^2) - (rho g / c) y_hat, and `fix brownian` with `rng none` and
  gamma_t = 1: x += dt f, forward Euler of the overdamped equation, exactly.
  (`fix viscous` with a small mass would integrate m x'' = F - gamma x', whose
  inertial relaxation adds an error of order m/gamma and a stability limit
  dt < 2 m/gamma: not the overdamped model.)  One MPI rank, no OpenMP.

Every engine uses the same skin (0.5 <R>: lists rebuilt once a particle moved
skin/2).  The figure of merit is force evaluations per particle per second:
N x steps x stages / wall seconds of the timed steps (each engine's whole step:
neighbour lists, integrator and bookkeeping included; hopper's step also tests the
walls, and its lagged sweep gathers the neighbours' velocities that b = 0 then
multiplies by 0).  Accuracy: each engine integrates the same relaxation for the
same simulated time at several dt; the error is the largest distance of a
particle from a reference, hopper's RK4 at a small dt, whose own error is
estimated as its distance to RK4 at twice that dt.  RK4 converges only at about
second order here (the contact force's derivative jumps where a contact opens,
and the expanding pile opens many), so the reference dt is small.
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import importlib.metadata
import json
import math
import os
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Callable

import numpy as np

from hopper.config import SimConfig, preset

PEERS = ("jax-md", "lammps")
LIFT = 20.0
"""[<R>] the pile is lifted this far above where `hopper bench speed` builds it."""
WALL_X = 60.0
"""[<R>] side walls of the peers' scene (the pile is built with X = 30)."""
STAGES = {"euler": 1, "heun": 2, "rk4": 4}


@dataclass(frozen=True)
class Pile:
    """One configuration and the model's constants (units of hopper/config.py).

    positions: (N, 2) float64 [<R>]; radii: (N,) float64 [<R>]."""

    positions: np.ndarray
    radii: np.ndarray
    g: float
    F0: float = 1.0
    c: float = 1.0
    rho: float = 1.0
    skin: float = 0.5

    @property
    def n(self) -> int:
        return len(self.radii)

    @property
    def friction(self) -> np.ndarray:
        """c R_i^2, (N,) [force / speed]."""
        return self.c * self.radii**2


def peer_pile(n_particles: int = 800, seed: int = 0, g: float = 1e-2) -> Pile:
    """The dense pile of `hopper bench speed` (N particles, seed), lifted LIFT <R>."""
    from hopper.bench import dense_pile, scaled_scene

    cfg = scaled_scene(preset("paper"), n_particles)
    positions, radii = dense_pile(cfg, seed)
    return Pile(positions + np.array([0.0, LIFT]), radii, g)


def pile_config(pile: Pile, integrator: str = "rk4", dt: float = 0.05) -> SimConfig:
    """hopper's configuration of the peers' model: b = 0, lagged solver, side walls at
    +-WALL_X (scaled with sqrt(N/800) as the pile), a trial that never ends (the
    exit never opens, the clog test never runs)."""
    base = preset("paper")
    return replace(
        base,
        scene=replace(base.scene, n_particles=pile.n, half_width=WALL_X * math.sqrt(pile.n / 800)),
        physics=replace(base.physics, g=pile.g, F0=pile.F0, b=0.0, c=pile.c, rho=pile.rho),
        numerics=replace(base.numerics, integrator=integrator, dt=dt, solver="lagged", skin=pile.skin),
        protocol=replace(base.protocol, settle_speed=1e-300, clog_speed=1.0),
    )


def reference_forces(pile: Pile, positions: np.ndarray | None = None) -> np.ndarray:
    """F_i (N, 2) [F0] by brute force over all pairs (float64, O(N^2)): the
    contact law and gravity of the module docstring."""
    x = pile.positions if positions is None else positions
    d = x[:, None, :] - x[None, :, :]
    dist = np.sqrt((d**2).sum(-1))
    s = pile.radii[:, None] + pile.radii[None, :]
    np.fill_diagonal(dist, np.inf)
    touching = dist < s
    scale = np.where(touching, pile.F0 * (1.0 / np.where(touching, dist, 1.0) - 1.0 / s), 0.0)
    force = (scale[..., None] * d).sum(1)
    force[:, 1] -= pile.rho * pile.g * pile.radii**2
    return force


# -- engines ----------------------------------------------------------------------


class HopperEngine:
    """hopper's engine (hopper/engine/) on one trial of the pile."""

    name = "hopper"
    methods = ("euler", "heun", "rk4")

    def __init__(self, pile: Pile, integrator: str = "rk4", dt: float = 0.05):
        from hopper.engine import TrialSpec

        self.pile, self.integrator, self.dt = pile, integrator, dt
        self.version = importlib.metadata.version("hopper") + " (warp " + importlib.metadata.version("warp-lang") + ")"
        self.config = pile_config(pile, integrator, dt)
        self.spec = TrialSpec(self.config.scene.w_over_d, pile.g, 0)
        self.sim = None
        self.start(pile.positions)

    def start(self, positions: np.ndarray) -> None:
        from hopper.engine import Simulation

        self.sim = Simulation(self.config, [self.spec], "cpu", initial=(positions[None], self.pile.radii[None]))

    def set_dt(self, dt: float) -> None:
        self.dt = dt
        self.config = pile_config(self.pile, self.integrator, dt)

    def advance(self, steps: int) -> None:
        self.sim.run(max_steps=steps, collect=False)

    def stable(self) -> bool:
        from hopper.kernels.trial_state import UNSTABLE

        return int(self.sim.state.trial_status.numpy()[0]) != UNSTABLE

    def positions(self) -> np.ndarray:
        return self.sim.state.x.numpy().astype(np.float64)

    def forces(self, positions: np.ndarray) -> np.ndarray:
        self.start(positions)
        return self.sim.force_and_diagonal()[0]


def _jax_single_thread() -> None:
    """One XLA CPU thread, as hopper's Warp launches and LAMMPS's one rank."""
    flags = os.environ.get("XLA_FLAGS", "")
    if "xla_cpu_multi_thread_eigen" not in flags:
        os.environ["XLA_FLAGS"] = (flags + " --xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1").strip()
    os.environ.setdefault("JAX_PLATFORMS", "cpu")


class JaxMDEngine:
    """jax-md's soft spheres on its neighbour lists (module docstring), stepped by

    - 'euler': x += dt F(x) / (c R^2), written over jax-md's force and shift
      functions (three lines, as jax-md's examples write their loops);
    - 'brownian': jax-md's own overdamped integrator, simulate.brownian, at kT = 0
      with mass_i = c R_i^2 and gamma = 1 — the same forward Euler, plus the
      Gaussian draw that it makes (and multiplies by 0) at every step.

    Both run the whole loop in one jitted lax.fori_loop, the lists in jax-md's
    default format for soft spheres (OrderedSparse: each pair once)."""

    name = "jax-md"
    methods = ("euler", "brownian")

    def __init__(self, pile: Pile, integrator: str = "euler", dt: float = 0.05):
        if integrator not in self.methods:
            raise ValueError(f"jax-md runs {' or '.join(self.methods)} (forward Euler), not {integrator!r}")
        _jax_single_thread()
        import jax
        import jax.numpy as jnp

        jax.config.update("jax_enable_x64", True)
        from jax_md import energy, quantity, simulate, space

        self.pile, self.integrator, self.dt = pile, integrator, dt
        self.version = f"{importlib.metadata.version('jax-md')} (jax {jax.__version__})"
        self.jax, self.jnp = jax, jnp
        displacement, shift = space.free()
        # free space; the cell list needs a box that holds the pile: shift the pile into it
        lo, hi = pile.positions.min(0), pile.positions.max(0)
        self.offset = 20.0 - lo
        box = jnp.asarray(hi - lo + 40.0)
        radii = jnp.asarray(pile.radii)
        neighbor_fn, pair_energy = energy.soft_sphere_neighbor_list(
            displacement, box, sigma=2.0 * radii, epsilon=2.0 * pile.F0 * radii, alpha=2.0, dr_threshold=pile.skin
        )
        weight = pile.rho * pile.g * radii**2

        def total_energy(R, neighbor, **kwargs):
            return pair_energy(R, neighbor=neighbor) + jnp.sum(weight * R[:, 1])

        self.neighbor_fn = neighbor_fn
        force = quantity.force(total_energy)
        self.force_fn = jax.jit(force)
        friction = jnp.asarray(pile.friction)
        init, apply = simulate.brownian(total_energy, shift, dt, kT=0.0, gamma=1.0)
        if integrator == "brownian":
            self._init = lambda R: init(jax.random.PRNGKey(0), R, mass=friction)
            self._position = lambda state: state.position
            step = lambda state, nbrs, dt: apply(state, neighbor=nbrs, dt=dt)  # noqa: E731
        else:
            self._init = lambda R: R
            self._position = lambda R: R
            step = lambda R, nbrs, dt: shift(R, dt * force(R, neighbor=nbrs) / friction[:, None])  # noqa: E731

        def loop(state, nbrs, steps, dt):
            def body(_, carry):
                state, nbrs = carry
                state = step(state, nbrs, dt)
                return state, nbrs.update(self._position(state))

            return jax.lax.fori_loop(0, steps, body, (state, nbrs))

        self._loop = jax.jit(loop)
        self._lists: dict = {}
        self.start(pile.positions)

    def start(self, positions: np.ndarray) -> None:
        """The state at `positions`.  Lists are allocated once per starting state and
        reused: a list allocated anew carries new static fields, which would make the
        jitted loop compile again (seconds) at every start."""
        R = self.jnp.asarray(positions + self.offset)
        key = hash(np.ascontiguousarray(positions).tobytes())
        if key not in self._lists:
            self._lists[key] = self.neighbor_fn.allocate(R)
        self.nbrs = self._lists[key]
        self.state = self._init(R)

    def set_dt(self, dt: float) -> None:
        self.dt = dt  # a traced argument of the jitted loop: no new compilation

    def advance(self, steps: int) -> None:
        state, nbrs = self._loop(self.state, self.nbrs, steps, self.dt)
        while bool(nbrs.did_buffer_overflow):  # lists outgrew their capacity: reallocate, redo
            self.nbrs = self.neighbor_fn.allocate(self._position(self.state))
            state, nbrs = self._loop(self.state, self.nbrs, steps, self.dt)
        self.jax.block_until_ready(state)
        self.state, self.nbrs = state, nbrs

    def stable(self) -> bool:
        return bool(np.isfinite(self.positions()).all())

    def positions(self) -> np.ndarray:
        return np.asarray(self._position(self.state)) - self.offset

    def forces(self, positions: np.ndarray) -> np.ndarray:
        R = self.jnp.asarray(positions + self.offset)
        return np.asarray(self.force_fn(R, neighbor=self.neighbor_fn.allocate(R)))


def _load_mpich() -> None:
    """The `lammps` wheel links libmpi.so.12 from the `mpich` wheel, which its loader
    does not find on its own (it sets LD_LIBRARY_PATH only for its `lmp` program):
    load it first, globally, so that liblammps resolves against it."""
    import ctypes

    try:
        files = importlib.metadata.files("mpich") or []
    except importlib.metadata.PackageNotFoundError:
        return
    for f in files:
        if f.name.startswith("libmpi.so."):
            ctypes.CDLL(str(f.locate()), mode=ctypes.RTLD_GLOBAL)
            return


class LammpsEngine:
    """LAMMPS: lepton/sphere contact law, setforce mobility, fix brownian (module docstring)."""

    name = "lammps"
    methods = ("euler",)

    def __init__(self, pile: Pile, integrator: str = "euler", dt: float = 0.05):
        if integrator != "euler":
            raise ValueError("LAMMPS's overdamped integrator (fix brownian) is forward Euler")
        _load_mpich()
        import lammps

        self.pile, self.integrator, self.dt = pile, integrator, dt
        lmp = lammps.lammps(cmdargs=["-log", "none", "-screen", "none", "-nocite"])
        self.lmp = lmp
        self.version = f"{lmp.version()} ({importlib.metadata.version('lammps')} wheel)"
        p = pile
        lo, hi = p.positions.min(0) - 60.0, p.positions.max(0) + 60.0
        law = f"{float(p.F0)!r}*(radi+radj)/2*(1-r/(radi+radj))^2*step(radi+radj-r)"
        lmp.commands_string(f"""
            units lj
            dimension 2
            boundary f f p
            atom_style sphere
            atom_modify map array
            region box block {lo[0]:.17g} {hi[0]:.17g} {lo[1]:.17g} {hi[1]:.17g} -0.5 0.5
            create_box 1 box
            pair_style lepton/sphere {float(2.0 * p.radii.max())!r}
            pair_coeff * * "{law}"
            neighbor {float(p.skin)!r} bin
            neigh_modify every 1 delay 0 check yes
            thermo 0
        """)  # fmt: skip
        n = p.n
        x = np.zeros((n, 3))
        x[:, :2] = p.positions
        lmp.create_atoms(n, list(range(1, n + 1)), [1] * n, x.ravel().tolist())
        self._scatter("radius", p.radii)
        lmp.commands_string(f"""
            variable vx atom fx/({float(p.c)!r}*radius^2)
            variable vy atom fy/({float(p.c)!r}*radius^2)-{float(p.rho * p.g / p.c)!r}
            fix mobility all setforce v_vx v_vy 0.0
            fix overdamped all brownian 1.0 1 rng none gamma_t 1.0
            timestep {float(dt)!r}
        """)  # fmt: skip
        self.start(pile.positions)

    def _scatter(self, name: str, values: np.ndarray) -> None:
        import ctypes

        values = np.ascontiguousarray(values, dtype=np.float64)
        count = 1 if values.ndim == 1 else values.shape[1]
        self.lmp.scatter_atoms(name, 1, count, values.ctypes.data_as(ctypes.POINTER(ctypes.c_double)))

    def _gather(self, name: str, count: int) -> np.ndarray:
        return np.array(self.lmp.gather_atoms(name, 1, count)).reshape(self.pile.n, count)

    def start(self, positions: np.ndarray) -> None:
        x = np.zeros((self.pile.n, 3))
        x[:, :2] = positions
        self._scatter("x", x)
        self._setup = True

    def set_dt(self, dt: float) -> None:
        self.dt = dt
        self.lmp.command(f"timestep {float(dt)!r}")

    def advance(self, steps: int) -> None:
        # the first run after start() sets up (lists, forces at the start); later ones continue
        self.lmp.command(f"run {steps}" + ("" if self._setup else " pre no post no"))
        self._setup = False

    def stable(self) -> bool:
        return bool(np.isfinite(self.positions()).all())

    def positions(self) -> np.ndarray:
        return self._gather("x", 3)[:, :2]

    def forces(self, positions: np.ndarray) -> np.ndarray:
        """F_i = c R_i^2 f_i, f_i the velocity that the setforce fix leaves in f."""
        self.start(positions)
        self.lmp.command("run 0")
        self._setup = True
        return self._gather("f", 3)[:, :2] * self.pile.friction[:, None]


ENGINES = {"hopper": HopperEngine, "jax-md": JaxMDEngine, "lammps": LammpsEngine}


def missing_peers() -> dict[str, str]:
    """{peer: why it cannot run} for every peer whose package does not import."""
    missing = {}
    for peer, module, package in (("jax-md", "jax_md", "jax-md"), ("lammps", "lammps", "lammps")):
        try:
            importlib.metadata.version(package)
            if peer == "lammps":
                _load_mpich()
            __import__(module)
        except Exception as exc:  # noqa: BLE001 - any import failure means: not available
            missing[peer] = f"{type(exc).__name__}: {exc}".splitlines()[0]
    return missing


def missing_line(missing: dict[str, str]) -> str:
    """One line naming the peers that cannot run and how to install them."""
    return (f"peers not installed: {', '.join(missing)} (pip install -e '.[peers]'); timing hopper alone"
            if missing else "")  # fmt: skip


# -- the benchmark ------------------------------------------------------------------


def default_runs(engines: list[str]) -> list[tuple[str, str]]:
    """(engine, method) pairs: every integrator that each available engine has."""
    return [(name, method) for name in engines for method in ENGINES[name].methods]


def _machine() -> dict:
    import platform

    cpu = platform.processor() or platform.machine()
    with contextlib.suppress(OSError):
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    return {"cpu": cpu, "cores": os.cpu_count(), "host": platform.node(), "python": platform.python_version()}


def force_check(pile: Pile, engines: dict) -> dict[str, float]:
    """max |F_engine - F_reference| [F0] over the pile, per engine (reference_forces)."""
    ref = reference_forces(pile)
    done: dict[str, float] = {}
    for (name, _), engine in engines.items():
        if name not in done:
            done[name] = float(np.abs(engine.forces(pile.positions) - ref).max())
            engine.start(pile.positions)
    return done


def throughput(pile: Pile, engines: dict, dt: float, steps: int, repeat: int, warmup: int = 10,
               progress: Callable[[str], None] | None = None,
               starts: dict[str, np.ndarray] | None = None) -> list[dict]:  # fmt: skip
    """Force evaluations per particle per second of every engine from every starting
    state of `starts` ({window name: positions (N, 2)}; default: the pile, 'dense'),
    `repeat` times, all engines and windows interleaved within each repeat (same
    process, same machine state).  Each timed run starts from its state and a
    `warmup` of untimed steps (graph capture, the first list build), then times
    `steps` steps."""
    starts = {"dense": pile.positions} if starts is None else starts
    runs = [(window, key) for window in starts for key in engines]
    walls: dict = {run: [] for run in runs}
    cpus: dict = {run: [] for run in runs}
    for engine in engines.values():
        engine.set_dt(dt)
    for r in range(repeat):
        for window, key in runs:
            engine = engines[key]
            engine.start(starts[window])
            engine.advance(warmup)
            t0, c0 = time.perf_counter(), time.process_time()
            engine.advance(steps)
            walls[(window, key)].append(time.perf_counter() - t0)
            cpus[(window, key)].append(time.process_time() - c0)
        if progress is not None:
            progress(f"timing: repeat {r + 1}/{repeat} done")
    rows = []
    for window, (name, method) in runs:
        stages = STAGES.get(method, 1)
        evals = pile.n * steps * stages
        wall, cpu = walls[(window, (name, method))], cpus[(window, (name, method))]
        rates = [evals / w for w in wall]
        rows.append({
            "engine": name, "method": method, "window": window, "version": engines[(name, method)].version, "dt": dt,
            "steps": steps, "stages": stages, "wall_s": wall, "cpu_s": cpu, "evals_per_particle_per_s": rates,
            "median": float(np.median(rates)), "min": float(min(rates)), "max": float(max(rates)),
            # every engine runs one thread: its process CPU time is the time it had a core
            "median_per_cpu_s": float(np.median([evals / c for c in cpu])),
        })  # fmt: skip
    return rows


def _relax(pile: Pile, engine, dt: float, t_end: float) -> tuple[np.ndarray | None, float, int]:
    """(positions at t_end or None if the run blew up, wall seconds of the steps, steps)."""
    steps = int(round(t_end / dt))
    engine.set_dt(dt)
    engine.start(pile.positions)
    t0 = time.perf_counter()
    try:
        engine.advance(steps)
    except Exception:  # noqa: BLE001 - LAMMPS raises when an unstable run loses atoms
        return None, time.perf_counter() - t0, steps
    wall = time.perf_counter() - t0
    x = engine.positions()
    return (x if engine.stable() and np.isfinite(x).all() else None), wall, steps


def accuracy(pile: Pile, engines: dict, dts: list[float], t_end: float, reference_dt: float,
             progress: Callable[[str], None] | None = None) -> dict:  # fmt: skip
    """Every engine relaxes the pile for t_end at every dt; error = max_i |x_i - x_ref,i|
    [<R>] against hopper's RK4 at reference_dt (its own error estimated by the
    distance to RK4 at 2 reference_dt).  Forward-Euler runs also report their
    distance to hopper's Euler at the same dt (the same algorithm: what is left is
    rounding)."""
    ref_engine = engines.get(("hopper", "rk4")) or HopperEngine(pile, "rk4", reference_dt)
    x_ref, ref_wall, _ = _relax(pile, ref_engine, reference_dt, t_end)
    x_half, _, _ = _relax(pile, ref_engine, 2 * reference_dt, t_end)
    if x_ref is None or x_half is None:
        raise RuntimeError(f"the reference (hopper RK4, dt = {reference_dt:g}) was unstable")
    reference = {"engine": "hopper", "method": "rk4", "dt": reference_dt, "wall_s": ref_wall,
                 "error_estimate": float(np.abs(x_half - x_ref).max())}  # fmt: skip
    hopper_euler = {}
    rows = []
    for (name, method), engine in engines.items():
        for dt in dts:
            x, wall, steps = _relax(pile, engine, dt, t_end)
            row = {"engine": name, "method": method, "dt": dt, "steps": steps, "wall_s": wall,
                   "evals_per_particle": steps * STAGES.get(method, 1), "stable": x is not None,
                   "error": float(np.abs(x - x_ref).max()) if x is not None else None}  # fmt: skip
            if name == "hopper" and method == "euler" and x is not None:
                hopper_euler[dt] = x
            rows.append((row, x))
            if progress is not None:
                err = f"{row['error']:.2e}" if x is not None else "unstable"
                progress(f"{name} {method} dt={dt:g}: error {err}, {wall:.2f} s")
    for row, x in rows:
        forward_euler = row["method"] in ("euler", "brownian")
        if forward_euler and x is not None and row["dt"] in hopper_euler and row["engine"] != "hopper":
            row["distance_to_hopper_euler"] = float(np.abs(x - hopper_euler[row["dt"]]).max())
    for engine in engines.values():
        engine.set_dt(dts[0])
    return {"t_end": t_end, "reference": reference, "rows": [row for row, _ in rows], "x_ref": x_ref}


def peers_suite(n_particles: int = 800, steps: int = 400, repeat: int = 5, dt: float = 0.05, t_end: float = 20.0,
                dts: tuple[float, ...] = (0.4, 0.2, 0.1, 0.05, 0.025, 0.0125), reference_dt: float = 0.003125,
                seed: int = 0, progress: Callable[[str], None] | None = None) -> dict:  # fmt: skip
    """The whole benchmark in one process: the force check, the interleaved timing
    and the accuracy runs of hopper and every installed peer."""
    missing = missing_peers()
    names = ["hopper"] + [p for p in PEERS if p not in missing]
    pile = peer_pile(n_particles, seed)
    say = progress or (lambda line: None)
    engines = {}
    for name, method in default_runs(names):
        t0 = time.perf_counter()
        engines[(name, method)] = ENGINES[name](pile, method, dt)
        engines[(name, method)].advance(10)  # compile / capture before anything is timed
        say(f"{name} {method}: set up in {time.perf_counter() - t0:.1f} s")
    checked = force_check(pile, engines)
    say("forces against the brute-force reference: " + ", ".join(f"{k} {v:.1e}" for k, v in checked.items()))
    acc = accuracy(pile, engines, list(dts), t_end, reference_dt, progress=say)
    relaxed = acc.pop("x_ref")
    # timed twice: from the compressed pile (fast relaxation, lists rebuilt often) and
    # from the pile relaxed for t_end (particles creep, as in most of a hopper trial)
    rows = throughput(pile, engines, dt, steps, repeat, progress=say, starts={"dense": pile.positions, "relaxed": relaxed})
    return {
        "date": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        "machine": _machine(),
        "pile": {"n_particles": pile.n, "seed": seed, "g": pile.g, "F0": pile.F0, "c": pile.c, "rho": pile.rho, "b": 0.0,
                 "skin": pile.skin, "lift": LIFT, "polydispersity": 0.1, "mean_radius": float(pile.radii.mean())},
        "missing": missing,
        "force_check": checked,
        "throughput": rows,
        "accuracy": acc,
    }  # fmt: skip


def _label(name: str, method: str) -> str:
    return f"{name} {method}"


def write_peers_report(report: dict, json_path: Path | None, png_path: Path | None) -> None:
    """The report as JSON, and a chart: force evaluations per particle per second of
    every engine (median, min-max of the repeats), and error against wall time of
    the relaxation."""
    if json_path is not None:
        json_path.parent.mkdir(parents=True, exist_ok=True)
        json_path.write_text(json.dumps(report, indent=2))
    if png_path is None:
        return
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    colors = {"hopper": "tab:blue", "jax-md": "tab:orange", "lammps": "tab:green"}
    markers = {"euler": "o", "heun": "s", "rk4": "D", "brownian": "v"}
    fig, (ax0, ax1) = plt.subplots(1, 2, figsize=(11, 5.0))
    rows = report["throughput"]
    keys = list(dict.fromkeys((r["engine"], r["method"]) for r in rows))
    windows = list(dict.fromkeys(r["window"] for r in rows))
    height = 0.8 / len(windows)
    for w, window in enumerate(windows):
        sel = {(r["engine"], r["method"]): r for r in rows if r["window"] == window}
        ys = np.arange(len(keys)) + (w - (len(windows) - 1) / 2) * height
        med = np.array([sel[k]["median"] for k in keys])
        err = np.array([[sel[k]["median"] - sel[k]["min"] for k in keys], [sel[k]["max"] - sel[k]["median"] for k in keys]])
        ax0.barh(ys, med, height=height * 0.9, xerr=err, color=[colors[k[0]] for k in keys], capsize=2,
                 alpha=1.0 if w == 0 else 0.55, label=f"{window} pile, per wall second (min-max)")  # fmt: skip
        ax0.plot([sel[k]["median_per_cpu_s"] for k in keys], ys, "kx" if w == 0 else "k+",
                 label=f"{window} pile, per CPU second")  # fmt: skip
    ax0.set_yticks(np.arange(len(keys)), [_label(*k) for k in keys])
    ax0.legend(fontsize=6, loc="upper center", bbox_to_anchor=(0.5, -0.16), ncol=2)
    ax0.set_xscale("log")
    ax0.invert_yaxis()
    ax0.set_xlabel("force evaluations per particle per second")
    ax0.set_title(f"N = {report['pile']['n_particles']}, dt = {rows[0]['dt']:g}, {len(rows[0]['wall_s'])} interleaved repeats",
                  fontsize=9)  # fmt: skip
    ax0.grid(True, axis="x", which="both", alpha=0.3)
    acc = report["accuracy"]
    for key in dict.fromkeys((r["engine"], r["method"]) for r in acc["rows"]):
        pts = sorted(((r["wall_s"], r["error"], r["dt"]) for r in acc["rows"]
                      if (r["engine"], r["method"]) == key and r["error"] is not None), key=lambda p: -p[2])  # fmt: skip
        if pts:
            ax1.plot([p[0] for p in pts], [p[1] for p in pts], marker=markers.get(key[1], "o"), color=colors[key[0]],
                     linestyle="-" if key[0] == "hopper" else "--", label=_label(*key), alpha=0.85)  # fmt: skip
    ax1.axhline(acc["reference"]["error_estimate"], color="gray", linewidth=0.8, linestyle=":",
                label=f"reference's own error (RK4, dt = {acc['reference']['dt']:g})")  # fmt: skip
    ax1.set_xscale("log")
    ax1.set_yscale("log")
    ax1.set_xlabel(f"wall seconds to relax the pile for t = {acc['t_end']:g}")
    ax1.set_ylabel("max |x - x_ref| [<R>]")
    all_dt = [r["dt"] for r in acc["rows"]]
    ax1.set_title(f"error against cost (dt from {max(all_dt):g} to {min(all_dt):g})", fontsize=9)
    ax1.grid(True, which="both", alpha=0.3)
    ax1.legend(fontsize=7, loc="center right")
    commit = report.get("commit", "")[:8]
    fig.suptitle(f"hopper bench peers: {report['machine']['cpu']} (shared), one thread each, drag-only model (b = 0)"
                 f" ({report['date'][:10]}, {commit})", fontsize=9)  # fmt: skip
    fig.tight_layout()
    png_path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(png_path, dpi=120)
    plt.close(fig)
