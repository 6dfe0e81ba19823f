"""Faults, for real: concurrent writers, SIGKILL at random moments, a full disk, damaged bytes.

Real processes on tiny scenes (20 particles, g = 0.05: a second or two per trial on
one core); the long variants are marked slow.  docs/campaigns.md ("What hopper
promises") lists which promise each test checks.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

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
    the seeds 0 .. 7 (before: both chose 0 .. 3, and the second to finish lost
    its trials with exit 2)."""
    common = [*SIM, *TINY, "-w", "0.6", "--seed", "0", "--trials", "4", "--workers", "1", "--out", "c.h5"]
    first, second = _run_together([common, [*common, "--batch", "1"]], tmp_path)  # --batch 1: the default, told apart
    for r in (first, second):
        assert r.returncode == 0, r.stdout
        assert "4 trials appended" in r.stdout and "Traceback" not in r.stdout
    c = open_archive(tmp_path / "c.h5")
    assert sorted(c.trials["seed"].tolist()) == list(range(8))
    runs = [a["command_line"].endswith("--batch 1") for a in c.appends]
    assert sorted(runs) == [False] * 4 + [True] * 4  # one append per trial, four from each
    assert runs != sorted(runs) and runs != sorted(runs, reverse=True)  # they ran at the same time
    assert sorted(p.name for p in tmp_path.iterdir()) == ["c.h5"]  # no claims left behind
