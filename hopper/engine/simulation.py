"""A batch of trials of one configuration, run to their ends."""

from __future__ import annotations

import math
from types import SimpleNamespace
from typing import Callable, Sequence

import numpy as np
import warp as wp

from hopper.config import ConfigError, SimConfig, validate
from hopper.engine.loop import ChunkLoop, StepGraph
from hopper.engine.neighbors import NeighborList
from hopper.engine.recorders import FrameRecorder, check_rows, checkpoint, resume
from hopper.engine.results import results_at_slots
from hopper.engine.state import BatchState, TrialSpec
from hopper.engine.steppers import CGBuffers, ExactRK, LaggedRK, StageBuffers, StepContext, StepEndBuffers, make_stepper
from hopper.kernels.forces import PAIRS_CONTINUOUS, PAIRS_LISTED, WALL_INVERSE, WALL_LINEAR, force_functions
from hopper.kernels.cg import cg_kernels
from hopper.kernels.exact import exact_kernels
from hopper.kernels.implicit import implicit_kernels
from hopper.kernels.lagged import lagged_kernels
from hopper.kernels.neighbors import neighbor_kernels
from hopper.kernels.stage import STABILITY_BOUNDARY, TABLEAUX
from hopper.kernels.step_end import step_end_kernels
from hopper.kernels.trial_state import trial_state_kernels
from hopper.outcomes import TrialResult
from hopper.scene import initial_state


def explicit_dt_limit(config: SimConfig) -> float:
    """Largest dt at which every linear mode of the model is stable for the
    configured explicit integrator (inf for the implicit one):
    boundary / lambda_max, lambda_max = max(F0 / (2 b R_min), F0 / (c R_min^3)) —
    a touching pair against its coupling, and a disk touching only a wall against
    its drag (docs/numerics.md §2).  R_min is the clip 1 - clip_sigma * sd.  This
    bound is for the exact solver; the lagged one measured ~0.66 of it."""
    boundary = STABILITY_BOUNDARY.get(config.numerics.integrator)
    if boundary is None:
        return math.inf
    s, p = config.scene, config.physics
    r_min = 1.0 - s.clip_sigma * s.polydispersity
    rate = max(p.F0 / (2.0 * p.b * r_min), p.F0 / (p.c * r_min**3))
    return boundary / rate


def resolve_device(name: str) -> wp.context.Device:
    """The Warp device for 'cpu', 'cuda' or 'cuda:k', or a one-line ConfigError."""
    wp.init()
    try:
        device = wp.get_device(name)
    except Exception:
        available = ", ".join(d.alias for d in wp.get_devices())
        raise ConfigError(f"unknown or unavailable device {name!r}; available: {available}") from None
    return device


def build_model(config: SimConfig, scalar):
    """The force law's constants as the kernels take them (kernels/forces.py Model)."""
    s, p, pr = config.scene, config.physics, config.protocol
    S = scalar
    m = force_functions(scalar).Model()
    m.F0, m.b, m.c, m.rho = S(p.F0), S(p.b), S(p.c), S(p.rho)
    m.coupling_range = S(p.coupling_range)
    angle = math.radians(s.wall_angle_deg)
    m.sin_a, m.cos_a = S(math.sin(angle)), S(math.cos(angle))
    m.half_width = S(s.half_width if s.half_width is not None else -1.0)
    m.outlet = 1 if s.outlet_walls else 0
    m.pair_list = PAIRS_LISTED if p.pair_list == "weeks2017" else PAIRS_CONTINUOUS
    m.wall_law = WALL_INVERSE if p.wall_law == "inverse" else WALL_LINEAR
    m.floor_y = S(pr.floor_y)
    m.removal_y = S(pr.removal_y)
    return m


def initial_particles(config: SimConfig, trials: Sequence[TrialSpec], initial: tuple[np.ndarray, ...] | None):
    """(positions (T N, 2), radii (T, N), velocities (T N, 2) or None), float64: the
    given start state, the configuration's (Protocol.initial_state), or the seeded fill."""
    T, n = len(trials), config.scene.n_particles
    if initial is None and config.protocol.initial_state is not None:
        from hopper.initial import InitialState

        given = InitialState.decode(config.protocol.initial_state)
        initial = (np.repeat(given.position[None], T, 0), np.repeat(given.radius[None], T, 0),
                   np.repeat(given.velocity[None], T, 0))  # fmt: skip
    if initial is None:
        pos, rad = [], []
        for t in trials:
            p, r = initial_state(config.with_condition(w_over_d=t.w_over_d).scene, config.protocol.floor_y, t.seed)
            pos.append(p)
            rad.append(r)
    else:
        pos, rad = list(np.asarray(initial[0], dtype=np.float64)), list(np.asarray(initial[1], dtype=np.float64))
        if len(pos) != T or any(len(r) != n for r in rad):
            raise ConfigError("initial positions and radii must have shape (trials, particles, 2) and (trials, particles)")
    velocities = None
    if initial is not None and len(initial) > 2 and initial[2] is not None:
        velocities = np.asarray(initial[2], dtype=np.float64).reshape(-1, 2)
        if len(velocities) != T * n:
            raise ConfigError("initial velocities must have shape (trials, particles, 2)")
    return np.concatenate(pos), np.stack(rad), velocities


class FreshTrials:
    """The start of every trial of a batch (:func:`initial_particles`), for the
    trials that take a slot after the batch began."""

    def __init__(self, positions: np.ndarray, velocities: np.ndarray | None, n: int):
        self._x = positions.reshape(-1, n, 2)
        self._v = None if velocities is None else velocities.reshape(-1, n, 2)
        self._n = n

    def positions(self, trials: np.ndarray) -> np.ndarray:
        """(len(trials) N, 2) float64 [<R>]."""
        return self._x[trials].reshape(-1, 2)

    def velocities(self, resumed: np.ndarray, trials: np.ndarray) -> np.ndarray | None:
        """Zero for the `resumed` slots (their checkpoint sets them), then the given
        start velocities of `trials`; None (all zero) without any."""
        if self._v is None:
            return None
        return np.concatenate([np.zeros((len(resumed) * self._n, 2)), self._v[trials].reshape(-1, 2)])


class Simulation:
    """Runs a batch of trials of one configuration to their ends.

    Args:
        config: the resolved configuration (w/d and g are taken per trial).
        trials: the trials of the batch (conditions may differ; N is shared).
        device: 'cpu', 'cuda' or 'cuda:k'.
        initial: optional (positions (T, N, 2), radii (T, N)[, velocities (T, N,
            2)]) float64 [<R>, <R>/time] instead of the seeded fill (a given start
            state).  Velocities seed the lagged solver's first stage (zero without them).
        save_every: keep the positions every this many steps (for movies).
        opened: start with the exit open (the flowing phase, no floor, no settling).
        slots: trials the state holds at once (default: all).  With fewer slots
            than trials the first `slots` trials start and the others wait, in
            order; as trials end, the next ones start in the freed slots
            (:meth:`compact`), each from its own start as if in a batch of its own,
            so every trial ends bit for bit as in any batch.  Not with save_every.
    """

    def __init__(
        self,
        config: SimConfig,
        trials: Sequence[TrialSpec],
        device: str = "cpu",
        initial: tuple[np.ndarray, ...] | None = None,
        save_every: int | None = None,
        opened: bool = False,
        slots: int | None = None,
    ):
        if not trials:
            raise ConfigError("a batch needs at least one trial")
        if slots is not None and (isinstance(slots, bool) or not isinstance(slots, (int, np.integer)) or slots < 1):
            raise ConfigError(f"slots must be a positive number of trials held at once, got {slots!r}")
        self.slots = len(trials) if slots is None else min(int(slots), len(trials))
        if save_every is not None and self.slots < len(trials):
            raise ConfigError("frames (save_every) need every trial in the batch from its start: slots below the trials")
        for t in trials:
            validate(config.with_condition(w_over_d=t.w_over_d, g=t.g))
        self.config = config
        self.tuning = config.tuning
        self.trials = list(trials)
        self.device = resolve_device(device)
        self.scalar = wp.float64 if config.numerics.precision == "float64" else wp.float32
        self.tableau = TABLEAUX[config.numerics.integrator]
        S = self.scalar
        self.kernels = SimpleNamespace(nbr=neighbor_kernels(S), lagged=lagged_kernels(S), exact=exact_kernels(S),
                                       implicit=implicit_kernels(S), cg=cg_kernels(S), step_end=step_end_kernels(S),
                                       trial_state=trial_state_kernels(S))  # fmt: skip
        positions, self.initial_radii, velocities = initial_particles(config, self.trials, initial)  # radii (T, N) [<R>]
        self.model = build_model(config, self.scalar)
        self.listed_pairs = self.model.pair_list == PAIRS_LISTED
        self.cutoff = config.physics.coupling_range * 2.0 * float(self.initial_radii.max()) + config.numerics.skin
        self.opened = opened or config.protocol.start_opened
        self.origin = np.arange(self.slots)  # the trial in each slot of the state (compact())
        self._fill = FreshTrials(positions, velocities, config.scene.n_particles)
        with wp.ScopedDevice(self.device):
            self._bind(self._new_state(np.arange(0), self.origin))
        self.wall_time = 0.0
        self.frames = FrameRecorder(save_every, len(self.trials))
        self.reported = np.zeros(len(self.trials), dtype=bool)  # handed to on_finished, by trial
        self.started = self.slots  # trials [0, started) have had a slot; the rest wait, in order
        self.refills = 0  # times compact() started waiting trials in freed slots
        self._kept: dict[int, TrialResult] = {}  # results of trials compacted away, by trial
        self._held: dict[int, tuple[dict[str, np.ndarray], int]] = {}  # checkpoint rows of waiting trials
        self.loop = ChunkLoop()

    @property
    def waiting(self) -> int:
        """Trials that have not had a slot yet."""
        return len(self.trials) - self.started

    def _new_state(self, resumed: np.ndarray, fresh: np.ndarray, saved: dict | None = None) -> BatchState:
        """A state of the trials `resumed` (rows of the checkpoint `saved`, put in by
        the caller) followed by the trials `fresh` at their start."""
        trials = np.concatenate([resumed, fresh]).astype(np.intp)
        positions = self._fill.positions(fresh) if saved is None else np.concatenate(
            [saved["x"].reshape(-1, 2).astype(np.float64), self._fill.positions(fresh)])  # fmt: skip
        velocities = self._fill.velocities(resumed, fresh)
        return BatchState(self.scalar, self.device, positions.reshape(-1, 2), self.initial_radii[trials].reshape(-1),
                          [self.trials[k] for k in trials], self.config, velocities=velocities, opened=self.opened)  # fmt: skip

    def _bind(self, state: BatchState) -> None:
        """Lists, work arrays, stepper and step graph for `state`."""
        self.state = state
        vec2 = state.x.dtype
        self.neighbors = NeighborList(self.scalar, state, self.cutoff, self.device)
        self.context = StepContext(
            config=self.config, tuning=self.tuning, scalar=self.scalar, tableau=self.tableau, model=self.model,
            kernels=self.kernels, state=state, neighbors=self.neighbors, stage=StageBuffers(vec2, state.P),
            end=StepEndBuffers(self.scalar, state.P, state.T), cg=CGBuffers(self.scalar, vec2, state.P, state.T),
            listed_pairs=self.listed_pairs,
        )  # fmt: skip
        self.stepper = make_stepper(self.context)
        self.graph = StepGraph(self.step, self.device)

    # -- stepping ---------------------------------------------------------------------
    def rebuild_lists(self) -> None:
        """Fresh neighbour lists at the current positions."""
        if self.neighbors.update(self.state):
            self.graph.invalidate()  # the captured step holds the old list's pointer

    def step(self) -> None:
        """Advance every running trial by one step of dt (launched, not captured)."""
        self.stepper.step()

    def launch_step(self) -> None:
        """One step through the captured graph (loop.StepGraph)."""
        self.graph.launch()

    def launch_steps(self, n: int) -> None:
        """n steps of every running trial (n replays of the captured step)."""
        for _ in range(n):
            self.graph.launch()

    def run(
        self,
        progress: Callable[[np.ndarray, np.ndarray], None] | None = None,
        max_steps: int | None = None,
        on_finished: Callable[[list[TrialResult]], None] | None = None,
        collect: bool = True,
    ) -> list[TrialResult]:
        """Run until every trial has ended; return one result per trial, in order.

        progress(status (T,) int32, remaining (T,) int32) is called after every chunk.
        max_steps: stop after this many steps of the batch (for benchmarks).
        on_finished(results): called after a chunk with the trials that ended in it
        (each trial once), so that a long batch archives its early finishers
        while the rest run on (nothing finished is lost if the run is killed).
        collect: False returns [] instead of every trial's result (benchmarks: a
        campaign collects a trial's result once, at its end).
        """
        self.loop.run(self, progress, max_steps, on_finished)
        return self.results() if collect else []

    # -- checkpoints and compaction ---------------------------------------------------
    def _slot_specs(self) -> list[TrialSpec]:
        return [self.trials[k] for k in self.origin]

    def checkpoint(self) -> dict[str, np.ndarray]:
        """The state of the trials still running (recorders.checkpoint): what
        :meth:`resume_trials` needs to continue them."""
        return checkpoint(self.state, self._slot_specs(), self.initial_radii[self.origin], self.listed_pairs)

    def resume_trials(self, saved: dict[str, np.ndarray], rows: Sequence[int], slots: Sequence[int]) -> None:
        """Put rows `rows` of a :meth:`checkpoint` into trial slots `slots` of this
        batch (before :meth:`run`).  A trial's future depends only on its own state
        (sorted neighbour sums; lists rebuilt at every chunk start), so it goes on
        bit for bit as if never stopped, on the device that saved it.  Raises
        ConfigError if a row is not of the slot's trial (condition, seed, radii)."""
        resume(self.state, saved, rows, slots, self._slot_specs(), self.initial_radii[self.origin])

    def continue_trials(self, saved: dict[str, np.ndarray], rows: Sequence[int], trials: Sequence[int]) -> None:
        """Continue trials `trials` (indices into `trials`) from rows `rows` of a
        :meth:`checkpoint` (before :meth:`run`): those in a slot now at once, the
        waiting ones when they get their slots.  Raises ConfigError as
        :meth:`resume_trials`."""
        slot_of = {int(k): s for s, k in enumerate(self.origin)}
        now = [(int(r), slot_of[int(k)]) for r, k in zip(rows, trials) if int(k) in slot_of]
        if now:
            self.resume_trials(saved, [r for r, _ in now], [s for _, s in now])
        later = [(int(r), int(k)) for r, k in zip(rows, trials) if int(k) not in slot_of]
        check_rows(saved, [r for r, _ in later], [self.trials[k] for _, k in later],
                   self.initial_radii[[k for _, k in later]])  # fmt: skip
        for r, k in later:
            self._held[k] = (saved, r)

    def compact(self) -> None:
        """Drop the ended trials from the state: keep their results, move the
        running ones into a batch of their own (checkpoint -> resume_trials, so
        they go on bit for bit), start waiting trials in the freed slots (up to
        `slots` in all, each as at the start of a batch), and start the next chunk
        from fresh lists and a fresh step graph.  Trials keep their indices in
        results()."""
        running = self.state.trial_running.numpy()
        ended = np.flatnonzero(running == 0)
        for k, result in zip(self.origin[ended], results_at_slots(self, ended)):
            self._kept.setdefault(int(k), result)
        saved = self.checkpoint()
        kept = self.origin[np.flatnonzero(running)]
        fresh = np.arange(self.started, self.started + min(self.waiting, self.slots - len(kept)))
        with wp.ScopedDevice(self.device):
            state = self._new_state(kept, fresh, saved)
            self.origin = np.concatenate([kept, fresh]).astype(np.intp)
            self._bind(state)
            rows = np.arange(len(kept))
            self.resume_trials(saved, rows, rows)
            for s, k in enumerate(fresh, start=len(kept)):
                if int(k) in self._held:
                    held, r = self._held.pop(int(k))
                    self.resume_trials(held, [r], [s])
        self.started += len(fresh)
        self.refills += len(fresh) > 0
        self.loop.snapshot = None

    # -- results --------------------------------------------------------------------
    def results(self, indices: Sequence[int] | None = None) -> list[TrialResult]:
        """The trials' results (all, or those at `indices`, in that order)."""
        indices = range(len(self.trials)) if indices is None else [int(k) for k in indices]
        slot_of = {int(k): s for s, k in enumerate(self.origin)}
        live = [k for k in indices if k not in self._kept]
        if any(k not in slot_of for k in live):
            raise RuntimeError(f"{sum(k not in slot_of for k in live)} trial(s) have not started (they wait for a slot)")
        computed = dict(zip(live, results_at_slots(self, [slot_of[k] for k in live])))
        return [self._kept[k] if k in self._kept else computed[k] for k in indices]

    # -- diagnostics (tests, analysis of states) -----------------------------------------
    def force_and_diagonal(self) -> tuple[np.ndarray, np.ndarray]:
        """At the current positions: the velocity-independent force F (P, 2)
        [F0] (contact + wall + gravity) and the diagonal c R_i^2 + b n_i (P,) of
        (C + b L), both float64 numpy arrays."""
        st, ctx, cg = self.state, self.context, self.context.cg
        with wp.ScopedDevice(self.device):
            self.rebuild_lists()
            if self.listed_pairs:
                ctx.refresh_pairs(every_trial=True)
            zero = wp.zeros_like(st.v_last)
            wp.launch(
                self.kernels.exact.cg_begin,
                dim=st.P,
                inputs=[self.model, st.x, zero, *ctx.topology(), st.trial_running, *ctx.trial_terms()],
                outputs=[ctx.stage.vbuf[0], cg.diag, cg.res, cg.direction, *cg.per_particle],
            )
            return cg.res.numpy().astype(np.float64), cg.diag.numpy().astype(np.float64)

    def stage_velocity(self) -> np.ndarray:
        """The velocities (P, 2) float64 that the configured solver gives at the
        current positions (lagged: one sweep from the state's last velocities)."""
        with wp.ScopedDevice(self.device):
            self.rebuild_lists()
            if self.listed_pairs:
                self.context.refresh_pairs(every_trial=True)
            stepper = ExactRK(self.context) if self.config.numerics.solver == "exact" else LaggedRK(self.context)
            stepper.stage(0)
            return self.context.stage.vbuf[0].numpy().astype(np.float64)


def simulate(config: SimConfig, trials: Sequence[TrialSpec], device: str = "cpu", progress=None) -> list[TrialResult]:
    """Run one batch of trials; see :class:`Simulation`."""
    return Simulation(config, trials, device).run(progress)
