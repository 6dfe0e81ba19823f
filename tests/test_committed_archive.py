"""The committed reproducibility archive regenerates its figures and tables on the CPU."""

import json
from pathlib import Path

from typer.testing import CliRunner

from hopper.archive import open_archive
from hopper.cli.app import app

ARCHIVE = Path(__file__).resolve().parent.parent / "archive"


def test_every_committed_archive_is_indexed_and_opens():
    index = json.loads((ARCHIVE / "index.json").read_text())
    files = sorted(p.name for p in ARCHIVE.glob("*.h5"))
    assert files and sorted(index) == files
    for name, entry in index.items():
        campaign = open_archive(ARCHIVE / name)
        assert campaign.n_trials == entry["trials"]


def test_figures_and_tables_regenerate_from_the_committed_archive(tmp_path):
    files = [str(p) for p in sorted(ARCHIVE.glob("*.h5"))]
    r = CliRunner().invoke(app, ["figures", *files, "--out", str(tmp_path / "fig"), "--paper", "--formats", "png"])
    assert r.exit_code == 0, r.output
    assert (tmp_path / "fig" / "fig3a.png").stat().st_size > 10_000
    assert (tmp_path / "fig" / "fig9a.png").exists()
    r = CliRunner().invoke(app, ["fit", *files, "--out", str(tmp_path / "tab"), "--bootstrap", "50"])
    assert r.exit_code == 0, r.output
    assert any((tmp_path / "tab").glob("*.csv"))
