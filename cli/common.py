"""Shared CLI plumbing: one-line errors, consoles, progress."""

from __future__ import annotations

import sys
import time

import typer
from rich.console import Console

console = Console()
err_console = Console(stderr=True)


class UserError(Exception):
    """Bad input from the user: printed as one line, exit code 2, no traceback."""


def fail(message: str, code: int = 2) -> "typer.Exit":
    """Print `error: message` on stderr and return an Exit to raise."""
    from rich.markup import escape

    err_console.print(f"[bold red]error:[/] {escape(message)}", highlight=False, soft_wrap=True)
    return typer.Exit(code)


def command_line() -> str:
    return " ".join(["hopper", *sys.argv[1:]])


def user_errors(command):
    """Decorate a command so that known errors, and any OSError, end it with one
    line and exit 2."""
    import functools

    @functools.wraps(command)
    def wrapper(*args, **kwargs):
        from hopper.archive import ArchiveError
        from hopper.config import ConfigError
        from hopper.outputs import os_error_text

        try:
            return command(*args, **kwargs)
        except (UserError, ConfigError, ArchiveError) as exc:
            raise fail(str(exc)) from None
        except OSError as exc:  # a full disk, a folder gone mid-run, ...
            raise fail(os_error_text(exc)) from None

    return wrapper


LOG_PROGRESS_EVERY = 60.0
"""Seconds between progress lines when stderr is not a terminal (nohup, a batch job)."""


class LogProgress:
    """What rich's Progress offers the CLI (add_task, advance, console), for a
    stderr that is a file: rich draws no live bar there and would print only the
    final state, leaving an hours-long campaign's log silent.  Prints one line per
    task at most every LOG_PROGRESS_EVERY seconds and when a task completes:
    done / total, elapsed time and a linear estimate of the time left."""

    def __init__(self, console: Console, every: float = LOG_PROGRESS_EVERY, clock=time.monotonic):
        self.console, self.every, self.clock = console, every, clock
        self.tasks: list[dict] = []

    def __enter__(self) -> "LogProgress":
        return self

    def __exit__(self, *exc) -> None:
        return None

    def add_task(self, description: str, total: int) -> int:
        now = self.clock()
        self.tasks.append({"description": description, "total": total, "done": 0, "start": now, "last": now})
        return len(self.tasks) - 1

    def advance(self, task: int, n: int = 1) -> None:
        t = self.tasks[task]
        t["done"] += n
        now = self.clock()
        if now - t["last"] < self.every and t["done"] < t["total"]:
            return
        t["last"] = now
        elapsed = now - t["start"]
        line = f"{t['description']}: {t['done']}/{t['total']} trials, {_hms(elapsed)} elapsed"
        if 0 < t["done"] < t["total"]:
            line += f", ~{_hms(elapsed * (t['total'] - t['done']) / t['done'])} left"
        self.console.print(line, highlight=False, soft_wrap=True)


def _hms(seconds: float) -> str:
    s = int(round(seconds))
    return f"{s // 3600}:{s % 3600 // 60:02d}:{s % 60:02d}"


def trial_progress():
    """A progress display for trials on stderr: rich's live bar on a terminal,
    LogProgress's periodic lines otherwise."""
    if err_console.is_terminal:
        from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

        columns = (TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn())
        return Progress(*columns, console=err_console, transient=False)
    return LogProgress(err_console)


def warn_seed_holes(paths, leading_seeds: bool) -> None:
    """One line on stderr per archive whose conditions have holes in their sweep's
    seed sequence (:meth:`hopper.archive.Campaign.seed_coverage`): with
    leading_seeds, how many trials the analysis keeps; without, why the held
    trials may be biased and what to do."""
    from hopper.archive import open_archive

    for path in paths:
        coverage = [c for c in open_archive(path).seed_coverage() if c.has_holes]
        if not coverage:
            continue
        name = getattr(path, "name", str(path))
        if leading_seeds:
            kept, held = sum(c.leading for c in coverage), sum(c.held for c in coverage)
            err_console.print(f"[yellow]note:[/] {name}: --leading-seeds keeps {kept} of the {held} trials of its "
                              f"{len(coverage)} condition(s) with holes in their seeds", highlight=False, soft_wrap=True)
            continue
        shown = ", ".join(f"w/d {c.w_over_d:g} g {c.g:g} (k = 0 .. {c.held + c.missing - 1}: {c.missing} missing, "
                          f"0 .. {c.leading - 1} complete)" for c in coverage[:3])
        more = f" and {len(coverage) - 3} more" if len(coverage) > 3 else ""
        err_console.print(
            f"[yellow]warning:[/] {name}: holes in the seed sequence at {shown}{more}. Trials still running when a "
            "launch stopped are missing, so the held ones over-represent quick outcomes (or the missing were stopped "
            "as unstable): finish with `hopper sweep --resume`, or analyse with --leading-seeds",
            highlight=False, soft_wrap=True,
        )
