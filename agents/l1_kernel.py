"""Compiled (numba) tick of the L1 projection law: :meth:`zfleet.agents.l1.L1Law.accel` in one
call, for the three axes, with scalars instead of numpy temporaries.

The numpy methods of :class:`~zfleet.agents.l1.L1Law` are the reference; this kernel evaluates
the same equations (the reduced exact step of :func:`~zfleet.agents.l1.reduced_step`, the
projection of eq. (29), the filter of eq. (37)) one axis at a time, and tests/test_l1_fast.py
checks both against an extended-precision solution of the full 7-state held system. At the
sizes of one vehicle, numpy's per-call overhead, not arithmetic, was the cost (~250 us a tick).
Import through :func:`zfleet.agents.l1.kernel`, which sets up the cache folder and the fallback.

``c`` is the constants vector of :class:`~zfleet.agents.l1.StepConstants` (indices ``C_*``,
defined in l1.py with it).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from zfleet.agents.l1 import (
    _PADE6,
    C_AE,
    C_AE00,
    C_AE01,
    C_AE10,
    C_AE11,
    C_BW,
    C_EPS,
    C_G_SG,
    C_G_TH,
    C_G_W,
    C_K,
    C_KD,
    C_KG,
    C_KP,
    C_MAX_ACC,
    C_PB0,
    C_PB1,
    C_SG_B,
    C_STATE_REG,
    C_TH_B,
    C_UAD_MAX,
    C_W_HALF,
    C_W_MID,
    POW2_MAX_EXP,
)

_PADE = np.array(_PADE6)  # a global array is a compile-time constant to numba


@njit(cache=True, nogil=True)
def expm4(a: np.ndarray, out: np.ndarray) -> None:
    """``out = expm(a)`` of one 4x4: the algorithm of :func:`~zfleet.agents.l1.expm_batched`
    (scaling to 1-norm <= 0.5, Pade (6, 6), squaring), with an LU solve (partial pivoting)."""
    norm = 0.0
    for j in range(4):
        col = abs(a[0, j]) + abs(a[1, j]) + abs(a[2, j]) + abs(a[3, j])
        if col > norm:
            norm = col
    s = max(0, int(math.ceil(math.log2(norm / 0.5)))) if norm > 0.5 else 0
    scale = 1.0 / (2.0**s)
    w = np.empty((5, 4, 4))  # one allocation for the work matrices
    x, num, den, pw, tmp = w[0], w[1], w[2], w[3], w[4]
    for r in range(4):
        for q in range(4):
            x[r, q] = a[r, q] * scale
            v = 1.0 if r == q else 0.0
            num[r, q] = v
            den[r, q] = v
            pw[r, q] = v
    sign = -1.0
    for j in range(1, 7):
        cj = _PADE[j]
        for r in range(4):
            for q in range(4):
                acc = 0.0
                for k in range(4):
                    acc += pw[r, k] * x[k, q]
                tmp[r, q] = acc
        for r in range(4):
            for q in range(4):
                v = tmp[r, q]
                pw[r, q] = v
                num[r, q] += cj * v
                den[r, q] += (sign * cj) * v
        sign = -sign
    # solve den @ out = num (Gaussian elimination with partial pivoting, on all columns)
    for k in range(4):
        p = k
        for r in range(k + 1, 4):
            if abs(den[r, k]) > abs(den[p, k]):
                p = r
        if p != k:
            for q in range(4):
                den[k, q], den[p, q] = den[p, q], den[k, q]
                num[k, q], num[p, q] = num[p, q], num[k, q]
        for r in range(k + 1, 4):
            f = den[r, k] / den[k, k]
            for q in range(k, 4):
                den[r, q] -= f * den[k, q]
            for q in range(4):
                num[r, q] -= f * num[k, q]
    for k in range(3, -1, -1):
        for q in range(4):
            acc = num[k, q]
            for r in range(k + 1, 4):
                acc -= den[k, r] * out[r, q]
            out[k, q] = acc / den[k, k]
    for _ in range(s):
        for r in range(4):
            for q in range(4):
                acc = 0.0
                for k in range(4):
                    acc += out[r, k] * out[k, q]
                tmp[r, q] = acc
        out[:, :] = tmp


@njit(cache=True, nogil=True)
def _pow2(v: float) -> float:
    """The power of two nearest to ``v`` > 0 (scaling by it is exact), its exponent clamped to
    +-POW2_MAX_EXP (a ratio of a normal to a subnormal number is inf; 1.0 for v <= 0, NaN);
    :func:`zfleet.agents.l1._pow2` is the same on arrays."""
    if not v > 0.0:
        return 1.0
    e = max(-POW2_MAX_EXP, min(POW2_MAX_EXP, round(math.log2(v))))
    return math.ldexp(1.0, e)


@njit(cache=True, nogil=True)
def _projected(
    old0: float, old1: float, new0: float, new1: float, bound: float, eps: float, dim: int
) -> tuple[float, float]:
    """``clamp(old + Proj(old, new - old))`` of a 1- or 2-vector (:func:`_projected_update`)."""
    y0 = new0 - old0
    y1 = new1 - old1 if dim == 2 else 0.0
    t1 = old1 if dim == 2 else 0.0
    b2 = bound * bound
    f = ((1.0 + eps) * (old0 * old0 + t1 * t1) - b2) / (eps * b2)
    g0 = 2.0 * (1.0 + eps) * old0 / (eps * b2)
    g1 = 2.0 * (1.0 + eps) * t1 / (eps * b2)
    gy = g0 * y0 + g1 * y1
    gg = g0 * g0 + g1 * g1
    if f > 0.0 and gy > 0.0:
        d = gg if gg > 0.0 else 1.0
        y0 = y0 - g0 * gy * f / d
        y1 = y1 - g1 * gy * f / d
    v0 = old0 + y0
    v1 = t1 + y1
    n = math.sqrt(v0 * v0 + v1 * v1)
    m = min(1.0, bound / max(n, 1e-300))
    return v0 * m, v1 * m


@njit(cache=True, nogil=True)
def exact_step_axis(
    c: np.ndarray,
    h: float,
    xh0: float,
    xh1: float,
    est: np.ndarray,
    x0: float,
    x1: float,
    phi: np.ndarray,
    known: float,
) -> tuple[float, float, float]:
    """One axis of :func:`~zfleet.agents.l1.reduced_step`: ``(xhat(h), r(h))`` with ``est(h) =
    est + gamma phi r(h)``; positions relative to p0. See that function for the derivation."""
    gw, gt, gs = c[C_G_W], c[C_G_TH], c[C_G_SG]
    g = gw * phi[0] * phi[0] + gt * phi[1] * phi[1] + gt * phi[2] * phi[2] + gs * phi[3] * phi[3]
    q0 = phi[0] * est[0] + phi[1] * est[1] + phi[2] * est[2] + phi[3] * est[3]
    pb0, pb1, a_e = c[C_PB0], c[C_PB1], c[C_AE]
    m = np.zeros((4, 4))
    m[0, 0], m[0, 1] = c[C_AE00] * h, c[C_AE01] * h
    m[1, 0], m[1, 1] = c[C_AE10] * h, c[C_AE11] * h
    m[1, 2] = g * h
    m[2, 0], m[2, 1] = -pb0 * h, -pb1 * h
    m[0, 3] = a_e * x0 * h
    m[1, 3] = (a_e * x1 + q0 + known) * h
    m[2, 3] = (pb0 * x0 + pb1 * x1) * h
    # diagonal balancing by powers of two: r scaled so that g and pb weigh alike, the constant
    # column to the size of the rest (expm(D^-1 M D) = D^-1 expm(M) D, exact in binary)
    alpha = _pow2(math.sqrt((abs(pb0) + abs(pb1)) / g))
    m[1, 2] *= alpha
    m[2, 0] /= alpha
    m[2, 1] /= alpha
    m[2, 3] /= alpha
    rest = 0.0
    for j in range(3):
        rest = max(rest, abs(m[0, j]) + abs(m[1, j]) + abs(m[2, j]))
    colc = abs(m[0, 3]) + abs(m[1, 3]) + abs(m[2, 3])
    beta = _pow2(rest / colc) if colc > 0.0 and rest > 0.0 else 1.0
    m[0, 3] *= beta
    m[1, 3] *= beta
    m[2, 3] *= beta
    e = np.empty((4, 4))
    expm4(m, e)
    inv_b = 1.0 / beta
    return (
        e[0, 0] * xh0 + e[0, 1] * xh1 + e[0, 3] * inv_b,
        e[1, 0] * xh0 + e[1, 1] * xh1 + e[1, 3] * inv_b,
        alpha * (e[2, 0] * xh0 + e[2, 1] * xh1 + e[2, 3] * inv_b),
    )


@njit(cache=True, nogil=True)
def projection_tick(
    c: np.ndarray,
    h: float,
    first: bool,
    pos: np.ndarray,
    vel: np.ndarray,
    ref_a: np.ndarray,
    ref_p: np.ndarray,
    ref_v: np.ndarray,
    u_d: np.ndarray,
    p0: np.ndarray,
    xhat: np.ndarray,
    omega: np.ndarray,
    theta: np.ndarray,
    sigma: np.ndarray,
    u_ad: np.ndarray,
    pred_err: np.ndarray,
    u: np.ndarray,
) -> None:
    """One tick of the projection law, state arrays updated in place, the command into ``u``:
    ``_adapt_projection`` (unless ``first``), then eqs. (34)-(37) as in ``L1Law.accel``."""
    kp, kd = c[C_KP], c[C_KD]
    state_reg = c[C_STATE_REG] > 0.0
    eps = c[C_EPS]
    est = np.empty(4)
    phi = np.empty(4)
    gam = np.empty(4)
    gam[0], gam[1], gam[2], gam[3] = c[C_G_W], c[C_G_TH], c[C_G_TH], c[C_G_SG]
    u_bl = np.empty(3)
    eta = np.empty(3)
    for i in range(3):
        u_bl[i] = (ref_a[i] + c[C_KG] * ref_p[i] + kd * ref_v[i]) + (pos[i] * -kp + vel[i] * -kd)
        r0 = pos[i] - p0[i] if state_reg else 0.0
        if not first:
            xm0 = pos[i] - p0[i]
            phi[0], phi[1], phi[2], phi[3] = u_d[i], r0, vel[i], 1.0
            known = -(xm0 * -kp + vel[i] * -kd)
            est[0], est[1], est[2], est[3] = omega[i], theta[i, 0], theta[i, 1], sigma[i]
            xh0, xh1, r = exact_step_axis(
                c, h, xhat[i, 0] - p0[i], xhat[i, 1], est, xm0, vel[i], phi, known
            )
            xhat[i, 0] = xh0 + p0[i]
            xhat[i, 1] = xh1 + 0.0
            w_mid = c[C_W_MID]
            w, _ = _projected(
                omega[i] - w_mid,
                0.0,
                (est[0] + gam[0] * phi[0] * r) - w_mid,
                0.0,
                c[C_W_HALF],
                eps,
                1,
            )
            omega[i] = w_mid + w
            theta[i, 0], theta[i, 1] = _projected(
                theta[i, 0],
                theta[i, 1],
                est[1] + gam[1] * phi[1] * r,
                est[2] + gam[2] * phi[2] * r,
                c[C_TH_B],
                eps,
                2,
            )
            sigma[i], _ = _projected(
                sigma[i], 0.0, est[3] + gam[3] * phi[3] * r, 0.0, c[C_SG_B], eps, 1
            )
            pred_err[i, 0] = pos[i] - xhat[i, 0]
            pred_err[i, 1] = vel[i] - xhat[i, 1]
        eta[i] = (theta[i, 0] * r0 + theta[i, 1] * vel[i]) + sigma[i] + (omega[i] - 1.0) * u_bl[i]
    # eq. (37) exactly discretised: u_ad' = -k (w u_ad + eta), pole k w (eq. 36)
    n2 = 0.0
    for i in range(3):
        pole = c[C_K] * omega[i] if c[C_BW] <= 0.0 else c[C_BW]
        decay = math.exp(-pole * h)
        u_ad[i] = decay * u_ad[i] + (1.0 - decay) * (-eta[i] / omega[i])
        n2 += u_ad[i] * u_ad[i]
    n = math.sqrt(n2)
    if n > c[C_UAD_MAX] and n != 0.0:
        for i in range(3):
            u_ad[i] = u_ad[i] * (c[C_UAD_MAX] / n)
    n2 = 0.0
    for i in range(3):
        u[i] = u_bl[i] + u_ad[i]
        n2 += u[i] * u[i]
    n = math.sqrt(n2)
    if n > c[C_MAX_ACC] and n != 0.0:
        for i in range(3):
            u[i] = u[i] * (c[C_MAX_ACC] / n)
