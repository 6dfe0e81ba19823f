"""Shared CLI plumbing: one-line errors, consoles."""

from __future__ import annotations

import sys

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
