"""hopper compare: trial-by-trial and per-condition comparison of two campaigns."""

import pytest
from typer.testing import CliRunner

from hopper.analysis.compare import compare_campaigns
from hopper.archive import open_archive
from hopper.cli.app import app
from hopper.sweep import build_spec, run_sweep

SETTINGS = {"scene.n_particles": (20,), "scene.half_width": (8.0,), "numerics.solver": ("lagged",)}


def sweep(out, seed, **settings):
    run_sweep(build_spec(out=str(out), trials=3, w_over_d=(0.6, 2.0), g=(0.1,), seed=seed, settings={**SETTINGS, **settings}))
    return open_archive(out)


@pytest.mark.slow
def test_same_seeds_pair_up_and_another_solver_is_compared_per_trial(tmp_path):
    a = sweep(tmp_path / "a.h5", 0)
    again = compare_campaigns(a, a)
    assert again.common == 6 == again.identical == again.same_outcome and not again.differing
    assert all(r.test == "McNemar exact" and r.p_value == 1.0 for r in again.conditions)
    exact = sweep(tmp_path / "b.h5", 0, **{"numerics.solver": ("exact",)})
    c = compare_campaigns(a, exact)
    assert c.common == 6 and c.identical == 0  # another solver: other trajectories
    assert c.same_outcome == 6 - len(c.differing)
    assert [r.paired for r in c.conditions] == [3, 3]


def test_other_seeds_fall_back_to_fisher(tmp_path):
    c = compare_campaigns(sweep(tmp_path / "a.h5", 0), sweep(tmp_path / "b.h5", 1))
    assert c.common == 0 and c.only_a == c.only_b == 6
    wide = [r for r in c.conditions if r.w_over_d == 2.0][0]
    assert wide.test == "Fisher exact" and wide.clogged_a == wide.clogged_b == 0 and wide.p_value == 1.0


def test_cli_prints_the_summary_and_refuses_a_missing_file(tmp_path):
    sweep(tmp_path / "a.h5", 0)
    r = CliRunner().invoke(app, ["compare", str(tmp_path / "a.h5"), str(tmp_path / "a.h5")])
    assert r.exit_code == 0 and "6 trials in both" in r.output and "bit-identical 6" in r.output
    r = CliRunner().invoke(app, ["compare", str(tmp_path / "a.h5"), str(tmp_path / "none.h5")])
    assert r.exit_code != 0 and "Traceback" not in r.output
