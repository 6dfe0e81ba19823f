"""Neighbour-list rebuilds, roll-backs and launched steps of real trials at one
chunk reach (hopper.engine.CHUNK_REACH), on the CPU.

The counts depend only on the trajectory, not on the device, so with a rebuild's
and a step's GPU times (`loop_profile` in scripts/gpu_suite.py) they say what a
reach costs in campaigns, where the dense-pile benchmark cannot (BENCHMARKS.md,
thirty-fifth session).

    python scripts/reach_counts.py REACH N W_OVER_D[,W_OVER_D...]

prints one JSON line: rebuilds, rollbacks, launched_steps, wall_s and each trial's
outcome and steps (g = 1e-2, lagged RK4, seeds 1000, 1001, ...).
"""

import json
import sys
import time
from dataclasses import replace

import hopper.engine as engine
from hopper.config import preset
from hopper.engine import Simulation, TrialSpec


def main(reach: float, n_particles: int, w_over_d: list[float]) -> dict:
    engine.CHUNK_REACH = reach
    base = preset("paper")
    cfg = replace(base, scene=replace(base.scene, n_particles=n_particles),
                  numerics=replace(base.numerics, solver="lagged"))
    sim = Simulation(cfg, [TrialSpec(w, 1e-2, 1000 + k) for k, w in enumerate(w_over_d)], "cpu")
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
    results = sim.run()
    return count | {"reach": reach, "n": n_particles, "w_over_d": w_over_d, "wall_s": time.perf_counter() - t0,
                    "outcomes": [r.outcome for r in results], "steps": [int(r.steps) for r in results]}


if __name__ == "__main__":
    if len(sys.argv) != 4:
        sys.exit("usage: python scripts/reach_counts.py REACH N W_OVER_D[,W_OVER_D...]")
    print(json.dumps(main(float(sys.argv[1]), int(sys.argv[2]), [float(w) for w in sys.argv[3].split(",")])))
