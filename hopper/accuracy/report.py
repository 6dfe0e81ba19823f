"""The accuracy bench's report: bench_accuracy.json and its chart (Pareto fronts)."""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np


def pareto_front(costs: Sequence[float], errors: Sequence[float]) -> list[int]:
    """Indices of the points no other point beats on both cost and error (lower is
    better; NaN errors are never on the front), ordered by cost."""
    pts = [(c, e, i) for i, (c, e) in enumerate(zip(costs, errors)) if math.isfinite(c) and math.isfinite(e)]
    pts.sort()
    front, best = [], math.inf
    for c, e, i in pts:
        if e < best:
            front.append(i)
            best = e
    return front


def _finite(x) -> float:
    try:
        x = float(x)
    except (TypeError, ValueError):
        return float("nan")
    return x if math.isfinite(x) else float("nan")


def json_safe(obj):
    if isinstance(obj, dict):
        return {k: json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_safe(v) for v in obj]
    if isinstance(obj, (np.floating, float)):
        return float(obj) if math.isfinite(obj) else None
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, np.ndarray):
        return json_safe(obj.tolist())
    return obj


def _style(method: dict):
    colours = {"euler": "tab:red", "heun": "tab:orange", "rk4": "tab:blue", "implicit": "tab:green"}
    colour = colours.get(method["integrator"], "tab:gray")
    marker = "o"
    if method["integrator"] != "implicit" and method["solver"] == "lagged":
        marker = "s"
    if method["precision"] == "float32":
        marker = "^"
    return colour, marker


def campaign_error(comparison: dict) -> float:
    """One number per campaign: the largest of |d P_clog|, |d mean n|, |d mean arch|
    from the reference, in combined standard errors (those that exist)."""
    zs = [_finite(comparison.get(k)) for k in ("z_p_clog", "z_mean_n", "z_mean_arch")]
    zs = [z for z in zs if math.isfinite(z)]
    return max(zs) if zs else float("nan")


def mark_pareto(report: dict) -> None:
    """Set pareto_wall / pareto_evals on every trajectory row and pareto_wall on every
    campaign row: on the front of lowest error for a given cost."""
    rows = report["rows"]
    for key, cost in (("pareto_wall", "wall_s"), ("pareto_evals", "force_evals")):
        idx = pareto_front(
            [_finite(r["trajectory"][cost]) for r in rows], [_finite(r["trajectory"].get("max_error")) for r in rows]
        )
        for k, r in enumerate(rows):
            r["trajectory"][key] = k in idx
    camp_rows = [r for r in rows if "comparison" in r.get("campaign", {})]
    errs = [campaign_error(r["campaign"]["comparison"]) for r in camp_rows]
    for r, e in zip(camp_rows, errs):
        r["campaign"]["error_z"] = e
    idx = pareto_front([_finite(r["campaign"]["wall_s"]) for r in camp_rows], errs)
    for k, r in enumerate(camp_rows):
        r["campaign"]["pareto_wall"] = k in idx


def write_accuracy_report(report: dict, out_dir, commit: str = "unknown", device_name: str = "cpu"):
    """bench_accuracy.json and bench_accuracy.png.

    The chart, 2 x 3 panels.  Top: trajectory error against wall time and against
    force evaluations, and the campaign's error (largest deviation of P_clog, mean n
    at clog, mean arch size from the reference, in combined standard errors) against
    its wall time -- each with its Pareto front (filled markers, black staircase).
    Bottom: P_clog (Wilson 95%), mean n at clog and mean arch size (+-2 SE) of every
    campaign against its wall time, over the reference's band."""
    import datetime as _dt
    import json
    from pathlib import Path

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    stamp = report.get("date") or _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")
    mark_pareto(report)
    rows = report["rows"]
    doc = {**report, "date": stamp, "commit": report.get("commit", commit), "device_name": report.get("device_name", device_name)}
    commit, device_name = doc["commit"], doc["device_name"]
    json_path = out_dir / "bench_accuracy.json"
    json_path.write_text(json.dumps(json_safe(doc), indent=2))

    ref_c = report.get("campaign_reference")
    if ref_c is None:
        fig, axes = plt.subplots(1, 2, figsize=(13, 5.8), squeeze=False)
    else:
        fig, axes = plt.subplots(2, 3, figsize=(18, 10.5))
    _trajectory_panels(axes[0, 0], axes[0, 1], rows, report["setting"])
    if ref_c is not None:
        _campaign_error_panel(axes[0, 2], rows)
        _statistic_panels(axes[1], rows, ref_c)
    _grid(axes)
    return _finish(fig, report, device_name, stamp, commit, out_dir, json_path)


def _grid(axes) -> None:
    from matplotlib.ticker import NullFormatter

    for ax in axes.flat:
        ax.grid(True, which="both", alpha=0.3)
        ax.xaxis.set_minor_formatter(NullFormatter())


def _staircase(ax, front: list[tuple[float, float]]) -> None:
    """The Pareto front through these (cost, error) points."""
    if front:
        front.sort()
        xs, ys = zip(*front)
        ax.step(xs, ys, where="post", color="k", lw=1, alpha=0.6, label="Pareto front (filled)")


def _trajectory_panels(ax_wall, ax_evals, rows: list[dict], setting: dict) -> None:
    """Trajectory error against wall time and against force evaluations."""
    for ax, cost, key, xlabel in ((ax_wall, "wall_s", "pareto_wall", "wall time of the trajectory [s]"),
                                  (ax_evals, "force_evals", "pareto_evals", "force evaluations (RK stages; implicit: steps)")):  # fmt: skip
        front = []
        for r in rows:
            t = r["trajectory"]
            x, y = _finite(t[cost]), _finite(t.get("max_error"))
            if not math.isfinite(y):
                continue
            c, mk = _style(r["method"])
            ax.plot(x, y, mk, color=c, ms=7, mfc=c if t[key] else "none")
            ax.annotate(r["label"], (x, y), fontsize=6, xytext=(3, 2), textcoords="offset points")
            if t[key]:
                front.append((x, y))
        _staircase(ax, front)
        unstable = [r["label"] for r in rows if r["trajectory"].get("status") == "unstable"]
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel(xlabel)
        ax.set_ylabel("max position error at t = %g [<R>]" % setting["trajectory_time"])
        if unstable:
            ax.text(0.01, 0.01, "unstable (not shown): " + "; ".join(unstable), transform=ax.transAxes, fontsize=6, va="bottom")
        ax.legend(fontsize=7, loc="upper right")


def _campaign_error_panel(ax, rows: list[dict]) -> None:
    """Each campaign's error (campaign_error) against its wall time."""
    front = []
    for r in rows:
        cp = r.get("campaign", {})
        if "error_z" not in cp or not math.isfinite(_finite(cp["error_z"])):
            continue
        x, y = _finite(cp["wall_s"]), max(_finite(cp["error_z"]), 1e-2)
        c, mk = _style(r["method"])
        ax.plot(x, y, mk, color=c, ms=7, mfc=c if cp.get("pareto_wall") else "none")
        ax.annotate(r["label"], (x, y), fontsize=6, xytext=(3, 2), textcoords="offset points")
        if cp.get("pareto_wall"):
            front.append((x, y))
    _staircase(ax, front)
    ax.axhline(2.0, color="tab:red", lw=0.8, ls="--", label="2 standard errors")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("wall time of the campaign [s]")
    ax.set_ylabel("campaign error: max |difference| / combined SE\n(P_clog, mean n at clog, mean arch size)")
    ax.legend(fontsize=7, loc="upper right")


def _statistic_panels(axes, rows: list[dict], ref_c: dict) -> None:
    """P_clog, mean n at clog and mean arch size of every campaign against its wall
    time, over the reference campaign's band."""
    panels = ((axes[0], "p_clog", "p_clog_ci95", "P_clog (Wilson 95%)"),
              (axes[1], "mean_n_clog", "se_n_clog", "mean n at clog (+-2 SE)"),
              (axes[2], "mean_arch", "se_arch", "mean arch size (+-2 SE)"))  # fmt: skip
    rs = ref_c["statistics"]
    for ax, stat, err, ylabel in panels:
        ax.set_xlabel("wall time of the campaign [s]")
        ax.set_ylabel(ylabel)
        if stat == "p_clog":
            lo, hi = (_finite(v) for v in rs[err])
        else:
            lo, hi = _finite(rs[stat]) - 2 * _finite(rs[err]), _finite(rs[stat]) + 2 * _finite(rs[err])
        if math.isfinite(lo) and math.isfinite(hi):
            ax.axhspan(lo, hi, color="k", alpha=0.1, label=f"reference {ref_c['label']}")
        if math.isfinite(_finite(rs[stat])):
            ax.axhline(_finite(rs[stat]), color="k", lw=1)
        for r in rows:
            cp = r.get("campaign", {})
            if "statistics" not in cp:
                continue
            st = cp["statistics"]
            x, y = _finite(cp["wall_s"]), _finite(st[stat])
            if not math.isfinite(y):
                continue
            if stat == "p_clog":
                yerr = [[y - _finite(st[err][0])], [_finite(st[err][1]) - y]]
            else:
                yerr = 2 * _finite(st[err]) if math.isfinite(_finite(st[err])) else 0.0
            c, mk = _style(r["method"])
            ax.errorbar(x, y, yerr=yerr, fmt=mk, color=c, ms=6, mfc=c if cp.get("pareto_wall") else "none", capsize=2, lw=0.8)
            ax.annotate(r["label"], (x, y), fontsize=6, xytext=(3, 2), textcoords="offset points")
        ax.set_xscale("log")
        ax.legend(fontsize=7, loc="best")


def _finish(fig, report, device_name, stamp, commit, out_dir, json_path):
    import matplotlib.pyplot as plt

    s = report["setting"]
    ncamp = s["seeds"] if s["campaign"] else 0
    fig.suptitle(
        f"hopper bench accuracy: N = {s['n_particles']}, g = {s['g']:g}, w/d = {s['w_over_d']:g}, X = {s['half_width']:g}; "
        f"trajectory: {s['trajectory_seeds']} seeds, t = {s['trajectory_time']:g}, reference {report['reference']['label']}; "
        f"campaign: {ncamp} seeds; {device_name} ({stamp[:10]}, {commit[:8]})\n"
        "colour: integrator (red Euler, orange Heun, blue RK4, green implicit); o exact, s lagged, ^ float32; "
        "filled: on the Pareto front (lowest error for its cost)",
        fontsize=9,
    )
    fig.tight_layout()
    png_path = out_dir / "bench_accuracy.png"
    fig.savefig(png_path, dpi=110)
    plt.close(fig)
    return json_path, png_path


def replot(json_path, out_dir=None):
    """Rewrite bench_accuracy.png (and the JSON's Pareto flags) from a saved report."""
    import json
    from pathlib import Path

    json_path = Path(json_path)
    report = json.loads(json_path.read_text())
    return write_accuracy_report(report, out_dir or json_path.parent)
