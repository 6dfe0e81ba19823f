"""Run the group's 2017 reference code (IDL, under GNU Data Language) beside hopper.

The reference code (github.com/ericweeks-physics/clogging, GPL-3.0) is not part of
this repository: bring it to the machine and point this wrapper at it with
``--code DIR`` or ``HOPPER_REF2017=DIR``.  GDL comes from the distribution
(``apt-get install gnudatalanguage``).  docs/reference.md says how to run the
comparisons.

Two drivers, both hopper's own .pro files in this folder:

- ``hopper_ref_stats.pro`` runs ``hopperbub16`` itself, unchanged, from its own
  random initial state, and writes every saved frame (``stats``);
- ``hopper_ref_traj.pro`` runs the reference code's step (``sa_rungekutta`` and its
  neighbour routines, on the same schedule as ``hopperbub16``) from a given state,
  in the settling phase (floor in) or the flowing phase, and writes the positions
  and velocities after every step (``traj``).

Usage::

    python scripts/reference/reference.py stats --w-over-d 1.5 --trials 4 --out DIR
    python scripts/reference/reference.py summary DIR... --json archive/reference/weeks2017_idl.json
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
FRAME_COLUMNS = ("x", "y", "vx", "vy", "radius", "inv_radius", "frame", "id")
EXIT_CONDITIONS = {1: "drained", 2: "timeout", 3: "clogged"}
"""hopperbub16's exit flag: 1 flowed out, 2 reached maxframes (the code reports
it as a clog; hopper keeps it apart), 3 max |v_y| / g < 1e-10 over particles
above the exit."""


class ReferenceError(RuntimeError):
    """The reference run cannot start or failed (one line)."""


def find_gdl() -> str:
    """Path of the GDL executable ($GDL or `gdl` on PATH), or a one-line error."""
    exe = os.environ.get("GDL") or shutil.which("gdl")
    if not exe or not Path(exe).exists():
        raise ReferenceError(
            "GNU Data Language (gdl) not found: install it (apt-get install gnudatalanguage) or set GDL=/path/to/gdl"
        )
    return exe


def find_code(code: str | os.PathLike | None) -> Path:
    """The folder holding hopperbub16.pro (--code, else $HOPPER_REF2017), or a one-line error."""
    path = code or os.environ.get("HOPPER_REF2017")
    if not path:
        raise ReferenceError(
            "the 2017 reference code is not given: clone github.com/ericweeks-physics/clogging and pass --code DIR "
            "or set HOPPER_REF2017=DIR"
        )
    path = Path(path)
    if not (path / "hopperbub16.pro").is_file():
        raise ReferenceError(f"{path} does not hold hopperbub16.pro (the 2017 reference code)")
    return path


def gdl_version(gdl: str) -> str:
    out = subprocess.run([gdl, "--version"], capture_output=True, text=True, check=False)
    return (out.stdout or out.stderr).strip().splitlines()[-1] if (out.stdout or out.stderr) else "unknown"


def code_commit(code: Path) -> str:
    """The reference code's git commit, when the folder is a git checkout (else 'unknown')."""
    out = subprocess.run(["git", "-C", str(code), "rev-parse", "HEAD"], capture_output=True, text=True, check=False)
    return out.stdout.strip() if out.returncode == 0 else os.environ.get("HOPPER_REF2017_COMMIT", "unknown")


def idl_double(x: float) -> str:
    """x as an IDL double literal (a bare 0.05 would be a single-precision float)."""
    return f"{float(x):.17e}".replace("e", "d")


def run_gdl(gdl: str, code: Path, statement: str, log: Path, timeout: float | None = None) -> None:
    """Run one GDL statement with this folder and the reference code on !PATH."""
    env = dict(os.environ, GDL_PATH=f"{HERE}:{code}", OMP_NUM_THREADS=os.environ.get("OMP_NUM_THREADS", "1"))
    with open(log, "w") as out:
        proc = subprocess.run(
            [gdl, "-quiet", "-e", statement], stdout=out, stderr=subprocess.STDOUT, env=env, timeout=timeout, check=False
        )
    text = log.read_text(errors="replace")
    if proc.returncode != 0 or re.search(r"^% (?!Compiled module|HOPPERBUB16: (opening exit now|should update))", text, re.M):
        first = next((line for line in text.splitlines() if line.startswith("% ") and "Compiled module" not in line), "")
        raise ReferenceError(f"GDL failed ({proc.returncode}): {first or text.strip().splitlines()[-1:]}")


# -- hopperbub16 itself: statistics -------------------------------------------------------


@dataclass
class StatsRun:
    """One run of hopperbub16 from its own initial state."""

    seed: int
    n_particles: int
    w_over_d: float
    g: float
    narrow: float | None
    dt: float
    overflowmax: float
    outcome: str  # drained / clogged / timeout (EXIT_CONDITIONS)
    n_left: int  # particles left in the computation at the end (the code's "num")
    frame_steps: list[int]  # step count of every saved frame after the opening
    in_hopper: list[int]  # particles with y > 0 at each saved frame
    wall_s: float
    opening: list[list[float]] | None = None  # [x, y, vx, vy, R] of each particle at the first frame after opening


_FRAME_LINE = re.compile(r"^\s*(\d+)/\s*(\d+)\s+(\d+)\s")


def _frame_log(text: str) -> tuple[list[int], int]:
    """Step counts of the saved frames after the exit opened, and the exit flag, from
    hopperbub16's printout (one line per saved frame: 'icount/maxframes count ...')."""
    opened = text.find("opening exit now")
    if opened < 0:
        return [], _exit_flag(text)
    steps = [int(m.group(3)) for m in map(_FRAME_LINE.match, text[opened:].splitlines()) if m]
    return steps, _exit_flag(text)


def _exit_flag(text: str) -> int:
    m = re.search(r"exit condition =\s*(\d+)", text)
    if not m:
        raise ReferenceError("hopperbub16 printed no exit condition")
    return int(m.group(1))


def read_frames(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """hopper_ref_stats.pro's file: (jamstate (4,), frames (nrow, 8) float64)."""
    raw = path.read_bytes()
    nrow, ncol = np.frombuffer(raw[:8], "<i4")
    jam = np.frombuffer(raw[8:40], "<f8")
    frames = np.frombuffer(raw[40:], "<f8").reshape(nrow, ncol)
    return jam, frames


def run_stats(
    *,
    seed: int,
    n_particles: int,
    w_over_d: float,
    g: float,
    narrow: float | None,
    dt: float = 0.1,
    overflowmax: float = 0.4,
    maxframes: int = 30000,
    code: str | os.PathLike | None = None,
) -> StatsRun:
    """One hopperbub16 run (N, g, w = 2 w/d, side walls at +-narrow) from seed."""
    gdl, ref = find_gdl(), find_code(code)
    with tempfile.TemporaryDirectory(prefix="hopper_ref_") as tmp:
        out, log = Path(tmp) / "frames.bin", Path(tmp) / "gdl.log"
        narrow_kw = f", narrow={idl_double(narrow)}" if narrow else ""
        statement = (
            f"hopper_ref_stats, '{out}', num={n_particles}, gravity={idl_double(g)}, width={idl_double(2.0 * w_over_d)}"
            f"{narrow_kw}, seed={seed}, maxframes={maxframes}, overflowmax={idl_double(overflowmax)}, dt={idl_double(dt)}"
        )
        t0 = time.perf_counter()
        run_gdl(gdl, ref, statement, log)
        wall = time.perf_counter() - t0
        steps, flag = _frame_log(log.read_text(errors="replace"))
        jam, frames = read_frames(out)
    frame_no = frames[:, 6].astype(np.int64)
    first = frames[frame_no == 1]
    opening = first[np.argsort(first[:, 7])][:, [0, 1, 2, 3, 4]].tolist() if len(first) else None
    in_hopper = np.bincount(frame_no[frames[:, 1] > 0.0], minlength=frame_no.max() + 1)[1:]
    n_frames = int(frame_no.max()) if len(frame_no) else 0
    in_hopper = np.concatenate([in_hopper, np.zeros(max(0, n_frames - len(in_hopper)), np.int64)])
    return StatsRun(
        seed=seed, n_particles=n_particles, w_over_d=w_over_d, g=g, narrow=narrow, dt=dt, overflowmax=overflowmax,
        outcome=EXIT_CONDITIONS[flag], n_left=int(jam[2]) if flag != 1 else 0,
        frame_steps=steps[:n_frames], in_hopper=[int(v) for v in in_hopper], wall_s=wall, opening=opening,
    )  # fmt: skip


def summarise(runs: list[dict]) -> dict:
    """Outcome counts and the pooled discharge rate (hopper/analysis/discharge.py)
    of stats runs, from the count in the hopper at their saved frames."""
    from hopper.analysis.discharge import pooled_rate, window_from_counts

    windows = []
    for r in runs:
        times = np.asarray(r["frame_steps"], dtype=np.float64) * r["dt"]
        windows.append(window_from_counts(times - times[0], np.asarray(r["in_hopper"]), r["n_particles"]) if len(times) else None)
    counts = {k: sum(r["outcome"] == k for r in runs) for k in ("drained", "clogged", "timeout")}
    return {"trials": len(runs), **counts, **pooled_rate(windows).as_dict()}


# -- a given state: trajectories ------------------------------------------------------------


def write_state(path: Path, positions: np.ndarray, radii: np.ndarray, velocities: np.ndarray | None = None) -> None:
    """The drivers' input file: int32 n, float64 x[n], y[n], vx[n], vy[n], R[n]."""
    positions = np.asarray(positions, dtype=np.float64).reshape(-1, 2)
    n = len(positions)
    v = np.zeros((n, 2)) if velocities is None else np.asarray(velocities, dtype=np.float64).reshape(n, 2)
    cols = np.stack([positions[:, 0], positions[:, 1], v[:, 0], v[:, 1], np.asarray(radii, dtype=np.float64)])
    path.write_bytes(np.int32(n).tobytes() + cols.astype("<f8").tobytes())


@dataclass
class Trajectory:
    """hopper_ref_traj.pro's output: the state after every step (step 0: the input)."""

    step: np.ndarray  # (S,) int
    wallstate: np.ndarray  # (S,) int: 3 settling (floor in), 2 flowing
    n_left: np.ndarray  # (S,) int: particles still computed
    frame: np.ndarray  # (S,) bool: the code's tests (settle, removal, clog) ran after this step
    position: np.ndarray  # (S, n, 2) float64 [<R>], NaN once removed
    velocity: np.ndarray  # (S, n, 2) float64 [<R>/time], the step's RK4 mean velocity


def read_trajectory(path: Path) -> Trajectory:
    raw = path.read_bytes()
    n = int(np.frombuffer(raw[:4], "<i4")[0])
    rec = np.frombuffer(raw[4:], "<f8").reshape(-1, 4 + 4 * n)
    xv = rec[:, 4:].reshape(-1, n, 4)
    return Trajectory(
        step=rec[:, 0].astype(np.int64), wallstate=rec[:, 1].astype(np.int64), n_left=rec[:, 2].astype(np.int64),
        frame=rec[:, 3] != 0, position=xv[:, :, :2].copy(), velocity=xv[:, :, 2:].copy(),
    )  # fmt: skip


def run_trajectory(
    positions: np.ndarray,
    radii: np.ndarray,
    *,
    g: float,
    w_over_d: float,
    nsteps: int,
    settling: bool,
    velocities: np.ndarray | None = None,
    dt: float = 0.1,
    narrow: float | None = None,
    overflowmax: float = 0.4,
    angle: float = 34.0,
    code: str | os.PathLike | None = None,
) -> Trajectory:
    """Step the reference code nsteps from a given state (settling: the floor at
    y = 0.5 is in and the exit opens once the pile has settled)."""
    gdl, ref = find_gdl(), find_code(code)
    with tempfile.TemporaryDirectory(prefix="hopper_ref_") as tmp:
        state, out, log = Path(tmp) / "state.bin", Path(tmp) / "traj.bin", Path(tmp) / "gdl.log"
        write_state(state, positions, radii, velocities)
        kw = f", narrow={idl_double(narrow)}" if narrow else ""
        kw += ", /settling" if settling else ""
        statement = (
            f"hopper_ref_traj, '{state}', '{out}', gravity={idl_double(g)}, dt={idl_double(dt)}, "
            f"width={idl_double(2.0 * w_over_d)}, angle={idl_double(angle)}, nsteps={int(nsteps)}, "
            f"overflowmax={idl_double(overflowmax)}{kw}"
        )
        run_gdl(gdl, ref, statement, log)
        return read_trajectory(out)


def run_from_state(
    positions: np.ndarray,
    radii: np.ndarray,
    *,
    g: float,
    w_over_d: float,
    maxframes: int,
    velocities: np.ndarray | None = None,
    dt: float = 0.1,
    narrow: float | None = None,
    overflowmax: float = 0.4,
    code: str | os.PathLike | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """hopperbub16 itself from a given state (its startbub; the exit open): its
    jamstate and frames (nrow, 8).  A cross-check of hopper_ref_traj.pro."""
    gdl, ref = find_gdl(), find_code(code)
    with tempfile.TemporaryDirectory(prefix="hopper_ref_") as tmp:
        state, out, log = Path(tmp) / "state.bin", Path(tmp) / "frames.bin", Path(tmp) / "gdl.log"
        write_state(state, positions, radii, velocities)
        kw = f", narrow={idl_double(narrow)}" if narrow else ""
        statement = (
            f"hopper_ref_stats, '{out}', num={len(radii)}, gravity={idl_double(g)}, width={idl_double(2.0 * w_over_d)}{kw}, "
            f"seed=1, maxframes={int(maxframes)}, overflowmax={idl_double(overflowmax)}, dt={idl_double(dt)}, "
            f"startfile='{state}'"
        )
        run_gdl(gdl, ref, statement, log)
        return read_frames(out)


# -- command line ---------------------------------------------------------------------------


def _cmd_stats(a: argparse.Namespace) -> None:
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    for k in range(a.trials):
        seed = a.seed + k
        path = out / f"w{a.w_over_d:g}_g{a.g:g}_N{a.particles}_s{seed}.json"
        if path.exists():
            continue
        run = run_stats(seed=seed, n_particles=a.particles, w_over_d=a.w_over_d, g=a.g, narrow=a.narrow, dt=a.dt,
                        overflowmax=a.overflowmax, maxframes=a.maxframes, code=a.code)  # fmt: skip
        tmp = path.with_suffix(".part")
        tmp.write_text(json.dumps(asdict(run)))
        tmp.replace(path)
        print(f"{path.name}: {run.outcome}, {run.n_left} left, {run.wall_s:.0f} s", flush=True)


TRAJECTORY_STEPS = (1, 10, 100, 1000)


def write_trajectory_file(
    out: Path,
    positions: np.ndarray,
    radii: np.ndarray,
    velocities: np.ndarray | None,
    *,
    settling: bool,
    nsteps: int,
    steps: Sequence[int] = TRAJECTORY_STEPS,
    code: str | os.PathLike | None = None,
    **scene,
) -> Trajectory:
    """Run the reference from a state and keep, as data hopper's tests read
    (tests/test_reference.py), the start state, the scene and the positions at
    `steps` (NPZ; float64)."""
    traj = run_trajectory(positions, radii, velocities=velocities, nsteps=nsteps, settling=settling, code=code, **scene)
    steps = [k for k in steps if k < len(traj.step)]
    gdl, ref = find_gdl(), find_code(code)
    np.savez_compressed(
        out, position0=np.asarray(positions, np.float64), radius=np.asarray(radii, np.float64),
        velocity0=np.zeros((len(radii), 2)) if velocities is None else np.asarray(velocities, np.float64),
        steps=np.asarray(steps, np.int64), position=traj.position[steps], wallstate=traj.wallstate[steps],
        n_left=traj.n_left[steps], settling=settling, scene=json.dumps(scene),
        provenance=json.dumps({"gdl_version": gdl_version(gdl), "code": "github.com/ericweeks-physics/clogging",
                               "code_commit": code_commit(ref), "driver": "scripts/reference/hopper_ref_traj.pro"}),
    )  # fmt: skip
    return traj


def _cmd_summary(a: argparse.Namespace) -> None:
    runs: dict[tuple, list[dict]] = {}
    for d in a.dirs:
        for p in sorted(Path(d).glob("*.json")):
            r = json.loads(p.read_text())
            runs.setdefault((r["n_particles"], r["w_over_d"], r["g"], r["narrow"], r["dt"]), []).append(r)
    from hopper.analysis.discharge import window_from_counts

    table = []
    for (n, w, g, narrow, dt), rs in sorted(runs.items()):
        row = {"n_particles": n, "w_over_d": w, "g": g, "narrow": narrow, "dt": dt, **summarise(rs)}
        per_trial = []
        for r in sorted(rs, key=lambda r: r["seed"]):
            times = np.asarray(r["frame_steps"], dtype=np.float64) * r["dt"]
            window = window_from_counts(times - times[0], np.asarray(r["in_hopper"]), r["n_particles"]) if len(times) else None
            per_trial.append({"seed": r["seed"], "outcome": r["outcome"], "n_left": r["n_left"],
                              "window": list(window) if window else None})  # fmt: skip
        row["per_trial"] = per_trial
        table.append(row)
    for row in table:
        print(json.dumps({k: v for k, v in row.items() if k != "per_trial"}))
    if a.json:
        gdl, code = find_gdl(), find_code(a.code)
        doc = {
            "what": "discharge rates and outcomes of the 2017 reference code (hopperbub16) run unchanged under GDL",
            "command": "python scripts/reference/reference.py stats --w-over-d W --trials K --seed S --out DIR "
                       "(then: summary DIR --json FILE)",
            "gdl_version": gdl_version(gdl),
            "code": "github.com/ericweeks-physics/clogging",
            "code_commit": code_commit(code),
            "rate_definition": "particles out per unit time while the hopper (y > 0) holds 90% -> 30% of N0, "
                               "pooled over the trials that reach 30%; rate_se: standard error over trials",
            "conditions": table,
        }  # fmt: skip
        Path(a.json).parent.mkdir(parents=True, exist_ok=True)
        Path(a.json).write_text(json.dumps(doc, indent=1) + "\n")


def compare_rates(reference: dict, campaign) -> list[dict]:
    """hopper's discharge rates and clog fractions (an archive of the weeks2017
    preset on the reference's scenes) beside the 2017 code's (the JSON that
    `summary --json` writes): per w/d, the relative difference, its z-score, and
    Fisher's exact test of the clog fractions."""
    from scipy.stats import fisher_exact

    from hopper.analysis.discharge import campaign_rates

    rates = campaign_rates(campaign)
    t = campaign.trials
    rows = []
    for ref in reference["conditions"]:
        key = (float(ref["w_over_d"]), float(ref["g"]))
        if key not in rates:
            continue
        mine = rates[key]
        sel = (t["w_over_d"] == key[0]) & (t["g"] == key[1])
        outcome = t["outcome"][sel].astype(str)
        h_clog, h_n = int((outcome == "clogged").sum()), int(((outcome == "clogged") | (outcome == "drained")).sum())
        r_clog, r_n = int(ref["clogged"]), int(ref["clogged"] + ref["drained"])
        _, p_fisher = fisher_exact([[h_clog, h_n - h_clog], [r_clog, r_n - r_clog]])
        diff = mine.rate / ref["rate"] - 1.0
        se = float(np.hypot(mine.se, ref["rate_se"]))
        rows.append({
            "w_over_d": key[0], "g": key[1], "reference_rate": ref["rate"], "reference_se": ref["rate_se"],
            "reference_trials": ref["rate_trials"], "hopper_rate": mine.rate, "hopper_se": mine.se,
            "hopper_trials": mine.trials, "relative_difference": diff, "z": (mine.rate - ref["rate"]) / se,
            "reference_clogs": f"{r_clog}/{r_n}", "hopper_clogs": f"{h_clog}/{h_n}", "fisher_p": float(p_fisher),
        })  # fmt: skip
    return rows


def _cmd_compare(a: argparse.Namespace) -> None:
    from hopper.archive import open_archive

    reference = json.loads(Path(a.reference).read_text())
    for row in compare_rates(reference, open_archive(a.archive)):
        print(f"w/d {row['w_over_d']:g}: 2017 code {row['reference_rate']:.5f} +- {row['reference_se']:.5f} "
              f"({row['reference_trials']}), hopper {row['hopper_rate']:.5f} +- {row['hopper_se']:.5f} "
              f"({row['hopper_trials']}): {100 * row['relative_difference']:+.1f} % (z = {row['z']:+.1f}); clogs "
              f"{row['reference_clogs']} vs {row['hopper_clogs']}, Fisher p = {row['fisher_p']:.2f}")  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--code", help="folder of the 2017 reference code (default: $HOPPER_REF2017)")
    sub = p.add_subparsers(dest="cmd", required=True)
    s = sub.add_parser("stats", help="run hopperbub16 itself on one condition, one JSON file per trial")
    s.add_argument("--w-over-d", type=float, required=True)
    s.add_argument("--g", type=float, default=0.05)
    s.add_argument("--particles", type=int, default=100)
    s.add_argument("--narrow", type=float, default=6.0, help="side walls at x = +-NARROW (0: none)")
    s.add_argument("--dt", type=float, default=0.1)
    s.add_argument("--overflowmax", type=float, default=0.4, help="saved-frame interval, in distance fallen g t")
    s.add_argument("--maxframes", type=int, default=30000)
    s.add_argument("--trials", type=int, default=1)
    s.add_argument("--seed", type=int, default=1)
    s.add_argument("--out", required=True)
    s.set_defaults(func=_cmd_stats)
    m = sub.add_parser("summary", help="rates and outcomes of stats runs")
    m.add_argument("dirs", nargs="+")
    m.add_argument("--json", help="write the reference data file (e.g. archive/reference/weeks2017_idl.json)")
    m.set_defaults(func=_cmd_summary)
    c = sub.add_parser("compare", help="hopper's rates (an archive) beside the reference data file")
    c.add_argument("archive")
    c.add_argument("--reference", default=str(HERE.parent.parent / "archive" / "reference" / "weeks2017_idl.json"))
    c.set_defaults(func=_cmd_compare)
    a = p.parse_args(argv)
    if a.cmd == "stats" and a.narrow == 0:
        a.narrow = None
    try:
        a.func(a)
    except ReferenceError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
