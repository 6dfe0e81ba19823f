"""`hopper compare A B`: two campaigns of the same conditions, trial by trial and per condition.

The work is done by :func:`hopper.analysis.compare.compare_campaigns`.
"""

from __future__ import annotations

import json
from pathlib import Path

import typer

from hopper.cli.common import console, fail, print_table


def compare(
    first: Path = typer.Argument(..., help="Campaign archive A (.h5)."),
    second: Path = typer.Argument(..., help="Campaign archive B (.h5)."),
    as_json: bool = typer.Option(False, "--json", help="Print the comparison as JSON instead of tables."),
) -> None:
    """Compare two campaigns (CPU against CUDA, one solver against another): the
    trials of the same (w/d, g, N, seed), and P_clog per condition with an exact
    test for a difference (McNemar on paired seeds, else Fisher)."""
    from rich.table import Table

    from hopper.analysis.compare import compare_campaigns, interval_text
    from hopper.archive import ArchiveError, open_archive

    try:
        a, b = open_archive(first), open_archive(second)
    except ArchiveError as exc:
        raise fail(str(exc)) from None
    c = compare_campaigns(a, b)
    if not any(r.trials_a and r.trials_b for r in c.conditions):

        def held(side: str) -> str:
            conds = sorted({(r.w_over_d, r.g, r.n_particles) for r in c.conditions if getattr(r, f"trials_{side}")})
            shown = ", ".join(f"w/d={w:g} g={g:g} N={n}" for w, g, n in conds[:3]) or "no trials"
            return shown + (f" and {len(conds) - 3} more" if len(conds) > 3 else "")

        raise fail(
            f"{first} and {second} share no condition (w/d, g, N), so there is nothing to compare: "
            f"A holds {held('a')}; B holds {held('b')}"
        )
    if as_json:
        rows = [dict(vars(r), p_clog_a=r.p_clog_a, p_clog_b=r.p_clog_b) for r in c.conditions]
        body = {k: v for k, v in vars(c).items() if k != "conditions"}
        print(json.dumps({**body, "conditions": rows}, indent=2, default=float))
        return
    console.print(
        f"{c.common} trials in both ({c.only_a} only in A, {c.only_b} only in B): same outcome {c.same_outcome}, "
        f"same particles left {c.same_n_remaining}, bit-identical {c.identical}",
        highlight=False,
    )
    table = Table(title="P_clog per condition (95% Wilson intervals)", title_justify="left")
    for col in ("w/d", "g/F0", "N0", "A", "B", "paired", "clog in A only / B only", "p", "test"):
        table.add_column(col, justify="right")
    for r in c.conditions:
        table.add_row(
            f"{r.w_over_d:g}", f"{r.g:g}", str(r.n_particles), interval_text(r.clogged_a, r.trials_a),
            interval_text(r.clogged_b, r.trials_b), str(r.paired), f"{r.discordant[0]} / {r.discordant[1]}",
            f"{r.p_value:.2g}", r.test,
        )  # fmt: skip
    print_table(table, keep=3)
    for w, g, n, seed, oa, ob in c.differing:
        console.print(f"differs: w/d={w:g} g={g:g} N={n} seed={seed}: {oa} in A, {ob} in B", highlight=False)


def register(app: typer.Typer) -> None:
    app.command("compare")(compare)
