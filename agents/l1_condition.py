"""The L1 stability condition of the modified L1 law, eqs. (38)-(40) of the paper.

``||G(s)||_L1 L < 1`` with ``G(s) = (sI - A_m)^-1 B_m (I - C(s))`` (the paper writes
``D(s) (H(s) - I)``, the same up to sign, which the L1 norm ignores), ``C(s) = w k / (s + w k)``
the low-pass filter of eq. (36) and ``L`` the Lipschitz bound of the uncertainty (eq. 40). The
L1 norm of a stable, strictly proper, multi-output system is ``max_i sum_j int |g_ij(t)| dt``
over its impulse response, sampled exactly on a uniform grid (``x_{k+1} = e^{A dt} x_k``) and
integrated with the trapezoid rule. numpy only: scipy.signal's import cost every L1 agent ~0.9 s
of start-up.

The condition does not contain the delay: it is the delay-free small-gain condition of L1
theory; the delay is handled by driving the predictor with ``u(t - tau)`` (see ``l1.py``).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from zfleet.agents.l1 import BM, L1Params, am_matrix, expm_batched


class StateSpace(NamedTuple):
    """A continuous-time linear system ``x' = A x + B u``, ``y = C x + D u``."""

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray


def filter_bandwidth(params: L1Params) -> float:
    """Worst-case (lowest) pole of C(s): ``k * w_l`` (eq. 36), or the fixed ``bandwidth``."""
    if params.bandwidth is not None:
        return float(params.bandwidth)
    return float(params.k * params.omega_bounds[0])


def g_system(am: np.ndarray, bandwidth: float, bm: np.ndarray = BM) -> StateSpace:
    """State-space form of ``G(s) = (sI - A_m)^-1 B_m (1 - C(s))``, output the full state.

    ``1 - C(s) = s / (s + wc)`` is realised as ``xf' = -wc xf + u``, ``y = u - wc xf``, in series
    with ``x' = A_m x + B_m y``.
    """
    n = am.shape[0]
    m = bm.shape[1]
    a = np.block([[am, -bandwidth * bm], [np.zeros((m, n)), -bandwidth * np.eye(m)]])
    b = np.vstack([bm, np.eye(m)])
    c = np.hstack([np.eye(n), np.zeros((n, m))])
    d = np.zeros((n, m))
    return StateSpace(a, b, c, d)


def _sampled_output(
    a: np.ndarray, c: np.ndarray, x0: np.ndarray, t_end: float, points: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(t, y, x_end)``: the free response ``y = C e^{A t} x0`` on ``points`` uniform samples
    of ``[0, t_end]``, and the state at ``t_end``."""
    t = np.linspace(0.0, t_end, points)
    step = expm_batched(a * (t[1] - t[0]))
    xs = np.empty((points, a.shape[0]))
    x = np.asarray(x0, float)
    for k in range(points):
        xs[k] = x
        x = step @ x
    return t, xs @ c.T, xs[-1]


def l1_norm(sys: StateSpace, points: int = 4000) -> float:
    """``||G||_L1 = max_i sum_j int_0^inf |g_ij(t)| dt`` of a stable system (trapezoid rule).

    Two uniform grids: a fine one over ``40 / |fastest pole|`` and a coarse one from there to
    ``40 / |slowest pole|`` (both ~``points`` samples), the second started from the state the
    first reached, so fast and slow modes are both resolved.
    """
    a, b, c = sys.A, sys.B, sys.C
    eig = np.linalg.eigvals(a)
    re = -np.real(eig)
    if np.any(re <= 0.0):
        raise ValueError("l1_norm: the system is not exponentially stable")
    t1 = 40.0 / float(np.max(re))
    t2 = max(40.0 / float(np.min(re)), 2.0 * t1)
    total = np.zeros((c.shape[0], b.shape[1]))
    for j in range(b.shape[1]):
        # the impulse response of input j is the free response from x(0) = B e_j
        tf, yf, x1 = _sampled_output(a, c, b[:, j], t1, points)
        tc, yc, _ = _sampled_output(a, c, x1, t2 - t1, points)
        total[:, j] = np.trapezoid(np.abs(yf), tf, axis=0) + np.trapezoid(np.abs(yc), tc, axis=0)
    return float(np.max(np.sum(total, axis=1)))


def l1_condition(params: L1Params, lipschitz: float) -> tuple[float, bool]:
    """Eq. (38): return ``(||G||_L1, ||G||_L1 * L < 1)`` for the law's A_m and filter.

    ``lipschitz`` is the bound L of eq. (40) on the unknown ``f(t, x)`` (for ``theta^T x +
    sigma`` it is the radius of the theta set, ``params.theta_bound``).
    """
    if lipschitz < 0.0:
        raise ValueError(f"l1_condition: lipschitz must be >= 0, got {lipschitz}")
    norm = l1_norm(g_system(am_matrix(params.kp, params.kd), filter_bandwidth(params)))
    return norm, bool(norm * lipschitz < 1.0)
