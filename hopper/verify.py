"""Replay archived trials and check that they come out bit for bit the same.

A trial is determined by the archive's base configuration at the trial's
condition (:meth:`Campaign.config_of`), its seed and the kind of device it ran on
(the provenance of the append that wrote it).  On the same kind of device, the
same Warp version and the same package, the engine reproduces it exactly
(tests/test_engine.py), so :func:`verify_archive` re-runs it and compares
everything the archive holds about it: outcome, counts, steps, times, every exit
time, the final state and the arch, bitwise.  A trial made on CUDA cannot be
checked on a machine without CUDA: it is reported as *skipped*, never as passed.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from hopper.archive import Campaign, open_archive
from hopper.outcomes import TrialResult

OK, MISMATCH, SKIPPED = "ok", "mismatch", "skipped"

SCALARS = ("outcome", "n_particles", "n_remaining", "n_exited", "steps", "force_evals", "cg_iters", "t_end", "t_settle")
ARRAYS = (
    ("exit_times", np.float64),
    ("final_ids", np.int32),
    ("final_positions", np.float64),
    ("final_radii", np.float64),
    ("arch_ids", np.int32),
)
"""What is compared; wall_time is not (it is a measurement, not an outcome)."""


@dataclass
class TrialCheck:
    """The verdict on one archived trial."""

    index: int
    w_over_d: float
    g: float
    seed: int
    device: str
    """The device the trial was recorded on (provenance 'device')."""
    status: str = OK
    differences: list[str] = field(default_factory=list)
    note: str = ""

    def describe(self) -> str:
        return f"trial {self.index} (w/d={self.w_over_d:g}, g={self.g:g}, seed={self.seed}, {self.device})"


@dataclass
class VerifyReport:
    path: str
    checks: list[TrialCheck] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)

    def count(self, status: str) -> int:
        return sum(c.status == status for c in self.checks)

    @property
    def passed(self) -> bool:
        """True only when every selected trial was replayed and matched."""
        return bool(self.checks) and all(c.status == OK for c in self.checks)


def recorded_device(campaign: Campaign, k: int) -> str:
    """The device alias ('cpu', 'cuda:0', ...) recorded for trial k ('' if none)."""
    index = int(campaign.trials["append_index"][k])
    prov = campaign.appends[index] if 0 <= index < len(campaign.appends) else {}
    return str(prov.get("device", campaign.provenance.get("device", "")))


def _bits_equal(a: np.ndarray, b: np.ndarray) -> bool:
    return a.shape == b.shape and a.dtype == b.dtype and np.ascontiguousarray(a).tobytes() == np.ascontiguousarray(b).tobytes()


def compare(archived: TrialResult, replayed: TrialResult) -> list[str]:
    """What differs between an archived trial and its replay, one line each ([] if
    nothing does).  Floats are compared bit for bit."""
    out = []
    for name in SCALARS:
        a, b = getattr(archived, name), getattr(replayed, name)
        same = np.float64(a).tobytes() == np.float64(b).tobytes() if isinstance(a, float) else a == b
        if not same:
            out.append(f"{name}: archived {a!r}, replayed {b!r}")
    for name, dtype in ARRAYS:
        a = np.asarray(getattr(archived, name), dtype=dtype)
        b = np.asarray(getattr(replayed, name), dtype=dtype)
        if _bits_equal(a, b):
            continue
        if a.shape != b.shape:
            out.append(f"{name}: archived shape {a.shape}, replayed {b.shape}")
            continue
        differ = a.tobytes() != b.tobytes()
        flat_a, flat_b = a.reshape(len(a), -1) if a.ndim else a, b.reshape(len(b), -1) if b.ndim else b
        rows = np.flatnonzero([ra.tobytes() != rb.tobytes() for ra, rb in zip(flat_a, flat_b)]) if differ else []
        text = f"{name}: {len(rows)} of {len(a)} rows differ (first at row {rows[0]})" if len(rows) else f"{name}: differs"
        if np.issubdtype(dtype, np.floating):
            both = np.isfinite(a) & np.isfinite(b)
            nan_mismatch = int(np.sum(np.isnan(a) != np.isnan(b)))
            if both.any():
                text += f", largest difference {float(np.max(np.abs(a[both] - b[both]))):.3g}"
            if nan_mismatch:
                text += f", {nan_mismatch} NaN where the other is not"
        out.append(text)
    return out


def _replay(config_json: str, specs: list[tuple[float, float, int]], device: str) -> list[TrialResult]:
    """Worker entry point: run the trials (w/d, g, seed) on device, as one batch,
    and complete them as the archive's were (:func:`hopper.campaign.archivable`)."""
    from hopper.campaign import archivable
    from hopper.config import SimConfig
    from hopper.engine import Simulation, TrialSpec
    from hopper.warp_setup import init_warp

    init_warp()
    config = SimConfig.from_json(config_json)
    return archivable(Simulation(config, [TrialSpec(*s) for s in specs], device).run(), config)


def _available(device: str) -> tuple[str | None, str]:
    """(device to replay on, '') or (None, why not)."""
    import warp as wp

    from hopper.warp_setup import init_warp

    init_warp()
    kind = device.split(":")[0]
    if kind == "cpu":
        return "cpu", ""
    if kind == "cuda":
        if not wp.is_cuda_available():
            return None, f"recorded on {device} and this machine has no CUDA device: it cannot be replayed here"
        try:
            wp.get_device(device)
            return device, ""
        except Exception:
            return "cuda", ""
    return None, f"recorded on an unknown kind of device {device!r}"


def _selected(campaign: Campaign, trials: Sequence[int] | None) -> list[int]:
    """The trial indices asked for (negative ones count from the end), each once."""
    n = campaign.n_trials
    if trials is None:
        return list(range(n))
    indices = []
    for k in trials:
        if not -n <= k < n:
            raise IndexError(
                f"trial {k} is out of range: {campaign.path} has {n} trials (0 to {n - 1})"
                if n
                else f"{campaign.path} has no trials"
            )
        indices.append(k % n)
    return list(dict.fromkeys(indices))


def _version_warnings(campaign: Campaign, indices: list[int]) -> list[str]:
    """A warning for trials made with another Warp or hopper version (bitwise replay is not promised there)."""
    import warp as wp

    from hopper import __version__

    out, warned = [], set()
    for k in indices:
        prov = campaign.appends[int(campaign.trials["append_index"][k])]
        recorded = str(prov.get("warp_version", ""))
        if recorded and recorded != wp.__version__ and "warp" not in warned:
            warned.add("warp")
            out.append(
                f"trials were made with Warp {recorded}, this is Warp {wp.__version__}: bitwise replay is only promised for the same version"
            )
        version = str(prov.get("package_version", ""))
        if version and version != __version__ and "package" not in warned:
            warned.add("package")
            out.append(f"trials were made with hopper {version}, this is hopper {__version__}")
    return out


def _jobs(campaign: Campaign, by_device: dict[str, list[int]], report: VerifyReport) -> list[tuple[str, str, list[int]]]:
    """(config JSON, device, trial indices) of each replay batch: on the CPU one
    trial per batch, with exactly the configuration it ran with; on CUDA up to
    4096 per batch.  Warns where the recorded device is another model."""
    import warp as wp

    t = campaign.trials
    jobs = []
    for device, ks in by_device.items():
        if device == "cpu":
            jobs += [(campaign.config_of(k).to_json(), device, [k]) for k in ks]
        else:
            jobs += [(campaign.config.to_json(), device, ks[i : i + 4096]) for i in range(0, len(ks), 4096)]
        names = {str(campaign.appends[int(t["append_index"][k])].get("device_name", "")) for k in ks}
        here = wp.get_device(device).name
        for name in sorted(names - {"", here}):
            report.warnings.append(f"some trials were recorded on {name!r} and are replayed on {here!r}")
    return jobs


def verify_archive(
    path: str | os.PathLike,
    trials: Sequence[int] | None = None,
    workers: int = 1,
    on_check: Callable[[TrialCheck], None] | None = None,
) -> VerifyReport:
    """Replay trials of an archive (all, or the indices given) and compare.

    CPU trials replay one per batch, in `workers` processes; CUDA trials of one
    recorded device in batches of up to 4096.  Raises ArchiveError for a bad file
    and IndexError for an index out of range.
    """
    from hopper.warp_setup import init_warp

    campaign = open_archive(path)
    indices = _selected(campaign, trials)
    report = VerifyReport(os.fspath(path))
    t = campaign.trials
    checks = {
        k: TrialCheck(k, float(t["w_over_d"][k]), float(t["g"][k]), int(t["seed"][k]), recorded_device(campaign, k))
        for k in indices
    }
    init_warp()
    report.warnings.extend(_version_warnings(campaign, indices))
    by_device: dict[str, list[int]] = {}
    for k in indices:
        device, why = _available(checks[k].device)
        if device is None:
            checks[k].status = SKIPPED
            checks[k].note = why
        else:
            by_device.setdefault(device, []).append(k)

    def finish(ks: list[int], results: list[TrialResult]) -> None:
        for k, replayed in zip(ks, results):
            check = checks[k]
            check.differences = compare(campaign.result(k), replayed)
            check.status = MISMATCH if check.differences else OK
            if on_check is not None:
                on_check(check)

    jobs = _jobs(campaign, by_device, report)
    for k in indices:
        if checks[k].status == SKIPPED and on_check is not None:
            on_check(checks[k])
    if workers > 1 and len(jobs) > 1 and all(d == "cpu" for _, d, _ in jobs):
        import concurrent.futures as futures
        import multiprocessing

        with futures.ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context("spawn")) as pool:
            running = {pool.submit(_replay, cj, [_spec(campaign, k) for k in ks], d): ks for cj, d, ks in jobs}
            for fut in futures.as_completed(running):
                finish(running[fut], fut.result())
    else:
        for cj, device, ks in jobs:
            finish(ks, _replay(cj, [_spec(campaign, k) for k in ks], device))
    report.checks = [checks[k] for k in indices]
    return report


def _spec(campaign: Campaign, k: int) -> tuple[float, float, int]:
    t = campaign.trials
    return float(t["w_over_d"][k]), float(t["g"][k]), int(t["seed"][k])
