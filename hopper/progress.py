"""In-trial progress: how many particles have flowed out of each running trial.

The engine calls :meth:`hopper.engine.Simulation.run`'s `progress(status,
remaining)` after every chunk of steps; :class:`TrialMeter` turns that into
``sink(key, n_out, n_particles, settling)`` calls, at most every
:data:`REPORT_SECONDS`, for the trials still settling or flowing.  A trial's key is
(w/d, g, seed).

Worker processes cannot call the parent's sink: :class:`ProgressRelay` gives a
process pool an initializer that points the workers' :func:`worker_sink` at a
queue, and forwards what arrives to the sink when the parent calls
:meth:`ProgressRelay.drain` (while it waits for the pool).
"""

from __future__ import annotations

import math
import queue as _queue
import time
from collections.abc import Callable, Sequence

TrialKey = tuple[float, float, int]
"""(w/d, g, seed) of a trial."""

ProgressSink = Callable[[TrialKey, int, int, bool], None]
"""sink(key, particles out n = N0 - N, particles N0, still settling)."""

REPORT_SECONDS = 0.5
"""A batch reports its trials' progress at most this often."""


class TrialMeter:
    """The `progress` callback of :meth:`hopper.engine.Simulation.run` for a
    batch of trials (`keys`, in the batch's order, `n_particles` each): hands
    each settling or flowing trial's particles out to `sink`, after the first
    chunk and then at most every `every` seconds (default REPORT_SECONDS)."""

    def __init__(
        self,
        keys: Sequence[TrialKey],
        n_particles: int,
        sink: ProgressSink,
        every: float | None = None,
        clock: Callable[[], float] = time.monotonic,
    ):
        from hopper.kernels.trial_state import FLOWING, SETTLING

        self.keys, self.n_particles, self.sink, self.clock = list(keys), n_particles, sink, clock
        self.every = REPORT_SECONDS if every is None else every
        self._settling, self._flowing = SETTLING, FLOWING
        self._last = -math.inf

    def __call__(self, status, remaining, origin=None) -> None:
        """status (T,) int32 codes, remaining (T,) int32 particles in the hopper, of
        the batch's state; origin (T,): the trial of each of its slots
        (Simulation.origin, which compaction and refilled slots change; None:
        slot k holds trial k)."""
        now = self.clock()
        if now - self._last < self.every:
            return
        self._last = now
        keys = self.keys if origin is None else [self.keys[k] for k in origin]
        for key, code, left in zip(keys, status.tolist(), remaining.tolist()):
            if code in (self._settling, self._flowing):
                self.sink(key, self.n_particles - int(left), self.n_particles, code == self._settling)


_WORKER_SINK: ProgressSink | None = None


def worker_sink() -> ProgressSink | None:
    """Where this process reports in-trial progress (None: nowhere)."""
    return _WORKER_SINK


def set_worker_sink(sink: ProgressSink | None) -> None:
    """Point :func:`worker_sink` at `sink` (None: report nothing)."""
    global _WORKER_SINK
    _WORKER_SINK = sink


def _report_to_queue(q) -> None:
    """A process pool's initializer: report progress to the parent's queue."""

    def sink(key: TrialKey, n_out: int, n_particles: int, settling: bool) -> None:
        q.put((key, n_out, n_particles, settling))

    set_worker_sink(sink)


class ProgressRelay:
    """In-trial progress from a pool's worker processes to `sink` in this one.

    Pass :attr:`initializer` and :attr:`initargs` to the pool; call :meth:`drain`
    while waiting for it.  With `sink` None there is no queue and the workers
    report nothing."""

    def __init__(self, context, sink: ProgressSink | None):
        self.sink = sink
        self.queue = context.Queue() if sink is not None else None
        self.initializer = _report_to_queue if sink is not None else None
        self.initargs = (self.queue,) if sink is not None else ()

    def drain(self) -> None:
        """Hand everything the workers reported so far to the sink."""
        if self.queue is None:
            return
        while True:
            try:
                item = self.queue.get_nowait()
            except _queue.Empty:
                return
            self.sink(*item)
