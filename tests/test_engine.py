"""Outcomes, reproducibility and batch invariance of whole trials."""

from dataclasses import replace

import numpy as np
import pytest

from helpers_sim import config
from hopper.config import ConfigError
from hopper.engine import Simulation, TrialSpec

G = 0.05


def run(cfg, specs):
    return Simulation(cfg, specs, "cpu").run()


def tuned(cfg, **tuning):
    return replace(cfg, tuning=replace(cfg.tuning, **tuning))


@pytest.fixture(scope="module")
def small():
    return config(40, solver="lagged", half_width=8.0)


def test_wide_exit_drains_narrow_exit_clogs_short_budget_times_out(small):
    drained, clogged = run(small, [TrialSpec(3.0, G, 1), TrialSpec(0.6, G, 2)])
    assert drained.outcome == "drained" and drained.n_remaining == 0 and drained.n_exited == 40
    assert np.isfinite(drained.exit_times).all()
    assert np.all(np.diff(np.sort(drained.exit_times)) >= 0) and drained.exit_times.max() <= drained.t_end
    assert clogged.outcome == "clogged" and clogged.n_remaining == 40 - clogged.n_exited > 0
    assert len(clogged.final_ids) == clogged.n_remaining
    assert np.all(clogged.final_positions[:, 1] > 0)
    short = replace(small, protocol=replace(small.protocol, max_time=5.0))
    (timeout,) = run(short, [TrialSpec(3.0, G, 1)])
    assert timeout.outcome == "timeout"
    assert timeout.t_end == pytest.approx(5.0, abs=0.11)


def test_same_seed_same_device_is_bit_identical(small):
    a = run(small, [TrialSpec(1.5, G, 7)])[0]
    b = run(small, [TrialSpec(1.5, G, 7)])[0]
    assert a.outcome == b.outcome and a.steps == b.steps
    np.testing.assert_array_equal(a.exit_times, b.exit_times)
    np.testing.assert_array_equal(a.final_positions, b.final_positions)


@pytest.mark.parametrize("solver", ["lagged", pytest.param("exact", marks=pytest.mark.slow)])
def test_a_trial_is_the_same_alone_or_in_a_batch(solver):
    cfg = config(30, solver=solver, half_width=8.0)
    alone = run(cfg, [TrialSpec(1.5, G, 5)])[0]
    batch = run(cfg, [TrialSpec(2.5, G, 9), TrialSpec(1.5, G, 5), TrialSpec(0.7, 0.08, 3)])
    mate = batch[1]
    assert (alone.outcome, alone.steps, alone.cg_iters) == (mate.outcome, mate.steps, mate.cg_iters)
    np.testing.assert_array_equal(alone.exit_times, mate.exit_times)
    np.testing.assert_array_equal(alone.final_positions, mate.final_positions)


@pytest.mark.parametrize("solver", ["lagged", pytest.param("exact", marks=pytest.mark.slow)])
def test_a_checkpointed_trial_continues_bit_for_bit_in_another_batch(solver):
    """Stop a batch mid-run (in settling for one trial, mid-flow for another),
    save the running trials, continue them in a batch of another size and order:
    every result equals the uninterrupted run's."""
    cfg = config(30, solver=solver, half_width=8.0)
    specs = [TrialSpec(1.5, G, 5), TrialSpec(0.7, 0.08, 3)]
    whole = run(cfg, specs)
    stopped = Simulation(cfg, specs, "cpu")
    stopped.run(max_steps=700)
    saved = stopped.checkpoint()
    assert sorted(saved["seed"].tolist()) == [3, 5] and saved["x"].shape == (2, 30, 2)
    assert saved["trial_steps"].min() >= 700
    later = Simulation(cfg, [TrialSpec(2.5, G, 9), specs[1], specs[0]], "cpu")
    rows = {int(s): r for r, s in enumerate(saved["seed"])}
    later.resume_trials(saved, [rows[3], rows[5]], [1, 2])
    np.testing.assert_array_equal(later.state.trial_steps.numpy()[[1, 2]], saved["trial_steps"][[rows[3], rows[5]]])
    again = later.run()
    for a, b in ((whole[0], again[2]), (whole[1], again[1])):
        assert (a.outcome, a.steps, a.force_evals, a.cg_iters) == (b.outcome, b.steps, b.force_evals, b.cg_iters)
        assert a.t_end == b.t_end and a.t_settle == b.t_settle
        np.testing.assert_array_equal(a.exit_times, b.exit_times)
        np.testing.assert_array_equal(a.final_positions, b.final_positions)
        np.testing.assert_array_equal(a.arch_ids, b.arch_ids)
    # the continuation starts from the saved state, not from the seed's fill
    marked = {**saved, "trial_steps": saved["trial_steps"] + 1000}
    other = Simulation(cfg, specs, "cpu")
    other.resume_trials(marked, [rows[5]], [0])
    assert other.run()[0].steps == whole[0].steps + 1000
    # a row put into another trial's slot is refused
    with pytest.raises(ConfigError, match="not trial"):
        Simulation(cfg, specs, "cpu").resume_trials(saved, [rows[3]], [0])


def test_bad_configuration_is_one_clear_error(small):
    with pytest.raises(ConfigError, match="w/d"):
        Simulation(small, [TrialSpec(-1.0, G, 1)])
    with pytest.raises(ConfigError, match="g must be"):
        Simulation(small, [TrialSpec(1.0, 0.0, 1)])
    with pytest.raises(ConfigError, match="device"):
        Simulation(small, [TrialSpec(1.0, G, 1)], device="tpu")


@pytest.mark.slow
def test_clogged_trials_carry_a_valid_arch_once_archivable(small):
    """The engine leaves the arch to the campaign layer (hopper.campaign.archivable)."""
    from hopper.arch import arch_problems
    from hopper.campaign import archivable
    from hopper.scene import HopperGeometry

    results = archivable(run(small, [TrialSpec(0.6, G, 2), TrialSpec(1.2, G, 4), TrialSpec(1.4, 0.02, 6)]), small)
    clogged = [r for r in results if r.outcome == "clogged"]
    assert clogged
    for r in clogged:
        assert r.arch_size >= 1
        rows = np.searchsorted(r.final_ids, r.arch_ids)
        geometry = HopperGeometry.from_scene(small.with_condition(w_over_d=r.w_over_d).scene)
        assert arch_problems(r.final_positions, r.final_radii, geometry, rows) == []
    assert clogged[0].arch_size == 1  # w/d = 0.6 < d_min: one particle plugs the exit


def test_saved_frames_follow_the_trial(small):
    sim = Simulation(small, [TrialSpec(3.0, G, 1)], "cpu", save_every=500)
    (r,) = sim.run()
    assert r.frames.shape == (len(r.frame_steps), 40, 2) and len(r.frame_steps) >= 3
    assert np.all(np.diff(r.frame_steps) == 500) and r.frame_steps[-1] <= r.steps
    assert np.isnan(r.frames[-1]).any() or r.frame_steps[-1] < r.steps  # removed particles are NaN
    first = r.frames[0]
    assert np.isfinite(first).all() and first[:, 1].min() > 0  # all in the hopper while settling


def test_trials_are_handed_over_as_they_end(small):
    """on_finished gets each trial once, in the chunk it ended, with the result
    run() returns at the end."""
    specs = [TrialSpec(3.0, G, 1), TrialSpec(0.6, G, 2), TrialSpec(1.5, G, 7)]
    calls = []
    sim = Simulation(small, specs, "cpu")
    final = sim.run(on_finished=lambda results: calls.append((int(sim.state.trial_steps.numpy().max()), results)))
    seen = [(r.seed, r.outcome) for _, batch in calls for r in batch]
    assert sorted(seen) == sorted((r.seed, r.outcome) for r in final)
    assert len(calls) >= 2  # the first to end was reported while others still ran
    first_steps, first = calls[0]
    assert first_steps < max(r.steps for r in final) and len(first) < len(specs)
    by_seed = {r.seed: r for _, batch in calls for r in batch}
    for r in final:
        early = by_seed[r.seed]
        assert (early.outcome, early.steps, early.n_remaining) == (r.outcome, r.steps, r.n_remaining)
        np.testing.assert_array_equal(early.final_positions, r.final_positions)
        np.testing.assert_array_equal(early.exit_times, r.exit_times)


@pytest.mark.parametrize("integrator", [pytest.param("rk4", marks=pytest.mark.slow), "heun"])
def test_alternating_sweeps_give_the_same_trials_bit_for_bit(integrator):
    """Tuning.alternate_sweeps only changes which thread takes which particle in every
    second lagged stage: the same trials to the last bit.  And the stage does walk
    from the last particle: launched one thread short, it leaves particle 0 unwritten."""
    cfg = config(40, solver="lagged", integrator=integrator, half_width=8.0)
    specs = [TrialSpec(3.0, G, 1), TrialSpec(0.6, G, 2), TrialSpec(1.5, G, 7)]
    results = {}
    for alternate in (False, True):
        sim = Simulation(tuned(cfg, alternate_sweeps=alternate), specs, "cpu")
        results[alternate] = sim.run()
    assert {r.outcome for r in results[True]} >= {"drained", "clogged"}
    for a, b in zip(results[True], results[False]):
        assert (a.outcome, a.steps, a.n_exited) == (b.outcome, b.steps, b.n_exited)
        np.testing.assert_array_equal(a.exit_times, b.exit_times)
        np.testing.assert_array_equal(a.final_positions, b.final_positions)

    import warp as wp

    from hopper.kernels.lagged import STAGE_LAUNCH_BOUNDS
    from hopper.kernels.stage import launch_block_dim

    sim = Simulation(tuned(cfg, alternate_sweeps=True), specs[:1], "cpu")
    st, ctx = sim.state, sim.context
    with wp.ScopedDevice(sim.device):
        sim.rebuild_lists()
        x_in, v_in, x_out, v_out = ctx.stage_buffers(1)
        v_out.fill_(st.x.dtype(7.0, 7.0))
        wp.launch(sim.kernels.lagged.lagged_stage, dim=st.P - 1,
                  inputs=[sim.model, st.x, st.v_last, st.x, st.radius, st.alive, st.N, sim.neighbors.nbr,
                          sim.neighbors.nbr_count, st.trial_running, st.trial_g, st.trial_exit_half, st.trial_floor,
                          sim.scalar(0.1), *ctx.stage_coefficients(1), sim.stepper.reverse(1)],
                  outputs=[v_out, ctx.stage.ksum, x_out], block_dim=launch_block_dim(STAGE_LAUNCH_BOUNDS))  # fmt: skip
        written = v_out.numpy()
    assert (written[0] == 7.0).all() and not (written[-1] == 7.0).all()


@pytest.mark.slow
def test_chunk_reach_changes_only_how_often_lists_are_rebuilt():
    """Tuning.chunk_reach sizes the chunks between neighbour-list rebuilds; a chunk whose
    list went stale is rolled back and redone shorter.  Longer chunks mean fewer
    rebuilds until, at a reach past the list's half-skin margin, chunks are redone
    (and their rebuilds with them); every reach gives the same trials to the last bit."""
    cfg = config(40, solver="lagged", half_width=8.0)
    specs = [TrialSpec(3.0, G, 1), TrialSpec(0.6, G, 2), TrialSpec(1.5, G, 7)]
    results, counts = {}, {}
    for reach in (0.2, 0.3, 1.5):
        sim = Simulation(tuned(cfg, chunk_reach=reach), specs, "cpu")
        count = counts[reach] = {"rebuilds": 0, "rollbacks": 0}
        rebuild, restore = sim.rebuild_lists, sim.state.restore

        def counted_rebuild(count=count, rebuild=rebuild):
            count["rebuilds"] += 1
            rebuild()

        def counted_restore(snap, count=count, restore=restore):
            count["rollbacks"] += 1
            restore(snap)

        sim.rebuild_lists, sim.state.restore = counted_rebuild, counted_restore
        results[reach] = sim.run()
    assert counts[0.2]["rebuilds"] > counts[0.3]["rebuilds"]
    assert counts[1.5]["rollbacks"] > counts[0.3]["rollbacks"]
    assert {r.outcome for r in results[0.3]} >= {"drained", "clogged"}
    for reach in (0.3, 1.5):
        for a, b in zip(results[reach], results[0.2]):
            assert (a.outcome, a.steps, a.n_exited) == (b.outcome, b.steps, b.n_exited)
            np.testing.assert_array_equal(a.exit_times, b.exit_times)
            np.testing.assert_array_equal(a.final_positions, b.final_positions)


@pytest.mark.parametrize("preset_name", ["paper", "weeks2017"])
def test_compacting_a_batch_changes_no_trial(preset_name):
    """Simulation.compact moves the running trials into a batch of their own as
    others end: every trial, the compacted-away ones and those that ran on, ends
    bit for bit as in the uncompacted batch, and keeps its index."""
    cfg = config(30, solver="lagged", preset_name=preset_name)
    if preset_name == "weeks2017":
        cfg = replace(cfg, scene=replace(cfg.scene, half_width=8.0))
    specs = [TrialSpec(w, 0.05, s) for s, w in enumerate([3.0, 0.6, 2.5, 0.7, 1.5, 3.0, 0.8, 2.0])]
    expected = Simulation(tuned(cfg, compact_fraction=0.0), specs, "cpu").run()
    sim = Simulation(tuned(cfg, compact_fraction=0.9, compact_min_trials=1), specs, "cpu")
    reported = []
    got = sim.run(on_finished=reported.extend)
    assert len(sim.origin) < len(specs)  # it did compact
    assert sorted(r.seed for r in reported) == sorted(s.seed for s in specs)
    for a, b in zip(got, expected):
        assert (a.seed, a.outcome, a.steps, a.n_exited) == (b.seed, b.outcome, b.steps, b.n_exited)
        np.testing.assert_array_equal(a.exit_times, b.exit_times)
        np.testing.assert_array_equal(a.final_positions, b.final_positions)
