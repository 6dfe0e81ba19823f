"""`hopper fit FILE...`: clogging statistics of one campaign (several archives may make one).

The work is done by :func:`hopper.api.fit` (the Python API's `hopper.fit`, over
:func:`hopper.analysis.tables.analyse`) per configuration; this module groups
the archives, prints the tables and writes the files.  docs/analysis.md
describes every quantity.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Optional

from typing import TYPE_CHECKING

import typer

from hopper.cli.common import (
    across_numerics_option,
    console,
    fail,
    leading_seeds_option,
    level_option,
    print_table,
    warn_seed_holes,
)

if TYPE_CHECKING:
    from rich.table import Table

    from hopper.analysis.tables import Analysis


def _f(v: float, digits: int = 3) -> str:
    """A number for a table cell: '-' when not available, '∞' when unbounded."""
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "-"
    if math.isinf(v):
        return "∞" if v > 0 else "-∞"
    return f"{v:.{digits}g}"


def _pm(v: float, e: float) -> str:
    return "-" if math.isnan(v) else f"{_f(v)} ± {_f(e, 2)}"


def _ci(lo: float, hi: float) -> str:
    return "-" if math.isnan(lo) else f"[{_f(lo)}, {_f(hi)}]"


def _deviance(f) -> str:
    return f"{_f(f.deviance)}/{f.dof}" if f else "-"


def _fit_note(r) -> str:
    """Why there is no fit, or that the sigmoid misfits its points (overdispersed)."""
    f = r.fit
    if f is not None and f.poor:
        return f"poor fit: dispersion {f.dispersion:.2g}, centre error ×{math.sqrt(max(f.dispersion, 1.0)):.2g}"
    return r.reason


def _table(title: str, headers: list[str]) -> Table:
    from rich.table import Table

    t = Table(title=title, title_justify="left")
    for h in headers:
        t.add_column(h, justify="right")
    return t


def render(a: Analysis, show_hazard: bool, show_experiments: bool) -> None:
    """Print the analysis as rich tables."""
    from hopper.analysis.softness import simulation_delta_over_d, wall_delta_over_d
    from hopper.analysis.tables import HAZARD_WIDTH

    t = _table(
        "conditions (P_clog: Wilson 95% interval; timeouts are not decided)",
        ["w/d", "g/F0", "N0", "δ/d", "trials", "clogged", "drained", "timeout", "P_clog", "95% CI", "arch size", "arches"],
    )
    for c in a.conditions:
        t.add_row(
            f"{c.w_over_d:g}",
            f"{c.g:g}",
            str(c.n_particles),
            _f(float(simulation_delta_over_d(c.g))),
            str(c.trials),
            str(c.clogged),
            str(c.drained),
            str(c.timeout),
            _f(c.p_clog),
            _ci(c.p_low, c.p_high),
            _pm(c.arch_mean, c.arch_se),
            str(c.arch_n),
        )
    print_table(t, keep=3)

    t = _table("softness δ/d per g (paper's convention 2g/F0; literal wall balance g/(2F0))", ["g/F0", "δ/d = 2g/F0", "δ_wall/d"])
    for g in sorted({c.g for c in a.conditions}):
        t.add_row(f"{g:g}", _f(float(simulation_delta_over_d(g))), _f(float(wall_delta_over_d(g))))
    print_table(t, keep=1)

    if a.sigmoid_w:
        t = _table("sigmoid P = 1/(1+exp((w/d - a)/s)) at fixed g (binomial MLE, ± standard error; "
                   "deviance on dof, its χ² p; a poor fit's centre error scaled by √(X²/dof))",
                   ["g/F0", "N0", "δ/d", "conditions", "centre a (w/d)", "width s (w/d)", "deviance/dof", "p",
                    "note"])  # fmt: skip
        for r in a.sigmoid_w:
            f = r.fit
            t.add_row(f"{r.fixed:g}", str(r.n_particles), _f(float(simulation_delta_over_d(r.fixed))),
                      str(r.n_conditions), _pm(f.a, f.a_se_quasi) if f else "-", _pm(f.s, f.s_se) if f else "-",
                      _deviance(f), _f(f.deviance_p) if f else "-", _fit_note(r))  # fmt: skip
        print_table(t, keep=2)
    if a.sigmoid_g:
        t = _table("sigmoid P = 1/(1+exp((ln g - ln g_c)/s)) at fixed w/d (binomial MLE, ± standard error; "
                   "deviance on dof, its χ² p; a poor fit's centre error scaled by √(X²/dof))",
                   ["w/d", "N0", "conditions", "centre g_c", "δ/d at g_c", "width s (ln g)", "deviance/dof", "p",
                    "note"])  # fmt: skip
        for r in a.sigmoid_g:
            f = r.fit
            t.add_row(f"{r.fixed:g}", str(r.n_particles), str(r.n_conditions), _pm(r.centre, r.centre_se_quasi),
                      _f(float(simulation_delta_over_d(r.centre))), _pm(f.s, f.s_se) if f else "-",
                      _deviance(f), _f(f.deviance_p) if f else "-", _fit_note(r))  # fmt: skip
        print_table(t, keep=2)

    fits = [r.fit for r in a.gompertz if r.fit is not None]
    level = f"{round(100 * fits[0].level)}%" if fits else ""
    t = _table(
        f"Gompertz fits of n = N0 - N (censored MLE, {level} profile-likelihood intervals; KS p-value by parametric bootstrap)",
        [
            "w/d",
            "g/F0",
            "N0",
            "clogs",
            "b",
            f"b {level}",
            "h0",
            f"h0 {level}",
            "η",
            f"η {level}",
            "P_clog model",
            "KS D",
            "KS p",
            "note",
        ],
    )
    for r in a.gompertz:
        f = r.fit
        clogs = next(c.clogged for c in a.conditions if c.key == (r.w_over_d, r.g, r.n_particles))
        if f is None:
            t.add_row(f"{r.w_over_d:g}", f"{r.g:g}", str(r.n_particles), str(clogs), *["-"] * 9, r.reason)
            continue
        t.add_row(
            f"{r.w_over_d:g}",
            f"{r.g:g}",
            str(r.n_particles),
            str(clogs),
            _f(f.b),
            _ci(*f.b_ci),
            _f(f.h0),
            _ci(*f.h0_ci),
            _f(f.eta),
            _ci(*f.eta_ci),
            _f(f.p_clog),
            _f(f.ks_d),
            _f(f.ks_p, 2),
            "b at search bound" if f.b_at_bound else "",
        )
    print_table(t, keep=3)

    if show_hazard:
        for key, bins in a.hazard.items():
            fit = a.gompertz_of(key)
            t = _table(
                f"hazard: P(clog in the next {HAZARD_WIDTH} out | none so far), w/d = {key[0]:g}, g = {key[1]:g}, N0 = {key[2]}",
                ["N", "at risk", "clogs", "P", "95% CI", "Gompertz"],
            )
            for b in bins:
                pred = float(fit.clog_probability_next(b.n_left_start, HAZARD_WIDTH)) if fit else math.nan
                t.add_row(str(b.n_left_start), _f(b.at_risk), str(b.clogs), _f(b.probability), _ci(b.low, b.high), _f(pred))
            print_table(t, keep=1)
    if show_experiments:
        t = _table(
            "experimental softness: Hertz δ/d under the weight m g sin θ (Table I; densities assumed)",
            ["particle", "θ (°)", "d (mm)", "E* (kPa)", "ρ (kg/m³)", "δ/d"],
        )
        for e in a.experiments:
            t.add_row(
                e.particle, f"{e.theta_deg:g}", f"{e.d_mm:g}", f"{e.E_star_kPa:g}", f"{e.density_kg_m3:g}", _f(e.delta_over_d)
            )
        print_table(t, keep=1)
    for note in a.notes:
        console.print(f"[yellow]note:[/] {note}", highlight=False)


def fit(
    files: list[Path] = typer.Argument(..., help="Campaign archives (.h5); those of one base configuration make one campaign."),
    out: Optional[Path] = typer.Option(None, "--out", "-o", help="Folder for CSV and LaTeX tables and analysis.json."),
    as_json: bool = typer.Option(False, "--json", help="Print the results as JSON on stdout instead of tables."),
    bootstrap: int = typer.Option(500, "--bootstrap", min=0, help="Bootstrap replicates for the KS p-value (0: skip)."),
    seed: int = typer.Option(0, "--seed", help="Seed of the bootstrap."),
    level: float = level_option(),
    leading_seeds: bool = leading_seeds_option(),
    across_numerics: bool = across_numerics_option(),
    particles: Optional[int] = typer.Option(None, "--particles", help="Analyse only trials with this N0."),
    hazard: bool = typer.Option(False, "--hazard", help="Also print the hazard tables."),
    experiments: bool = typer.Option(False, "--experiments", help="Also print the experimental softness table."),
) -> None:
    """Fit the clogging statistics: P_clog, sigmoids, δ/d, Gompertz, hazard, arch size.

    Archives of different base configurations are analysed apart: one set of
    tables per configuration (files in OUT/<label>/; --json: an object keyed by label)."""
    from hopper.analysis.tables import AnalysisError, to_json, write_outputs
    from hopper.api import fit as fit_campaign
    from hopper.archive import ArchiveError, group_by_configuration

    try:
        groups = group_by_configuration(files, across_numerics)
        warn_seed_holes(files, leading_seeds)
        analyses = [
            (
                label,
                fit_campaign(
                    members,
                    bootstrap=bootstrap,
                    seed=seed,
                    level=level,
                    leading_seeds=leading_seeds,
                    across_numerics=across_numerics,
                    particles=particles,
                ),
            )
            for label, members in groups
        ]
    except (ArchiveError, AnalysisError) as exc:
        raise fail(str(exc)) from None
    if as_json:
        if len(analyses) == 1:
            typer.echo(to_json(analyses[0][1]))
        else:
            typer.echo("{" + ", ".join(f"{json.dumps(label)}: {to_json(a)}" for label, a in analyses) + "}")
    for (label, analysis), (_, members) in zip(analyses, groups):
        if not as_json:
            if label:
                console.rule(f"{label}: {', '.join(Path(m).name for m in members)}")
            render(analysis, hazard, experiments)
        if out is not None:
            folder = out / label if label else out
            try:
                written = write_outputs(analysis, folder)
            except OSError as exc:
                raise fail(f"cannot write to {folder}: {exc.strerror or exc}") from None
            if not as_json:
                console.print(f"wrote {len(written)} files to {folder}", highlight=False)


def register(app: typer.Typer) -> None:
    app.command("fit")(fit)
