"""The speed benchmark's bookkeeping (hopper/bench.py), on tiny dense piles."""

from dataclasses import replace

import numpy as np
import pytest

from hopper.bench import loop_profile, speed_point
from hopper.config import preset


@pytest.fixture(scope="module")
def lagged():
    base = preset("paper")
    return replace(base, numerics=replace(base.numerics, solver="lagged"))


def test_speed_point_counts_the_timed_steps_of_every_trial(lagged):
    row = speed_point(lagged, "cpu", 60, 3, 25, warmup=5)
    assert (row["n_particles"], row["trials_per_launch"], row["steps"]) == (60, 3, 25)
    assert row["particle_steps_per_s"] == pytest.approx(3 * 60 * 25 / row["wall_s"])
    assert row["device"] == "cpu" and row["precision"] == "float64"


def test_loop_profile_times_disjoint_parts_inside_the_run(lagged):
    """Every timed part ran, the parts do not overlap (together they fit inside run()'s
    wall time), and the 40 steps took several chunks, none of them empty."""
    prof = loop_profile(lagged, "cpu", 60, 2, 40)
    parts = prof["seconds"]
    assert set(parts) == {"rebuild_lists", "snapshot", "launch_steps", "results"}
    assert all(v > 0 for v in parts.values())
    assert sum(parts.values()) <= prof["wall_s"]  # other_s >= 0: no part timed twice or nested
    assert 2 <= prof["chunks"] <= 40  # chunk lengths grow from the warm-up's; a chunk is >= 1 step


def test_rebuild_parts_time_the_rebuild_that_the_run_does(lagged):
    """rebuild_parts times rebuild_lists's own launches: rerun on a state whose lists
    are fresh, they build the very same lists."""
    from hopper.bench import dense_batch, rebuild_parts

    sim = dense_batch(lagged, "cpu", 60, 2)
    sim.rebuild_lists()
    before = sim.neighbors.nbr.numpy().copy(), sim.neighbors.nbr_count.numpy().copy()
    parts = rebuild_parts(sim, repeats=3)
    assert set(parts) == {"lift_points", "grid_build", "build_lists", "read_back"}
    assert all(v > 0 for v in parts.values())
    np.testing.assert_array_equal(sim.neighbors.nbr_count.numpy(), before[1])
    np.testing.assert_array_equal(sim.neighbors.nbr.numpy(), before[0])
    assert before[1].sum() > 0
