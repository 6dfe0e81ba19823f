"""Validate the certified clog test on archives of threshold runs (BENCHMARKS.md, "Certified clogs").

    python scripts/certificate_validation.py ARCHIVE.h5 ... [--against CERTIFIED.h5 ...]

A trial run with ``protocol.clog_test = "threshold"`` records where the clog
certificate held first (archive schema 1.3: ``t_certified``, ``steps_certified``,
``n_left_certified``, ``arch_certified``) and runs on to the 1e-10 threshold, so its
own end says whether the certificate was right.  A trial is a **mismatch** when
the certificate held but the trial did not end clogged, or ended with another N
(so another set of particles: exits only add), or with another arch
(``arch_certified`` 0).  A clog whose certificate never held is **missed** (no
steps saved, nothing wrong).  Steps saved by a clog: ``steps - steps_certified``.

``--against``: archives of the same trials run with ``clog_test = "certified"``;
each trial found in both must then match outright: outcome, N, final ids, arch ids,
exit times bit for bit, and steps / t_end equal to the threshold run's
``steps_certified`` / ``t_certified`` (the two runs are one run up to there).
"""

from __future__ import annotations

import argparse
import sys

import numpy as np

from hopper.archive import open_archive


def _shadow(campaign):
    t = campaign.trials
    fired = t["steps_certified"] >= 0
    clog = t["outcome"] == "clogged"
    wrong = fired & (~clog | (t["n_left_certified"] != t["n_remaining"]) | (t["arch_certified"] == 0))
    saved = np.where(clog & fired, t["steps"] - t["steps_certified"], 0)
    return t, fired, clog, wrong, saved


def _rows(paths):
    rows = []
    for path in paths:
        c = open_archive(path)
        if c.config.protocol.clog_test != "threshold":
            sys.exit(f"{path}: made with clog_test = {c.config.protocol.clog_test!r}; the shadow record needs threshold runs")
        t, fired, clog, wrong, saved = _shadow(c)
        for w, g in sorted(set(zip(t["w_over_d"].tolist(), t["g"].tolist()))):
            s = (t["w_over_d"] == w) & (t["g"] == g)
            rows.append(
                {
                    "archive": path,
                    "preset": c.config.preset,
                    # the implicit method has no velocity solver: name the method
                    "solver": "implicit" if c.config.numerics.integrator == "implicit" else c.config.numerics.solver,
                    "N": c.config.scene.n_particles,
                    "w_over_d": w,
                    "g": g,
                    "trials": int(s.sum()),
                    "clogged": int((clog & s).sum()),
                    "certified": int((fired & s).sum()),
                    "mismatches": int((wrong & s).sum()),
                    "missed": int((clog & ~fired & s).sum()),
                    "saved": saved[clog & s],
                    "steps": int(t["steps"][s].sum()),
                }
            )
    return rows


def _against(threshold_paths, certified_paths) -> tuple[int, int]:
    """(trials compared, mismatches) between threshold and certified runs of the same trials."""
    shadow = {}
    for path in threshold_paths:
        c = open_archive(path)
        for k in range(c.n_trials):
            shadow[
                (
                    c.config.preset,
                    c.config.scene.n_particles,
                    float(c.trials["w_over_d"][k]),
                    float(c.trials["g"][k]),
                    int(c.trials["seed"][k]),
                )
            ] = (c, k)
    compared = bad = 0
    for path in certified_paths:
        d = open_archive(path)
        for k in range(d.n_trials):
            key = (
                d.config.preset,
                d.config.scene.n_particles,
                float(d.trials["w_over_d"][k]),
                float(d.trials["g"][k]),
                int(d.trials["seed"][k]),
            )
            if key not in shadow:
                continue
            c, j = shadow[key]
            a, b = c.result(j), d.result(k)
            ended_there = a.steps_certified >= 0
            same = (
                a.outcome == b.outcome
                and a.n_remaining == b.n_remaining
                and np.array_equal(a.final_ids, b.final_ids)
                and np.array_equal(a.arch_ids, b.arch_ids)
                and a.exit_times.tobytes() == b.exit_times.tobytes()
            )
            if ended_there:
                same = same and b.steps == a.steps_certified and b.t_end == a.t_certified
            else:
                same = same and b.steps == a.steps and b.t_end == a.t_end
            compared += 1
            if not same:
                bad += 1
                print(f"mismatch: {key}", file=sys.stderr)
    return compared, bad


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("archives", nargs="+", help="archives of threshold runs")
    parser.add_argument("--against", nargs="*", default=[], help="archives of the same trials run certified")
    args = parser.parse_args(argv)
    rows = _rows(args.archives)
    head = (
        f"{'preset':10} {'solver':8} {'N':>4} {'w/d':>4} {'g':>5} {'trials':>6} {'clogged':>7} {'certified':>9} "
        f"{'mismatch':>8} {'missed':>6} {'saved/clog mean':>15} {'median':>7} {'of steps':>8}"
    )
    print(head)
    for r in rows:
        s = r["saved"]
        print(
            f"{r['preset']:10} {r['solver']:8} {r['N']:>4} {r['w_over_d']:>4g} {r['g']:>5g} {r['trials']:>6} {r['clogged']:>7} "
            f"{r['certified']:>9} {r['mismatches']:>8} {r['missed']:>6} {s.mean() if len(s) else 0:>15.0f} "
            f"{np.median(s) if len(s) else 0:>7.0f} {s.sum() / max(r['steps'], 1):>8.1%}"
        )
    saved = np.concatenate([r["saved"] for r in rows])
    total = {k: sum(r[k] for r in rows) for k in ("trials", "clogged", "certified", "mismatches", "missed", "steps")}
    print(
        f"total: {total['trials']} trials, {total['clogged']} clogged, {total['certified']} certified, "
        f"{total['mismatches']} mismatches, {total['missed']} clogs missed; steps saved per clog: "
        f"mean {saved.mean() if len(saved) else 0:.0f}, median {np.median(saved) if len(saved) else 0:.0f}; "
        f"{saved.sum() / max(total['steps'], 1):.1%} of all {total['steps']:.3g} steps"
    )
    bad = total["mismatches"]
    if args.against:
        compared, wrong = _against(args.archives, args.against)
        print(f"against certified runs: {compared} trials compared, {wrong} mismatches")
        bad += wrong
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
