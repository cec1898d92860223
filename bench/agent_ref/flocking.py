# Frozen copy of agents/flocking.py as of commit b7923dd (before the issue-9 agent speed-up): the
# baseline of bench/agent_tick.py and tests/test_agent_tick.py. Do not edit or "fix" it.
"""Flocking (paper Sec. 3.2, eqs. 44-49), vectorised over neighbours and obstacles.

Each function returns the term for one agent ``s`` as a 3-vector; ``total`` is eq. (49).
Reading of the garbled text: in eq. (47) the sum is over the agent's own error to its desired
point (kcoh (p_d - p_s)); in eq. (48) xi_o = r0 - dist (the minus sign lost, as in eq. 45),
with dist measured from the obstacle's surface, so the push is continuous and zero at r0.
"""

from __future__ import annotations

import numpy as np

from zfleet.agents.spec import FlockingGains

CYLINDER, SPHERE = 0, 1


def separation(p_s: np.ndarray, p_j: np.ndarray, k: float, d0: float) -> np.ndarray:
    """Eqs. (44)-(45): S_sep = 1/n sum_j k xi_j (p_s - p_j)/|p_s - p_j|.

    xi_j = 1/|p_s - p_j| - 1/d0 when |p_s - p_j| <= d0, else 0. ``p_j`` is (n, 3); n counts
    the neighbours within d0 (averaging over far ones too would make the push weaker the more
    neighbours an agent has, exactly when crowding is likeliest).
    """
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
    return (k * xi[:, None] * diff / safe[:, None]).sum(axis=0) / int(near.sum())


def alignment(v_s: np.ndarray, v_j: np.ndarray) -> np.ndarray:
    """Eq. (46): M_alig = 1/n sum_j (v_j - v_s)."""
    v_j = np.atleast_2d(v_j)
    if len(v_j) == 0:
        return np.zeros(3)
    return (v_j - v_s).mean(axis=0)


def cohesion(p_s: np.ndarray, p_d: np.ndarray, kcoh: float) -> np.ndarray:
    """Eq. (47): C_coh = kcoh (p_d - p_s), attraction to the desired point from the leader(s)."""
    return kcoh * (p_d - p_s)


def obstacle_avoidance(
    p_s: np.ndarray, obstacles: np.ndarray, ko: float, r0: float
) -> np.ndarray:
    """Eqs. (48)-(49): S_obs = 1/n_o sum_o ko xi_o (p_s - p_o)/|p_s - p_o|, xi_o = r0 - dist.

    ``obstacles`` rows are [x, y, z, radius, shape]; for a vertical cylinder (shape 0) only the
    horizontal components count. Only obstacles within r0 of their surface push, and n_o counts
    those (averaging over far obstacles too would weaken the push as the world gets bigger).
    """
    obs = np.atleast_2d(np.asarray(obstacles, float))
    if obs.size == 0:
        return np.zeros(3)
    diff = p_s - obs[:, 0:3]
    cyl = obs[:, 4] != SPHERE
    diff[cyl, 2] = 0.0
    centre = np.maximum(np.linalg.norm(diff, axis=1), 1e-6)
    surface = centre - obs[:, 3]
    near = surface <= r0
    if not np.any(near):
        return np.zeros(3)
    xi = np.where(near, r0 - surface, 0.0)
    return (ko * xi[:, None] * diff / centre[:, None]).sum(axis=0) / int(near.sum())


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
    return (
        gains.S * separation(p_s, p_j, gains.k, gains.d0)
        + gains.M * alignment(v_s, v_j)
        + gains.C * cohesion(p_s, p_d, gains.kcoh)
        + gains.So * obstacle_avoidance(p_s, obstacles, gains.ko, gains.r0)
    )


def velocity_reference(gains: FlockingGains, v_d: np.ndarray, u_r: np.ndarray) -> np.ndarray:
    """The velocity the vehicle is asked to track: the desired point's velocity plus the
    scaled flocking law, capped at ``max_speed``."""
    v = v_d + gains.velocity_scale * u_r
    n = float(np.linalg.norm(v))
    return v if n <= gains.max_speed else v * (gains.max_speed / n)
