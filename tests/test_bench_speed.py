"""The speed benchmark's bookkeeping (hopper/bench.py), on tiny dense piles."""

from dataclasses import replace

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


def test_loop_profile_parts_add_up_to_the_run(lagged):
    """Every timed part is inside run()'s wall time, the rest is what is left, and
    each chunk launched its steps once after one list rebuild."""
    prof = loop_profile(lagged, "cpu", 60, 2, 40)
    parts = prof["seconds"]
    assert set(parts) == {"rebuild_lists", "snapshot", "launch_steps", "results"}
    assert all(v > 0 for v in parts.values())
    assert prof["other_s"] >= 0
    assert sum(parts.values()) + prof["other_s"] == pytest.approx(prof["wall_s"])
    assert prof["chunks"] >= 2  # chunk lengths grow from the warm-up's: 40 steps are several
    assert prof["steps_per_s_in_launches"] == pytest.approx(40 / parts["launch_steps"])
