"""What a sweep runs: the grid, its values from options or a TOML file, checked.

A :class:`SweepSpec` holds a grid over w/d x g, trials per point, a campaign seed,
the archive and every other configuration field fixed or itself an axis (one
archive per value: :mod:`hopper.sweep.plan`).  Values are parsed from the
command line's syntax (:func:`parse_values`: ``a,b,c``, ``start:stop:num``,
``start:stop:num:log``) or a TOML file (:func:`spec_from_toml`), and every key and
value is checked before anything runs, with the file, the key and the values in
the one-line message (``docs/campaigns.md``).
"""

from __future__ import annotations

import math
import os
import re
import typing
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

import numpy as np

from hopper.config import ConfigError, Numerics, Physics, Protocol, Scene
from hopper.seeds import MAX_TRIALS

# -- errors -------------------------------------------------------------------


class SweepError(ConfigError):
    """A sweep cannot run as asked (one-line message for the CLI)."""


# -- limits -------------------------------------------------------------------
# (the seed derivation lives in hopper.seeds, which the archive's readers share)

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
    "clog_test": "protocol.clog_test",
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
                raise SweepError(
                    f"{where}: set {GRID_FIELDS[key]} at the top level of the file (it is the archive grid), not in [{section}]"
                )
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
