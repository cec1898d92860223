"""Obstacle geometry: the one definition of "how far is this point from this obstacle".

The agents' potential field (eq. 49) and safety filter and the world's clearance metrics all
measure obstacles with these functions, so "does this obstacle reach this altitude" has one
answer everywhere (:func:`vertical_gap`).

An obstacle is a row ``[x, y, z, radius, shape, z_min, z_max]`` (NED, metres): shape 0 a
vertical cylinder whose axis spans ``z_min <= z <= z_max`` (a rock on the sea floor that reaches
2 m below the surface has ``z_min = 2``; a pillar through the surface ``z_min = -30``; the
default, +-inf, is a column through everything), shape 1 a sphere (the z limits do not apply).
Rows of 5 columns (no extent) are read as unbounded cylinders, as they were before the extent.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence

import numpy as np

from ..fleet.messages import Obstacle

CYLINDER, SPHERE = 0, 1
COLUMNS = 7
_EPS = 1e-6  # floor of the horizontal / centre distance (on the axis the normal is 0)


def obstacle_row(o: Obstacle) -> list[float]:
    """``o`` as a row ``[x, y, z, radius, shape, z_min, z_max]`` (missing limits: +-inf)."""
    lo = -math.inf if o.z_min is None else float(o.z_min)
    hi = math.inf if o.z_max is None else float(o.z_max)
    return [*map(float, o.center), float(o.radius), 1.0 if o.shape == "sphere" else 0.0, lo, hi]


def obstacle_array(obstacles: Iterable[Obstacle]) -> np.ndarray:
    """(M, 7) rows of :func:`obstacle_row`."""
    return np.array([obstacle_row(o) for o in obstacles], float).reshape(-1, COLUMNS)


def as_rows(obstacles: np.ndarray) -> np.ndarray:
    """(M, 7) from (M, 5) or (M, 7) rows: 5-column rows get an unbounded extent."""
    obs = np.atleast_2d(np.asarray(obstacles, float))
    if obs.size == 0:
        return np.zeros((0, COLUMNS))
    if obs.shape[1] == COLUMNS:
        return obs
    inf = np.full((len(obs), 1), np.inf)
    return np.hstack([obs[:, :5], -inf, inf])


def vertical_gap(z: float, z_min: float, z_max: float) -> float:
    """How far ``z`` lies outside the obstacle's extent ``[z_min, z_max]`` (> 0 above or below
    it, the negative distance to the nearer end inside it; -inf for an unbounded column).

    The obstacle reaches altitude / depth ``z`` when this is <= 0.
    """
    return max(z_min - z, z - z_max)


def surface(p: Sequence[float], row: Sequence[float]) -> tuple[float, float, float, float]:
    """(d, nx, ny, nz): signed distance from ``p`` to the obstacle's surface (negative inside)
    and the outward unit normal there (the direction that increases d fastest).

    A sphere: the 3-D distance to the centre minus the radius. A cylinder: the exact distance
    to a capped cylinder, i.e. the horizontal distance to the axis minus the radius while the
    obstacle reaches ``p``'s z (:func:`vertical_gap` <= 0), the distance to the cap's rim or
    face otherwise.
    """
    x, y, z = p[0], p[1], p[2]
    ox, oy, oz, radius, shape = row[0], row[1], row[2], row[3], row[4]
    dx, dy = x - ox, y - oy
    if shape == SPHERE:
        dz = z - oz
        centre = math.sqrt(dx * dx + dy * dy + dz * dz)
        if centre < _EPS:
            centre = _EPS
        return centre - radius, dx / centre, dy / centre, dz / centre
    rho = math.sqrt(dx * dx + dy * dy)
    if rho < _EPS:
        rho = _EPS
    dr = rho - radius
    ux, uy = dx / rho, dy / rho
    if len(row) < COLUMNS:
        return dr, ux, uy, 0.0
    lo, hi = row[5], row[6]
    gap = vertical_gap(z, lo, hi)
    if not gap > 0.0 and not (gap > dr):  # the obstacle reaches z: horizontal distance
        return dr, ux, uy, 0.0
    sz = -1.0 if lo - z >= z - hi else 1.0  # above the top (NED: -z) or below the bottom
    if dr <= 0.0:  # over / under the cap face (or inside, nearer the cap than the side)
        return gap, 0.0, 0.0, sz
    d = math.sqrt(dr * dr + gap * gap)  # beyond the rim
    return d, ux * dr / d, uy * dr / d, sz * gap / d


def vertical_gaps(z: np.ndarray, z_min: np.ndarray, z_max: np.ndarray) -> np.ndarray:
    """:func:`vertical_gap`, elementwise on arrays."""
    gaps: np.ndarray = np.maximum(z_min - z, z - z_max)
    return gaps


def surfaces(p: np.ndarray, obstacles: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:func:`surface` vectorised: points ``p`` (..., 3) against every row of ``obstacles``
    (5 or 7 columns): distances (..., M) and outward normals (..., M, 3). Non-finite inputs
    give nan where they enter the distance (an unbounded column ignores z, as the float
    code does)."""
    obs = as_rows(obstacles)
    p = np.asarray(p, float)
    diff = p[..., None, :] - obs[:, 0:3]
    with np.errstate(invalid="ignore", divide="ignore"):
        sphere = obs[:, 4] == SPHERE
        centre = np.maximum(np.linalg.norm(diff, axis=-1), _EPS)
        rho = np.maximum(np.linalg.norm(diff[..., 0:2], axis=-1), _EPS)
        dr = rho - obs[:, 3]
        z = p[..., None, 2]
        gap = vertical_gaps(z, obs[:, 5], obs[:, 6])
        reaches = ~(gap > 0.0) & ~(gap > dr)
        face = ~reaches & (dr <= 0.0)
        sz = np.where(obs[:, 5] - z >= z - obs[:, 6], -1.0, 1.0)
        rim = np.hypot(dr, gap)
        d = np.where(reaches, dr, np.where(face, gap, rim))
        radial = np.where(reaches, 1.0, np.where(face, 0.0, dr / rim))
        n = np.stack(
            [
                diff[..., 0] / rho * radial,
                diff[..., 1] / rho * radial,
                np.where(reaches, 0.0, np.where(face, sz, sz * gap / rim)),
            ],
            axis=-1,
        )
        d = np.where(sphere, centre - obs[:, 3], d)
        n = np.where(sphere[:, None], diff / centre[..., None], n)
    return d, n


def clearance(positions: np.ndarray, obstacles: np.ndarray) -> np.ndarray:
    """(N, M) :func:`surface` distance of each of (N, 3) ``positions`` to each obstacle row
    (5 or 7 columns): what the world's metrics count (negative = inside)."""
    pos = np.atleast_2d(np.asarray(positions, float))
    if as_rows(obstacles).shape[0] == 0:
        return np.full((len(pos), 0), np.inf)
    return surfaces(pos, obstacles)[0]
