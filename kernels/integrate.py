"""End-of-step bookkeeping: commit the step, exits, removal, per-trial reductions
and the per-trial state machine (settle -> flow -> clogged / drained / timeout).

All per-trial reductions are maxima or integer counts, taken by one tile block per
trial (reduce_trials): both are exact in any order, so they repeat bit for bit run
to run.
"""


import functools
from dataclasses import dataclass
from types import SimpleNamespace

import warp as wp

# Forward-only kernels: no adjoints compiled (half the build time).
wp.set_module_options({"enable_backward": False})

from hopper.outcomes import Status
from hopper.kernels.forces import PAIRS_LISTED, force_functions
from hopper.kernels.solve import REDUCE_TILE, solve_kernels

LAST_STAGE_LAUNCH_BOUNDS = (128, 7)
"""CUDA __launch_bounds__ of lagged_last_stage (threads per block, min blocks per
SM), or None for the compiler's choice.  Uncapped it takes 91 registers a thread for
float64 on sm_90 (2 blocks of 256 per SM); (128, 7) caps it at 72, 896 threads an SM,
so a 1024 x 800 launch is 6.93 waves (7) instead of 9 at (256, 3)'s 80 registers
(measured gain: BENCHMARKS.md, "Optimisations tried").  Speed only, never the
arithmetic."""

# Trial status codes (trial_status array), as plain ints for the kernels.
SETTLING, FLOWING, CLOGGED, DRAINED, TIMEOUT, UNSTABLE = (int(s) for s in Status)

BLOW_UP = 1
"""trial_unstable code: a non-finite value, or a step longer than min(R/2, skin/2)."""
CHATTER = 2
"""trial_unstable code: a particle's step velocity reversed at every one of
CHATTER_STEPS consecutive steps without decaying (bounded step-to-step
oscillation past an explicit method's stability limit)."""
CHATTER_STEPS = 32
"""Consecutive reversals of a particle's step velocity that make a chatter
check: a mode alternating in sign decays as |R(lambda dt)|^steps; one that has
not halved in 32 steps has |R| > 0.978 (Euler within 1.1 % of its limit).  RK4's
and Heun's R(z) are positive on their real stability intervals (a physical mode
never alternates) and Euler's alternates only for 1 < lambda dt < 2, decaying."""
CHATTER_FLOOR = 1e-3
"""Reversals count only at step speeds above this many g: below it rounding noise
alternates harmlessly (a stable Euler step with 1 < lambda dt < 2 keeps it so)."""

PARKED_DEPTH = 1.0e6
"""A removed particle is moved this far [<R>] straight down, beyond any list
cutoff, so that it touches and couples to no particle still computed.  The
removed keep their relative places (no pile-up at one point: a new simulation
started from a state's positions sees a sparse column far below, removed in
its first step, as before)."""

CLOG_SPEED = 0
"""Clog test on |v| (paper)."""
CLOG_VY = 1
"""Clog and settle tests on |v_y| of the step's mean velocity (2017 code)."""

REFRESH_EVERY = 0.02
"""The 2017 code refreshes its contact list once the distance fallen g t since the
last refresh exceeds this [<R>] (Physics.pair_list = 'weeks2017')."""
REBUILD_FLOWING = 0.2
"""... or since its last candidate-list rebuild exceeds this while flowing [<R>]."""
REBUILD_SETTLING = 0.002
"""... or this while settling [<R>]."""


@dataclass(frozen=True)
class Tableau:
    """An explicit Runge-Kutta method whose stage s+1 depends on stage s only:
    x_{s+1} = x0 + a[s+1] dt k_s, x_new = x0 + dt sum_s b[s] k_s."""

    name: str
    a: tuple[float, ...]
    b: tuple[float, ...]
    order: int

    @property
    def stages(self) -> int:
        return len(self.b)


STABILITY_BOUNDARY = {"euler": 2.0, "heun": 2.0, "rk4": 2.785293563405282}
"""Where the real negative axis leaves the stability region of each explicit method:
|R(z)| <= 1 for -boundary <= z <= 0 (R(z) = 1 + z, 1 + z + z^2/2, and the degree-4
Taylor polynomial).  A mode decaying at rate lambda is stable for lambda dt <= boundary.
The implicit method has none (A-stable on these modes)."""

TABLEAUX = {
    "euler": Tableau("euler", (0.0,), (1.0,), 1),
    "heun": Tableau("heun", (0.0, 1.0), (0.5, 0.5), 2),
    "rk4": Tableau("rk4", (0.0, 0.5, 0.5, 1.0), (1.0 / 6.0, 1.0 / 3.0, 1.0 / 3.0, 1.0 / 6.0), 4),
    # linearly implicit Euler: one force evaluation a step; solved, not staged
    "implicit": Tableau("implicit", (0.0,), (1.0,), 1),
}


@functools.cache
def integrate_kernels(scalar):
    ff = force_functions(scalar)
    vec2, Model = ff.vec2, ff.Model
    gather = solve_kernels(scalar).gather

    @wp.func
    def max_into(target: wp.array(dtype=scalar), k: int, value: scalar):
        """target[k] = max(target[k], value), for the chunk's maximum speed (one
        address for the whole batch, kept across the steps of a chunk).  The plain
        read first skips the atomic where it cannot win: a float atomic max is a
        compare-and-swap loop.  Useless for maxima reset every step (every thread
        then reads 0 and wins), which is why the per-trial maxima are tile
        reductions (reduce_trials).  Order independent: values only grow."""
        if value > target[k]:
            wp.atomic_max(target, k, value)

    @wp.struct
    class StepEnd:
        """What the end of a step reads and writes besides the step's result: the
        arrays and constants of finalize_step and lagged_last_stage."""

        radius: wp.array(dtype=scalar)  # [<R>], (P,)
        trial_status: wp.array(dtype=wp.int32)  # (T,)
        trial_time: wp.array(dtype=wp.float64)  # time since opening, before this step, (T,)
        x_ref: wp.array(dtype=vec2)  # positions when the lists were built, (P,)
        dt: scalar
        skin_half: scalar  # skin / 2: lists stale beyond this displacement [<R>]
        removal_y: scalar  # particles below it are removed [<R>]
        clog_component: int  # CLOG_SPEED or CLOG_VY
        x: wp.array(dtype=vec2)  # out: committed positions [<R>], (P,)
        v_last: wp.array(dtype=vec2)  # out: last stage velocity (lagged warm start), (P,)
        v_step: wp.array(dtype=vec2)  # in/out: the step's mean velocity (in: the previous step's), (P,)
        reversals: wp.array(dtype=wp.int32)  # in/out: consecutive reversals of v_step, (P,)
        reversal_speed: wp.array(dtype=scalar)  # in/out: |v_step| at the first of them, (P,) [<R>/time]
        alive: wp.array(dtype=wp.int32)  # in/out, (P,)
        exited: wp.array(dtype=wp.int32)  # in/out, (P,)
        exit_time: wp.array(dtype=wp.float64)  # in/out, (P,)
        part_vmax: wp.array(dtype=scalar)  # out: clog metric / g above the exit, else 0, (P,)
        part_vymax: wp.array(dtype=scalar)  # out: |v_y| / g above the exit, else 0, (P,)
        part_in_hopper: wp.array(dtype=scalar)  # out: 1 if not yet out, else 0, (P,)
        trial_unstable: wp.array(dtype=wp.int32)  # out, (T,)
        chunk_vmax: wp.array(dtype=scalar)  # out: (1,) max speed over the chunk
        stale: wp.array(dtype=wp.int32)  # out: (1,) some list went stale
        check_mode: int  # 1: removal only at steps whose trial_check is set (Protocol.check_every)
        settle_step_test: int  # 0: no step-length test while settling (Scene.fill = weeks2017)
        trial_check: wp.array(dtype=wp.int32)  # (T,) 1: this step makes the tests and removals
        trial_removed: wp.array(dtype=wp.int32)  # out: (T,) 1 once a particle of the trial is removed

    @wp.func
    def commit_particle(i: int, t: int, p: vec2, ve: vec2, vs: vec2, g: scalar, e: StepEnd):
        """End of step for running particle i of trial t (gravity g): commit the
        step's result positions p and mean velocity ve (= sum_s b_s k_s), keep the
        last stage's velocity vs, test chatter and blow-up, mark exits and removals,
        and write (and return) the per-particle values that reduce_trials reduces:
        in the hopper (0 or 1), clog metric / g, |v_y| / g."""
        ve_old = e.v_step[i]
        e.x[i] = p
        e.v_last[i] = vs
        e.v_step[i] = ve
        speed = wp.length(ve)
        # chatter: the step velocity turned by more than 120 degrees at every one of
        # CHATTER_STEPS steps and kept at least half its speed (CHATTER_STEPS doc)
        if speed > scalar(CHATTER_FLOOR) * g and wp.dot(ve, ve_old) < scalar(-0.5) * speed * wp.length(ve_old):
            n_rev = e.reversals[i] + 1
            if n_rev == 1:
                e.reversal_speed[i] = speed
            if n_rev >= CHATTER_STEPS:
                if speed >= scalar(0.5) * e.reversal_speed[i]:
                    wp.atomic_max(e.trial_unstable, t, CHATTER)
                n_rev = 0
            e.reversals[i] = n_rev
        else:
            e.reversals[i] = 0
        # The rest tests read the larger of the step's mean velocity and its last
        # stage's: past an explicit method's stability limit the step map can have
        # a spurious fixed point, sum_s b_s k_s = 0 with the stages themselves far
        # from rest; at a true rest every stage vanishes.
        rest_speed = wp.max(speed, wp.length(vs))
        rest_vy = wp.max(wp.abs(ve[1]), wp.abs(vs[1]))
        # A step longer than half a radius or half the skin is a blow-up or a step
        # no neighbour list can follow, except while settling from the 2017 code's
        # fill, whose floor flings the particles under it upward (the lists are
        # fresh at every step then: the chunk is one step).  Non-finite values fail
        # the position test below too.
        if not (speed * e.dt < wp.min(scalar(0.5) * e.radius[i], e.skin_half)):
            if e.settle_step_test != 0 or e.trial_status[t] != SETTLING:
                wp.atomic_max(e.trial_unstable, t, BLOW_UP)
        if not (wp.abs(p[0]) + wp.abs(p[1]) < scalar(1.0e7)):
            wp.atomic_max(e.trial_unstable, t, BLOW_UP)
        # The per-trial count and maxima of these are taken by reduce_trials (a
        # tile reduction per trial), not by atomics here: 800 particles of a trial
        # hitting one counter every step serialise (BENCHMARKS.md, "Optimisations tried").
        # A particle that has left writes zeros, which it then keeps once dead.
        in_hopper = scalar(0.0)
        metric = scalar(0.0)
        vy = scalar(0.0)
        if e.exited[i] == 0:
            if e.trial_status[t] == FLOWING and p[1] < scalar(0.0):
                e.exited[i] = 1
                e.exit_time[i] = e.trial_time[t] + wp.float64(e.dt)
            else:
                in_hopper = scalar(1.0)
                if p[1] > scalar(0.0):
                    if e.clog_component == CLOG_VY:
                        # the 2017 code's test: the stored (mean) velocity's |v_y|
                        vy = wp.abs(ve[1]) / g
                        metric = vy
                    else:
                        vy = rest_vy / g
                        metric = rest_speed / g
        e.part_in_hopper[i] = in_hopper
        e.part_vmax[i] = metric
        e.part_vymax[i] = vy
        if p[1] < e.removal_y and (e.check_mode == 0 or e.trial_check[t] != 0):
            e.alive[i] = 0
            e.trial_removed[t] = 1
            # parked out of everyone's reach: the force loops then need no alive
            # test of their neighbours (one dependent load less per pair; lists
            # built before it left still hold it until the next rebuild)
            e.x[i] = vec2(p[0], p[1] - scalar(PARKED_DEPTH))
        max_into(e.chunk_vmax, 0, speed)
        d = p - e.x_ref[i]
        if wp.dot(d, d) > e.skin_half * e.skin_half:
            e.stale[0] = 1
        return in_hopper, metric, vy

    @wp.func
    def lagged_last_row(
        i: int,
        t: int,
        m: Model,
        x_in: wp.array(dtype=vec2),
        v_nbr: wp.array(dtype=vec2),
        nbr: wp.array2d(dtype=wp.int32),
        nbr_count: wp.array(dtype=wp.int32),
        g: scalar,
        exit_half: scalar,
        floor_on: int,
        ksum: wp.array(dtype=vec2),
        b_stage: scalar,
        e: StepEnd,
    ):
        """The lagged solver's last RK stage of running particle i and its commit
        (lagged_last_stage's body)."""
        force, diag, vsum = gather(i, x_in, v_nbr, e.radius, nbr, nbr_count, g, exit_half, floor_on, m)
        v = (force + vsum) / diag
        ks = ksum[i] + b_stage * v
        return commit_particle(i, t, e.x[i] + e.dt * ks, ks, v, g, e)

    @wp.kernel
    def finalize_step(
        x_new: wp.array(dtype=vec2),  # the step's result positions [<R>], (P,)
        v_stage: wp.array(dtype=vec2),  # the last stage's velocities [<R>/time], (P,)
        ksum: wp.array(dtype=vec2),  # sum_s b_s k_s: the step's mean velocity, (P,)
        trial_slot: wp.array(dtype=wp.int32),  # (P,)
        trial_running: wp.array(dtype=wp.int32),  # (T,)
        trial_g: wp.array(dtype=scalar),  # (T,)
        e: StepEnd,
    ):
        i = wp.tid()
        t = trial_slot[i]
        if e.alive[i] == 0 or trial_running[t] == 0:
            return
        commit_particle(i, t, x_new[i], ksum[i], v_stage[i], trial_g[t], e)

    @wp.kernel(launch_bounds=LAST_STAGE_LAUNCH_BOUNDS)
    def lagged_last_stage(
        m: Model,
        x_in: wp.array(dtype=vec2),  # last stage's positions [<R>], (P,)
        v_nbr: wp.array(dtype=vec2),  # previous stage's velocities [<R>/time], (P,)
        n_per_trial: int,  # N: particle i belongs to trial i // N
        nbr: wp.array2d(dtype=wp.int32),
        nbr_count: wp.array(dtype=wp.int32),
        trial_running: wp.array(dtype=wp.int32),  # (T,)
        trial_g: wp.array(dtype=scalar),  # (T,)
        trial_exit_half: wp.array(dtype=scalar),  # (T,)
        trial_floor: wp.array(dtype=wp.int32),  # (T,)
        ksum: wp.array(dtype=vec2),  # in: sum of b_s k_s over the earlier stages, (P,)
        b_stage: scalar,
        reverse: int,  # 1: thread k takes particle P - 1 - k (hopper/config.py Tuning.alternate_sweeps)
        e: StepEnd,  # e.x: in, positions at the start of the step; out, the committed ones
    ):
        """The lagged solver's last RK stage and finalize_step in one pass: the
        stage's velocity, the step's result x0 + dt sum_s b_s k_s, and its commit,
        without storing the stage's positions, velocities and sum for a second
        kernel to read back (the same arithmetic as lagged_stage + finalize_step,
        bit for bit).  For methods of two stages or more only: then x_in and v_nbr
        are other arrays than e.x and e.v_last, and the gather reads e.x only at
        particle i, so committing in place is safe."""
        i = wp.tid()
        if reverse != 0:
            i = x_in.shape[0] - 1 - i
        t = i // n_per_trial
        if e.alive[i] == 0 or trial_running[t] == 0:
            return
        lagged_last_row(i, t, m, x_in, v_nbr, nbr, nbr_count, trial_g[t], trial_exit_half[t], trial_floor[t], ksum, b_stage, e)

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
        max |v_y| < settle_speed, flow -> drained / clogged (max metric < clog_speed)
        / timeout, or unstable (docs/design.md#outcomes).  The settle, drain and clog tests run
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
            if check != 0 and in_hopper == 0:
                status = DRAINED
            elif check != 0 and u.trial_vmax[t] < u.clog_speed:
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
        StepEnd=StepEnd,
        TrialUpdate=TrialUpdate,
        commit_particle=commit_particle,
        lagged_last_row=lagged_last_row,
        update_trial=update_trial,
        finalize_step=finalize_step,
        lagged_last_stage=lagged_last_stage,
        reduce_trials=reduce_trials,
    )
