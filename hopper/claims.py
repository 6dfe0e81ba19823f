"""The seeds of `hopper sim`: taken a batch at a time under the archive's seed lock.

`hopper sim` gives trial k of its condition the seed ``--seed + k``, skipping the
seeds the archive already holds for that condition, so that a trial (w/d, g,
seed) is never run twice.  Two runs on one archive with the same --seed would
both choose the same free seeds, and the second to finish would find its trials
archived already (an archive holds a trial once) and lose its work.

So a run takes its seeds lazily, a batch just before it starts, under a lock
(``ARCHIVE.claims/lock``): the next seeds that neither the archive nor any live
run holds, which it records in its own claim file in that folder
(``<host>-<pid>-<id>.seeds``, JSON: condition and seeds).  It holds a flock on
its claim file while it lives, so a claim file nobody holds is one left by a
killed run: it is removed, and its seeds (never archived) are free again.  A
seed stays claimed until its trial is archived (an unstable trial's seed until
the run ends), and the folder goes with the last run.  Only the seed list of
one batch per worker exists at a time, however many trials are asked for.
"""

from __future__ import annotations

import contextlib
import itertools
import json
import os
import platform
import uuid
from collections.abc import Iterable, Iterator
from pathlib import Path

from hopper.config import ConfigError
from hopper.locks import held_elsewhere, hold

CLAIMS_SUFFIX = ".claims"
CLAIM_FILE_SUFFIX = ".seeds"
MAX_SEED = 2**63 - 1


def claims_folder(archive: str | os.PathLike) -> Path:
    archive = Path(archive)
    return archive.with_name(archive.name + CLAIMS_SUFFIX)


class SeedClaims:
    """A run's claim on the seeds of one condition of an archive (a context
    manager: the claim file exists between enter and exit)."""

    def __init__(self, archive: str | os.PathLike, w_over_d: float, g: float, base_seed: int, trials: int):
        if not 0 <= base_seed <= MAX_SEED - trials:
            raise ConfigError(f"--seed must be a non-negative integer below 2**63 - trials, got {base_seed}")
        self.archive = Path(archive)
        self.folder = claims_folder(self.archive)
        self.condition = (float(w_over_d), float(g))
        self.base_seed = int(base_seed)
        self._next_k = 0
        self._held: set[int] = set()
        self._fd: int | None = None
        self._path = self.folder / f"{platform.node()}-{os.getpid()}-{uuid.uuid4().hex[:8]}{CLAIM_FILE_SUFFIX}"

    def __enter__(self) -> "SeedClaims":
        with hold(self.folder / "lock"):
            self._fd = os.open(self._path, os.O_RDWR | os.O_CREAT | os.O_EXCL, 0o644)
            with contextlib.suppress(ImportError, OSError):  # without flock the claim never looks abandoned
                import fcntl

                fcntl.flock(self._fd, fcntl.LOCK_EX)  # a new file: nobody else holds it
            self._write()
        return self

    def __exit__(self, *exc) -> None:
        def empty() -> bool:
            try:
                return all(p.name == "lock" for p in self.folder.iterdir())
            except FileNotFoundError:
                return False

        with hold(self.folder / "lock", remove_if=empty):
            with contextlib.suppress(FileNotFoundError):
                self._path.unlink()
            if self._fd is not None:
                os.close(self._fd)
                self._fd = None

    # -- taking and giving back seeds ---------------------------------------------
    def take(self, count: int) -> list[int]:
        """The next `count` free seeds, now claimed by this run."""
        with hold(self.folder / "lock"):
            used = self._archived() | self._claimed_elsewhere() | self._held
            seeds = []
            for k in itertools.count(self._next_k):
                if len(seeds) == count:
                    break
                seed = self.base_seed + k
                if seed > MAX_SEED:
                    raise ConfigError(f"no free seeds left below 2**63 after --seed {self.base_seed}")
                self._next_k = k + 1
                if seed not in used:
                    seeds.append(seed)
            self._held.update(seeds)
            self._write()
        return seeds

    def archived(self, seeds: Iterable[int]) -> None:
        """Drop the claim on seeds whose trials are in the archive now."""
        self._held.difference_update(int(s) for s in seeds)

    def specs(self, trials: int, block: int) -> "ClaimedSpecs":
        """`trials` TrialSpecs of the condition, their seeds taken `block` at a time as iterated."""
        return ClaimedSpecs(self, trials, block)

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

    def _claimed_elsewhere(self) -> set[int]:
        """Seeds of the condition held by other live runs; claim files of dead runs are removed."""
        seeds: set[int] = set()
        for path in self.folder.glob(f"*{CLAIM_FILE_SUFFIX}"):
            if path == self._path:
                continue
            if not held_elsewhere(path):
                with contextlib.suppress(FileNotFoundError):
                    path.unlink()  # its run died: its seeds were never archived
                continue
            try:
                claim = json.loads(path.read_text())
                if (float(claim["w_over_d"]), float(claim["g"])) == self.condition:
                    seeds.update(int(s) for s in claim["seeds"])
            except (OSError, ValueError, KeyError, TypeError):
                continue  # a live run's file that it is creating (empty): it holds no seed yet
        return seeds


class ClaimedSpecs:
    """`trials` TrialSpecs whose seeds are taken from a SeedClaims `block` at a
    time, as the campaign asks for the next trial; ``len()`` is the count."""

    def __init__(self, claims: SeedClaims, trials: int, block: int):
        self.claims, self.trials, self.block = claims, trials, max(1, block)

    def __len__(self) -> int:
        return self.trials

    def __iter__(self) -> Iterator:
        from hopper.engine import TrialSpec

        w, g = self.claims.condition
        left = self.trials
        while left > 0:
            seeds = self.claims.take(min(self.block, left))
            left -= len(seeds)
            for seed in seeds:
                yield TrialSpec(w, g, seed)
