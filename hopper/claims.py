"""The seeds of `hopper sim`: taken a task at a time under the archive's seed lock.

`hopper sim` gives its trials the next values of k (k = 0, 1, ...) of its condition
whose trials the archive does not hold, seed ``scheme.seed(w/d, g, k)``
(:class:`hopper.seeds.SeedScheme`), so that a trial (w/d, g, seed) is never run
twice.  Several sims may run on one archive at once (each holds the archive's run
lock shared, :mod:`hopper.sweep.shards`); two with the same campaign seed would
both choose the same free seeds, and the second to finish would find its trials
archived already (an archive holds a trial once) and lose its work.

So a run takes its seeds lazily, a task's worth just before the task starts,
under a lock (``ARCHIVE.shards/claims.lock``): the next seeds that neither the
archive nor any live run holds, which it records in its own claim file in that
folder (``<run id>.seeds``, JSON: condition and seeds).  It holds a flock on its
claim file while it lives, so a claim file nobody holds is one left by a killed
run: before its seeds count as free again, the shards that run left (named after
its run id) are merged into the archive (``on_leftovers``), so that the trials it
finished are kept, not run again.  A seed stays claimed until its trial is in
the archive (an unstable trial's seed until the run ends).  Only the seeds of the
tasks running or about to run exist at a time, however many trials are asked for.
"""

from __future__ import annotations

import contextlib
import itertools
import json
import os
import platform
import re
import uuid
from collections.abc import Callable, Iterable
from pathlib import Path

from hopper.config import ConfigError
from hopper.locks import held_elsewhere, hold
from hopper.seeds import MAX_SEED

CLAIM_FILE_SUFFIX = ".seeds"
CLAIMS_LOCK = "claims.lock"


def new_run_id() -> str:
    """A run's id: host, process, a random tag (letters, digits, '.', '-', '_' only)."""
    return re.sub(r"[^A-Za-z0-9._-]", "-", f"{platform.node()}-{os.getpid()}-{uuid.uuid4().hex[:8]}")


class SeedClaims:
    """A run's claim on the seeds of one condition of an archive (a context
    manager: the claim file exists between enter and exit).

    Args:
        folder: the archive's shard folder (it exists: the run holds its run lock).
        archive: the archive.
        condition: (w/d, g).
        seed_of: k -> seed (k = 0, 1, ...).
        trials: how many seeds to give out in all.
        below: give only k < below (None: any k).
        on_leftovers: called, under the lock, with the ids of the live runs (this
            one included) when the claims are entered and whenever a run is found
            dead; it merges every shard not written for one of them.
    """

    def __init__(self, folder: Path, archive: Path, condition: tuple[float, float], seed_of: Callable[[int], int],
                 trials: int, below: int | None = None,
                 on_leftovers: Callable[[set[str]], None] | None = None):  # fmt: skip
        self.folder, self.archive = Path(folder), Path(archive)
        self.condition = (float(condition[0]), float(condition[1]))
        self.seed_of, self.trials, self.below, self.on_leftovers = seed_of, trials, below, on_leftovers
        self.run_id = new_run_id()
        self.given = 0
        self._next_k = 0
        self._held: set[int] = set()
        self._live: set[str] = set()
        self._fd: int | None = None
        self._path = self.folder / f"{self.run_id}{CLAIM_FILE_SUFFIX}"

    def __enter__(self) -> "SeedClaims":
        with hold(self.folder / CLAIMS_LOCK):
            self._fd = os.open(self._path, os.O_RDWR | os.O_CREAT | os.O_EXCL, 0o644)
            with contextlib.suppress(ImportError, OSError):  # without flock the claim never looks abandoned
                import fcntl

                fcntl.flock(self._fd, fcntl.LOCK_EX)  # a new file: nobody else holds it
            self._write()
            self._settle(first=True)
        return self

    def __exit__(self, *exc) -> None:
        with hold(self.folder / CLAIMS_LOCK):
            with contextlib.suppress(FileNotFoundError):
                self._path.unlink()
            if self._fd is not None:
                os.close(self._fd)
                self._fd = None

    # -- taking and giving back seeds ---------------------------------------------
    def take(self, count: int) -> list[int]:
        """The next (at most) `count` free seeds, now claimed by this run; [] once
        `trials` were given or no k below `below` is free."""
        count = min(count, self.trials - self.given)
        if count <= 0:
            return []
        with hold(self.folder / CLAIMS_LOCK):
            claimed = self._settle()
            used = self._archived() | claimed | self._held
            seeds = []
            for k in itertools.count(self._next_k):
                if len(seeds) == count or (self.below is not None and k >= self.below):
                    break
                seed = self.seed_of(k)
                if seed > MAX_SEED:
                    raise ConfigError(f"no free seeds left below 2**63 at w/d={self.condition[0]:g}, g={self.condition[1]:g}")
                self._next_k = k + 1
                if seed not in used:
                    seeds.append(seed)
            self._held.update(seeds)
            self.given += len(seeds)
            self._write()
        return seeds

    def archived(self, keys: Iterable) -> None:
        """Drop the claim on the seeds of trials (w/d, g, seed) that are in the archive now."""
        self._held.difference_update(int(key[2]) for key in keys if (key[0], key[1]) == self.condition)

    def live_runs(self) -> set[str]:
        """The ids of the other runs on the archive that were alive at the last look."""
        return set(self._live)

    # -- the state on disk ----------------------------------------------------------
    def _write(self) -> None:
        """Rewrite this run's claim file (under the folder's lock)."""
        text = json.dumps({"w_over_d": self.condition[0], "g": self.condition[1], "seeds": sorted(self._held)})
        os.ftruncate(self._fd, 0)
        os.pwrite(self._fd, text.encode(), 0)

    def _archived(self) -> set[int]:
        if not self.archive.exists():
            return set()
        from hopper.archive import open_archive

        t = open_archive(self.archive).trials
        mask = (t["w_over_d"] == self.condition[0]) & (t["g"] == self.condition[1])
        return set(t["seed"][mask].tolist())

    def _settle(self, first: bool = False) -> set[int]:
        """Look at the other claim files: note the live runs, have the shards of
        dead ones merged (``on_leftovers``) and then drop their claims.  Returns
        the seeds of this condition that live runs hold (under the lock)."""
        live, dead, seeds = set(), [], set()
        for path in self.folder.glob(f"*{CLAIM_FILE_SUFFIX}"):
            if path == self._path:
                continue
            if not held_elsewhere(path):
                dead.append(path)
                continue
            live.add(path.name[: -len(CLAIM_FILE_SUFFIX)])
            try:
                claim = json.loads(path.read_text())
                if (float(claim["w_over_d"]), float(claim["g"])) == self.condition:
                    seeds.update(int(s) for s in claim["seeds"])
            except (OSError, ValueError, KeyError, TypeError):
                continue  # a live run's file that it is creating (empty): it holds no seed yet
        self._live = live
        if (first or dead) and self.on_leftovers is not None:
            self.on_leftovers(live | {self.run_id})
        for path in dead:
            with contextlib.suppress(FileNotFoundError):
                path.unlink()  # its run died: what it finished is merged, the rest is free again
        return seeds
