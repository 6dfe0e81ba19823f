"""Sweeps over several devices, one worker each (`--devices`): the same trials as one device."""

from __future__ import annotations

import multiprocessing
import os

import pytest
from typer.testing import CliRunner

from hopper.archive import open_archive
from hopper.cli.app import app
from hopper.sweep import shard_folder
from hopper.verify import compare

from test_sweep import TINY, one_line_error

runner = CliRunner()

# g = 0.05: the trials last a little longer than a few steps; 2 x 2 x 20 particles
GRID = [*TINY, "-w", "0.6,2.0", "-g", "0.05", "--trials", "2"]


def sweep(out, *args):
    r = runner.invoke(app, ["sweep", *GRID, "--out", str(out), *args], env={"COLUMNS": "400"})
    assert r.exit_code == 0, r.output
    return r


def results(path) -> dict:
    c = open_archive(path)
    return {(r.w_over_d, r.g, r.seed): r for r in (c.result(k) for k in range(c.n_trials))}


def assert_same_trials(path, reference) -> None:
    """Every trial bit for bit as in the reference archive (hopper.verify.compare)."""
    got, want = results(path), results(reference)
    assert sorted(got) == sorted(want) and len(got) == 4
    for key, r in want.items():
        assert compare(r, got[key]) == [], key


@pytest.fixture(scope="module")
def one_worker(tmp_path_factory):
    out = tmp_path_factory.mktemp("one") / "one.h5"
    sweep(out, "--device", "cpu", "--workers", "1")
    return out


def test_devices_cpu_cpu_equals_one_worker_on_one_device(tmp_path, one_worker):
    out = tmp_path / "two.h5"
    r = sweep(out, "--devices", "cpu,cpu")
    assert "4 of 4 planned trials (4 run now)" in r.output and "on processes" in r.output
    assert_same_trials(out, one_worker)
    c = open_archive(out)
    # the client's append says the workers chose; each worker's append names the device it ran on
    assert c.appends[0]["device"] == "auto" and {a["devices"] for a in c.appends} == {"cpu,cpu"}
    assert all(a["device"] == "cpu" for a in c.appends[1:]) and len(c.appends) >= 2
    assert not shard_folder(out).exists()


def test_devices_on_a_dask_local_cluster_of_one_worker_per_device(tmp_path, one_worker):
    pytest.importorskip("distributed", reason="Dask is an optional extra: pip install 'hopper[dask]'")
    out = tmp_path / "dask.h5"
    r = sweep(out, "--devices", "cpu,cpu", "--executor", "dask")
    assert "4 of 4 planned trials (4 run now)" in r.output and "on dask" in r.output
    assert_same_trials(out, one_worker)
    c = open_archive(out)
    assert all(a["device"] == "cpu" for a in c.appends[1:]) and len(c.appends) >= 2


def test_sim_on_devices_cpu_cpu_equals_sim_on_one_worker(tmp_path):
    sim = ["sim", "--particles", "20", "--g", "0.05", "--half-width", "8", "--solver", "lagged", "-w", "0.6", "--trials", "3"]
    one, two = tmp_path / "one.h5", tmp_path / "two.h5"
    r = runner.invoke(app, [*sim, "--out", str(one), "--device", "cpu", "--workers", "1"])
    assert r.exit_code == 0, r.output
    r = runner.invoke(app, [*sim, "--out", str(two), "--devices", "cpu,cpu"], env={"COLUMNS": "400"})
    assert r.exit_code == 0 and "3 trials appended" in r.output and "particle-steps/s on cpu,cpu" in r.output, r.output
    got, want = results(two), results(one)
    assert sorted(got) == sorted(want) and len(got) == 3
    assert all(compare(r, got[key]) == [] for key, r in want.items())
    assert all(a["device"] == "cpu" for a in open_archive(two).appends[1:])
    r = runner.invoke(app, [*sim, "--out", str(tmp_path / "x.h5"), "--devices", "cpu", "--device", "cpu"])
    one_line_error(r, "give --device or --devices, not both")


def test_python_sweep_on_devices_and_its_bad_devices(tmp_path, one_worker):
    import hopper
    from hopper.config import ConfigError

    grid = {"w_over_d": [0.6, 2.0], "g": 0.05, "n_particles": 20, "trials": 2, "half_width": 8.0, "solver": "lagged"}
    hopper.sweep(**grid, out=tmp_path / "api.h5", devices=["cpu", "cpu"])
    assert_same_trials(tmp_path / "api.h5", one_worker)
    with pytest.raises(ConfigError, match="unknown device 'tpu' in devices"):
        hopper.sweep(**grid, out=tmp_path / "x.h5", devices=["cpu", "tpu"])
    assert not (tmp_path / "x.h5").exists()


@pytest.mark.parametrize(
    "args, message",
    [
        (["--devices", "cuda:7"], "unknown or unavailable device 'cuda:7'"),
        (["--devices", "cpu,cuda"], "--devices cuda: this machine has no CUDA device"),
        (["--devices", ""], "--devices needs a comma-separated list of devices"),
        (["--devices", "cpu,gpu"], "--devices: unknown device 'gpu'"),
        (["--devices", "cpu", "--device", "cuda"], "give --device or --devices, not both"),
        (["--devices", "cpu,cpu", "--workers", "3"], "leave out --workers"),
        (["--devices", "cpu,cpu", "--executor", "inline"], "--executor inline runs on one device"),
        (["--devices", "cpu,cpu", "--scheduler", "tcp://127.0.0.1:9"], "--device auto"),
    ],
)
def test_bad_devices_are_one_line_exit_2_and_no_archive(tmp_path, monkeypatch, args, message):
    import warp as wp

    wp.init()
    if ("cuda:7" in args[1] and wp.get_cuda_device_count() > 7) or (args[1] == "cpu,cuda" and wp.is_cuda_available()):
        pytest.skip("this machine has the device")
    monkeypatch.chdir(tmp_path)
    r = runner.invoke(app, ["sweep", *GRID, "--out", "s.h5", *args])
    one_line_error(r, message)
    assert list(tmp_path.iterdir()) == []


def test_a_task_on_device_auto_runs_on_the_workers_own_device(monkeypatch):
    from hopper.sweep.devices import DEVICE_ENV
    from hopper.sweep.executors import _init_worker
    from hopper.sweep.worker import _resolve_task_device

    monkeypatch.setenv(DEVICE_ENV, "cuda:3")
    assert _resolve_task_device("auto") == "cuda:3" and _resolve_task_device("cpu") == "cpu"
    queue = multiprocessing.get_context("spawn").Queue()
    queue.put("cuda:1")
    _init_worker(None, (), queue)  # a pool worker's start takes the next device as its own
    assert os.environ[DEVICE_ENV] == "cuda:1" and _resolve_task_device("auto") == "cuda:1"


def test_tasks_on_several_gpus_are_one_launch_each_at_least_one_per_gpu():
    from hopper.sweep.plan import launch_slots, task_size

    two = ("cuda:0", "cuda:1")
    assert task_size("auto", 10, 800, None, "processes", devices=two) == 5
    assert task_size("auto", 10**6, 800, None, "processes", devices=two) == launch_slots(800)
    assert task_size("auto", 10, 800, 3, "processes", devices=two) == 3
    assert task_size("auto", 10, 800, None, "processes", devices=("cpu", "cpu")) == 1


@pytest.mark.cuda
def test_devices_cuda_equals_one_gpu(tmp_path):
    """Every CUDA device here (one worker each) gives the trials of one GPU (not run without CUDA)."""
    one, every = tmp_path / "one.h5", tmp_path / "every.h5"
    sweep(one, "--device", "cuda:0")
    sweep(every, "--devices", "cuda")
    assert_same_trials(every, one)
