"""The certified clog test (kernels/clog_certificate.py): its decision on synthetic
sequences of the clog metric, and on real trials beside the threshold test."""

import math

import numpy as np
import pytest

from hopper.kernels.clog_certificate import CERT_DECADES, CERT_RATE_SAFETY, CERT_SPEED, initial_window


def window_rates(metric, times=None, n_in=None):
    """window_rate at each check of one trial fed the given metric sequence."""
    import warp as wp

    from hopper.kernels.clog_certificate import certificate_functions

    k = certificate_functions(wp.float64)
    c = k.Certificate()
    dtypes = {"float64": wp.float64, "int32": wp.int32, "int64": wp.int64}
    for name, (value, dtype) in initial_window(1).items():
        setattr(c, name, wp.array([value], dtype=dtypes[dtype], device="cpu"))
    metric = np.asarray(metric, dtype=np.float64)
    times = np.arange(len(metric), dtype=np.float64) if times is None else np.asarray(times, dtype=np.float64)
    n_in = np.full(len(metric), 40, dtype=np.int32) if n_in is None else np.asarray(n_in, dtype=np.int32)
    rate = wp.zeros(len(metric), dtype=wp.float64, device="cpu")
    wp.launch(
        k.window_probe,
        dim=1,
        inputs=[
            wp.array(metric, dtype=wp.float64, device="cpu"),
            wp.array(times, dtype=wp.float64, device="cpu"),
            wp.array(n_in, dtype=wp.int32, device="cpu"),
            c,
            rate,
        ],
        device="cpu",
    )
    return rate.numpy()


def decay(m0, lam, steps):
    return m0 * np.exp(-lam * np.arange(steps))


def test_a_geometric_decay_below_the_speed_certifies_at_the_assumed_rate():
    lam = 0.01
    m = decay(1e-3, lam, 2000)  # 1e-3 -> 2e-12
    rate = window_rates(m)
    first = int(np.flatnonzero(rate > 0)[0])
    # the first check at which the metric is below CERT_SPEED and a window of
    # CERT_DECADES decades ends (windows slide by half of one)
    assert m[first] < CERT_SPEED <= m[first - 1] * 10 ** (0.5 * CERT_DECADES)
    assert rate[first] == pytest.approx(CERT_RATE_SAFETY * lam, rel=1e-2)
    assert np.all(rate[: np.flatnonzero(m < CERT_SPEED)[0]] == 0)  # never above CERT_SPEED


def test_a_plateau_or_a_rise_does_not_certify():
    plateau = np.concatenate([decay(1e-5, 0.01, 300), np.full(1500, 1e-5 * math.exp(-3.0))])
    assert np.all(window_rates(plateau) == 0)
    rising = decay(1e-5, -0.001, 3000)  # grows slowly from below CERT_SPEED
    assert np.all(window_rates(rising) == 0)
    # a decay that stops at every 50th check (m equal to the last one) never completes a window
    stalls = decay(1e-4, 0.01, 4000)
    stalls[50::50] = stalls[49::50][: len(stalls[50::50])]
    assert np.all(window_rates(stalls) == 0)


def test_a_mix_of_rates_certifies_only_once_one_rate_carries_the_decay():
    t = np.arange(6000.0)
    fast_then_slow = 1e-3 * np.exp(-0.05 * t) + 1e-6 * np.exp(-0.002 * t)
    rate = window_rates(fast_then_slow)
    fired = np.flatnonzero(rate > 0)
    assert len(fired)
    # the fast mode has died out by then: the assumed rate is half the slow one's
    assert rate[fired[0]] == pytest.approx(CERT_RATE_SAFETY * 0.002, rel=0.05)
    # while both rates show, the halves disagree: no certificate though m < CERT_SPEED
    below = np.flatnonzero(fast_then_slow < CERT_SPEED)[0]
    assert fired[0] > below + 100


def test_a_particle_leaving_restarts_the_window():
    m = decay(1e-4, 0.01, 2000)
    n_in = np.full(len(m), 40)
    first = int(np.flatnonzero(window_rates(m, n_in=n_in) > 0)[0])
    n_in[first - 5 :] = 39  # one left just before: the window starts again
    later = np.flatnonzero(window_rates(m, n_in=n_in) > 0)
    assert len(later) and later[0] > first + 200


@pytest.mark.parametrize("preset_name, n, seeds", [("weeks2017", 30, (1, 2)), ("paper", 20, (3,))])
def test_certified_trials_end_sooner_as_the_threshold_runs_end(preset_name, n, seeds):
    """The same trials with each clog test: the threshold run records where the
    certificate held first, and the certified run ends right there, in the state the
    threshold run passed through (bit for bit), with its outcome, N, exits and arch."""
    from hopper.api import make_config
    from hopper.campaign import archivable
    from hopper.engine import Simulation, TrialSpec

    w, g = 0.8, 0.05
    trials = [TrialSpec(w, g, s) for s in seeds]
    runs = {}
    for test in ("threshold", "certified"):
        config = make_config(preset_name, w_over_d=w, g=g, n_particles=n, clog_test=test)
        sim = Simulation(config, trials)
        runs[test] = (sim, archivable(sim.run(), config))
    sim, threshold = runs["threshold"]
    x_cert = sim.state.x_cert.numpy().reshape(len(trials), n, 2)
    for k, (a, b) in enumerate(zip(threshold, runs["certified"][1])):
        assert a.outcome == b.outcome == "clogged"
        assert 0 < a.steps_certified < a.steps and a.arch_certified == 1
        assert (b.steps, b.t_end, b.n_remaining) == (a.steps_certified, a.t_certified, a.n_left_certified)
        assert b.n_remaining == a.n_remaining
        np.testing.assert_array_equal(b.final_ids, a.final_ids)
        np.testing.assert_array_equal(b.arch_ids, a.arch_ids)
        assert b.exit_times.tobytes() == a.exit_times.tobytes()
        assert b.final_positions.tobytes() == x_cert[k, a.final_ids].tobytes()
        assert b.arch_certified == -1 and b.steps_certified == b.steps  # ended there: nothing to compare


def test_new_runs_certify_and_recorded_configurations_keep_the_threshold():
    """The presets certify; a configuration recorded before the field existed (a
    committed archive) reads as the threshold run it was, and replays as one."""
    from pathlib import Path

    from hopper.archive import open_archive
    from hopper.config import ConfigError, SimConfig, preset, validate

    assert preset("paper").protocol.clog_test == preset("weeks2017").protocol.clog_test == "certified"
    d = preset("weeks2017").to_dict()
    del d["protocol"]["clog_test"]
    assert SimConfig.from_dict(d).protocol.clog_test == "threshold"
    archive = Path(__file__).resolve().parent.parent / "archive" / "cpu_N100_narrow_exit.h5"
    campaign = open_archive(archive)
    assert "clog_test" not in campaign.config_json and campaign.config.protocol.clog_test == "threshold"
    with pytest.raises(ConfigError, match="unknown clog test 'never'"):
        validate(SimConfig.from_dict({**d, "protocol": {**d["protocol"], "clog_test": "never"}}))


def test_the_cli_takes_the_clog_test_and_refuses_an_unknown_one(tmp_path):
    from typer.testing import CliRunner

    from hopper.cli.app import app

    r = CliRunner().invoke(app, ["sim", "-n", "20", "--clog-test", "never", "--out", str(tmp_path / "x.h5")])
    assert r.exit_code != 0 and "unknown clog test 'never'" in r.output
    r = CliRunner().invoke(
        app, ["sweep", "-n", "20", "--clog-test", "threshold,never", "--dry-run", "--out", str(tmp_path / "y.h5")]
    )
    assert r.exit_code != 0 and "unknown clog test 'never'" in r.output
    r = CliRunner().invoke(
        app,
        ["sweep", "-n", "20", "--clog-test", "threshold,certified", "--dry-run", "--out", str(tmp_path / "z.h5")],
        env={"COLUMNS": "200"},
    )
    assert r.exit_code == 0, r.output
    assert "z_clog_test-threshold.h5" in r.output and "z_clog_test-certified.h5" in r.output
