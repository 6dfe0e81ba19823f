"""docs/python.md runs: its ```python blocks, in order, in one namespace, in an
empty folder (as a reader would paste them), and they leave what they say."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

DOC = Path(__file__).resolve().parents[1] / "docs" / "python.md"


def python_blocks(text: str) -> list[tuple[int, str]]:
    """(first line number, code) of every ```python block."""
    blocks = []
    for match in re.finditer(r"^```python\n(.*?)^```", text, re.M | re.S):
        line = text.count("\n", 0, match.start()) + 2
        blocks.append((line, match.group(1)))
    return blocks


def test_the_worked_example_runs(tmp_path, monkeypatch, capsys):
    import gsd.hoomd

    import hopper

    monkeypatch.chdir(tmp_path)
    blocks = python_blocks(DOC.read_text())
    assert len(blocks) >= 5
    namespace: dict = {"__name__": "__main__"}
    for line, code in blocks:
        # padded so that a failure points at the line of docs/python.md
        exec(compile("\n" * (line - 1) + code, str(DOC), "exec"), namespace)
    out = capsys.readouterr().out
    assert "the archive holds what ran: True" in out
    # what the blocks say they made
    results, grid, analysis = namespace["results"], namespace["grid"], namespace["analysis"]
    assert isinstance(results, hopper.Results) and len(results) == 2 and results.path == Path("demo.h5")
    assert hopper.open_archive("demo.h5").n_trials == 2
    assert isinstance(grid, hopper.Archive) and len(grid) == 4 and grid.sweep_summary.complete
    assert sorted(c.w_over_d for c in analysis.conditions) == [0.8, 1.2]
    assert sum(c.trials for c in analysis.conditions) == 4
    positions, steps = hopper.open_archive("frames.h5").frames(0)
    with gsd.hoomd.open("trial0.gsd", "r") as trajectory:
        assert [f.configuration.step for f in trajectory] == steps.tolist()
        assert trajectory[0].particles.N == np.isfinite(positions[0]).all(axis=1).sum()
    assert Path("trial0.xyz").read_text().count("Properties=") == len(steps)
