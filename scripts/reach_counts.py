"""Neighbour-list rebuilds, roll-backs and launched steps of real trials at one
chunk reach (hopper.engine.CHUNK_REACH), on the CPU.

The counts depend only on the trajectory, not on the device, so with a rebuild's
and a step's GPU times (`loop_profile` in scripts/gpu_suite.py) they say what a
reach costs in campaigns, where the dense-pile benchmark cannot (BENCHMARKS.md,
thirty-fifth session).

    python scripts/reach_counts.py REACH N W_OVER_D[,W_OVER_D...] [--repeat K]
        [--device cuda] [--max-steps S]

prints one JSON line: rebuilds, rollbacks, launched_steps, wall_s, the batch's
particle-steps/s and each trial's outcome and steps (g = 1e-2, lagged RK4, seeds
1000, 1001, ...; the w/d list repeated K times).  With --max-steps the batch stops
there (outcome "running" for trials not yet ended): on the GPU, the rate of a real
campaign's opening stretch.
"""

import argparse
import json
import time
from dataclasses import replace

import hopper.engine as engine
from hopper.config import preset
from hopper.engine import Simulation, TrialSpec


def main(reach: float, n_particles: int, w_over_d: list[float], device: str = "cpu", max_steps: int | None = None) -> dict:
    engine.CHUNK_REACH = reach
    base = preset("paper")
    cfg = replace(base, scene=replace(base.scene, n_particles=n_particles),
                  numerics=replace(base.numerics, solver="lagged"))
    sim = Simulation(cfg, [TrialSpec(w, 1e-2, 1000 + k) for k, w in enumerate(w_over_d)], device)
    count = {"rebuilds": 0, "rollbacks": 0, "launched_steps": 0}
    rebuild, restore, launch = sim.rebuild_lists, sim.state.restore, sim.launch_steps

    def counted_rebuild():
        count["rebuilds"] += 1
        return rebuild()

    def counted_restore(snap):
        count["rollbacks"] += 1
        return restore(snap)

    def counted_launch(n):
        count["launched_steps"] += n
        return launch(n)

    sim.rebuild_lists, sim.state.restore, sim.launch_steps = counted_rebuild, counted_restore, counted_launch
    t0 = time.perf_counter()
    results = sim.run(max_steps=max_steps)
    wall = time.perf_counter() - t0
    steps = [int(r.steps) for r in results]
    return count | {"reach": reach, "n": n_particles, "device": device, "trials": len(w_over_d), "wall_s": wall,
                    "particle_steps_per_s": len(w_over_d) * n_particles * max(steps) / wall,
                    "outcomes": sorted({r.outcome for r in results}) if len(results) > 16 else [r.outcome for r in results],
                    "steps": steps if len(results) <= 16 else [min(steps), max(steps)]}


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description="rebuilds and roll-backs of real trials at one chunk reach")
    ap.add_argument("reach", type=float)
    ap.add_argument("n_particles", type=int)
    ap.add_argument("w_over_d", help="comma-separated")
    ap.add_argument("--repeat", type=int, default=1)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--max-steps", type=int, default=None)
    a = ap.parse_args()
    wds = [float(w) for w in a.w_over_d.split(",")] * a.repeat
    print(json.dumps(main(a.reach, a.n_particles, wds, a.device, a.max_steps)))
