"""CUDA against the CPU, and batch invariance on CUDA (skipped without a GPU)."""

from dataclasses import replace

import numpy as np
import pytest

from helpers_sim import config, constructed, random_pile
from hopper.engine import Simulation, TrialSpec

pytestmark = pytest.mark.cuda  # skipped without a CUDA device (conftest.py)


@pytest.mark.parametrize("solver", ["exact", "lagged"])
def test_cuda_forces_and_velocities_match_the_cpu(solver):
    rng = np.random.default_rng(1)
    piles = [random_pile(rng, 200) for _ in range(3)]
    init = (np.stack([p[0] for p in piles]), np.stack([p[1] for p in piles]))
    cfg = config(200, solver=solver, tol=1e-13)
    out = {}
    for dev in ("cpu", "cuda"):
        sim = constructed(cfg, *init, w_over_d=1.3, g=0.02, device=dev)
        F, diag = sim.force_and_diagonal()
        out[dev] = (F, diag, sim.stage_velocity())
    np.testing.assert_allclose(out["cuda"][0], out["cpu"][0], rtol=0, atol=1e-12)
    np.testing.assert_array_equal(out["cuda"][1], out["cpu"][1])
    scale = np.abs(out["cpu"][2]).max()
    np.testing.assert_allclose(out["cuda"][2], out["cpu"][2], rtol=0, atol=1e-10 * scale)


@pytest.mark.parametrize("solver", ["exact", "lagged"])
def test_cuda_trial_repeats_and_is_batch_invariant(solver):
    cfg = config(40, solver=solver, half_width=8.0)
    alone = Simulation(cfg, [TrialSpec(1.5, 0.05, 5)], "cuda").run()[0]
    again = Simulation(cfg, [TrialSpec(1.5, 0.05, 5)], "cuda").run()[0]
    mates = Simulation(cfg, [TrialSpec(2.5, 0.05, 9), TrialSpec(1.5, 0.05, 5), TrialSpec(0.7, 0.08, 3)], "cuda").run()
    for other in (again, mates[1]):
        assert (other.outcome, other.steps) == (alone.outcome, alone.steps)
        np.testing.assert_array_equal(other.exit_times, alone.exit_times)
        np.testing.assert_array_equal(other.final_positions, alone.final_positions)


def test_cuda_alternating_sweeps_give_the_same_trials_bit_for_bit():
    """Tuning.alternate_sweeps changes only which thread takes which particle: on CUDA too
    the same kernel code runs per particle, so the same trials to the last bit."""
    cfg = config(40, solver="lagged", half_width=8.0)
    specs = [TrialSpec(3.0, 0.05, 1), TrialSpec(0.6, 0.05, 2), TrialSpec(1.5, 0.05, 7)]
    out = {}
    for alternate in (False, True):
        sim = Simulation(replace(cfg, tuning=replace(cfg.tuning, alternate_sweeps=alternate)), specs, "cuda")
        out[alternate] = sim.run()
    for a, b in zip(out[True], out[False]):
        assert (a.outcome, a.steps, a.n_exited) == (b.outcome, b.steps, b.n_exited)
        np.testing.assert_array_equal(a.exit_times, b.exit_times)
        np.testing.assert_array_equal(a.final_positions, b.final_positions)


def test_cuda_trials_in_refilled_slots_end_as_alone():
    """Simulation(..., slots=S) on CUDA: trials started in slots that ended trials
    freed end bit for bit as when run alone."""
    cfg = config(30, solver="lagged", half_width=8.0)
    cfg = replace(cfg, tuning=replace(cfg.tuning, compact_min_trials=1))
    specs = [TrialSpec(w, 0.05, s) for s, w in enumerate([3.0, 0.6, 2.5, 0.7, 3.0, 0.8])]
    alone = [Simulation(cfg, [spec], "cuda").run()[0] for spec in specs]
    sim = Simulation(cfg, specs, "cuda", slots=2)
    refilled = sim.run()
    assert sim.refills >= 2
    for a, b in zip(refilled, alone):
        assert (a.outcome, a.steps, a.n_exited) == (b.outcome, b.steps, b.n_exited)
        np.testing.assert_array_equal(a.exit_times, b.exit_times)
        np.testing.assert_array_equal(a.final_positions, b.final_positions)
