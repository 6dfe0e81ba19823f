"""The simulation figures of Tao, Wilson & Weeks, PRE 104, 044909 (2021), from archives.

Figures 3a, 3b, 4a, 4b, 5a, 5b, 6a, 6b, 7a, 7b and 9a, each written as PNG and
PDF; a figure the data cannot support (e.g. Fig. 3a with one w/d per g) is
skipped with the reason.  With ``paper=True`` the numbers the paper quotes
(hopper/data/paper_reference.json) are overlaid.  Matplotlib, Agg backend.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402
from matplotlib.legend import Legend  # noqa: E402
from matplotlib.lines import Line2D  # noqa: E402
from matplotlib.ticker import FormatStrFormatter, LogLocator, NullFormatter  # noqa: E402

from hopper.analysis import reference  # noqa: E402
from hopper.analysis.gompertz import GompertzFit  # noqa: E402
from hopper.analysis.softness import hertz_delta_over_d, simulation_delta_over_d  # noqa: E402
from hopper.analysis.stats import sigmoid  # noqa: E402
from hopper.analysis.tables import HAZARD_WIDTH, Analysis, AnalysisError, Condition  # noqa: E402

MARKERS = "osD^v<>pP*Xh"
W_LABEL = "exit width $w/d$ (mean diameters)"
G_LABEL = "driving force $g/F_0$ (dimensionless)"
SOFT_LABEL = r"softness $\delta/d$ (dimensionless)"
N_LABEL = "particles left in the hopper $N$"
PAPER_STYLE = {"color": "0.35", "ls": "--", "lw": 1.0}
WILSON_BARS = "bars: 95% Wilson intervals"
FIT_SE_BARS = "bars: ± 1 standard error of the fit"
LEGEND_ROWS = 14
"""Entries per legend column: more go in further columns (the legend stays within the axes' height)."""


class _Styles:
    """One colour and marker per g and per w/d, the same in every figure."""

    def __init__(self, analysis: Analysis):
        self.gs = sorted({c.g for c in analysis.conditions})
        self.ws = sorted({c.w_over_d for c in analysis.conditions})

    @staticmethod
    def _pick(values: list[float], v: float, cmap: str, log: bool) -> tuple:
        if len(values) == 1:
            frac = 0.3
        else:
            f = np.log if log else (lambda x: x)
            frac = 0.9 * (f(v) - f(values[0])) / (f(values[-1]) - f(values[0]))
        return plt.get_cmap(cmap)(frac)

    def g(self, g: float) -> dict:
        i = self.gs.index(g)
        return {"color": self._pick(self.gs, g, "plasma", True), "marker": MARKERS[i % len(MARKERS)]}

    def w(self, w: float) -> dict:
        i = self.ws.index(w)
        return {"color": self._pick(self.ws, w, "viridis", False), "marker": MARKERS[i % len(MARKERS)]}


def _figure() -> tuple[Figure, plt.Axes]:
    fig, ax = plt.subplots(figsize=(6.4, 4.0), dpi=150)
    return fig, ax


def _legend(
    ax: plt.Axes, title: str | None, extra: list | None = None, loc: str = "upper left", anchor: tuple[float, float] = (1.02, 1.0)
) -> Legend:
    """Legend outside the axes, on the right, so it never hides data, in columns
    of at most LEGEND_ROWS entries; `extra` handles (labelled artists that are
    not drawn, e.g. what the symbols mean) come after the axes' own.
    :func:`_finish` widens the figure so that it never squeezes the axes."""
    handles, labels = ax.get_legend_handles_labels()
    handles += list(extra or [])
    labels += [h.get_label() for h in extra or []]
    return ax.legend(
        handles,
        labels,
        title=title,
        fontsize=7,
        title_fontsize=8,
        frameon=False,
        loc=loc,
        ncol=max(1, math.ceil(len(handles) / LEGEND_ROWS)),
        bbox_to_anchor=anchor,
        borderaxespad=0.0,
    )


def _key(label: str, **style) -> Line2D:
    """A legend entry that is not drawn: what a line or symbol style means."""
    return Line2D([], [], label=label, **style)


def _finish(fig: Figure) -> Figure:
    """Tidy the axes (:func:`_tidy`), then widen the figure by the width of the
    legends outside its axes and lay it out, so that the axes keep their size."""
    _tidy(fig)
    fig.draw_without_rendering()
    renderer = fig.canvas.get_renderer()
    overhang = 0.0
    for ax in fig.axes:
        right = ax.get_window_extent(renderer).x1
        for legend in [c for c in ax.get_children() if isinstance(c, Legend)]:
            overhang = max(overhang, legend.get_window_extent(renderer).x1 - right)
    if overhang > 0:
        width, height = fig.get_size_inches()
        fig.set_size_inches(width + overhang / fig.dpi, height)
    fig.tight_layout()
    return fig


def _tidy(fig: Figure) -> Figure:
    """Log axes: no minor tick labels (they collide); where fewer than two
    powers of ten fall inside the range, major ticks at 1, 2 and 5 per decade."""
    for ax in fig.axes:
        for axis, limits in ((ax.xaxis, ax.get_xlim()), (ax.yaxis, ax.get_ylim())):
            if axis.get_scale() != "log":
                continue
            lo, hi = limits
            if math.floor(math.log10(hi)) - math.ceil(math.log10(lo)) < 1:
                axis.set_major_locator(LogLocator(subs=(1.0, 2.0, 5.0)))
                axis.set_major_formatter(FormatStrFormatter("%g"))
            axis.set_minor_formatter(NullFormatter())
    return fig


def _dodge(x: np.ndarray, i: int, n: int, log: bool) -> np.ndarray:
    """Shift series i of n sideways (by up to +-1.5% of the mean x, or a factor
    e^{+-0.1} on a log axis) so coinciding points stay legible."""
    frac = (i - (n - 1) / 2) / ((n - 1) / 2) if n > 1 else 0.0
    return x * math.exp(0.1 * frac) if log else x + 0.015 * frac * np.mean(x)


def _asymmetric(y: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """(2, k) error-bar lengths from interval ends, open ends drawn to the axis edge."""
    y, lo, hi = (np.asarray(v, dtype=float) for v in (y, lo, hi))
    lo = np.where(np.isfinite(lo), lo, y)
    hi = np.where(np.isfinite(hi), hi, y)
    return np.vstack([np.maximum(y - lo, 0), np.maximum(hi - y, 0)])


def _by(conditions: list[Condition], attr: str) -> dict[float, list[Condition]]:
    out: dict[float, list[Condition]] = {}
    for c in conditions:
        out.setdefault(getattr(c, attr), []).append(c)
    return {k: sorted(v, key=lambda c: (c.w_over_d, c.g)) for k, v in sorted(out.items())}


def _g_text(g: float) -> str:
    return f"{g:.2g}"


# -- Fig. 3: P_clog ------------------------------------------------------------------


def fig3a(a: Analysis, st: _Styles, paper: bool) -> Figure | str:
    """P_clog vs w/d at fixed g, Wilson 95% bars, sigmoid fits in w/d."""
    groups = {g: cs for g, cs in _by(a.conditions, "g").items() if len(cs) >= 2}
    if not groups:
        return "needs at least two w/d at one g"
    fits = {r.fixed: r.fit for r in a.sigmoid_w}
    fig, ax = _figure()
    for g, cs in groups.items():
        s = st.g(g)
        x = np.array([c.w_over_d for c in cs])
        p = np.array([c.p_clog for c in cs])
        ax.errorbar(
            x,
            p,
            yerr=_asymmetric(p, [c.p_low for c in cs], [c.p_high for c in cs]),
            ls="none",
            capsize=2,
            ms=5,
            label=_g_text(g),
            **s,
        )
        if fits.get(g) is not None:
            xx = np.linspace(x.min(), x.max(), 200)
            ax.plot(xx, fits[g].predict(xx), color=s["color"], lw=1.2)
    ax.set(xlabel=W_LABEL, ylabel=r"clogging probability $P_\mathrm{clog}$", ylim=(-0.03, 1.03))
    _legend(ax, "$g/F_0$")
    ax.set_title(f"Fig. 3a: lines are sigmoid fits; {WILSON_BARS}", fontsize=9)
    return _finish(fig)


def fig3b(a: Analysis, st: _Styles, paper: bool) -> Figure | str:
    """P_clog vs g at fixed w/d (log g), sigmoid fits in ln g; paper: Fig. 3b's fits."""
    groups = {w: cs for w, cs in _by(a.conditions, "w_over_d").items() if len(cs) >= 2}
    if not groups:
        return "needs at least two g at one w/d"
    fits = {r.fixed: r.fit for r in a.sigmoid_g}
    fig, ax = _figure()
    g_all = np.array([c.g for cs in groups.values() for c in cs])
    gg = np.geomspace(g_all.min(), g_all.max(), 200)
    for w, cs in groups.items():
        s = st.w(w)
        x = np.array([c.g for c in cs])
        p = np.array([c.p_clog for c in cs])
        ax.errorbar(
            x,
            p,
            yerr=_asymmetric(p, [c.p_low for c in cs], [c.p_high for c in cs]),
            ls="none",
            capsize=2,
            ms=5,
            label=f"{w:g}",
            **s,
        )
        if fits.get(w) is not None:
            ax.plot(gg, fits[w].predict(np.log(gg)), color=s["color"], lw=1.2)
    if paper:
        ref = reference.load()["fig3b_sigmoid_in_ln_g"]
        gp = np.geomspace(min(gg[0], 1e-4), max(gg[-1], 3e-2), 200)
        for i, row in enumerate(ref["rows"]):
            ax.plot(
                gp,
                sigmoid(np.log(gp), math.log(row["g_centre"]), row["s"]),
                **PAPER_STYLE,
                label="paper Fig. 3b fits (dashed),\n$N_0$ = 800, labelled by w/d" if i == 0 else None,
            )
            ax.annotate(
                f"{row['w_over_d']:g}",
                (row["g_centre"], 0.5),
                fontsize=6,
                color="0.35",
                xytext=(2, 2),
                textcoords="offset points",
            )
    ax.set_xscale("log")
    ax.set(xlabel=G_LABEL, ylabel=r"clogging probability $P_\mathrm{clog}$", ylim=(-0.03, 1.03))
    _legend(ax, "$w/d$")
    ax.set_title(f"Fig. 3b: lines are sigmoid fits in ln g; {WILSON_BARS}", fontsize=9)
    return _finish(fig)


# -- Fig. 4: sigmoid parameters vs softness -------------------------------------------


def _sigmoid_w_points(a: Analysis, attr: str):
    rows = [r for r in a.sigmoid_w if r.fit is not None]
    x = simulation_delta_over_d([r.fixed for r in rows])
    y = np.array([getattr(r.fit, attr) for r in rows])
    e = np.array([getattr(r.fit, attr + "_se") for r in rows])
    return x, y, e


def fig4a(a: Analysis, st: _Styles, paper: bool) -> Figure | str:
    """Sigmoid centre (w/d at P_clog = 1/2) vs delta/d = 2g/F0; paper: Fig. 3b's
    centres and the experimental centres at their Hertz delta/d."""
    x, y, e = _sigmoid_w_points(a, "a")
    g_rows = [r for r in a.sigmoid_g if r.fit is not None]
    if not x.size and not g_rows:
        return "no sigmoid fit"
    fig, ax = _figure()
    if x.size:
        ax.errorbar(
            x, y, yerr=e, ls="none", marker="o", ms=5, capsize=2, color="C0", label=r"simulation, fits in $w/d$ at fixed $g$"
        )
    if g_rows:
        xc = simulation_delta_over_d([r.centre for r in g_rows])
        xe = simulation_delta_over_d([r.centre_se for r in g_rows])
        ax.errorbar(
            xc,
            [r.fixed for r in g_rows],
            xerr=xe,
            ls="none",
            marker="s",
            ms=5,
            capsize=2,
            color="C1",
            mfc="none",
            label=r"simulation, fits in $\ln g$ at fixed $w/d$",
        )
    if paper:
        ref = reference.load()
        rows = ref["fig3b_sigmoid_in_ln_g"]["rows"]
        ax.plot(
            simulation_delta_over_d([r["g_centre"] for r in rows]),
            [r["w_over_d"] for r in rows],
            ls="none",
            marker="x",
            color="0.3",
            label="paper Fig. 3b centres, $N_0$ = 800",
        )
        table = {r["particle"]: r for r in ref["table_I"]["rows"]}
        dens = ref["densities"]["values_kg_m3"]
        for i, (name, grp) in enumerate(_group_rows(ref["experiment_centres"]["rows"], "particle").items()):
            p = table[name]
            xs = [hertz_delta_over_d(p["d_mm"] * 1e-3, p["E_star_kPa"] * 1e3, dens[name], r["theta_deg"]) for r in grp]
            ax.plot(
                xs,
                [r["w_over_d_half"] for r in grp],
                ls="none",
                marker="^v<>"[i % 4],
                color=f"C{i + 2}",
                label=f"paper, experiment ($N_0$ = 200): {name}",
            )
    ax.set_xscale("log")
    ax.set(xlabel=SOFT_LABEL, ylabel=r"sigmoid centre $w/d$ at $P_\mathrm{clog}=1/2$")
    _legend(ax, None)
    ax.set_title(f"Fig. 4a: centres of the sigmoid fits; {FIT_SE_BARS}", fontsize=9)
    return _finish(fig)


def _group_rows(rows: list[dict], key: str) -> dict[str, list[dict]]:
    out: dict[str, list[dict]] = {}
    for r in rows:
        out.setdefault(r[key], []).append(r)
    return out


def fig4b(a: Analysis, st: _Styles, paper: bool) -> Figure | str:
    """Sigmoid width s (in w/d) vs delta/d."""
    x, y, e = _sigmoid_w_points(a, "s")
    if not x.size:
        return r"no sigmoid fit in w/d"
    fig, ax = _figure()
    ax.errorbar(x, y, yerr=e, ls="none", marker="o", ms=5, capsize=2, color="C0", label=r"simulation, fits in $w/d$ at fixed $g$")
    ax.set_xscale("log")
    ax.set(xlabel=SOFT_LABEL, ylabel="sigmoid width $s$ (mean diameters)")
    _legend(ax, None)
    ax.set_title(f"Fig. 4b: widths of the sigmoid fits; {FIT_SE_BARS}", fontsize=9)
    return _finish(fig)


# -- Fig. 5: hazard and distribution of N, one figure per g ----------------------------


def _paper_gompertz(w: float, g: float, n0: int) -> GompertzFit | None:
    """The paper's Fig. 5 fit at this condition, if it quotes one."""
    return reference.fig5_gompertz_fit(w, g, n0)


FIG5_MIN_CLOGS = 10
"""Fig. 5 shows the conditions of a g with at least this many clogs (all with a
clog if none has that many): like the paper's, it is about well-sampled ones."""


def _fig5_conditions(a: Analysis, g: float) -> list[tuple[Condition, GompertzFit | None]]:
    conds = [c for c in a.conditions if c.g == g and c.clogged > 0]
    many = [c for c in conds if c.clogged >= FIG5_MIN_CLOGS]
    return [(c, a.gompertz_of(c.key)) for c in (many or conds)]


def fig5a(a: Analysis, st: _Styles, paper: bool, g: float) -> Figure | str:
    """Probability of a clog in the next 50 particles vs N (log), with the
    Gompertz prediction; paper: Fig. 5's fits where the condition matches."""
    conds = _fig5_conditions(a, g)
    if not conds:
        return f"no clogs at g = {_g_text(g)}"
    fig, ax = _figure()
    shown = []
    for c, fit in conds:
        s = st.w(c.w_over_d)
        bins = [b for b in a.hazard[c.key] if b.clogs > 0]
        shown += [b.probability for b in bins]
        x = np.array([b.n_left_start for b in bins])
        p = np.array([b.probability for b in bins])
        ax.errorbar(
            x,
            p,
            yerr=_asymmetric(p, [b.low for b in bins], [b.high for b in bins]),
            ls="none",
            capsize=2,
            ms=4,
            label=f"{c.w_over_d:g}",
            **s,
        )
        nn = np.linspace(HAZARD_WIDTH, c.n_particles, 200)
        if fit is not None:
            ax.plot(nn, fit.clog_probability_next(nn, HAZARD_WIDTH), color=s["color"], lw=1.2)
        ref = _paper_gompertz(c.w_over_d, g, c.n_particles) if paper else None
        if ref is not None:
            ax.plot(nn, ref.clog_probability_next(nn, HAZARD_WIDTH), color=s["color"], ls="--", lw=1.0)
    ax.set_yscale("log", nonpositive="clip")
    if shown:
        ax.set_ylim(min(shown) / 5, min(1.5, 3 * max(shown)))
    ax.set(xlabel=N_LABEL, ylabel=f"P(clog in the next {HAZARD_WIDTH} particles out)")
    keys = [_key("observed (bins with a clog)", color="k", marker="o", ls="none", ms=4), _key("Gompertz fit", color="k", lw=1.2)]
    if paper and any(_paper_gompertz(c.w_over_d, g, c.n_particles) for c, _ in conds):
        keys.append(_key("paper Fig. 5 Gompertz fit", color="k", ls="--", lw=1.0))
    _legend(ax, "$w/d$ (colour)", keys)
    ax.set_title(f"Fig. 5a, $g/F_0$ = {_g_text(g)}: hazard; {WILSON_BARS}", fontsize=9)
    return _finish(fig)


def fig5b(a: Analysis, st: _Styles, paper: bool, g: float) -> Figure | str:
    """Histogram of N at the clog (probability per particle) with the Gompertz
    pdf; at the left, the probability of not clogging / 50 (symbol: observed,
    segment: Gompertz), as in the paper's Fig. 5b."""
    conds = _fig5_conditions(a, g)
    if not conds:
        return f"no clogs at g = {_g_text(g)}"
    fig, ax = _figure()
    for c, fit in conds:
        s = st.w(c.w_over_d)
        n0 = c.n_particles
        width = max(1, n0 // 16)
        edges = np.arange(0, n0 + width, width)
        counts, _ = np.histogram(a.n_left_at_clog[c.key], bins=edges)
        centres = 0.5 * (edges[:-1] + edges[1:])
        ax.plot(centres, counts / (c.trials * width), ls="none", ms=4, label=f"{c.w_over_d:g}", **s)
        nn = np.linspace(0, n0, 300)
        left = -0.06 * n0
        if c.drained:
            ax.plot([left], [(1 - c.p_clog) / 50], ls="none", ms=6, mfc="none", color=s["color"], marker=s["marker"])
        if fit is not None:
            ax.plot(nn, fit.pdf(n0 - nn), color=s["color"], lw=1.2)
            ax.plot([-0.1 * n0, -0.02 * n0], [(1 - fit.p_clog) / 50] * 2, color=s["color"], lw=1.2)
        ref = _paper_gompertz(c.w_over_d, g, n0) if paper else None
        if ref is not None:
            ax.plot(nn, ref.pdf(n0 - nn), color=s["color"], ls="--", lw=1.0)
    ax.axvline(0, color="0.8", lw=0.6)
    ax.set_ylim(bottom=0)
    ax.set(xlabel=N_LABEL + r"  (left of 0: $P$(no clog)/50)", ylabel="probability per particle $P(N)$")
    keys = [
        _key("filled: N at the clog (histogram)", color="k", marker="o", ls="none", ms=4),
        _key("open, left of 0: P(no clog)/50 observed", color="k", marker="o", mfc="none", ls="none", ms=6),
        _key("line: Gompertz pdf;\nsegment: its P(no clog)/50", color="k", lw=1.2),
    ]
    if paper and any(_paper_gompertz(c.w_over_d, g, c.n_particles) for c, _ in conds):
        keys.append(_key("paper Fig. 5 Gompertz fit", color="k", ls="--", lw=1.0))
    _legend(ax, "$w/d$ (colour)", keys)
    ax.set_title(f"Fig. 5b, $g/F_0$ = {_g_text(g)}: distribution of N at the clog; no error bars", fontsize=9)
    return _finish(fig)


# -- Figs. 6 and 7: Gompertz parameters ------------------------------------------------


def _gompertz_points(a: Analysis, group_attr: str, x_attr: str, param: str):
    """{group value: (x, y, lo, hi)} of fitted Gompertz parameters."""
    out = {}
    for row in a.gompertz:
        if row.fit is None:
            continue
        f = row.fit
        lo, hi = getattr(f, param + "_ci")
        out.setdefault(getattr(row, group_attr), []).append((getattr(row, x_attr), getattr(f, param), lo, hi))
    return {k: np.array(sorted(v)).T for k, v in sorted(out.items())}


def _gompertz_figure(a: Analysis, st: _Styles, paper: bool, param: str, versus: str) -> Figure | str:
    group_attr = "g" if versus == "w_over_d" else "w_over_d"
    pts = _gompertz_points(a, group_attr, versus, param)
    if not pts:
        return "no Gompertz fit"
    log_y = param == "h0" or versus == "g"
    fig, ax = _figure()
    dropped = 0
    for i, (key, (x, y, lo, hi)) in enumerate(pts.items()):
        s = st.g(key) if group_attr == "g" else st.w(key)
        keep = y > 0 if log_y else np.ones_like(y, dtype=bool)
        dropped += int(np.count_nonzero(~keep))
        if keep.any():
            ax.errorbar(
                _dodge(x[keep], i, len(pts), versus == "g"),
                y[keep],
                yerr=_asymmetric(y[keep], lo[keep], hi[keep]),
                ls="none",
                capsize=2,
                ms=5,
                label=_g_text(key) if group_attr == "g" else f"{key:g}",
                **s,
            )
    ref = reference.load()["fig5_gompertz"]
    # b and h0 are rates per particle out: comparable only at the paper's N0
    if paper and a.n_particles_values == [ref["n_particles"]]:
        xs = [r["w_over_d"] for r in ref["rows"]] if versus == "w_over_d" else [ref["g"]] * len(ref["rows"])
        ax.errorbar(
            xs,
            [r[param] for r in ref["rows"]],
            yerr=[r[param + "_err"] for r in ref["rows"]],
            ls="none",
            marker="x",
            color="0.3",
            capsize=2,
            label=f"paper Fig. 5 ($g/F_0$ = {ref['g']:g}), ± its error",
        )
    if versus == "g":
        gg = np.geomspace(min(a.conditions, key=lambda c: c.g).g, max(a.conditions, key=lambda c: c.g).g, 50)
        if param == "b":
            ax.plot(gg, gg, color="k", lw=1, label="$b = g$")
        else:
            allx = np.concatenate([v[0][v[1] > 0] for v in pts.values()])
            ally = np.concatenate([v[1][v[1] > 0] for v in pts.values()])
            if allx.size:
                x0, y0 = np.exp(np.mean(np.log(allx))), np.exp(np.mean(np.log(ally)))
                ax.plot(gg, y0 * x0 / gg, color="k", lw=1, label="slope $-1$")
        ax.set_xscale("log")
    if param == "h0":
        _centre_ticks(ax, a, st, versus)
    if log_y:
        ax.set_yscale("log", nonpositive="clip")
    else:
        ax.axhline(0, color="0.8", lw=0.6)
    names = {"b": "Gompertz $b$ (per particle)", "h0": "Gompertz $h_0$ (per particle)"}
    ax.set(xlabel=W_LABEL if versus == "w_over_d" else G_LABEL, ylabel=names[param])
    _legend(ax, "$g/F_0$" if group_attr == "g" else "$w/d$")
    fig_no = {"w_over_d": "6", "g": "7"}[versus] + {"b": "a", "h0": "b"}[param]
    note = f"; {dropped} fit(s) with {param} <= 0 not shown" if dropped else ""
    ticks = "; ticks at the bottom: $P_\\mathrm{clog} = 1/2$ by the sigmoid fits" if param == "h0" else ""
    ax.set_title(
        f"Fig. {fig_no}: bars: {int(round(100 * _level(a)))}% profile-likelihood intervals{note}\n"
        f"(series offset slightly in x for legibility{ticks})",
        fontsize=8,
    )
    return _finish(fig)


def _level(a: Analysis) -> float:
    return next(r.fit.level for r in a.gompertz if r.fit is not None)


def _centre_ticks(ax: plt.Axes, a: Analysis, st: _Styles, versus: str) -> None:
    """Short vertical lines at the bottom: where P_clog = 1/2 by the sigmoid fits
    (paper Figs. 6b and 7b)."""
    rows = a.sigmoid_w if versus == "w_over_d" else a.sigmoid_g
    x_data = [getattr(c, versus) for c in a.conditions]
    for r in rows:
        if r.fit is not None and min(x_data) <= r.centre <= max(x_data):
            colour = (st.g(r.fixed) if versus == "w_over_d" else st.w(r.fixed))["color"]
            ax.axvline(r.centre, ymin=0, ymax=0.06, color=colour, lw=2)


def fig6a(a, st, paper):
    """Gompertz b vs w/d at fixed g, 90% intervals."""
    return _gompertz_figure(a, st, paper, "b", "w_over_d")


def fig6b(a, st, paper):
    """Gompertz h0 vs w/d at fixed g (log), ticks at the sigmoid centres."""
    return _gompertz_figure(a, st, paper, "h0", "w_over_d")


def fig7a(a, st, paper):
    """Gompertz b vs g at fixed w/d (log-log), with the line b = g."""
    return _gompertz_figure(a, st, paper, "b", "g")


def fig7b(a, st, paper):
    """Gompertz h0 vs g at fixed w/d (log-log), with a slope -1 guide."""
    return _gompertz_figure(a, st, paper, "h0", "g")


# -- Fig. 9a: arch size ---------------------------------------------------------------


def fig9a(a: Analysis, st: _Styles, paper: bool) -> Figure | str:
    """Mean arch size vs w/d at fixed g, +- one standard error; paper: the
    plateau at 3 for 1.5 <= w/d <= 2.3."""
    groups = {g: [c for c in cs if c.arch_n > 0] for g, cs in _by(a.conditions, "g").items()}
    groups = {g: cs for g, cs in groups.items() if cs}
    if not groups:
        return "no arches recorded"
    fig, ax = _figure()
    for g, cs in groups.items():
        ax.errorbar(
            [c.w_over_d for c in cs],
            [c.arch_mean for c in cs],
            yerr=[0 if not np.isfinite(c.arch_se) else c.arch_se for c in cs],
            ls="none",
            capsize=2,
            ms=5,
            label=_g_text(g),
            **st.g(g),
        )
    top = max(c.arch_mean + (c.arch_se if np.isfinite(c.arch_se) else 0.0) for cs in groups.values() for c in cs)
    if paper:
        ref = reference.load()["arch_plateau"]
        ax.plot(ref["w_over_d_range"], [ref["mean_arch_size"]] * 2, **PAPER_STYLE, label="paper: plateau at 3 (dashed)")
        top = max(top, ref["mean_arch_size"])
    # from 0, so that the axis shows sizes, not magnified differences between them
    ax.set_ylim(0.0, 1.15 * top)
    ax.set(xlabel=W_LABEL, ylabel="mean arch size (particles)")
    _legend(ax, "$g/F_0$")
    ax.set_title("Fig. 9a: mean size of the clogging arch; bars: ± 1 standard error of the mean", fontsize=9)
    return _finish(fig)


FIGURES: dict[str, Callable] = {
    "fig3a": fig3a,
    "fig3b": fig3b,
    "fig4a": fig4a,
    "fig4b": fig4b,
    "fig6a": fig6a,
    "fig6b": fig6b,
    "fig7a": fig7a,
    "fig7b": fig7b,
    "fig9a": fig9a,
}
PER_G_FIGURES: dict[str, Callable] = {"fig5a": fig5a, "fig5b": fig5b}


def build_figures(analysis: Analysis, paper: bool = False) -> Iterator[tuple[str, Figure | str]]:
    """Every figure, laid out, as (name, Figure), or (name, why it is skipped),
    by name, each drawn when the iteration reaches it; Fig. 5a/5b once per g, as
    fig5a_g<g> when there are several.  The caller closes the figures
    (``plt.close``)."""
    st = _Styles(analysis)
    jobs = [(name, lambda f=f: f(analysis, st, paper)) for name, f in FIGURES.items()]
    for g in st.gs:
        suffix = f"_g{g:.0e}" if len(st.gs) > 1 else ""
        jobs += [(name + suffix, lambda f=f, g=g: f(analysis, st, paper, g)) for name, f in PER_G_FIGURES.items()]
    for name, job in sorted(jobs, key=lambda j: j[0]):
        yield name, job()


def make_figures(
    analysis: Analysis, out_dir: str | Path, paper: bool = False, formats: tuple[str, ...] = ("png", "pdf")
) -> tuple[list[Path], list[str]]:
    """Write every figure the data support; returns (paths written, skipped reasons).

    Fig. 5a/5b are drawn once per g, as fig5a_g<g>.  Raises AnalysisError if the
    analysis mixes several N0 (select one first).
    """
    n0s = analysis.n_particles_values
    if len(n0s) > 1:
        raise AnalysisError(f"the trials mix N0 = {', '.join(map(str, n0s))} particles; draw one N0 at a time (--particles)")
    written, skipped = [], []
    for name, fig in build_figures(analysis, paper):
        if isinstance(fig, str):
            skipped.append(f"{name}: {fig}")
            continue
        written += save_figure(fig, out_dir, name, formats)
    return written, skipped


def save_figure(fig: Figure, out_dir: str | Path, name: str, formats: tuple[str, ...]) -> list[Path]:
    """Write fig as out_dir/name.EXT for each format, then close it; returns the paths."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    try:
        for ext in formats:
            path = out / f"{name}.{ext}"
            fig.savefig(path)
            paths.append(path)
    finally:
        plt.close(fig)
    return paths


def configurations_plot(analyses: list[tuple[str, Analysis]]) -> Figure | None:
    """P_clog vs w/d with sigmoid fits, one colour per configuration (e.g. the
    N-dependence: the same hopper with 100, 200 and 800 particles), one marker per
    g, explained by two legends (colours, markers); None if fewer than two
    configurations have a curve.  The caller closes the figure."""
    curves = [(label, a, g, cs) for label, a in analyses for g, cs in _by(a.conditions, "g").items() if len(cs) >= 2]
    if len({label for label, *_ in curves}) < 2:
        return None
    colours = plt.get_cmap("tab10")
    markers = "os^Dv<>p"
    gs = sorted({g for *_, g, _ in curves}, reverse=True)
    labels = list(dict.fromkeys(label for label, *_ in curves))
    fig, ax = _figure()
    for label, a, g, cs in curves:
        colour, marker = colours(labels.index(label) % 10), markers[gs.index(g) % len(markers)]
        x = np.array([c.w_over_d for c in cs])
        p = np.array([c.p_clog for c in cs])
        ax.errorbar(
            x,
            p,
            yerr=_asymmetric(p, [c.p_low for c in cs], [c.p_high for c in cs]),
            ls="none",
            capsize=2,
            ms=5,
            marker=marker,
            color=colour,
        )
        fit = next((r.fit for r in a.sigmoid_w if r.fixed == g and r.fit is not None), None)
        if fit is not None:
            xx = np.linspace(x.min(), x.max(), 200)
            ax.plot(xx, fit.predict(xx), color=colour, lw=1.2)
    ax.set(xlabel=W_LABEL, ylabel=r"clogging probability $P_\mathrm{clog}$", ylim=(-0.03, 1.03))
    by_colour = [_key(label, color=colours(i % 10), marker="s", ls="-", ms=5) for i, label in enumerate(labels)]
    by_marker = [_key(_g_text(g), color="0.3", marker=markers[i % len(markers)], ls="none", ms=5)
                 for i, g in enumerate(gs)]  # fmt: skip
    first = ax.legend(
        handles=by_colour,
        title="configuration (colour)",
        fontsize=7,
        title_fontsize=8,
        frameon=False,
        loc="upper left",
        bbox_to_anchor=(1.02, 1.0),
        borderaxespad=0.0,
    )
    ax.add_artist(first)
    first.set_clip_on(False)  # add_artist clips to the axes; layouts then leave the legend out
    ax.legend(
        handles=by_marker,
        title="$g/F_0$ (marker)",
        fontsize=7,
        title_fontsize=8,
        frameon=False,
        loc="lower left",
        bbox_to_anchor=(1.02, 0.0),
        borderaxespad=0.0,
        ncol=max(1, math.ceil(len(by_marker) / (LEGEND_ROWS - len(by_colour) - 2))),
    )
    ax.set_title(f"P_clog by configuration: lines are sigmoid fits; {WILSON_BARS}", fontsize=9)
    return _finish(fig)


def configurations_figure(
    analyses: list[tuple[str, Analysis]], out_dir: str | Path, formats: tuple[str, ...] = ("png", "pdf")
) -> list[Path]:
    """Write :func:`configurations_plot` as p_clog_by_configuration.*; returns the
    paths ([] if fewer than two configurations have a curve)."""
    fig = configurations_plot(analyses)
    return [] if fig is None else save_figure(fig, out_dir, "p_clog_by_configuration", formats)
