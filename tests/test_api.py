"""The Python API (hopper.simulate, sweep, open_archive, fit): the same trials and
fits as the command line, tables with and without pandas, light import."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
from typer.testing import CliRunner

import hopper
from hopper.archive import ArchiveError
from hopper.cli.app import app
from hopper.config import ConfigError
from hopper.seeds import trial_seed

runner = CliRunner()
SCENE = {"n_particles": 30, "g": 0.05, "half_width": 8.0, "solver": "lagged"}
CLI_SCENE = ["--particles", "30", "--g", "0.05", "--half-width", "8", "--solver", "lagged", "--workers", "1"]


def assert_same_trials(a, b) -> None:
    """Two sets of trials (Results or Archive) with identical tables and arrays."""
    ta, tb = a.trial_array, b.trial_array
    assert ta.dtype.names == tb.dtype.names
    for name in ta.dtype.names:
        if name != "wall_time":
            np.testing.assert_array_equal(ta[name], tb[name], err_msg=name)
    for k in range(len(a)):
        np.testing.assert_array_equal(a.exit_times(k), b.exit_times(k))
        for x, y in zip(a.final_state(k), b.final_state(k)):
            np.testing.assert_array_equal(x, y)
        np.testing.assert_array_equal(a.arch_ids(k), b.arch_ids(k))


@pytest.fixture(scope="module")
def cli_archive(tmp_path_factory):
    """Two trials at w/d = 1.2 from `hopper sim`."""
    path = tmp_path_factory.mktemp("api") / "cli.h5"
    r = runner.invoke(app, ["sim", *CLI_SCENE, "--w-over-d", "1.2", "--trials", "2", "--out", str(path)])
    assert r.exit_code == 0, r.output
    return path


@pytest.fixture(scope="module")
def in_memory():
    return hopper.simulate(w_over_d=1.2, trials=2, **SCENE)


def test_import_hopper_imports_neither_warp_nor_h5py():
    code = "import sys, hopper; print(sorted(m for m in ('warp', 'h5py', 'scipy') if m in sys.modules))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"


def test_simulate_in_memory_gives_the_trials_hopper_sim_archives(in_memory, cli_archive):
    """Same options, same seeds: the API's trials are the command line's, bit for bit."""
    assert in_memory.path is None and len(in_memory) == 2 and not in_memory.failures
    assert in_memory.trial_array["seed"].tolist() == sorted(trial_seed(0, 1.2, 0.05, k) for k in range(2))
    assert_same_trials(in_memory, hopper.open_archive(cli_archive))
    for k in range(2):
        t = in_memory.trial_array[k]
        exit_times = in_memory.exit_times(k)
        assert exit_times.shape == (30,) and np.isfinite(exit_times).sum() == t["n_exited"]
        ids, positions, radii = in_memory.final_state(k)
        assert len(ids) == t["n_remaining"] and positions.shape == (t["n_remaining"], 2) and radii.shape == ids.shape
        assert t["outcome"] in ("clogged", "drained", "timeout") and t["n_out"] == 30 - t["n_remaining"]
        assert len(in_memory.arch_ids(k)) == t["arch_size"]
        assert set(in_memory.arch_ids(k)) <= set(ids)


def test_simulate_appends_to_an_archive_after_its_seeds(tmp_path):
    out = tmp_path / "c.h5"
    first = hopper.simulate(w_over_d=3.0, trials=1, out=out, **SCENE)
    assert first.path == out and first.archive().n_trials == 1
    second = hopper.simulate(w_over_d=3.0, trials=1, out=out, **SCENE)
    assert second.trial_array["seed"].tolist() == [trial_seed(0, 3.0, 0.05, 1)]
    archive = hopper.open_archive(out)
    assert archive.trial_array["seed"].tolist() == [trial_seed(0, 3.0, 0.05, k) for k in range(2)]
    assert archive.provenance["command_line"] == "hopper.simulate (Python)"
    # a different configuration is an error, the file left alone
    before = out.read_bytes()
    with pytest.raises(ArchiveError, match="different configuration"):
        hopper.simulate(w_over_d=3.0, trials=1, out=out, **{**SCENE, "dt": 0.05})
    assert out.read_bytes() == before


def test_trials_table_is_a_dataframe_with_pandas(cli_archive):
    pandas = pytest.importorskip("pandas")
    archive = hopper.open_archive(cli_archive)
    table = archive.trials
    assert isinstance(table, pandas.DataFrame)
    assert list(table.columns) == list(hopper.api.TABLE_COLUMNS) and len(table) == 2
    assert sorted(table["seed"].tolist()) == sorted(trial_seed(0, 1.2, 0.05, k) for k in range(2))
    assert table["outcome"].tolist() == [str(o) for o in archive.campaign.trials["outcome"]]
    assert table["n_out"].tolist() == archive.campaign.trials["n_out"].tolist()


def test_trials_table_is_a_structured_array_without_pandas(cli_archive, monkeypatch):
    monkeypatch.setitem(sys.modules, "pandas", None)  # `import pandas` raises ImportError
    table = hopper.open_archive(cli_archive).trials
    assert isinstance(table, np.ndarray) and table.dtype.names == hopper.api.TABLE_COLUMNS
    assert sorted(table["seed"].tolist()) == sorted(trial_seed(0, 1.2, 0.05, k) for k in range(2))
    assert table["outcome"].dtype.kind == "U"


def test_fit_is_what_hopper_fit_prints(cli_archive, in_memory):
    from hopper.analysis.tables import to_json

    r = runner.invoke(app, ["fit", str(cli_archive), "--json", "--bootstrap", "20"])
    assert r.exit_code == 0, r.output
    analysis = hopper.fit(cli_archive, bootstrap=20)
    assert json.loads(to_json(analysis)) == json.loads(r.stdout)
    # the archive object and the in-memory results of the same trials fit alike
    assert to_json(hopper.fit(hopper.open_archive(cli_archive), bootstrap=20)) == to_json(analysis)
    assert to_json(hopper.fit(in_memory, bootstrap=20)) == to_json(analysis)
    c = analysis.conditions[0]
    assert (c.w_over_d, c.g, c.n_particles, c.trials) == (1.2, 0.05, 30, 2)
    assert c.clogged + c.drained + c.timeout == 2
    if c.clogged + c.drained:
        assert c.p_low <= c.p_clog <= c.p_high


def test_make_config_is_the_cli_configuration():
    from hopper.cli.sim import build_config

    given = hopper.make_config(
        "weeks2017", w_over_d=2.0, g=0.02, n_particles=50, dt=0.05, half_width=12.0, wall_angle_deg=40.0, max_time=100.0
    )
    assert given == build_config("weeks2017", 50, 2.0, 0.02, 0.05, None, None, None, None, 100.0, 12.0, 40.0)
    assert hopper.make_config(half_width=None).scene.half_width is None
    assert hopper.make_config(clog_speed=1e-9).protocol.clog_speed == 1e-9
    with pytest.raises(ConfigError, match="unknown configuration field 'dtt'"):
        hopper.make_config(dtt=0.1)
    with pytest.raises(ConfigError, match="dt must be a positive number"):
        hopper.simulate(dt=-1.0)
    with pytest.raises(ConfigError, match="trials must be an integer >= 1"):
        hopper.simulate(trials=0, **SCENE)


def test_sweep_gives_the_trials_hopper_sweep_archives(tmp_path):
    assert callable(hopper.sweep) and hopper.sweep.run_sweep  # the module, callable
    grid = {"w_over_d": [2.0, 3.0], "trials": 1, "seed": 5}
    archive = hopper.sweep(out=tmp_path / "api.h5", **grid, **SCENE)
    assert isinstance(archive, hopper.Archive) and archive.sweep_summary.complete
    assert sorted(archive.trial_array["w_over_d"].tolist()) == [2.0, 3.0]
    r = runner.invoke(
        app, ["sweep", *CLI_SCENE, "--w-over-d", "2.0,3.0", "--trials", "1", "--seed", "5", "--out", str(tmp_path / "cli.h5")]
    )
    assert r.exit_code == 0, r.output
    cli = hopper.open_archive(tmp_path / "cli.h5")
    order = np.argsort(cli.trial_array["w_over_d"]), np.argsort(archive.trial_array["w_over_d"])
    for k_cli, k_api in zip(*order):
        np.testing.assert_array_equal(cli.exit_times(k_cli), archive.exit_times(k_api))
        assert cli.trial_array["seed"][k_cli] == archive.trial_array["seed"][k_api]
    with pytest.raises(ConfigError, match="give one value"):
        hopper.sweep(out=tmp_path / "axes.h5", n_particles=[30, 40])
