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


def level_option():
    """--level, shared by `hopper fit` and `hopper figures`."""
    return typer.Option(0.90, "--level", min=0.5, max=0.999, help="Confidence level of the Gompertz intervals.")


def leading_seeds_option():
    """--leading-seeds, shared by `hopper fit` and `hopper figures`."""
    return typer.Option(
        False,
        "--leading-seeds",
        help="Analyse of each condition only its trials before the first hole in its sweep's seed sequence (k = 0 .. n-1): an unbiased subset of a campaign whose launch stopped before its slow trials ended (see `hopper info`).",
    )


def across_numerics_option():
    """--across-numerics, shared by `hopper fit` and `hopper figures`."""
    return typer.Option(
        False,
        "--across-numerics",
        help="Analyse archives that differ only in their numerics (integrator, dt, solver) as one campaign, e.g. a g-sweep run with RK4 at large g and the implicit method at small g; each (w/d, g) must come from one method.",
    )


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
    """What rich's Progress offers the CLI (add_task, advance, update, console),
    for a stderr that is a file: rich draws no live bar there and would print
    only the final state, leaving an hours-long campaign's log silent.  Prints
    one line per task at most every LOG_PROGRESS_EVERY seconds and when a task
    completes: done / total, the task's `running` field if any, elapsed time and
    a linear estimate of the time left."""

    def __init__(self, console: Console, every: float = LOG_PROGRESS_EVERY, clock=time.monotonic):
        self.console, self.every, self.clock = console, every, clock
        self.tasks: list[dict] = []

    def __enter__(self) -> "LogProgress":
        return self

    def __exit__(self, *exc) -> None:
        return None

    def add_task(self, description: str, total: float, unit: str = "trials", **fields) -> int:
        now = self.clock()
        self.tasks.append({"description": description, "total": total, "done": 0, "unit": unit, "fields": fields,
                           "start": now, "last": now})  # fmt: skip
        return len(self.tasks) - 1

    def advance(self, task: int, n: float = 1) -> None:
        self.tasks[task]["done"] += n
        self._report(self.tasks[task])

    def update(self, task: int, completed: float | None = None, **fields) -> None:
        t = self.tasks[task]
        if completed is not None:
            t["done"] = completed
        t["fields"].update(fields)
        self._report(t)

    def _report(self, t: dict) -> None:
        now = self.clock()
        complete = t["done"] >= t["total"]
        if t.get("reported_complete") or (now - t["last"] < self.every and not complete):
            return
        t["last"], t["reported_complete"] = now, complete
        elapsed = now - t["start"]
        line = f"{t['description']}: {int(t['done'] + 1e-9)}/{t['total']} {t['unit']}"
        if t["fields"].get("running") and t["done"] < t["total"]:
            line += f" ({t['fields']['running']})"
        line += f", {_hms(elapsed)} elapsed"
        if 0 < t["done"] < t["total"]:
            line += f", ~{_hms(elapsed * (t['total'] - t['done']) / t['done'])} left"
        self.console.print(line, highlight=False, soft_wrap=True)


def _hms(seconds: float) -> str:
    s = int(round(seconds))
    return f"{s // 3600}:{s % 3600 // 60:02d}:{s % 60:02d}"


def trial_progress():
    """A progress display for trials on stderr: rich's live bar on a terminal
    (trials done, particles out of the running ones, elapsed time and the time
    left), LogProgress's periodic lines otherwise.  Drive it with TrialBar."""
    if err_console.is_terminal:
        from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

        columns = (
            TextColumn("[bold]{task.description}"),
            BarColumn(bar_width=20),
            TextColumn("{task.fields[count]}"),
            TextColumn("{task.fields[running]}"),
            TimeElapsedColumn(),
            TextColumn("eta"),
            TimeRemainingColumn(),
        )
        return Progress(*columns, console=err_console, transient=False)
    return LogProgress(err_console)


class TrialBar:
    """One progress task for a run of `total` trials: whole trials ended
    (:meth:`ended`) and the particles out of those still running
    (:meth:`in_trial`, a :data:`hopper.progress.ProgressSink`), so that the bar
    and its time left move within long trials, not only when one ends.  A
    running trial counts as the fraction n/N0 of its particles out."""

    def __init__(self, progress, description: str, total: int):
        self.progress, self.total = progress, total
        self.done = 0
        self.running: dict = {}
        self.finished: set = set()
        self.task = progress.add_task(description, total=total, count=f"0/{total} trials", running="")

    def ended(self, keys) -> None:
        """Trials (w/d, g, seed) that ended (archived or failed)."""
        keys = list(keys)
        for key in keys:
            self.running.pop(key, None)
            self.finished.add(key)
        self.done += len(keys)
        self._show()

    def in_trial(self, key, n_out: int, n_particles: int, settling: bool) -> None:
        if key in self.finished:  # a report that arrived after the trial's result
            return
        self.running[key] = (n_out, n_particles, settling)
        self._show()

    def _show(self) -> None:
        flowing = [(n, n0) for n, n0, settling in self.running.values() if not settling]
        parts = []
        if flowing:
            out, of = sum(n for n, _ in flowing), sum(n0 for _, n0 in flowing)
            parts.append(f"{len(flowing)} flowing: {out}/{of} out")
        if len(flowing) < len(self.running):
            parts.append(f"{len(self.running) - len(flowing)} settling")
        partial = sum(n / n0 for n, n0 in flowing if n0)
        self.progress.update(
            self.task,
            completed=min(self.total, self.done + partial),
            count=f"{self.done}/{self.total} trials",
            running=", ".join(parts),
        )


class frame_progress:
    """A context for rendering `total` frames: yields progress(done, total) for
    :func:`hopper.render.render_movie`; rich's bar on a terminal (cleared at the
    end), LogProgress's lines otherwise."""

    def __init__(self, description: str, total: int):
        self.description, self.total = description, total

    def __enter__(self):
        if err_console.is_terminal:
            from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

            self.bar = Progress(TextColumn("{task.description}"), BarColumn(bar_width=24), MofNCompleteColumn(),
                                TextColumn("frames"), TimeElapsedColumn(), TextColumn("eta"), TimeRemainingColumn(),
                                console=err_console, transient=True)  # fmt: skip
        else:
            self.bar = LogProgress(err_console)
        self.bar.__enter__()
        task = self.bar.add_task(self.description, total=self.total, **({} if err_console.is_terminal else {"unit": "frames"}))
        return lambda done, total: self.bar.update(task, completed=done)

    def __exit__(self, *exc):
        return self.bar.__exit__(*exc)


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
            err_console.print(
                f"[yellow]note:[/] {name}: --leading-seeds keeps {kept} of the {held} trials of its "
                f"{len(coverage)} condition(s) with holes in their seeds",
                highlight=False,
                soft_wrap=True,
            )
            continue
        shown = ", ".join(
            f"w/d {c.w_over_d:g} g {c.g:g} (k = 0 .. {c.held + c.missing - 1}: {c.missing} missing, "
            f"0 .. {c.leading - 1} complete)"
            for c in coverage[:3]
        )
        more = f" and {len(coverage) - 3} more" if len(coverage) > 3 else ""
        err_console.print(
            f"[yellow]warning:[/] {name}: holes in the seed sequence at {shown}{more}. Trials still running when a "
            "launch stopped are missing, so the held ones over-represent quick outcomes (or the missing were stopped "
            "as unstable): finish with `hopper sweep --resume`, or analyse with --leading-seeds",
            highlight=False,
            soft_wrap=True,
        )


def print_table(table, keep: int = 0, out: Console | None = None) -> None:
    """Print a rich Table on `out` (default: stdout's console) without wrapping or
    cutting a number: when its natural width is more than the console's, its
    title and then several tables of the same rows, each with the first `keep`
    columns (the row's key, e.g. w/d, g, N0) and as many of the others as fit
    (columns empty on every row left out)."""
    from rich.measure import Measurement
    from rich.table import Table

    out = out or console
    columns = table.columns

    def part(indices: list[int], title) -> Table:
        t = Table(title=title, box=table.box, show_lines=table.show_lines)
        for i in indices:
            c = columns[i]
            t.add_column(c.header, justify=c.justify, no_wrap=True, overflow="fold")
        for row in zip(*(list(columns[i].cells) for i in indices)):
            t.add_row(*row)
        return t

    unbounded = out.options.update_width(100_000)

    def width(indices: list[int]) -> int:
        return Measurement.get(out, unbounded, part(indices, None)).maximum

    every = list(range(len(columns)))
    if width(every) <= out.width or len(columns) <= keep + 1:
        groups = [every[keep:]]
    else:
        # a column with nothing in it (e.g. notes on no row) is left out of the parts
        rest = [i for i in every[keep:] if any(str(cell).strip() for cell in columns[i].cells)]
        groups = [[]]
        for i in rest:
            if groups[-1] and width(every[:keep] + groups[-1] + [i]) > out.width:
                groups.append([])
            groups[-1].append(i)
    if table.title:  # on a line of its own: a table wraps its title to the table's width
        out.print(table.title, style="table.title", highlight=False)
    for group in groups:
        out.print(part(every[:keep] + group, None))
