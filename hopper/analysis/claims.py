"""The claims of docs/reproduction.md, recomputed from committed archives.

A claim compares one thing hopper measures with what the paper (Tao, Wilson &
Weeks, PRE 104, 044909 (2021)) says about it. The claims are data, not code:
a TOML file (``archive/claims.toml``) names campaigns (sets of archives of one
base configuration, analysed together as ``hopper fit --across-numerics`` does)
and the claims. Each claim names a statistic of :data:`STATISTICS`, the campaign
it is measured on, the statistic's parameters, the paper's value and a note.
:func:`compute_claims` evaluates them with the analysis of ``hopper fit``
(:func:`hopper.analysis.tables.analyse`, the fits of ``stats`` and ``gompertz``);
:func:`render_markdown` writes the page (one table, one paragraph per claim);
:func:`write_claims` writes the page, ``claims.json`` and one figure per claim.

The spec file::

    [document]
    title = "Reproducing the paper's simulation results"
    intro = "markdown before the table"

    [campaigns.N800]
    label = "800 particles, side walls at X = 30"
    archives = ["gpu_N800_g1e-2.h5", "cpu_N800_g3e-3_implicit.h5"]  # relative to the spec's folder

    [[claims]]
    id = "centre_g1e-2"        # names its figure and its paragraph's anchor
    claim = "P_clog = 1/2 at g = 1e-2: the sigmoid centre in w/d (Fig. 3a)"
    statistic = "sigmoid_centre_w"
    campaign = "N800"
    compare = ["N800_walls"]   # optional: the same statistic on other campaigns
    note = "markdown after the paragraph (optional)"
    params = { g = 1e-2 }
    paper = { fig3b = "interpolate" }

Each statistic's docstring says its parameters and the forms its ``paper`` takes.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import h5py
import numpy as np
from scipy import stats

from hopper.analysis import reference
from hopper.analysis.gompertz import GompertzFit, ks_bootstrap, likelihood_ratio_test
from hopper.analysis.stats import sigmoid
from hopper.analysis.tables import Analysis, AnalysisError, Condition, SigmoidRow, analyse, censored_sample, normalise_table
from hopper.archive import ArchiveError, load_trials

SIGMOID_LEVEL = 0.95
"""Confidence level of the intervals of sigmoid centres (centre +- z standard errors)."""
GOMPERTZ_LEVEL = 0.90
"""Confidence level of the Gompertz profile-likelihood intervals (the paper's Figs. 6-7 draw 90 %)."""
FIGURE_DIR = "figures/claims"
"""Where the figures go, relative to the page's folder."""
DIGEST_KEY = "Description"
"""PNG text chunk holding 'hopper claim <id> <digest>': the figure was drawn from these numbers."""


class ClaimsError(ValueError):
    """The spec cannot be read or a claim cannot be computed (one-line message)."""


# -- the spec -------------------------------------------------------------------------


@dataclass(frozen=True)
class CampaignSpec:
    name: str
    label: str
    archives: tuple[str, ...]
    """As written in the spec (relative to its folder)."""
    paths: tuple[Path, ...]


@dataclass(frozen=True)
class ClaimSpec:
    id: str
    claim: str
    statistic: str
    campaign: str
    params: dict[str, Any]
    paper: dict[str, Any]
    compare: tuple[str, ...] = ()
    note: str = ""


@dataclass(frozen=True)
class Spec:
    path: Path
    title: str
    intro: str
    campaigns: dict[str, CampaignSpec]
    claims: list[ClaimSpec]


def _read_toml(path: Path) -> dict[str, Any]:
    try:
        import tomllib  # Python >= 3.11
    except ModuleNotFoundError:  # pragma: no cover - Python 3.10
        try:
            import tomli as tomllib  # type: ignore[no-redef]
        except ModuleNotFoundError:
            raise ClaimsError("reading a claims file needs Python >= 3.11 or the package tomli (pip install tomli)") from None
    if not path.is_file():
        raise ClaimsError(f"no such claims file: {path}")
    try:
        return tomllib.loads(path.read_text(encoding="utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ClaimsError(f"{path} is not valid TOML: {exc}") from None


def _text(d: dict, key: str, where: str, default: str | None = None) -> str:
    v = d.get(key, default)
    if not isinstance(v, str) or (default is None and not v):
        raise ClaimsError(f"{where}: '{key}' must be a non-empty string")
    return v


def load_spec(path: str | os.PathLike) -> Spec:
    """Read and check a claims file; raises ClaimsError with one line on any defect."""
    path = Path(path)
    raw = _read_toml(path)
    doc = raw.get("document", {})
    campaigns = {}
    for name, c in raw.get("campaigns", {}).items():
        where = f"{path}: campaign {name!r}"
        if not isinstance(c, dict):
            raise ClaimsError(f"{where} must be a table")
        archives = c.get("archives")
        if not isinstance(archives, list) or not archives or not all(isinstance(a, str) for a in archives):
            raise ClaimsError(f"{where}: 'archives' must be a non-empty list of file names")
        paths = tuple(path.parent / a for a in archives)
        for a, p in zip(archives, paths):
            if not p.is_file():
                raise ClaimsError(f"{where}: no such archive {a} (looked for {p})")
        campaigns[name] = CampaignSpec(name, _text(c, "label", where), tuple(archives), paths)
    claims, seen = [], set()
    for i, c in enumerate(raw.get("claims", [])):
        where = f"{path}: claim {c.get('id', i + 1)!r}"
        cid = _text(c, "id", where)
        if cid in seen:
            raise ClaimsError(f"{where}: the id is used twice")
        if not cid.replace("-", "").replace("_", "").replace(".", "").isalnum():
            raise ClaimsError(f"{where}: an id is letters, digits, '-', '_' and '.' (it names a file)")
        seen.add(cid)
        stat = _text(c, "statistic", where)
        if stat not in STATISTICS:
            raise ClaimsError(f"{where}: unknown statistic {stat!r}; choose from {', '.join(STATISTICS)}")
        compare = tuple(c.get("compare", ()))
        for name in (_text(c, "campaign", where), *compare):
            if name not in campaigns:
                raise ClaimsError(f"{where}: no campaign {name!r} (the file has {', '.join(campaigns) or 'none'})")
        params, paper = c.get("params", {}), c.get("paper", {})
        if not isinstance(params, dict) or not isinstance(paper, dict):
            raise ClaimsError(f"{where}: 'params' and 'paper' must be tables")
        claim = ClaimSpec(
            id=cid,
            claim=_text(c, "claim", where),
            statistic=stat,
            campaign=c["campaign"],
            params=params,
            paper=paper,
            compare=compare,
            note=_text(c, "note", where, ""),
        )
        STATISTICS[stat].check(claim, campaigns, where)
        claims.append(claim)
    if not claims:
        raise ClaimsError(f"{path} names no claims ([[claims]] tables)")
    return Spec(
        path=path,
        title=_text(doc, "title", f"{path}: [document]", "Reproducing the paper's simulation results"),
        intro=_text(doc, "intro", f"{path}: [document]", ""),
        campaigns=campaigns,
        claims=claims,
    )


# -- campaigns, loaded once per run ---------------------------------------------------


def _key(x: float) -> float:
    """Condition values compared to 12 significant digits, as the analysis does."""
    return float(f"{x:.12g}")


class CampaignData:
    """One campaign's normalised trial table and its analysis (hopper fit's, no bootstrap)."""

    def __init__(self, spec: CampaignSpec):
        self.spec = spec
        try:
            self.table = normalise_table(load_trials([str(p) for p in spec.paths], across_numerics=True))
            self.analysis: Analysis = analyse(self.table, n_boot=0, level=GOMPERTZ_LEVEL)
        except (ArchiveError, AnalysisError) as exc:
            raise ClaimsError(f"campaign {spec.name!r}: {exc}") from None
        n0s = self.analysis.n_particles_values
        if len(n0s) != 1:
            raise ClaimsError(f"campaign {spec.name!r} mixes N0 = {', '.join(map(str, n0s))}: one N0 per campaign")
        self.n0 = n0s[0]
        self._conditions_of: dict[str, set[tuple[float, float]]] = {}
        for name, p in zip(spec.archives, spec.paths):
            with h5py.File(p, "r") as f:  # docs/archive.md: the per-trial table
                w, g = f["trials/w_over_d"][...], f["trials/g"][...]
            self._conditions_of[name] = {(_key(a), _key(b)) for a, b in zip(w.tolist(), g.tolist())}

    def archives_with(self, conditions: list[tuple[float, float]]) -> list[str]:
        """The campaign's archives holding trials of any of these (w/d, g)."""
        want = {(_key(w), _key(g)) for w, g in conditions}
        return [name for name in self.spec.archives if self._conditions_of[name] & want]

    def condition(self, w: float, g: float) -> Condition:
        for c in self.analysis.conditions:
            if math.isclose(c.w_over_d, w, rel_tol=1e-9) and math.isclose(c.g, g, rel_tol=1e-9):
                return c
        raise ClaimsError(f"campaign {self.spec.name!r} has no trials at w/d = {w:g}, g = {g:g}")

    def conditions_at_g(self, g: float) -> list[Condition]:
        return [c for c in self.analysis.conditions if math.isclose(c.g, g, rel_tol=1e-9)]

    def sigmoid_w(self, g: float) -> SigmoidRow:
        for r in self.analysis.sigmoid_w:
            if math.isclose(r.fixed, g, rel_tol=1e-9):
                return r
        raise ClaimsError(f"campaign {self.spec.name!r} has fewer than two w/d at g = {g:g}: no sigmoid in w/d")

    def sigmoid_g(self, w: float) -> SigmoidRow:
        for r in self.analysis.sigmoid_g:
            if math.isclose(r.fixed, w, rel_tol=1e-9):
                return r
        raise ClaimsError(f"campaign {self.spec.name!r} has fewer than two g at w/d = {w:g}: no sigmoid in ln g")

    def gompertz(self, w: float, g: float) -> GompertzFit | None:
        return self.analysis.gompertz_of(self.condition(w, g).key)

    def sample(self, w: float, g: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(n, clogged, limit) of the condition, as the Gompertz fit sees it (tables.censored_sample)."""
        c = self.condition(w, g)
        t = self.table
        sel = (t["w_over_d"] == c.w_over_d) & (t["g"] == c.g)
        return censored_sample(t, sel, self.n0)


class Campaigns:
    """Campaigns by name, each loaded on first use."""

    def __init__(self, spec: Spec):
        self.spec = spec
        self._data: dict[str, CampaignData] = {}

    def __getitem__(self, name: str) -> CampaignData:
        if name not in self._data:
            self._data[name] = CampaignData(self.spec.campaigns[name])
        return self._data[name]


# -- number formatting ----------------------------------------------------------------


def _minus(s: str) -> str:
    return "−" + s[1:] if s.startswith("-") else s


def num(v: float | None, sig: int = 2) -> str:
    """A number for the page: `sig` significant digits (trailing zeros kept: 0.040),
    below 1e-4 as 1.5e-6."""
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "–"
    if math.isinf(v):
        return "∞" if v > 0 else "−∞"
    if v != 0 and abs(v) < 1e-4:
        return sci(v, sig)
    s = f"{v:#.{sig}g}"
    if "e" in s:
        return sci(v, sig)
    return _minus(s.rstrip(".") if s.endswith(".") else s)


def sci(v: float, sig: int = 2) -> str:
    """v as 6.6e-3 (the way the paper writes g)."""
    mant, exp = f"{v:.{sig - 1}e}".split("e")
    return _minus(f"{mant}e{int(exp)}")


def fixed(v: float | None, decimals: int = 2) -> str:
    """A number with a fixed count of decimals (w/d values)."""
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return num(v)
    return _minus(f"{v:.{decimals}f}")


def signed(v: float, decimals: int = 2) -> str:
    return ("+" if v >= 0 else "") + fixed(v, decimals)


def g_text(g: float) -> str:
    """g as the paper writes it: 1e-2, 3e-3."""
    return sci(g, 1)


def wd(w: float) -> str:
    """w/d as the page writes it: 1.25, 2.0."""
    s = f"{w:g}"
    return s if "." in s or "e" in s else s + ".0"


def pct(level: float) -> str:
    return f"{100 * level:g} %"


def interval(lo: float, hi: float, fmt=num) -> str:
    return f"[{fmt(lo)}, {fmt(hi)}]"


def _list(values: list[str]) -> str:
    return " / ".join(values)


def _w(row: dict[str, Any]) -> str:
    return wd(row["w_over_d"])


def _z_sig() -> float:
    return float(stats.norm.ppf(0.5 + SIGMOID_LEVEL / 2))


# -- the paper's values derived from its quoted numbers --------------------------------


def paper_centre_in_w(g: float, method: str) -> dict[str, Any]:
    """The paper's w/d at P_clog = 1/2 for this g, from its Fig. 3b fits in ln g at fixed w/d.

    method 'interpolate': linear in ln g between the two Fig. 3b centres g_c that
    bracket g (extrapolated from the two nearest where none do); method 'bound':
    Fig. 3b's sigmoids P(g) = 1/(1 + exp((ln g - ln g_c)/s)) at the w/d where P(g) > 1/2
    put the centre above the largest such w/d (P_clog falls with w/d).
    """
    rows = sorted(reference.load()["fig3b_sigmoid_in_ln_g"]["rows"], key=lambda r: r["g_centre"])
    if method == "interpolate":
        lg = math.log(g)
        pairs = list(zip(rows, rows[1:]))
        inside = [(a, b) for a, b in pairs if math.log(a["g_centre"]) <= lg <= math.log(b["g_centre"])]
        a, b = inside[0] if inside else (pairs[0] if lg < math.log(rows[0]["g_centre"]) else pairs[-1])
        t = (lg - math.log(a["g_centre"])) / (math.log(b["g_centre"]) - math.log(a["g_centre"]))
        value = a["w_over_d"] + t * (b["w_over_d"] - a["w_over_d"])
        how = "interpolated" if inside else "extrapolated"
        first, second = sorted((a, b), key=lambda r: -r["g_centre"])
        return {
            "value": value,
            "kind": how,
            "text": f"≈ {fixed(value)} (Fig. 3b: g_c = {sci(first['g_centre'])} at w/d = {wd(first['w_over_d'])} "
            f"and {sci(second['g_centre'])} at {wd(second['w_over_d'])}, {how} in ln g)",
        }
    if method == "bound":
        above = [(r, float(sigmoid(math.log(g), math.log(r["g_centre"]), r["s"]))) for r in rows]
        above = [(r, p) for r, p in above if p > 0.5]
        if not above:
            raise ClaimsError(f"Fig. 3b puts no lower bound on the centre at g = {g:g}")
        r, p = max(above, key=lambda rp: rp[0]["w_over_d"])
        return {
            "value": r["w_over_d"],
            "kind": "lower bound",
            "text": f"> {wd(r['w_over_d'])} (Fig. 3b's fit at w/d = {wd(r['w_over_d'])} gives "
            f"P_clog = {p:.2f} at g = {g_text(g)}; no centre quoted)",
        }
    raise ClaimsError(f"unknown Fig. 3b method {method!r} (interpolate or bound)")


def _literal_paper(paper: dict[str, Any]) -> dict[str, Any]:
    """A paper value written in the spec: text, and optionally value and kind."""
    out = {"text": str(paper.get("text", "–"))}
    if "value" in paper:
        out["value"] = float(paper["value"])
        out["kind"] = str(paper.get("kind", "value"))
    return out


def _fig5_row(w: float) -> dict[str, Any]:
    ref = reference.load()["fig5_gompertz"]
    for r in ref["rows"]:
        if math.isclose(r["w_over_d"], w, rel_tol=1e-9):
            return r
    raise ClaimsError(f"the paper's Fig. 5 has no fit at w/d = {w:g}")


def mean_n_left_given_clog(fit: GompertzFit) -> float:
    """E[N | clog] under a Gompertz fit, with the clog count as the data have it
    (floor of the continuous n, as `sample_counts` draws it): P(n = m) = S(m) - S(m+1)
    for m = 0 .. N0-1, N = N0 - m."""
    m = np.arange(int(fit.n0))
    p = fit.survival(m) - fit.survival(m + 1)
    return float(np.sum((fit.n0 - m) * p) / np.sum(p))


# -- statistics -----------------------------------------------------------------------


class Statistic:
    """One kind of claim: its parameters, what it computes, how it reads."""

    params: tuple[str, ...] = ()
    optional: tuple[str, ...] = ()

    def check(self, claim: ClaimSpec, campaigns: dict[str, CampaignSpec], where: str) -> None:
        missing = [p for p in self.params if p not in claim.params]
        unknown = [p for p in claim.params if p not in self.params + self.optional]
        if missing or unknown:
            raise ClaimsError(
                f"{where}: statistic {claim.statistic} takes params {', '.join(self.params + self.optional)}"
                f" ({'missing ' + ', '.join(missing) if missing else 'unknown ' + ', '.join(unknown)})"
            )

    def compute(self, data: CampaignData, claim: ClaimSpec, campaigns: Campaigns) -> dict[str, Any]:
        """The measurement (JSON-able); 'conditions' lists the (w/d, g) it used, 'archives' its files."""
        raise NotImplementedError

    def paper(self, claim: ClaimSpec) -> dict[str, Any]:
        return _literal_paper(claim.paper)

    def cell(self, hopper: dict[str, Any]) -> str:
        """The table's hopper cell."""
        raise NotImplementedError

    def compare(self, hopper: dict[str, Any], paper: dict[str, Any]) -> dict[str, Any]:
        return {"text": ""}

    def method(self, hopper: dict[str, Any], claim: ClaimSpec) -> str:
        """What is compared and how (the paragraph's start)."""
        raise NotImplementedError


def _centre_record(row: SigmoidRow) -> dict[str, Any]:
    if row.fit is None:
        return {"reason": row.reason}
    z = _z_sig()
    f = row.fit
    return {
        "centre": f.a,
        "se": f.a_se,
        "low": f.a - z * f.a_se,
        "high": f.a + z * f.a_se,
        "s": f.s,
        "s_se": f.s_se,
        "deviance": f.deviance,
        "dof": f.n_points - 2,
        "n_points": f.n_points,
        "trials": f.n_trials,
    }


class SigmoidCentreW(Statistic):
    """The sigmoid centre in w/d (P_clog = 1/2) at one g.

    params: g. paper: {fig3b = "interpolate" | "bound"} (`paper_centre_in_w`) or a
    literal {text, value, kind}.
    """

    params = ("g",)

    def compute(self, data, claim, campaigns):
        g = float(claim.params["g"])
        out = {"g": g, **_centre_record(data.sigmoid_w(g))}
        out["conditions"] = [[c.w_over_d, c.g] for c in data.conditions_at_g(g)]
        return out

    def paper(self, claim):
        if "fig3b" in claim.paper:
            return paper_centre_in_w(float(claim.params["g"]), str(claim.paper["fig3b"]))
        return _literal_paper(claim.paper)

    def cell(self, h):
        if "centre" not in h:
            return f"no fit: {h['reason']}"
        return f"{fixed(h['centre'])} {interval(h['low'], h['high'], fixed)}"

    def compare(self, h, p):
        if "centre" not in h or "value" not in p:
            return {"text": ""}
        diff = h["centre"] - p["value"]
        z = diff / h["se"]
        if p["kind"] == "lower bound":
            where = "above" if diff > 0 else "below"
            return {
                "difference": diff,
                "z": z,
                "text": f"Hopper's centre lies {fixed(abs(diff))} ({abs(z):.1f} standard errors) {where} the paper's bound.",
            }
        return {
            "difference": diff,
            "z": z,
            "text": f"Hopper − paper = {signed(diff)}, {abs(z):.1f} standard errors of hopper's centre "
            "(the paper states no uncertainty for a value read off its fits).",
        }

    def method(self, h, claim):
        g = g_text(h["g"])
        if "centre" not in h:
            return f"At g = {g} the sigmoid cannot be fitted: {h['reason']}."
        return (
            f"P_clog = clogged / (clogged + drained) at each of {h['n_points']} exit widths at g = {g} "
            f"({h['trials']} decided trials), fitted by the sigmoid P = 1/(1 + exp((w/d − a)/s)) "
            f"(binomial maximum likelihood); the centre a is where P_clog = 1/2, its interval "
            f"a ± {_z_sig():.2f} standard errors ({pct(SIGMOID_LEVEL)}). Hopper: a = {fixed(h['centre'], 3)} ± "
            f"{num(h['se'])}, width s = {fixed(h['s'], 3)} ± {num(h['s_se'])}, deviance {h['deviance']:.1f} "
            f"on {h['dof']} degrees of freedom."
        )


class SigmoidCentreG(Statistic):
    """The sigmoid centre in ln g (g_c, P_clog = 1/2) at one w/d, as the paper's Fig. 3b fits it.

    params: w_over_d. paper: {fig3b_row = true}, the paper's Fig. 3b fit at this w/d.
    """

    params = ("w_over_d",)

    def compute(self, data, claim, campaigns):
        w = float(claim.params["w_over_d"])
        row = data.sigmoid_g(w)
        out: dict[str, Any] = {"w_over_d": w}
        if row.fit is None:
            out["reason"] = row.reason
        else:
            f, z = row.fit, _z_sig()
            out.update(
                g_c=math.exp(f.a),
                ln_g_c=f.a,
                ln_g_c_se=f.a_se,
                low=math.exp(f.a - z * f.a_se),
                high=math.exp(f.a + z * f.a_se),
                s=f.s,
                s_se=f.s_se,
                deviance=f.deviance,
                dof=f.n_points - 2,
                n_points=f.n_points,
                trials=f.n_trials,
            )
        out["conditions"] = [[c.w_over_d, c.g] for c in data.analysis.conditions if math.isclose(c.w_over_d, w, rel_tol=1e-9)]
        return out

    def paper(self, claim):
        if claim.paper.get("fig3b_row"):
            w = float(claim.params["w_over_d"])
            for r in reference.load()["fig3b_sigmoid_in_ln_g"]["rows"]:
                if math.isclose(r["w_over_d"], w, rel_tol=1e-9):
                    return {
                        "value": r["g_centre"],
                        "s": r["s"],
                        "kind": "value",
                        "text": f"{sci(r['g_centre'])} (Fig. 3b; width s = {r['s']:g} in ln g)",
                    }
            raise ClaimsError(f"the paper's Fig. 3b has no fit at w/d = {w:g}")
        return _literal_paper(claim.paper)

    def cell(self, h):
        if "g_c" not in h:
            return f"no fit: {h['reason']}"
        return f"{sci(h['g_c'])} {interval(h['low'], h['high'], sci)}"

    def compare(self, h, p):
        if "g_c" not in h or "value" not in p:
            return {"text": ""}
        z = (math.log(p["value"]) - h["ln_g_c"]) / h["ln_g_c_se"]
        text = f"The paper's g_c lies {abs(z):.1f} standard errors (in ln g) {'above' if z > 0 else 'below'} hopper's"
        out = {"z_ln_g": z}
        if "s" in p:
            zs = (h["s"] - p["s"]) / h["s_se"]
            out["z_s"] = zs
            text += f"; hopper's width s = {h['s']:.2f} ± {num(h['s_se'])} against the paper's {p['s']:g} ({abs(zs):.1f} standard errors)"
        out["text"] = text + "."
        return out

    def method(self, h, claim):
        w = wd(h["w_over_d"])
        if "g_c" not in h:
            return f"At w/d = {w} the sigmoid in ln g cannot be fitted: {h['reason']}."
        return (
            f"P_clog at w/d = {w} at each of {h['n_points']} values of g ({h['trials']} decided trials, "
            f"RK4 and implicit archives joined), fitted by P = 1/(1 + exp((ln g − ln g_c)/s)) as the paper's "
            f"Fig. 3b; interval exp(ln g_c ± {_z_sig():.2f} standard errors). Hopper: g_c = {sci(h['g_c'], 3)}, "
            f"s = {h['s']:.2f} ± {num(h['s_se'])}, deviance {h['deviance']:.1f} on {h['dof']} degrees of freedom."
        )


class PClog(Statistic):
    """P_clog of one condition with its Wilson 95 % interval.

    params: w_over_d, g. paper: literal {text, value}.
    """

    params = ("w_over_d", "g")

    def compute(self, data, claim, campaigns):
        c = data.condition(float(claim.params["w_over_d"]), float(claim.params["g"]))
        return {
            "w_over_d": c.w_over_d,
            "g": c.g,
            "clogged": c.clogged,
            "decided": c.clogged + c.drained,
            "p_clog": c.p_clog,
            "low": c.p_low,
            "high": c.p_high,
            "conditions": [[c.w_over_d, c.g]],
        }

    def cell(self, h):
        return f"{num(h['p_clog'], 3)} ({h['clogged']} of {h['decided']}) {interval(h['low'], h['high'], lambda v: num(v, 3))}"

    def compare(self, h, p):
        if "value" not in p:
            return {"text": ""}
        inside = h["low"] <= p["value"] <= h["high"]
        return {
            "inside": inside,
            "text": f"The paper's {num(p['value'], 3)} lies {'inside' if inside else 'outside'} hopper's 95 % Wilson interval.",
        }

    def method(self, h, claim):
        return (
            f"P_clog = clogged / (clogged + drained) at w/d = {wd(h['w_over_d'])}, g = {g_text(h['g'])}, with the "
            f"Wilson score interval at 95 %: {h['clogged']} of {h['decided']} decided trials clog."
        )


class Gompertz(Statistic):
    """The censored Gompertz fit (h0, b) of one condition, and the likelihood-ratio
    test of the paper's (h0, b) against it.

    params: w_over_d, g. paper: {fig5 = true}, the paper's Fig. 5 fit at this w/d.
    """

    params = ("w_over_d", "g")

    def compute(self, data, claim, campaigns):
        w, g = float(claim.params["w_over_d"]), float(claim.params["g"])
        c = data.condition(w, g)
        fit = data.gompertz(w, g)
        out: dict[str, Any] = {
            "w_over_d": c.w_over_d,
            "g": c.g,
            "n0": data.n0,
            "trials": c.trials,
            "clogged": c.clogged,
            "conditions": [[c.w_over_d, c.g]],
        }
        if fit is None:
            out["reason"] = next(r.reason for r in data.analysis.gompertz if (r.w_over_d, r.g) == (c.w_over_d, c.g))
            return out
        out.update(
            h0=fit.h0, h0_low=fit.h0_ci[0], h0_high=fit.h0_ci[1], b=fit.b, b_low=fit.b_ci[0], b_high=fit.b_ci[1], level=fit.level
        )
        if claim.paper.get("fig5"):
            r = _fig5_row(w)
            n, clogged, _ = data.sample(w, g)
            out["lr_deviance"], out["lr_p"] = likelihood_ratio_test(fit, n, clogged, r["h0"], r["b"])
        return out

    def paper(self, claim):
        if claim.paper.get("fig5"):
            r = _fig5_row(float(claim.params["w_over_d"]))
            return {
                "h0": r["h0"],
                "h0_err": r["h0_err"],
                "b": r["b"],
                "b_err": r["b_err"],
                "trials": r["trials"],
                "text": f"h0 = {num(r['h0'])} ± {num(r['h0_err'], 1)}, b = {num(r['b'])} ± {num(r['b_err'], 1)} "
                f"({r['trials']} trials)",
            }
        return _literal_paper(claim.paper)

    def cell(self, h):
        if "h0" not in h:
            return f"no fit: {h['reason']}"
        text = f"h0 = {num(h['h0'])} {interval(h['h0_low'], h['h0_high'])}, b = {num(h['b'])} {interval(h['b_low'], h['b_high'])}"
        if "lr_p" in h:
            text += f"; the paper's (h0, b): p = {num(h['lr_p'])}"
        return text

    def compare(self, h, p):
        if "h0" not in h or "h0" not in p:
            return {"text": ""}
        h0_in = h["h0_low"] <= p["h0"] <= h["h0_high"]
        b_in = h["b_low"] <= p["b"] <= h["b_high"]
        verdict = "consistent with" if h["lr_p"] >= 0.05 else "rejected by"
        return {
            "h0_inside": h0_in,
            "b_inside": b_in,
            "text": f"The paper's h0 lies {'inside' if h0_in else 'outside'} hopper's interval and its b "
            f"{'inside' if b_in else 'outside'}; the pair is {verdict} hopper's trials "
            f"(deviance {h['lr_deviance']:.1f}, p = {num(h['lr_p'])}).",
        }

    def method(self, h, claim):
        if "h0" not in h:
            return f"No Gompertz fit at w/d = {wd(h['w_over_d'])}: {h['reason']}."
        lr = (
            (
                " The paper's pair is tested against hopper's trials by the likelihood ratio: deviance "
                "D = 2 [l(fit) − l(paper's h0, b)], p = P(χ²₂ ≥ D) (Wilks)."
            )
            if "lr_p" in h
            else ""
        )
        return (
            f"The number of particles out at the clog, n = N0 − N, of the {h['trials']} trials at "
            f"w/d = {wd(h['w_over_d'])}, g = {g_text(h['g'])} ({h['clogged']} clogs; drained trials censored "
            f"at N0 = {h['n0']}) fitted by the Gompertz distribution, hazard h(N) = h0 e^(−b N) (paper Eqs. 4–7), "
            f"by censored maximum likelihood, with {pct(h['level'])} profile-likelihood intervals." + lr
        )


class GompertzKS(Statistic):
    """The Kolmogorov-Smirnov test of the Gompertz fits at several w/d, p by parametric bootstrap.

    params: w_over_d (list), g, n_boot, seed (w/d number i draws from the i-th child
    of numpy.random.SeedSequence(seed)). paper: {ks_quoted = true} (the paper's
    KS numbers for its > 1000-trial fits) or literal.
    """

    params = ("w_over_d", "g", "n_boot", "seed")

    def compute(self, data, claim, campaigns):
        ws, g = [float(w) for w in claim.params["w_over_d"]], float(claim.params["g"])
        children = np.random.SeedSequence(int(claim.params["seed"])).spawn(len(ws))
        rows = []
        for w, child in zip(ws, children):
            fit = data.gompertz(w, g)
            if fit is None:
                raise ClaimsError(f"claim {claim.id}: no Gompertz fit at w/d = {w:g}, g = {g:g}")
            n, clogged, limit = data.sample(w, g)
            fit = ks_bootstrap(fit, n, clogged, limit, int(claim.params["n_boot"]), np.random.default_rng(child))
            rows.append({"w_over_d": w, "ks_d": fit.ks_d, "ks_p": fit.ks_p, "trials": fit.n_trials})
        return {"g": g, "n_boot": int(claim.params["n_boot"]), "rows": rows, "conditions": [[w, g] for w in ws]}

    def paper(self, claim):
        if claim.paper.get("ks_quoted"):
            q = reference.load()["ks_quoted"]["simulation_over_1000_trials"]
            return {
                "p_range": q["P_range"],
                "d_max": q["D_max"],
                "text": f"P = {q['P_range'][0]:g}–{q['P_range'][1]:g}, D < {q['D_max']:g} (fits of > 1000 trials)",
            }
        return _literal_paper(claim.paper)

    def cell(self, h):
        return f"p = {_list([num(r['ks_p']) for r in h['rows']])} at w/d = " + _list([_w(r) for r in h["rows"]])

    def compare(self, h, p):
        low = [r for r in h["rows"] if r["ks_p"] < 0.05]
        if not low:
            return {
                "rejected": [],
                "text": "No p is below 0.05: the Gompertz form is rejected at none of the w/d, as in the paper.",
            }
        return {
            "rejected": [r["w_over_d"] for r in low],
            "text": f"p < 0.05 at w/d = {', '.join(_w(r) for r in low)}: the Gompertz form is rejected there.",
        }

    def method(self, h, claim):
        return (
            f"The Kolmogorov–Smirnov distance D between the Kaplan–Meier estimate of the distribution of n at "
            f"the clog and the fitted Gompertz distribution, at g = {g_text(h['g'])}; since the parameters were "
            f"fitted to the same data, p comes from a parametric bootstrap ({h['n_boot']} replicates, each "
            f"drawn from the fit with the same censoring and refitted). Hopper: D = "
            f"{_list([num(r['ks_d']) for r in h['rows']])}."
        )


class NLeftAtClog(Statistic):
    """The mean number of particles left in the hopper at a clog, at several w/d.

    params: w_over_d (list), g. paper: {fig5 = true}: the mean the paper's Fig. 5
    fits predict (`mean_n_left_given_clog`).
    """

    params = ("w_over_d", "g")

    def compute(self, data, claim, campaigns):
        ws, g = [float(w) for w in claim.params["w_over_d"]], float(claim.params["g"])
        rows = []
        for w in ws:
            c = data.condition(w, g)
            left = data.analysis.n_left_at_clog[c.key].astype(float)
            rows.append(
                {
                    "w_over_d": w,
                    "mean": float(left.mean()) if left.size else math.nan,
                    "se": float(left.std(ddof=1) / math.sqrt(left.size)) if left.size > 1 else math.nan,
                    "clogs": int(left.size),
                }
            )
        return {"g": g, "n0": data.n0, "rows": rows, "conditions": [[w, g] for w in ws]}

    def paper(self, claim):
        if claim.paper.get("fig5"):
            ws, g = [float(w) for w in claim.params["w_over_d"]], float(claim.params["g"])
            n0 = reference.load()["fig5_gompertz"]["n_particles"]
            means = [mean_n_left_given_clog(reference.fig5_gompertz_fit(w, g, n0)) for w in ws]
            return {"means": means, "text": f"{_list([f'{m:.0f}' for m in means])} (the mean of its Fig. 5 fits)"}
        return _literal_paper(claim.paper)

    def cell(self, h):
        return _list([f"{r['mean']:.0f} ± {r['se']:.0f}" for r in h["rows"]]) + " at w/d = " + _list([_w(r) for r in h["rows"]])

    def compare(self, h, p):
        if "means" not in p:
            return {"text": ""}
        z = [(r["mean"] - m) / r["se"] for r, m in zip(h["rows"], p["means"])]
        return {
            "z": z,
            "text": f"Hopper − paper, in standard errors of hopper's mean: {_list([_minus(f'{v:+.1f}') for v in z])}.",
        }

    def method(self, h, claim):
        return (
            f"N = N0 − n at each clog (N0 = {h['n0']}, g = {g_text(h['g'])}): the mean over the clogs, ± its "
            f"standard error ({_list([str(r['clogs']) for r in h['rows']])} clogs), against the mean the paper's "
            "Gompertz fits give, E[N | clog] = Σ_N N P(N) / P_clog (the distribution its Fig. 5b draws)."
        )


class GompertzBZero(Statistic):
    """Whether Gompertz b's interval holds 0 at each condition of the given g.

    params: g (list), min_clogs (conditions with fewer clogs are left out). paper: literal.
    """

    params = ("g", "min_clogs")

    def compute(self, data, claim, campaigns):
        gs = [float(g) for g in claim.params["g"]]
        rows = []
        for r in data.analysis.gompertz:
            if r.fit is None or not any(math.isclose(r.g, g, rel_tol=1e-9) for g in gs):
                continue
            if r.fit.n_clogged < int(claim.params["min_clogs"]):
                continue
            f = r.fit
            rows.append(
                {
                    "w_over_d": r.w_over_d,
                    "g": r.g,
                    "b": f.b,
                    "b_low": f.b_ci[0],
                    "b_high": f.b_ci[1],
                    "clogs": f.n_clogged,
                    "holds_zero": bool(f.b_ci[0] <= 0 <= f.b_ci[1]),
                }
            )
        rows.sort(key=lambda x: (x["w_over_d"], -x["g"]))
        return {
            "g": gs,
            "min_clogs": int(claim.params["min_clogs"]),
            "level": GOMPERTZ_LEVEL,
            "rows": rows,
            "conditions": [[r["w_over_d"], r["g"]] for r in rows],
        }

    def cell(self, h):
        n_zero = sum(r["holds_zero"] for r in h["rows"])
        text = f"0 inside b's interval at {n_zero} of {len(h['rows'])} conditions"
        for sign, name in ((-1, "b < 0"), (1, "b > 0")):
            at: dict[float, list[str]] = {}
            for r in h["rows"]:
                if not r["holds_zero"] and (r["b"] > 0) == (sign > 0):
                    at.setdefault(r["w_over_d"], []).append(g_text(r["g"]))
            if at:
                text += f"; {name} at w/d " + ", ".join(f"{wd(w)} ({', '.join(gs)})" for w, gs in at.items())
        return text

    def compare(self, h, p):
        out = [r for r in h["rows"] if not r["holds_zero"]]
        if not out:
            return {"text": "b holds 0 everywhere, as the paper says."}
        return {
            "text": "Where it does not: "
            + "; ".join(
                f"w/d = {wd(r['w_over_d'])}, g = {g_text(r['g'])}: b = {num(r['b'])} {interval(r['b_low'], r['b_high'])} "
                f"({r['clogs']} clogs)"
                for r in out
            )
            + "."
        }

    def method(self, h, claim):
        return (
            f"The Gompertz b with its {pct(h['level'])} profile-likelihood interval at every condition at "
            f"g = {', '.join(g_text(g) for g in h['g'])} with at least {h['min_clogs']} clogs; b > 0 is a hazard "
            "that grows as the hopper drains, b < 0 one that falls."
        )


class ArchMean(Statistic):
    """The mean arch size over every clog with w/d in [w_min, w_max] (all g, or those given).

    params: w_min, w_max; optional g (list). paper: {arch_plateau = true} (the
    paper's plateau of 3) or literal {text, value}.
    """

    params = ("w_min", "w_max")
    optional = ("g",)

    def compute(self, data, claim, campaigns):
        lo, hi = float(claim.params["w_min"]), float(claim.params["w_max"])
        gs = [float(g) for g in claim.params.get("g", [])]
        t = data.table
        sel = (t["outcome"] == "clogged") & (t["arch_size"] > 0) & (t["w_over_d"] >= lo - 1e-9) & (t["w_over_d"] <= hi + 1e-9)
        if gs:
            sel &= np.isin(t["g"], [_key(g) for g in gs])
        if not sel.any():
            raise ClaimsError(f"claim {claim.id}: no arches with {lo:g} <= w/d <= {hi:g}")
        sizes, g_of = t["arch_size"][sel].astype(float), t["g"][sel]
        by_g = []
        for g in sorted(set(g_of.tolist()), reverse=True):
            s = sizes[g_of == g]
            by_g.append(
                {
                    "g": g,
                    "mean": float(s.mean()),
                    "se": float(s.std(ddof=1) / math.sqrt(s.size)) if s.size > 1 else math.nan,
                    "arches": int(s.size),
                }
            )
        conds = sorted({(w, g) for w, g in zip(t["w_over_d"][sel].tolist(), g_of.tolist())})
        return {
            "w_min": lo,
            "w_max": hi,
            "mean": float(sizes.mean()),
            "se": float(sizes.std(ddof=1) / math.sqrt(sizes.size)),
            "arches": int(sizes.size),
            "by_g": by_g,
            "conditions": [list(c) for c in conds],
        }

    def paper(self, claim):
        if claim.paper.get("arch_plateau"):
            ref = reference.load()["arch_plateau"]
            lo, hi = ref["w_over_d_range"]
            return {
                "value": float(ref["mean_arch_size"]),
                "kind": "value",
                "text": f"{ref['mean_arch_size']} (a plateau for {wd(lo)} ≲ w/d ≲ {wd(hi)}, any g)",
            }
        return _literal_paper(claim.paper)

    def cell(self, h):
        return f"{h['mean']:.2f} ± {num(h['se'])} ({h['arches']} arches)"

    def compare(self, h, p):
        if "value" not in p:
            return {"text": ""}
        z = (h["mean"] - p["value"]) / h["se"]
        return {"z": z, "text": f"Hopper − paper = {signed(h['mean'] - p['value'])} ({abs(z):.1f} standard errors)."}

    def method(self, h, claim):
        per_g = "; ".join(f"{r['mean']:.2f} ± {num(r['se'])} at g = {g_text(r['g'])} ({r['arches']})" for r in h["by_g"])
        return (
            f"The number of particles in the clogging arch, averaged over every clog with "
            f"{wd(h['w_min'])} ≤ w/d ≤ {wd(h['w_max'])} (± the standard error of the mean). By g: {per_g}."
        )


class CentreDifference(Statistic):
    """The difference of two campaigns' sigmoid centres in w/d at each g (e.g. 800 - 200 particles).

    params: g (list), minus (the other campaign's name). paper: literal {text, value,
    kind = "upper bound"} or text only.
    """

    params = ("g", "minus")

    def check(self, claim, campaigns, where):
        super().check(claim, campaigns, where)
        if claim.params["minus"] not in campaigns:
            raise ClaimsError(f"{where}: no campaign {claim.params['minus']!r}")

    def compute(self, data, claim, campaigns):
        other = campaigns[claim.params["minus"]]
        rows = []
        for g in [float(g) for g in claim.params["g"]]:
            a, b = data.sigmoid_w(g).fit, other.sigmoid_w(g).fit
            if a is None or b is None:
                raise ClaimsError(f"claim {claim.id}: no sigmoid fit at g = {g:g} in {'one' if a or b else 'either'} campaign")
            rows.append(
                {
                    "g": g,
                    "centre": a.a,
                    "centre_se": a.a_se,
                    "other": b.a,
                    "other_se": b.a_se,
                    "difference": a.a - b.a,
                    "se": math.hypot(a.a_se, b.a_se),
                }
            )
        conds = [[c.w_over_d, c.g] for r in rows for c in data.conditions_at_g(r["g"])]
        other_conds = [[c.w_over_d, c.g] for r in rows for c in other.conditions_at_g(r["g"])]
        return {
            "minus": claim.params["minus"],
            "n0": data.n0,
            "n0_other": other.n0,
            "rows": rows,
            "conditions": conds,
            "archives_other": other.archives_with([tuple(c) for c in other_conds]),
        }

    def cell(self, h):
        return ", ".join(f"{signed(r['difference'])} ± {num(r['se'])} ({g_text(r['g'])})" for r in h["rows"])

    def compare(self, h, p):
        if p.get("kind") != "upper bound":
            return {"text": ""}
        z = [(r["difference"] - p["value"]) / r["se"] for r in h["rows"]]
        above = [(r, v) for r, v in zip(h["rows"], z) if r["difference"] > p["value"]]
        if not above:
            return {"z": z, "text": f"Within the paper's {p['value']:g} at every g."}
        return {
            "z": z,
            "text": f"Above the paper's {p['value']:g} at g = "
            + ", ".join(f"{g_text(r['g'])} (by {v:.1f} standard errors)" for r, v in above)
            + ".",
        }

    def method(self, h, claim):
        return (
            f"The sigmoid centres in w/d at each g of this campaign ({h['n0']} particles) minus those of "
            f"`{h['minus']}` ({h['n0_other']} particles), errors added in quadrature: "
            + "; ".join(f"g = {g_text(r['g'])}: {fixed(r['centre'])} − {fixed(r['other'])}" for r in h["rows"])
            + "."
        )


class CentreSteps(Statistic):
    """The steps of the sigmoid centre in w/d between consecutive g, and whether the last
    step is smaller than the one before (the centre levelling off toward the hard-particle limit).

    params: g (list, in the order of the steps). paper: literal text.
    """

    params = ("g",)

    def compute(self, data, claim, campaigns):
        gs = [float(g) for g in claim.params["g"]]
        if len(gs) < 3:
            raise ClaimsError(f"claim {claim.id}: needs at least three g")
        fits = [data.sigmoid_w(g).fit for g in gs]
        if any(f is None for f in fits):
            raise ClaimsError(f"claim {claim.id}: a g without a sigmoid fit")
        c, se = [f.a for f in fits], [f.a_se for f in fits]
        steps = [
            {"from": gs[i], "to": gs[i + 1], "step": c[i + 1] - c[i], "se": math.hypot(se[i], se[i + 1])}
            for i in range(len(gs) - 1)
        ]
        # last step minus the one before: c3 - 2 c2 + c1, the shared centre's error counted twice
        curv = c[-1] - 2 * c[-2] + c[-3]
        curv_se = math.sqrt(se[-1] ** 2 + 4 * se[-2] ** 2 + se[-3] ** 2)
        return {
            "g": gs,
            "centres": c,
            "centres_se": se,
            "steps": steps,
            "last_minus_previous": curv,
            "last_minus_previous_se": curv_se,
            "z": curv / curv_se,
            "conditions": [[x.w_over_d, x.g] for g in gs for x in data.conditions_at_g(g)],
        }

    def cell(self, h):
        return (
            ", ".join(signed(s["step"]) for s in h["steps"])
            + f"; last − previous = {signed(h['last_minus_previous'])} ± {num(h['last_minus_previous_se'])}"
        )

    def compare(self, h, p):
        z = h["z"]
        return {
            "text": f"The last step is {'smaller' if z < 0 else 'larger'} than the one before by {abs(z):.1f} standard errors."
        }

    def method(self, h, claim):
        return (
            "The sigmoid centre in w/d at g = "
            + ", ".join(g_text(g) for g in h["g"])
            + " ("
            + ", ".join(f"{fixed(a)} ± {num(e)}" for a, e in zip(h["centres"], h["centres_se"]))
            + "), and its steps from one g to the next (errors in quadrature; the difference of the last two "
            "steps counts the shared centre's error twice)."
        )


STATISTICS: dict[str, Statistic] = {
    "sigmoid_centre_w": SigmoidCentreW(),
    "sigmoid_centre_g": SigmoidCentreG(),
    "p_clog": PClog(),
    "gompertz": Gompertz(),
    "gompertz_ks": GompertzKS(),
    "n_left_at_clog": NLeftAtClog(),
    "gompertz_b_zero": GompertzBZero(),
    "arch_mean": ArchMean(),
    "centre_difference": CentreDifference(),
    "centre_steps": CentreSteps(),
}
"""Every statistic a claim can name."""


# -- computing and rendering ----------------------------------------------------------


@dataclass
class ClaimResult:
    spec: ClaimSpec
    label: str
    """The campaign's label."""
    archives: list[str]
    paper: dict[str, Any]
    hopper: dict[str, Any]
    comparison: dict[str, Any]
    compared: list[dict[str, Any]] = field(default_factory=list)
    """The same statistic on the spec's `compare` campaigns: {campaign, label, hopper, cell}."""

    @property
    def figure(self) -> str:
        return f"{FIGURE_DIR}/{self.spec.id}.png"


def compute_claims(spec: Spec) -> tuple[list[ClaimResult], Campaigns]:
    """Evaluate every claim of the spec; returns the results and the loaded campaigns
    (the figures draw from them)."""
    campaigns = Campaigns(spec)
    results = []
    for claim in spec.claims:
        stat = STATISTICS[claim.statistic]
        data = campaigns[claim.campaign]
        hopper = stat.compute(data, claim, campaigns)
        archives = data.archives_with([tuple(c) for c in hopper["conditions"]]) + hopper.get("archives_other", [])
        paper = stat.paper(claim)
        compared = []
        for name in claim.compare:
            h = stat.compute(campaigns[name], claim, campaigns)
            compared.append({"campaign": name, "label": spec.campaigns[name].label, "hopper": h, "cell": stat.cell(h)})
        results.append(
            ClaimResult(
                spec=claim,
                label=spec.campaigns[claim.campaign].label,
                archives=archives,
                paper=paper,
                hopper=hopper,
                comparison=stat.compare(hopper, paper),
                compared=compared,
            )
        )
    return results, campaigns


def _cell(text: str) -> str:
    return text.replace("|", "\\|").replace("\n", " ")


def _archive_cell(r: ClaimResult, spec: Spec) -> str:
    if len(r.archives) <= 3:
        return ", ".join(f"`{a.split('/')[-1]}`" for a in r.archives)
    return f"[`{r.spec.campaign}`](#campaigns): {len(r.archives)} archives"


def _paragraph(r: ClaimResult) -> str:
    stat = STATISTICS[r.spec.statistic]
    parts = [stat.method(r.hopper, r.spec), f"The paper: {r.paper['text']}."]
    if r.comparison.get("text"):
        parts.append(r.comparison["text"])
    for c in r.compared:
        parts.append(f"The same with {c['label']} (`{c['campaign']}`): {c['cell']}.")
    if r.spec.note:
        parts.append(" ".join(r.spec.note.split()))
    return " ".join(parts)


def claim_sections(results: list[ClaimResult], spec: Spec) -> list[tuple[str, str]]:
    """(table row, section) of every claim, in order."""
    out = []
    for i, r in enumerate(results, 1):
        row = (
            f"| [{i}. {_cell(r.spec.claim)}](#{r.spec.id}) | {_cell(r.paper['text'])} | "
            f"{_cell(STATISTICS[r.spec.statistic].cell(r.hopper))} | {_archive_cell(r, spec)} | "
            f"[{r.spec.id}.png]({r.figure}) |"
        )
        section = (
            f'<a id="{r.spec.id}"></a>\n### {i}. {r.spec.claim}\n\n'
            f"Campaign: {r.label} (`{r.spec.campaign}`).\n\n{_paragraph(r)}\n\n"
            f"![{r.spec.claim}]({r.figure})\n"
        )
        out.append((row, section))
    return out


def digest(row: str, section: str) -> str:
    """sha256 (16 hex digits) of a claim's row and section: its figure carries it."""
    return hashlib.sha256((row + "\n" + section).encode()).hexdigest()[:16]


def spec_name(spec: Spec) -> str:
    """The spec as the page names it: its folder and file name (archive/claims.toml)."""
    return f"{spec.path.resolve().parent.name}/{spec.path.name}"


def render_markdown(results: list[ClaimResult], spec: Spec) -> str:
    """The page: title, intro, the table of claims, the campaigns, one section per claim."""
    sections = claim_sections(results, spec)
    lines = [
        f"# {spec.title}",
        "",
        f"<!-- Generated by `hopper claims` from {spec_name(spec)}: edit that file and rerun the command, not this page. -->",
        "",
    ]
    if spec.intro:
        lines += [spec.intro.strip(), ""]
    lines += ["| claim | paper | hopper | archive | figure |", "| --- | --- | --- | --- | --- |"]
    lines += [row for row, _ in sections]
    lines += [
        "",
        f"Intervals: sigmoid centres ± {_z_sig():.2f} standard errors ({pct(SIGMOID_LEVEL)}); "
        f"Gompertz parameters {pct(GOMPERTZ_LEVEL)} profile likelihood; P_clog Wilson 95 %. "
        "p for the paper's Gompertz pair: likelihood-ratio test against hopper's trials.",
        "",
    ]
    lines += ['<a id="campaigns"></a>', "## Campaigns", "", "| campaign | what | archives |", "| --- | --- | --- |"]
    for c in spec.campaigns.values():
        lines.append(f"| `{c.name}` | {_cell(c.label)} | {', '.join(f'`{a}`' for a in c.archives)} |")
    lines += ["", "## The claims", ""]
    for _, section in sections:
        lines += [section]
    return "\n".join(lines).rstrip() + "\n"


def _jsonable(v):
    if isinstance(v, float):
        return v if math.isfinite(v) else None
    if isinstance(v, dict):
        return {k: _jsonable(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_jsonable(x) for x in v]
    if isinstance(v, np.generic):
        return _jsonable(v.item())
    return v


def to_records(results: list[ClaimResult], spec: Spec) -> dict[str, Any]:
    """claims.json: every claim's numbers, its row's digest and its figure."""
    sections = claim_sections(results, spec)
    claims = []
    for r, (row, section) in zip(results, sections):
        claims.append(
            {
                "id": r.spec.id,
                "claim": r.spec.claim,
                "statistic": r.spec.statistic,
                "campaign": r.spec.campaign,
                "params": r.spec.params,
                "archives": r.archives,
                "paper": r.paper,
                "hopper": r.hopper,
                "comparison": r.comparison,
                "compared": r.compared,
                "figure": r.figure,
                "digest": digest(row, section),
            }
        )
    return _jsonable({"generated_by": "hopper claims", "spec": spec_name(spec), "claims": claims})


def write_claims(spec_path: str | os.PathLike, out_dir: str | os.PathLike) -> list[Path]:
    """Compute every claim and write OUT/reproduction.md, OUT/claims.json and
    OUT/figures/claims/<id>.png (PNGs there that no claim names are removed).
    Returns the paths written."""
    from hopper.analysis import claims_figures  # matplotlib only when drawing

    spec = load_spec(spec_path)
    out = Path(out_dir)
    results, campaigns = compute_claims(spec)
    page = render_markdown(results, spec)
    records = to_records(results, spec)
    fig_dir = out / FIGURE_DIR
    fig_dir.mkdir(parents=True, exist_ok=True)
    written = []
    for r, rec in zip(results, records["claims"]):
        path = out / r.figure
        claims_figures.draw(r, campaigns, path, f"hopper claim {r.spec.id} {rec['digest']}")
        written.append(path)
    keep = {p.resolve() for p in written}
    for stale in fig_dir.glob("*.png"):
        if stale.resolve() not in keep:
            stale.unlink()
    for name, text in (("reproduction.md", page), ("claims.json", json.dumps(records, indent=1, ensure_ascii=False) + "\n")):
        path = out / name
        tmp = path.with_suffix(path.suffix + ".tmp")
        tmp.write_text(text, encoding="utf-8")
        os.replace(tmp, path)
        written.append(path)
    return written


def figure_digest(path: str | os.PathLike) -> str | None:
    """The 'hopper claim <id> <digest>' text a claims figure carries (None if none)."""
    from PIL import Image  # a matplotlib dependency

    with Image.open(path) as im:
        return im.text.get(DIGEST_KEY) if hasattr(im, "text") else None


def _close(a, b, rel: float = 1e-6) -> bool:
    """JSON values equal, floats to a relative tolerance (the last bits of a fit may
    differ between numpy builds; the page rounds far above them)."""
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(_close(a[k], b[k], rel) for k in a)
    if isinstance(a, list) and isinstance(b, list):
        return len(a) == len(b) and all(_close(x, y, rel) for x, y in zip(a, b))
    if isinstance(a, bool) or isinstance(b, bool):
        return a is b
    if isinstance(a, (int, float)) and isinstance(b, (int, float)):
        return math.isclose(a, b, rel_tol=rel, abs_tol=1e-300)
    return a == b


def check_claims(spec_path: str | os.PathLike, out_dir: str | os.PathLike) -> list[str]:
    """Recompute every claim and compare with OUT/reproduction.md, OUT/claims.json and
    the figures; returns one line per disagreement (empty: all agree)."""
    spec = load_spec(spec_path)
    out = Path(out_dir)
    results, _ = compute_claims(spec)
    problems = []
    page_path, json_path = out / "reproduction.md", out / "claims.json"
    expected = render_markdown(results, spec)
    if not page_path.is_file():
        problems.append(f"{page_path} is missing")
    else:
        have = page_path.read_text(encoding="utf-8")
        if have != expected:
            old, new = have.splitlines(), expected.splitlines()
            k = next((i for i, (a, b) in enumerate(zip(old, new)) if a != b), min(len(old), len(new)))
            problems.append(
                f"{page_path} line {k + 1} differs from the archives: "
                f"has {old[k] if k < len(old) else '(end)'!r}, recomputed {new[k] if k < len(new) else '(end)'!r}"
            )
    records = to_records(results, spec)
    if not json_path.is_file():
        problems.append(f"{json_path} is missing")
    else:
        have_records = json.loads(json_path.read_text(encoding="utf-8"))
        have_claims = {c["id"]: c for c in have_records.get("claims", [])}
        for c in records["claims"]:
            if c["id"] not in have_claims:
                problems.append(f"{json_path} lacks claim {c['id']}")
                continue
            for k, v in c.items():
                if not _close(have_claims[c["id"]].get(k), v):
                    problems.append(f"{json_path}: claim {c['id']}'s {k} differs from the archives")
        for extra in sorted(set(have_claims) - {c["id"] for c in records["claims"]}):
            problems.append(f"{json_path} has claim {extra}, which the spec does not")
    for c in records["claims"]:
        path = out / c["figure"]
        want = f"hopper claim {c['id']} {c['digest']}"
        if not path.is_file():
            problems.append(f"{path} is missing")
        elif figure_digest(path) != want:
            problems.append(
                f"{path} was drawn from other numbers than the page's (digest {figure_digest(path)!r}, want {want!r})"
            )
    return problems
