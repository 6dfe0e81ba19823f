"""A given start state instead of the seeded fill (`hopper sim --initial FILE`).

The state travels inside the configuration (:attr:`hopper.config.Protocol.initial_state`),
encoded exactly, so that an archive of such trials replays them from its own
configuration like any other (`hopper verify`).

File formats read by :func:`read_state_file`: NPZ (``numpy.savez``) or HDF5, with

- ``position``: (N, 2) float [<R>], the centres;
- ``radius``: (N,) float [<R>], positive;
- ``velocity``: (N, 2) float [<R> / (b<R>/F0)], optional (zero without it): the
  velocities the lagged solver's first stage starts from.
"""

from __future__ import annotations

import base64
import binascii
import os
from dataclasses import dataclass

import numpy as np

from hopper.config import ConfigError

PREFIX = "f8x5:"
"""Encoding of :attr:`Protocol.initial_state`: this prefix, then base64 of the
little-endian float64 columns x, y, vx, vy, R (N values each, column after column)."""


@dataclass(frozen=True)
class InitialState:
    """One trial's start: positions (N, 2) [<R>], radii (N,) [<R>], velocities (N, 2)
    [<R>/time], all float64."""

    position: np.ndarray
    radius: np.ndarray
    velocity: np.ndarray

    def __post_init__(self) -> None:
        n = len(self.radius)
        if n < 1:
            raise ConfigError("an initial state needs at least one particle")
        if self.position.shape != (n, 2) or self.velocity.shape != (n, 2) or self.radius.shape != (n,):
            raise ConfigError(
                f"initial state: position must be (N, 2), radius (N,) and velocity (N, 2); got {self.position.shape}, "
                f"{self.radius.shape} and {self.velocity.shape}"
            )
        for name in ("position", "radius", "velocity"):
            if not np.all(np.isfinite(getattr(self, name))):
                raise ConfigError(f"initial state: {name} holds a non-finite value")
        if np.any(self.radius <= 0):
            raise ConfigError("initial state: every radius must be positive")

    @property
    def n_particles(self) -> int:
        return len(self.radius)

    def encode(self) -> str:
        """The exact text form stored in the configuration."""
        cols = np.concatenate([self.position[:, 0], self.position[:, 1], self.velocity[:, 0], self.velocity[:, 1], self.radius])
        return PREFIX + base64.b64encode(cols.astype("<f8").tobytes()).decode("ascii")

    @classmethod
    def decode(cls, text: str) -> "InitialState":
        if not isinstance(text, str) or not text.startswith(PREFIX):
            raise ConfigError(f"initial_state must start with {PREFIX!r} (hopper.initial.InitialState.encode)")
        try:
            raw = base64.b64decode(text[len(PREFIX) :], validate=True)
        except (binascii.Error, ValueError):
            raise ConfigError("initial_state is not valid base64") from None
        if len(raw) == 0 or len(raw) % 40:
            raise ConfigError("initial_state does not hold 5 float64 columns of equal length")
        x, y, vx, vy, r = np.frombuffer(raw, "<f8").astype(np.float64).reshape(5, -1)
        return cls(np.column_stack([x, y]), r.copy(), np.column_stack([vx, vy]))


def read_state_file(path: str | os.PathLike) -> InitialState:
    """An :class:`InitialState` from an NPZ or HDF5 file (module docstring), or a
    one-line ConfigError naming what is wrong."""
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise ConfigError(f"--initial: no such file: {path}")
    arrays: dict[str, np.ndarray] = {}
    try:
        if path.endswith(".npz"):
            with np.load(path, allow_pickle=False) as z:
                arrays = {k: np.asarray(z[k]) for k in ("position", "radius", "velocity") if k in z.files}
        elif path.endswith((".h5", ".hdf5")):
            import h5py

            with h5py.File(path, "r") as f:
                arrays = {k: np.asarray(f[k][()]) for k in ("position", "radius", "velocity") if k in f}
        else:
            raise ConfigError(f"--initial must be a .npz, .h5 or .hdf5 file, got {path}")
    except ConfigError:
        raise
    except Exception as exc:  # a damaged or foreign file: one line, not a traceback
        raise ConfigError(f"--initial: cannot read {path}: {exc}".splitlines()[0]) from None
    for name in ("position", "radius"):
        if name not in arrays:
            raise ConfigError(f"--initial: {path} has no '{name}' array")
    try:
        position = arrays["position"].astype(np.float64)
        radius = arrays["radius"].astype(np.float64).reshape(-1)
        velocity = arrays["velocity"].astype(np.float64) if "velocity" in arrays else np.zeros_like(position)
    except (TypeError, ValueError):
        raise ConfigError(f"--initial: {path} holds non-numeric arrays") from None
    return InitialState(position, radius, velocity)
