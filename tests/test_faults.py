"""Faults, for real: concurrent writers, SIGKILL at random moments, a full disk, damaged bytes.

Real processes on tiny scenes (20 particles, g = 0.05: a second or two per trial on
one core); the long variants are marked slow.  docs/campaigns.md ("What hopper
promises") lists which promise each test checks.
"""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from hopper.archive import ArchiveError, open_archive

SIM = [sys.executable, "-m", "hopper.cli.app", "sim"]
TINY = ["--particles", "20", "--half-width", "8", "--solver", "lagged", "--g", "0.05"]


def _run_together(commands: list[list[str]], cwd: Path) -> list[subprocess.CompletedProcess]:
    procs = [subprocess.Popen(c, cwd=cwd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True) for c in commands]
    out = []
    for p, c in zip(procs, commands):
        stdout, _ = p.communicate(timeout=300)
        out.append(subprocess.CompletedProcess(c, p.returncode, stdout))
    return out


def test_two_sims_on_one_archive_with_the_same_seed_lose_nothing(tmp_path):
    """Two `hopper sim` processes started together on one archive, both --seed 0:
    each takes its seeds under the archive's seed lock as its trials start, so
    both finish, every trial of both is archived once, and together they hold
    the seeds of k = 0 .. 7 (without the claims both would choose k = 0 .. 3,
    and the second to finish would lose its trials)."""
    from hopper.seeds import trial_seed

    common = [*SIM, *TINY, "-w", "0.6", "--seed", "0", "--trials", "4", "--workers", "1", "--out", "c.h5"]
    first, second = _run_together([common, [*common, "--batch", "1"]], tmp_path)  # --batch 1: the default, told apart
    for r in (first, second):
        assert r.returncode == 0, r.stdout
        assert "4 trials appended" in r.stdout and "Traceback" not in r.stdout
    c = open_archive(tmp_path / "c.h5")
    assert sorted(c.trials["seed"].tolist()) == sorted(trial_seed(0, 0.6, 0.05, k) for k in range(8))
    runs = [c.appends[a]["command_line"].endswith("--batch 1") for a in c.trials["append_index"].tolist()]
    assert sorted(runs) == [False] * 4 + [True] * 4  # four trials from each
    assert runs != sorted(runs) and runs != sorted(runs, reverse=True)  # they ran at the same time
    assert sorted(p.name for p in tmp_path.iterdir()) == ["c.h5"]  # no shards or claims left behind


# -- SIGKILL of a sweep at random moments, on both executors ------------------------------------

SWEEP = ["--particles", "20", "--half-width", "8", "--solver", "lagged", "-w", "0.6,2.0", "-g", "0.05", "--trials", "3"]


def _spec(out: Path):
    from test_sweep import tiny_spec

    return tiny_spec(out, trials=3, w=(0.6, 2.0), g=(0.05,))


@pytest.fixture(scope="module")
def reference_path(tmp_path_factory) -> Path:
    """The uninterrupted sweep, in this process (its kernels warm the cache the
    killed processes load)."""
    from hopper.sweep import run_sweep

    path = tmp_path_factory.mktemp("reference") / "reference.h5"
    assert run_sweep(_spec(path)).complete
    return path


@pytest.fixture(scope="module")
def reference(reference_path) -> dict:
    from test_sweep import by_key

    trials = by_key(reference_path)
    assert len(trials) == 6 and {v[0] for v in trials.values()} >= {"drained"}
    return trials


def _snapshot(out: Path) -> tuple[float, tuple[str, ...]]:
    """What shows that a sweep made progress: the archive's mtime and the shards."""
    from hopper.sweep import list_shards, shard_folder

    mtime = out.stat().st_mtime if out.exists() else 0.0
    return mtime, tuple(p.name for p in list_shards(shard_folder(out)))


def _kill_at_random_moments(out: Path, executor: list[str], kills: int, seed: int, reference: dict) -> list[int]:
    """Start `hopper sweep ... --resume` `kills` times and SIGKILL its process
    group (the client and its workers: the machine went away) once at a random
    moment of start-up and otherwise at random moments after it made progress;
    after each kill check what it left. Returns how many trials it had finished
    (archived or in a shard) after each kill."""
    from test_sweep import _check_partial, _sweeping

    cmd = [*SIM[:-1], "sweep", *SWEEP, *executor, "--out", str(out), "--resume"]
    rng = np.random.default_rng(seed)
    counts = []
    for attempt in range(kills):
        before = _snapshot(out)
        proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
        deadline = time.monotonic() + 120
        while not _sweeping(proc.pid) and proc.poll() is None and time.monotonic() < deadline:
            time.sleep(0.02)
        if attempt > 0:  # wait for a trial to reach a shard or the archive, then a random moment
            while _snapshot(out) == before and proc.poll() is None and time.monotonic() < deadline:
                time.sleep(0.02)
        time.sleep(float(rng.uniform(0.0, 1.5)))
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
        _check_partial(out, reference)  # the archive opens; each trial in it and in the shards is whole and identical
        counts.append(len(_finished(out)))
    return counts


def _finished(out: Path) -> set:
    """The trials a killed sweep left, in its archive or in its shards."""
    from test_sweep import by_key

    from hopper.sweep import list_shards, shard_folder

    keys = set(by_key(out)) if out.exists() else set()
    for shard in list_shards(shard_folder(out)):
        keys |= set(by_key(shard))
    return keys


def _finish_and_compare(out: Path, reference: dict, counts: list[int], **executor) -> None:
    from test_sweep import by_key

    from hopper.sweep import run_sweep, shard_folder

    assert counts == sorted(counts)  # a finished trial is never lost
    summary = run_sweep(_spec(out), resume=True, **executor)
    assert summary.complete and summary.campaigns[0].present_after == 6
    assert summary.campaigns[0].ran == 6 - counts[-1]  # only the unfinished ones ran again
    assert by_key(out) == reference  # 0 lost, 0 duplicated, outcomes and trajectories identical
    assert open_archive(out).n_trials == 6
    assert not shard_folder(out).exists()


@pytest.mark.parametrize("kills", [2, pytest.param(6, marks=pytest.mark.slow)])
def test_sigkill_of_a_sweep_on_worker_processes_then_resume(tmp_path, reference, kills):
    out = tmp_path / "killed.h5"
    counts = _kill_at_random_moments(out, ["--executor", "processes", "--workers", "2"], kills, 48 + kills, reference)
    _finish_and_compare(out, reference, counts, executor="processes", workers=2)


@pytest.mark.parametrize("kills", [2, pytest.param(6, marks=pytest.mark.slow)])
def test_sigkill_of_a_sweep_on_a_dask_local_cluster_then_resume(tmp_path, reference, kills):
    pytest.importorskip("distributed", reason="Dask is an optional extra: pip install 'hopper[dask]'")
    out = tmp_path / "killed.h5"
    counts = _kill_at_random_moments(out, ["--executor", "dask", "--workers", "2"], kills, 480 + kills, reference)
    _finish_and_compare(out, reference, counts, executor="dask", workers=2)


# -- a full disk ----------------------------------------------------------------------------------


def test_a_sweep_that_fills_its_file_size_limit_keeps_everything_it_finished(tmp_path, reference_path, reference):
    """`hopper sweep` in a child whose files may not grow past a limit (RLIMIT_FSIZE:
    a write past it fails with EFBIG, as one past a full disk fails with ENOSPC),
    set between the size of a one-trial shard and that of the whole archive, so
    the shards are written and a merge fails part-way.  The sweep ends with one
    line and exit 2; the archive opens and holds trials of the reference only,
    no temporary file is left, and a resume without the limit runs only the
    trials that had not finished and ends identical to the uninterrupted sweep."""
    import resource

    from test_sweep import _check_partial

    from hopper.archive import append_trials

    ref = open_archive(reference_path)
    single = 0
    for k in range(ref.n_trials):  # what one trial's shard weighs
        probe = tmp_path / f"single{k}.h5"
        prov = {n: v for n, v in ref.appends[int(ref.trials["append_index"][k])].items() if n != "n_trials"}
        append_trials(probe, ref.config, [ref.result(k)], prov)
        single = max(single, probe.stat().st_size)
        probe.unlink()
    whole = reference_path.stat().st_size
    assert single < whole
    limit = (single + whole) // 2

    def limited() -> None:
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # EFBIG instead of the signal
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))

    out = tmp_path / "full.h5"
    cmd = [*SIM[:-1], "sweep", *SWEEP, "--workers", "1", "--out", str(out)]
    r = subprocess.run(cmd, preexec_fn=limited, capture_output=True, text=True, timeout=300)
    lines = [line for line in r.stderr.strip().splitlines() if line.startswith("error:")]
    assert r.returncode == 2, (r.stdout, r.stderr)
    assert "Traceback" not in r.stderr + r.stdout
    assert len(lines) == 1 and "could not write archive" in lines[0] and "File too large" in lines[0], r.stderr
    _check_partial(out, reference)  # opens; every trial whole and identical
    assert not list(tmp_path.rglob("*.tmp"))
    assert open_archive(out).n_trials < 6  # a merge failed part-way
    _finish_and_compare(out, reference, [len(_finished(out))])


def test_a_sim_whose_disk_fills_keeps_the_trials_it_archived(tmp_path, monkeypatch):
    """The disk fills when `hopper sim` merges its second trial into the archive
    (an injected ENOSPC where the new file is synced, from then on): one line,
    exit 2, the first trial archived intact, the second in its shard, no temporary
    file and no seed claim left; the next run merges that shard and goes on."""
    import errno

    from typer.testing import CliRunner

    from test_sweep import by_key

    import hopper.archive as archive
    from hopper.cli.app import app
    from hopper.seeds import trial_seed
    from hopper.sweep import list_shards, shard_folder

    out = tmp_path / "c.h5"
    real_fsync, before = archive._fsync, {}

    def filling(path):
        if path == f"{out}.tmp" and out.exists() and open_archive(out).n_trials == 1:
            before.update(by_key(out))
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), path)
        real_fsync(path)

    monkeypatch.setattr(archive, "_fsync", filling)
    args = ["sim", *TINY, "-w", "2.0", "--trials", "3", "--workers", "1", "--out", str(out)]
    r = CliRunner().invoke(app, args, env={"COLUMNS": "1000"})
    errors = [line for line in r.output.splitlines() if line.startswith("error:")]
    assert r.exit_code == 2 and "Traceback" not in r.output, r.output
    assert len(errors) == 1 and "could not write archive" in errors[0] and "No space left on device" in errors[0]
    seed = [trial_seed(0, 2.0, 0.05, k) for k in range(4)]
    assert by_key(out) == before and sorted(k[2] for k in before) == seed[:1]
    kept = sorted(s for shard in list_shards(shard_folder(out)) for _, _, s in by_key(shard))
    assert kept in (seed[1:2], seed[1:3])  # the trial(s) whose merge failed (merges are spaced: one or two)
    assert not list(tmp_path.rglob("*.tmp")) and not list(tmp_path.rglob("*.seeds"))
    monkeypatch.setattr(archive, "_fsync", real_fsync)
    r = CliRunner().invoke(app, [*args[:-4], "--trials", "1", "--out", str(out)])
    assert r.exit_code == 0, r.output
    after = by_key(out)
    assert sorted(k[2] for k in after) == seed[: len(kept) + 2] and all(after[k] == v for k, v in before.items())
    assert sorted(p.name for p in tmp_path.iterdir()) == ["c.h5"]


# -- damaged bytes: one clear error, never a wrong number -----------------------------------------


class Pristine:
    """A small archive's bytes, every value read from it, and what `hopper info`
    prints for it (a short repr: hypothesis prints its arguments)."""

    def __init__(self, data: bytes, values: dict, info: str):
        self.data, self.values, self.info = data, values, info

    def __repr__(self) -> str:
        return f"<archive of {len(self.data)} bytes>"


def _info(path: Path) -> tuple[int, str]:
    from typer.testing import CliRunner

    from hopper.cli.app import app

    r = CliRunner().invoke(app, ["info", str(path)], env={"COLUMNS": "1000"})
    assert r.exception is None or isinstance(r.exception, SystemExit), repr(r.exception)
    assert "Traceback" not in r.output
    return r.exit_code, r.output.replace(str(path), "ARCHIVE")


@pytest.fixture(scope="module")
def small_archive(tmp_path_factory) -> Pristine:
    """13 appends (more links than a group keeps compactly: /hopper/appends has
    dense storage) of 40-particle trials, one with frames."""
    from test_archive import CONFIG, PROVENANCE, make_result, with_frames

    from hopper.archive import append_trials

    path = tmp_path_factory.mktemp("damaged") / "small.h5"
    rng = np.random.default_rng(48)
    for s in range(12):
        append_trials(path, CONFIG, [make_result(rng, s, 1.6 if s % 2 else 2.4)], {**PROVENANCE, "append": s})
    append_trials(path, CONFIG, [with_frames(make_result(rng, 12), rng, 6)], PROVENANCE)
    code, info = _info(path)
    assert code == 0
    return Pristine(path.read_bytes(), _everything(open_archive(path)), info)


def _everything(c) -> dict:
    """Every value an archive gives: tables, ragged arrays, texts, and each trial's
    frames (read from the file on demand)."""
    out = {
        "config_json": c.config_json, "provenance": c.provenance, "appends": c.appends, "creator": c.creator,
        "author": c.author, "schema": c.schema_version,
        **{f"trials/{k}": v for k, v in c.trials.items()},
        **{f"ragged/{k}": v for k, v in c.ragged.items()},
    }  # fmt: skip
    for k in range(c.n_trials):
        positions, steps = c.frames(k)
        out[f"frames/{k}"], out[f"frame_steps/{k}"] = positions, steps
    return out


def _same(a, b) -> bool:
    if isinstance(a, np.ndarray):
        return (
            isinstance(b, np.ndarray)
            and a.dtype == b.dtype
            and a.shape == b.shape
            and np.array_equal(a, b, equal_nan=a.dtype.kind in "fc")
        )
    return a == b


damage = st.one_of(
    st.tuples(
        st.just("flip"), st.lists(st.tuples(st.floats(0, 1, exclude_max=True), st.integers(1, 255)), min_size=1, max_size=8)
    ),
    st.tuples(st.just("truncate"), st.floats(0, 1, exclude_max=True)),
    st.tuples(st.just("overwrite"), st.floats(0, 1, exclude_max=True), st.binary(min_size=1, max_size=64)),
)


def _damaged(data: bytes, how) -> bytes:
    buf = bytearray(data)
    if how[0] == "flip":
        for where, mask in how[1]:
            buf[int(where * len(buf))] ^= mask
    elif how[0] == "truncate":
        del buf[int(how[1] * len(buf)) :]
    else:
        at = int(how[1] * len(buf))
        buf[at : at + len(how[2])] = how[2][: len(buf) - at]
    return bytes(buf)


def _check_damaged(tmp_path: Path, pristine: Pristine, how, cli: bool = True) -> str:
    """Read a damaged copy: an ArchiveError of one line, or every value equal to
    the original's.  `hopper info` on it: one error line and exit 2, or exit 0
    and what it prints for the original (it reads no frames, so it may pass where
    reading the frames fails), never a traceback.  Returns 'detected' or 'harmless'."""
    probe = tmp_path / "probe.h5"
    probe.write_bytes(_damaged(pristine.data, how))
    try:
        got = _everything(open_archive(probe))
    except ArchiveError as exc:
        assert "\n" not in str(exc)
        verdict = "detected"
    else:
        assert got.keys() == pristine.values.keys()
        wrong = [k for k in pristine.values if not _same(pristine.values[k], got[k])]
        assert not wrong, f"{how}: read without an error but differs in {wrong[:5]}"
        verdict = "harmless"
    if cli:
        code, output = _info(probe)
        lines = [line for line in output.strip().splitlines() if line.strip()]
        assert (code == 2 and len(lines) == 1 and lines[0].startswith("error: ")) or (code == 0 and output == pristine.info), (
            how,
            output,
        )
    return verdict


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(how=damage)
def test_damaged_bytes_give_one_clear_error_never_a_wrong_number(tmp_path, small_archive, how):
    _check_damaged(tmp_path, small_archive, how)


@pytest.mark.slow
@settings(max_examples=3000, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(how=damage)
def test_damaged_bytes_give_one_clear_error_never_a_wrong_number_at_length(tmp_path, small_archive, how):
    _check_damaged(tmp_path, small_archive, how)


def test_damage_anywhere_is_mostly_detected(tmp_path, small_archive):
    """Single flipped bytes at 150 evenly spaced offsets: each is detected or
    harmless (read as above), and most are detected (the bytes that do not matter
    are padding and unused space)."""
    verdicts = [_check_damaged(tmp_path, small_archive, ("flip", [(i / 150, 0xFF)]), cli=False) for i in range(150)]
    assert verdicts.count("detected") > 0.6 * len(verdicts)


# -- a CUDA launch killed mid-run (run on a GPU machine) ----------------------------------------


def _has_cuda() -> bool:
    import warp as wp

    wp.init()
    return wp.is_cuda_available()


@pytest.mark.cuda
@pytest.mark.skipif(not _has_cuda(), reason="needs a CUDA device")
def test_a_cuda_sweep_killed_mid_launch_keeps_every_archived_trial(tmp_path):
    """One CUDA launch of 32 trials (100 particles, g = 0.02: about a minute), its
    trials archived to a shard as they end; SIGKILL the sweep's process group at
    a random moment after the first trials reached the shard.  Every trial in the
    archive or its shards then is whole and is in the finished campaign unchanged;
    the resume (continuing the running trials from their checkpoints) completes
    it, and `hopper verify` replays trials bit for bit on this GPU."""
    from test_sweep import by_key

    from hopper.sweep import list_shards, shard_folder

    out = tmp_path / "gpu.h5"
    cmd = [*SIM[:-1], "sweep", "--particles", "100", "--half-width", "10", "--solver", "lagged", "-w", "1.0,3.0",
           "-g", "0.02", "--trials", "16", "--device", "cuda", "--out", str(out), "--resume"]  # fmt: skip
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    deadline = time.monotonic() + 900
    while not list_shards(shard_folder(out)) and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.1)
    time.sleep(float(np.random.default_rng().uniform(0.0, 20.0)))
    with contextlib.suppress(ProcessLookupError):
        os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    before = by_key(out) if out.exists() else {}
    for shard in list_shards(shard_folder(out)):
        before.update(by_key(shard))  # each opens: every trial in it is whole
    assert before, "nothing reached the archive or a shard before the kill"
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=1800)
    assert r.returncode == 0, r.stdout + r.stderr
    after = by_key(out)
    assert len(after) == 32 and not shard_folder(out).exists()
    assert all(after[key] == value for key, value in before.items())  # what was archived survived, unchanged
    r = subprocess.run([*SIM[:-1], "verify", str(out), "--trial", "0", "-k", "-1"], capture_output=True, text=True, timeout=1800)
    assert r.returncode == 0, r.stdout + r.stderr
