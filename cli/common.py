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
    """Decorate a command so that known errors end it with one line and exit 2."""
    import functools

    @functools.wraps(command)
    def wrapper(*args, **kwargs):
        from hopper.archive import ArchiveError
        from hopper.config import ConfigError

        try:
            return command(*args, **kwargs)
        except (UserError, ConfigError, ArchiveError) as exc:
            raise fail(str(exc)) from None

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
