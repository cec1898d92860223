"""Vehicle outer loops (allocators): desired NED acceleration + yaw -> the world model's input.

The allocators know only NOMINAL parameters: the paper's Tables 2-5 as
``middleware/models/vehicles.py`` holds them for the world too (agents never import
``zfleet.world``; the true plant may differ). Both are designed for the world's actuator
delay tau = 0.1 s: gains are chosen so that the loops keep their margins with the delay (see
docs/DYNAMICS.md for the numbers).

* :class:`QuadrotorAllocator` (paper Sec. 2.2): thrust vector inversion of eq. (1) -> total
  thrust and desired roll/pitch, attitude PD -> body torques, inverse mixer eq. (7) -> rotor
  speeds.
* :class:`AuvAllocator` (paper Sec. 2.3): body-frame inverse dynamics of eq. (9) with nominal
  M, C(nu) (eq. 14), D(nu) (eq. 15) and g(eta) -> generalized forces tau, roll/pitch held level.

Per tick, both run on Python floats (a numpy call on a 3- or 6-vector costs ~1 us, a float
operation ~30 ns): every constant matrix is unpacked into tuples in ``__init__`` (the
6x6 ones as their non-zero entries), and arrays are only built for what ``allocate`` returns.
The array helpers (``_rot``, ``_cross``, ``restoring``, ``bias``, ...) keep their meaning.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from zfleet.middleware.fleet.messages import VehicleState
from zfleet.middleware.models.vehicles import (
    MaresParams,
    QuadrotorParams,
    added_mass,
    rigid_body_mass,
)

_TWO_PI = 2.0 * math.pi
_F64 = np.dtype(float)
Rows3 = tuple[tuple[float, float, float], tuple[float, float, float], tuple[float, float, float]]


def _rot(euler: np.ndarray) -> np.ndarray:
    """Body-to-NED ZYX rotation (the paper's J1 of eq. (2) / R1 of eq. (18)), 3x3."""
    phi, theta, psi = euler
    return np.array(_rot_rows(float(phi), float(theta), float(psi)))


def _rot_rows(phi: float, theta: float, psi: float) -> Rows3:
    """:func:`_rot` on floats: its three rows as tuples."""
    cf, sf = math.cos(phi), math.sin(phi)
    ct, st = math.cos(theta), math.sin(theta)
    cp, sp = math.cos(psi), math.sin(psi)
    return (
        (cp * ct, -sp * cf + cp * st * sf, sp * sf + cp * cf * st),
        (sp * ct, cp * cf + sf * st * sp, -cp * sf + sp * cf * st),
        (-st, ct * sf, cf * ct),
    )


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a x b for 3-vectors (np.cross is slow for single vectors)."""
    return np.array(_cross3(a[0], a[1], a[2], b[0], b[1], b[2]))


def _cross3(
    a0: float, a1: float, a2: float, b0: float, b1: float, b2: float
) -> tuple[float, float, float]:
    """a x b on floats."""
    return a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0


def _wrap(angle: float) -> float:
    """Angle wrapped to [-pi, pi)."""
    return float((angle + math.pi) % _TWO_PI - math.pi)


def _floats(v: object) -> Sequence[float]:
    """A vector (array, tuple, list) as a sequence of Python floats."""
    if type(v) is tuple and v and type(v[0]) is float:  # a message's vector
        return v
    if type(v) is np.ndarray:
        floats: list[float] = (v if v.dtype is _F64 else v.astype(float)).tolist()
        return floats
    return [float(x) for x in v]  # type: ignore[attr-defined]


def _clip_norm3(x: float, y: float, z: float, limit: float) -> tuple[float, float, float]:
    """:func:`zfleet.agents.control.clip_norm` of the 3-vector (x, y, z), on floats."""
    n = math.sqrt(x * x + y * y + z * z)
    if n <= limit or n == 0.0:
        return x, y, z
    s = limit / n
    return x * s, y * s, z * s


def _matvec3(m: Rows3, x: Sequence[float]) -> tuple[float, float, float]:
    """m x for a 3x3 ``m`` given as rows."""
    x0, x1, x2 = x
    r0, r1, r2 = m
    return (
        r0[0] * x0 + r0[1] * x1 + r0[2] * x2,
        r1[0] * x0 + r1[1] * x1 + r1[2] * x2,
        r2[0] * x0 + r2[1] * x1 + r2[2] * x2,
    )


def _tmatvec3(m: Rows3, x: Sequence[float]) -> tuple[float, float, float]:
    """m^T x for a 3x3 ``m`` given as rows."""
    x0, x1, x2 = x
    r0, r1, r2 = m
    return (
        r0[0] * x0 + r1[0] * x1 + r2[0] * x2,
        r0[1] * x0 + r1[1] * x1 + r2[1] * x2,
        r0[2] * x0 + r1[2] * x1 + r2[2] * x2,
    )


class _Sparse:
    """A constant matrix for products with float vectors: the non-zero entries of each row as
    (column, value) pairs (the nominal 6x6 MARES matrices have 10-18 non-zeros of 36)."""

    __slots__ = ("array", "rows")

    def __init__(self, m: np.ndarray) -> None:
        self.array = m
        self.rows = tuple(
            tuple((j, v) for j, v in enumerate(row) if v != 0.0) for row in m.tolist()
        )

    def dot(self, x: Sequence[float]) -> list[float]:
        """m x. An inf/nan in x goes through the array product instead, so that it reaches
        every row (0 * inf = nan) exactly as with numpy."""
        if not math.isfinite(sum(x)):
            product: list[float] = (self.array @ np.asarray(x, float)).tolist()
            return product
        out = []
        for row in self.rows:
            s = 0.0
            for j, mij in row:
                s += mij * x[j]
            out.append(s)
        return out


# --------------------------------------------------------------------------------------------
# Quadrotor


# The nominal parameters the agent assumes are the tables' values
# (middleware/models/vehicles.py): the
# same struct as the world's true plant, which may be perturbed (water density, inertia).
QuadNominal = QuadrotorParams


@dataclass(frozen=True)
class QuadGains:
    """Attitude PD gains, as angular accelerations: tau = I (kp e - kd omega) + omega x I omega.

    Chosen for the 0.1 s actuator delay (docs/DYNAMICS.md): with kp=40 1/s^2, kd=2 1/s the
    delayed roll/pitch loop has a closed-loop decay time constant of ~0.2 s and keeps it for
    inertia +-20% and one extra tick of delay. ``max_tilt`` (rad) bounds the commanded tilt,
    ``min_thrust``/``max_thrust`` (fractions of m g / of full thrust) the collective.
    """

    kp: tuple[float, float, float] = (40.0, 40.0, 10.0)
    kd: tuple[float, float, float] = (2.0, 2.0, 1.0)
    max_tilt: float = 0.5
    min_thrust: float = 0.2
    max_thrust: float = 0.85
    drag_compensation: bool = True


class QuadrotorAllocator:
    """Outer loop of the quadrotor: NED acceleration + yaw -> 4 rotor speeds (rad/s).

    1. Thrust vector from eq. (1): ``F = m (a - g e3) + kt v`` (drag vs. still air compensated),
       limited to ``max_tilt`` and to [min_thrust m g, max_thrust T_max]; T = |F|.
    2. Desired roll/pitch such that the body -z axis is along -F (at the measured yaw).
    3. Attitude PD -> body torques (eq. (5) inverted, rotational drag left as damping).
    4. Inverse of the mixer eq. (7); if a rotor would leave [0, omega_max] the torque part is
       scaled down (thrust kept), then the lifts are clipped; Omega_i = sqrt(f_i / b).

    ``allocate`` returns the rotor speeds and the acceleration the thrust vector is meant to
    produce (after the tilt/thrust limits), which the position law may use for anti-windup.
    The constants it uses are derived from ``nominal`` and ``gains`` once, here.
    """

    input_dim = 4

    def __init__(self, nominal: QuadNominal | None = None, gains: QuadGains | None = None) -> None:
        self.nominal = nominal if nominal is not None else QuadNominal()
        self.gains = gains if gains is not None else QuadGains()
        n, gn = self.nominal, self.gains
        k = n.d / n.b
        mix = np.array(
            [[0.0, -n.L, 0.0, n.L], [n.L, 0.0, -n.L, 0.0], [-k, k, -k, k], [1.0, 1.0, 1.0, 1.0]]
        )
        self._unmix = np.linalg.inv(mix)
        self._inertia = np.array([n.ix, n.iy, n.iz])
        self._f_max = n.b * n.omega_max**2
        # the per-tick constants as floats
        self._unmix_tau = tuple(tuple(row[:3]) for row in self._unmix.tolist())  # tau columns
        self._inertia_f = tuple(self._inertia.tolist())
        self._kp = tuple(float(x) for x in gn.kp)
        self._kd = tuple(float(x) for x in gn.kd)
        self._fz_max = -gn.min_thrust * n.m * n.g  # F_z <= -min_thrust m g (NED, up is -z)
        self._tan_tilt = float(np.tan(gn.max_tilt))
        self._thrust_max = gn.max_thrust * 4.0 * self._f_max
        self._kt_m = n.kt / n.m

    def reset(self, state: VehicleState) -> None:
        return None

    def thrust_vector(self, accel: np.ndarray, velocity: np.ndarray) -> np.ndarray:
        """The limited force F (N, NED) the rotors must produce for ``accel`` (eq. (1))."""
        return np.array(self._thrust_vector(_floats(accel), _floats(velocity)))

    def _thrust_vector(self, a: Sequence[float], v: Sequence[float]) -> tuple[float, float, float]:
        """:meth:`thrust_vector` on floats."""
        n, gn = self.nominal, self.gains
        fx, fy, fz = n.m * a[0], n.m * a[1], n.m * (a[2] - n.g)
        if gn.drag_compensation:
            fx, fy, fz = fx + n.kt * v[0], fy + n.kt * v[1], fz + n.kt * v[2]
        # vertical: thrust points up (F_z < 0) and at least min_thrust * m g
        if fz > self._fz_max:  # (min(), and the comparisons below, without builtin calls)
            fz = self._fz_max
        # horizontal: |F_h| <= -F_z tan(max_tilt) (clip_norm of (F_x, F_y))
        limit = -fz * self._tan_tilt
        h = math.sqrt(fx * fx + fy * fy)
        if not (h <= limit or h == 0.0):
            fx, fy = fx * (limit / h), fy * (limit / h)
        return _clip_norm3(fx, fy, fz, self._thrust_max)

    def allocate(
        self, state: VehicleState, accel: np.ndarray, yaw: float, dt: float
    ) -> tuple[np.ndarray, np.ndarray]:
        n = self.nominal
        v = _floats(state.velocity)
        phi, theta, psi = _floats(state.euler)
        wx, wy, wz = _floats(state.omega)
        fx, fy, fz = self._thrust_vector(_floats(accel), v)
        c = self._kt_m
        achieved = np.array([fx / n.m - c * v[0], fy / n.m - c * v[1], fz / n.m + n.g - c * v[2]])
        thrust = math.sqrt(fx * fx + fy * fy + fz * fz)
        # rotate into the yaw frame: f1 = -T s(theta) c(phi), f2 = T s(phi)
        cp, sp = math.cos(psi), math.sin(psi)
        f1 = cp * fx + sp * fy
        f2 = -sp * fx + cp * fy
        ratio = f2 / thrust if thrust != 0.0 else math.nan
        phi_d = math.asin(-1.0 if ratio < -1.0 else 1.0 if ratio > 1.0 else ratio)
        theta_d = math.atan2(-f1, -fz)
        e0, e1, e2 = phi_d - phi, theta_d - theta, _wrap(yaw - psi)
        kp, kd = self._kp, self._kd
        al0, al1, al2 = kp[0] * e0 - kd[0] * wx, kp[1] * e1 - kd[1] * wy, kp[2] * e2 - kd[2] * wz
        ix, iy, iz = self._inertia_f
        c0, c1, c2 = _cross3(wx, wy, wz, ix * wx, iy * wy, iz * wz)
        speeds = self._rotor_speeds(thrust, ix * al0 + c0, iy * al1 + c1, iz * al2 + c2)
        return np.array(speeds), achieved

    def realised(self, state: VehicleState, u: np.ndarray) -> np.ndarray:
        """Nominal NED acceleration of rotor speeds ``u`` at the measured attitude (eq. (1) in
        still air): ``-J1 e3 T / m + g e3 - kt v / m`` with ``T = b sum(Omega_i^2)`` (eq. 4)."""
        n = self.nominal
        sq = 0.0
        for wi in _floats(u):
            sq += wi * wi
        thrust = n.b * sq
        phi, theta, psi = _floats(state.euler)
        cf, sf = math.cos(phi), math.sin(phi)
        ct, st = math.cos(theta), math.sin(theta)
        cp, sp = math.cos(psi), math.sin(psi)
        # J1 e3: the third column of _rot
        r0, r1, r2 = sp * sf + cp * cf * st, -cp * sf + sp * cf * st, cf * ct
        k = thrust / n.m
        v = _floats(state.velocity)
        c = self._kt_m
        return np.array([-r0 * k - c * v[0], -r1 * k - c * v[1], -r2 * k + n.g - c * v[2]])

    def rotor_speeds(self, thrust: float, tau: np.ndarray) -> np.ndarray:
        """Inverse mixer (eq. (7)) with torque scaling to respect 0 <= f_i <= b omega_max^2."""
        t = _floats(tau)
        return np.array(self._rotor_speeds(float(thrust), t[0], t[1], t[2]))

    def _rotor_speeds(self, thrust: float, t0: float, t1: float, t2: float) -> list[float]:
        """:meth:`rotor_speeds` on floats."""
        f_max = self._f_max
        f0 = thrust / 4.0
        f0 = 0.0 if f0 < 0.0 else f_max if f0 > f_max else f0
        # unmix @ (tau, 0), summed as numpy's gemv does here ((0, 2) then 1): the lifts near the
        # clip limits come out the same to the bit, and sqrt(f / b) is steep near f = 0
        df = [(u0 * t0 + u2 * t2) + u1 * t1 for u0, u1, u2 in self._unmix_tau]
        scale = 1.0
        for dfi in df:
            if dfi > 1e-12:
                room = (f_max - f0) / dfi
            elif dfi < -1e-12:
                room = f0 / -dfi
            else:
                continue
            if room < scale:
                scale = room
        if scale < 0.0:
            scale = 0.0
        b = self.nominal.b
        out = []
        for dfi in df:
            f = f0 + scale * dfi
            out.append(math.sqrt((0.0 if f < 0.0 else f_max if f > f_max else f) / b))
        return out


# --------------------------------------------------------------------------------------------
# MARES AUV


AuvNominal = MaresParams  # Tables 3-5, the same struct as the world's


class _AuvTerms(NamedTuple):
    """The state-only terms of :class:`AuvAllocator`'s tick: attitude, body rates, R1 (rows),
    nu1 = R1^T v, nu, omega x nu1, C(nu) nu + D(nu) nu, g(eta)."""

    phi: float
    theta: float
    psi: float
    w: Sequence[float]
    rot: Rows3
    v_b: tuple[float, float, float]
    nu: list[float]
    wv: tuple[float, float, float]
    motion: list[float]
    g: list[float]


@dataclass(frozen=True)
class AuvGains:
    """Attitude gains (as angular accelerations, 1/s^2 and 1/s) and the acceleration limit.

    Roll and pitch are held at zero, yaw follows the reference; natural frequencies of 2 rad/s
    (roll/pitch) and 1.4 rad/s (yaw), i.e. well below the 1/tau = 10 rad/s of the delay.
    ``cancel_righting`` also cancels the (stabilising) roll/pitch restoring moments of g(eta);
    off by default because cancelling a spring through a 0.1 s delay costs phase margin.
    """

    kp: tuple[float, float, float] = (4.0, 4.0, 6.0)
    kd: tuple[float, float, float] = (4.0, 4.0, 5.0)
    max_accel: float = 1.0
    cancel_righting: bool = False
    compensate: bool = True


class AuvAllocator:
    """Outer loop of the MARES AUV: NED acceleration + yaw -> tau (6 generalized forces).

    Inverse dynamics of eq. (9) in the body frame with nominal M, C (eq. 14), D (eq. 15), g:
    ``nu1'_des = R1^T a - omega x nu1`` (from eta1'' = R1 (nu1' + omega x nu1)),
    ``nu2'_des = kp e - kd omega`` with e = (0 - phi, 0 - theta, yaw - psi), and
    ``tau = M nu'_des + C(nu) nu + D(nu) nu + g(eta)`` (see :class:`AuvGains` for what of g is
    cancelled), clipped per component to the nominal ``tau_max``. The current is unknown to the
    agent (nu is the measured velocity w.r.t. the ground). The achieved acceleration returned is
    ``R1 (nu1' + omega x nu1)`` with nu' predicted from the clipped tau.
    The constants it uses are derived from ``nominal`` and ``gains`` once, here.
    """

    input_dim = 6

    def __init__(self, nominal: AuvNominal | None = None, gains: AuvGains | None = None) -> None:
        self.nominal = nominal if nominal is not None else AuvNominal()
        self.gains = gains if gains is not None else AuvGains()
        self._m_rb, self._m_a = rigid_body_mass(self.nominal), added_mass(self.nominal)
        self._mass = self._m_rb + self._m_a
        self._mass_inv = np.linalg.inv(self._mass)
        self._tau_max = np.asarray(self.nominal.tau_max, float)
        # the per-tick constants as floats
        n, gn = self.nominal, self.gains
        self._m_rb_sp = _Sparse(self._m_rb)
        self._m_a_sp = _Sparse(self._m_a)
        self._mass_sp = _Sparse(self._mass)
        self._mass_inv_sp = _Sparse(self._mass_inv[:3])  # only nu1' is needed
        self._tau_lim = tuple(self._tau_max.tolist())
        self._d_quad = tuple(float(x) for x in n.d_quad)
        self._d_lin = tuple(float(x) for x in n.d_lin)
        self._kp = tuple(float(x) for x in gn.kp)
        self._kd = tuple(float(x) for x in gn.kd)
        w, b = n.m * n.g, n.rho * n.g * n.volume
        xg, yg, zg = n.r_g
        xb, yb, zb = n.r_b
        # g(eta) = these moments/forces times trigonometric factors (see restoring)
        self._g_coef = (w - b, yg * w - yb * b, zg * w - zb * b, xg * w - xb * b)
        self._memo: list[tuple[VehicleState, _AuvTerms]] = []  # newest first, two at most

    def reset(self, state: VehicleState) -> None:
        self._memo.clear()

    def _coriolis(self, mass: _Sparse, nu: Sequence[float]) -> list[float]:
        """C(nu) nu of eq. (14) for the mass matrix ``mass`` (rigid body or added mass):
        with h = M nu, ``[nu2 x h1, nu1 x h1 + nu2 x h2]``."""
        h0, h1, h2, h3, h4, h5 = mass.dot(nu)
        u, v, w, p, q, r = nu
        return [
            q * h2 - r * h1,
            r * h0 - p * h2,
            p * h1 - q * h0,
            (v * h2 - w * h1) + (q * h5 - r * h4),
            (w * h0 - u * h2) + (r * h3 - p * h5),
            (u * h1 - v * h0) + (p * h4 - q * h3),
        ]

    def restoring(self, euler: np.ndarray) -> np.ndarray:
        """Nominal g(eta) (W = m g, B = rho g V at r_g, r_b)."""
        return np.array(self._restoring(float(euler[0]), float(euler[1])))

    def _restoring(self, phi: float, theta: float) -> list[float]:
        """:meth:`restoring` on floats."""
        # middleware.vehicles.restoring on floats (a numpy call per 6-vector costs more than
        # the formula); tests/test_outer_loops.py checks the two agree on generated attitudes.
        # _g_coef = (W - B, yg W - yb B, zg W - zb B, xg W - xb B)
        wb, yw, zw, xw = self._g_coef
        cf, sf = math.cos(phi), math.sin(phi)
        ct, st = math.cos(theta), math.sin(theta)
        return [
            wb * st,
            -wb * ct * sf,
            -wb * ct * cf,
            -yw * ct * cf + zw * ct * sf,
            zw * st + xw * ct * cf,
            -xw * ct * sf - yw * st,
        ]

    def bias(self, euler: np.ndarray, nu: np.ndarray, full_restoring: bool) -> np.ndarray:
        """Nominal C(nu) nu + D(nu) nu + g(eta) (eq. (9)); roll/pitch righting optional."""
        g = self._restoring(float(euler[0]), float(euler[1]))
        return np.array(self._bias(self._motion_terms(_floats(nu)), g, full_restoring))

    def _motion_terms(self, nu: Sequence[float]) -> list[float]:
        """C(nu) nu + D(nu) nu (eqs. (14), (15)): C_RB(nu) nu + C_A(nu) nu + D(nu) nu."""
        c_rb = self._coriolis(self._m_rb_sp, nu)
        c_a = self._coriolis(self._m_a_sp, nu)
        dq, dl = self._d_quad, self._d_lin
        return [c_rb[i] + c_a[i] + (dq[i] * abs(nu[i]) + dl[i]) * nu[i] for i in range(6)]

    @staticmethod
    def _bias(motion: Sequence[float], g: Sequence[float], full_restoring: bool) -> list[float]:
        """C nu + D nu + g(eta), without g's roll/pitch moments unless ``full_restoring``."""
        if full_restoring:
            return [c + gi for c, gi in zip(motion, g, strict=True)]
        return [
            motion[0] + g[0],
            motion[1] + g[1],
            motion[2] + g[2],
            motion[3] + 0.0,
            motion[4] + 0.0,
            motion[5] + g[5],
        ]

    def _state_terms(self, state: VehicleState) -> _AuvTerms:
        """What of a tick's arithmetic depends on the measured state alone. A cascade asks for
        the same state up to three times (``realised`` at the period's two ends, ``allocate``):
        the last two states' terms are kept (by identity: a VehicleState is immutable)."""
        memo = self._memo
        for i, (held, terms) in enumerate(memo):
            if held is state:
                if i:
                    memo.reverse()
                return terms
        phi, theta, psi = _floats(state.euler)
        w = _floats(state.omega)
        rot = _rot_rows(phi, theta, psi)
        v_b = _tmatvec3(rot, _floats(state.velocity))
        wv = _cross3(w[0], w[1], w[2], v_b[0], v_b[1], v_b[2])
        nu = [v_b[0], v_b[1], v_b[2], w[0], w[1], w[2]]
        terms = _AuvTerms(
            phi,
            theta,
            psi,
            w,
            rot,
            v_b,
            nu,
            wv,
            self._motion_terms(nu),
            self._restoring(phi, theta),
        )
        memo.insert(0, (state, terms))
        del memo[2:]
        return terms

    def allocate(
        self, state: VehicleState, accel: np.ndarray, yaw: float, dt: float
    ) -> tuple[np.ndarray, np.ndarray]:
        gn = self.gains
        phi, theta, psi, w, rot, v_b, nu, wv, motion, g = self._state_terms(state)
        ax, ay, az = _floats(accel)
        a_b = _tmatvec3(rot, _clip_norm3(ax, ay, az, gn.max_accel))
        err = (-phi, -theta, _wrap(yaw - psi))
        kp, kd = self._kp, self._kd
        nu_dot = [
            a_b[0] - wv[0],
            a_b[1] - wv[1],
            a_b[2] - wv[2],
            kp[0] * err[0] - kd[0] * w[0],
            kp[1] * err[1] - kd[1] * w[1],
            kp[2] * err[2] - kd[2] * w[2],
        ]
        tau = self._mass_sp.dot(nu_dot)
        if gn.compensate:
            tau = [
                t + b for t, b in zip(tau, self._bias(motion, g, gn.cancel_righting), strict=True)
            ]
        tau = [
            -lim if t < -lim else lim if t > lim else t
            for t, lim in zip(tau, self._tau_lim, strict=True)
        ]
        return np.array(tau), np.array(self._accel(rot, v_b, wv, motion, g, tau))

    def _accel(
        self,
        rot: Rows3,
        v_b: Sequence[float],
        wv: Sequence[float],
        motion: Sequence[float],
        g: Sequence[float],
        tau: Sequence[float],
    ) -> tuple[float, float, float]:
        """NED acceleration ``R1 (nu1' + omega x nu1)`` with ``nu' = M^-1 (tau - C nu - D nu - g)``
        (eq. (9) on nominal parameters); ``wv`` = omega x nu1, ``motion`` = C nu + D nu."""
        bias = self._bias(motion, g, True)
        nu1_dot = self._mass_inv_sp.dot([t - b for t, b in zip(tau, bias, strict=True)])
        return _matvec3(rot, (nu1_dot[0] + wv[0], nu1_dot[1] + wv[1], nu1_dot[2] + wv[2]))

    def realised(self, state: VehicleState, u: np.ndarray) -> np.ndarray:
        """Nominal NED acceleration the generalized forces ``u`` produce at the measured state."""
        t = self._state_terms(state)
        return np.array(self._accel(t.rot, t.v_b, t.wv, t.motion, t.g, _floats(u)))
