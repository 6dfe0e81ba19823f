"""Property-based tests over the configuration space (hypothesis).

- every valid configuration passes `validate`, survives JSON and an archive round
  trip unchanged (also through a sweep's TOML edge);
- every configuration with one field made invalid (out of range, non-finite, of
  the wrong type) is refused with a ConfigError, never another exception;
- the sweep's TOML edge refuses every ill-typed value with a one-line SweepError;
- any truncation of an archive is a clear ArchiveError.
"""

from __future__ import annotations

import math
import os
import tempfile
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from hopper.archive import ArchiveError, append_trials, open_archive
from hopper.config import (
    CLOG_COMPONENTS,
    INTEGRATORS,
    PRECISIONS,
    PRESETS,
    SOLVERS,
    WALL_LAWS,
    ConfigError,
    Numerics,
    Physics,
    Protocol,
    Scene,
    SimConfig,
    validate,
)
from hopper.outcomes import CLOGGED, TrialResult
from hopper.sweep import FIELD_KINDS, SweepError, parse_values, spec_from_toml, toml_values

PROFILE = settings(
    max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture]
)


def pos(lo: float, hi: float):
    return st.floats(lo, hi, allow_nan=False, allow_infinity=False)


@st.composite
def valid_configs(draw, max_particles: int = 10_000):
    w = draw(pos(0.05, 20.0))
    poly = draw(pos(0.0, 0.29))
    clip = draw(pos(0.01, 5.0))
    assume(poly * clip < 0.9)
    scene = Scene(
        n_particles=draw(st.integers(1, max_particles)),
        w_over_d=w,
        wall_angle_deg=draw(pos(0.5, 89.5)),
        half_width=draw(st.one_of(st.none(), pos(0.01, 200.0).map(lambda extra: w + 1.0 + extra))),
        polydispersity=poly,
        clip_sigma=clip,
        outlet_walls=draw(st.booleans()),
    )
    physics = Physics(
        g=draw(pos(1e-6, 1.0)),
        F0=draw(pos(1e-3, 1e3)), b=draw(pos(1e-3, 1e3)), c=draw(pos(1e-3, 1e3)), rho=draw(pos(1e-3, 1e3)),
        wall_law=draw(st.sampled_from(WALL_LAWS)),
        coupling_range=draw(pos(1.0, 1.5)),
    )  # fmt: skip
    numerics = Numerics(
        dt=draw(pos(1e-5, 10.0)),
        integrator=draw(st.sampled_from(INTEGRATORS)),
        solver=draw(st.sampled_from(SOLVERS)),
        tol=draw(pos(1e-15, 0.5)),
        max_cg_iter=draw(st.integers(1, 100_000)),
        precision=draw(st.sampled_from(PRECISIONS)),
        skin=draw(pos(1e-3, 10.0)),
    )
    clog_speed = draw(pos(1e-15, 1e-2))
    if numerics.precision == "float32":
        # float32 positions stall speeds near 2^-18 (0.5/dt + 0.25) (config.validate,
        # docs/numerics.md): a reachable criterion sits above that
        clog_speed = 2.0**-18 * (0.5 / numerics.dt + 0.25) / physics.g * draw(pos(1.01, 100.0))
    protocol = Protocol(
        floor_y=draw(pos(0.01, 4.99)),
        settle_speed=draw(pos(1e-8, 1.0)),
        clog_speed=clog_speed,
        clog_component=draw(st.sampled_from(CLOG_COMPONENTS)),
        removal_y=draw(pos(-1e4, -1e-3)),
        max_time=draw(st.one_of(st.none(), pos(1e-3, 1e9))),
        max_settle_time=draw(st.one_of(st.none(), pos(1e-3, 1e9))),
    )
    return SimConfig(scene=scene, physics=physics, numerics=numerics, protocol=protocol, preset=draw(st.sampled_from(PRESETS)))


NAN, INF = math.nan, math.inf
BAD_VALUES = {
    "scene.n_particles": [0, -1, 2.5, True, "30", None, 10**8],
    "scene.w_over_d": [0.0, -1.0, NAN, INF, "1", True, None],
    "scene.wall_angle_deg": [0.0, 90.0, -5.0, NAN, INF, "34"],
    "scene.half_width": [-1.0, 0.0, NAN, INF, "8"],
    "scene.polydispersity": [-0.1, 0.3, NAN, INF, "0.1"],
    "scene.clip_sigma": [0.0, 5.5, NAN, "3"],
    "scene.outlet_walls": ["no", 1, None, 0.0],
    "physics.g": [0.0, -1e-3, NAN, INF, "0.01", None],
    "physics.F0": [0.0, -1.0, NAN],
    "physics.rho": [0.0, INF],
    "physics.wall_law": ["cubic", 3, None],
    "physics.coupling_range": [0.99, 1.51, NAN, "1"],
    "numerics.dt": [0.0, -0.1, NAN, INF, "0.1"],
    "numerics.integrator": ["rk5", None, 4],
    "numerics.solver": ["magic", None],
    "numerics.tol": [0.0, 1.0, NAN, -1e-8, "1e-8"],
    "numerics.max_cg_iter": [0, -3, 1.5, True, "200"],
    "numerics.precision": ["float16", None],
    "numerics.skin": [0.0, -0.5, NAN, INF],
    "protocol.floor_y": [0.0, 5.0, NAN, "0.5"],
    "protocol.settle_speed": [0.0, -1.0, NAN],
    "protocol.clog_speed": [0.0, -1e-10, INF],
    "protocol.clog_component": ["vx", None],
    "protocol.removal_y": [0.0, 1.0, NAN, -INF, "-10"],
    "protocol.max_time": [0.0, -1.0, NAN, INF, "never"],
    "protocol.max_settle_time": [0.0, NAN, INF],
}


def with_field(cfg: SimConfig, key: str, value) -> SimConfig:
    section, name = key.split(".")
    return replace(cfg, **{section: replace(getattr(cfg, section), **{name: value})})


def fake_result(cfg: SimConfig, seed: int) -> TrialResult:
    n = cfg.scene.n_particles
    rng = np.random.default_rng(seed)
    left = n // 2
    exit_times = np.full(n, np.nan)
    exit_times[left:] = np.sort(rng.uniform(0, 100, n - left))
    return TrialResult(
        seed=seed, w_over_d=cfg.scene.w_over_d, g=cfg.physics.g, n_particles=n, outcome=CLOGGED, n_remaining=left,
        n_exited=n - left, t_end=1.0, t_settle=1.0, steps=10, force_evals=40, cg_iters=0, wall_time=0.1,
        exit_times=exit_times, final_ids=np.arange(left, dtype=np.int32), final_positions=rng.normal(size=(left, 2)),
        final_radii=np.ones(left), arch_ids=np.arange(min(left, 3), dtype=np.int32),
    )  # fmt: skip


@PROFILE
@given(valid_configs())
def test_valid_configurations_validate_and_round_trip_through_json(cfg):
    assert validate(cfg) is cfg
    assert SimConfig.from_json(cfg.to_json()) == cfg


@settings(max_examples=25, deadline=None)
@given(valid_configs(max_particles=100), st.integers(0, 2**62))
def test_valid_configurations_round_trip_through_the_archive(cfg, seed):
    with tempfile.TemporaryDirectory() as tmp:
        path = os.path.join(tmp, "c.h5")
        result = fake_result(cfg, seed)
        append_trials(path, cfg, [result], {"device": "cpu"})
        c = open_archive(path)
        assert c.config == cfg
        assert c.config_of(0) == cfg
        assert SimConfig.from_json(c.config_json) == cfg
        # a trial at another condition of the same base configuration
        other = cfg.with_condition(cfg.scene.w_over_d * 0.5, cfg.physics.g * 2)
        validate(other)
        append_trials(path, other, [replace(fake_result(other, seed), seed=seed)], {"device": "cpu"})
        c = open_archive(path)
        assert c.config == cfg and c.config_of(1) == other


@PROFILE
@given(valid_configs(), st.sampled_from(sorted(BAD_VALUES)), st.data())
def test_one_invalid_field_is_a_config_error(cfg, key, data):
    value = data.draw(st.sampled_from(BAD_VALUES[key]), label="value")
    bad = with_field(cfg, key, value)
    with pytest.raises(ConfigError) as info:
        validate(bad)
    assert "\n" not in str(info.value)


@PROFILE
@given(valid_configs())
def test_a_half_width_that_does_not_clear_the_exit_is_refused(cfg):
    bad = with_field(cfg, "scene.half_width", cfg.scene.exit_half_width + 0.5)
    with pytest.raises(ConfigError, match="must exceed the exit half-width"):
        validate(bad)


# -- the sweep's TOML / option edge ------------------------------------------------------

scalar_values = st.one_of(
    st.booleans(), st.integers(-10**6, 10**6), st.floats(allow_nan=False, allow_infinity=False, width=64),
    st.text(alphabet="abcxyz019 .-_", max_size=8),
)  # fmt: skip


def toml_literal(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return repr(v) if math.isfinite(v) else ("nan" if math.isnan(v) else ("inf" if v > 0 else "-inf"))
    if isinstance(v, list):
        return "[" + ", ".join(toml_literal(x) for x in v) + "]"
    return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'


def accepted(kind, v) -> bool:
    if kind.optional and isinstance(v, str) and v.strip().lower() == "none":
        return True
    return {
        "int": isinstance(v, int) and not isinstance(v, bool),
        "float": isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v),
        "str": isinstance(v, str) and bool(v.strip()),
        "bool": isinstance(v, bool),
    }[kind.kind]


@settings(max_examples=200, deadline=None)
@given(st.sampled_from([k for k in FIELD_KINDS if k not in ("scene.w_over_d", "physics.g")]), scalar_values)
def test_toml_fields_accept_exactly_their_type(key, value):
    kind = FIELD_KINDS[key]
    if kind.kind == "float" and isinstance(value, str):
        return  # a string is the option syntax there ('0.1:1:3'), tested below
    if accepted(kind, value):
        got = toml_values(value, kind, key)
        assert len(got) == 1
    else:
        with pytest.raises(SweepError, match=key):
            toml_values(value, kind, key)


@settings(max_examples=60, deadline=None)
@given(st.lists(st.floats(1e-6, 1e6, allow_nan=False), min_size=1, max_size=8, unique=True))
def test_option_lists_parse_back_to_the_values_written(values):
    assert parse_values(",".join(repr(v) for v in values), "float", "--w-over-d") == tuple(values)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(
    st.dictionaries(
        st.sampled_from(["out", "seed", "trials", "w_over_d", "g", "preset", "junk"]),
        st.one_of(scalar_values, st.lists(scalar_values, max_size=3)),
        max_size=4,
    )
)
def test_any_toml_file_is_a_spec_or_one_clear_error(tmp_path, data):
    path = tmp_path / "s.toml"
    path.write_text("".join(f"{k} = {toml_literal(v)}\n" for k, v in data.items()))
    try:
        spec = spec_from_toml(path)
    except SweepError as exc:
        assert "\n" not in str(exc) and str(path) in str(exc)
        return
    assert "junk" not in data
    for key in ("seed", "trials"):
        if key in spec:
            assert isinstance(spec[key], int) and not isinstance(spec[key], bool)


# -- truncated archives ------------------------------------------------------------------------


@pytest.fixture(scope="module")
def archive_bytes(tmp_path_factory) -> bytes:
    cfg = SimConfig(scene=Scene(n_particles=200))
    path = tmp_path_factory.mktemp("trunc") / "c.h5"
    append_trials(path, cfg, [fake_result(cfg, s) for s in range(20)], {"device": "cpu"})
    append_trials(path, cfg, [fake_result(cfg, s) for s in range(20, 30)], {"device": "cpu"})
    return path.read_bytes()


def test_a_truncated_archive_is_a_clear_error(tmp_path, archive_bytes):
    path = tmp_path / "t.h5"
    path.write_bytes(archive_bytes[: len(archive_bytes) // 2])
    with pytest.raises(ArchiveError, match=r"is corrupted: .*truncated file: eof = \d+"):
        open_archive(path)


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.floats(0.0, 1.0, exclude_max=True))
def test_any_truncation_of_an_archive_is_an_archive_error(tmp_path, archive_bytes, fraction):
    path = tmp_path / "t.h5"
    path.write_bytes(archive_bytes[: int(len(archive_bytes) * fraction)])
    with pytest.raises(ArchiveError) as info:
        open_archive(path)
    assert "\n" not in str(info.value)
