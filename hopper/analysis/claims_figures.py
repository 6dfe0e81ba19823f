"""One figure per claim of docs/reproduction.md (hopper.analysis.claims), drawn from the
campaign the claim was computed on; matplotlib, Agg backend, PNG.

Each figure shows the data the claim's number comes from, hopper's value with its
interval and the paper's value; its PNG text chunk carries the claim's digest, so a
figure drawn from other numbers than the page's is detected (tests/test_claims.py).
"""

from __future__ import annotations

import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from scipy import stats  # noqa: E402

from hopper.analysis import reference  # noqa: E402
from hopper.analysis.claims import DIGEST_KEY, Campaigns, ClaimResult, g_text, wd  # noqa: E402
from hopper.analysis.figures import (  # noqa: E402
    G_LABEL,
    N_LABEL,
    PAPER_STYLE,
    SOFT_LABEL,
    W_LABEL,
    _asymmetric,
    _dodge,
    _tidy,
)
from hopper.analysis.softness import simulation_delta_over_d  # noqa: E402
from hopper.analysis.stats import sigmoid  # noqa: E402

P_LABEL = r"clogging probability $P_\mathrm{clog}$"
HOPPER = "C0"
OTHERS = ("0.55", "C2", "C4", "C5")


def _axes(ncols: int = 1):
    fig, axes = plt.subplots(1, ncols, figsize=(6.4 * (0.8 if ncols > 1 else 1) * ncols, 4.0), dpi=120)
    return fig, axes


def _finish(fig, ax, title: str) -> None:
    ax.legend(fontsize=7, frameon=False, loc="best")
    fig.suptitle(title, fontsize=9)


def _p_clog_points(ax, conds, colour, label, marker="o"):
    x = np.array([c.w_over_d for c in conds])
    p = np.array([c.p_clog for c in conds])
    ax.errorbar(
        x,
        p,
        yerr=_asymmetric(p, [c.p_low for c in conds], [c.p_high for c in conds]),
        ls="none",
        capsize=2,
        ms=5,
        marker=marker,
        color=colour,
        label=label,
    )
    return x


def sigmoid_centre_w(r: ClaimResult, campaigns: Campaigns):
    g = r.hopper["g"]
    fig, ax = _axes()
    series = [(r.spec.campaign, HOPPER, r.label)] + [
        (c["campaign"], OTHERS[i % len(OTHERS)], c["label"]) for i, c in enumerate(r.compared)
    ]
    xs = []
    for name, colour, label in series:
        data = campaigns[name]
        conds = data.conditions_at_g(g)
        xs.append(_p_clog_points(ax, conds, colour, f"{label} (Wilson 95 %)"))
        fit = data.sigmoid_w(g).fit
        if fit is not None:
            xx = np.linspace(min(c.w_over_d for c in conds), max(c.w_over_d for c in conds), 200)
            ax.plot(xx, fit.predict(xx), color=colour, lw=1.2)
    h = r.hopper
    if "centre" in h:
        ax.axvspan(h["low"], h["high"], color=HOPPER, alpha=0.15, label=f"hopper's centre {h['centre']:.2f}, 95 % interval")
    p = r.paper
    if "value" in p:
        if p.get("kind") == "lower bound":
            ax.axvspan(
                p["value"],
                max(np.concatenate(xs).max(), p["value"]) + 0.05,
                color="0.5",
                alpha=0.12,
                hatch="//",
                label=f"paper: centre > {wd(p['value'])}",
            )
        else:
            ax.axvline(p["value"], **PAPER_STYLE, label=f"paper: {p['value']:.2f} ({p['kind']} from Fig. 3b)")
    ax.axhline(0.5, color="0.85", lw=0.6)
    ax.set(xlabel=W_LABEL, ylabel=P_LABEL, ylim=(-0.03, 1.03))
    _finish(fig, ax, f"P_clog against w/d at g = {g_text(g)}; lines: sigmoid fits")
    return fig


def sigmoid_centre_g(r: ClaimResult, campaigns: Campaigns):
    w = r.hopper["w_over_d"]
    data = campaigns[r.spec.campaign]
    conds = sorted((c for c in data.analysis.conditions if math.isclose(c.w_over_d, w, rel_tol=1e-9)), key=lambda c: c.g)
    fig, ax = _axes()
    x = np.array([c.g for c in conds])
    p = np.array([c.p_clog for c in conds])
    ax.errorbar(
        x,
        p,
        yerr=_asymmetric(p, [c.p_low for c in conds], [c.p_high for c in conds]),
        ls="none",
        capsize=2,
        ms=5,
        marker="o",
        color=HOPPER,
        label=f"{r.label} (Wilson 95 %)",
    )
    gg = np.geomspace(min(x.min(), 1e-4) / 1.5, max(x.max(), 1e-2) * 1.5, 300)
    fit = data.sigmoid_g(w).fit
    h = r.hopper
    if fit is not None:
        ax.plot(gg, fit.predict(np.log(gg)), color=HOPPER, lw=1.2, label=f"hopper's fit, g_c = {h['g_c']:.2g}")
        ax.axvspan(h["low"], h["high"], color=HOPPER, alpha=0.15, label="hopper's g_c, 95 % interval")
    if "value" in r.paper:
        s = r.paper.get("s")
        if s:
            ax.plot(
                gg,
                sigmoid(np.log(gg), math.log(r.paper["value"]), s),
                **PAPER_STYLE,
                label=f"paper's Fig. 3b fit, g_c = {r.paper['value']:.2g}",
            )
        else:
            ax.axvline(r.paper["value"], **PAPER_STYLE, label="paper's g_c")
    ax.axhline(0.5, color="0.85", lw=0.6)
    ax.set_xscale("log")
    ax.set(xlabel=G_LABEL, ylabel=P_LABEL, ylim=(-0.03, 1.03))
    _finish(fig, ax, f"P_clog against g at w/d = {wd(w)}")
    return _tidy(fig)


def p_clog(r: ClaimResult, campaigns: Campaigns):
    h = r.hopper
    data = campaigns[r.spec.campaign]
    fig, ax = _axes()
    _p_clog_points(ax, data.conditions_at_g(h["g"]), HOPPER, f"{r.label} (Wilson 95 %)")
    ax.errorbar(
        [h["w_over_d"]],
        [h["p_clog"]],
        yerr=_asymmetric([h["p_clog"]], [h["low"]], [h["high"]]),
        ls="none",
        capsize=3,
        ms=10,
        marker="o",
        mfc="none",
        color="C3",
        label=f"the claim: {h['clogged']} of {h['decided']}",
    )
    if "value" in r.paper:
        ax.plot([h["w_over_d"]], [r.paper["value"]], ls="none", marker="x", ms=9, color="0.3", label="paper")
    ax.set(xlabel=W_LABEL, ylabel=P_LABEL, ylim=(-0.03, 1.05))
    _finish(fig, ax, f"P_clog against w/d at g = {g_text(h['g'])}")
    return fig


def gompertz(r: ClaimResult, campaigns: Campaigns):
    h = r.hopper
    data = campaigns[r.spec.campaign]
    w, g, n0 = h["w_over_d"], h["g"], data.n0
    fit = data.gompertz(w, g)
    paper = reference.fig5_gompertz_fit(w, g, n0) if "h0" in r.paper else None
    fig, (ax, ax2) = _axes(2)
    left = data.analysis.n_left_at_clog[data.condition(w, g).key]
    width = max(1, n0 // 16)
    edges = np.arange(0, n0 + width, width)
    counts, _ = np.histogram(left, bins=edges)
    ax.plot(
        0.5 * (edges[:-1] + edges[1:]),
        counts / (h["trials"] * width),
        ls="none",
        marker="o",
        ms=4,
        color=HOPPER,
        label=f"hopper, {h['clogged']} clogs of {h['trials']}",
    )
    nn = np.linspace(0, n0, 300)
    if fit is not None:
        ax.plot(nn, fit.pdf(n0 - nn), color=HOPPER, lw=1.2, label="hopper's Gompertz fit")
    if paper is not None:
        ax.plot(nn, paper.pdf(n0 - nn), **PAPER_STYLE, label="paper's Fig. 5 fit")
    ax.set_ylim(bottom=0)
    ax.set(xlabel=N_LABEL, ylabel="probability per particle $P(N)$")
    ax.legend(fontsize=7, frameon=False)
    if fit is not None:
        n, clogged, _ = data.sample(w, g)
        from hopper.analysis.gompertz import loglik_at

        bs = [fit.b_ci[0], fit.b_ci[1]] + ([paper.b] if paper else [])
        hs = [fit.h0_ci[0], fit.h0_ci[1]] + ([paper.h0] if paper else [])
        b_lo, b_hi = min(bs), max(bs)
        pad = 0.6 * (b_hi - b_lo)
        b_grid = np.linspace(b_lo - pad, b_hi + pad, 70)
        lh = np.log(hs)
        lpad = 0.6 * (lh.max() - lh.min())
        h_grid = np.exp(np.linspace(lh.min() - lpad, lh.max() + lpad, 70))
        dev = np.array([[2 * (fit.loglik - loglik_at(n, clogged, n0, hh, bb)) for bb in b_grid] for hh in h_grid])
        levels = [stats.chi2.ppf(q, 2) for q in (0.9, 0.99)]
        ax2.contourf(b_grid, h_grid, dev, levels=[0, levels[0]], colors=[HOPPER], alpha=0.25)
        ax2.contour(b_grid, h_grid, dev, levels=levels, colors=[HOPPER], linewidths=[1.2, 0.7], linestyles=["-", "--"])
        ax2.plot([fit.b], [fit.h0], marker="o", color=HOPPER, ls="none", label="hopper (joint 90 % and 99 % regions)")
        if paper is not None:
            ax2.errorbar(
                [paper.b],
                [paper.h0],
                xerr=[r.paper["b_err"]],
                yerr=[r.paper["h0_err"]],
                marker="x",
                color="0.3",
                ls="none",
                capsize=2,
                label=f"paper ± as quoted; p = {h['lr_p']:.2g}",
            )
        ax2.set_yscale("log")
        ax2.set(xlabel="Gompertz $b$ (per particle)", ylabel="Gompertz $h_0$ (per particle)")
        ax2.legend(fontsize=7, frameon=False, loc="lower right")
    fig.suptitle(f"N at the clog, w/d = {wd(w)}, g = {g_text(g)} (Fig. 5b), and the fitted (b, h0)", fontsize=9)
    return _tidy(fig)


def gompertz_ks(r: ClaimResult, campaigns: Campaigns):
    data = campaigns[r.spec.campaign]
    g = r.hopper["g"]
    fig, ax = _axes()
    for i, row in enumerate(r.hopper["rows"]):
        w = row["w_over_d"]
        n, clogged, _ = data.sample(w, g)
        km = stats.ecdf(stats.CensoredData(uncensored=n[clogged], right=n[~clogged])).cdf
        colour = f"C{i}"
        ax.step(
            km.quantiles,
            km.probabilities,
            where="post",
            color=colour,
            lw=1.0,
            label=f"w/d = {wd(w)}: Kaplan–Meier; D = {row['ks_d']:.2g}, p = {row['ks_p']:.2g}",
        )
        fit = data.gompertz(w, g)
        nn = np.linspace(0, data.n0, 300)
        ax.plot(nn, fit.cdf(nn), color=colour, lw=1.2, ls="--")
    ax.set(xlabel="particles out at the clog $n = N_0 - N$", ylabel="cumulative probability of a clog $C(n)$", ylim=(0, 1.02))
    _finish(fig, ax, f"KS test of the Gompertz fits (dashed), g = {g_text(g)}")
    return fig


def n_left_at_clog(r: ClaimResult, campaigns: Campaigns):
    data = campaigns[r.spec.campaign]
    g = r.hopper["g"]
    rng = np.random.default_rng(0)  # horizontal jitter of the dots only
    fig, ax = _axes()
    for row in r.hopper["rows"]:
        left = data.analysis.n_left_at_clog[data.condition(row["w_over_d"], g).key]
        ax.plot(row["w_over_d"] + rng.uniform(-0.04, 0.04, left.size), left, ls="none", marker=".", ms=3, color="0.75")
    ws = [row["w_over_d"] for row in r.hopper["rows"]]
    ax.errorbar(
        ws,
        [row["mean"] for row in r.hopper["rows"]],
        yerr=[row["se"] for row in r.hopper["rows"]],
        ls="none",
        marker="o",
        capsize=3,
        color=HOPPER,
        label="hopper: mean ± standard error (dots: each clog)",
    )
    if "means" in r.paper:
        ax.plot(ws, r.paper["means"], ls="none", marker="x", ms=9, color="0.3", label="paper: mean of its Fig. 5 fit")
    ax.set(xlabel=W_LABEL, ylabel=N_LABEL + " at the clog", ylim=(0, data.n0))
    _finish(fig, ax, f"Particles left at a clog, g = {g_text(g)}")
    return fig


def gompertz_b_zero(r: ClaimResult, campaigns: Campaigns):
    fig, ax = _axes()
    gs = sorted({row["g"] for row in r.hopper["rows"]}, reverse=True)
    for i, g in enumerate(gs):
        rows = [row for row in r.hopper["rows"] if row["g"] == g]
        x = _dodge(np.array([row["w_over_d"] for row in rows]), i, len(gs), False)
        y = np.array([row["b"] for row in rows])
        ax.errorbar(
            x,
            y,
            yerr=_asymmetric(y, [row["b_low"] for row in rows], [row["b_high"] for row in rows]),
            ls="none",
            marker="os^D"[i % 4],
            capsize=2,
            ms=5,
            color=f"C{i}",
            label=f"g = {g_text(g)}",
        )
    ax.axhline(0, **PAPER_STYLE, label="paper: b ≈ 0")
    ax.set(xlabel=W_LABEL, ylabel="Gompertz $b$ (per particle)")
    _finish(fig, ax, f"Gompertz b, {r.hopper['level']:.0%} profile-likelihood intervals (≥ {r.hopper['min_clogs']} clogs)")
    return fig


def arch_mean(r: ClaimResult, campaigns: Campaigns):
    data = campaigns[r.spec.campaign]
    h = r.hopper
    fig, ax = _axes()
    gs = sorted({c.g for c in data.analysis.conditions}, reverse=True)
    for i, g in enumerate(gs):
        cs = [c for c in data.conditions_at_g(g) if c.arch_n > 0]
        if not cs:
            continue
        ax.errorbar(
            _dodge(np.array([c.w_over_d for c in cs]), i, len(gs), False),
            [c.arch_mean for c in cs],
            yerr=[c.arch_se if np.isfinite(c.arch_se) else 0 for c in cs],
            ls="none",
            capsize=2,
            ms=4,
            marker="osD^v"[i % 5],
            color=plt.get_cmap("plasma")(0.85 * i / max(1, len(gs) - 1)),
            label=f"g = {g_text(g)}",
        )
    ax.axvspan(h["w_min"], h["w_max"], color="0.9", zorder=0)
    ax.plot(
        [h["w_min"], h["w_max"]],
        [h["mean"]] * 2,
        color=HOPPER,
        lw=2,
        label=f"hopper: pooled mean {h['mean']:.2f} ± {h['se']:.2g}",
    )
    if "value" in r.paper:
        ax.plot([h["w_min"], h["w_max"]], [r.paper["value"]] * 2, **PAPER_STYLE, label=f"paper: {r.paper['value']:g}")
    ax.set(xlabel=W_LABEL, ylabel="mean arch size (particles)")
    _finish(fig, ax, "Mean size of the clogging arch (Fig. 9a); grey: the claim's range")
    return fig


def centre_difference(r: ClaimResult, campaigns: Campaigns):
    fig, ax = _axes()
    rows = r.hopper["rows"]
    g = np.array([row["g"] for row in rows])
    ax.errorbar(
        g,
        [row["centre"] for row in rows],
        yerr=[row["centre_se"] for row in rows],
        marker="o",
        capsize=2,
        color=HOPPER,
        label=f"{r.label} ({r.spec.campaign})",
    )
    other = r.hopper["minus"]
    ax.errorbar(
        g,
        [row["other"] for row in rows],
        yerr=[row["other_se"] for row in rows],
        marker="s",
        capsize=2,
        color="C1",
        label=f"{campaigns.spec.campaigns[other].label} ({other})",
    )
    for i, c in enumerate(r.compared):
        ax.errorbar(
            g,
            [row["centre"] for row in c["hopper"]["rows"]],
            yerr=[row["centre_se"] for row in c["hopper"]["rows"]],
            marker="^",
            capsize=2,
            color=OTHERS[i % len(OTHERS)],
            label=c["label"],
        )
    if r.paper.get("kind") == "upper bound":
        ax.plot(
            g,
            [row["other"] + r.paper["value"] for row in rows],
            **PAPER_STYLE,
            label=f"paper's bound: {other} + {r.paper['value']:g}",
        )
    ax.set_xscale("log")
    ax.invert_xaxis()
    ax.set(xlabel=G_LABEL + " (harder to the right)", ylabel=r"sigmoid centre $w/d$ at $P_\mathrm{clog} = 1/2$")
    _finish(fig, ax, "Sigmoid centres in w/d, ± one standard error")
    return _tidy(fig) if len(g) > 1 else fig


def centre_steps(r: ClaimResult, campaigns: Campaigns):
    h = r.hopper
    fig, ax = _axes()
    x = simulation_delta_over_d(h["g"])
    ax.errorbar(x, h["centres"], yerr=h["centres_se"], marker="o", capsize=2, color=HOPPER, label=f"{r.label}")
    for s, x0, x1, y0, y1 in zip(h["steps"], x[:-1], x[1:], h["centres"][:-1], h["centres"][1:]):
        ax.annotate(
            f"{s['step']:+.2f}",
            (math.sqrt(x0 * x1), 0.5 * (y0 + y1)),
            fontsize=7,
            xytext=(4, -10),
            textcoords="offset points",
            color=HOPPER,
        )
    rows = reference.load()["fig3b_sigmoid_in_ln_g"]["rows"]
    ax.plot(
        simulation_delta_over_d([row["g_centre"] for row in rows]),
        [row["w_over_d"] for row in rows],
        ls="none",
        marker="x",
        color="0.3",
        label="paper's Fig. 3b centres",
    )
    ax.set_xscale("log")
    ax.invert_xaxis()
    ax.set(xlabel=SOFT_LABEL + " (harder to the right)", ylabel=r"sigmoid centre $w/d$ at $P_\mathrm{clog} = 1/2$")
    _finish(fig, ax, "Sigmoid centre against softness (Fig. 4a), steps between neighbouring g")
    return _tidy(fig)


DRAW = {
    "sigmoid_centre_w": sigmoid_centre_w,
    "sigmoid_centre_g": sigmoid_centre_g,
    "p_clog": p_clog,
    "gompertz": gompertz,
    "gompertz_ks": gompertz_ks,
    "n_left_at_clog": n_left_at_clog,
    "gompertz_b_zero": gompertz_b_zero,
    "arch_mean": arch_mean,
    "centre_difference": centre_difference,
    "centre_steps": centre_steps,
}


def draw(result: ClaimResult, campaigns: Campaigns, path: str | Path, description: str) -> None:
    """Draw the claim's figure to `path` (PNG), `description` in its text chunk DIGEST_KEY."""
    fig = DRAW[result.spec.statistic](result, campaigns)
    fig.tight_layout()
    fig.savefig(path, format="png", metadata={DIGEST_KEY: description})
    plt.close(fig)
