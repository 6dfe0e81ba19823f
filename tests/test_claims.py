"""The claims of docs/reproduction.md are regression tests: every claim is recomputed from
the committed archives (archive/claims.toml) and must match the page, docs/claims.json and
the figures; plus the statistics the claims add, and `hopper claims` on a small spec."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from hopper.analysis import claims as C
from hopper.analysis import reference
from hopper.analysis.gompertz import sample_counts
from hopper.cli.app import app

REPO = Path(__file__).resolve().parent.parent
SPEC = REPO / "archive" / "claims.toml"
DOCS = REPO / "docs"
REGENERATE = "hopper claims archive/claims.toml --out docs/"


@pytest.fixture(scope="module")
def computed():
    spec = C.load_spec(SPEC)
    results, _ = C.compute_claims(spec)
    return spec, results


def test_the_page_is_what_the_archives_give(computed):
    spec, results = computed
    have = (DOCS / "reproduction.md").read_text(encoding="utf-8").splitlines()
    want = C.render_markdown(results, spec).splitlines()
    for k, (a, b) in enumerate(zip(have, want)):
        assert a == b, (
            f"docs/reproduction.md line {k + 1} disagrees with the archives ({REGENERATE}):\n  page:       {a}\n  recomputed: {b}"
        )
    assert len(have) == len(want), f"docs/reproduction.md has {len(have)} lines, the archives give {len(want)} ({REGENERATE})"


def test_claims_json_holds_the_recomputed_numbers(computed):
    spec, results = computed
    have = {c["id"]: c for c in json.loads((DOCS / "claims.json").read_text(encoding="utf-8"))["claims"]}
    want = C.to_records(results, spec)["claims"]
    assert sorted(have) == sorted(c["id"] for c in want)
    for c in want:
        for key in ("paper", "hopper", "comparison", "compared", "archives", "digest"):
            assert C._close(have[c["id"]][key], c[key]), (
                f"docs/claims.json: claim {c['id']}'s {key} disagrees with the archives ({REGENERATE})"
            )


def test_the_page_table_is_rendered_from_claims_json(computed):
    """Each table row of the page is what claims.json's numbers render to: the page
    and the machine-readable file say the same."""
    spec, _ = computed
    records = json.loads((DOCS / "claims.json").read_text(encoding="utf-8"))["claims"]
    rows = [line for line in (DOCS / "reproduction.md").read_text(encoding="utf-8").splitlines() if line.startswith("| [")]
    assert len(rows) == len(records) == len(spec.claims)
    for row, rec, claim in zip(rows, records, spec.claims):
        cells = [c.strip() for c in row.strip("|").split(" | ")]
        assert cells[1] == rec["paper"]["text"], claim.id
        assert cells[2] == C.STATISTICS[claim.statistic].cell(rec["hopper"]), claim.id
        assert cells[4] == f"[{claim.id}.png]({rec['figure']})"


def test_every_figure_was_drawn_from_the_pages_numbers(computed):
    spec, results = computed
    records = C.to_records(results, spec)["claims"]
    for rec in records:
        path = DOCS / rec["figure"]
        assert path.is_file(), f"{path} is missing ({REGENERATE})"
        assert C.figure_digest(path) == f"hopper claim {rec['id']} {rec['digest']}", f"{path} is stale ({REGENERATE})"
    drawn = {p.name for p in (DOCS / C.FIGURE_DIR).glob("*.png")}
    assert drawn == {f"{rec['id']}.png" for rec in records}


def test_the_headline_claims_hold(computed):
    """Numbers a reader of the README relies on; they move only with the archives."""
    _, results = computed
    by_id = {r.spec.id: r for r in results}
    centre = by_id["centre_g1e-2"].hopper
    assert abs(centre["centre"] - by_id["centre_g1e-2"].paper["value"]) < 0.1
    arch = by_id["arch_plateau_3"].hopper
    assert abs(arch["mean"] - 3) < 0.2


# -- the paper's values and the statistics the claims add ------------------------------


def test_fig3b_interpolation_and_bound_by_hand():
    # w/d between Fig. 3b's (1.75, g_c = 1.2e-2) and (2.0, 6.7e-3), linear in ln g
    p = C.paper_centre_in_w(1e-2, "interpolate")
    want = 1.75 + 0.25 * math.log(1e-2 / 1.2e-2) / math.log(6.7e-3 / 1.2e-2)
    assert p["kind"] == "interpolated" and p["value"] == pytest.approx(want, rel=1e-12)
    assert p["value"] == pytest.approx(1.828, abs=1e-3)
    assert C.paper_centre_in_w(1e-3, "interpolate")["kind"] == "extrapolated"
    # at w/d = 2.5 (g_c = 1.1e-3, s = 0.41): P(3e-4) = 1/(1 + exp(ln(3e-4/1.1e-3)/0.41)) > 1/2
    b = C.paper_centre_in_w(3e-4, "bound")
    assert b["kind"] == "lower bound" and b["value"] == 2.5
    assert f"{1 / (1 + math.exp(math.log(3e-4 / 1.1e-3) / 0.41)):.2f}" in b["text"]
    with pytest.raises(C.ClaimsError):
        C.paper_centre_in_w(0.1, "bound")  # every Fig. 3b row has P < 1/2 at g = 0.1


def test_mean_n_left_given_clog_matches_draws_from_the_model():
    fit = reference.fig5_gompertz_fit(1.6, 1e-2, 800)
    rng = np.random.default_rng(3)
    n, clogged = sample_counts(fit.lambda0, fit.b, np.full(40_000, 800.0), rng)
    left = 800 - n[clogged]
    se = left.std() / math.sqrt(left.size)
    assert abs(left.mean() - C.mean_n_left_given_clog(fit)) < 4 * se


def test_number_formatting():
    assert [C.num(v) for v in (0.04, 0.0055, 0.0003, 1.5e-6, -0.0036, 0.0101, 5.45e-23)] == [
        "0.040",
        "0.0055",
        "0.00030",
        "1.5e-6",
        "−0.0036",
        "0.010",
        "5.5e-23",
    ]
    assert [C.g_text(g) for g in (1e-2, 3e-3, 1e-4)] == ["1e-2", "3e-3", "1e-4"]
    assert [C.wd(w) for w in (2.0, 1.25, 3)] == ["2.0", "1.25", "3.0"]


# -- `hopper claims` -------------------------------------------------------------------

SMALL_SPEC = """
[document]
title = "Small"
intro = "Two claims on the 100-particle archive."

[campaigns.rk4]
label = "100 particles, RK4"
archives = ["{a}"]

[campaigns.implicit]
label = "100 particles, implicit dt = 1"
archives = ["{b}"]

[[claims]]
id = "centre"
claim = "the centre at g = 1e-2"
statistic = "sigmoid_centre_w"
campaign = "rk4"
compare = ["implicit"]
params = {{ g = 1e-2 }}
paper = {{ fig3b = "interpolate" }}

[[claims]]
id = "narrowest"
claim = "P_clog at the narrowest exit"
statistic = "p_clog"
campaign = "rk4"
params = {{ w_over_d = 1.25, g = 1e-2 }}
paper = {{ value = 1.0, text = "1" }}
"""


def _small_spec(tmp_path: Path) -> Path:
    spec = tmp_path / "claims.toml"
    spec.write_text(
        SMALL_SPEC.format(
            a=REPO / "archive" / "cpu_N100_X30_g1e-2.h5", b=REPO / "archive" / "crosscheck" / "cpu_N100_X30_g1e-2_implicit_dt1.h5"
        )
    )
    return spec


def test_claims_command_writes_then_check_catches_every_edit(tmp_path):
    spec, out = _small_spec(tmp_path), tmp_path / "docs"
    runner = CliRunner()
    r = runner.invoke(app, ["claims", str(spec), "--out", str(out)])
    assert r.exit_code == 0, r.output
    page = (out / "reproduction.md").read_text()
    assert "| [1. the centre at g = 1e-2](#centre) | ≈ 1.83" in page
    assert "The same with 100 particles, implicit dt = 1 (`implicit`): 1.70" in page  # the compared campaign
    assert C.figure_digest(out / "figures/claims/centre.png").startswith("hopper claim centre ")
    assert runner.invoke(app, ["claims", str(spec), "--out", str(out), "--check"]).exit_code == 0

    # a number changed on the page
    (out / "reproduction.md").write_text(page.replace("1.63 [", "1.64 [", 1))
    r = runner.invoke(app, ["claims", str(spec), "--out", str(out), "--check"])
    assert r.exit_code == 1 and "reproduction.md line" in r.output and "1.64 [" in r.output
    (out / "reproduction.md").write_text(page)
    # a number changed in claims.json, a figure drawn for other numbers, a figure no claim names
    records = json.loads((out / "claims.json").read_text())
    records["claims"][1]["hopper"]["clogged"] -= 1
    (out / "claims.json").write_text(json.dumps(records))
    (out / "figures/claims/old.png").write_bytes((out / "figures/claims/centre.png").read_bytes())
    (out / "figures/claims/centre.png").write_bytes((out / "figures/claims/narrowest.png").read_bytes())
    r = runner.invoke(app, ["claims", str(spec), "--out", str(out), "--check"])
    assert r.exit_code == 1 and "claim narrowest's hopper differs" in r.output
    assert "centre.png was drawn from other numbers" in r.output
    # writing again repairs both and removes the figure no claim names
    assert runner.invoke(app, ["claims", str(spec), "--out", str(out)]).exit_code == 0
    assert not (out / "figures/claims/old.png").exists()
    assert C.check_claims(spec, out) == []


@pytest.mark.parametrize(
    "edit, message",
    [
        (lambda s: s.replace('statistic = "p_clog"', 'statistic = "p_clogg"'), "unknown statistic 'p_clogg'"),
        (lambda s: s.replace("cpu_N100_X30_g1e-2.h5", "nowhere.h5"), "no such archive"),
        (lambda s: s.replace("w_over_d = 1.25, g = 1e-2", "g = 1e-2"), "missing w_over_d"),
        (lambda s: s.replace('campaign = "rk4"\ncompare', 'campaign = "rk5"\ncompare'), "no campaign 'rk5'"),
        (lambda s: s.replace("[[claims]]", "[[claims"), "not valid TOML"),
        (lambda s: s.replace("w_over_d = 1.25", "w_over_d = 1.3"), "no trials at w/d = 1.3"),
    ],
)
def test_a_bad_spec_is_one_line_and_writes_nothing(tmp_path, edit, message):
    spec = _small_spec(tmp_path)
    spec.write_text(edit(spec.read_text()))
    r = CliRunner().invoke(app, ["claims", str(spec), "--out", str(tmp_path / "docs")])
    assert r.exit_code == 2, r.output
    assert message in r.output and "Traceback" not in r.output
    assert len(r.output.strip().splitlines()) == 1
    assert not (tmp_path / "docs" / "reproduction.md").exists()
