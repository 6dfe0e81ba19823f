"""`hopper bench accuracy` / `hopper bench stability` pieces, and a CLI smoke test on
a tiny setting (the bench itself is not a unit test)."""

import json
import math

import pytest
from typer.testing import CliRunner

from hopper.accuracy.bench import (
    BenchSetting,
    campaign_statistics,
    compare_statistics,
    opened_piles,
    trajectory_error,
    trajectory_point,
)
from hopper.accuracy.report import pareto_front
from hopper.accuracy.studies import LIFT, Method
from hopper.config import ConfigError
from hopper.cli.app import app


def test_pareto_front_keeps_only_undominated_points():
    costs = [1.0, 2.0, 3.0, 4.0, 2.5, 5.0]
    errors = [1e-1, 1e-2, 5e-2, 1e-3, float("nan"), 1e-3]
    assert pareto_front(costs, errors) == [0, 1, 3]
    assert pareto_front([], []) == []


def test_method_parse_and_label():
    m = Method.parse("rk4:0.1:exact:1e-6:float32")
    assert m == Method("rk4", 0.1, "exact", 1e-6, "float32")
    assert m.label == "rk4 dt=0.1 exact tol=1e-06 f32"
    assert Method.parse("heun:0.05:lagged").label == "heun dt=0.05 lagged"
    for bad in ("rk4", "rk4:x", "magic:0.1", "rk4:0.1:nope", "rk4:-1"):
        with pytest.raises(ConfigError):
            Method.parse(bad)


def test_statistics_and_comparison_on_made_up_trials():
    ref = [{"seed": k, "outcome": "clogged" if k % 2 else "drained", "n_out": 10 + k, "arch_size": 3} for k in range(10)]
    same = campaign_statistics(ref)
    assert same["p_clog"] == 0.5 and same["clogged"] == 5 and same["mean_n_clog"] == 15.0
    lo, hi = same["p_clog_ci95"]
    assert lo < 0.5 < hi
    c = compare_statistics(same, same, ref, ref)
    assert c["d_p_clog"] == 0 and c["same_outcome_fraction"] == 1.0 and c["within_error_bars"]
    flipped = [dict(t, outcome="clogged") for t in ref]
    other = campaign_statistics(flipped)
    c = compare_statistics(other, same, flipped, ref)
    assert c["same_outcome_fraction"] == 0.5 and c["d_p_clog"] == 0.5 and not c["within_error_bars"]


def test_opened_piles_start_clear_of_the_floor_and_every_method_sees_the_same_start():
    s = BenchSetting(n_particles=12, g=0.05, w_over_d=0.7, half_width=5.0, seeds=2, trajectory_seeds=2, trajectory_time=2.0)
    pos, rad = opened_piles(s, [0, 1])
    assert pos.shape == (2, 12, 2) and rad.shape == (2, 12)
    floor_y = 0.5
    assert (pos[..., 1] - rad > floor_y + 0.5 * LIFT).all()  # no disk within reach of the floor
    ref = trajectory_point(s, Method("rk4", 0.025, "exact", 1e-12), (pos, rad))
    errors = []
    for m in (Method("rk4", 0.05), Method("rk4", 0.1)):
        e = trajectory_error(trajectory_point(s, m, (pos, rad)), ref)
        assert e["status"] == "ok", (m, e)
        errors.append(e["max_error"])
    # converging with dt, and far below the ~v dt ~ 1e-2 a dt-long floor would leave
    assert errors[0] < errors[1] < 1e-3, errors


@pytest.mark.slow
def test_cli_accuracy_smoke(tmp_path):
    out = tmp_path / "bench"
    args = ["bench", "accuracy", "--particles", "12", "--half-width", "5", "--w-over-d", "0.7", "--seeds", "2",
            "--trajectory-seeds", "1", "--trajectory-time", "2", "--methods", "rk4:0.1,rk4:0.1:lagged,euler:0.1,rk4:0.1:exact:1e-6:float32",
            "--reference", "rk4:0.025", "--campaign-reference", "rk4:0.05", "--workers", "1", "--out", str(out)]  # fmt: skip
    r = CliRunner().invoke(app, args)
    assert r.exit_code == 0, r.output
    doc = json.loads((out / "bench_accuracy.json").read_text())
    assert (out / "bench_accuracy.png").stat().st_size > 10_000
    labels = [row["label"] for row in doc["rows"]]
    assert labels == [
        "rk4 dt=0.1 exact tol=1e-08",
        "rk4 dt=0.1 lagged",
        "euler dt=0.1 exact tol=1e-08",
        "rk4 dt=0.1 exact tol=1e-06 f32",
    ]
    for row in doc["rows"]:
        t = row["trajectory"]
        assert t["status"] == "ok" and t["max_error"] >= 0 and t["force_evals"] > 0
        assert isinstance(t["pareto_wall"], bool) and isinstance(t["pareto_evals"], bool)
    assert any(row["trajectory"]["pareto_evals"] for row in doc["rows"])
    # float32 can't meet the clog criterion: its campaign is refused, with the reason
    f32 = doc["rows"][3]["campaign"]
    assert f32["status"] == "refused" and "float32" in f32["message"]
    stats = doc["rows"][0]["campaign"]["statistics"]
    assert stats["trials"] == 2 and stats["clogged"] + stats["drained"] + stats["timeout"] == 2
    assert doc["campaign_reference"]["statistics"]["trials"] == 2
    assert math.isfinite(doc["rows"][0]["campaign"]["wall_s"])


def test_cli_accuracy_refuses_bad_input(tmp_path):
    runner = CliRunner()
    r = runner.invoke(app, ["bench", "accuracy", "--methods", "rk4:0.3", "--trajectory-time", "1", "--out", str(tmp_path)])
    assert r.exit_code == 2 and "whole number of steps" in r.output
    r = runner.invoke(app, ["bench", "accuracy", "--methods", "warp:0.1", "--out", str(tmp_path)])
    assert r.exit_code == 2 and "integrator" in r.output
    assert not (tmp_path / "bench_accuracy.json").exists()
