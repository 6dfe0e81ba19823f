"""The per-trial state machine, after every step: settle -> flow (floor removed)
-> clogged / drained / timeout, or unstable (docs/design.md#outcomes), with the
schedules of the 2017 code's tests and contact list.

All per-trial reductions are maxima or integer counts, taken by one tile block per
trial (reduce_trials): both are exact in any order, so they repeat bit for bit run
to run.
"""

import functools
from types import SimpleNamespace

import warp as wp

# Forward-only kernels: no adjoints compiled (half the build time).
wp.set_module_options({"enable_backward": False})

from hopper.kernels.cg import REDUCE_TILE
from hopper.kernels.clog_certificate import CERT_END, CERT_OFF, certificate_functions
from hopper.kernels.forces import PAIRS_LISTED
from hopper.outcomes import Status

# Trial status codes (trial_status array), as plain ints for the kernels.
SETTLING, FLOWING, CLOGGED, DRAINED, TIMEOUT, UNSTABLE = (int(s) for s in Status)

REFRESH_EVERY = 0.02
"""The 2017 code refreshes its contact list once the distance fallen g t since the
last refresh exceeds this [<R>] (Physics.pair_list = 'weeks2017')."""
REBUILD_FLOWING = 0.2
"""... or since its last candidate-list rebuild exceeds this while flowing [<R>]."""
REBUILD_SETTLING = 0.002
"""... or this while settling [<R>]."""


@functools.cache
def trial_state_kernels(scalar):
    """The state machine's struct, functions and kernel for one scalar type (wp.float64 or wp.float32)."""
    kc = certificate_functions(scalar)

    @wp.struct
    class TrialUpdate:
        """The per-trial state machine's constants and (T,) arrays (update_trial)."""

        dt: wp.float64
        n_stages: int
        settle_speed: scalar  # [g]
        clog_speed: scalar  # [g]
        trial_max_time: wp.array(dtype=wp.float64)
        trial_max_settle: wp.array(dtype=wp.float64)
        trial_vmax: wp.array(dtype=scalar)  # in: max clog metric / g above the exit
        trial_vymax: wp.array(dtype=scalar)  # in: max |v_y| / g above the exit
        trial_in_hopper: wp.array(dtype=scalar)  # in: particles not yet out (an exact count)
        trial_unstable: wp.array(dtype=wp.int32)
        trial_status: wp.array(dtype=wp.int32)  # in/out
        trial_running: wp.array(dtype=wp.int32)  # out
        trial_floor: wp.array(dtype=wp.int32)  # out
        trial_time: wp.array(dtype=wp.float64)  # in/out: time since opening
        trial_settle_time: wp.array(dtype=wp.float64)  # in/out
        trial_steps: wp.array(dtype=wp.int64)  # in/out
        trial_evals: wp.array(dtype=wp.int64)  # in/out
        trial_remaining: wp.array(dtype=wp.int32)  # out: particles in the hopper
        trial_g: wp.array(dtype=scalar)  # (T,) gravity [F0]
        check_every: wp.float64  # Protocol.check_every [<R> fallen], or <= 0: tests after every step
        trial_check: wp.array(dtype=wp.int32)  # in/out: (T,) 1: this step makes the tests
        trial_check_timer: wp.array(dtype=wp.float64)  # in/out: (T,) distance fallen towards the next test
        pair_list: int  # PAIRS_LISTED: keep the 2017 code's refresh schedule of its contact list
        trial_rebuild_timer: wp.array(dtype=wp.float64)  # in/out: (T,) fallen since the candidate rebuild
        trial_refresh_timer: wp.array(dtype=wp.float64)  # in/out: (T,) fallen since the contact refresh
        trial_refresh: wp.array(dtype=wp.int32)  # out: (T,) 1: refresh the contact list before the next step
        trial_removed: wp.array(dtype=wp.int32)  # in/out: (T,) set by a removal, cleared here
        cert: kc.Certificate  # the certified clog test (kernels/clog_certificate.py); mode CERT_OFF: none

    @wp.func
    def next_check(timer: wp.array(dtype=wp.float64), t: int, fallen: wp.float64, every: wp.float64) -> int:
        """1 if the coming step makes the tests: the distance fallen since the last
        test, grown by the coming step's g dt, passes `every` (the 2017 code's frame
        timer, in its arithmetic: hopper/engine/state.py first_check)."""
        left = timer[t] + fallen
        due = 0
        if left > every:
            left = left - every
            due = 1
        timer[t] = left
        return due

    @wp.func
    def next_refresh(t: int, fallen: wp.float64, status: int, u: TrialUpdate) -> int:
        """1 if the 2017 code refreshes its contact list before the coming step: its
        two timers (distance fallen since the candidate rebuild and since the
        contact refresh) grown by this step's g dt, the rebuild's set to 10 after a
        removal, then tested in its order (rebuild first) and reset."""
        rebuild = u.trial_rebuild_timer[t] + fallen
        refresh = u.trial_refresh_timer[t] + fallen
        if u.trial_removed[t] != 0:
            rebuild = wp.float64(10.0)
            u.trial_removed[t] = 0
        limit = wp.float64(REBUILD_SETTLING)
        if status == FLOWING:
            limit = wp.float64(REBUILD_FLOWING)
        due = 0
        if rebuild > limit:
            rebuild = wp.float64(0.0)
            due = 1
        elif refresh > wp.float64(REFRESH_EVERY):
            refresh = wp.float64(0.0)
            due = 1
        u.trial_rebuild_timer[t] = rebuild
        u.trial_refresh_timer[t] = refresh
        return due

    @wp.func
    def update_trial(t: int, u: TrialUpdate):
        """Trial t after a step: count it, then settle -> flow (floor removed) once
        max |v_y| < settle_speed, flow -> drained / clogged (max metric < clog_speed,
        or, with Protocol.clog_test = 'certified', the clog certificate) / timeout,
        or unstable (docs/design.md#outcomes).  The settle, drain and clog tests run
        only at steps whose trial_check is set when check_every > 0.  Then the
        schedules of the step to come (check_every, the 2017 contact list)."""
        status = u.trial_status[t]
        if status > FLOWING:
            return
        u.trial_steps[t] = u.trial_steps[t] + wp.int64(1)
        u.trial_evals[t] = u.trial_evals[t] + wp.int64(u.n_stages)
        in_hopper = wp.int32(u.trial_in_hopper[t])
        u.trial_remaining[t] = in_hopper
        check = 1
        if u.check_every > wp.float64(0.0):
            check = u.trial_check[t]
        if u.trial_unstable[t] != 0:
            status = UNSTABLE
        elif status == SETTLING:
            st = u.trial_settle_time[t] + u.dt
            u.trial_settle_time[t] = st
            if check != 0 and u.trial_vymax[t] < u.settle_speed:
                status = FLOWING
                u.trial_floor[t] = 0
            elif st >= u.trial_max_settle[t]:
                status = TIMEOUT
        else:
            tt = u.trial_time[t] + u.dt
            u.trial_time[t] = tt
            certified = 0
            if check != 0 and u.cert.mode != CERT_OFF:
                certified = kc.certify(
                    t,
                    wp.float64(u.trial_vmax[t]),
                    in_hopper,
                    tt,
                    u.trial_steps[t],
                    u.trial_max_time[t],
                    wp.float64(u.clog_speed),
                    u.cert,
                )
            if check != 0 and in_hopper == 0:
                status = DRAINED
            elif check != 0 and u.trial_vmax[t] < u.clog_speed:
                status = CLOGGED
            elif certified != 0 and u.cert.mode == CERT_END:
                status = CLOGGED
            elif tt >= u.trial_max_time[t]:
                status = TIMEOUT
        u.trial_status[t] = status
        if status > FLOWING:
            u.trial_running[t] = 0
            return
        fallen = wp.float64(u.trial_g[t]) * u.dt
        if u.check_every > wp.float64(0.0):
            u.trial_check[t] = next_check(u.trial_check_timer, t, fallen, u.check_every)
        if u.pair_list == PAIRS_LISTED:
            u.trial_refresh[t] = next_refresh(t, fallen, status, u)

    @wp.kernel
    def reduce_trials(
        part_in_hopper: wp.array2d(dtype=scalar),  # (T, N) finalize_step's per-particle values
        part_vmax: wp.array2d(dtype=scalar),
        part_vymax: wp.array2d(dtype=scalar),
        n: int,
        u: TrialUpdate,  # out: u.trial_in_hopper (T,) row sums, u.trial_vmax, u.trial_vymax (T,) row maxima
    ):
        """Per trial: particles in the hopper and the two maxima, one tile block
        per trial, then the trial's state machine (update_trial) in the same block:
        one launch a step less than a kernel of its own.  Each lane first folds its
        own elements of the row's tiles (independent loads, no block sync), then
        one block reduction per quantity: three instead of three a tile.  Sums of
        0/1 and maxima are exact in any order: the results are those of the
        atomics they replace, bit for bit.  Tiles past a row's end load zeros,
        which neither sums nor maxima of values >= 0 notice."""
        t, lane = wp.tid()
        counts = wp.tile_zeros(shape=REDUCE_TILE, dtype=scalar)
        vmaxes = wp.tile_zeros(shape=REDUCE_TILE, dtype=scalar)
        vymaxes = wp.tile_zeros(shape=REDUCE_TILE, dtype=scalar)
        for j in range(0, n, REDUCE_TILE):
            counts += wp.tile_load(part_in_hopper[t], shape=REDUCE_TILE, offset=j)
            vmaxes = wp.tile_map(wp.max, vmaxes, wp.tile_load(part_vmax[t], shape=REDUCE_TILE, offset=j))
            vymaxes = wp.tile_map(wp.max, vymaxes, wp.tile_load(part_vymax[t], shape=REDUCE_TILE, offset=j))
        count = wp.tile_sum(counts)
        vmax = wp.tile_max(vmaxes)
        vymax = wp.tile_max(vymaxes)
        # broadcast to every lane (a block sync), so that one lane writes and reads them
        in_hopper = wp.tile_extract(count, 0)
        vmax_t = wp.tile_extract(vmax, 0)
        vymax_t = wp.tile_extract(vymax, 0)
        if lane == 0:
            u.trial_in_hopper[t] = in_hopper
            u.trial_vmax[t] = vmax_t
            u.trial_vymax[t] = vymax_t
            update_trial(t, u)

    return SimpleNamespace(
        TrialUpdate=TrialUpdate,
        next_check=next_check,
        next_refresh=next_refresh,
        update_trial=update_trial,
        reduce_trials=reduce_trials,
    )
