"""The trials' results, read off a batch's state (docs/design.md#outcomes).

The engine reports what it integrated; the clogging arch of a clogged trial is
found by the campaign layer (:func:`hopper.campaign.archivable`)."""

from __future__ import annotations

from typing import TYPE_CHECKING, Sequence

import numpy as np

from hopper import certificate
from hopper.kernels.step_end import CHATTER, CHATTER_STEPS
from hopper.outcomes import STATUS_NAMES, Status, TrialResult

if TYPE_CHECKING:
    from hopper.engine.simulation import Simulation


def unstable_message(cause: int, t: float, integrator: str, solver: str, dt: float) -> str:
    """What blew up `t` time units into a trial, and what to try (cause: the
    trial's trial_unstable code)."""
    what = (
        f"a particle's step velocity reversed at each of {CHATTER_STEPS} steps without decaying (chatter)"
        if cause == CHATTER
        else "a velocity became non-finite, or a particle moved more than half its radius in one step"
    )
    return (
        f"the integration blew up ({what}) {t:.4g} time units into the trial, with integrator {integrator}"
        + (f", solver {solver}" if integrator != "implicit" else "")
        + f", dt = {dt:g}: "
        + (
            "the implicit step outran the motion it can follow; try a smaller --dt"
            if integrator == "implicit"
            else "dt is past this method's stability limit (measured: about 2.1 for euler and heun, 2.9 for "
            "rk4, 1.8-2.0 with the lagged solver on a settled pile; 0.69 and 0.96 for a lone small disk on a "
            "wall; docs/numerics.md); try a smaller --dt (the paper's is 0.1) or --integrator implicit"
        )
    )


def results_at_slots(sim: "Simulation", slots: Sequence[int]) -> list[TrialResult]:
    """The results of the trials in these slots of sim's state, in that order."""
    st = sim.state
    N = st.N
    status = st.trial_status.numpy()
    t_end = st.trial_time.numpy()
    t_settle = st.trial_settle_time.numpy()
    steps = st.trial_steps.numpy()
    evals = st.trial_evals.numpy()
    cg_iters = st.trial_cg_iters.numpy()
    cg_fail = st.trial_cg_fail.numpy()
    x = st.x.numpy().astype(np.float64).reshape(st.T, N, 2)
    exited = st.exited.numpy().reshape(st.T, N)
    exit_time = st.exit_time.numpy().reshape(st.T, N)
    cause = sim.context.end.trial_unstable.numpy()
    num = sim.config.numerics
    certified = certificate.result_fields(st, slots, steps)
    out = []
    for k, cert in zip(slots, certified):
        trial = int(sim.origin[k])
        spec = sim.trials[trial]
        code = int(status[k])
        keep = np.flatnonzero(exited[k] == 0).astype(np.int32)
        message = ""
        if code == Status.UNSTABLE:
            message = unstable_message(int(cause[k]), t_settle[k] + t_end[k], sim.tableau.name, num.solver, num.dt)
        elif cg_fail[k]:
            message = f"conjugate gradients hit max_cg_iter in {int(cg_fail[k])} stages"
        out.append(
            TrialResult(
                seed=spec.seed,
                w_over_d=spec.w_over_d,
                g=spec.g,
                n_particles=N,
                outcome=STATUS_NAMES.get(code, "running"),
                n_remaining=int(len(keep)),
                n_exited=int(N - len(keep)),
                t_end=float(t_end[k]),
                t_settle=float(t_settle[k]),
                steps=int(steps[k]),
                force_evals=int(evals[k]),
                cg_iters=int(cg_iters[k]),
                wall_time=sim.wall_time / len(sim.trials),
                exit_times=exit_time[k].copy(),
                final_ids=keep,
                final_positions=x[k, keep].copy(),
                final_radii=sim.initial_radii[trial, keep].copy(),
                message=message,
                frames=sim.frames.frames(trial, N),
                frame_steps=sim.frames.steps(trial),
                **cert,
            )
        )
    return out
