"""The terminal: tables at 80 columns, `-h`/`--version`, and a `--help` that does
not import the heavy modules."""

from __future__ import annotations

import io
import os
import subprocess
import sys
from pathlib import Path

import pytest
from rich.console import Console
from rich.table import Table
from typer.testing import CliRunner

from hopper.cli.app import app

ROOT = Path(__file__).resolve().parents[1]
FIG5 = ROOT / "archive" / "cpu_N800_g1e-2_fig5.h5"
runner = CliRunner()


def hopper(*args: str, columns: int = 80) -> subprocess.CompletedProcess:
    env = {**os.environ, "COLUMNS": str(columns), "TERM": "dumb"}
    return subprocess.run([sys.executable, "-m", "hopper.cli.app", *args], capture_output=True, text=True, env=env,
                          timeout=600)  # fmt: skip


# -- tables ------------------------------------------------------------------------------


def test_fit_at_80_columns_cuts_no_number():
    """`hopper fit` on a committed archive at COLUMNS=80: no cell is cut ("…"), no
    line is wider than 80, and every fitted Gompertz number is printed whole."""
    from hopper.analysis.tables import analyse
    from hopper.archive import load_trials
    from hopper.cli.fit import _ci, _f

    result = hopper("fit", str(FIG5), "--bootstrap", "0")
    assert result.returncode == 0, result.stderr
    assert "…" not in result.stdout
    assert max(len(line) for line in result.stdout.splitlines()) <= 80
    analysis = analyse(load_trials([str(FIG5)]), n_boot=0)
    fits = [r.fit for r in analysis.gompertz if r.fit is not None]
    assert len(fits) == 3
    for f in fits:
        for text in (_f(f.b), _ci(*f.b_ci), _f(f.h0), _ci(*f.h0_ci), _f(f.eta), _ci(*f.eta_ci), _f(f.p_clog)):
            assert text in result.stdout, text
    for c in analysis.conditions:
        assert _ci(c.p_low, c.p_high) in result.stdout


def wide_table() -> Table:
    t = Table(title="a wide table")
    for h in ["w/d", "g", *[f"column {i}" for i in range(10)]]:
        t.add_column(h, justify="right")
    for w in (1.25, 1.6):
        t.add_row(f"{w:g}", "0.01", *[f"[{0.00612 + i:.5g}, {0.0103 * (i + 1):.5g}]" for i in range(10)])
    return t


def test_print_table_splits_a_wide_table_repeating_its_key():
    from hopper.cli.common import print_table

    out = io.StringIO()
    console = Console(file=out, width=80)
    print_table(wide_table(), keep=2, out=console)
    text = out.getvalue()
    lines = text.splitlines()
    assert "…" not in text and max(map(len, lines)) <= 80
    assert lines[0].strip() == "a wide table"
    headers = [line for line in lines if "w/d" in line]
    assert len(headers) >= 2 and all("g" in line for line in headers)  # the key in every part
    for i in range(10):
        assert f"column {i}" in text
        assert f"[{0.00612 + i:.5g}, {0.0103 * (i + 1):.5g}]" in text
    # wide enough: one table
    out = io.StringIO()
    print_table(wide_table(), keep=2, out=Console(file=out, width=400))
    assert sum("w/d" in line for line in out.getvalue().splitlines()) == 1


# -- the app: -h, --version, a light --help ------------------------------------------------


def test_h_is_help_and_version_prints_the_version():
    from hopper import __version__

    assert runner.invoke(app, ["-h"]).output == runner.invoke(app, ["--help"]).output
    assert "Commands" in runner.invoke(app, ["-h"]).output
    r = runner.invoke(app, ["sim", "-h"])
    assert r.exit_code == 0 and "--particles" in r.output
    r = runner.invoke(app, ["--version"])
    assert r.exit_code == 0 and r.output.strip() == f"hopper {__version__}"


@pytest.mark.parametrize(
    "args", [["--help"], ["sim", "--help"], ["fit", "--help"], ["show", "--help"], ["bench", "movie", "--help"]]
)
def test_help_imports_no_heavy_module(args):
    """What makes `hopper --help` slow is importing Warp, SciPy, matplotlib,
    h5py and NumPy; help needs none of them."""
    code = (
        "import sys\nfrom typer.testing import CliRunner\nfrom hopper.cli.app import app\n"
        f"r = CliRunner().invoke(app, {args!r})\nassert r.exit_code == 0, r.output\n"
        "print(' '.join(m for m in ('warp', 'scipy', 'matplotlib', 'h5py', 'numpy') if m in sys.modules))\n"
    )
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip() == ""
