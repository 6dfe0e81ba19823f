"""`hopper claims [SPEC] --out DIR`: the claims page of docs/reproduction.md from the archives.

The work is done by :mod:`hopper.analysis.claims`; the spec (archive/claims.toml)
says which claims, on which archives.
"""

from __future__ import annotations

from pathlib import Path

import typer

from hopper.cli.common import console, err_console, fail


def claims(
    spec: Path = typer.Argument(Path("archive/claims.toml"), help="The claims file (TOML): campaigns and claims."),
    out: Path = typer.Option(Path("docs"), "--out", "-o", help="Folder for reproduction.md, claims.json and figures/claims/."),
    check: bool = typer.Option(
        False, "--check", help="Write nothing: recompute and exit 1 if the files in OUT disagree with the archives."
    ),
) -> None:
    """Recompute every claim from its archives; write the page (one table, a paragraph and a
    figure per claim) and claims.json, or with --check compare them."""
    from hopper.analysis.claims import ClaimsError, check_claims, write_claims

    try:
        if check:
            problems = check_claims(spec, out)
            for line in problems:
                err_console.print(f"[yellow]differs:[/] {line}", highlight=False, soft_wrap=True)
            if problems:
                raise fail(f"{len(problems)} disagreement(s); rerun `hopper claims {spec} --out {out}`", code=1)
            console.print(f"{out}: every claim agrees with the archives", highlight=False)
            return
        written = write_claims(spec, out)
    except ClaimsError as exc:
        raise fail(str(exc)) from None
    except OSError as exc:
        raise fail(f"cannot write to {out}: {exc.strerror or exc}") from None
    console.print(f"wrote {len(written)} files to {out}", highlight=False)


def register(app: typer.Typer) -> None:
    app.command("claims")(claims)
