"""Refilled slots (Simulation(..., slots=S)): trials that wait for a slot start in
the slots that ended trials free, and every trial ends bit for bit as alone or in
one batch."""

from dataclasses import replace

import numpy as np
import pytest

from helpers_sim import config
from hopper.config import ConfigError
from hopper.engine import Simulation, TrialSpec
from hopper.verify import compare

G = 0.05
SPECS = [TrialSpec(w, G, s) for s, w in enumerate([3.0, 0.6, 2.5, 0.7, 3.0, 0.8])]
"""Two conditions: the wide exits drain early, the narrow ones clog later."""


def tuned(cfg, **tuning):
    return replace(cfg, tuning=replace(cfg.tuning, **tuning))


@pytest.fixture(scope="module")
def cfg():
    return config(30, solver="lagged", half_width=8.0)


@pytest.fixture(scope="module")
def alone(cfg):
    return [Simulation(cfg, [spec], "cpu").run()[0] for spec in SPECS]


def assert_same(got, expected):
    assert len(got) == len(expected)
    for a, b in zip(got, expected):
        assert (a.seed, a.w_over_d, a.outcome, a.steps) == (b.seed, b.w_over_d, b.outcome, b.steps)
        assert compare(a, b) == []


@pytest.mark.parametrize("min_trials", [1, 8])
def test_refilled_slots_give_every_trial_as_alone_and_in_one_batch(cfg, alone, min_trials):
    """6 trials in 2 slots: refilled as each slot frees (compact_min_trials 1) or
    once both are free (8, more than the slots)."""
    sim = Simulation(tuned(cfg, compact_min_trials=min_trials), SPECS, "cpu", slots=2)
    got = sim.run()
    assert sim.refills >= 2 and sim.started == len(SPECS) and sim.waiting == 0
    assert len({r.outcome for r in got}) == 2  # some drained early, some clogged later
    assert_same(got, alone)
    assert_same(Simulation(cfg, SPECS, "cpu").run(), alone)


def test_on_finished_reports_every_trial_once(cfg, alone):
    sim = Simulation(tuned(cfg, compact_min_trials=1), SPECS, "cpu", slots=3)
    reported = []
    got = sim.run(on_finished=reported.extend)
    assert sim.refills >= 1
    assert sorted(r.seed for r in reported) == [s.seed for s in SPECS]
    by_seed = {r.seed: r for r in reported}
    assert_same([by_seed[s.seed] for s in SPECS], alone)
    assert_same(got, alone)


def test_a_waiting_trial_continues_from_its_checkpoint(cfg, alone):
    """continue_trials holds the checkpoint row of a trial that waits for a slot,
    and the trial goes on from it bit for bit when it starts."""
    early = Simulation(cfg, [SPECS[3]], "cpu")
    early.run(max_steps=2000, collect=False)
    saved = early.checkpoint()
    assert len(saved["seed"]) == 1  # still running
    sim = Simulation(tuned(cfg, compact_min_trials=1), SPECS, "cpu", slots=2)
    sim.continue_trials(saved, [0], [3])
    got = sim.run()
    assert got[3].steps == alone[3].steps
    assert_same(got, alone)
    with pytest.raises(ConfigError, match="is not trial"):
        Simulation(cfg, SPECS, "cpu", slots=2).continue_trials(saved, [0], [4])


@pytest.mark.parametrize("slots", [0, -1, 1.5, True])
def test_a_bad_slot_count_is_one_config_error(cfg, slots):
    with pytest.raises(ConfigError, match="slots must be a positive number") as err:
        Simulation(cfg, SPECS, "cpu", slots=slots)
    assert "\n" not in str(err.value)


def test_frames_refuse_slots_below_the_trials_and_waiting_trials_have_no_result(cfg):
    with pytest.raises(ConfigError, match="frames"):
        Simulation(cfg, SPECS, "cpu", save_every=10, slots=2)
    Simulation(cfg, SPECS[:2], "cpu", save_every=10, slots=5)  # every trial has a slot
    sim = Simulation(cfg, SPECS, "cpu", slots=2)
    sim.run(max_steps=5, collect=False)
    assert [r.outcome for r in sim.results([0, 1])] == ["running", "running"]
    with pytest.raises(RuntimeError, match="4 trial"):
        sim.results()
    assert np.array_equal(sim.origin, [0, 1])
