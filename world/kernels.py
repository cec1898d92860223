"""Compiled (numba) derivatives and fused RK4 loops of the quadrotor and MARES plants.

The numpy models (:meth:`Quadrotor.derivative_numpy`, :meth:`Mares.derivative_numpy`) are the
reference; these kernels evaluate the same equations, written one-to-one with them in the same
operation order, one vehicle at a time with scalars instead of (N, k) temporaries (at the fleet
sizes of the paper numpy's per-call overhead, not arithmetic, is the cost). tests/
test_fast_physics.py checks the two against each other. Import through
:func:`zfleet.world.fast.kernels`, which sets up the cache folder and the fallback.

Each RK4 loop advances every vehicle by ``steps`` classical RK4 steps of ``h`` with the input
and the environment held constant, exactly as ``model.integrate`` does with ``rk4_step``:
``x + (h/6) (k1 + 2 k2 + 2 k3 + k4)``, ``k2 = f(x + (0.5 h) k1)`` etc.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

# quadrotor scalar parameters ``prm``, packed in this order by ``Quadrotor.__init__``
Q_M, Q_G, Q_KT, Q_KR, Q_IR, Q_IX, Q_IY, Q_IZ = range(8)


@njit(cache=True, nogil=True)
def _quad_rhs(
    x: np.ndarray,
    u: np.ndarray,
    wind: np.ndarray,
    force: np.ndarray,
    b: float,
    mix: np.ndarray,
    prm: np.ndarray,
    out: np.ndarray,
) -> None:
    """dx/dt of one quadrotor (rows of length 12/4/3/3) into ``out``: eqs. (1), (4)-(7)."""
    m, g, kt, kr, ir = prm[Q_M], prm[Q_G], prm[Q_KT], prm[Q_KR], prm[Q_IR]
    i0, i1, i2 = prm[Q_IX], prm[Q_IY], prm[Q_IZ]
    # f_i = b Omega_i^2 (eq. (4)); wrench = mix @ f (eq. (7)); Omega_r (eq. (6))
    f0 = b * u[0] * u[0]
    f1 = b * u[1] * u[1]
    f2 = b * u[2] * u[2]
    f3 = b * u[3] * u[3]
    tau0 = f0 * mix[0, 0] + f1 * mix[0, 1] + f2 * mix[0, 2] + f3 * mix[0, 3]
    tau1 = f0 * mix[1, 0] + f1 * mix[1, 1] + f2 * mix[1, 2] + f3 * mix[1, 3]
    tau2 = f0 * mix[2, 0] + f1 * mix[2, 1] + f2 * mix[2, 2] + f3 * mix[2, 3]
    thrust = f0 * mix[3, 0] + f1 * mix[3, 1] + f2 * mix[3, 2] + f3 * mix[3, 3]
    omega_r = u[0] - u[1] + u[2] - u[3]
    cf, sf = math.cos(x[6]), math.sin(x[6])
    ct, st = math.cos(x[7]), math.sin(x[7])
    cp, sp = math.cos(x[8]), math.sin(x[8])
    out[0] = x[3]
    out[1] = x[4]
    out[2] = x[5]
    # eq. (1): -J1 e3 T / m + g e3 - kt/m (v - wind) + F/m
    a_t = thrust / m
    out[3] = (force[0] - kt * (x[3] - wind[0])) / m - (sp * sf + cp * cf * st) * a_t
    out[4] = (force[1] - kt * (x[4] - wind[1])) / m - (-cp * sf + sp * cf * st) * a_t
    out[5] = (force[2] - kt * (x[5] - wind[2])) / m - (cf * ct * a_t - g)
    # Euler kinematics (R2 of eq. (18))
    p_, q_, r_ = x[9], x[10], x[11]
    out[6] = p_ + (sf * q_ + cf * r_) * (st / ct)
    out[7] = cf * q_ - sf * r_
    out[8] = (sf * q_ + cf * r_) / ct
    # eq. (5): I nu2' = tau - nu2 x I nu2 - kr nu2 - IR (q, -p, 0) Omega_r
    h0, h1, h2 = p_ * i0, q_ * i1, r_ * i2
    g_r = ir * omega_r
    w0 = tau0 - (q_ * h2 - r_ * h1) - kr * p_ - g_r * q_
    w1 = tau1 - (r_ * h0 - p_ * h2) - kr * q_ + g_r * p_
    w2 = tau2 - (p_ * h1 - q_ * h0) - kr * r_
    out[9] = w0 / i0
    out[10] = w1 / i1
    out[11] = w2 / i2


@njit(cache=True, nogil=True)
def quad_derivative(
    x: np.ndarray,
    u: np.ndarray,
    wind: np.ndarray,
    force: np.ndarray,
    b: float,
    mix: np.ndarray,
    prm: np.ndarray,
) -> np.ndarray:
    """Batched quadrotor dx/dt, (N, 12)."""
    out = np.empty_like(x)
    for i in range(x.shape[0]):
        _quad_rhs(x[i], u[i], wind[i], force[i], b, mix, prm, out[i])
    return out


@njit(cache=True, nogil=True)
def quad_integrate(
    x: np.ndarray,
    u: np.ndarray,
    wind: np.ndarray,
    force: np.ndarray,
    b: float,
    mix: np.ndarray,
    prm: np.ndarray,
    steps: int,
    h: float,
) -> np.ndarray:
    """``steps`` RK4 steps of ``h`` for every quadrotor (input held), (N, 12)."""
    n, d = x.shape
    res = x.copy()
    k1 = np.empty(d)
    k2 = np.empty(d)
    k3 = np.empty(d)
    k4 = np.empty(d)
    xt = np.empty(d)
    hh = 0.5 * h
    h6 = h / 6.0
    for i in range(n):
        xi = res[i]
        for _ in range(steps):
            _quad_rhs(xi, u[i], wind[i], force[i], b, mix, prm, k1)
            for j in range(d):
                xt[j] = xi[j] + hh * k1[j]
            _quad_rhs(xt, u[i], wind[i], force[i], b, mix, prm, k2)
            for j in range(d):
                xt[j] = xi[j] + hh * k2[j]
            _quad_rhs(xt, u[i], wind[i], force[i], b, mix, prm, k3)
            for j in range(d):
                xt[j] = xi[j] + h * k3[j]
            _quad_rhs(xt, u[i], wind[i], force[i], b, mix, prm, k4)
            for j in range(d):
                xi[j] = xi[j] + h6 * (k1[j] + 2.0 * k2[j] + 2.0 * k3[j] + k4[j])
    return res


@njit(cache=True, nogil=True)
def _mares_rhs(
    x: np.ndarray,
    u: np.ndarray,
    current: np.ndarray,
    force: np.ndarray,
    m_rb: np.ndarray,
    m_a: np.ndarray,
    mass_inv: np.ndarray,
    d_quad: np.ndarray,
    d_lin: np.ndarray,
    dw: float,
    arm: np.ndarray,
    nu_r: np.ndarray,
    f: np.ndarray,
    out: np.ndarray,
) -> None:
    """dx/dt of one MARES into ``out``: eq. (9) for nu', eqs. (16), (18) for eta'.

    ``nu_r`` and ``f`` (length 6) are scratch. Same terms as ``Mares.generalized_forces``:
    ``f = C_RB(nu) nu + C_A(nu_r) nu_r + D(nu_r) nu_r + g(eta) - M_A nu_c' - [R1^T F, 0]``,
    ``nu' = M^-1 (tau - f)``.
    """
    cf, sf = math.cos(x[3]), math.sin(x[3])
    ct, st = math.cos(x[4]), math.sin(x[4])
    cp, sp = math.cos(x[5]), math.sin(x[5])
    spsf, cpsf, cfst = sp * sf, cp * sf, cf * st
    # R1 = J1 (eq. (2)), row-major r<row><col>
    r00, r01, r02 = cp * ct, -sp * cf + cp * st * sf, spsf + cp * cfst
    r10, r11, r12 = sp * ct, cp * cf + spsf * st, -cpsf + sp * cfst
    r20, r21, r22 = -st, ct * sf, cf * ct
    # v_c = R1^T V_c; nu_r = nu - [v_c, 0]
    vc0 = r00 * current[0] + r10 * current[1] + r20 * current[2]
    vc1 = r01 * current[0] + r11 * current[1] + r21 * current[2]
    vc2 = r02 * current[0] + r12 * current[1] + r22 * current[2]
    for j in range(6):
        nu_r[j] = x[6 + j]
    nu_r[0] -= vc0
    nu_r[1] -= vc1
    nu_r[2] -= vc2
    # h_rb = M_RB nu, h_a = M_A nu_r (eq. (14))
    hr0 = hr1 = hr2 = hr3 = hr4 = hr5 = 0.0
    ha0 = ha1 = ha2 = ha3 = ha4 = ha5 = 0.0
    for j in range(6):
        nj, rj = x[6 + j], nu_r[j]
        hr0 += m_rb[0, j] * nj
        hr1 += m_rb[1, j] * nj
        hr2 += m_rb[2, j] * nj
        hr3 += m_rb[3, j] * nj
        hr4 += m_rb[4, j] * nj
        hr5 += m_rb[5, j] * nj
        ha0 += m_a[0, j] * rj
        ha1 += m_a[1, j] * rj
        ha2 += m_a[2, j] * rj
        ha3 += m_a[3, j] * rj
        ha4 += m_a[4, j] * rj
        ha5 += m_a[5, j] * rj
    u1, u2, u3 = x[6], x[7], x[8]
    w0, w1, w2 = x[9], x[10], x[11]
    # c0 = omega x (h_rb1 + h_a1), c1 = omega x (h_rb2 + h_a2)
    b0, b1, b2 = hr0 + ha0, hr1 + ha1, hr2 + ha2
    c00, c01, c02 = w1 * b2 - w2 * b1, w2 * b0 - w0 * b2, w0 * b1 - w1 * b0
    b0, b1, b2 = hr3 + ha3, hr4 + ha4, hr5 + ha5
    c10, c11, c12 = w1 * b2 - w2 * b1, w2 * b0 - w0 * b2, w0 * b1 - w1 * b0
    # c2 = nu1 x h_rb1, c3 = nu_r1 x h_a1, c4 = omega x v_c (= -d/dt(R1^T V_c))
    c20, c21, c22 = u2 * hr2 - u3 * hr1, u3 * hr0 - u1 * hr2, u1 * hr1 - u2 * hr0
    n0, n1, n2 = nu_r[0], nu_r[1], nu_r[2]
    c30, c31, c32 = n1 * ha2 - n2 * ha1, n2 * ha0 - n0 * ha2, n0 * ha1 - n1 * ha0
    c40, c41, c42 = w1 * vc2 - w2 * vc1, w2 * vc0 - w0 * vc2, w0 * vc1 - w1 * vc0
    # k = R1^T e3 (down in body axes); restoring g(eta) = [-(W - B) k, -(W r_g - B r_b) x k]
    k0, k1, k2 = r20, r21, r22
    ma0, ma1, ma2 = arm[0], arm[1], arm[2]
    # D(nu_r) nu_r (eq. (15))
    for j in range(6):
        f[j] = (d_quad[j] * abs(nu_r[j]) + d_lin[j]) * nu_r[j]
    fb0 = r00 * force[0] + r10 * force[1] + r20 * force[2]  # R1^T F_ext
    fb1 = r01 * force[0] + r11 * force[1] + r21 * force[2]
    fb2 = r02 * force[0] + r12 * force[1] + r22 * force[2]
    f[0] += c00 - dw * k0 - fb0
    f[1] += c01 - dw * k1 - fb1
    f[2] += c02 - dw * k2 - fb2
    f[3] += c10 + c20 + c30 - (ma1 * k2 - ma2 * k1)
    f[4] += c11 + c21 + c31 - (ma2 * k0 - ma0 * k2)
    f[5] += c12 + c22 + c32 - (ma0 * k1 - ma1 * k0)
    # - M_A nu_c' with nu_c' = [-omega x v_c, 0]
    for j in range(6):
        f[j] += c40 * m_a[j, 0] + c41 * m_a[j, 1] + c42 * m_a[j, 2]
    # nu' = M^-1 (tau - f) (eq. (9))
    for j in range(6):
        f[j] = u[j] - f[j]
    for i in range(6):
        acc = 0.0
        for j in range(6):
            acc += mass_inv[i, j] * f[j]
        out[6 + i] = acc
    # eta' = J(eta) nu (eqs. (16), (18)): R1 nu1 and R2(eta) nu2
    out[0] = r00 * u1 + r01 * u2 + r02 * u3
    out[1] = r10 * u1 + r11 * u2 + r12 * u3
    out[2] = r20 * u1 + r21 * u2 + r22 * u3
    tt = math.tan(x[4])
    out[3] = w0 + sf * tt * w1 + cf * tt * w2
    out[4] = cf * w1 - sf * w2
    out[5] = (sf * w1 + cf * w2) / ct


@njit(cache=True, nogil=True)
def mares_derivative(
    x: np.ndarray,
    u: np.ndarray,
    current: np.ndarray,
    force: np.ndarray,
    m_rb: np.ndarray,
    m_a: np.ndarray,
    mass_inv: np.ndarray,
    d_quad: np.ndarray,
    d_lin: np.ndarray,
    dw: float,
    arm: np.ndarray,
) -> np.ndarray:
    """Batched MARES dx/dt, (N, 12)."""
    out = np.empty_like(x)
    nu_r = np.empty(6)
    f = np.empty(6)
    for i in range(x.shape[0]):
        _mares_rhs(
            x[i],
            u[i],
            current[i],
            force[i],
            m_rb,
            m_a,
            mass_inv,
            d_quad,
            d_lin,
            dw,
            arm,
            nu_r,
            f,
            out[i],
        )
    return out


@njit(cache=True, nogil=True)
def mares_integrate(
    x: np.ndarray,
    u: np.ndarray,
    current: np.ndarray,
    force: np.ndarray,
    m_rb: np.ndarray,
    m_a: np.ndarray,
    mass_inv: np.ndarray,
    d_quad: np.ndarray,
    d_lin: np.ndarray,
    dw: float,
    arm: np.ndarray,
    steps: int,
    h: float,
) -> np.ndarray:
    """``steps`` RK4 steps of ``h`` for every MARES (input held), (N, 12)."""
    n, d = x.shape
    res = x.copy()
    k1 = np.empty(d)
    k2 = np.empty(d)
    k3 = np.empty(d)
    k4 = np.empty(d)
    xt = np.empty(d)
    nu_r = np.empty(6)
    f = np.empty(6)
    hh = 0.5 * h
    h6 = h / 6.0
    for i in range(n):
        xi = res[i]
        ui, ci, fi = u[i], current[i], force[i]
        for _ in range(steps):
            _mares_rhs(xi, ui, ci, fi, m_rb, m_a, mass_inv, d_quad, d_lin, dw, arm, nu_r, f, k1)
            for j in range(d):
                xt[j] = xi[j] + hh * k1[j]
            _mares_rhs(xt, ui, ci, fi, m_rb, m_a, mass_inv, d_quad, d_lin, dw, arm, nu_r, f, k2)
            for j in range(d):
                xt[j] = xi[j] + hh * k2[j]
            _mares_rhs(xt, ui, ci, fi, m_rb, m_a, mass_inv, d_quad, d_lin, dw, arm, nu_r, f, k3)
            for j in range(d):
                xt[j] = xi[j] + h * k3[j]
            _mares_rhs(xt, ui, ci, fi, m_rb, m_a, mass_inv, d_quad, d_lin, dw, arm, nu_r, f, k4)
            for j in range(d):
                xi[j] = xi[j] + h6 * (k1[j] + 2.0 * k2[j] + 2.0 * k3[j] + k4[j])
    return res
