"""Flocking (paper Sec. 3.2, eqs. 44-49), vectorised over neighbours and obstacles.

Each function returns the term for one agent ``s`` as a 3-vector; ``total`` is eq. (49).
Reading of the garbled text: in eq. (47) the sum is over the agent's own error to its desired
point (kcoh (p_d - p_s)); in eq. (48) xi_o = r0 - dist (the minus sign lost, as in eq. 45),
with dist measured from the obstacle's surface, so the push is continuous and zero at r0.

Each term has two implementations of the same equations: plain float loops (``*_rows``, the
per-tick path of an agent with a handful of neighbours: a numpy call costs ~1 us, a float
operation ~30 ns) and the vectorised numpy code (``*_np``), used from ``ROWS_MAX``
rows on, and whenever a distance is not finite, so that inf/nan propagate exactly as there.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from zfleet.middleware.models.obstacles import surface, surfaces

from .spec import FlockingGains

ROWS_MAX = 48  # up to this many neighbours / obstacles the float loops beat numpy
_INF = math.inf
Vec = Sequence[float]
Rows = Sequence[Sequence[float]]


def _vec(v: object) -> Vec:
    """A 3-vector (array, tuple, list) as a sequence of Python numbers."""
    if type(v) is tuple and v and type(v[0]) is float:  # a message's vector
        return v
    if type(v) is np.ndarray:
        floats: Vec = v.tolist()
        return floats
    return [float(x) for x in v]  # type: ignore[attr-defined]


_ZERO = (0.0, 0.0, 0.0)


def separation(p_s: np.ndarray, p_j: np.ndarray, k: float, d0: float) -> np.ndarray:
    """Eqs. (44)-(45): S_sep = 1/n sum_j k xi_j (p_s - p_j)/|p_s - p_j|.

    xi_j = 1/|p_s - p_j| - 1/d0 when |p_s - p_j| <= d0, else 0. ``p_j`` is (n, 3); n counts
    the neighbours within d0 (averaging over far ones too would make the push weaker the more
    neighbours an agent has, exactly when crowding is likeliest).
    """
    p_j = np.atleast_2d(p_j)
    if len(p_j) == 0:
        return np.zeros(3)
    if len(p_j) <= ROWS_MAX:
        s = _separation_rows(_vec(p_s), p_j.tolist(), k, d0)
        if s is not None:
            return np.array(s)
    return _separation_np(p_s, p_j, k, d0)


def _separation_np(p_s: np.ndarray, p_j: np.ndarray, k: float, d0: float) -> np.ndarray:
    """Eqs. (44)-(45), vectorised over the neighbours."""
    p_j = np.atleast_2d(p_j)
    if len(p_j) == 0:
        return np.zeros(3)
    diff = p_s - p_j
    dist = np.linalg.norm(diff, axis=1)
    near = dist <= d0
    if not np.any(near):
        return np.zeros(3)
    safe = np.maximum(dist, 1e-6)
    xi = np.where(near, 1.0 / safe - 1.0 / d0, 0.0)
    u: np.ndarray = (k * xi[:, None] * diff / safe[:, None]).sum(axis=0) / int(near.sum())
    return u


def _separation_rows(p_s: Vec, p_j: Rows, k: float, d0: float) -> tuple[float, ...] | None:
    """Eqs. (44)-(45) on float rows; None if a distance or k is inf/nan (left to the numpy
    code, where the far neighbours' 0 * inf = nan terms count too)."""
    if not math.isfinite(k):
        return None
    x, y, z = p_s
    sx = sy = sz = 0.0
    n = 0
    for px, py, pz in p_j:
        dx, dy, dz = x - px, y - py, z - pz
        dist = math.sqrt(dx * dx + dy * dy + dz * dz)
        if dist <= d0:
            safe = dist if dist > 1e-6 else 1e-6
            kxi = k * (1.0 / safe - 1.0 / d0)
            sx += kxi * dx / safe
            sy += kxi * dy / safe
            sz += kxi * dz / safe
            n += 1
        elif not dist < _INF:
            return None
    return (sx / n, sy / n, sz / n) if n else _ZERO


def alignment(v_s: np.ndarray, v_j: np.ndarray) -> np.ndarray:
    """Eq. (46): M_alig = 1/n sum_j (v_j - v_s)."""
    v_j = np.atleast_2d(v_j)
    if len(v_j) == 0:
        return np.zeros(3)
    if len(v_j) <= ROWS_MAX:
        return np.array(_alignment_rows(_vec(v_s), v_j.tolist()))
    u: np.ndarray = (v_j - v_s).mean(axis=0)
    return u


def _alignment_rows(v_s: Vec, v_j: Rows) -> tuple[float, ...]:
    """Eq. (46) on float rows."""
    if not len(v_j):
        return _ZERO
    x, y, z = v_s
    sx = sy = sz = 0.0
    for vx, vy, vz in v_j:
        sx += vx - x
        sy += vy - y
        sz += vz - z
    n = len(v_j)
    return sx / n, sy / n, sz / n


def cohesion(p_s: np.ndarray, p_d: np.ndarray, kcoh: float) -> np.ndarray:
    """Eq. (47): C_coh = kcoh (p_d - p_s), attraction to the desired point from the leader(s)."""
    u: np.ndarray = kcoh * (p_d - p_s)
    return u


def _cohesion_rows(p_s: Vec, p_d: Vec, kcoh: float) -> tuple[float, ...]:
    """Eq. (47) on floats."""
    return kcoh * (p_d[0] - p_s[0]), kcoh * (p_d[1] - p_s[1]), kcoh * (p_d[2] - p_s[2])


def obstacle_avoidance(p_s: np.ndarray, obstacles: np.ndarray, ko: float, r0: float) -> np.ndarray:
    """Eqs. (48)-(49): S_obs = 1/n_o sum_o ko xi_o n_o, xi_o = r0 - dist.

    ``obstacles`` rows are [x, y, z, radius, shape(, z_min, z_max)] (middleware.obstacles);
    dist is the distance to the obstacle's surface and n_o the outward normal there,
    (p_s - p_o)/|p_s - p_o| for a sphere, horizontal for a cylinder that reaches the agent's z
    (the paper's case), towards the cap's rim or face above / below a cylinder's extent. Only
    obstacles within r0 of their surface push, and n_o counts those (averaging over far
    obstacles too would weaken the push as the world gets bigger).
    """
    obs = np.atleast_2d(np.asarray(obstacles, float))
    if obs.size == 0:
        return np.zeros(3)
    if len(obs) <= ROWS_MAX:
        s = _obstacle_rows(_vec(p_s), obs.tolist(), ko, r0)
        if s is not None:
            return np.array(s)
    return _obstacle_np(p_s, obs, ko, r0)


def _obstacle_np(p_s: np.ndarray, obstacles: np.ndarray, ko: float, r0: float) -> np.ndarray:
    """Eqs. (48)-(49), vectorised over the obstacles."""
    obs = np.atleast_2d(np.asarray(obstacles, float))
    if obs.size == 0:
        return np.zeros(3)
    surface, normal = surfaces(np.asarray(p_s, float), obs)
    near = surface <= r0
    if not np.any(near):
        return np.zeros(3)
    xi = np.where(near, r0 - surface, 0.0)
    u: np.ndarray = (ko * xi[:, None] * normal).sum(axis=0) / int(near.sum())
    return u


def _obstacle_rows(p_s: Vec, obstacles: Rows, ko: float, r0: float) -> tuple[float, ...] | None:
    """Eqs. (48)-(49) on float rows (middleware.obstacles); None if a distance or ko is
    inf/nan (left to the numpy code, where the far obstacles' 0 * inf = nan terms count too)."""
    if not math.isfinite(ko):
        return None
    sx = sy = sz = 0.0
    n = 0
    for row in obstacles:
        d, nx, ny, nz = surface(p_s, row)
        if d <= r0:
            kxi = ko * (r0 - d)
            sx += kxi * nx
            sy += kxi * ny
            sz += kxi * nz
            n += 1
        elif not d < _INF:
            return None
    return (sx / n, sy / n, sz / n) if n else _ZERO


def total(
    gains: FlockingGains,
    p_s: np.ndarray,
    v_s: np.ndarray,
    p_d: np.ndarray,
    p_j: np.ndarray,
    v_j: np.ndarray,
    obstacles: np.ndarray,
) -> np.ndarray:
    """Eq. (49): U_r = S S_sep + M M_alig + C C_coh + So S_obs."""
    p_j = np.atleast_2d(p_j)
    v_j = np.atleast_2d(v_j)
    obs = np.atleast_2d(np.asarray(obstacles, float))
    if len(p_j) <= ROWS_MAX and len(v_j) <= ROWS_MAX and len(obs) <= ROWS_MAX:
        return np.array(
            total_rows(
                gains,
                _vec(p_s),
                _vec(v_s),
                _vec(p_d),
                p_j.tolist(),
                v_j.tolist(),
                obs.tolist() if obs.size else [],
            )
        )
    return (
        gains.S * _separation_np(p_s, p_j, gains.k, gains.d0)
        + gains.M * alignment(v_s, v_j)
        + gains.C * cohesion(p_s, p_d, gains.kcoh)
        + gains.So * _obstacle_np(p_s, obs, gains.ko, gains.r0)
    )


def total_rows(
    gains: FlockingGains, p_s: Vec, v_s: Vec, p_d: Vec, p_j: Rows, v_j: Rows, obstacles: Rows
) -> tuple[float, float, float]:
    """Eq. (49) on floats: :func:`total` with the vectors as 3-sequences and ``p_j``, ``v_j``,
    ``obstacles`` as sequences of rows (what an agent has from its messages)."""
    sep = _separation_rows(p_s, p_j, gains.k, gains.d0) if len(p_j) else _ZERO
    if sep is None:
        sep = _separation_np(
            np.asarray(p_s, float), np.asarray(p_j, float), gains.k, gains.d0
        ).tolist()
    ali = _alignment_rows(v_s, v_j)
    coh = _cohesion_rows(p_s, p_d, gains.kcoh)
    obs = _obstacle_rows(p_s, obstacles, gains.ko, gains.r0) if len(obstacles) else _ZERO
    if obs is None:
        obs = _obstacle_np(
            np.asarray(p_s, float), np.asarray(obstacles, float), gains.ko, gains.r0
        ).tolist()
    S, M, C, So = gains.S, gains.M, gains.C, gains.So
    return (
        S * sep[0] + M * ali[0] + C * coh[0] + So * obs[0],
        S * sep[1] + M * ali[1] + C * coh[1] + So * obs[1],
        S * sep[2] + M * ali[2] + C * coh[2] + So * obs[2],
    )


def velocity_reference(gains: FlockingGains, v_d: np.ndarray, u_r: np.ndarray) -> np.ndarray:
    """The velocity the vehicle is asked to track: the desired point's velocity plus the
    scaled flocking law, capped at ``max_speed``."""
    return np.array(velocity_reference_rows(gains, _vec(v_d), _vec(u_r)))


def velocity_reference_rows(gains: FlockingGains, v_d: Vec, u_r: Vec) -> tuple[float, ...]:
    """:func:`velocity_reference` on floats."""
    s = gains.velocity_scale
    x, y, z = v_d[0] + s * u_r[0], v_d[1] + s * u_r[1], v_d[2] + s * u_r[2]
    n = math.sqrt(x * x + y * y + z * z)
    if n <= gains.max_speed:
        return x, y, z
    f = gains.max_speed / n
    return x * f, y * f, z * f
