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


# -- the sweep worker ---------------------------------------------------------------


def test_an_inline_cuda_task_holds_every_missing_trial_in_a_launch_of_at_most_the_slots():
    from hopper.sweep import Task
    from hopper.sweep.plan import launch_slots, task_size, task_slots
    from hopper.sweep.worker import _slots

    assert launch_slots(800) == 4096 and launch_slots(2000) == 2000
    # one process: one task, its launch refilled; several GPU workers: a launch's worth each
    assert task_size("cuda", 9000, 800, None) == 9000 and task_slots("cuda", None) is None
    assert task_size("cuda:1", 1500, 800, 1024) == 1500 and task_slots("cuda:1", 1024) == 1024
    assert task_size("cuda", 9000, 800, None, "dask") == 4096 and task_size("cuda", 9000, 800, 1024, "dask") == 1024
    assert task_size("cuda", 9000, 800, None, frames=True) == 4096  # frames: every trial of a launch from its start
    assert task_size("cpu", 1500, 800, 3) == 3 and task_slots("cpu", 3) is None and task_size("cpu", 9, 800, None) == 1
    task = Task(0, "{}", (), "cuda", "", {}, slots=1024)
    assert _slots(task, "cuda", 800, 1500) == 1024 and _slots(task, "cpu", 800, 1500) is None
    assert _slots(Task(0, "{}", (), "cuda", "", {}), "cuda", 800, 9000) == 4096
    assert _slots(Task(0, "{}", (), "cuda", "", {}, save_every=10, slots=2), "cuda", 800, 9) is None


def test_a_worker_launch_in_refilled_slots_archives_the_trials_of_one_launch(tmp_path, monkeypatch):
    """A task's trials in one launch of 2 slots (as a CUDA worker's task of more
    trials than launch_slots) archive the same bits as a sweep of one trial per
    launch, longest (smallest g) first."""
    import hopper.engine as engine
    import hopper.sweep.worker as worker
    from test_sweep import by_key, tiny_spec

    from hopper.sweep import run_sweep

    spec = dict(trials=2, w=(0.6, 2.0), g=(0.1, 0.2))
    reference = tmp_path / "ref.h5"
    run_sweep(tiny_spec(reference, **spec))
    original, seen = engine.Simulation.__init__, []

    def recording(self, config, trials, *args, **kwargs):
        original(self, config, trials, *args, **kwargs)
        seen.append(self)

    monkeypatch.setattr(engine.Simulation, "__init__", recording)
    monkeypatch.setattr(worker, "_launches", lambda device, specs: [specs])
    monkeypatch.setattr(worker, "_slots", lambda task, device, n, n_trials: 2)
    out = tmp_path / "refilled.h5"
    assert run_sweep(tiny_spec(out, **spec), batch=8).campaigns[0].complete
    (sim,) = seen
    assert sim.slots == 2 and sim.refills >= 1 and sim.waiting == 0
    assert [t.g for t in sim.trials] == [0.1] * 4 + [0.2] * 4
    assert by_key(out) == by_key(reference)
