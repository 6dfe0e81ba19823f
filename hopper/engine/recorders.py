"""What a batch writes out while it runs, as HOOMD-blue's writers: the frames of a
movie (:class:`FrameRecorder`) and the checkpoints that continue trials elsewhere
(:func:`checkpoint`, :func:`resume`)."""

from __future__ import annotations

from typing import Sequence

import numpy as np

from hopper import certificate
from hopper.config import ConfigError
from hopper.engine.state import BatchState, TrialSpec


class FrameRecorder:
    """Every particle's position every `save_every` steps of the batch, by trial.

    frames(k): (n_frames, N, 2) float32 [<R>] (NaN once a particle left the
    computation); steps(k): (n_frames,) int64, the trial's step count at each."""

    def __init__(self, save_every: int | None, n_trials: int):
        if save_every is not None and save_every < 1:
            raise ConfigError(f"save_every must be a positive number of steps, got {save_every}")
        self.save_every = save_every
        self._frames: list[list[np.ndarray]] = [[] for _ in range(n_trials)]
        self._steps: list[list[int]] = [[] for _ in range(n_trials)]

    def steps_to_next(self, n: int, done_steps: int) -> int:
        """n, cut so that a chunk ends at the next frame."""
        if self.save_every is None:
            return n
        return min(n, self.save_every - done_steps % self.save_every)

    def due(self, done_steps: int) -> bool:
        return self.save_every is not None and done_steps % self.save_every == 0

    def record(self, state: BatchState, origin: np.ndarray, was_running: np.ndarray) -> None:
        """A frame of each trial that ran the chunk (origin: the trial of each slot)."""
        x = state.x.numpy().astype(np.float32).reshape(state.T, state.N, 2)
        alive = state.alive.numpy().reshape(state.T, state.N)
        steps = state.trial_steps.numpy()
        for k in np.flatnonzero(was_running):
            frame = x[k].copy()
            frame[alive[k] == 0] = np.nan
            self._frames[origin[k]].append(frame)
            self._steps[origin[k]].append(int(steps[k]))

    def frames(self, trial: int, n_particles: int) -> np.ndarray:
        return np.array(self._frames[trial], dtype=np.float32).reshape(-1, n_particles, 2)

    def steps(self, trial: int) -> np.ndarray:
        return np.array(self._steps[trial], dtype=np.int64)


ADDED_STATE = frozenset({"pairs", "pair_count", "trial_check", "trial_check_timer", "trial_rebuild_timer",
                         "trial_refresh_timer", "trial_refresh", "trial_removed", *certificate.STATE_ARRAYS})  # fmt: skip
"""Evolving arrays that checkpoints written before them lack: used only by the
2017-code options (Physics.pair_list, Protocol.check_every), which those
checkpoints' configurations cannot have, so their fresh values are right; and
the clog certificate's, whose fresh window only starts its watch afresh."""


def checkpoint(state: BatchState, specs: Sequence[TrialSpec], radii: np.ndarray, listed_pairs: bool) -> dict[str, np.ndarray]:
    """The state of the trials still running, one row per trial.  specs: the trial
    of each slot; radii (T, N) [<R>]: each slot's radii as filled.

    Keys: 'w_over_d', 'g', 'seed' (K,), 'radius' (K, N) [<R>] (to check the fill
    against), and every array of BatchState.EVOLVING, per-particle ones as (K, N,
    ...), per-trial ones (K,).  Taken between chunks (the loop's state lives on
    the device only then)."""
    rows = np.flatnonzero(state.trial_running.numpy())
    out: dict[str, np.ndarray] = {
        "w_over_d": np.array([specs[k].w_over_d for k in rows], dtype=np.float64),
        "g": np.array([specs[k].g for k in rows], dtype=np.float64),
        "seed": np.array([specs[k].seed for k in rows], dtype=np.int64),
        "radius": radii[rows],
    }
    for name in BatchState.EVOLVING:
        if name in ("pairs", "pair_count") and not listed_pairs:
            continue  # unused without the 2017 contact list (and the largest per-particle array)
        values = getattr(state, name).numpy()
        if not name.startswith("trial_"):
            values = values.reshape(state.T, state.N, *values.shape[1:])
        if name == "pairs":  # slot indices -> indices within the trial
            values = values - (np.arange(state.T, dtype=np.int32) * state.N)[:, None, None]
        out[name] = values[rows]
    return out


def check_rows(saved: dict[str, np.ndarray], rows: Sequence[int], specs: Sequence[TrialSpec], radii: np.ndarray) -> None:
    """Raise ConfigError unless row rows[j] of a :func:`checkpoint` is of trial
    specs[j] with radii[j] as filled (condition, seed, radii)."""
    for r, spec, filled in zip(rows, specs, radii):
        same = (float(saved["w_over_d"][r]), float(saved["g"][r]), int(saved["seed"][r])) == (spec.w_over_d, spec.g, spec.seed)
        if not same or not np.array_equal(saved["radius"][r], filled):
            raise ConfigError(
                f"checkpoint row {r} is not trial (w/d {spec.w_over_d:g}, g {spec.g:g}, seed {spec.seed}) "
                "of this configuration (another seed, or a fill made by another version)"
            )


def resume(state: BatchState, saved: dict[str, np.ndarray], rows: Sequence[int], slots: Sequence[int],
           specs: Sequence[TrialSpec], radii: np.ndarray) -> None:  # fmt: skip
    """Put rows `rows` of a :func:`checkpoint` into slots `slots` of `state`.
    specs, radii: the trial of each slot and its radii as filled (T, N).  Raises
    ConfigError if a row is not of the slot's trial (condition, seed, radii)."""
    rows, slots = np.asarray(rows, dtype=np.intp), np.asarray(slots, dtype=np.intp)
    check_rows(saved, rows, [specs[k] for k in slots], radii[slots])
    for name in BatchState.EVOLVING:
        target = getattr(state, name)
        values = target.numpy()
        view = values if name.startswith("trial_") else values.reshape(state.T, state.N, *values.shape[1:])
        if name not in saved and name in ADDED_STATE:
            continue  # a checkpoint from before this array existed: it keeps its fresh value
        rows_values = saved[name][rows]
        if name == "pairs":  # indices within the trial -> this batch's slot indices
            rows_values = rows_values + (slots.astype(np.int32) * state.N)[:, None, None]
        view[slots] = rows_values
        target.assign(values)
