"""Host side of the certified clog test (kernels/clog_certificate.py): the per-trial
arrays a batch carries for it, the struct its kernels read, and what a trial's
result records of it.

Every trial evaluates the certificate at its checks: with Protocol.clog_test =
'certified' the first check at which it holds ends the trial as clogged; with
'threshold' the trial runs on to the threshold test and its result records where
the certificate held first (``t_certified``, ``steps_certified``,
``n_left_certified``; the campaign layer adds ``arch_certified``), so that one
threshold run shows what the certificate would have given on the same trial.
"""

from __future__ import annotations

import numpy as np
import warp as wp

from hopper.kernels.clog_certificate import CERT_END, CERT_SHADOW, certificate_functions, initial_window

WINDOW_ARRAYS = tuple(initial_window(1))
"""The per-trial (T,) arrays of the certificate (BatchState attributes, evolving)."""
STATE_ARRAYS = (*WINDOW_ARRAYS, "x_cert")
"""Every evolving array of the certificate: the window and what it recorded."""

_DTYPES = {"float64": wp.float64, "int32": wp.int32, "int64": wp.int64}


def mode(config) -> int:
    """CERT_END for Protocol.clog_test = 'certified', else CERT_SHADOW."""
    return CERT_END if config.protocol.clog_test == "certified" else CERT_SHADOW


def allocate(state, vec2, device) -> None:
    """The certificate's fresh arrays on a BatchState: the (T,) window
    (kernels/clog_certificate.py initial_window) and x_cert (P,) vec2 [<R>]."""
    for name, (value, dtype) in initial_window(state.T).items():
        setattr(state, name, wp.array(np.full(state.T, value, dtype=dtype), dtype=_DTYPES[dtype], device=device))
    state.x_cert = wp.zeros(state.P, dtype=vec2, device=device)


def struct(state, config, scalar):
    """The Certificate struct of a BatchState under config."""
    c = certificate_functions(scalar).Certificate()
    c.mode = mode(config)
    c.n_per_trial = state.N
    for name in ("x", "v_step", "v_last", "radius", "exited", *STATE_ARRAYS):
        setattr(c, name, getattr(state, name))
    return c


def result_fields(state, slots, final_steps: np.ndarray) -> list[dict]:
    """Per slot of a BatchState: the TrialResult fields of the certificate.

    certified_ids and certified_positions (particles in the hopper when it held,
    [<R>]) are filled where the trial ran on past that check (a threshold run), so
    that :func:`hopper.campaign.archivable` can compare the arch then with the final
    one (arch_certified)."""
    times = state.trial_time_cert.numpy()
    steps = state.trial_steps_cert.numpy()
    left = state.trial_remaining_cert.numpy()
    x_cert = None
    out = []
    for k in slots:
        fields = {"t_certified": float(times[k]), "steps_certified": int(steps[k]), "n_left_certified": int(left[k])}
        if 0 <= steps[k] < final_steps[k]:
            if x_cert is None:
                x_cert = state.x_cert.numpy().astype(np.float64).reshape(state.T, state.N, 2)
            ids = np.flatnonzero(np.isfinite(x_cert[k, :, 0])).astype(np.int32)
            fields["certified_ids"] = ids
            fields["certified_positions"] = x_cert[k, ids].copy()
        out.append(fields)
    return out
