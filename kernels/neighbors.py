"""Neighbour lists with a Verlet skin, from Warp's hash grid.

Trials of a batch share one `wp.HashGrid`: trial k's particles are lifted to the
plane z = (3k + 1.5) h, h the cell size, so that a query (radius <= h) never
reaches another trial's cells; particles that left the computation go to the
plane z = (3T + 0.5) h, T the batch size, which no query reaches (the grid has
3T + 1 planes).  Each list is sorted by particle index, so force
sums run in an order that does not depend on the hash grid, the batch size or
when the list was rebuilt: results are bit-identical across batch sizes.
"""

import functools
from types import SimpleNamespace

import warp as wp

# Forward-only kernels: no adjoints compiled (half the build time).
wp.set_module_options({"enable_backward": False})


@functools.cache
def neighbor_kernels(scalar):
    vec2 = wp.types.vector(2, scalar)

    @wp.kernel
    def lift_points(
        x: wp.array(dtype=vec2),  # positions [<R>], (P,)
        alive: wp.array(dtype=wp.int32),  # 1 while the particle is computed, (P,)
        trial_slot: wp.array(dtype=wp.int32),  # index of the particle's trial in the batch, (P,)
        n_trials: int,  # T, the batch size
        cell: float,  # hash-grid cell size [<R>]
        points: wp.array(dtype=wp.vec3),  # out: lifted points, (P,) float32
    ):
        i = wp.tid()
        p = x[i]
        plane = float(trial_slot[i]) * 3.0 + 1.5
        if alive[i] == 0:
            # removed particles (parked far below, finalize_step) would otherwise
            # fill the cells that the wrapped coordinates of the pile map to
            plane = float(n_trials) * 3.0 + 0.5
        points[i] = wp.vec3(float(p[0]), float(p[1]), plane * cell)

    @wp.kernel
    def build_lists(
        grid: wp.uint64,
        points: wp.array(dtype=wp.vec3),
        x: wp.array(dtype=vec2),  # positions [<R>], (P,)
        alive: wp.array(dtype=wp.int32),  # 1 while the particle is computed, (P,)
        trial_slot: wp.array(dtype=wp.int32),  # (P,)
        trial_running: wp.array(dtype=wp.int32),  # 1 while the trial runs, (T,)
        cutoff: scalar,  # list radius = interaction range + skin [<R>]
        query_radius: float,
        nbr: wp.array2d(dtype=wp.int32),  # out: neighbour indices, (P, max_nbr)
        nbr_count: wp.array(dtype=wp.int32),  # out: (P,)
        x_ref: wp.array(dtype=vec2),  # out: positions at build time, (P,)
        overflow: wp.array(dtype=wp.int32),  # out: max list length seen, (1,)
    ):
        i = wp.tid()
        nbr_count[i] = 0
        x_ref[i] = x[i]
        if alive[i] == 0 or trial_running[trial_slot[i]] == 0:
            return
        max_nbr = nbr.shape[1]
        xi = x[i]
        ti = trial_slot[i]
        c2 = cutoff * cutoff
        count = int(0)
        query = wp.hash_grid_query(grid, points[i], query_radius)
        j = int(0)
        while wp.hash_grid_query_next(query, j):
            if j != i and trial_slot[j] == ti and alive[j] != 0:
                d = x[j] - xi
                if wp.dot(d, d) < c2:
                    if count < max_nbr:
                        nbr[i, count] = j
                    count += 1
        if count > max_nbr:
            wp.atomic_max(overflow, 0, count)
        n = wp.min(count, max_nbr)
        # insertion sort by index: a summation order independent of the grid
        for a in range(1, n):
            key = nbr[i, a]
            b = a - 1
            while b >= 0:
                if nbr[i, b] <= key:
                    break
                nbr[i, b + 1] = nbr[i, b]
                b -= 1
            nbr[i, b + 1] = key
        nbr_count[i] = n

    @wp.kernel
    def refresh_pairs(
        x: wp.array(dtype=vec2),  # positions at the start of the step [<R>], (P,)
        radius: wp.array(dtype=scalar),  # [<R>], (P,)
        alive: wp.array(dtype=wp.int32),  # (P,)
        n_per_trial: int,  # N: particle i belongs to trial i // N
        trial_running: wp.array(dtype=wp.int32),  # (T,)
        trial_refresh: wp.array(dtype=wp.int32),  # (T,) 1: refresh this trial's contact list now
        pair_range: scalar,  # pairs closer than pair_range (R_i + R_j) are listed
        nbr: wp.array2d(dtype=wp.int32),  # the neighbour lists (a valid superset), (P, max_nbr)
        nbr_count: wp.array(dtype=wp.int32),  # (P,)
        pairs: wp.array2d(dtype=wp.int32),  # in/out: the contact lists, (P, max_pairs)
        pair_count: wp.array(dtype=wp.int32),  # in/out: (P,)
        overflow: wp.array(dtype=wp.int32),  # out: (1,) longest contact list that did not fit
    ):
        """The 2017 code's contact list (Physics.pair_list = 'weeks2017'): for the
        trials due, the pairs closer than pair_range (R_i + R_j) now, taken from the
        neighbour lists (sorted by index, so the contact lists are too).  Between
        refreshes the lists stand while the particles move."""
        i = wp.tid()
        t = i // n_per_trial
        if trial_refresh[t] == 0 or trial_running[t] == 0:
            return
        if alive[i] == 0:
            pair_count[i] = 0
            return
        xi = x[i]
        ri = radius[i]
        count = int(0)
        for k in range(nbr_count[i]):
            j = nbr[i, k]
            d = x[j] - xi
            s = pair_range * (ri + radius[j])
            if wp.dot(d, d) < s * s:
                if count < pairs.shape[1]:
                    pairs[i, count] = j
                count += 1
        if count > pairs.shape[1]:
            wp.atomic_max(overflow, 0, count)
        pair_count[i] = wp.min(count, pairs.shape[1])

    return SimpleNamespace(lift_points=lift_points, build_lists=build_lists, refresh_pairs=refresh_pairs)
