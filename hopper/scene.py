"""Hopper geometry, particle radii and initial placement (docs/design.md#scene), in NumPy.

Coordinates: the exit is the segment [-w/2, w/2] on y = 0, gravity points to -y.
The left slanted wall rises from the exit corner (-w/2, 0) at `wall_angle_deg` from
the horizontal, the right one from (w/2, 0); vertical side walls x = -X and x = +X
stand above the height where the wedge meets them (unless X is None).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from hopper.config import Scene


@dataclass(frozen=True)
class HopperGeometry:
    """The walls of one hopper, in units of <R>.

    Attributes:
        exit_half_width: w/2 [<R>].
        angle_rad: slanted-wall angle from the horizontal [rad].
        half_width: X [<R>] or None for slanted walls without side walls.
        outlet_walls: vertical walls x = +-w/2 below the exit.
    """

    exit_half_width: float
    angle_rad: float
    half_width: float | None
    outlet_walls: bool = False

    @classmethod
    def from_scene(cls, scene: Scene) -> "HopperGeometry":
        return cls(scene.exit_half_width, math.radians(scene.wall_angle_deg), scene.half_width, scene.outlet_walls)

    @property
    def left_corner(self) -> np.ndarray:
        return np.array([-self.exit_half_width, 0.0])

    @property
    def right_corner(self) -> np.ndarray:
        return np.array([self.exit_half_width, 0.0])

    @property
    def left_normal(self) -> np.ndarray:
        """Unit normal of the left slanted wall, pointing into the hopper."""
        return np.array([math.sin(self.angle_rad), math.cos(self.angle_rad)])

    @property
    def right_normal(self) -> np.ndarray:
        return np.array([-math.sin(self.angle_rad), math.cos(self.angle_rad)])

    @property
    def join_height(self) -> float:
        """Height where the slanted walls meet the side walls (inf without side walls)."""
        if self.half_width is None:
            return math.inf
        return (self.half_width - self.exit_half_width) * math.tan(self.angle_rad)

    def inner_half_width(self, y: float | np.ndarray, margin: float = 0.0):
        """Largest |x| at height y whose distance to every wall is at least `margin`."""
        s, c = math.sin(self.angle_rad), math.cos(self.angle_rad)
        half = self.exit_half_width + (np.asarray(y) * c - margin) / s
        if self.half_width is not None:
            half = np.minimum(half, self.half_width - margin)
        return half

    def wall_polyline(self, y_top: float) -> tuple[np.ndarray, np.ndarray]:
        """Left and right wall as (k, 2) polylines from the exit corner up to y_top (for drawing)."""
        polylines = []
        for sign in (-1.0, 1.0):
            corner = np.array([sign * self.exit_half_width, 0.0])
            pts = [corner]
            if self.outlet_walls:
                pts.insert(0, np.array([sign * self.exit_half_width, -10.0]))
            y_join = min(self.join_height, y_top)
            x_join = sign * (self.exit_half_width + y_join / math.tan(self.angle_rad))
            pts.append(np.array([x_join, y_join]))
            if y_top > y_join:
                pts.append(np.array([x_join, y_top]))
            polylines.append(np.array(pts))
        return polylines[0], polylines[1]


def draw_radii(n: int, polydispersity: float, clip_sigma: float, rng: np.random.Generator) -> np.ndarray:
    """Radii [<R>], shape (n,), float64: Gaussian, sd = polydispersity, clipped at
    +-clip_sigma sd, then rescaled so that the sample mean is exactly 1 (docs/design.md#scene)."""
    r = 1.0 + polydispersity * rng.standard_normal(n)
    r = np.clip(r, 1.0 - clip_sigma * polydispersity, 1.0 + clip_sigma * polydispersity)
    return r / r.mean()


def place_in_rows(radii: np.ndarray, geometry: HopperGeometry, floor_y: float, rng: np.random.Generator) -> np.ndarray:
    """Initial centres [<R>], shape (n, 2), float64: loose rows filling the hopper
    from the temporary floor upward, following the wedge.

    Sites are 2 R_max + gap apart and jittered by less than gap/2, so no two
    particles and no particle and wall overlap at the start.
    """
    n = len(radii)
    rmax = float(radii.max())
    gap = 0.1
    pitch = 2.0 * rmax + gap
    jitter = 0.45 * gap
    pos = np.empty((n, 2))
    i = 0
    y = floor_y + rmax + gap
    while i < n:
        half = float(geometry.inner_half_width(y, margin=rmax + gap))
        if half >= 0.0:
            k = int(math.floor(2.0 * half / pitch)) + 1
            k = min(k, n - i)
            # centre the row so it is symmetric about x = 0
            xs = (np.arange(k) - 0.5 * (k - 1)) * pitch
            pos[i : i + k, 0] = xs + rng.uniform(-jitter, jitter, k)
            pos[i : i + k, 1] = y + rng.uniform(-jitter, jitter, k)
            i += k
        y += pitch
    return pos


def place_weeks2017_rows(radii: np.ndarray, geometry: HopperGeometry, rng: np.random.Generator) -> np.ndarray:
    """Initial centres [<R>], shape (n, 2), float64, as the 2017 code places them
    (hopperbub16's starting positions, with NumPy's draws for its two uniform
    samples ranx, rany in [-1, 1)): a row starts at x = -w/2 + 1 (later rows at the
    left wall's x at the row's height, + 1 + ranx_i), y = 1 + 1.8 k + rany_i;
    particles are set 2 + ranx_i apart until x passes the right wall's x at the
    row's height minus 1 (or the side wall X, when there is one).  Particles
    overlap each other, the walls and the temporary floor."""
    n = len(radii)
    ranx = (rng.uniform(size=n) - 0.5) * 2.0
    rany = (rng.uniform(size=n) - 0.5) * 2.0
    half = geometry.exit_half_width
    cot = math.cos(geometry.angle_rad) / math.sin(geometry.angle_rad)
    narrow = geometry.half_width
    pos = np.empty((n, 2))
    x0, y0 = -half + 1.0, 1.0
    for i in range(n):
        pos[i] = (x0, y0 + rany[i])
        x0 += 2.0 + ranx[i]
        thresh = half + y0 * cot - 1.0
        if narrow is not None:
            thresh = min(thresh, narrow)
        if x0 > thresh:
            y0 += 1.8
            x0 = -half - y0 * cot + ranx[i] + 1.0
            if narrow is not None:
                x0 = max(x0, -narrow + 1.0 + ranx[i])
    return pos


def trial_rng(seed: int) -> np.random.Generator:
    """The generator that draws a trial's radii and placement from its seed."""
    return np.random.default_rng(np.random.SeedSequence(int(seed)))


def initial_state(scene: Scene, floor_y: float, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """(positions (n, 2) [<R>], radii (n,) [<R>]) of a trial, both float64, from its seed."""
    rng = trial_rng(seed)
    radii = draw_radii(scene.n_particles, scene.polydispersity, scene.clip_sigma, rng)
    geometry = HopperGeometry.from_scene(scene)
    if scene.fill == "weeks2017":
        return place_weeks2017_rows(radii, geometry, rng), radii
    positions = place_in_rows(radii, geometry, floor_y, rng)
    return positions, radii
