"""The end of a step: commit each running particle's step, test it for blow-up and
chatter, mark exits and removals, and write the per-particle values that the
per-trial reductions take (trial_state.py reduce_trials)."""

import functools
from types import SimpleNamespace

import warp as wp

# Forward-only kernels: no adjoints compiled (half the build time).
wp.set_module_options({"enable_backward": False})

from hopper.kernels.forces import force_functions
from hopper.outcomes import Status

# Trial status codes (trial_status array), as plain ints for the kernels.
SETTLING, FLOWING = int(Status.SETTLING), int(Status.FLOWING)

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


@functools.cache
def step_end_kernels(scalar):
    """The end-of-step struct, functions and kernel for one scalar type (wp.float64 or wp.float32)."""
    vec2 = force_functions(scalar).vec2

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

    return SimpleNamespace(max_into=max_into, StepEnd=StepEnd, commit_particle=commit_particle, finalize_step=finalize_step)
