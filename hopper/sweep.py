"""Sweeps: grids of conditions, reproducible seeds, crash-safe execution, resume, Dask.

A sweep runs ``trials`` trials at every point of a grid over w/d x g, with every
other field of the configuration fixed or itself a grid axis.  ``docs/campaigns.md``
is the user's guide; the decisions are:

Archives.  One archive holds one base configuration (``append_trials`` refuses
another), so the w/d x g grid lives inside an archive and every other axis (N,
preset, solver, dt, ...) produces one archive per value combination, named
``STEM_N800_solver-lagged.h5`` after the axes that have more than one value.

Seeds (:func:`trial_seed`).  Trial k of condition (w/d, g) gets
``condition_base_seed(campaign_seed, w/d, g) + k``, the base being 61 bits of a
SHA-256 of the campaign seed and the condition's exact values.  So a trial's seed
depends only on (campaign seed, w/d, g, k): not on the grid's other points or
order, nor on N, preset or solver (archives of one sweep that differ only in a
model axis are compared on the same seeds), and the trials of different conditions
are independent (base + k per condition would give trial k of every condition the
same radii).  The derivation is recorded in every append's provenance
(``seed_derivation``, ``sweep_campaign_seed``).

Crash safety.  Workers write each finished trial at once to a *shard*, a small
archive of their own in ``ARCHIVE.shards/`` (atomic: ``append_trials`` writes a
temporary file and renames it).  The client merges shards into the campaign
archive (one atomic ``append_trials`` per worker provenance, dropping any trial
the campaign already holds) and deletes them afterwards; merges are spaced so
that they take at most ~1/``merge_factor`` of the time.  A sweep killed at any
moment leaves the campaign archive as of its last merge plus whole shards;
``resume`` first merges the leftover shards, then runs only the (condition, seed)
pairs still missing.  Deduplication at the merge makes a trial that was run twice
(a Dask retry, an orphaned worker) harmless.  A lock file in the shard folder
keeps two sweeps from writing one archive.

Execution (:func:`run_sweep`).  Tasks are batches of (w/d, g, seed) trials of
one archive, taken round-robin over its conditions (a partial sweep has even
counts per point); on the CPU one trial per task, on CUDA up to a launch's worth
of every condition together (a batch may mix conditions: one launch of 2,000
trials keeps the GPU busier than ten of 200), largest g first, so that a launch
does not hold fast trials of large g beside slow ones of small g.  ``inline`` runs them in this
process, ``processes`` in one spawned worker process per core (Warp's CPU
kernels are single-threaded), ``dask`` on a Dask cluster: the one at
``scheduler`` or a LocalCluster of ``workers`` single-threaded processes.  A CPU
worker runs a task one trial at a time (each archived at once); a CUDA worker
runs its whole batch in one launch and archives trials to its shard as they end
(at most every ``SHARD_FLUSH_SECONDS``), so a killed launch loses only the
trials still running.

Checkpoints.  A batch task also writes the state of its running trials to
``ARCHIVE.shards/*.ckpt`` every ``CHECKPOINT_SECONDS`` (after flushing the trials
that ended, so a trial is never both archived and checkpointed as running; atomic
like a shard).  ``resume`` continues each checkpointed trial from its latest
checkpoint (same configuration and device kind only; otherwise it reruns the
trial from its start), bit for bit what the uninterrupted launch would have done
(tests/test_engine.py, tests/test_sweep.py).  An 800-particle clog at g = 1e-2
runs ~1e6 steps: without checkpoints a GPU allocation shorter than the slowest trial
would never finish a campaign.  Checkpoints are dropped once their trial is archived.
"""

from __future__ import annotations

import contextlib
import itertools
import json
import math
import multiprocessing
import os
import re
import time
import typing
import uuid
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any

import numpy as np

from hopper.config import ConfigError, Numerics, Physics, Protocol, Scene, SimConfig, preset, validate
from hopper.seeds import MAX_TRIALS, SEED_DERIVATION, condition_base_seed, condition_seeds, trial_seed  # noqa: F401 (re-exported)

# -- errors -------------------------------------------------------------------


class SweepError(ConfigError):
    """A sweep cannot run as asked (one-line message for the CLI)."""


# -- seeds --------------------------------------------------------------------
# (the derivation lives in hopper.seeds, which the archive's readers share)

MAX_CAMPAIGN_SEED = 2**63 - 1
MAX_AXIS_VALUES = 10_000
MAX_PLANNED = 100_000_000


# -- configuration fields -------------------------------------------------------

SECTIONS: dict[str, type] = {"scene": Scene, "physics": Physics, "numerics": Numerics, "protocol": Protocol}
GRID_FIELDS = {"scene.w_over_d": "w_over_d", "physics.g": "g"}
"""Fields that are the archive's grid: set at the top level, not in their section."""


@dataclass(frozen=True)
class FieldKind:
    """How one configuration field's value is parsed: 'int', 'float', 'str' or 'bool'."""

    key: str
    kind: str
    optional: bool = False
    """None allowed (written 'none')."""


def _field_kinds() -> dict[str, FieldKind]:
    kinds: dict[str, FieldKind] = {}
    for section, klass in SECTIONS.items():
        hints = typing.get_type_hints(klass)
        for f in fields(klass):
            hint = hints[f.name]
            args = [a for a in typing.get_args(hint) if a is not type(None)]
            optional = type(None) in typing.get_args(hint)
            base = args[0] if optional and len(args) == 1 else hint
            kind = {int: "int", float: "float", str: "str", bool: "bool"}.get(base)
            if kind is None:  # a field type this parser does not know: not settable
                continue
            kinds[f"{section}.{f.name}"] = FieldKind(f"{section}.{f.name}", kind, optional)
    return kinds


FIELD_KINDS = _field_kinds()

CLI_FIELDS = {
    "particles": "scene.n_particles",
    "half_width": "scene.half_width",
    "wall_angle": "scene.wall_angle_deg",
    "dt": "numerics.dt",
    "solver": "numerics.solver",
    "integrator": "numerics.integrator",
    "precision": "numerics.precision",
    "tol": "numerics.tol",
    "max_time": "protocol.max_time",
}
"""`hopper sweep` option (python name) -> configuration field."""

AXIS_LABELS = {"scene.n_particles": "N"}
"""Short labels in archive names (others: the field name and a dash)."""


# -- parsing values -------------------------------------------------------------

_RANGE = re.compile(r"^\s*([^:]+):([^:]+):([^:]+)(?::(log|lin))?\s*$")


def _describe(kind: FieldKind | str) -> str:
    k = kind.kind if isinstance(kind, FieldKind) else kind
    text = {"int": "an integer", "float": "a finite number", "str": "a string", "bool": "true or false"}[k]
    if isinstance(kind, FieldKind) and kind.optional:
        text += " or 'none'"
    return text


def _tidy(x: float) -> float:
    """Round a computed grid value to 12 significant digits (0.6 rather than
    0.6000000000000001), so that grid values look and compare as typed."""
    return float(f"{x:.12g}")


def _range_values(start: float, stop: float, num: Any, log: bool, where: str) -> list[float]:
    if not isinstance(num, int) or isinstance(num, bool):
        raise SweepError(f"{where}: the number of values of a range must be an integer, got {num!r}")
    if num < 2 or num > MAX_AXIS_VALUES:
        raise SweepError(f"{where}: a range needs 2 to {MAX_AXIS_VALUES} values, got {num}; give a single value as itself")
    for name, v in (("start", start), ("stop", stop)):
        if not math.isfinite(v):
            raise SweepError(f"{where}: range {name} must be a finite number, got {v!r}")
    if log:
        if start <= 0 or stop <= 0:
            raise SweepError(f"{where}: a log range needs positive start and stop, got {start!r} and {stop!r}")
        values = np.geomspace(start, stop, num)
    else:
        values = np.linspace(start, stop, num)
    out = [_tidy(v) for v in values]
    out[0], out[-1] = float(start), float(stop)
    return out


def _scalar_from_text(text: str, kind: FieldKind | str, where: str) -> Any:
    k = kind.kind if isinstance(kind, FieldKind) else kind
    t = text.strip()
    if isinstance(kind, FieldKind) and kind.optional and t.lower() == "none":
        return None
    try:
        if k == "int":
            if not re.fullmatch(r"[+-]?\d+", t):
                raise ValueError
            return int(t)
        if k == "float":
            v = float(t)
            if not math.isfinite(v):
                raise ValueError
            return v
        if k == "bool":
            lowered = t.lower()
            if lowered in ("true", "yes", "1"):
                return True
            if lowered in ("false", "no", "0"):
                return False
            raise ValueError
        if not t:
            raise ValueError
        return t
    except ValueError:
        raise SweepError(f"{where}: expected {_describe(kind)}, got {text!r}") from None


def parse_values(text: str, kind: FieldKind | str, where: str) -> tuple:
    """Values of an option: 'a,b,c', where each item may also be a range
    'start:stop:num' (num values, ends included) or 'start:stop:num:log'
    (geometric); ranges only for real-valued fields."""
    if not isinstance(text, str) or not text.strip():
        raise SweepError(f"{where}: expected one or more values separated by commas, got {text!r}")
    k = kind.kind if isinstance(kind, FieldKind) else kind
    values: list = []
    for item in text.split(","):
        m = _RANGE.match(item)
        if m:
            if k != "float":
                raise SweepError(f"{where}: ranges start:stop:num are for real-valued options, got {item.strip()!r}")
            start = _scalar_from_text(m.group(1), "float", where)
            stop = _scalar_from_text(m.group(2), "float", where)
            num = _scalar_from_text(m.group(3), "int", where)
            values.extend(_range_values(start, stop, num, m.group(4) == "log", where))
        else:
            values.append(_scalar_from_text(item, kind, where))
    return _unique(values, where)


def _scalar_from_toml(value: Any, kind: FieldKind | str, where: str) -> Any:
    k = kind.kind if isinstance(kind, FieldKind) else kind
    if isinstance(kind, FieldKind) and kind.optional and isinstance(value, str) and value.strip().lower() == "none":
        return None
    ok = {
        "int": isinstance(value, int) and not isinstance(value, bool),
        "float": isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value),
        "str": isinstance(value, str) and bool(value.strip()),
        "bool": isinstance(value, bool),
    }[k]
    if not ok:
        raise SweepError(f"{where}: expected {_describe(kind)}, got {value!r}")
    return float(value) if k == "float" else value


def toml_values(value: Any, kind: FieldKind | str, where: str) -> tuple:
    """Values of a TOML key: a scalar, an array of scalars, a table
    {start, stop, num, log = false} (real-valued fields), or a string in the
    option syntax of :func:`parse_values` for real-valued fields."""
    k = kind.kind if isinstance(kind, FieldKind) else kind
    if isinstance(value, dict):
        if k != "float":
            raise SweepError(f"{where}: a range table is for real-valued fields, got {value!r}")
        unknown = set(value) - {"start", "stop", "num", "log"}
        missing = {"start", "stop", "num"} - set(value)
        if unknown or missing:
            raise SweepError(f"{where}: a range table has keys start, stop, num and optionally log, got {sorted(value)}")
        log = value.get("log", False)
        if not isinstance(log, bool):
            raise SweepError(f"{where}: log must be true or false, got {log!r}")
        start = _scalar_from_toml(value["start"], "float", f"{where}.start")
        stop = _scalar_from_toml(value["stop"], "float", f"{where}.stop")
        return _unique(_range_values(start, stop, value["num"], log, where), where)
    if isinstance(value, list):
        if not value:
            raise SweepError(f"{where}: the list of values is empty")
        if len(value) > MAX_AXIS_VALUES:
            raise SweepError(f"{where}: at most {MAX_AXIS_VALUES} values, got {len(value)}")
        return _unique([_scalar_from_toml(v, kind, f"{where}[{i}]") for i, v in enumerate(value)], where)
    if isinstance(value, str) and k == "float":
        return parse_values(value, kind, where)
    return (_scalar_from_toml(value, kind, where),)


def _unique(values: list, where: str) -> tuple:
    if len(values) > MAX_AXIS_VALUES:
        raise SweepError(f"{where}: at most {MAX_AXIS_VALUES} values, got {len(values)}")
    seen: list = []
    for v in values:
        if any(v == s and type(v) is type(s) for s in seen):
            raise SweepError(f"{where}: the value {v!r} is listed twice")
        seen.append(v)
    return tuple(values)


def _positive_int(value: Any, where: str, limit: int) -> int:
    if not isinstance(value, int) or isinstance(value, bool) or not 1 <= value <= limit:
        raise SweepError(f"{where}: expected an integer from 1 to {limit:,}, got {value!r}")
    return value


def _campaign_seed(value: Any, where: str) -> int:
    if not isinstance(value, int) or isinstance(value, bool) or not 0 <= value <= MAX_CAMPAIGN_SEED:
        raise SweepError(f"{where}: expected an integer from 0 to 2**63 - 1, got {value!r}")
    return value


def _archive_name(value: Any, where: str) -> str:
    if not isinstance(value, str) or not value.strip():
        raise SweepError(f"{where}: expected a file name ending in .h5 or .hdf5, got {value!r}")
    if Path(value).suffix not in (".h5", ".hdf5"):
        raise SweepError(f"{where}: the archive must end in .h5 or .hdf5, got {value!r}")
    return value


# -- the sweep specification --------------------------------------------------


@dataclass(frozen=True)
class SweepSpec:
    """What to run: a grid, trials per point, a campaign seed, where to write.

    ``settings`` maps configuration fields ('scene.n_particles', ...) to their
    values; a field with more than one value is an axis that makes one archive per
    value (see the module docstring).  ``preset`` likewise.
    """

    out: str = "sweep.h5"
    seed: int = 0
    trials: int = 1
    w_over_d: tuple[float, ...] = (1.6,)
    g: tuple[float, ...] = (1e-2,)
    preset: tuple[str, ...] = ("paper",)
    settings: tuple[tuple[str, tuple], ...] = ()

    def to_dict(self) -> dict[str, Any]:
        return {
            "out": self.out, "seed": self.seed, "trials": self.trials, "w_over_d": list(self.w_over_d),
            "g": list(self.g), "preset": list(self.preset), "settings": {k: list(v) for k, v in self.settings},
        }  # fmt: skip

    def axes(self) -> list[tuple[str, tuple]]:
        """The archive axes: (field or 'preset', values) with more than one value."""
        out = [("preset", self.preset)] if len(self.preset) > 1 else []
        return out + [(k, v) for k, v in self.settings if len(v) > 1]


TOP_LEVEL_KEYS = ("out", "seed", "trials", "w_over_d", "g", "preset", *SECTIONS)


def _load_toml(path: str | os.PathLike) -> dict[str, Any]:
    try:
        import tomllib  # Python >= 3.11
    except ImportError:  # pragma: no cover - Python 3.10
        try:
            import tomli as tomllib  # type: ignore[no-redef]
        except ImportError:
            raise SweepError("reading a sweep file needs Python >= 3.11 or the package tomli (pip install tomli)") from None
    try:
        with open(path, "rb") as f:
            return tomllib.load(f)
    except FileNotFoundError:
        raise SweepError(f"no such sweep file: {path}") from None
    except IsADirectoryError:
        raise SweepError(f"{path} is a folder, not a sweep file") from None
    except OSError as exc:
        raise SweepError(f"cannot read sweep file {path}: {exc.strerror or exc}") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise SweepError(f"{path} is not valid TOML: {' '.join(str(exc).split())}") from None


def spec_from_toml(path: str | os.PathLike) -> dict[str, Any]:
    """The sweep settings of a TOML file, checked, as keyword arguments of
    :func:`build_spec` (``docs/campaigns.md`` shows the format)."""
    where = os.fspath(path)
    data = _load_toml(path)
    unknown = sorted(set(data) - set(TOP_LEVEL_KEYS))
    if unknown:
        raise SweepError(f"{where}: unknown key(s) {', '.join(map(repr, unknown))}; known: {', '.join(TOP_LEVEL_KEYS)}")
    out: dict[str, Any] = {}
    if "out" in data:
        out["out"] = _archive_name(data["out"], f"{where}: out")
    if "seed" in data:
        out["seed"] = _campaign_seed(data["seed"], f"{where}: seed")
    if "trials" in data:
        out["trials"] = _positive_int(data["trials"], f"{where}: trials", MAX_TRIALS)
    for name in ("w_over_d", "g"):
        if name in data:
            out[name] = toml_values(data[name], "float", f"{where}: {name}")
    if "preset" in data:
        out["preset"] = toml_values(data["preset"], "str", f"{where}: preset")
    settings: dict[str, tuple] = {}
    for section in SECTIONS:
        if section not in data:
            continue
        table = data[section]
        if not isinstance(table, dict):
            raise SweepError(f"{where}: [{section}] must be a table of fields, got {table!r}")
        for name, value in table.items():
            key = f"{section}.{name}"
            if key in GRID_FIELDS:
                raise SweepError(f"{where}: set {GRID_FIELDS[key]} at the top level of the file (it is the archive grid), not in [{section}]")
            if key not in FIELD_KINDS:
                known = ", ".join(k.split(".", 1)[1] for k in FIELD_KINDS if k.startswith(section + ".") and k not in GRID_FIELDS)
                raise SweepError(f"{where}: unknown field {name!r} in [{section}]; known: {known}")
            settings[key] = toml_values(value, FIELD_KINDS[key], f"{where}: {key}")
    out["settings"] = settings
    return out


def build_spec(**given: Any) -> SweepSpec:
    """A checked SweepSpec from keyword arguments (out, seed, trials, w_over_d, g,
    preset, settings: {field: values}); missing ones take SweepSpec's defaults."""
    unknown = set(given) - {f.name for f in fields(SweepSpec)}
    if unknown:
        raise SweepError(f"unknown sweep setting(s): {', '.join(sorted(unknown))}")
    settings = dict(given.pop("settings", {}) or {})
    for key in settings:
        if key in GRID_FIELDS:
            raise SweepError(f"{key} is the archive grid: give it as {GRID_FIELDS[key]}")
        if key not in FIELD_KINDS:
            raise SweepError(f"unknown configuration field {key!r}")
    ordered = tuple((k, tuple(settings[k])) for k in FIELD_KINDS if k in settings)
    spec = SweepSpec(**{k: (tuple(v) if isinstance(v, (list, tuple)) else v) for k, v in given.items()}, settings=ordered)
    _archive_name(spec.out, "out")
    _campaign_seed(spec.seed, "seed")
    _positive_int(spec.trials, "trials", MAX_TRIALS)
    for name in ("w_over_d", "g", "preset"):
        values = getattr(spec, name)
        if not values:
            raise SweepError(f"{name}: at least one value is needed")
        _unique(list(values), name)
    return spec


# -- planning -----------------------------------------------------------------


@dataclass(frozen=True)
class CampaignPlan:
    """One archive of a sweep: its file, base configuration, axis values and grid."""

    path: Path
    config: SimConfig
    """Validated base configuration (scene.w_over_d, physics.g: the first condition)."""
    axis_values: dict[str, Any]
    conditions: tuple[tuple[float, float], ...]
    """(w/d, g) pairs, w/d-major."""

    def planned(self, campaign_seed: int, trials: int) -> list[tuple[float, float, int]]:
        return [(w, g, s) for w, g in self.conditions for s in condition_seeds(campaign_seed, w, g, trials)]


def _format_axis_value(v: Any) -> str:
    if v is None:
        return "none"
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return format(v, ".12g")
    return str(v)


def _archive_path(out: str, axis_values: dict[str, Any]) -> Path:
    path = Path(out)
    if not axis_values:
        return path
    parts = []
    for key, v in axis_values.items():
        label = AXIS_LABELS.get(key)
        text = _format_axis_value(v)
        parts.append(f"{label}{text}" if label else f"{key.rsplit('.', 1)[-1]}-{text}")
    name = "_".join([path.stem, *parts])
    name = re.sub(r"[^A-Za-z0-9._+-]", "-", name)
    return path.with_name(name + path.suffix)


def _validate_at(cfg: SimConfig, w: float, g: float, prefix: str) -> None:
    """validate() at one condition; the message names the condition only when the
    error depends on it."""
    try:
        validate(cfg.with_condition(w, g))
    except ConfigError as exc:
        try:
            validate(cfg.with_condition(1.0, 1e-2))
            depends = True
        except ConfigError as neutral:
            depends = str(neutral) != str(exc)
        where = f"at w/d={w:g}, g={g:g}: " if depends else ""
        raise ConfigError(f"{prefix}{where}{exc}") from None


def plan_campaigns(spec: SweepSpec) -> list[CampaignPlan]:
    """One plan per archive, every configuration and condition validated (a
    ConfigError names the archive axes and the condition it concerns)."""
    axes = spec.axes()
    n_points = len(spec.w_over_d) * len(spec.g)
    n_archives = math.prod(len(v) for _, v in axes) if axes else 1
    if n_points * n_archives * spec.trials > MAX_PLANNED:
        raise SweepError(
            f"the sweep plans {n_points * n_archives * spec.trials:,} trials "
            f"({n_archives} archive(s) x {n_points} conditions x {spec.trials} trials); at most {MAX_PLANNED:,}"
        )
    fixed = {k: v[0] for k, v in spec.settings if len(v) == 1}
    conditions = tuple((w, g) for w in spec.w_over_d for g in spec.g)
    plans, names = [], {}
    for combo in itertools.product(*(values for _, values in axes)):
        axis_values = dict(zip((k for k, _ in axes), combo))
        preset_name = axis_values.get("preset", spec.preset[0])
        context = ", ".join(f"{k}={_format_axis_value(v)}" for k, v in axis_values.items())
        prefix = f"{context}: " if context else ""
        try:
            cfg = preset(preset_name)
        except ConfigError as exc:
            raise ConfigError(f"{prefix}{exc}") from None
        values = {**fixed, **{k: v for k, v in axis_values.items() if k != "preset"}}
        sections = {name: getattr(cfg, name) for name in SECTIONS}
        for key, value in values.items():
            section, name = key.split(".", 1)
            sections[section] = replace(sections[section], **{name: value})
        cfg = replace(cfg, **sections).with_condition(*conditions[0])
        for w, g in conditions:
            _validate_at(cfg, w, g, prefix)
        path = _archive_path(spec.out, axis_values)
        if path in names:
            raise SweepError(f"archive axes {names[path]} and {context} would both write {path}; make the values distinct")
        names[path] = context
        plans.append(CampaignPlan(path, cfg, axis_values, conditions))
    return plans


# -- tasks (what a worker runs) -------------------------------------------------


@dataclass(frozen=True)
class Task:
    """A worker's unit of work: trials of one archive (conditions may differ)."""

    campaign: int
    """Index of the CampaignPlan."""
    config_json: str
    trials: tuple[tuple[float, float, int], ...]
    """(w/d, g, seed) of each trial."""
    device: str
    """'cpu', 'cuda', 'cuda:k', or 'auto' (the worker's GPU if it has one, else cpu)."""
    shard_dir: str
    provenance: dict[str, Any]
    """Sweep-level provenance (command line, seed derivation, ...)."""
    checkpoints: tuple[str, ...] = ()
    """Checkpoint files that hold some of these trials mid-run (they continue from there)."""


@dataclass
class TrialSummary:
    """The few numbers of a finished trial the client shows (the rest is in the shard)."""

    w_over_d: float
    g: float
    seed: int
    outcome: str
    n_out: int
    wall_time: float
    particle_steps: int
    message: str = ""


@dataclass
class TaskReport:
    """What a worker sends back: where its trials are, and a summary of each."""

    campaign: int
    shard: str | None
    trials: list[TrialSummary] = field(default_factory=list)
    failures: list[TrialSummary] = field(default_factory=list)
    """Unstable trials (not archived)."""
    sim_seconds: float = 0.0
    write_seconds: float = 0.0
    host: str = ""
    device: str = ""
    resumed: int = 0
    """Trials continued from a checkpoint."""


_WORKER_PROVENANCE: dict[tuple[str, str], dict[str, Any]] = {}


def _worker_provenance(device: str, precision: str) -> dict[str, Any]:
    """This process's provenance, computed once (so that all its shards share one
    provenance and merge into one append)."""
    from hopper.campaign import provenance

    key = (device, precision)
    if key not in _WORKER_PROVENANCE:
        _WORKER_PROVENANCE[key] = provenance(device, precision, command_line="")
    return _WORKER_PROVENANCE[key]


def _resolve_task_device(device: str) -> str:
    if device != "auto":
        return device
    import warp as wp

    wp.init()
    return "cuda" if wp.is_cuda_available() else "cpu"


def _launches(device: str, specs: list) -> list[list]:
    """How a worker splits its task into launches: on the CPU one trial each (a
    CPU launch runs on one thread; each trial is archived as it ends), on CUDA one."""
    return [specs[i : i + 1] for i in range(len(specs))] if device == "cpu" else [specs]


def run_task(task: Task) -> TaskReport:
    """Run a task's trials and write them to a fresh shard; CPU: one trial at a
    time, each appended to the shard as soon as it ends; CUDA: all in one batch."""
    import platform

    from hopper.archive import append_trials
    from hopper.campaign import ThrottledFlush
    from hopper.engine import Simulation, TrialSpec
    from hopper.outcomes import UNSTABLE
    from hopper.progress import TrialMeter, worker_sink

    from hopper.warp_setup import init_warp

    init_warp()
    sink = worker_sink()
    if not os.path.isdir(task.shard_dir):
        raise SweepError(
            f"shard folder {task.shard_dir} does not exist on worker {platform.node()}: "
            "it must be on a filesystem that the client and every worker share (--shard-dir)"
        )
    config = SimConfig.from_json(task.config_json)
    device = _resolve_task_device(task.device)
    prov = {**_worker_provenance(device, config.numerics.precision), **task.provenance}
    w0, g0, s0 = task.trials[0]
    name = f"w{w0!r}_g{g0!r}_s{s0}-{len(task.trials)}_{uuid.uuid4().hex[:12]}.h5"
    shard = os.path.join(task.shard_dir, re.sub(r"[^A-Za-z0-9._+-]", "-", name))
    report = TaskReport(task.campaign, None, host=platform.node(), device=prov.get("device", device))
    specs = [TrialSpec(w, g, s) for w, g, s in task.trials]

    def write(results: list) -> None:
        t1 = time.perf_counter()
        good = [r for r in results if r.outcome != UNSTABLE]
        if good:
            append_trials(shard, config, good, prov)
            report.shard = shard
        for r in results:
            summary = TrialSummary(r.w_over_d, r.g, r.seed, r.outcome, r.n_out, r.wall_time, r.steps * r.n_particles, r.message)
            (report.failures if r.outcome == UNSTABLE else report.trials).append(summary)
        report.write_seconds += time.perf_counter() - t1

    t_start = time.perf_counter()
    for batch in _launches(device, specs):
        ended = ThrottledFlush(write, SHARD_FLUSH_SECONDS)  # the shard grows as trials end
        sim = Simulation(config, batch, device)
        report.resumed += _resume_from_checkpoints(sim, task.checkpoints, task.config_json, device)
        saver = _Checkpointer(shard[: -len(".h5")] + CHECKPOINT_SUFFIX, task.config_json, device, ended)
        meter = TrialMeter([(t.w_over_d, t.g, t.seed) for t in batch], config.scene.n_particles, sink) if sink else None

        def progress(status, remaining, sim=sim, saver=saver, meter=meter):
            saver.maybe(sim)
            if meter is not None:
                meter(status, remaining)

        sim.run(on_finished=ended, progress=progress)
        ended.close()
        saver.remove()
    report.sim_seconds = time.perf_counter() - t_start - report.write_seconds
    return report


# -- shards -------------------------------------------------------------------


def shard_folder(archive: Path, shard_root: str | os.PathLike | None = None) -> Path:
    """Where the shards of an archive live: ARCHIVE.shards beside it, or under shard_root."""
    root = Path(shard_root) if shard_root is not None else archive.parent
    return root / (archive.name + ".shards")


def list_shards(folder: Path) -> list[Path]:
    """The complete shards in a folder (half-written ones end in .tmp and are skipped)."""
    if not folder.is_dir():
        return []
    return sorted(p for p in folder.iterdir() if p.suffix == ".h5" and p.is_file())


@dataclass
class MergeStats:
    merged: int = 0
    """Trials added to the campaign."""
    duplicates: int = 0
    """Trials dropped because the campaign (or an earlier shard) already held them."""
    shards: int = 0
    bad: list[str] = field(default_factory=list)
    """Shards that could not be read (renamed to *.bad; their trials will rerun)."""
    seconds: float = 0.0


def _trial_keys(trials: dict[str, np.ndarray]) -> set[tuple[float, float, int]]:
    return set(zip(trials["w_over_d"].tolist(), trials["g"].tolist(), trials["seed"].tolist()))


def merge_shards(
    archive: str | os.PathLike,
    config: SimConfig,
    shards: Sequence[str | os.PathLike],
    present: set[tuple[float, float, int]] | None = None,
) -> MergeStats:
    """Move the trials of `shards` into the campaign archive, then delete the shards.

    Trials the campaign already holds are dropped (so a shard merged before a crash
    and left behind, or a trial run twice, is harmless).  Trials are appended in
    one atomic ``append_trials`` per distinct provenance (i.e. per worker), so each
    trial keeps the record of the device it ran on.  A shard is deleted only once
    its trials are in the campaign.

    present: the archive's (w/d, g, seed) keys, if the caller keeps them (saves
    reading the archive; updated in place); else read from the archive.
    """
    from hopper.archive import ArchiveError, append_trials, open_archive

    t0 = time.perf_counter()
    stats = MergeStats()
    archive = os.fspath(archive)
    if present is None:
        present = _trial_keys(open_archive(archive).trials) if os.path.exists(archive) else set()
    before = set(present)
    groups: dict[str, tuple[dict[str, Any], list]] = {}
    done: list[str] = []
    w0, g0 = config.scene.w_over_d, config.physics.g
    for shard in sorted(os.fspath(s) for s in shards):
        try:
            camp = open_archive(shard)
        except ArchiveError as exc:
            with contextlib.suppress(OSError):
                os.replace(shard, shard + ".bad")
            stats.bad.append(f"{shard}: {exc}")
            continue
        if camp.config.with_condition(w0, g0) != config:
            raise SweepError(f"shard {shard} was made with another configuration: it does not belong to {archive}; move it away")
        for k in range(camp.n_trials):
            key = (float(camp.trials["w_over_d"][k]), float(camp.trials["g"][k]), int(camp.trials["seed"][k]))
            if key in present:
                stats.duplicates += 1
                continue
            present.add(key)
            prov = {n: v for n, v in camp.appends[int(camp.trials["append_index"][k])].items() if n != "n_trials"}
            group = groups.setdefault(json.dumps(prov, sort_keys=True, default=str), (prov, []))
            group[1].append(camp.result(k))
        done.append(shard)
    try:
        for prov, results in groups.values():
            results.sort(key=lambda r: (r.w_over_d, r.g, r.seed))
            append_trials(archive, config, results, prov)
            stats.merged += len(results)
            before |= {(r.w_over_d, r.g, r.seed) for r in results}
    finally:  # keep the caller's set true to the file
        present.intersection_update(before)
    for shard in done:
        with contextlib.suppress(FileNotFoundError):
            os.remove(shard)
    stats.shards = len(done)
    if done:
        _fsync_dir(os.path.dirname(done[0]))
    stats.seconds = time.perf_counter() - t0
    return stats


# -- checkpoints of running trials ---------------------------------------------

CHECKPOINT_SECONDS = 60.0
"""A worker saves the state of its running trials at most this often."""

CHECKPOINT_SUFFIX = ".ckpt"
"""Checkpoint files in the shard folder (not .h5: they are no shards)."""

CHECKPOINT_VERSION = 1


def _device_kind(device: str) -> str:
    return "cuda" if device.startswith("cuda") else "cpu"


def write_checkpoint(path: str | os.PathLike, config_json: str, device: str, saved: dict[str, np.ndarray]) -> None:
    """Save a :meth:`Simulation.checkpoint` atomically (temporary file, rename).
    Built in memory and written in one plain write, like an archive (a full disk
    is an OSError there, which HDF5 never sees; hopper/archive.py)."""
    import io

    import h5py

    from hopper.campaign import git_commit

    path = os.fspath(path)
    tmp = path + ".tmp"
    image = io.BytesIO()
    with h5py.File(image, "w") as f:
        f.attrs.update(checkpoint_version=CHECKPOINT_VERSION, config_json=config_json, device_kind=_device_kind(device),
                       device=device, git_commit=git_commit())  # fmt: skip
        for name, values in saved.items():
            f.create_dataset(name, data=values, compression="gzip", compression_opts=1, shuffle=True)
    try:
        with open(tmp, "wb") as out:
            out.write(image.getbuffer())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.remove(tmp)
        raise


def list_checkpoints(folder: Path) -> list[Path]:
    if not folder.is_dir():
        return []
    return sorted(p for p in folder.iterdir() if p.name.endswith(CHECKPOINT_SUFFIX) and p.is_file())


def checkpoint_keys(path: str | os.PathLike) -> dict[tuple[float, float, int], int]:
    """(w/d, g, seed) -> steps done, for each trial a checkpoint holds ({} if unreadable)."""
    import h5py

    try:
        with h5py.File(path, "r") as f:
            keys = zip(f["w_over_d"][()].tolist(), f["g"][()].tolist(), f["seed"][()].tolist())
            return {(float(w), float(g), int(s)): int(n) for (w, g, s), n in zip(keys, f["trial_steps"][()].tolist())}
    except (OSError, KeyError):
        return {}


def read_checkpoint(path: str | os.PathLike, config_json: str, device: str) -> dict[str, np.ndarray] | None:
    """The arrays of a checkpoint if it was saved by this configuration on this
    kind of device (a trial continues bit for bit only there), else None."""
    import h5py

    try:
        with h5py.File(path, "r") as f:
            a = f.attrs
            if (int(a.get("checkpoint_version", -1)) != CHECKPOINT_VERSION or a.get("config_json") != config_json
                    or a.get("device_kind") != _device_kind(device)):  # fmt: skip
                return None
            return {name: f[name][()] for name in f}
    except (OSError, KeyError):
        return None


class _Checkpointer:
    """Saves a running batch's state to its own checkpoint file at most every
    CHECKPOINT_SECONDS, after handing the trials that ended to the shard (so a
    trial is always in the shard or in the checkpoint, or both)."""

    def __init__(self, path: str, config_json: str, device: str, ended):
        self.path, self.config_json, self.device, self.ended = path, config_json, device, ended
        self._last = time.perf_counter()

    def maybe(self, sim) -> None:
        if time.perf_counter() - self._last < CHECKPOINT_SECONDS:
            return
        self.ended.close()
        write_checkpoint(self.path, self.config_json, self.device, sim.checkpoint())
        self._last = time.perf_counter()

    def remove(self) -> None:
        with contextlib.suppress(FileNotFoundError):
            os.remove(self.path)


def _resume_from_checkpoints(sim, paths: Sequence[str], config_json: str, device: str) -> int:
    """Continue the trials of `sim` that a checkpoint holds (the latest state of
    each); returns how many."""
    wanted = {(t.w_over_d, t.g, t.seed): k for k, t in enumerate(sim.trials)}
    best: dict[tuple[float, float, int], tuple[int, str]] = {}
    for path in paths:
        for key, steps in checkpoint_keys(path).items():
            if key in wanted and steps > best.get(key, (-1, ""))[0]:
                best[key] = (steps, path)
    resumed = 0
    for path in sorted({p for _, p in best.values()}):
        saved = read_checkpoint(path, config_json, device)
        if saved is None:
            continue
        rows, slots = [], []
        for r, key in enumerate(zip(saved["w_over_d"].tolist(), saved["g"].tolist(), saved["seed"].tolist())):
            key = (float(key[0]), float(key[1]), int(key[2]))
            if best.get(key, (0, None))[1] == path:
                rows.append(r)
                slots.append(wanted[key])
        sim.resume_trials(saved, rows, slots)
        resumed += len(rows)
    return resumed


def _drop_spent_checkpoints(folder: Path, present: set) -> None:
    """Delete the checkpoints whose every trial the archive already holds."""
    for path in list_checkpoints(folder):
        keys = checkpoint_keys(path)
        if keys and set(keys) <= present:
            with contextlib.suppress(OSError):
                path.unlink()


def _fsync_dir(folder: str) -> None:
    with contextlib.suppress(OSError):
        fd = os.open(folder, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


@contextlib.contextmanager
def _locked(folder: Path, archive: Path) -> Iterator[None]:
    """Hold an exclusive lock on FOLDER/sweep.lock for the sweep (released by the
    kernel if the process dies), creating the folder; if the sweep leaves nothing
    else there (it was refused, or stopped before writing), the lock and the
    folder go too."""
    from hopper.locks import hold

    lock = folder / "sweep.lock"

    def busy() -> SweepError:
        return SweepError(f"another hopper sweep is writing {archive} (it holds {lock}); wait for it to end")

    def unused() -> bool:
        try:
            return all(p.name == lock.name for p in folder.iterdir())
        except FileNotFoundError:  # the sweep removed it when everything was merged
            return False

    with hold(lock, blocking=False, busy=busy, remove_if=unused):
        yield


# -- executors ----------------------------------------------------------------

EXECUTORS = ("auto", "inline", "processes", "dask")


SHARD_FLUSH_SECONDS = 20.0
"""A CUDA worker appends the trials that ended to its shard at most this often."""

CUDA_PARTICLES_PER_LAUNCH = 4_000_000
"""Trials per CUDA task: as many as keep one launch under this many particles
(~0.5 GB of float64 state; the throughput plateaus long before)."""


def default_batch(device: str, missing: int, n_particles: int = 800) -> int:
    """Trials per task: cpu 1 (workers stay busy to the end); cuda every missing
    trial of the archive, at most CUDA_PARTICLES_PER_LAUNCH particles and 4096
    trials (one launch); auto 64 (a CPU worker runs them one by one, a GPU worker
    in one launch)."""
    if device == "cpu":
        return 1
    if device == "auto":
        return max(1, min(missing, 64))
    return max(1, min(missing, 4096, CUDA_PARTICLES_PER_LAUNCH // max(n_particles, 1)))


def resolve_executor(executor: str, device: str, workers: int, scheduler: str | None) -> str:
    if executor not in EXECUTORS:
        raise SweepError(f"unknown executor {executor!r}; choose one of: {', '.join(EXECUTORS)}")
    if scheduler is not None and executor not in ("auto", "dask"):
        raise SweepError(f"--scheduler needs the dask executor, not {executor!r}")
    if executor != "auto":
        return executor
    if scheduler is not None:
        return "dask"
    if workers <= 1 or device.startswith("cuda"):
        return "inline"
    return "processes"


def _import_dask():
    try:
        import distributed
    except ImportError:
        raise SweepError("the dask executor needs Dask: pip install 'hopper[dask]'") from None
    return distributed


@contextlib.contextmanager
def _dask_client(workers: int, scheduler: str | None, timeout: float) -> Iterator[Any]:
    """A Dask client: of the scheduler at `scheduler`, or of a LocalCluster of
    `workers` single-threaded worker processes, closed on exit."""
    distributed = _import_dask()
    import logging

    with contextlib.ExitStack() as stack:
        if scheduler is None:
            cluster = stack.enter_context(distributed.LocalCluster(
                n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=":0",
                silence_logs=logging.WARNING,
            ))  # fmt: skip
            client = stack.enter_context(distributed.Client(cluster))
        else:
            try:
                client = distributed.Client(scheduler, timeout=f"{timeout}s")
            except (OSError, TimeoutError, ValueError) as exc:
                raise SweepError(f"cannot reach the Dask scheduler at {scheduler}: {' '.join(str(exc).split())}") from None
            stack.enter_context(client)
        yield client


def _execute(tasks: list[Task], executor: str, workers: int, client: Any = None, on_progress=None) -> Iterator[TaskReport]:
    """Run tasks, yielding each report as its task ends (any order); in-trial
    progress goes to `on_progress` (inline and processes executors)."""
    from hopper.progress import ProgressRelay, set_worker_sink, worker_sink

    if executor == "inline":
        before = worker_sink()
        set_worker_sink(on_progress)
        try:
            for task in tasks:
                yield run_task(task)
        finally:
            set_worker_sink(before)
        return
    if executor == "processes":
        import concurrent.futures as futures

        ctx = multiprocessing.get_context("spawn")
        relay = ProgressRelay(ctx, on_progress)
        pool = futures.ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=relay.initializer,
                                           initargs=relay.initargs)  # fmt: skip
        try:
            waiting = {pool.submit(run_task, t) for t in tasks}
            while waiting:
                done, waiting = futures.wait(waiting, timeout=0.25, return_when=futures.FIRST_COMPLETED)
                relay.drain()
                for fut in done:
                    yield fut.result()
        finally:
            pool.shutdown(wait=True, cancel_futures=True)
        return
    distributed = _import_dask()
    pending: list = []
    try:
        pending = client.map(run_task, tasks, pure=False)
        for fut in distributed.as_completed(pending):
            yield fut.result()
    finally:
        with contextlib.suppress(Exception):
            client.cancel(pending)


# -- the sweep ----------------------------------------------------------------


@dataclass
class CampaignOutcome:
    """How one archive of a sweep stands after :func:`run_sweep`."""

    plan: CampaignPlan
    planned: int
    present_before: int
    """Planned trials already in the archive (or its shards) before this run."""
    ran: int = 0
    present_after: int = 0
    extra: int = 0
    """Trials in the archive that are not in this sweep's plan (e.g. from `hopper sim`)."""
    duplicates: int = 0
    checkpointed: int = 0
    """Missing trials that a checkpoint holds mid-run (they continue from there)."""
    bad_shards: list[str] = field(default_factory=list)
    trials: list[TrialSummary] = field(default_factory=list)
    """Trials run now."""

    @property
    def missing(self) -> int:
        return self.planned - self.present_after

    @property
    def complete(self) -> bool:
        return self.missing == 0


@dataclass
class SweepSummary:
    campaigns: list[CampaignOutcome] = field(default_factory=list)
    failures: list[TrialSummary] = field(default_factory=list)
    executor: str = ""
    wall_time: float = 0.0
    sim_seconds: float = 0.0
    """Summed over workers."""
    shard_seconds: float = 0.0
    """Summed over workers: writing shards."""
    merge_seconds: float = 0.0
    merges: int = 0
    particle_steps: int = 0

    @property
    def complete(self) -> bool:
        return all(c.complete for c in self.campaigns)

    @property
    def write_fraction(self) -> float:
        """Archive writing (shards and merges) per second of simulation."""
        return (self.shard_seconds + self.merge_seconds) / max(self.sim_seconds, 1e-12)


def survey(spec: SweepSpec, shard_root: str | os.PathLike | None = None) -> list[CampaignOutcome]:
    """How far each archive of the sweep is, reading the archives and their shards
    (nothing is written): ``planned`` and ``present_before`` per archive."""
    from hopper.archive import ArchiveError, open_archive

    outcomes = []
    for plan in plan_campaigns(spec):
        present: set = set()
        if plan.path.exists():
            present |= _trial_keys(open_archive(plan.path).trials)
        for shard in list_shards(shard_folder(plan.path, shard_root)):
            with contextlib.suppress(ArchiveError):
                present |= _trial_keys(open_archive(shard).trials)
        planned = set(plan.planned(spec.seed, spec.trials))
        outcomes.append(CampaignOutcome(plan, len(planned), len(planned & present)))
    return outcomes


def _sweep_provenance(spec: SweepSpec, plan: CampaignPlan, executor: str, command_line: str) -> dict[str, Any]:
    return {
        "command_line": command_line,
        "seed_derivation": SEED_DERIVATION,
        "sweep_campaign_seed": spec.seed,
        "sweep_trials_per_condition": spec.trials,
        "sweep_grid": json.dumps(spec.to_dict(), sort_keys=True),
        "sweep_axes": json.dumps(plan.axis_values, sort_keys=True),
        "executor": executor,
    }


def _client_provenance(device: str, precision: str, command_line: str) -> dict[str, Any]:
    from hopper.campaign import provenance

    if device == "auto":
        prov = provenance("cpu", precision, command_line)
        prov.update(device="auto", device_name="per worker (see each append)")
        return prov
    return provenance(device, precision, command_line)


def _check_resumable(plan: CampaignPlan, spec: SweepSpec, resume: bool, shards: list[Path]) -> None:
    from hopper.archive import append_trials, open_archive

    path = plan.path
    if not path.exists():
        if shards and not resume:
            raise SweepError(f"{shard_folder(path)} holds shards of an interrupted sweep; pass --resume to finish it")
        return
    if not resume:
        raise SweepError(f"{path} exists; pass --resume to continue its sweep, or choose another --out")
    append_trials(path, plan.config, [], {})  # the configuration must match (nothing is written)
    campaign = open_archive(path)
    for prov in campaign.appends:
        if "sweep_campaign_seed" not in prov:
            continue
        if prov.get("seed_derivation") != SEED_DERIVATION:
            raise SweepError(f"{path} was swept with another seed derivation ({prov.get('seed_derivation')!r}); use a new --out")
        if int(prov["sweep_campaign_seed"]) != spec.seed:
            raise SweepError(
                f"{path} was swept with --seed {prov['sweep_campaign_seed']}; resuming with --seed {spec.seed} "
                "would add other trials: use the same seed or another --out"
            )
        break


def check_outputs(plans: Sequence[CampaignPlan], shard_root: str | os.PathLike | None = None) -> None:
    """Refuse, before anything runs, archives and shard folders that cannot be
    written (:mod:`hopper.outputs`): a missing folder, a file or /proc where a
    folder should be, a folder where the archive should be."""
    from hopper.outputs import check_output_file, check_output_folder

    for plan in plans:
        check_output_file(plan.path, "--out")
    if shard_root is not None:
        check_output_folder(shard_root, "--shard-dir")


def run_sweep(
    spec: SweepSpec,
    *,
    device: str = "cpu",
    workers: int = 1,
    batch: int | None = None,
    executor: str = "auto",
    scheduler: str | None = None,
    shard_root: str | os.PathLike | None = None,
    resume: bool = False,
    command_line: str = "",
    merge_factor: float = 20.0,
    connect_timeout: float = 30.0,
    on_start: Callable[[list[CampaignOutcome]], None] | None = None,
    on_report: Callable[[TaskReport], None] | None = None,
    on_progress: Callable[[tuple[float, float, int], int, int, bool], None] | None = None,
) -> SweepSummary:
    """Run (or resume) a sweep; see the module docstring.

    Args:
        device: where workers run trials ('cpu', 'cuda', 'cuda:k', 'auto').
        workers: processes for the processes executor or a Dask LocalCluster.
        batch: seeds per task [see :func:`default_batch`].
        merge_factor: merge shards into the archive at most once per
            ``merge_factor`` x (duration of the previous merge).
        connect_timeout: seconds to wait for the Dask scheduler.
        on_start(outcomes): called once planning is done (before any trial runs).
        on_report(report): called as each task ends.
        on_progress: a :data:`hopper.progress.ProgressSink`, told the particles
            out of each running trial (inline and processes executors; not Dask).

    Raises SweepError, ConfigError, ArchiveError (one-line messages).
    """
    from hopper.archive import append_trials, open_archive
    from hopper.engine import resolve_device
    from hopper.warp_setup import init_warp

    init_warp()
    if not isinstance(workers, int) or workers < 1:
        raise SweepError(f"workers must be a positive integer, got {workers!r}")
    if batch is not None and (not isinstance(batch, int) or batch < 1):
        raise SweepError(f"batch must be a positive integer, got {batch!r}")
    if device not in ("cpu", "auto") and not re.fullmatch(r"cuda(:\d+)?", device):
        raise ConfigError(f"unknown device {device!r}; choose cpu, cuda, cuda:k or auto")
    executor = resolve_executor(executor, device, workers, scheduler)
    if executor != "dask" and device != "auto":
        resolve_device(device)  # fail now if this machine lacks it (Dask workers check their own)
    if executor == "dask":
        _import_dask()
    plans = plan_campaigns(spec)
    check_outputs(plans, shard_root)

    t0 = time.perf_counter()
    summary = SweepSummary(executor=executor + (f" ({scheduler})" if scheduler else ""))
    folders = [shard_folder(p.path, shard_root) for p in plans]
    for plan, folder in zip(plans, folders):
        _check_resumable(plan, spec, resume, list_shards(folder))

    with contextlib.ExitStack() as stack:
        client = stack.enter_context(_dask_client(workers, scheduler, connect_timeout)) if executor == "dask" else None
        for plan, folder in zip(plans, folders):
            stack.enter_context(_locked(folder, plan.path))
        outcomes: list[CampaignOutcome] = []
        present_sets: list[set] = []  # each archive's trial keys, kept up to date by the merges
        tasks_by_plan: list[list[Task]] = []
        for i, (plan, folder) in enumerate(zip(plans, folders)):
            prov_extra = _sweep_provenance(spec, plan, summary.executor, command_line)
            # the archive exists from the start (an empty one opens), or its configuration is checked
            append_trials(plan.path, plan.config, [], {**_client_provenance(device, plan.config.numerics.precision, command_line), **prov_extra})
            for leftover in folder.glob("*.tmp"):
                with contextlib.suppress(OSError):
                    leftover.unlink()
            present = _trial_keys(open_archive(plan.path).trials)
            stats = merge_shards(plan.path, plan.config, list_shards(folder), present)
            summary.merge_seconds += stats.seconds
            present_sets.append(present)
            planned = plan.planned(spec.seed, spec.trials)
            planned_set = set(planned)
            outcome = CampaignOutcome(plan, len(planned), len(planned_set & present), duplicates=stats.duplicates, bad_shards=stats.bad)
            outcomes.append(outcome)
            missing: dict[tuple[float, float], list[int]] = {}
            for w, g, s in planned:
                if (w, g, s) not in present:
                    missing.setdefault((w, g), []).append(s)
            # round-robin over the conditions: every condition's first missing seed,
            # then every second one, ... (a partial sweep has even counts per point)
            _drop_spent_checkpoints(folder, present)
            held = {str(path): set(checkpoint_keys(path)) for path in list_checkpoints(folder)}
            outcome.checkpointed = len(set().union(*held.values()) - present) if held else 0
            queues = list(missing.values())
            conditions = list(missing)
            pairs = [(*conditions[c], q[j]) for j in range(max(map(len, queues), default=0)) for c, q in enumerate(queues) if j < len(q)]
            size = batch or default_batch(device, len(pairs), plan.config.scene.n_particles)
            if size > 1:
                # a launch lasts as long as its slowest trial, and trial time grows as
                # 1/g: launches of one g each (largest g first), round-robin inside
                pairs.sort(key=lambda p: -p[1])
            tasks_by_plan.append([
                Task(i, plan.config.to_json(), tuple(pairs[j : j + size]), device, str(folder), prov_extra,
                     tuple(p for p, keys in held.items() if not keys.isdisjoint(pairs[j : j + size])))
                for j in range(0, len(pairs), size)
            ])  # fmt: skip
        # interleave the archives' tasks: every archive's first task, then every second one, ...
        order = [q[j] for j in range(max(map(len, tasks_by_plan), default=0)) for q in tasks_by_plan if j < len(q)]
        if on_start is not None:
            on_start(outcomes)

        pending: list[list[str]] = [[] for _ in plans]
        last_merge_end, last_merge_cost = time.perf_counter(), 0.0

        def merge(i: int, shards: Sequence[str | Path]) -> None:
            nonlocal last_merge_cost
            if not shards:
                return
            stats = merge_shards(plans[i].path, plans[i].config, shards, present_sets[i])
            outcomes[i].duplicates += stats.duplicates
            outcomes[i].bad_shards.extend(stats.bad)
            summary.merge_seconds += stats.seconds
            summary.merges += 1
            last_merge_cost = stats.seconds

        def merge_pending() -> None:
            nonlocal last_merge_end
            for i, shards in enumerate(pending):
                if shards:
                    merge(i, shards)
                    pending[i] = []
            last_merge_end = time.perf_counter()

        def final_merge() -> None:
            # every complete shard in the folders, including any whose report was
            # lost (a retried Dask task, an orphaned worker of a killed run)
            for i, folder in enumerate(folders):
                merge(i, list_shards(folder))
                _drop_spent_checkpoints(folder, present_sets[i])

        try:
            if order:
                for report in _execute(order, executor, workers, client, on_progress):
                    if report.shard is not None:
                        if not os.path.exists(report.shard):
                            raise SweepError(
                                f"shard {report.shard} written by worker {report.host} is not visible here: "
                                "--shard-dir must be on a filesystem that the client and every worker share"
                            )
                        pending[report.campaign].append(report.shard)
                    outcomes[report.campaign].ran += len(report.trials)
                    outcomes[report.campaign].trials.extend(report.trials)
                    summary.failures.extend(report.failures)
                    summary.sim_seconds += report.sim_seconds
                    summary.shard_seconds += report.write_seconds
                    summary.particle_steps += sum(t.particle_steps for t in report.trials + report.failures)
                    if on_report is not None:
                        on_report(report)
                    if time.perf_counter() - last_merge_end >= merge_factor * last_merge_cost:
                        merge_pending()
        except BaseException:
            with contextlib.suppress(Exception):  # keep what finished; the first error wins
                final_merge()
            raise
        final_merge()
        for outcome, folder in zip(outcomes, folders):
            trials = open_archive(outcome.plan.path).trials
            present = _trial_keys(trials)
            planned_set = set(outcome.plan.planned(spec.seed, spec.trials))
            outcome.present_after = len(planned_set & present)
            outcome.extra = len(present - planned_set)
            if not list_shards(folder) and not list_checkpoints(folder) and not any(folder.glob("*.bad")):
                with contextlib.suppress(OSError):
                    for leftover in folder.glob("*.tmp"):
                        leftover.unlink()
                    (folder / "sweep.lock").unlink()
                    folder.rmdir()
    summary.campaigns = outcomes
    summary.wall_time = time.perf_counter() - t0
    return summary


# -- the Python API's hopper.sweep(...) -----------------------------------------

import sys  # noqa: E402  (here, beside their only use)
import types  # noqa: E402


class _CallableModule(types.ModuleType):
    """This module, callable: ``hopper.sweep(w_over_d=..., g=..., ...)`` is
    :func:`hopper.api.sweep` (the Python API), ``hopper.sweep.run_sweep`` etc. as
    usual.  The package attribute ``hopper.sweep`` is this module once imported, so
    the API's function of that name lives here."""

    def __call__(self, *args: Any, **kwargs: Any):
        from hopper.api import sweep

        return sweep(*args, **kwargs)


sys.modules[__name__].__class__ = _CallableModule
