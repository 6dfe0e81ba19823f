"""Warp kernels against the brute-force NumPy reference, on random polydisperse piles."""

import numpy as np
import pytest
import warp as wp

import numpy_reference as ref
from helpers_sim import config, constructed, random_pile
from hopper.kernels.trial_state import FLOWING


def _reference(cfg, x, r, w_over_d, g, floor=True):
    s, p = cfg.scene, cfg.physics
    return ref.velocity_system(
        x, r, g, w_over_d, s.wall_angle_deg, s.half_width, cfg.protocol.floor_y if floor else None,
        p.coupling_range, outlet=s.outlet_walls, law=p.wall_law,
    )  # fmt: skip


@pytest.mark.parametrize("preset_name", ["paper", "weeks2017"])
def test_forces_and_diagonal_match_reference(preset_name):
    rng = np.random.default_rng(3)
    cfg = config(120, preset_name=preset_name)
    piles = [random_pile(rng, 120) for _ in range(3)]
    sim = constructed(cfg, [p[0] for p in piles], [p[1] for p in piles], w_over_d=1.3, g=0.02)
    F, diag = sim.force_and_diagonal()
    for k, (x, r) in enumerate(piles):
        F_ref, A_ref = _reference(cfg, x, r, 1.3, 0.02)
        sl = slice(120 * k, 120 * (k + 1))
        np.testing.assert_allclose(F[sl], F_ref, rtol=0, atol=1e-12)
        np.testing.assert_allclose(diag[sl], np.diag(A_ref), rtol=0, atol=1e-12)


def test_neighbour_lists_are_complete_sorted_and_per_trial():
    rng = np.random.default_rng(4)
    cfg = config(100)
    piles = [random_pile(rng, 100, spread=5.0) for _ in range(2)]
    sim = constructed(cfg, [p[0] for p in piles], [p[1] for p in piles])
    nl = sim.neighbors
    nl.max_nbr = 4  # force an overflow and the regrowth path
    nl.nbr = nl.nbr[:, :4]
    sim.rebuild_lists()
    assert nl.max_nbr > 4
    nbr, count = nl.nbr.numpy(), nl.nbr_count.numpy()
    for k, (x, _) in enumerate(piles):
        dist = np.linalg.norm(x[:, None] - x[None], axis=-1)
        for i in range(100):
            gi = 100 * k + i
            got = nbr[gi, : count[gi]]
            expect = 100 * k + np.flatnonzero((dist[i] < nl.cutoff) & (np.arange(100) != i))
            np.testing.assert_array_equal(got, expect)  # complete, sorted, same trial only


def test_exact_solve_matches_dense_solve():
    rng = np.random.default_rng(5)
    cfg = config(150, solver="exact", tol=1e-13)
    x, r = random_pile(rng, 150)
    sim = constructed(cfg, x, r, w_over_d=1.1, g=0.03)
    v = sim.stage_velocity()
    F, A = _reference(cfg, x, r, 1.1, 0.03)
    v_ref = np.column_stack([np.linalg.solve(A, F[:, 0]), np.linalg.solve(A, F[:, 1])])
    np.testing.assert_allclose(v, v_ref, rtol=0, atol=1e-10 * np.abs(v_ref).max())
    residual = np.linalg.norm(A @ v - F) / np.linalg.norm(F)
    assert residual < 1e-12


@pytest.mark.parametrize("preset_name", ["paper", "weeks2017"])
def test_lagged_sweep_matches_jacobi_formula(preset_name):
    """One lagged sweep is v_i = (F_i + b sum_j v_j) / (c R_i^2 + b n_i) with the
    neighbours' velocities of the previous step: its last stage (paper preset), or
    its mean velocity, the velocity the 2017 code stores (weeks2017)."""
    rng = np.random.default_rng(6)
    cfg = config(150, solver="lagged", preset_name=preset_name)
    x, r = random_pile(rng, 150)
    sim = constructed(cfg, x, r, w_over_d=1.1, g=0.03)
    v_prev = rng.standard_normal((150, 2)) * 0.01
    decoy = rng.standard_normal((150, 2)) * 0.01
    used, other = (sim.state.v_step, sim.state.v_last) if preset_name == "weeks2017" else (sim.state.v_last, sim.state.v_step)
    used.assign(v_prev)
    other.assign(decoy)
    v = sim.stage_velocity()
    F, A = _reference(cfg, x, r, 1.1, 0.03)
    off = np.diag(np.diag(A)) - A  # b * coupling matrix
    v_ref = (F + off @ v_prev) / np.diag(A)[:, None]
    np.testing.assert_allclose(v, v_ref, rtol=0, atol=1e-13)


@pytest.mark.parametrize("n", [1, 300, 512])
def test_per_trial_reduction_of_the_end_of_step_matches_numpy(n):
    """reduce_trials: row sums and row maxima of (T, N) values, N below, between and
    at multiples of the 256-thread tile (the tail tile loads zeros), then each
    trial's state machine in the same launch, on those values: a flowing trial with
    nobody left drains, one whose maximum is under the clog speed clogs, one still
    moving flows on, and a trial that has ended is left as it is."""
    import warp as wp

    from hopper.kernels.trial_state import CLOGGED, DRAINED, trial_state_kernels

    rng = np.random.default_rng(n)
    T = 4
    flags = (rng.random((T, n)) < 0.7).astype(np.float64)
    flags[0, 0] = 1.0  # trials 0, 1, 3 have somebody in the hopper; trial 2 nobody
    flags[2] = 0.0
    flags[1, 0] = flags[3, 0] = 1.0
    metric = rng.exponential(size=(T, n)) * flags
    vy = rng.exponential(size=(T, n)) * flags
    metric[1] = 0.0  # a trial with nobody moving above the exit
    ki = trial_state_kernels(wp.float64)
    u = ki.TrialUpdate()
    u.dt, u.n_stages, u.settle_speed, u.clog_speed = 0.1, 4, 0.01, 1e-10

    def arr(values, dtype):
        return wp.array(np.asarray(values), dtype=dtype, device="cpu")

    u.trial_max_time, u.trial_max_settle = arr([1e9] * T, wp.float64), arr([1e9] * T, wp.float64)
    for name in ("trial_vmax", "trial_vymax", "trial_in_hopper"):
        setattr(u, name, arr([-1.0] * T, wp.float64))
    u.trial_unstable = arr([0] * T, wp.int32)
    u.trial_status = arr([FLOWING, FLOWING, FLOWING, DRAINED], wp.int32)
    u.trial_running = arr([1, 1, 1, 0], wp.int32)
    u.trial_floor = arr([0] * T, wp.int32)
    u.trial_time, u.trial_settle_time = arr([5.0] * T, wp.float64), arr([2.0] * T, wp.float64)
    u.trial_steps, u.trial_evals = arr([7] * T, wp.int64), arr([28] * T, wp.int64)
    u.trial_remaining = arr([-1] * T, wp.int32)
    u.trial_g = arr([0.01] * T, wp.float64)
    u.check_every, u.pair_list = -1.0, 0  # tests after every step, pairs judged continuously
    u.trial_check, u.trial_refresh, u.trial_removed = (arr([1] * T, wp.int32) for _ in range(3))
    u.trial_check_timer, u.trial_rebuild_timer, u.trial_refresh_timer = (arr([0.0] * T, wp.float64) for _ in range(3))
    wp.launch_tiled(
        ki.reduce_trials,
        dim=[T],
        inputs=[wp.array(a, dtype=wp.float64, device="cpu") for a in (flags, metric, vy)] + [n, u],
        block_dim=256,
        device="cpu",
    )
    count, vmax, vymax = (a.numpy() for a in (u.trial_in_hopper, u.trial_vmax, u.trial_vymax))
    np.testing.assert_array_equal(count, flags.sum(axis=1))
    np.testing.assert_array_equal(vmax, metric.max(axis=1))
    np.testing.assert_array_equal(vymax, vy.max(axis=1))
    assert list(u.trial_status.numpy()) == [FLOWING, CLOGGED, DRAINED, DRAINED]
    assert list(u.trial_running.numpy()) == [1, 0, 0, 0]
    assert list(u.trial_steps.numpy()) == [8, 8, 8, 7]
    assert list(u.trial_remaining.numpy()[:3]) == list(flags.sum(axis=1)[:3].astype(int))
    np.testing.assert_array_equal(u.trial_time.numpy(), [5.1, 5.1, 5.1, 5.0])


def test_a_particle_removed_since_the_list_was_built_adds_nothing():
    """Removed particles are parked far below (finalize_step), so the force loops
    need no alive test: a neighbour that left after the list was built must
    neither push nor couple.  A (below the removal line) overlaps B; after A's
    removal, B's next step with the same list is free fall at the terminal speed
    rho g R^2 / (c R^2) = g."""
    g = 0.01
    cfg = config(3, solver="lagged")
    removal = cfg.protocol.removal_y
    # A and B below the exit, C in the hopper far from both (the trial runs on)
    x = np.array([[0.0, removal - 0.5], [0.3, removal + 1.2], [8.0, 8.0]])
    sim = constructed(cfg, x, np.array([1.0, 1.0, 1.0]), w_over_d=3.0, g=g)
    sim.state.trial_status.assign(np.array([FLOWING], np.int32))  # open: no settling floor
    sim.state.trial_floor.assign(np.array([0], np.int32))
    sim.run(max_steps=1)  # builds the lists (B lists A), removes A
    assert list(sim.state.alive.numpy()) == [0, 1, 1]
    parked = sim.state.x.numpy()[0]
    assert parked[1] < removal - 0.9e6 and abs(parked[0]) < 1.0
    assert 0 in sim.neighbors.nbr[1].numpy()[: sim.neighbors.nbr_count.numpy()[1]]  # the list still holds A
    with wp.ScopedDevice(sim.device):
        sim.step()  # no rebuild
    np.testing.assert_allclose(sim.state.v_step.numpy()[1], [0.0, -g], rtol=0, atol=1e-15)
