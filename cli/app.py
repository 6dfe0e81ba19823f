"""The `hopper` command: thin Typer commands over importable functions.

Each command lives in its own module, `hopper.cli.<name>`, which exposes
`register(app)`; the work itself is done by plain functions in `hopper.*`.
"""

from __future__ import annotations

import importlib

import typer

from hopper.cli.common import UserError, fail

app = typer.Typer(
    name="hopper",
    help="Soft particles clogging two-dimensional hoppers: simulate, archive, analyse.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    rich_markup_mode=None,  # help texts write defaults as [default]; not markup
    context_settings={"help_option_names": ["-h", "--help"]},  # subcommands inherit it
)


def _print_version(value: bool) -> None:
    if value:
        from hopper import __version__

        typer.echo(f"hopper {__version__}")
        raise typer.Exit()


@app.callback()
def _options(
    version: bool = typer.Option(
        False, "--version", callback=_print_version, is_eager=True, help="Print hopper's version and exit."
    ),
) -> None:
    pass


# The command modules import only typer and rich at the top (NumPy, h5py,
# matplotlib, SciPy and Warp inside the commands), so that `hopper --help` and a
# command's --help start quickly.
COMMAND_MODULES = ("sim", "sweep", "verify", "info", "fit", "claims", "compare", "figures", "show", "export", "bench")

for _name in COMMAND_MODULES:
    importlib.import_module(f"hopper.cli.{_name}").register(app)


def main() -> None:
    """Console entry point: known errors and OSErrors become one line and a non-zero exit."""
    from hopper.archive import ArchiveError
    from hopper.config import ConfigError
    from hopper.outputs import os_error_text

    try:
        app()
    except (UserError, ConfigError, ArchiveError) as exc:
        raise SystemExit(fail(str(exc)).exit_code)
    except OSError as exc:
        raise SystemExit(fail(os_error_text(exc)).exit_code)


if __name__ == "__main__":
    main()
