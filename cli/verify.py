"""`hopper verify FILE`: replay archived trials and check they come out identical."""

from __future__ import annotations

import os
from pathlib import Path
from typing import List, Optional

import typer

from hopper.cli.common import console, err_console, fail, user_errors

EXIT_MISMATCH = 1
EXIT_UNVERIFIED = 3
"""Nothing differed, but some trials could not be replayed here (e.g. CUDA trials
on a machine without CUDA)."""


@user_errors
def verify(
    file: Path = typer.Argument(..., help="Campaign archive (.h5)."),
    trial: Optional[List[int]] = typer.Option(
        None, "--trial", "-k", help="Trial index to replay (repeatable; negative counts from the end) (default: all)."
    ),
    workers: int = typer.Option(1, "--workers", help="Worker processes for CPU trials (default 1; 0: one per core)."),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="Print only mismatches, skips and the verdict."),
) -> None:
    """Replay recorded trials from the archive's configuration and seeds on the recorded
    kind of device; check outcome, steps, exit times, final state and arch bit for bit.

    Exit status: 0 all identical, 1 a mismatch, 3 some trials could not be replayed here.
    """
    from hopper.cli.common import UserError
    from hopper.verify import MISMATCH, OK, SKIPPED, verify_archive

    if workers < 0:
        raise fail(f"--workers must be >= 0, got {workers}")
    n_workers = workers or os.cpu_count() or 1
    selected = list(trial) if trial else None
    verbose = not quiet

    def on_check(check):
        if check.status == MISMATCH:
            console.print(f"[bold red]MISMATCH[/] {check.describe()}:", highlight=False)
            for line in check.differences:
                console.print(f"    {line}", highlight=False)
        elif check.status == SKIPPED:
            console.print(f"[bold yellow]NOT CHECKED[/] {check.describe()}: {check.note}", highlight=False)
        elif verbose:
            console.print(f"[green]identical[/] {check.describe()}", highlight=False)

    try:
        report = verify_archive(file, selected, n_workers, on_check)
    except IndexError as exc:
        raise UserError(str(exc)) from None
    for warning in report.warnings:
        err_console.print(f"[bold yellow]warning:[/] {warning}", highlight=False)
    total = len(report.checks)
    ok, bad, skipped = report.count(OK), report.count(MISMATCH), report.count(SKIPPED)
    if total == 0:
        raise fail(f"{file} holds no trials to verify", code=EXIT_UNVERIFIED)
    if bad:
        raise fail(
            f"{bad} of {total} trials of {file} did not replay identically (see above); {ok} identical, {skipped} not checked",
            code=EXIT_MISMATCH,
        )
    if skipped:
        raise fail(
            f"{skipped} of {total} trials of {file} could not be replayed on this machine (see above); {ok} identical: not verified",
            code=EXIT_UNVERIFIED,
        )
    console.print(f"verified: all {total} trials of {file} replayed identically", highlight=False)


def register(app: typer.Typer) -> None:
    app.command("verify")(verify)
