"""Whole steps of the lagged solver with one thread block per trial.

The per-particle kernels launch once per RK stage (then the end of step, the
per-trial reductions and the state machine): seven launches a step, each a full
pass over every trial's particles with the GPU drained between them.  Here one
launch runs a whole chunk of steps: block t owns trial t's particles
t*N .. t*N + N - 1 (each thread a strided share of them), and the block barrier
between stages replaces the kernel boundary.  A trial's state stays in its SM's
L1 across the stages and steps of the chunk, the per-trial reductions are block
reductions, and the state machine runs in the block at every step.

The arithmetic is the per-particle kernels' (the same Warp functions in the same
order: kernels/solve.py lagged_row, kernels/integrate.py lagged_last_row and
update_trial), so results are bit-identical to them; sums over a trial's
particles are of 0/1 values, and maxima, both exact in any order.

On the CPU, Warp runs a block of one thread: a trial's steps run in sequence.

Opt-in (hopper/engine.py BLOCK_STEPS): on an H200 at 1024 trials x 800 particles it
ran 1.2e9 particle-steps/s against 1.79e9 for the per-particle kernels (BENCHMARKS.md,
session 8).  Likely why: 1024 blocks fill 6 per SM x 132 SMs = 792 slots 1.3 times,
so a chunk's second wave runs on a mostly idle GPU; the kernel spills at 64 registers
(148 uncapped); and a block's warps wait for its slowest at every barrier.
"""


import functools

import warp as wp

# Forward-only kernels: no adjoints compiled (half the build time).
wp.set_module_options({"enable_backward": False})

from hopper.kernels.forces import force_functions
from hopper.kernels.integrate import integrate_kernels
from hopper.kernels.solve import solve_kernels

BLOCK_REGISTERS = 64
"""Registers a thread the block kernel is held to on CUDA, through
__launch_bounds__(block_dim, 65536 // (64 block_dim)) (N = 800: 160 threads, 6 blocks
an SM): the per-particle stage kernel ran fastest at 64 (BENCHMARKS.md, session 7);
uncapped the block kernel takes 148.  Speed only, never the arithmetic.  None: the
compiler's choice."""

SMEM_SPILLING = True
"""Let the CUDA compiler spill registers to shared memory rather than to local
memory (CUDA 13; the kernel uses a few bytes of shared memory for its reductions)."""

BLOCK_DIMS = (128, 160, 192, 224, 256)
"""Threads per block the CUDA launch chooses from: the one that leaves the fewest
idle threads in a trial's last round (N = 800: 160, five rounds, none idle)."""


def block_dim_for(n_particles: int) -> int:
    """Threads per block for trials of n_particles on CUDA: fewest idle, then largest."""
    return min(BLOCK_DIMS, key=lambda bd: (-(-n_particles // bd) * bd - n_particles, -bd))


@functools.cache
def block_kernels(scalar, block_dim: int):
    """The block-per-trial step kernel for one scalar type and block size (1 on the
    CPU), in a module of its own."""
    ff = force_functions(scalar)
    vec2, Model = ff.vec2, ff.Model
    ks, ki = solve_kernels(scalar), integrate_kernels(scalar)
    lagged_row, rest_row = ks.lagged_row, ks.rest_row
    lagged_last_row, update_trial = ki.lagged_last_row, ki.update_trial
    StepEnd, TrialUpdate = ki.StepEnd, ki.TrialUpdate

    @wp.func
    def block_sync(lane: int) -> int:
        """A barrier for the block (Warp has no bare __syncthreads: a one-element
        broadcast from a register tile syncs the block twice).  Global writes before
        it are visible to the whole block after it."""
        return wp.tile_extract(wp.tile(lane), 0)

    bounds = None
    if block_dim > 1 and BLOCK_REGISTERS is not None:
        bounds = (block_dim, max(1, 65536 // (BLOCK_REGISTERS * block_dim)))

    @wp.kernel(module="unique", module_options={"block_dim": block_dim}, enable_backward=False, launch_bounds=bounds,
               enable_cuda_smem_spilling=SMEM_SPILLING and bounds is not None)  # fmt: skip
    def lagged_block_steps(
        m: Model,
        e: StepEnd,  # e.x, e.v_last: the committed state, read by stage 0 and written by the last stage
        u: TrialUpdate,
        x_stage: wp.array2d(dtype=vec2),  # stage positions, ping-pong rows (2, P) [<R>]
        v_stage: wp.array2d(dtype=vec2),  # stage velocities, ping-pong rows (2, P) [<R>/time]
        ksum: wp.array(dtype=vec2),  # sum_s b_s k_s (P,)
        nbr: wp.array2d(dtype=wp.int32),
        nbr_count: wp.array(dtype=wp.int32),
        trial_g: wp.array(dtype=scalar),  # (T,)
        trial_exit_half: wp.array(dtype=scalar),  # (T,)
        a_next: wp.array(dtype=scalar),  # tableau a[s+1] (0 for the last stage), (stages,)
        b_stage: wp.array(dtype=scalar),  # tableau b[s], (stages,)
        n_stages: int,  # >= 2
        n: int,  # particles per trial
        n_steps: int,
    ):
        t, lane = wp.tid()
        threads = wp.block_dim()
        begin = t * n
        end = begin + n
        last = n_stages - 1
        g = trial_g[t]
        exit_half = trial_exit_half[t]
        for step in range(n_steps):
            # uniform in the block: only this block writes its trial's running flag
            if u.trial_running[t] == 0:
                break
            floor_on = u.trial_floor[t]
            for s in range(last):
                # stage s writes row s % 2 and reads the other (stage 0: the committed state)
                dst = s % 2
                src = 1 - dst
                first = 0
                if s == 0:
                    first = 1
                for i in range(begin + lane, end, threads):
                    if e.alive[i] == 0:
                        rest_row(i, e.x, v_stage[dst], x_stage[dst])
                    elif s == 0:
                        lagged_row(i, m, e.x, e.v_last, e.x, e.radius, nbr, nbr_count, g, exit_half, floor_on,
                                   e.dt, a_next[s], b_stage[s], first, 0, v_stage[dst], ksum, x_stage[dst])  # fmt: skip
                    else:
                        lagged_row(i, m, x_stage[src], v_stage[src], e.x, e.radius, nbr, nbr_count, g, exit_half,
                                   floor_on, e.dt, a_next[s], b_stage[s], first, 0, v_stage[dst], ksum, x_stage[dst])  # fmt: skip
                block_sync(lane)
            in_hopper = scalar(0.0)
            vmax = scalar(0.0)
            vymax = scalar(0.0)
            for i in range(begin + lane, end, threads):
                c = scalar(0.0)
                metric = scalar(0.0)
                vy = scalar(0.0)
                if e.alive[i] == 0:
                    c = e.part_in_hopper[i]
                    metric = e.part_vmax[i]
                    vy = e.part_vymax[i]
                else:
                    src = (last - 1) % 2
                    c, metric, vy = lagged_last_row(i, t, m, x_stage[src], v_stage[src], nbr, nbr_count, g, exit_half,
                                                    floor_on, ksum, b_stage[last], e)  # fmt: skip
                in_hopper += c
                vmax = wp.max(vmax, metric)
                vymax = wp.max(vymax, vy)
            # block reductions (their syncs also make every commit visible to all)
            in_hopper = wp.tile_extract(wp.tile_sum(wp.tile(in_hopper)), 0)
            vmax = wp.tile_extract(wp.tile_max(wp.tile(vmax)), 0)
            vymax = wp.tile_extract(wp.tile_max(wp.tile(vymax)), 0)
            if lane == 0:
                u.trial_in_hopper[t] = in_hopper
                u.trial_vmax[t] = vmax
                u.trial_vymax[t] = vymax
                update_trial(t, u)
            block_sync(lane)

    return lagged_block_steps
