# Frozen copy of agents/outer_loops.py as of commit b7923dd (before the issue-9 agent speed-up): the
# baseline of bench/agent_tick.py and tests/test_agent_tick.py. Do not edit or "fix" it.
"""Vehicle outer loops (allocators): desired NED acceleration + yaw -> the world model's input.

The allocators know only NOMINAL parameters, held in their own small dataclasses below (the
values of the paper's Tables 2-5; agents never import ``zfleet.world``, the true plant may
differ). Both are designed for the world's actuator delay tau = 0.1 s: gains are chosen so that
the loops keep their margins with the delay (see docs/DYNAMICS.md for the numbers).

* :class:`QuadrotorAllocator` (paper Sec. 2.2): thrust vector inversion of eq. (1) -> total
  thrust and desired roll/pitch, attitude PD -> body torques, inverse mixer eq. (7) -> rotor
  speeds.
* :class:`AuvAllocator` (paper Sec. 2.3): body-frame inverse dynamics of eq. (9) with nominal
  M, C(nu) (eq. 14), D(nu) (eq. 15) and g(eta) -> generalized forces tau, roll/pitch held level.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from zfleet.agents.control import clip_norm
from zfleet.middleware.messages import VehicleState


def _rot(euler: np.ndarray) -> np.ndarray:
    """Body-to-NED ZYX rotation (the paper's J1 of eq. (2) / R1 of eq. (18)), 3x3."""
    phi, theta, psi = euler
    cf, sf = np.cos(phi), np.sin(phi)
    ct, st = np.cos(theta), np.sin(theta)
    cp, sp = np.cos(psi), np.sin(psi)
    return np.array(
        [
            [cp * ct, -sp * cf + cp * st * sf, sp * sf + cp * cf * st],
            [sp * ct, cp * cf + sf * st * sp, -cp * sf + sp * cf * st],
            [-st, ct * sf, cf * ct],
        ]
    )


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a x b for 3-vectors (np.cross is slow for single vectors)."""
    return np.array(
        [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
    )


def _wrap(angle: float) -> float:
    """Angle wrapped to [-pi, pi)."""
    return float((angle + np.pi) % (2.0 * np.pi) - np.pi)


# --------------------------------------------------------------------------------------------
# Quadrotor


@dataclass(frozen=True)
class QuadNominal:
    """Nominal quadrotor parameters the agent assumes (Table 2; b, omega_max as the world's)."""

    m: float = 0.52
    g: float = 9.8
    kt: float = 0.95
    ix: float = 0.0069
    iy: float = 0.0069
    iz: float = 0.0129
    L: float = 0.205
    d: float = 7.5e-7
    b: float = 3.13e-5
    omega_max: float = 300.0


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
    """

    input_dim = 4

    def __init__(self, nominal: QuadNominal | None = None, gains: QuadGains | None = None) -> None:
        self.nominal = nominal if nominal is not None else QuadNominal()
        self.gains = gains if gains is not None else QuadGains()
        n = self.nominal
        k = n.d / n.b
        mix = np.array(
            [[0.0, -n.L, 0.0, n.L], [n.L, 0.0, -n.L, 0.0], [-k, k, -k, k], [1.0, 1.0, 1.0, 1.0]]
        )
        self._unmix = np.linalg.inv(mix)
        self._inertia = np.array([n.ix, n.iy, n.iz])
        self._f_max = n.b * n.omega_max**2

    def reset(self, state: VehicleState) -> None:
        return None

    def thrust_vector(self, accel: np.ndarray, velocity: np.ndarray) -> np.ndarray:
        """The limited force F (N, NED) the rotors must produce for ``accel`` (eq. (1))."""
        n, gn = self.nominal, self.gains
        f = n.m * (np.asarray(accel, float) - np.array([0.0, 0.0, n.g]))
        if gn.drag_compensation:
            f = f + n.kt * np.asarray(velocity, float)
        # vertical: thrust points up (F_z < 0) and at least min_thrust * m g
        fz = min(f[2], -gn.min_thrust * n.m * n.g)
        fh = clip_norm(f[:2], -fz * np.tan(gn.max_tilt))
        f = np.array([fh[0], fh[1], fz])
        return clip_norm(f, gn.max_thrust * 4.0 * self._f_max)

    def allocate(
        self, state: VehicleState, accel: np.ndarray, yaw: float, dt: float
    ) -> tuple[np.ndarray, np.ndarray]:
        n, gn = self.nominal, self.gains
        v = np.asarray(state.velocity, float)
        eul = np.asarray(state.euler, float)
        w = np.asarray(state.omega, float)
        f = self.thrust_vector(accel, v)
        achieved = f / n.m + np.array([0.0, 0.0, n.g]) - (n.kt / n.m) * v
        thrust = float(np.linalg.norm(f))
        # rotate into the yaw frame: f1 = -T s(theta) c(phi), f2 = T s(phi)
        cp, sp = np.cos(eul[2]), np.sin(eul[2])
        f1 = cp * f[0] + sp * f[1]
        f2 = -sp * f[0] + cp * f[1]
        phi_d = float(np.arcsin(np.clip(f2 / thrust, -1.0, 1.0)))
        theta_d = float(np.arctan2(-f1, -f[2]))
        err = np.array([phi_d - eul[0], theta_d - eul[1], _wrap(yaw - eul[2])])
        alpha = np.asarray(gn.kp) * err - np.asarray(gn.kd) * w
        iw = self._inertia * w
        tau = self._inertia * alpha + _cross(w, iw)
        return self.rotor_speeds(thrust, tau), achieved

    def realised(self, state: VehicleState, u: np.ndarray) -> np.ndarray:
        """Nominal NED acceleration of rotor speeds ``u`` at the measured attitude (eq. (1) in
        still air): ``-J1 e3 T / m + g e3 - kt v / m`` with ``T = b sum(Omega_i^2)`` (eq. 4)."""
        n = self.nominal
        w = np.asarray(u, float)
        thrust = n.b * float(w @ w)
        r3 = _rot(np.asarray(state.euler, float))[:, 2]
        v = np.asarray(state.velocity, float)
        return -r3 * (thrust / n.m) + np.array([0.0, 0.0, n.g]) - (n.kt / n.m) * v

    def rotor_speeds(self, thrust: float, tau: np.ndarray) -> np.ndarray:
        """Inverse mixer (eq. (7)) with torque scaling to respect 0 <= f_i <= b omega_max^2."""
        n = self.nominal
        f0 = float(np.clip(thrust / 4.0, 0.0, self._f_max))
        df = self._unmix @ np.array([tau[0], tau[1], tau[2], 0.0])
        scale = 1.0
        for dfi in df:
            if dfi > 1e-12:
                scale = min(scale, (self._f_max - f0) / dfi)
            elif dfi < -1e-12:
                scale = min(scale, f0 / -dfi)
        f = np.clip(f0 + max(scale, 0.0) * df, 0.0, self._f_max)
        return np.sqrt(f / n.b)


# --------------------------------------------------------------------------------------------
# MARES AUV


def _skew(a: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])


@dataclass(frozen=True)
class AuvNominal:
    """Nominal MARES parameters the agent assumes (Tables 3-5, reading of docs/DYNAMICS.md)."""

    m: float = 32.0
    g: float = 9.81
    rho: float = 1025.0
    volume: float = 32.0 / 1025.0
    ixx: float = 1.55e-1
    iyy: float = 4.73
    izz: float = 4.73
    r_g: tuple[float, float, float] = (0.0, 0.0, 0.01)
    r_b: tuple[float, float, float] = (0.0, 0.0, 0.0)
    # hydrodynamic derivatives (diagonal, then symmetric off-diagonal pairs); M_A = -them
    added: tuple[float, ...] = (-1.74, -42.8, -41.2, -8.61e-3, -6.07, -6.40)
    x_qdot: float = 3.05e-2
    y_pdot: float = 3.05e-2
    y_rdot: float = 1.13e-1
    z_qdot: float = 1.23e-1
    d_quad: tuple[float, ...] = (1.0, 1.0, 1.0, 1.0, 1.0, 1.0)
    d_lin: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    tau_max: tuple[float, ...] = (60.0, 60.0, 60.0, 5.0, 30.0, 30.0)

    def mass_matrices(self) -> tuple[np.ndarray, np.ndarray]:
        """(M_RB, M_A) of eqs. (10) and (12)."""
        s = _skew(np.asarray(self.r_g, float))
        m_rb = np.zeros((6, 6))
        m_rb[:3, :3] = self.m * np.eye(3)
        m_rb[:3, 3:] = -self.m * s
        m_rb[3:, :3] = self.m * s
        m_rb[3:, 3:] = np.diag([self.ixx, self.iyy, self.izz])
        der = np.diag(np.asarray(self.added, float))
        for (i, j), val in {
            (0, 4): self.x_qdot, (1, 3): self.y_pdot, (1, 5): self.y_rdot, (2, 4): self.z_qdot
        }.items():
            der[i, j] = der[j, i] = val
        return m_rb, -der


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
    """

    input_dim = 6

    def __init__(self, nominal: AuvNominal | None = None, gains: AuvGains | None = None) -> None:
        self.nominal = nominal if nominal is not None else AuvNominal()
        self.gains = gains if gains is not None else AuvGains()
        self._m_rb, self._m_a = self.nominal.mass_matrices()
        self._mass = self._m_rb + self._m_a
        self._mass_inv = np.linalg.inv(self._mass)
        self._tau_max = np.asarray(self.nominal.tau_max, float)

    def reset(self, state: VehicleState) -> None:
        return None

    def _coriolis(self, mass: np.ndarray, nu: np.ndarray) -> np.ndarray:
        h = mass @ nu
        return np.concatenate(
            [_cross(nu[3:], h[:3]), _cross(nu[:3], h[:3]) + _cross(nu[3:], h[3:])]
        )

    def restoring(self, euler: np.ndarray) -> np.ndarray:
        """Nominal g(eta) (W = m g, B = rho g V at r_g, r_b)."""
        n = self.nominal
        # Same g(eta) as world/mares.py:restoring, on NOMINAL parameters: agents never import
        # the world's plant (an agent must run against real hardware); change both together.
        w, b = n.m * n.g, n.rho * n.g * n.volume
        xg, yg, zg = n.r_g
        xb, yb, zb = n.r_b
        cf, sf = np.cos(euler[0]), np.sin(euler[0])
        ct, st = np.cos(euler[1]), np.sin(euler[1])
        return np.array(
            [
                (w - b) * st,
                -(w - b) * ct * sf,
                -(w - b) * ct * cf,
                -(yg * w - yb * b) * ct * cf + (zg * w - zb * b) * ct * sf,
                (zg * w - zb * b) * st + (xg * w - xb * b) * ct * cf,
                -(xg * w - xb * b) * ct * sf - (yg * w - yb * b) * st,
            ]
        )

    def bias(self, euler: np.ndarray, nu: np.ndarray, full_restoring: bool) -> np.ndarray:
        """Nominal C(nu) nu + D(nu) nu + g(eta) (eq. (9)); roll/pitch righting optional."""
        n = self.nominal
        g = self.restoring(euler)
        if not full_restoring:
            g[3:5] = 0.0
        damp = (np.asarray(n.d_quad) * np.abs(nu) + np.asarray(n.d_lin)) * nu
        return self._coriolis(self._m_rb, nu) + self._coriolis(self._m_a, nu) + damp + g

    def allocate(
        self, state: VehicleState, accel: np.ndarray, yaw: float, dt: float
    ) -> tuple[np.ndarray, np.ndarray]:
        gn = self.gains
        eul = np.asarray(state.euler, float)
        w = np.asarray(state.omega, float)
        rot = _rot(eul)
        v_b = rot.T @ np.asarray(state.velocity, float)
        nu = np.concatenate([v_b, w])
        a = clip_norm(np.asarray(accel, float), gn.max_accel)
        err = np.array([-eul[0], -eul[1], _wrap(yaw - eul[2])])
        nu_dot = np.concatenate(
            [rot.T @ a - _cross(w, v_b), np.asarray(gn.kp) * err - np.asarray(gn.kd) * w]
        )
        tau = self._mass @ nu_dot
        if gn.compensate:
            tau = tau + self.bias(eul, nu, gn.cancel_righting)
        tau = np.clip(tau, -self._tau_max, self._tau_max)
        return tau, self._accel(rot, v_b, w, nu, eul, tau)

    def _accel(self, rot: np.ndarray, v_b: np.ndarray, w: np.ndarray, nu: np.ndarray,
               eul: np.ndarray, tau: np.ndarray) -> np.ndarray:
        """NED acceleration ``R1 (nu1' + omega x nu1)`` with ``nu' = M^-1 (tau - C nu - D nu - g)``
        (eq. (9) on nominal parameters)."""
        nu_dot = self._mass_inv @ (tau - self.bias(eul, nu, True))
        return rot @ (nu_dot[:3] + _cross(w, v_b))

    def realised(self, state: VehicleState, u: np.ndarray) -> np.ndarray:
        """Nominal NED acceleration the generalized forces ``u`` produce at the measured state."""
        eul = np.asarray(state.euler, float)
        w = np.asarray(state.omega, float)
        rot = _rot(eul)
        v_b = rot.T @ np.asarray(state.velocity, float)
        return self._accel(rot, v_b, w, np.concatenate([v_b, w]), eul, np.asarray(u, float))
