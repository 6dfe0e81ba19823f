"""Sweeps on Dask: a LocalCluster gives the same per-trial results as the in-process path."""

from __future__ import annotations

import logging

import pytest
from typer.testing import CliRunner

from hopper.archive import open_archive
from hopper.cli.app import app

distributed = pytest.importorskip("distributed", reason="Dask is an optional extra: pip install 'hopper[dask]'")

from test_sweep import TINY, by_key, tiny_spec  # noqa: E402  (after the skip)

from hopper.sweep import run_sweep, shard_folder  # noqa: E402


@pytest.fixture(scope="module")
def cluster():
    with distributed.LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None, silence_logs=logging.WARNING
    ) as c:
        yield c


@pytest.mark.slow
def test_sweep_on_a_dask_scheduler_equals_the_inline_sweep(tmp_path, cluster):
    inline = tmp_path / "inline.h5"
    assert run_sweep(tiny_spec(inline, trials=3), executor="inline").complete
    out = tmp_path / "dask.h5"
    args = ["sweep", *TINY, "-w", "0.6,2.0", "-g", "0.1", "--trials", "3", "--out", str(out),
            "--scheduler", cluster.scheduler_address]  # fmt: skip
    r = CliRunner().invoke(app, args, env={"COLUMNS": "400"})
    assert r.exit_code == 0, r.output
    assert "6 of 6 planned trials (6 run now)" in r.output and "dask (tcp://" in r.output
    assert by_key(out) == by_key(inline)  # outcome, N, steps, exit times, final state, arch: bitwise
    c = open_archive(out)
    assert c.n_trials == 6 and all(a["device"] == "cpu" for a in c.appends)
    assert {a["executor"] for a in c.appends} == {f"dask ({cluster.scheduler_address})"}
    assert not shard_folder(out).exists()
    # resuming on the cluster runs nothing more
    r = CliRunner().invoke(app, [*args, "--resume"], env={"COLUMNS": "400"})
    assert r.exit_code == 0 and "(0 run now)" in r.output, r.output


@pytest.mark.slow
def test_dask_local_cluster_without_a_scheduler(tmp_path):
    """--executor dask without --scheduler starts a LocalCluster of --workers processes."""
    summary = run_sweep(tiny_spec(tmp_path / "local.h5", trials=1), executor="dask", workers=2)
    assert summary.complete and summary.executor == "dask"
    assert open_archive(tmp_path / "local.h5").n_trials == 2


def test_unreachable_scheduler_is_one_clear_error(tmp_path):
    from hopper.sweep import SweepError

    with pytest.raises(SweepError, match="cannot reach the Dask scheduler at tcp://127.0.0.1:9"):
        run_sweep(tiny_spec(tmp_path / "x.h5", trials=1), scheduler="tcp://127.0.0.1:9", connect_timeout=1.0)
    assert not (tmp_path / "x.h5").exists()
