"""The numbers the paper quotes, shipped as hopper/data/paper_reference.json.

Tao, Wilson & Weeks, Phys. Rev. E 104, 044909 (2021), arXiv:2104.01698; every
entry of the file names the figure, table or paragraph it comes from.
"""

from __future__ import annotations

import json
import math
from functools import lru_cache
from importlib import resources

from hopper.analysis.gompertz import GompertzFit


@lru_cache(maxsize=1)
def load() -> dict:
    """The reference data as a dict (parsed once)."""
    text = resources.files("hopper").joinpath("data/paper_reference.json").read_text(encoding="utf-8")
    return json.loads(text)


def fig5_gompertz_fit(w_over_d: float, g: float, n0: int) -> GompertzFit | None:
    """The paper's Fig. 5 Gompertz fit (h0, b) at this condition as a GompertzFit
    (lambda0 = h0 e^{-N0 b}; no intervals), or None where the paper quotes none."""
    ref = load()["fig5_gompertz"]
    if not (math.isclose(g, ref["g"], rel_tol=1e-6) and n0 == ref["n_particles"]):
        return None
    for r in ref["rows"]:
        if math.isclose(w_over_d, r["w_over_d"], rel_tol=1e-6):
            lam0 = r["h0"] * math.exp(-n0 * r["b"])
            nan2 = (math.nan, math.nan)
            return GompertzFit(
                n0=n0,
                n_trials=r["trials"],
                n_clogged=0,
                n_censored=0,
                lambda0=lam0,
                b=r["b"],
                b_ci=nan2,
                h0=r["h0"],
                h0_ci=nan2,
                eta=lam0 / r["b"],
                eta_ci=nan2,
                loglik=math.nan,
                level=math.nan,
                b_at_bound=False,
            )
    return None
