"""Softness delta/d: deformation of a particle under its own weight over its diameter.

Tao, Wilson & Weeks, PRE 104, 044909 (2021), Results (before Fig. 4), use
delta/d to put simulations and experiments on one axis (Fig. 4):

- simulation: delta/d = 2 g/F0 ("balancing the gravitational force on a particle
  with the contact force against a hypothetical horizontal wall");
- experiment: delta from the Hertz law with the particle's weight m g sin(theta)
  and the E* of Table I.

docs/analysis.md works both out; what the simulation convention corresponds to
is stated in `simulation_delta_over_d`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

G_EARTH = 9.80665
"""Standard gravity [m/s^2]."""


def simulation_delta_over_d(g: np.ndarray, F0: float = 1.0) -> np.ndarray:
    """The paper's simulation softness, delta/d = 2 g/F0 (dimensionless).

    In the model's units (rho = <R> = 1, d = 2) a particle of radius R resting
    on a particle of the same size, under its weight rho g R^2, has the pair
    overlap delta_pair = 2 R - r that solves F0 (1 - r/(2R)) = rho g R^2, i.e.
    delta_pair = 2 rho g R^3 / F0 = 2 g <R>/F0.  So 2 g/F0 is delta_pair/<R>.
    The literal balance the paper describes -- the same particle on a flat wall,
    F0 (1 - h/R) = rho g R^2 -- gives the overlap delta_wall = g <R>/F0, i.e.
    delta_wall/d = g/(2 F0) (`wall_delta_over_d`), four times smaller.  The
    paper's 2 g/F0 is kept so that simulation and experiment are placed as in its
    Fig. 4; on the log axis of that figure the factor is a constant shift.
    """
    return 2.0 * np.asarray(g, dtype=float) / F0


def wall_delta_over_d(g: np.ndarray, F0: float = 1.0, rho: float = 1.0, R: float = 1.0) -> np.ndarray:
    """Overlap of a particle resting on a flat wall under its weight, over d = 2R.

    Wall force F0 (1 - h/R) (the wall is a particle of radius 0, docs/design.md#model)
    balances the weight rho g R^2 at h = R (1 - rho g R^2/F0), so
    delta = R - h = rho g R^3/F0 and delta/d = rho g R^2/(2 F0).
    """
    return rho * np.asarray(g, dtype=float) * R**2 / (2.0 * F0)


def hertz_delta_over_d(d: float, E_star: float, density: float, theta_deg: float, g_earth: float = G_EARTH) -> float:
    """Hertz deformation of a sphere under its own weight, over its diameter.

    Hertz (Johnson, Contact Mechanics, 1985, sec. 4.2) for a sphere of radius
    R = d/2 pressed on a rigid flat by a force F: F = (4/3) E* R^{1/2} delta^{3/2},
    E* = E/(1 - nu^2) of the sphere (Table I).  The force is the weight in the
    plane of the tilted hopper, F = rho (pi/6) d^3 g sin(theta).  Hence

        delta = [3 F / (4 E* sqrt(d/2))]^{2/3}.

    Two equal spheres pressed together by F approach each other by exactly
    2 delta (effective radius R/2, effective modulus E*/2), i.e. each deforms by
    delta: the same number.

    Args (SI): d [m], E_star [Pa], density [kg/m^3], theta_deg [degrees from horizontal].
    """
    force = density * math.pi / 6.0 * d**3 * g_earth * math.sin(math.radians(theta_deg))
    delta = (3.0 * force / (4.0 * E_star * math.sqrt(d / 2.0))) ** (2.0 / 3.0)
    return delta / d


@dataclass(frozen=True)
class ExperimentalSoftness:
    """delta/d of one particle type of Table I at one tilt angle."""

    particle: str
    theta_deg: float
    d_mm: float
    E_star_kPa: float
    density_kg_m3: float
    delta_over_d: float


def experimental_softness(reference: dict) -> list[ExperimentalSoftness]:
    """delta/d for every particle of Table I at every tilt angle of Fig. 2.

    Args:
        reference: the paper reference data (hopper.analysis.reference.load()),
            whose "table_I" gives d and E* and whose "densities" state the
            assumed densities (the paper gives none).
    """
    rows = []
    for p in reference["table_I"]["rows"]:
        rho = reference["densities"]["values_kg_m3"][p["particle"]]
        for theta in reference["tilt_angles_deg"]["values"]:
            rows.append(
                ExperimentalSoftness(
                    particle=p["particle"],
                    theta_deg=float(theta),
                    d_mm=p["d_mm"],
                    E_star_kPa=p["E_star_kPa"],
                    density_kg_m3=rho,
                    delta_over_d=hertz_delta_over_d(p["d_mm"] * 1e-3, p["E_star_kPa"] * 1e3, rho, theta),
                )
            )
    return rows
