"""`hopper fit` and `hopper figures` on small synthetic campaigns written with append_trials;
the trial-table analysis, its writers and the figures' readability."""

from __future__ import annotations

import csv
import json
import math

import numpy as np
import pytest
import typer
from matplotlib import pyplot as plt
from typer.testing import CliRunner

from hopper.analysis import figures as figs
from hopper.analysis.gompertz import sample_counts
from hopper.analysis.stats import sigmoid
from hopper.analysis.tables import AnalysisError, analyse, records, to_json, write_outputs
from hopper.archive import append_trials, load_trials, open_archive
from hopper.cli import figures as figures_cli
from hopper.cli import fit as fit_cli
from hopper.config import Scene, SimConfig
from hopper.outcomes import TrialResult
from hopper.seeds import SEED_DERIVATION, trial_seed

N0 = 100
W = (1.4, 1.7, 2.0, 2.3, 2.6)
G = (1e-3, 3e-3, 1e-2)


def centre(g: float) -> float:
    """A w/d(P = 1/2) falling with g, like the paper's Fig. 4a."""
    return 2.0 - 0.4 * math.log10(g / 3e-3)


def campaign(rng, trials=30, ws=W, gs=G, n0=N0, timeouts=0):
    """Column dict of a synthetic campaign: P_clog a sigmoid in w/d, N at the
    clog Gompertz with b = 0.7 g * 800/N0 and C(N0) = P_clog."""
    rows = []
    for g in gs:
        for w in ws:
            p = min(sigmoid(w, centre(g), 0.15), 0.995)
            b = 0.7 * g * 800 / n0
            lam0 = -math.log1p(-p) * b / math.expm1(b * n0)
            n, clogged = sample_counts(lam0, b, np.full(trials, float(n0)), rng)
            for k in range(trials):
                outcome = "clogged" if clogged[k] else "drained"
                n_out = int(n[k]) if clogged[k] else n0
                if k < timeouts:
                    outcome, n_out = "timeout", n0 // 2
                arch = int(np.clip(round(1 + 2 * (w - 0.9) / 0.6 + rng.normal(0, 0.5)), 1, 5)) if outcome == "clogged" else 0
                rows.append((len(rows), w, g, n0, outcome, n0 - n_out, n_out, arch))
    names = ("seed", "w_over_d", "g", "n_particles", "outcome", "n_remaining", "n_out", "arch_size")
    return {name: np.array([r[i] for r in rows]) for i, name in enumerate(names)}


def results_of(table) -> list[TrialResult]:
    out = []
    for i in range(len(table["seed"])):
        n0, left, arch = int(table["n_particles"][i]), int(table["n_remaining"][i]), int(table["arch_size"][i])
        exit_times = np.full(n0, np.nan)
        exit_times[: n0 - left] = np.arange(n0 - left, dtype=float)
        out.append(
            TrialResult(
                seed=int(table["seed"][i]),
                w_over_d=float(table["w_over_d"][i]),
                g=float(table["g"][i]),
                n_particles=n0,
                outcome=str(table["outcome"][i]),
                n_remaining=left,
                n_exited=n0 - left,
                t_end=1.0,
                t_settle=1.0,
                steps=1,
                force_evals=4,
                cg_iters=0,
                wall_time=0.0,
                exit_times=exit_times,
                final_ids=np.arange(n0 - left, n0, dtype=np.int32),
                final_positions=np.zeros((left, 2)),
                final_radii=np.ones(left),
                arch_ids=np.arange(arch, dtype=np.int32),
            )
        )
    return out


def write_archive(path, table, n0=N0):
    append_trials(path, SimConfig(scene=Scene(n_particles=n0)), results_of(table), {"command_line": "test"})
    return str(path)


@pytest.fixture(scope="module")
def archive_path(tmp_path_factory):
    return write_archive(tmp_path_factory.mktemp("camp") / "campaign.h5", campaign(np.random.default_rng(1)))


def _app() -> typer.Typer:
    app = typer.Typer()
    fit_cli.register(app)
    figures_cli.register(app)
    return app


def invoke(*args):
    return CliRunner().invoke(_app(), [str(a) for a in args], env={"COLUMNS": "200"})


def one_line_error(result, text):
    assert result.exit_code != 0
    assert result.exception is None or isinstance(result.exception, SystemExit), result.exception
    lines = [line for line in result.output.splitlines() if line.strip()]
    assert len(lines) == 1 and text in lines[0], result.output


# -- hopper fit ------------------------------------------------------------------------------


def test_fit_prints_tables_and_writes_files(archive_path, tmp_path):
    out = tmp_path / "fit"
    result = invoke("fit", archive_path, "--bootstrap", 19, "--out", out, "--hazard", "--experiments")
    assert result.exit_code == 0, result.output
    for title in (
        "conditions",
        "softness δ/d per g",
        "at fixed g",
        "at fixed w/d",
        "Gompertz fits",
        "hazard:",
        "experimental softness",
    ):
        assert title in result.output
    names = {p.name for p in out.iterdir()}
    for table in ("conditions", "sigmoid", "gompertz", "softness", "hazard", "softness_experiments"):
        assert {f"{table}.csv", f"{table}.tex"} <= names
    with open(out / "gompertz.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == len(W) * len(G) and {"b", "b_low", "h0_high", "eta", "ks_p"} <= set(rows[0])
    tex = (out / "sigmoid.tex").read_text()
    assert tex.startswith(r"\begin{tabular}") and r"\toprule" in tex and r"\bottomrule" in tex
    data = json.loads((out / "analysis.json").read_text())
    assert data["reference"]["arxiv"] == "2104.01698"


def test_fit_json_is_parseable_and_recovers_the_sigmoid(archive_path):
    result = invoke("fit", archive_path, "--json", "--bootstrap", 0)
    assert result.exit_code == 0, result.output
    data = json.loads(result.stdout)
    by_g = {r["fixed"]: r for r in data["sigmoid"] if r["variable"] == "w_over_d"}
    for g in G:
        r = by_g[g]
        assert r["delta_over_d"] == pytest.approx(2 * g)
        if r["a"] is not None:
            assert abs(r["a"] - centre(g)) < 4 * r["a_se"]
    assert all(r["ks_p"] is None for r in data["gompertz"])  # bootstrap skipped
    assert {c["p_clog"] for c in data["conditions"]} <= {None} | {i / 30 for i in range(31)}


def test_fit_of_bad_archives_gives_one_line_errors(tmp_path):
    empty = tmp_path / "empty.h5"
    append_trials(empty, SimConfig(scene=Scene(n_particles=N0)), [], {})
    one_line_error(invoke("fit", empty), "no trials")
    foreign = tmp_path / "foreign.h5"
    foreign.write_bytes(b"not hdf5")
    one_line_error(invoke("fit", foreign), "not an HDF5 file")
    one_line_error(invoke("fit", tmp_path / "missing.h5"), "no such archive")
    a = write_archive(tmp_path / "a.h5", campaign(np.random.default_rng(2), trials=3, ws=(1.5,), gs=(1e-2,)))
    one_line_error(invoke("fit", a, "--particles", 7), "no trials with N0 = 7")


def test_archives_of_different_configurations_are_analysed_apart(tmp_path):
    """Two archives with different N0 form no one campaign: one analysis each,
    labelled by what differs, in its own folder."""
    a = write_archive(tmp_path / "a.h5", campaign(np.random.default_rng(2), trials=3, ws=(1.5,), gs=(1e-2,)))
    b = write_archive(tmp_path / "b.h5", campaign(np.random.default_rng(3), trials=3, ws=(1.5,), gs=(1e-2,), n0=60), 60)
    result = invoke("fit", a, b, "--bootstrap", 0, "--out", tmp_path / "tab")
    assert result.exit_code == 0, result.output
    labels = sorted(p.name for p in (tmp_path / "tab").iterdir())
    assert labels == [f"n_particles-{N0}", "n_particles-60"], labels
    for label in labels:
        conditions = (tmp_path / "tab" / label / "conditions.csv").read_text().splitlines()
        assert len(conditions) == 2 and conditions[1].split(",")[2] == label.split("-")[1]
        assert label in result.output


def test_fit_without_clogs_and_with_one_condition_explains(tmp_path):
    table = campaign(np.random.default_rng(4), trials=5, ws=(5.0, 6.0), gs=(1e-2,))
    table["outcome"][:] = "drained"
    table["n_out"][:] = N0
    table["n_remaining"][:] = 0
    table["arch_size"][:] = 0
    result = invoke("fit", write_archive(tmp_path / "flow.h5", table))
    assert result.exit_code == 0, result.output
    assert "no trial clogged" in result.output and "no clogs" in result.output
    one = write_archive(tmp_path / "one.h5", campaign(np.random.default_rng(5), trials=20, ws=(1.7,), gs=(3e-3,)))
    result = invoke("fit", one, "--bootstrap", 9)
    assert result.exit_code == 0, result.output
    assert "only one condition" in result.output


# -- holes in a sweep's seeds ------------------------------------------------------------------


def stopped_launch(rng, w=1.7, g=3e-3, campaign_seed=7, planned=60, complete=20):
    """A sweep condition (P_clog = 1/2, seeds trial_seed(campaign_seed, w, g, k)) whose launch
    stopped early: k < complete all ended; above, every clog but only a third of the drains
    (a drain runs longest) had ended.  Returns the table of the held trials."""
    clogged = rng.random(planned) < 0.5
    held = np.array([k < complete or c or rng.random() < 1 / 3 for k, c in enumerate(clogged)])
    ks = np.flatnonzero(held)
    n_out = np.where(clogged[ks], 30, N0)
    return {
        "seed": np.array([trial_seed(campaign_seed, w, g, int(k)) for k in ks]),
        "w_over_d": np.full(len(ks), w),
        "g": np.full(len(ks), g),
        "n_particles": np.full(len(ks), N0),
        "outcome": np.where(clogged[ks], "clogged", "drained"),
        "n_remaining": N0 - n_out,
        "n_out": n_out,
        "arch_size": np.where(clogged[ks], 3, 0),
        "k": ks,
        "clogged_all": clogged,
    }


def sweep_provenance(campaign_seed=7):
    return {"command_line": "test", "seed_derivation": SEED_DERIVATION, "sweep_campaign_seed": campaign_seed}


def test_seed_coverage_finds_the_holes_of_a_stopped_launch(tmp_path):
    table = stopped_launch(np.random.default_rng(3))
    path = tmp_path / "stopped.h5"
    append_trials(path, SimConfig(scene=Scene(n_particles=N0)), results_of(table), sweep_provenance())
    # a trial appended by hopper sim (its seed is not in the sweep's sequence)
    append_trials(
        path,
        SimConfig(scene=Scene(n_particles=N0)),
        results_of({**table, "seed": table["seed"][:1] + 10**9}),
        {"command_line": "hopper sim"},
    )
    (c,) = open_archive(path).seed_coverage()
    ks = table["k"]
    first_hole = next(j for j in range(len(ks) + 1) if j == len(ks) or ks[j] != j)
    assert (c.w_over_d, c.g, c.held, c.outside) == (1.7, 3e-3, len(ks), 1)
    assert c.leading == first_hole >= 20 and c.missing == ks[-1] + 1 - len(ks) > 0 and c.has_holes
    # hopper info shows the coverage beside the outcomes
    from hopper.cli.app import app

    shown = CliRunner().invoke(app, ["info", str(path)], env={"COLUMNS": "200"})
    assert shown.exit_code == 0 and "holes" in shown.stdout and f"k < {c.leading}" in shown.stdout, shown.output
    # the leading trials are what --leading-seeds keeps, plus the one from hopper sim
    loaded = load_trials([path], leading_seeds=True)
    assert len(loaded["seed"]) == c.leading + 1
    assert sorted(loaded["seed"].tolist())[: c.leading] == [trial_seed(7, 1.7, 3e-3, k) for k in range(c.leading)]
    # an archive made by hopper sim alone has no sweep sequence to cover
    plain = write_archive(tmp_path / "sim.h5", campaign(np.random.default_rng(4), trials=3))
    assert open_archive(plain).seed_coverage() == []


def test_fit_warns_of_a_biased_subset_and_leading_seeds_removes_the_bias(tmp_path):
    table = stopped_launch(np.random.default_rng(5), planned=200, complete=60)
    path = tmp_path / "stopped.h5"
    append_trials(path, SimConfig(scene=Scene(n_particles=N0)), results_of(table), sweep_provenance())
    held = invoke("fit", path, "--json", "--bootstrap", 0)
    assert held.exit_code == 0, held.output
    assert "holes in the seed sequence at w/d 1.7 g 0.003" in held.stderr and "--leading-seeds" in held.stderr
    (biased,) = json.loads(held.stdout)["conditions"]
    # all clogs kept, two thirds of the late drains lost: P_clog well above the true 1/2
    assert biased["trials"] == len(table["k"]) and biased["p_clog"] > 0.6
    leading = invoke("fit", path, "--json", "--bootstrap", 0, "--leading-seeds")
    assert leading.exit_code == 0, leading.output
    assert "--leading-seeds keeps" in leading.stderr
    (fair,) = json.loads(leading.stdout)["conditions"]
    (c,) = open_archive(path).seed_coverage()
    assert fair["trials"] == c.leading >= 60
    assert fair["p_clog"] == pytest.approx(table["clogged_all"][: c.leading].mean())
    assert abs(fair["p_clog"] - 0.5) < 3 * math.sqrt(0.25 / c.leading)


# -- hopper figures ----------------------------------------------------------------------------


def test_figures_writes_png_and_pdf(archive_path, tmp_path):
    out = tmp_path / "figs"
    result = invoke("figures", archive_path, "--out", out, "--paper")
    assert result.exit_code == 0, result.output
    expected = {"fig3a", "fig3b", "fig4a", "fig4b", "fig6a", "fig6b", "fig7a", "fig7b", "fig9a"}
    expected |= {f"fig5{p}_g{g:.0e}" for p in "ab" for g in G}
    for name in expected:
        png, pdf = out / f"{name}.png", out / f"{name}.pdf"
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 10_000, name
        assert pdf.read_bytes()[:5] == b"%PDF-", name
    # 6.4 x 4 inches at 150 dpi, widened by the legend outside the axes
    height, width = plt.imread(out / "fig3a.png").shape[:2]
    assert height == 600 and width > 960


def test_figures_of_bad_input_explain(tmp_path):
    one_line_error(invoke("figures", tmp_path / "missing.h5", "--out", tmp_path), "no such archive")
    one_line_error(invoke("figures", tmp_path / "missing.h5", "--out", tmp_path, "--formats", "gif"), "unknown format")
    table = campaign(np.random.default_rng(4), trials=4, ws=(6.0,), gs=(1e-2,))
    table["outcome"][:] = "drained"
    table["n_out"][:] = N0
    table["n_remaining"][:] = 0
    table["arch_size"][:] = 0
    result = invoke("figures", write_archive(tmp_path / "flow.h5", table), "--out", tmp_path / "f")
    assert result.exit_code != 0 and "support none of the figures" in result.output
    assert "skipped fig3a: needs at least two w/d at one g" in result.output


# -- the analysis behind them --------------------------------------------------------------------


@pytest.fixture(scope="module")
def analysis():
    return analyse(campaign(np.random.default_rng(6), trials=40, timeouts=2), n_boot=0)


def test_timeouts_are_undecided_but_censored(analysis):
    c = analysis.conditions[0]
    assert c.timeout == 2 and c.clogged + c.drained == 38
    assert c.p_clog == c.clogged / 38
    fit = analysis.gompertz_of(c.key)
    assert fit.n_censored == c.drained + c.timeout
    assert any("timed out" in note for note in analysis.notes)


def test_table_checks_and_notes():
    rng = np.random.default_rng(7)
    table = campaign(rng, trials=4, ws=(1.5,), gs=(1e-2,))
    with pytest.raises(AnalysisError, match="no trials"):
        analyse({k: v[:0] for k, v in table.items()})
    with pytest.raises(AnalysisError, match="lacks column"):
        analyse({k: v for k, v in table.items() if k != "n_out"})
    bad = dict(table, outcome=np.array(["clogged", "unstable", "drained", "drained"]))
    with pytest.raises(AnalysisError, match="unknown outcome"):
        analyse(bad)
    bad = dict(table, n_out=np.full(4, N0 + 1))
    with pytest.raises(AnalysisError, match=r"outside \[0, N0\]"):
        analyse(bad)
    with pytest.raises(AnalysisError, match="differ in length"):
        analyse(dict(table, g=table["g"][:2]))
    with pytest.raises(AnalysisError, match="positive"):
        analyse(dict(table, g=-table["g"]))
    as_bytes = dict(table, outcome=np.array([o.encode() for o in table["outcome"]], dtype="S8"))
    assert analyse(as_bytes, n_boot=0).conditions == analyse(table, n_boot=0).conditions
    mixed = {k: np.concatenate([v, campaign(rng, trials=4, ws=(1.5,), gs=(1e-2,), n0=60)[k]]) for k, v in table.items()}
    a = analyse(mixed, n_boot=0)
    assert [c.n_particles for c in a.conditions] == [60, 100]
    assert any("mix N0 = 60, 100" in note for note in a.notes)
    with pytest.raises(AnalysisError, match="mix N0"):
        figs.make_figures(a, "/nonexistent")
    assert len(analyse(mixed, n_boot=0, n_particles=60).conditions) == 1


def test_writers_agree(analysis, tmp_path):
    paths = write_outputs(analysis, tmp_path)
    assert len(paths) == 2 * 6 + 1
    data = json.loads(to_json(analysis))
    recs = records(analysis)
    assert len(data["hazard"]) == len(recs["hazard"]) == sum(len(v) for v in analysis.hazard.values())
    for row, rec in zip(data["gompertz"], recs["gompertz"]):
        for key, value in row.items():
            v = rec[key]
            if isinstance(v, float) and not math.isfinite(v):
                assert value is None
            else:
                assert value == v


def _axes(fig):
    return fig.axes[0]


@pytest.mark.parametrize(
    "name,xscale,yscale",
    [
        ("fig3a", "linear", "linear"),
        ("fig3b", "log", "linear"),
        ("fig4a", "log", "linear"),
        ("fig4b", "log", "linear"),
        ("fig6a", "linear", "linear"),
        ("fig6b", "linear", "log"),
        ("fig7a", "log", "log"),
        ("fig7b", "log", "log"),
        ("fig9a", "linear", "linear"),
    ],
)
def test_figures_are_readable(analysis, name, xscale, yscale):
    fig = figs.FIGURES[name](analysis, figs._Styles(analysis), True)
    ax = _axes(fig)
    assert ax.get_xscale() == xscale and ax.get_yscale() == yscale
    assert ax.get_xlabel() and ax.get_ylabel() and ax.get_title()
    assert "(" in ax.get_xlabel() or name in ("fig6a", "fig6b", "fig9a", "fig3a")  # units stated
    assert ax.get_legend() is not None and ax.get_legend().get_texts()
    plt.close(fig)


@pytest.mark.parametrize("name,yscale", [("fig5a", "log"), ("fig5b", "linear")])
def test_per_g_figures_are_readable(analysis, name, yscale):
    fig = figs.PER_G_FIGURES[name](analysis, figs._Styles(analysis), True, 1e-2)
    ax = _axes(fig)
    assert ax.get_yscale() == yscale and ax.get_xlabel().startswith("particles left")
    assert ax.get_legend() is not None and len(ax.get_legend().get_texts()) >= 2
    plt.close(fig)
    assert isinstance(figs.PER_G_FIGURES[name](analysis, figs._Styles(analysis), False, 0.5), str)


def test_paper_overlays_where_the_condition_matches():
    """At the paper's N0 = 800 and g = 1e-2, Figs. 5 and 6 draw the paper's Fig. 5 fits."""
    a = analyse(campaign(np.random.default_rng(8), trials=30, ws=(1.6, 1.8), gs=(1e-2,), n0=800), n_boot=0)
    st = figs._Styles(a)
    for make in (lambda p: figs.fig5a(a, st, p, 1e-2), lambda p: figs.fig5b(a, st, p, 1e-2)):
        dashed = [ln for ln in make(True).axes[0].get_lines() if ln.get_linestyle() == "--"]
        assert len(dashed) == 2
        assert not [ln for ln in make(False).axes[0].get_lines() if ln.get_linestyle() == "--"]
    labels = [t.get_text() for t in figs.fig6b(a, st, True).axes[0].get_legend().get_texts()]
    assert any("paper Fig. 5" in t for t in labels)
    plt.close("all")
