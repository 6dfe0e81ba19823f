"""From a per-trial table to every fitted quantity, and the CSV/LaTeX/JSON writers.

The per-trial table is a dict of equal-length 1-D arrays (hopper.archive.load_trials):
``w_over_d`` (f8), ``g`` (f8), ``n_particles`` (i4, N0), ``outcome`` (str or
bytes: clogged / drained / timeout), ``n_out`` (i4, N0 - N at the end),
``arch_size`` (i4, 0: no arch); other columns are ignored.

A condition is one (w/d, g, N0).  Conventions (docs/analysis.md):

- P_clog = clogged / (clogged + drained); timeouts are undecided and left out
  of P_clog and of the sigmoid fits, but enter the Gompertz fit as censored at
  their n_out (they had not clogged by then).
- Drained trials are censored at n = N0 (even if a few particles stayed behind).
- Sigmoid fits use every condition at one g (in x = w/d) or at one w/d (in
  x = ln g), separately per N0.
"""

from __future__ import annotations

import csv
import json
import math
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from hopper.analysis import reference
from hopper.analysis.gompertz import GompertzFit, fit_gompertz, ks_bootstrap
from hopper.analysis.hazard import HazardBin, hazard_table
from hopper.analysis.softness import (
    ExperimentalSoftness,
    experimental_softness,
    simulation_delta_over_d,
    wall_delta_over_d,
)
from hopper.analysis.stats import FitError, SigmoidFit, fit_sigmoid, wilson_interval

REQUIRED_COLUMNS = ("w_over_d", "g", "n_particles", "outcome", "n_out", "arch_size")
KNOWN_OUTCOMES = ("clogged", "drained", "timeout")
HAZARD_WIDTH = 50
"""Particles per bin of the hazard table (paper Fig. 5a)."""


class AnalysisError(ValueError):
    """The trial table cannot be analysed (one-line message)."""


@dataclass(frozen=True)
class Condition:
    """Counts, P_clog and arch size of one condition (w/d, g, N0)."""

    w_over_d: float
    g: float
    n_particles: int
    trials: int
    clogged: int
    drained: int
    timeout: int
    p_clog: float
    """clogged / (clogged + drained); nan if none decided."""
    p_low: float
    p_high: float
    """Wilson 95% interval of p_clog."""
    arch_n: int
    """Clogs with an arch (arch_size > 0)."""
    arch_mean: float
    arch_se: float
    """Standard error of the mean arch size, std (ddof=1) / sqrt(arch_n); nan if arch_n < 2."""

    @property
    def key(self) -> tuple[float, float, int]:
        return (self.w_over_d, self.g, self.n_particles)


@dataclass(frozen=True)
class SigmoidRow:
    """One sigmoid fit: in x = w/d at fixed g, or in x = ln g at fixed w/d."""

    variable: str
    """'w_over_d' or 'ln_g'."""
    fixed: float
    """The g (for variable 'w_over_d') or the w/d (for 'ln_g') held fixed."""
    n_particles: int
    n_conditions: int
    fit: SigmoidFit | None
    reason: str = ""
    """Why there is no fit."""

    @property
    def centre(self) -> float:
        """P = 1/2: w/d for 'w_over_d', g = exp(a) for 'ln_g'."""
        if self.fit is None:
            return math.nan
        return self.fit.a if self.variable == "w_over_d" else math.exp(self.fit.a)

    @property
    def centre_se(self) -> float:
        """Standard error of `centre` (delta method: se(e^a) = e^a se(a))."""
        if self.fit is None:
            return math.nan
        return self.fit.a_se if self.variable == "w_over_d" else math.exp(self.fit.a) * self.fit.a_se

    @property
    def centre_se_quasi(self) -> float:
        """`centre_se` scaled for overdispersion where the deviance rejects the fit
        (SigmoidFit.a_se_quasi); `centre_se` otherwise."""
        if self.fit is None:
            return math.nan
        scale = self.fit.a_se_quasi / self.fit.a_se if self.fit.a_se > 0 else 1.0
        return self.centre_se * scale


@dataclass(frozen=True)
class GompertzRow:
    """Gompertz fit of one condition, or why there is none."""

    w_over_d: float
    g: float
    n_particles: int
    fit: GompertzFit | None
    reason: str = ""


@dataclass(frozen=True)
class Analysis:
    """Everything `hopper fit` reports."""

    conditions: list[Condition]
    sigmoid_w: list[SigmoidRow]
    """Fits in w/d at fixed (g, N0), sorted by g."""
    sigmoid_g: list[SigmoidRow]
    """Fits in ln g at fixed (w/d, N0), sorted by w/d."""
    gompertz: list[GompertzRow]
    hazard: dict[tuple[float, float, int], list[HazardBin]]
    """Per condition key (w/d, g, N0)."""
    n_left_at_clog: dict[tuple[float, float, int], np.ndarray]
    """Per condition key: (clogged,) int64, N = N0 - n_out of each clog."""
    experiments: list[ExperimentalSoftness]
    notes: list[str] = field(default_factory=list)
    """Plain-language remarks on what could not be fitted and why."""

    @property
    def n_particles_values(self) -> list[int]:
        return sorted({c.n_particles for c in self.conditions})

    def gompertz_of(self, key: tuple[float, float, int]) -> GompertzFit | None:
        for row in self.gompertz:
            if (row.w_over_d, row.g, row.n_particles) == key:
                return row.fit
        return None


def _round_key(x: float) -> float:
    """Condition values compared to 12 significant digits (w/d = 1.6 and 1.6000000000000001 are one)."""
    return float(f"{x:.12g}")


def normalise_table(table: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Check the columns and decode outcomes; returns a new dict of arrays.

    Raises AnalysisError for a missing column, columns of unequal length, no
    trials, an unknown outcome, or n_out outside [0, N0].
    """
    missing = [c for c in REQUIRED_COLUMNS if c not in table]
    if missing:
        raise AnalysisError(f"trial table lacks column(s): {', '.join(missing)}")
    lengths = {len(np.asarray(table[c])) for c in REQUIRED_COLUMNS}
    if len(lengths) != 1:
        raise AnalysisError("trial table columns differ in length")
    if lengths == {0}:
        raise AnalysisError("no trials to analyse")
    outcome = np.array([o.decode() if isinstance(o, bytes) else str(o) for o in table["outcome"]])
    outcome = np.char.strip(np.char.rstrip(outcome, "\x00"))
    unknown = sorted(set(outcome.tolist()) - set(KNOWN_OUTCOMES))
    if unknown:
        raise AnalysisError(f"unknown outcome(s) {', '.join(map(repr, unknown))}; expected {', '.join(KNOWN_OUTCOMES)}")
    out = {
        "w_over_d": np.array([_round_key(v) for v in np.asarray(table["w_over_d"], dtype=float)]),
        "g": np.array([_round_key(v) for v in np.asarray(table["g"], dtype=float)]),
        "n_particles": np.asarray(table["n_particles"], dtype=np.int64),
        "outcome": outcome,
        "n_out": np.asarray(table["n_out"], dtype=np.int64),
        "arch_size": np.asarray(table["arch_size"], dtype=np.int64),
    }
    if not (
        np.all(np.isfinite(out["w_over_d"]))
        and np.all(out["w_over_d"] > 0)
        and np.all(np.isfinite(out["g"]))
        and np.all(out["g"] > 0)
    ):
        raise AnalysisError("w/d and g must be positive numbers")
    bad = (out["n_out"] < 0) | (out["n_out"] > out["n_particles"])
    if bad.any():
        raise AnalysisError(f"{int(bad.sum())} trial(s) have n_out outside [0, N0]")
    return out


def select_particles(table: dict[str, np.ndarray], n_particles: int | None) -> dict[str, np.ndarray]:
    """Keep the trials with N0 = n_particles (all if None); AnalysisError if none."""
    if n_particles is None:
        return table
    keep = np.asarray(table["n_particles"]) == n_particles
    if not keep.any():
        have = ", ".join(str(v) for v in sorted(set(np.asarray(table["n_particles"]).tolist())))
        raise AnalysisError(f"no trials with N0 = {n_particles} particles (the archives have N0 = {have})")
    return {k: np.asarray(v)[keep] for k, v in table.items()}


def summarise_conditions(t: dict[str, np.ndarray]) -> list[Condition]:
    """One Condition per distinct (w/d, g, N0), sorted; t from normalise_table."""
    keys = sorted(set(zip(t["w_over_d"].tolist(), t["g"].tolist(), t["n_particles"].tolist())))
    rows = []
    for w, g, n0 in keys:
        sel = (t["w_over_d"] == w) & (t["g"] == g) & (t["n_particles"] == n0)
        outcome = t["outcome"][sel]
        clogged = int(np.count_nonzero(outcome == "clogged"))
        drained = int(np.count_nonzero(outcome == "drained"))
        decided = clogged + drained
        lo, hi = wilson_interval(clogged, decided)
        arches = t["arch_size"][sel][(outcome == "clogged") & (t["arch_size"][sel] > 0)]
        rows.append(
            Condition(
                w_over_d=w,
                g=g,
                n_particles=int(n0),
                trials=int(sel.sum()),
                clogged=clogged,
                drained=drained,
                timeout=int(np.count_nonzero(outcome == "timeout")),
                p_clog=clogged / decided if decided else math.nan,
                p_low=lo,
                p_high=hi,
                arch_n=int(arches.size),
                arch_mean=float(arches.mean()) if arches.size else math.nan,
                arch_se=float(arches.std(ddof=1) / math.sqrt(arches.size)) if arches.size > 1 else math.nan,
            )
        )
    return rows


def _sigmoid_rows(conditions: list[Condition], variable: str) -> list[SigmoidRow]:
    """Fits over every group of conditions sharing the fixed variable and N0
    with at least two values of the fitted one."""
    groups: dict[tuple[float, int], list[Condition]] = {}
    for c in conditions:
        fixed = c.g if variable == "w_over_d" else c.w_over_d
        groups.setdefault((fixed, c.n_particles), []).append(c)
    rows = []
    for (fixed, n0), members in sorted(groups.items()):
        if len(members) < 2:
            continue
        x = np.array([c.w_over_d if variable == "w_over_d" else math.log(c.g) for c in members])
        k = np.array([c.clogged for c in members])
        n = np.array([c.clogged + c.drained for c in members])
        try:
            fit, reason = fit_sigmoid(x, k, n), ""
        except FitError as exc:
            fit, reason = None, str(exc)
        rows.append(SigmoidRow(variable=variable, fixed=fixed, n_particles=n0, n_conditions=len(members), fit=fit, reason=reason))
    return rows


def censored_sample(t: dict[str, np.ndarray], sel: np.ndarray, n0: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The Gompertz data of the selected trials.

    Returns (n, clogged, limit), each (m,): n = n_out at the clog, N0 for drained
    trials, n_out for timeouts (float64); clogged (bool); limit, each trial's
    censoring point, N0 except n_out for timeouts (float64).
    """
    outcome = t["outcome"][sel]
    n_out = t["n_out"][sel].astype(float)
    clogged = outcome == "clogged"
    timeout = outcome == "timeout"
    n = np.where(outcome == "drained", float(n0), n_out)
    limit = np.where(timeout, n_out, float(n0))
    return n, clogged, limit


def analyse(
    table: dict[str, np.ndarray], n_boot: int = 500, seed: int = 0, level: float = 0.90, n_particles: int | None = None
) -> Analysis:
    """Run every analysis of docs/design.md#analysis on a trial table.

    Args:
        table: per-trial columns (module docstring).
        n_boot: parametric-bootstrap replicates of the KS p-value (0: skip it).
        seed: seed of the bootstrap; condition i (in sorted order) draws from
            the i-th child of numpy.random.SeedSequence(seed).
        level: confidence level of the Gompertz intervals.
        n_particles: keep only trials with this N0.

    Raises AnalysisError for a table that cannot be analysed at all; anything
    that can be reported but not fitted becomes a note.
    """
    t = select_particles(normalise_table(table), n_particles)
    conditions = summarise_conditions(t)
    notes = []
    n0_values = sorted({c.n_particles for c in conditions})
    if len(n0_values) > 1:
        notes.append(
            f"the trials mix N0 = {', '.join(map(str, n0_values))} particles; "
            "conditions and fits are kept apart per N0 (select one with --particles)"
        )
    if all(c.clogged == 0 for c in conditions):
        notes.append("no trial clogged: P_clog = 0 everywhere, nothing to fit")
    if len(conditions) == 1:
        c = conditions[0]
        notes.append(
            f"only one condition (w/d = {c.w_over_d:g}, g = {c.g:g}, N0 = {c.n_particles}): "
            "sigmoid fits need several w/d at one g, or several g at one w/d"
        )
    sigmoid_w = _sigmoid_rows(conditions, "w_over_d")
    sigmoid_g = _sigmoid_rows(conditions, "ln_g")
    if len(conditions) > 1 and not sigmoid_w and not sigmoid_g:
        notes.append("no g has two or more w/d values, and no w/d two or more g values: no sigmoid fit")
    n_timeout = sum(c.timeout for c in conditions)
    if n_timeout:
        notes.append(f"{n_timeout} trial(s) timed out: left out of P_clog, censored at their n_out in the Gompertz fits")

    gompertz, hazard, n_left = [], {}, {}
    children = np.random.SeedSequence(seed).spawn(len(conditions))
    for c, child in zip(conditions, children):
        sel = (t["w_over_d"] == c.w_over_d) & (t["g"] == c.g) & (t["n_particles"] == c.n_particles)
        n, clogged, limit = censored_sample(t, sel, c.n_particles)
        hazard[c.key] = hazard_table(n, clogged, c.n_particles, HAZARD_WIDTH)
        n_left[c.key] = c.n_particles - n[clogged].astype(np.int64)
        try:
            fit = fit_gompertz(n, clogged, c.n_particles, level=level)
            if n_boot:
                fit = ks_bootstrap(fit, n, clogged, limit, n_boot, np.random.default_rng(child))
            gompertz.append(GompertzRow(c.w_over_d, c.g, c.n_particles, fit))
        except FitError as exc:
            gompertz.append(GompertzRow(c.w_over_d, c.g, c.n_particles, None, str(exc)))
    return Analysis(
        conditions=conditions,
        sigmoid_w=sigmoid_w,
        sigmoid_g=sigmoid_g,
        gompertz=gompertz,
        hazard=hazard,
        n_left_at_clog=n_left,
        experiments=experimental_softness(reference.load()),
        notes=notes,
    )


# -- flat records (one dict per row) shared by the CSV, LaTeX and JSON writers --

CONDITION_FIELDS = (
    "w_over_d",
    "g",
    "n_particles",
    "delta_over_d",
    "trials",
    "clogged",
    "drained",
    "timeout",
    "p_clog",
    "p_low",
    "p_high",
    "arch_n",
    "arch_mean",
    "arch_se",
)
SIGMOID_FIELDS = (
    "variable",
    "fixed",
    "n_particles",
    "delta_over_d",
    "n_conditions",
    "a",
    "a_se",
    "s",
    "s_se",
    "centre",
    "centre_se",
    "deviance",
    "dof",
    "deviance_p",
    "dispersion",
    "centre_se_quasi",
    "poor_fit",
    "reason",
)
GOMPERTZ_FIELDS = (
    "w_over_d",
    "g",
    "n_particles",
    "trials",
    "clogged",
    "censored",
    "b",
    "b_low",
    "b_high",
    "h0",
    "h0_low",
    "h0_high",
    "eta",
    "eta_low",
    "eta_high",
    "p_clog_model",
    "ks_d",
    "ks_p",
    "n_boot",
    "level",
    "reason",
)
SOFTNESS_FIELDS = ("g", "delta_over_d", "delta_over_d_wall")
HAZARD_FIELDS = (
    "w_over_d",
    "g",
    "n_particles",
    "n_left_start",
    "n_left_end",
    "at_risk",
    "clogs",
    "probability",
    "low",
    "high",
    "gompertz",
)
EXPERIMENT_FIELDS = ("particle", "theta_deg", "d_mm", "E_star_kPa", "density_kg_m3", "delta_over_d")


def _sigmoid_record(r: SigmoidRow) -> dict:
    """One sigmoid fit as a flat record."""
    f = r.fit
    return {
        "variable": r.variable,
        "fixed": r.fixed,
        "n_particles": r.n_particles,
        # softness of the fixed g, or, for fits in ln g, at the centre g
        "delta_over_d": float(simulation_delta_over_d(r.fixed if r.variable == "w_over_d" else r.centre)),
        "n_conditions": r.n_conditions,
        "a": f.a if f else math.nan,
        "a_se": f.a_se if f else math.nan,
        "s": f.s if f else math.nan,
        "s_se": f.s_se if f else math.nan,
        "centre": r.centre,
        "centre_se": r.centre_se,
        "deviance": f.deviance if f else math.nan,
        "dof": f.dof if f else 0,
        "deviance_p": f.deviance_p if f else math.nan,
        "dispersion": f.dispersion if f else math.nan,
        "centre_se_quasi": r.centre_se_quasi,
        "poor_fit": bool(f.poor) if f else False,
        "reason": r.reason,
    }


def _gompertz_record(analysis: Analysis, r: GompertzRow) -> dict:
    """One Gompertz fit as a flat record, with its condition's trial counts."""
    f = r.fit
    cond = next(c for c in analysis.conditions if c.key == (r.w_over_d, r.g, r.n_particles))
    row = {
        "w_over_d": r.w_over_d,
        "g": r.g,
        "n_particles": r.n_particles,
        "trials": cond.trials,
        "clogged": cond.clogged,
        "censored": cond.trials - cond.clogged,
        "reason": r.reason,
    }
    if f:
        row.update(
            b=f.b,
            b_low=f.b_ci[0],
            b_high=f.b_ci[1],
            h0=f.h0,
            h0_low=f.h0_ci[0],
            h0_high=f.h0_ci[1],
            eta=f.eta,
            eta_low=f.eta_ci[0],
            eta_high=f.eta_ci[1],
            p_clog_model=f.p_clog,
            ks_d=f.ks_d,
            ks_p=f.ks_p,
            n_boot=f.n_boot,
            level=f.level,
        )
    else:
        row.update({k: math.nan for k in GOMPERTZ_FIELDS if k not in row})
        row["n_boot"] = 0
    return row


def records(analysis: Analysis) -> dict[str, list[dict]]:
    """The analysis as tables of flat records: {table name: [row dict, ...]}."""
    conds = [
        {
            **{k: getattr(c, k) for k in CONDITION_FIELDS if k != "delta_over_d"},
            "delta_over_d": float(simulation_delta_over_d(c.g)),
        }
        for c in analysis.conditions
    ]
    sig = [_sigmoid_record(r) for r in analysis.sigmoid_w + analysis.sigmoid_g]
    gom = [_gompertz_record(analysis, r) for r in analysis.gompertz]
    gs = sorted({c.g for c in analysis.conditions})
    soft = [
        {"g": g, "delta_over_d": float(simulation_delta_over_d(g)), "delta_over_d_wall": float(wall_delta_over_d(g))} for g in gs
    ]
    haz = []
    for (w, g, n0), bins in analysis.hazard.items():
        fit = analysis.gompertz_of((w, g, n0))
        for h in bins:
            pred = float(fit.clog_probability_next(h.n_left_start, HAZARD_WIDTH)) if fit else math.nan
            haz.append({"w_over_d": w, "g": g, "n_particles": n0, **asdict(h), "gompertz": pred})
    exp = [asdict(e) for e in analysis.experiments]
    return {"conditions": conds, "sigmoid": sig, "gompertz": gom, "softness": soft, "hazard": haz, "softness_experiments": exp}


TABLE_FIELDS = {
    "conditions": CONDITION_FIELDS,
    "sigmoid": SIGMOID_FIELDS,
    "gompertz": GOMPERTZ_FIELDS,
    "softness": SOFTNESS_FIELDS,
    "hazard": HAZARD_FIELDS,
    "softness_experiments": EXPERIMENT_FIELDS,
}


def _json_value(v):
    """NaN and +-inf become null (not computed, or an interval end left open)."""
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v


def to_json(analysis: Analysis) -> str:
    """JSON text: the tables of `records` plus notes and conventions."""
    data = {
        name: [{k: _json_value(row[k]) for k in TABLE_FIELDS[name]} for row in rows] for name, rows in records(analysis).items()
    }
    data["notes"] = analysis.notes
    data["conventions"] = {
        "p_clog": "clogged / (clogged + drained), Wilson 95% interval; timeouts excluded",
        "sigmoid": "P = 1/(1 + exp((x - a)/s)), binomial maximum likelihood, standard errors by the delta method; "
        "x = w/d at fixed g (centre = a), or x = ln g at fixed w/d (centre = exp(a))",
        "delta_over_d": "simulation 2 g/F0 (paper's convention); delta_over_d_wall = g/(2 F0), the literal wall balance",
        "gompertz": "n = N0 - N; drained trials censored at N0, timeouts at their n_out; h0 = eta b exp(N0 b); "
        "profile-likelihood intervals at 'level'",
        "ks": "D = sup |Kaplan-Meier CDF - Gompertz CDF| on [0, max n]; p from a parametric bootstrap",
        "hazard": f"clog probability in the next {HAZARD_WIDTH} particles out given none so far, life table",
        "null": "not computed, or an interval end the likelihood leaves open",
    }
    data["reference"] = reference.load()["source"]
    return json.dumps(data, indent=2)


def _latex_cell(v) -> str:
    if isinstance(v, str):
        return v.replace("_", r"\_").replace("%", r"\%").replace("&", r"\&")
    if isinstance(v, (int, np.integer)):
        return str(v)
    if math.isnan(v):
        return "--"
    if math.isinf(v):
        return r"$\infty$" if v > 0 else r"$-\infty$"
    return f"{v:.4g}"


_LATEX_HEADERS = {
    "w_over_d": "$w/d$",
    "g": "$g/F_0$",
    "n_particles": "$N_0$",
    "delta_over_d": r"$\delta/d$",
    "delta_over_d_wall": r"$\delta_\mathrm{wall}/d$",
    "p_clog": r"$P_\mathrm{clog}$",
    "p_low": "low",
    "p_high": "high",
    "arch_mean": r"$\langle$arch$\rangle$",
    "arch_se": r"$\pm$",
    "a_se": r"$\sigma_a$",
    "s_se": r"$\sigma_s$",
    "h0": "$h_0$",
    "eta": r"$\eta$",
    "ks_d": "$D$",
    "ks_p": "$p_\\mathrm{KS}$",
}


def write_outputs(analysis: Analysis, out_dir: str | Path) -> list[Path]:
    """Write <table>.csv and <table>.tex for every table, and analysis.json.

    LaTeX tables are booktabs tabulars (\\usepackage{booktabs}); CSV cells are
    Python reprs of the numbers (nan, inf where not available / open).
    Returns the paths written.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    written = []
    for name, rows in records(analysis).items():
        names = TABLE_FIELDS[name]
        path = out / f"{name}.csv"
        with path.open("w", newline="") as fh:
            writer = csv.writer(fh)
            writer.writerow(names)
            writer.writerows([[row[k] for k in names] for row in rows])
        written.append(path)
        path = out / f"{name}.tex"
        lines = [
            r"\begin{tabular}{" + "r" * len(names) + "}",
            r"\toprule",
            " & ".join(_LATEX_HEADERS.get(k, _latex_cell(k)) for k in names) + r" \\",
            r"\midrule",
        ]
        lines += [" & ".join(_latex_cell(row[k]) for k in names) + r" \\" for row in rows]
        lines += [r"\bottomrule", r"\end{tabular}", ""]
        path.write_text("\n".join(lines))
        written.append(path)
    path = out / "analysis.json"
    path.write_text(to_json(analysis))
    written.append(path)
    return written
