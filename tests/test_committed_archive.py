"""The committed archives: indexed, readable, and `hopper fit` on them prints the numbers
docs/reproduction.md publishes (tests/test_claims.py recomputes every claim)."""

import json
from pathlib import Path

import pytest
from typer.testing import CliRunner

from hopper.archive import open_archive
from hopper.cli.app import app

REPO = Path(__file__).resolve().parent.parent
ARCHIVE = REPO / "archive"


def test_every_committed_archive_is_indexed_and_opens():
    index = json.loads((ARCHIVE / "index.json").read_text())
    files = sorted(p.name for p in ARCHIVE.glob("*.h5"))
    assert files and sorted(index) == files
    for name, entry in index.items():
        campaign = open_archive(ARCHIVE / name)
        assert campaign.n_trials == entry["trials"]


def test_hopper_fit_on_the_committed_archives_prints_the_published_claims():
    """The CLI's path (archives -> `hopper fit --json`) gives the page's centre at
    g = 1e-2 and its Gompertz fit at w/d = 1.6, from the archives the page names."""
    claims = {c["id"]: c for c in json.loads((REPO / "docs" / "claims.json").read_text())["claims"]}
    centre, gompertz = claims["centre_g1e-2"], claims["gompertz_w1.6"]
    files = [str(ARCHIVE / a) for a in sorted(set(centre["archives"]) | set(gompertz["archives"]))]
    r = CliRunner().invoke(app, ["fit", *files, "--json", "--bootstrap", "0", "--across-numerics"])
    assert r.exit_code == 0, r.output
    out = json.loads(r.output)
    (sig,) = [s for s in out["sigmoid"] if s["variable"] == "w_over_d" and s["fixed"] == 1e-2]
    assert sig["centre"] == pytest.approx(centre["hopper"]["centre"], rel=1e-9)
    assert sig["centre_se"] == pytest.approx(centre["hopper"]["se"], rel=1e-9)
    (gom,) = [row for row in out["gompertz"] if row["w_over_d"] == 1.6 and row["g"] == 1e-2]
    for key in ("h0", "h0_low", "h0_high", "b", "b_low", "b_high"):
        assert gom[key] == pytest.approx(gompertz["hopper"][key], rel=1e-9), key
