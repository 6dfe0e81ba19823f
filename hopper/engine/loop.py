"""The host loop: chunks of steps between neighbour-list rebuilds, roll-back of a
chunk whose lists went stale, and the step as a captured graph.

A chunk is sized so that the fastest particle of the last chunk would cover
Tuning.chunk_reach of the skin in it.  A chunk in which some particle moved more
than skin/2 from where its list was built is rolled back and rerun 4x shorter, so
the lists are always valid.  Results never depend on the chunk lengths: a trial's
future depends on its own state only, and sums run over sorted lists.
"""

from __future__ import annotations

import math
import time
from typing import TYPE_CHECKING, Callable

import numpy as np
import warp as wp

from hopper.config import Tuning
from hopper.engine.state import MAX_PAIRS
from hopper.outcomes import TrialResult

if TYPE_CHECKING:
    from hopper.engine.simulation import Simulation


class StepGraph:
    """One step through a captured graph: the step's launches are recorded once
    (with their data-dependent CG loop as a conditional node) and replayed, which
    removes Python's launch overhead on the CPU and CUDA alike.  A graph holds the
    arrays' pointers: :meth:`invalidate` after any is reallocated."""

    def __init__(self, step: Callable[[], None], device):
        self.step, self.device = step, device
        self.graph = None

    def invalidate(self) -> None:
        self.graph = None

    def launch(self) -> None:
        if self.graph is None:
            with wp.ScopedCapture(device=self.device) as capture:
                self.step()
            self.graph = capture.graph
        wp.capture_launch(self.graph)


def next_chunk(chunk: int, vmax: float, stale: bool, tuning: Tuning, skin: float, dt: float) -> int:
    """Steps of the chunk after one of `chunk` steps whose fastest particle moved at
    vmax: one after a stale step (one step moved a particle past half the skin:
    finalize_step has flagged its trial unstable, the others go on a step a
    chunk), else the reach rule, at most doubling."""
    if stale:
        return 1
    reach = tuning.chunk_reach * skin / max(vmax * dt, 1e-300)
    return int(max(1, min(tuning.max_chunk_steps, reach, 2 * chunk)))


class ChunkLoop:
    """The loop's state between runs of one batch: the chunk length (grows from 1
    to Tuning.max_chunk_steps) and the roll-back buffers (allocated once)."""

    def __init__(self):
        self.chunk = 1
        self.snapshot: dict | None = None
        self._clock = 0.0  # perf_counter() of the last addition to the batch's wall time

    def _charge_wall_time(self, sim: "Simulation") -> None:
        """Add the time since the clock was last read to sim.wall_time: the results
        handed out early carry the batch's wall time so far."""
        now = time.perf_counter()
        sim.wall_time += now - self._clock
        self._clock = now

    def run(
        self,
        sim: "Simulation",
        progress: Callable[[np.ndarray, np.ndarray], None] | None,
        max_steps: int | None,
        on_finished: Callable[[list[TrialResult]], None] | None,
    ) -> None:
        """Step `sim` until every trial has ended or max_steps (see Simulation.run)."""
        chunk = self.chunk
        done_steps = 0
        self._clock = time.perf_counter()
        with wp.ScopedDevice(sim.device):
            while True:
                running = sim.state.trial_running.numpy()
                if on_finished is not None:
                    self._report_ended(sim, running, on_finished)
                if not (running.any() or sim.waiting) or (max_steps is not None and done_steps >= max_steps):
                    break
                if self._compaction_due(sim, running):
                    sim.compact()
                    running = sim.state.trial_running.numpy()
                n = self._chunk_steps(sim, chunk, done_steps, max_steps)
                stale, rolled_back = self._run_chunk(sim, chunk, n)
                if rolled_back:
                    chunk = max(1, chunk // 4)
                    continue
                done_steps += n
                if sim.frames.due(done_steps):
                    sim.frames.record(sim.state, sim.origin, running)
                vmax = float(sim.context.end.chunk_vmax.numpy()[0])
                chunk = next_chunk(chunk, vmax, stale, sim.tuning, sim.config.numerics.skin, sim.config.numerics.dt)
                if progress is not None:
                    progress(sim.state.trial_status.numpy(), sim.state.trial_remaining.numpy())
            wp.synchronize_device(sim.device)
        self.chunk = chunk
        self._charge_wall_time(sim)

    def _report_ended(self, sim: "Simulation", running: np.ndarray, on_finished) -> None:
        """Hand the trials that ended since the last report to on_finished, each once."""
        ended = sim.origin[(running == 0) & ~sim.reported[sim.origin]]
        if len(ended):
            sim.reported[ended] = True
            self._charge_wall_time(sim)
            on_finished(sim.results(ended))

    @staticmethod
    def _compaction_due(sim: "Simulation", running: np.ndarray) -> bool:
        """Whether the batch should shrink to its running trials (Tuning.compact_fraction),
        or, while trials wait, start them in the freed slots: once refill_fraction of
        the slots and compact_min_trials are free, or every waiting trial or every
        slot could start."""
        n_running, T, tuning = int(running.sum()), sim.state.T, sim.tuning
        if sim.waiting:
            enough = max(tuning.compact_min_trials, math.ceil(tuning.refill_fraction * sim.slots))
            return sim.slots - n_running >= max(1, min(enough, sim.waiting, sim.slots))
        return (sim.frames.save_every is None and n_running <= tuning.compact_fraction * T
                and T - n_running >= tuning.compact_min_trials)  # fmt: skip

    @staticmethod
    def _chunk_steps(sim: "Simulation", chunk: int, done_steps: int, max_steps: int | None) -> int:
        """The steps of the coming chunk: `chunk`, cut at max_steps and at the next frame."""
        n = chunk if max_steps is None else min(chunk, max_steps - done_steps)
        return sim.frames.steps_to_next(n, done_steps)

    def _run_chunk(self, sim: "Simulation", chunk: int, n: int) -> tuple[bool, bool]:
        """Rebuild the lists and run n steps; (stale, rolled back): a stale chunk of
        more than one step is undone."""
        sim.rebuild_lists()
        snap = self.snapshot = sim.state.snapshot(self.snapshot) if chunk > 1 else None
        end = sim.context.end
        end.stale.zero_()
        end.chunk_vmax.zero_()
        sim.launch_steps(n)
        if sim.listed_pairs and int(end.pair_overflow.numpy()[0]) > 0:
            raise RuntimeError(f"a contact list outgrew its {MAX_PAIRS} places (hopper/engine/state.py MAX_PAIRS)")
        stale = bool(end.stale.numpy()[0])
        if stale and snap is not None:
            sim.state.restore(snap)
            return stale, True
        return stale, False
