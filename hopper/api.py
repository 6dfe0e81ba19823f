"""The Python API: run trials, sweep grids, read archives and fit them from a
script or a notebook (docs/python.md).

A thin layer over the library, which does the work: :func:`make_config` over
:mod:`hopper.config`, :func:`run_trials` over :func:`hopper.sweep.run_condition`,
:func:`sweep` over :func:`hopper.sweep.run_sweep`, :func:`open_archive` over
:func:`hopper.archive.open_archive`, :func:`fit` over
:func:`hopper.analysis.tables.analyse`.  `hopper sim` calls :func:`make_config`
and :func:`run_trials`, `hopper fit` calls :func:`fit`, so a script and the
command line run the same code.  Errors are the library's one-line exceptions
(:class:`~hopper.config.ConfigError`, :class:`~hopper.archive.ArchiveError`,
:class:`~hopper.analysis.tables.AnalysisError`).

Importing this module (and so ``import hopper``) imports neither Warp nor h5py:
the functions import what they need when called.
"""

from __future__ import annotations

import contextlib
import os
import sys
import warnings
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable, NamedTuple, Sequence

if TYPE_CHECKING:
    import numpy as np

    from hopper.analysis.tables import Analysis
    from hopper.archive import Campaign
    from hopper.campaign import CampaignSummary
    from hopper.config import SimConfig
    from hopper.outcomes import TrialResult
    from hopper.sweep import SweepSummary

PathLike = str | os.PathLike

TABLE_COLUMNS = (
    "seed",
    "w_over_d",
    "g",
    "n_particles",
    "outcome",
    "n_remaining",
    "n_exited",
    "n_out",
    "t_end",
    "t_settle",
    "steps",
    "force_evals",
    "cg_iters",
    "wall_time",
    "arch_size",
    "n_frames",
)
"""Columns of the trials table: those of :data:`hopper.archive.TRIAL_COLUMNS`
(units and meaning there, and in docs/archive.md) and ``n_frames`` (frames stored)."""

SECTIONS = ("scene", "physics", "numerics", "protocol")


def _field_sections() -> dict[str, str]:
    """Configuration field name -> its section, e.g. 'dt' -> 'numerics' (every
    field name is unique across the sections)."""
    from hopper.config import Numerics, Physics, Protocol, Scene

    classes = {"scene": Scene, "physics": Physics, "numerics": Numerics, "protocol": Protocol}
    return {f.name: section for section in SECTIONS for f in fields(classes[section])}


# -- configuration ----------------------------------------------------------


def make_config(
    preset: str = "paper", *, w_over_d: float = 1.6, g: float = 1e-2, n_particles: int | None = None, **overrides: Any
) -> "SimConfig":
    """A validated :class:`~hopper.config.SimConfig`: the preset ('paper' or
    'weeks2017') with the condition (w/d, g), N0 and any configuration field given
    by its name, e.g. ``dt=0.05``, ``solver="lagged"``, ``half_width=10`` (None:
    no side walls), ``wall_angle_deg=34``, ``max_time=2e4``, ``clog_speed=1e-9``
    (the fields of :class:`~hopper.config.Scene`, ``Physics``, ``Numerics``,
    ``Protocol``; docs/model.md and docs/numerics.md say what they mean).

    Raises ConfigError for an unknown preset or field, or a value out of range.
    """
    from hopper.config import ConfigError, validate
    from hopper.config import preset as preset_config

    cfg = preset_config(preset)
    given: dict[str, dict[str, Any]] = {section: {} for section in SECTIONS}
    given["scene"]["w_over_d"] = w_over_d
    given["physics"]["g"] = g
    if n_particles is not None:
        given["scene"]["n_particles"] = n_particles
    sections = _field_sections()
    for name, value in overrides.items():
        if name not in sections or name in ("w_over_d", "g", "n_particles"):
            known = ", ".join(sorted(n for n in sections if n not in ("w_over_d", "g", "n_particles")))
            raise ConfigError(f"unknown configuration field {name!r}; known: {known}")
        given[sections[name]][name] = value
    for section, values in given.items():  # 8 for a float field is 8.0, as the command line parses it
        kinds = {f.name: str(f.type) for f in fields(getattr(cfg, section))}
        for name, value in values.items():
            if kinds[name] in ("float", "float | None") and isinstance(value, int) and not isinstance(value, bool):
                values[name] = float(value)
    cfg = replace(cfg, **{section: replace(getattr(cfg, section), **values) for section, values in given.items() if values})
    return validate(cfg)


# -- tables -----------------------------------------------------------------


class FinalState(NamedTuple):
    """The particles left in the hopper at the end of a trial."""

    ids: "np.ndarray"
    """(n_remaining,) int32."""
    positions: "np.ndarray"
    """(n_remaining, 2) float64 [<R>], centres (x, y)."""
    radii: "np.ndarray"
    """(n_remaining,) float64 [<R>]."""


def _table(columns: dict[str, "np.ndarray"]):
    """The trials as a pandas DataFrame when pandas is installed, else a NumPy
    structured array (one field per column)."""
    try:
        import pandas
    except ImportError:
        return _structured(columns)
    return pandas.DataFrame({name: columns[name] for name in TABLE_COLUMNS})


def _structured(columns: dict[str, "np.ndarray"]) -> "np.ndarray":
    import numpy as np

    n = len(columns["seed"])
    array = np.zeros(n, dtype=[(name, columns[name].dtype) for name in TABLE_COLUMNS])
    for name in TABLE_COLUMNS:
        array[name] = columns[name]
    return array


class _Trials:
    """What :class:`Results` and :class:`Archive` share: a table of trials
    (row k = trial k) and each trial's arrays."""

    def _columns(self) -> dict[str, "np.ndarray"]:
        raise NotImplementedError

    @property
    def n_trials(self) -> int:
        return len(self._columns()["seed"])

    def __len__(self) -> int:
        return self.n_trials

    @property
    def trials(self):
        """The trials, one row each (:data:`TABLE_COLUMNS`): a pandas DataFrame when
        pandas is installed, else a NumPy structured array; ``outcome`` is a str
        ('clogged', 'drained' or 'timeout'); ``trials["outcome"]`` works for both."""
        return _table(self._columns())

    @property
    def trial_array(self) -> "np.ndarray":
        """The trials as a NumPy structured array, whether or not pandas is installed."""
        return _structured(self._columns())

    def result(self, k: int) -> "TrialResult":
        raise NotImplementedError

    def exit_times(self, k: int) -> "np.ndarray":
        """(n_particles,) float64 [b<R>/F0]: when each particle id of trial k left
        through the exit, after opening; NaN: never."""
        return self.result(k).exit_times

    def final_state(self, k: int) -> FinalState:
        """Trial k's particles left in the hopper at the end: ids, positions, radii."""
        r = self.result(k)
        return FinalState(r.final_ids, r.final_positions, r.final_radii)

    def arch_ids(self, k: int) -> "np.ndarray":
        """(arch_size,) int32: ids of trial k's clogging arch, lowest first from the
        left (empty: none); their positions are in :meth:`final_state`."""
        return self.result(k).arch_ids

    def frames(self, k: int) -> tuple["np.ndarray", "np.ndarray"]:
        """Trial k's frames (``save_every``): positions (n_frames, n_particles, 2)
        float32 [<R>] (NaN once a particle left the computation) and steps
        (n_frames,) int64; n_frames = 0 without frames."""
        r = self.result(k)
        return r.frames, r.frame_steps


# -- running ------------------------------------------------------------------


@dataclass(eq=False)
class Results(_Trials):
    """The trials one :func:`simulate` (or :func:`run_trials`) call ran.

    ``trials`` (the table), ``exit_times(k)``, ``final_state(k)``, ``arch_ids(k)``
    and ``frames(k)`` refer to these trials only, sorted by seed (an archive
    appended to may hold others: :meth:`archive`).
    """

    config: "SimConfig"
    """The configuration the trials ran with."""
    provenance: dict[str, Any]
    """What was recorded with them (package and Warp versions, git commit, device, ...)."""
    path: Path | None
    """The archive they were appended to (None: not archived)."""
    summary: "CampaignSummary" = field(repr=False)
    """What the run produced (cost, failures)."""
    results: list["TrialResult"] = field(init=False, repr=False)
    """The archivable trials as the engine returned them, by seed."""

    def __post_init__(self) -> None:
        self.results = sorted(self.summary.results, key=lambda r: r.seed)

    @property
    def failures(self) -> list[Any]:
        """Trials stopped as unstable (the integration blew up; ``message`` says
        what to try), as :class:`hopper.sweep.TrialSummary` (w_over_d, g, seed,
        message, ...): never archived, not in ``trials``."""
        return list(self.summary.failures)

    @property
    def wall_time(self) -> float:
        """Seconds the run took."""
        return self.summary.wall_time

    @property
    def particle_steps(self) -> int:
        """Sum over trials of steps x N."""
        return self.summary.particle_steps

    def result(self, k: int) -> "TrialResult":
        """Trial k as the engine returned it."""
        return self.results[k]

    def _columns(self) -> dict[str, "np.ndarray"]:
        import numpy as np

        from hopper.archive import TRIAL_COLUMNS

        columns = {}
        for name in TABLE_COLUMNS:
            if name == "n_frames":
                columns[name] = np.array([len(r.frame_steps) for r in self.results], dtype="<i4")
            else:
                dtype = "U8" if name == "outcome" else TRIAL_COLUMNS[name][0]
                columns[name] = np.array([getattr(r, name) for r in self.results], dtype=dtype)
        return columns

    def archive(self) -> "Archive":
        """The archive the trials were appended to, as it is now."""
        if self.path is None:
            from hopper.archive import ArchiveError

            raise ArchiveError("these trials were not archived (out=None)")
        return open_archive(self.path)


def _check_counts(**given: int | None) -> None:
    """trials >= 1 (at most MAX_TRIALS), workers >= 0, batch and save_every >= 1,
    seed an int64 >= 0; None: not given (all but trials and workers)."""
    from hopper.config import ConfigError
    from hopper.seeds import MAX_SEED, MAX_TRIALS

    low = {"trials": 1, "workers": 0, "batch": 1, "save_every": 1, "seed": 0}
    for name, value in given.items():
        if value is None and name not in ("trials", "workers"):
            continue
        if not isinstance(value, int) or isinstance(value, bool) or value < low[name]:
            if name == "seed":
                raise ConfigError(f"--seed must be a non-negative integer, got {value!r}")
            raise ConfigError(f"{name} must be an integer >= {low[name]}, got {value!r}")
    if given["trials"] > MAX_TRIALS:
        raise ConfigError(f"trials must be at most {MAX_TRIALS:,}, got {given['trials']}")
    if given["seed"] is not None and given["seed"] > MAX_SEED:
        raise ConfigError(f"--seed must be a non-negative integer of at most 2**63 - 1, got {given['seed']}")


def run_trials(
    config: "SimConfig",
    *,
    trials: int = 1,
    seed: int | None = None,
    out: PathLike | None = None,
    device: str = "cpu",
    devices: Sequence[str] = (),
    workers: int = 1,
    batch: int | None = None,
    save_every: int | None = None,
    resume: bool = False,
    command_line: str | None = None,
    on_start: Callable[[], None] | None = None,
    on_trials_done: Callable[[list[Any]], None] | None = None,
    on_warning: Callable[[str], None] | None = None,
    on_progress: Callable[..., None] | None = None,
    keep_results: bool = True,
) -> Results:
    """Run ``trials`` trials of ``config``'s condition, appending each finished
    trial to the archive ``out`` (created if missing; None: keep them in memory):
    `hopper sim`, a one-point sweep (:func:`hopper.sweep.run_condition`).

    Seeds: trial k of the condition gets seed ``trial_seed(seed, w/d, g, k)``
    (docs/campaigns.md), taking the next k that the archive does not hold and
    that no other run on the same archive has taken (hopper/claims.py: seeds are
    taken a task at a time as the trials start, so concurrent runs never
    collide); an archive made with ``seed + k`` keeps that scheme.  ``seed``
    None: the archive's campaign seed (0 for a new one); another one is refused.
    ``resume``: ``trials`` is the condition's total, and only the k < trials the
    archive lacks run.  ``workers``: CPU worker processes (0: one per core; at
    most one per trial); ``devices``: several devices, one worker each (instead
    of ``device`` and ``workers``); ``batch``: trials per task (CPU: 1; CUDA:
    all, up to a launch's worth); ``save_every``: store every particle's position every this
    many steps (frames).  ``on_start()`` is called once the checks have passed,
    before any trial runs; ``on_trials_done(trials)`` with the summaries
    (:class:`hopper.sweep.TrialSummary`: w_over_d, g, seed, outcome, n_out,
    wall_time, message) of trials as they end (unstable ones included);
    ``on_warning(text)`` with each warning of hopper/limits.py (a dt past the
    stability limit, a run of days); ``on_progress``: a
    :data:`hopper.progress.ProgressSink` (particles out of each running trial).
    ``keep_results``: False keeps the summary's results empty (a long campaign's
    memory stays bounded).

    Raises ConfigError or ArchiveError (one line) before anything runs: a bad
    argument, an unwritable output, an unavailable device, an archive made with
    another configuration or campaign seed, a run that cannot work
    (hopper/limits.py).
    """
    import tempfile

    from hopper.config import ConfigError

    _check_counts(trials=trials, workers=workers, batch=batch, save_every=save_every, seed=seed)
    from hopper.campaign import CampaignSummary, read_results
    from hopper.limits import check_feasible
    from hopper.outputs import check_output_file
    from hopper.sweep import run_condition

    if out is not None:
        out = Path(out)
        if out.suffix not in (".h5", ".hdf5"):
            raise ConfigError(f"the archive must end in .h5 or .hdf5, got {out}")
        check_output_file(out, "the archive")  # before any trial runs
    n_workers = len(devices) if devices else min(workers or os.cpu_count() or 1, trials)
    for warning in check_feasible(config, trials, devices[0] if devices else device, n_workers, batch):
        if on_warning is not None:
            on_warning(warning)

    def report(rep) -> None:
        if on_trials_done is not None:
            on_trials_done(rep.trials + rep.failures)

    with tempfile.TemporaryDirectory(prefix="hopper-") if out is None else contextlib.nullcontext() as tmp:
        path = Path(tmp) / "trials.h5" if out is None else out  # in memory: a private archive, read back
        run = run_condition(config, path, trials=trials, seed=seed, resume=resume, device=device, devices=devices,
                            workers=n_workers, batch=batch, save_every=save_every, command_line=command_line or " ".join(sys.argv),
                            on_start=on_start, on_report=report, on_progress=on_progress)  # fmt: skip
        ran = {(t.w_over_d, t.g, t.seed) for t in run.campaigns[0].trials}
        results = read_results(path, ran) if keep_results and ran else []
    summary = CampaignSummary(results, list(run.failures), run.wall_time, run.particle_steps)
    return Results(config=config, provenance=run.provenance, path=out, summary=summary)


def simulate(
    w_over_d: float = 1.6,
    g: float = 1e-2,
    n_particles: int | None = None,
    trials: int = 1,
    preset: str = "paper",
    device: str = "cpu",
    seed: int | None = None,
    out: PathLike | None = None,
    *,
    workers: int = 1,
    batch: int | None = None,
    save_every: int | None = None,
    resume: bool = False,
    on_trials_done: Callable[[list[Any]], None] | None = None,
    **overrides: Any,
) -> Results:
    """Simulate ``trials`` trials at one condition (w/d, g): what `hopper sim`
    does, from Python.

    Args:
        w_over_d: exit width w in mean diameters d = 2<R>.
        g: gravity g/F0.
        n_particles: N0 (None: the preset's, 800).
        trials: how many; they take the next values of k (seed
            ``trial_seed(seed, w/d, g, k)``) that ``out`` does not hold for the condition.
        preset: 'paper' (the paper's model) or 'weeks2017' (the 2017 reference code).
        device: 'cpu', 'cuda' or 'cuda:k'.
        seed: the campaign seed (None: ``out``'s, 0 for a new one).
        out: an archive (.h5) to append every finished trial to, created if
            missing; None: the trials stay in memory only.
        workers, batch, save_every, resume, on_trials_done: as for :func:`run_trials`.
        **overrides: any configuration field by name (:func:`make_config`), e.g.
            ``half_width=10``, ``dt=0.05``, ``solver="lagged"``.

    Returns the :class:`Results`; warns (``UserWarning``) for trials stopped as
    unstable, which are in ``Results.failures`` and not archived.
    """
    config = make_config(preset, w_over_d=w_over_d, g=g, n_particles=n_particles, **overrides)
    results = run_trials(config, trials=trials, seed=seed, out=out, device=device, workers=workers, batch=batch,
                         save_every=save_every, resume=resume, command_line="hopper.simulate (Python)",
                         on_trials_done=on_trials_done,
                         on_warning=lambda text: warnings.warn(text, stacklevel=3))  # fmt: skip
    for r in results.failures:
        warnings.warn(f"trial seed {r.seed} (w/d={r.w_over_d:g}, g={r.g:g}) was not archived: {r.message}", stacklevel=2)
    return results


def sweep(
    w_over_d: float | Sequence[float] = 1.6,
    g: float | Sequence[float] = 1e-2,
    n_particles: int | None = None,
    trials: int = 1,
    preset: str = "paper",
    device: str = "cpu",
    seed: int = 0,
    out: PathLike = "sweep.h5",
    *,
    devices: Sequence[str] = (),
    workers: int = 1,
    batch: int | None = None,
    executor: str = "auto",
    scheduler: str | None = None,
    resume: bool = False,
    on_report: Callable[[Any], None] | None = None,
    **overrides: Any,
) -> "Archive":
    """Sweep the grid w/d x g with ``trials`` trials per point into one archive
    ``out``: what `hopper sweep` does for a grid without archive axes.

    Each trial's seed derives from the campaign seed and its condition
    (docs/campaigns.md); the sweep is crash-safe, and ``resume=True`` continues
    one in ``out`` (without it an existing ``out`` is an error).  ``executor``:
    'auto', 'inline', 'processes' or 'dask' (``scheduler``: a Dask scheduler's
    address); ``workers``: processes; ``devices``: several devices, e.g.
    ``["cuda:0", "cuda:1"]``, one worker each (instead of ``device`` and
    ``workers``); ``on_report(report)`` is called as each task ends.  ``**overrides``: configuration fields by name, one value each
    (:func:`make_config`); for axes that make one archive per value (N, solver,
    ...) use :func:`hopper.sweep.run_sweep` with a :class:`~hopper.sweep.SweepSpec`.

    Returns the :class:`Archive`, its ``sweep_summary`` set; warns
    (``UserWarning``) when trials were unstable or the sweep is incomplete.
    """
    from hopper.config import ConfigError
    from hopper.sweep import build_spec, run_sweep

    sections = _field_sections()
    settings: dict[str, tuple] = {}
    if n_particles is not None:
        overrides = {"n_particles": n_particles, **overrides}
    for name, value in overrides.items():
        if name not in sections or name in ("w_over_d", "g"):
            raise ConfigError(f"unknown configuration field {name!r}")
        if isinstance(value, (list, tuple)):
            raise ConfigError(
                f"{name}: give one value (hopper.sweep writes one archive; hopper.sweep.run_sweep "
                "makes one archive per value of an axis)"
            )
        settings[f"{sections[name]}.{name}"] = (value,)

    def values(x, name: str) -> tuple[float, ...]:  # one number or any sequence of them (a list, an array)
        import numpy as np

        try:
            return tuple(float(v) for v in np.atleast_1d(np.asarray(x, dtype=np.float64)))
        except (TypeError, ValueError):
            raise ConfigError(f"{name} must be a number or a list of numbers, got {x!r}") from None

    spec = build_spec(
        out=os.fspath(out),
        seed=seed,
        trials=trials,
        preset=(preset,),
        settings=settings,
        w_over_d=values(w_over_d, "w_over_d"),
        g=values(g, "g"),
    )
    summary = run_sweep(
        spec,
        device=device,
        devices=devices,
        workers=workers,
        batch=batch,
        executor=executor,
        scheduler=scheduler,
        resume=resume,
        command_line="hopper.sweep (Python)",
        on_report=on_report,
    )
    for r in summary.failures:
        warnings.warn(f"trial seed {r.seed} (w/d={r.w_over_d:g}, g={r.g:g}) was not archived: {r.message}", stacklevel=2)
    if not summary.complete:
        warnings.warn(f"the sweep in {out} is incomplete; run it again with resume=True", stacklevel=2)
    archive = open_archive(summary.campaigns[0].plan.path)
    archive.sweep_summary = summary
    return archive


# -- reading ------------------------------------------------------------------


@dataclass(eq=False)
class Archive(_Trials):
    """A campaign archive opened by :func:`open_archive`: its trials as a table,
    each trial's arrays, the configuration and the provenance.  Thin over
    :class:`hopper.archive.Campaign` (``campaign``), which holds the file in memory
    (the frames' positions are read when asked for)."""

    campaign: "Campaign" = field(repr=False)
    sweep_summary: "SweepSummary | None" = field(default=None, repr=False)
    """What :func:`sweep` returned, for an archive it wrote."""

    @property
    def path(self) -> Path:
        return Path(self.campaign.path)

    @property
    def config(self) -> "SimConfig":
        """The base configuration; each trial's condition is in its row (:meth:`config_of`)."""
        return self.campaign.config

    @property
    def provenance(self) -> dict[str, Any]:
        """Provenance of the append that created the file."""
        return self.campaign.provenance

    @property
    def appends(self) -> list[dict[str, Any]]:
        """Provenance of every append, in order."""
        return self.campaign.appends

    @property
    def schema_version(self) -> tuple[int, int]:
        return self.campaign.schema_version

    def config_of(self, k: int) -> "SimConfig":
        """The full configuration trial k ran with."""
        return self.campaign.config_of(k)

    def conditions(self) -> list[dict[str, Any]]:
        """Per (w/d, g): trials, clogged, drained, timeout, mean n_out of the clogs."""
        return self.campaign.conditions()

    def _columns(self) -> dict[str, "np.ndarray"]:
        return {name: self.campaign.trials[name] for name in TABLE_COLUMNS}

    def result(self, k: int) -> "TrialResult":
        """Trial k as the engine produced it (frames included, read from the file)."""
        return self.campaign.result(k)

    def exit_times(self, k: int) -> "np.ndarray":
        return self.campaign.exit_times(k)

    def final_state(self, k: int) -> FinalState:
        return FinalState(*self.campaign.final_state(k))

    def arch_ids(self, k: int) -> "np.ndarray":
        return self.campaign.arch_ids(k)

    def frames(self, k: int) -> tuple["np.ndarray", "np.ndarray"]:
        return self.campaign.frames(k)

    def frame_times(self, k: int) -> "np.ndarray":
        """(n_frames,) float64 [b<R>/F0]: time of each frame since the trial started
        (settling included; the exit opened at ``trials["t_settle"][k]``)."""
        return self.campaign.frame_times(k)

    def frame_radii(self, k: int) -> "np.ndarray":
        """(n_particles,) float64 [<R>]: every particle's radius, for the frames."""
        return self.campaign.frame_radii(k)

    def export(self, k: int, out: PathLike, format: str | None = None):
        """Write trial k's frames to ``out`` as GSD or extended XYZ (``format``
        'gsd' or 'xyz'; None: from the suffix): `hopper export`
        (:func:`hopper.export.export_trial`, which says what the files hold)."""
        from hopper.export import export_trial

        return export_trial(self.campaign, k, out, format)


def open_archive(path: PathLike) -> Archive:
    """Read a campaign archive (:func:`hopper.archive.open_archive`; raises
    ArchiveError with one line for a missing, foreign or damaged file)."""
    from hopper.archive import open_archive as open_campaign

    return Archive(campaign=open_campaign(path))


# -- fitting ------------------------------------------------------------------


def _paths(archives: Any) -> list[str] | None:
    """The archive paths behind ``archives`` (None: Results, fitted from memory)."""
    if isinstance(archives, (str, os.PathLike)):
        return [os.fspath(archives)]
    if isinstance(archives, Archive):
        return [os.fspath(archives.path)]
    if isinstance(archives, Results):
        return None
    paths: list[str] = []
    for item in archives:
        inner = _paths(item)
        if inner is None:
            from hopper.config import ConfigError

            raise ConfigError("Results are fitted alone (their trials, from memory); give archives in a list")
        paths.extend(inner)
    return paths


def fit(
    archives: Any,
    *,
    bootstrap: int = 500,
    seed: int = 0,
    level: float = 0.90,
    leading_seeds: bool = False,
    across_numerics: bool = False,
    particles: int | None = None,
) -> "Analysis":
    """Fit the clogging statistics of one campaign: what `hopper fit` computes.

    Args:
        archives: an archive path, an :class:`Archive`, a list of paths or
            archives of one base configuration, or :class:`Results` (the trials
            of that run only, from memory; ``leading_seeds`` and
            ``across_numerics`` do not apply).
        bootstrap: replicates of the parametric bootstrap of the KS p-value (0: skip).
        seed: the bootstrap's seed.
        level: confidence level of the Gompertz profile-likelihood intervals.
        leading_seeds: keep of each condition only its trials before the first
            hole in its sweep's seed sequence (docs/campaigns.md).
        across_numerics: archives that differ only in their numerics make one campaign.
        particles: keep only trials with this N0.

    Returns a :class:`hopper.analysis.tables.Analysis`: ``conditions`` (counts,
    P_clog with its Wilson 95% interval ``p_low``/``p_high``, arch sizes),
    ``sigmoid_w`` and ``sigmoid_g`` (sigmoid fits in w/d and ln g), ``gompertz``
    (censored Gompertz fits with profile-likelihood intervals and the KS test),
    ``hazard``, ``notes``; :func:`hopper.analysis.tables.records` turns it into
    lists of dicts, one per table row (docs/analysis.md defines every quantity).

    Raises ArchiveError (unreadable archives, different configurations: fit them
    apart) or AnalysisError (nothing to analyse).
    """
    from hopper.analysis.tables import analyse
    from hopper.archive import load_trials

    paths = _paths(archives)
    if paths is None:
        table = archives._columns()
    else:
        table = load_trials(paths, across_numerics, leading_seeds)
    return analyse(table, n_boot=bootstrap, seed=seed, level=level, n_particles=particles)
