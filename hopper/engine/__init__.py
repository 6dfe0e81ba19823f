"""The batch engine: the state of many trials and the step loop (docs/design.md#devices-and-batching).

A batch of T trials with N particles each is one set of arrays over P = T N
particle slots (:mod:`~hopper.engine.state`); a single trial is a batch of one.
Per-trial bookkeeping (status, clocks, reductions) lives in arrays of length T on
the device, and the per-trial state machine runs in a kernel, so a trial's
trajectory never depends on the host loop, the chunk length or the other trials
of its batch.

- :mod:`~hopper.engine.state` — :class:`BatchState`, the arrays that evolve, and :class:`TrialSpec`;
- :mod:`~hopper.engine.neighbors` — :class:`NeighborList`, Verlet lists from a hash grid;
- :mod:`~hopper.engine.steppers` — one step: lagged RK, exact RK (conjugate gradients), linearly implicit Euler;
- :mod:`~hopper.engine.loop` — chunks between list rebuilds, roll-back, the captured step;
- :mod:`~hopper.engine.recorders` — frames and checkpoints;
- :mod:`~hopper.engine.results` — the trials' results;
- :mod:`~hopper.engine.simulation` — :class:`Simulation`, which holds them together.
"""

import warp as wp

wp.config.log_level = wp.LOG_WARNING  # no banner or module-load lines on the CLI

from hopper.engine.recorders import ADDED_STATE  # noqa: E402
from hopper.engine.simulation import Simulation, explicit_dt_limit, resolve_device, simulate  # noqa: E402
from hopper.engine.state import MAX_PAIRS, BatchState, TrialSpec, first_check  # noqa: E402

__all__ = ["ADDED_STATE", "MAX_PAIRS", "BatchState", "Simulation", "TrialSpec", "explicit_dt_limit", "first_check",
           "resolve_device", "simulate"]  # fmt: skip
