"""Verlet neighbour lists of a batch, built from a hash grid (kernels/neighbors.py).

As jax-md's ``partition.neighbor_list``: allocate once, update between chunks, and
grow (reallocate) when a list overflows.  Every trial lives in a plane of its own
in the grid (z = 3 t), so that no list crosses trials; removed particles sit in one
more plane.
"""

from __future__ import annotations

import math

import numpy as np
import warp as wp

from hopper.engine.state import BatchState
from hopper.kernels.neighbors import neighbor_kernels

INITIAL_CAPACITY = 24
"""Neighbours a list holds before its first overflow."""


class NeighborList:
    """The lists of one batch state.

    Arrays:
        nbr: int32 (P, capacity), slot indices of each particle's neighbours within
            `cutoff` at the last update (one row per particle: slot-major rows
            measured 7 % slower on the H100, BENCHMARKS.md).
        nbr_count: int32 (P,), the length of each list.
        x_ref: vec2 (P,) [<R>], the positions at the last update (a list is stale
            once a particle moved skin/2 from there).
        points: vec3 (P,) [<R>], each particle's point in the grid.
        overflow: int32 (1,), the longest list found by the last build.

    cutoff [<R>]: coupling_range * 2 R_max + skin; cell [<R>]: the grid's cell size.
    """

    def __init__(self, scalar, state: BatchState, cutoff: float, device, capacity: int = INITIAL_CAPACITY):
        self.kernels = neighbor_kernels(scalar)
        self.scalar = scalar
        self.device = device
        self.cutoff = cutoff
        self.cell = cutoff * 1.001 + 1e-3
        self.max_nbr = capacity
        self.allocate(state)

    def allocate(self, state: BatchState) -> None:
        """Buffers for `state` (a new batch, or one compacted), and a grid sized to
        the scene so that one trial rarely wraps onto itself."""
        vec2 = state.x.dtype
        P, T = state.P, state.T
        self.x_ref = wp.zeros(P, dtype=vec2)
        self.points = wp.zeros(P, dtype=wp.vec3)
        self.nbr = wp.zeros((P, self.max_nbr), dtype=wp.int32)
        self.nbr_count = wp.zeros(P, dtype=wp.int32)
        self.overflow = wp.zeros(1, dtype=wp.int32)
        # removed particles are parked far below; they still count in the extent
        x = state.x.numpy()[state.alive.numpy() != 0]
        extent = (np.ptp(x, axis=0) if len(x) else np.zeros(2)) + 2 * self.cell + 20.0
        dims = [min(256, 1 << max(2, int(math.ceil(math.log2(e / self.cell + 1))))) for e in extent]
        self.grid = wp.HashGrid(dims[0], dims[1], 3 * T + 1, device=self.device)  # + 1: removed particles' plane

    def lift_points(self, state: BatchState) -> None:
        """An update's first part: every particle's point in the grid (its trial's plane)."""
        wp.launch(self.kernels.lift_points, dim=state.P,
                  inputs=[state.x, state.alive, state.trial_slot, state.T, self.cell, self.points])  # fmt: skip

    def build_lists(self, state: BatchState) -> None:
        """An update's third part, after the grid's build: the lists from the grid,
        and the longest list seen into `overflow`."""
        self.overflow.zero_()
        wp.launch(
            self.kernels.build_lists,
            dim=state.P,
            inputs=[self.grid.id, self.points, state.x, state.alive, state.trial_slot, state.trial_running,
                    self.scalar(self.cutoff), float(self.cutoff + 1e-3)],
            outputs=[self.nbr, self.nbr_count, self.x_ref, self.overflow],
        )  # fmt: skip

    def update(self, state: BatchState) -> bool:
        """Rebuild the lists at the current positions, growing them until none
        overflows.  True if `nbr` was reallocated (a captured step holding the old
        one must be captured again)."""
        grown = False
        while True:
            self.lift_points(state)
            self.grid.build(self.points, self.cell)
            self.build_lists(state)
            longest = int(self.overflow.numpy()[0])
            if longest <= self.max_nbr:
                return grown
            self.max_nbr = longest + 8
            self.nbr = wp.zeros((state.P, self.max_nbr), dtype=wp.int32, device=self.device)
            grown = True
