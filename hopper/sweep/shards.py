"""Shards, merges, checkpoints and the locks of an archive's shard folder.

Every run that writes a campaign archive (`hopper sweep` and `hopper sim`) does so
through its shard folder, ``ARCHIVE.shards/`` beside it (or under ``--shard-dir``):

- **Shards.** A worker appends each finished trial at once to a *shard*, a small
  archive of its own (``append_trials``: written beside, fsynced, renamed, so a
  shard is whole or absent; a killed write leaves a ``*.tmp`` that is ignored and
  cleaned up).
- **Merges.** The client moves shard trials into the archive (:func:`merge_shards`:
  one atomic ``append_trials`` per worker provenance, dropping any trial the
  archive already holds) and only then deletes the shards.  So the archive is
  always as of its last merge, every trial whole, and a trial run twice (a Dask
  retry, an orphaned worker) is dropped.
- **Checkpoints.** A launch saves the state of its running trials to ``*.ckpt``
  every :data:`CHECKPOINT_SECONDS`, after handing the trials that ended to its
  shard (:class:`Checkpointer`: a trial is always in the shard or the checkpoint,
  or both); a later run continues each checkpointed trial from its latest
  checkpoint (same configuration and device kind only), bit for bit.
- **Locks.** ``sweep.lock`` is held for a run's whole life: exclusively by a sweep
  (one sweep at a time, and no `hopper sim` beside it), shared by each `hopper sim`
  (several may run at once: they share out the seeds, :mod:`hopper.claims`, under
  ``claims.lock``).  A sim's shards and checkpoints carry its run id before
  :data:`~hopper.sweep.worker.OWNER_SEPARATOR` in their names, so that each sim
  merges its own and those of runs that died (:func:`owner_of`); a sweep, alone,
  merges them all.  The folder goes when the last run leaves nothing in it.
"""

from __future__ import annotations

import contextlib
import json
import os
import time
from collections.abc import Collection, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from hopper.claims import CLAIM_FILE_SUFFIX, CLAIMS_LOCK
from hopper.config import SimConfig
from hopper.sweep.spec import SweepError
from hopper.sweep.worker import OWNER_SEPARATOR

RUN_LOCK = "sweep.lock"
"""Held by every run on the archive: exclusively by a sweep, shared by a sim."""


def shard_folder(archive: Path, shard_root: str | os.PathLike | None = None) -> Path:
    """Where the shards of an archive live: ARCHIVE.shards beside it, or under shard_root."""
    root = Path(shard_root) if shard_root is not None else Path(archive).parent
    return root / (Path(archive).name + ".shards")


def list_shards(folder: Path) -> list[Path]:
    """The complete shards in a folder (half-written ones end in .tmp and are skipped)."""
    if not folder.is_dir():
        return []
    return sorted(p for p in folder.iterdir() if p.suffix == ".h5" and p.is_file())


def owner_of(path: str | os.PathLike) -> str:
    """The run id a shard or checkpoint was written for ('': a sweep's)."""
    name = os.path.basename(path)
    return name.split(OWNER_SEPARATOR, 1)[0] if OWNER_SEPARATOR in name else ""


@dataclass
class MergeStats:
    merged: int = 0
    """Trials added to the campaign."""
    duplicates: int = 0
    """Trials dropped because the campaign (or an earlier shard) already held them."""
    shards: int = 0
    bad: list[str] = field(default_factory=list)
    """Shards that could not be read (renamed to *.bad; their trials will rerun)."""
    seconds: float = 0.0
    keys: set = field(default_factory=set)
    """(w/d, g, seed) of the trials added."""


def trial_keys(trials: dict[str, np.ndarray]) -> set[tuple[float, float, int]]:
    return set(zip(trials["w_over_d"].tolist(), trials["g"].tolist(), trials["seed"].tolist()))


def merge_shards(
    archive: str | os.PathLike,
    config: SimConfig,
    shards: Sequence[str | os.PathLike],
    present: set[tuple[float, float, int]] | None = None,
) -> MergeStats:
    """Move the trials of `shards` into the campaign archive, then delete the shards.

    Trials the campaign already holds are dropped (so a shard merged before a crash
    and left behind, or a trial run twice, is harmless).  Trials are appended in
    one atomic ``append_trials`` per distinct provenance (i.e. per worker), so each
    trial keeps the record of the device it ran on.  A shard is deleted only once
    its trials are in the campaign.

    present: the archive's (w/d, g, seed) keys, if the caller keeps them (saves
    reading the archive; updated in place); else read from the archive.
    """
    from hopper.archive import ArchiveError, append_trials, open_archive

    t0 = time.perf_counter()
    stats = MergeStats()
    archive = os.fspath(archive)
    if present is None:
        present = trial_keys(open_archive(archive).trials) if os.path.exists(archive) else set()
    before = set(present)
    groups: dict[str, tuple[dict[str, Any], list]] = {}
    done: list[str] = []
    w0, g0 = config.scene.w_over_d, config.physics.g
    for shard in sorted(os.fspath(s) for s in shards):
        try:
            camp = open_archive(shard)
        except ArchiveError as exc:
            with contextlib.suppress(OSError):
                os.replace(shard, shard + ".bad")
            stats.bad.append(f"{shard}: {exc}")
            continue
        if camp.config.with_condition(w0, g0) != config:
            raise SweepError(f"shard {shard} was made with another configuration: it does not belong to {archive}; move it away")
        for k in range(camp.n_trials):
            key = (float(camp.trials["w_over_d"][k]), float(camp.trials["g"][k]), int(camp.trials["seed"][k]))
            if key in present:
                stats.duplicates += 1
                continue
            present.add(key)
            prov = {n: v for n, v in camp.appends[int(camp.trials["append_index"][k])].items() if n != "n_trials"}
            group = groups.setdefault(json.dumps(prov, sort_keys=True, default=str), (prov, []))
            group[1].append(camp.result(k))
        done.append(shard)
    try:
        for prov, results in groups.values():
            results.sort(key=lambda r: (r.w_over_d, r.g, r.seed))
            append_trials(archive, config, results, prov)
            stats.merged += len(results)
            added = {(r.w_over_d, r.g, r.seed) for r in results}
            stats.keys |= added
            before |= added
    finally:  # keep the caller's set true to the file
        present.intersection_update(before)
    for shard in done:
        with contextlib.suppress(FileNotFoundError):
            os.remove(shard)
    stats.shards = len(done)
    if done:
        fsync_dir(os.path.dirname(done[0]))
    stats.seconds = time.perf_counter() - t0
    return stats


# -- checkpoints of running trials ------------------------------------------------------------

CHECKPOINT_SECONDS = 60.0
"""A worker saves the state of its running trials at most this often."""

CHECKPOINT_SUFFIX = ".ckpt"
"""Checkpoint files in the shard folder (not .h5: they are no shards)."""

CHECKPOINT_VERSION = 1


def _device_kind(device: str) -> str:
    return "cuda" if device.startswith("cuda") else "cpu"


def write_checkpoint(path: str | os.PathLike, config_json: str, device: str, saved: dict[str, np.ndarray]) -> None:
    """Save a :meth:`Simulation.checkpoint` atomically (temporary file, rename).
    Built in memory and written in one plain write, like an archive (a full disk
    is an OSError there, which HDF5 never sees; hopper/archive.py)."""
    import io

    import h5py

    from hopper.campaign import git_commit

    path = os.fspath(path)
    tmp = path + ".tmp"
    image = io.BytesIO()
    with h5py.File(image, "w") as f:
        f.attrs.update(checkpoint_version=CHECKPOINT_VERSION, config_json=config_json, device_kind=_device_kind(device),
                       device=device, git_commit=git_commit())  # fmt: skip
        for name, values in saved.items():
            f.create_dataset(name, data=values, compression="gzip", compression_opts=1, shuffle=True)
    try:
        with open(tmp, "wb") as out:
            out.write(image.getbuffer())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.remove(tmp)
        raise


def list_checkpoints(folder: Path) -> list[Path]:
    if not folder.is_dir():
        return []
    return sorted(p for p in folder.iterdir() if p.name.endswith(CHECKPOINT_SUFFIX) and p.is_file())


def checkpoint_keys(path: str | os.PathLike) -> dict[tuple[float, float, int], int]:
    """(w/d, g, seed) -> steps done, for each trial a checkpoint holds ({} if unreadable)."""
    import h5py

    try:
        with h5py.File(path, "r") as f:
            keys = zip(f["w_over_d"][()].tolist(), f["g"][()].tolist(), f["seed"][()].tolist())
            return {(float(w), float(g), int(s)): int(n) for (w, g, s), n in zip(keys, f["trial_steps"][()].tolist())}
    except (OSError, KeyError):
        return {}


def read_checkpoint(path: str | os.PathLike, config_json: str, device: str) -> dict[str, np.ndarray] | None:
    """The arrays of a checkpoint if it was saved by this configuration on this
    kind of device (a trial continues bit for bit only there), else None."""
    import h5py

    try:
        with h5py.File(path, "r") as f:
            a = f.attrs
            if (int(a.get("checkpoint_version", -1)) != CHECKPOINT_VERSION or a.get("config_json") != config_json
                    or a.get("device_kind") != _device_kind(device)):  # fmt: skip
                return None
            return {name: f[name][()] for name in f}
    except (OSError, KeyError):
        return None


class Checkpointer:
    """Saves a running batch's state to its own checkpoint file at most every
    CHECKPOINT_SECONDS, after handing the trials that ended to the shard (so a
    trial is always in the shard or in the checkpoint, or both)."""

    def __init__(self, path: str, config_json: str, device: str, ended):
        self.path, self.config_json, self.device, self.ended = path, config_json, device, ended
        self._last = time.perf_counter()

    def maybe(self, sim) -> None:
        if time.perf_counter() - self._last < CHECKPOINT_SECONDS:
            return
        self.ended.close()
        write_checkpoint(self.path, self.config_json, self.device, sim.checkpoint())
        self._last = time.perf_counter()

    def remove(self) -> None:
        with contextlib.suppress(FileNotFoundError):
            os.remove(self.path)


def resume_from_checkpoints(sim, paths: Sequence[str], config_json: str, device: str) -> int:
    """Continue the trials of `sim` that a checkpoint holds (the latest state of
    each); returns how many."""
    wanted = {(t.w_over_d, t.g, t.seed): k for k, t in enumerate(sim.trials)}
    best: dict[tuple[float, float, int], tuple[int, str]] = {}
    for path in paths:
        for key, steps in checkpoint_keys(path).items():
            if key in wanted and steps > best.get(key, (-1, ""))[0]:
                best[key] = (steps, path)
    resumed = 0
    for path in sorted({p for _, p in best.values()}):
        saved = read_checkpoint(path, config_json, device)
        if saved is None:
            continue
        rows, trials = [], []
        for r, key in enumerate(zip(saved["w_over_d"].tolist(), saved["g"].tolist(), saved["seed"].tolist())):
            key = (float(key[0]), float(key[1]), int(key[2]))
            if best.get(key, (0, None))[1] == path:
                rows.append(r)
                trials.append(wanted[key])
        sim.continue_trials(saved, rows, trials)
        resumed += len(rows)
    return resumed


def drop_spent_checkpoints(folder: Path, present: set, live: Collection[str] = ()) -> None:
    """Delete the checkpoints whose every trial the archive already holds (but
    those of the live runs `live`, which delete their own)."""
    for path in list_checkpoints(folder):
        if owner_of(path) in live:
            continue
        keys = checkpoint_keys(path)
        if keys and set(keys) <= present:
            with contextlib.suppress(OSError):
                path.unlink()


def fsync_dir(folder: str) -> None:
    with contextlib.suppress(OSError):
        fd = os.open(folder, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


# -- the run lock -----------------------------------------------------------------------------

SHARED_LOCK_PATIENCE = 2.0
"""Seconds a sim waits for the run lock (a sim that is leaving holds it
exclusively for a moment, to remove the folder)."""


@contextlib.contextmanager
def holding_run_lock(folder: Path, archive: Path, shared: bool = False) -> Iterator[None]:
    """Hold FOLDER/sweep.lock for a run (released by the kernel if the process
    dies), creating the folder: exclusively for a sweep, shared for a sim.  When
    the last run lets go and the folder holds nothing a later run needs, the
    folder goes (:func:`_spent`)."""
    from hopper.locks import hold

    lock = folder / RUN_LOCK

    def busy() -> SweepError:
        if shared:
            return SweepError(f"a hopper sweep is writing {archive} (it holds {lock}); wait for it to end")
        return SweepError(f"another hopper sweep or sim is writing {archive} (it holds {lock}); wait for it to end")

    with hold(lock, blocking=False, busy=busy, remove_if=lambda: _spent(folder), shared=shared,
              patience=SHARED_LOCK_PATIENCE if shared else 0.0):  # fmt: skip
        yield


def _spent(folder: Path) -> bool:
    """Whether the folder holds nothing a later run needs (no shard, checkpoint,
    set-aside shard or live claim); if so the files that mean nothing (half-written
    ones, dead claims, the claims lock) are removed first.  Asked by the last holder
    of the run lock, which then removes the lock and the folder."""
    from hopper.locks import held_elsewhere

    try:
        files = list(folder.iterdir())
    except FileNotFoundError:
        return False
    kept = (".h5", CHECKPOINT_SUFFIX, ".bad")
    if any(p.name.endswith(kept) for p in files):
        return False
    if any(p.name.endswith(CLAIM_FILE_SUFFIX) and held_elsewhere(p) for p in files):
        return False
    for p in files:
        if p.name != RUN_LOCK and (p.name.endswith((".tmp", CLAIM_FILE_SUFFIX)) or p.name == CLAIMS_LOCK):
            with contextlib.suppress(OSError):
                p.unlink()
    return True
