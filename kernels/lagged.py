"""The lagged solver's RK stages: one Jacobi sweep a stage,

    v_i = (F_i + b sum_j v_j^prev) / (c R_i^2 + b n_i),

with the neighbours' velocities v_j^prev of the stage before (the 2017 reference
code; docs/numerics.md).  The last stage of a method of two stages or more is fused
with the end of the step (lagged_last_stage)."""

import functools
from types import SimpleNamespace

import warp as wp

# Forward-only kernels: no adjoints compiled (half the build time).
wp.set_module_options({"enable_backward": False})

from hopper.kernels.forces import force_functions
from hopper.kernels.stage import stage_functions
from hopper.kernels.step_end import step_end_kernels

STAGE_LAUNCH_BOUNDS = (128, 9)
"""CUDA __launch_bounds__ of the lagged RK stage kernel, (threads per block, min
blocks per SM), or None to let the compiler choose.  (128, 9) caps it at 56
registers a thread for float64 on sm_90: 1,152 threads an SM, so a 1024 x 800
launch is 5.39 waves (6) instead of 6.06 (7) at (256, 4)'s 64 registers, and a wave
begun is a wave paid for in this latency-bound kernel (measured gain:
BENCHMARKS.md, "Optimisations tried").  A register cap changes only speed, never
the arithmetic.  Launches use the bounds' threads a block (stage.launch_block_dim)."""
LAST_STAGE_LAUNCH_BOUNDS = (128, 7)
"""CUDA __launch_bounds__ of lagged_last_stage (threads per block, min blocks per
SM), or None for the compiler's choice.  Uncapped it takes 91 registers a thread for
float64 on sm_90 (2 blocks of 256 per SM); (128, 7) caps it at 72, 896 threads an SM,
so a 1024 x 800 launch is 6.93 waves (7) instead of 9 at (256, 3)'s 80 registers
(measured gain: BENCHMARKS.md, "Optimisations tried").  Speed only, never the
arithmetic."""


@functools.cache
def lagged_kernels(scalar):
    """The lagged stage's kernels for one scalar type (wp.float64 or wp.float32)."""
    ff = force_functions(scalar)
    vec2, Model = ff.vec2, ff.Model
    sf = stage_functions(scalar)
    gather, advance, rest_row = sf.gather, sf.advance, sf.rest_row
    se = step_end_kernels(scalar)
    StepEnd, commit_particle = se.StepEnd, se.commit_particle

    @wp.func
    def lagged_row(
        i: int,
        m: Model,
        x_in: wp.array(dtype=vec2),
        v_nbr: wp.array(dtype=vec2),
        x0: wp.array(dtype=vec2),
        radius: wp.array(dtype=scalar),
        nbr: wp.array2d(dtype=wp.int32),
        nbr_count: wp.array(dtype=wp.int32),
        g: scalar,
        exit_half: scalar,
        floor_on: int,
        dt: scalar,
        a_next: scalar,
        b_stage: scalar,
        first: int,
        last: int,
        v_out: wp.array(dtype=vec2),
        ksum: wp.array(dtype=vec2),
        x_out: wp.array(dtype=vec2),
    ):
        """One lagged RK stage of running particle i (lagged_stage's body)."""
        force, diag, vsum = gather(i, x_in, v_nbr, radius, nbr, nbr_count, g, exit_half, floor_on, m)
        v = (force + vsum) / diag
        v_out[i] = v
        advance(i, v, x0, ksum, x_out, dt, a_next, b_stage, first, last)

    @wp.kernel(launch_bounds=STAGE_LAUNCH_BOUNDS)
    def lagged_stage(
        m: Model,
        x_in: wp.array(dtype=vec2),  # stage positions [<R>], (P,)
        v_nbr: wp.array(dtype=vec2),  # previous stage's velocities [<R>/time], (P,)
        x0: wp.array(dtype=vec2),  # positions at the start of the step, (P,)
        radius: wp.array(dtype=scalar),  # (P,)
        alive: wp.array(dtype=wp.int32),  # (P,)
        n_per_trial: int,  # N: particle i belongs to trial i // N
        nbr: wp.array2d(dtype=wp.int32),
        nbr_count: wp.array(dtype=wp.int32),
        trial_running: wp.array(dtype=wp.int32),  # (T,)
        trial_g: wp.array(dtype=scalar),  # (T,)
        trial_exit_half: wp.array(dtype=scalar),  # (T,)
        trial_floor: wp.array(dtype=wp.int32),  # (T,)
        dt: scalar,
        a_next: scalar,
        b_stage: scalar,
        first: int,
        last: int,
        reverse: int,  # 1: thread k takes particle P - 1 - k (hopper/config.py Tuning.alternate_sweeps)
        v_out: wp.array(dtype=vec2),  # out: this stage's velocities, (P,)
        ksum: wp.array(dtype=vec2),  # in/out: sum_s b_s k_s, (P,)
        x_out: wp.array(dtype=vec2),  # out: next stage's positions, (P,)
    ):
        i = wp.tid()
        if reverse != 0:
            i = x0.shape[0] - 1 - i
        t = i // n_per_trial
        if alive[i] == 0 or trial_running[t] == 0:
            rest_row(i, x0, v_out, x_out)
            return
        lagged_row(i, m, x_in, v_nbr, x0, radius, nbr, nbr_count, trial_g[t], trial_exit_half[t], trial_floor[t],
                   dt, a_next, b_stage, first, last, v_out, ksum, x_out)  # fmt: skip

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

    return SimpleNamespace(
        lagged_row=lagged_row, lagged_stage=lagged_stage, lagged_last_row=lagged_last_row, lagged_last_stage=lagged_last_stage
    )
