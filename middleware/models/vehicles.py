"""The vehicles' parameter tables and the geometry both models share: one definition, used by
the world (the true plant, possibly perturbed) and by the agents (the nominal values they
assume).

* :class:`QuadrotorParams`: the quadrotor of the paper's Sec. 2.2, Table 2;
* :class:`MaresParams`: the MARES AUV of Sec. 2.3, Tables 3-5 (reading in docs/DYNAMICS.md);
* :data:`MODEL_KINDS`: the model names and the kinds each may be;
* :func:`rotation_zyx` (J1, eq. (2)), :func:`euler_rates` (R2, eq. (18)), :func:`skew`
  (S, eq. (11)), :func:`rigid_body_mass` (eq. (10)), :func:`added_mass` (eq. (12)),
  :func:`restoring` (g(eta)), batched.

Pure data and numpy functions: nothing here opens a session or knows a process, so an agent on
real hardware imports it as the world does (docs/ARCHITECTURE.md, "Packages").
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

RHO_SEAWATER = 1025.0

# The vehicle models and the kinds ("uav", "auv") each may be: the one list of model names.
# The world's true plants (world/plant.py MODELS) and the agents' allocators
# (agents/factory.py ALLOCATORS) are keyed by exactly these names (tests/test_scenario_checks.py).
MODEL_KINDS: dict[str, tuple[str, ...]] = {
    "quadrotor": ("uav",),
    "mares": ("auv",),
    "point": ("uav", "auv"),
}


def _tup(*v: float) -> tuple[float, ...]:
    return tuple(float(x) for x in v)


@dataclass(frozen=True)
class QuadrotorParams:
    """Physical parameters (Table 2 of the paper, SI units) plus rotor limits.

    ``b`` thrust coefficient (N s^2/rad^2), ``d`` rotor drag (reaction torque) coefficient
    (N m s^2/rad^2), ``kt`` translational drag (N s/m), ``kr`` rotational drag (N m s/rad),
    ``omega_max`` the highest rotor speed (rad/s; max thrust ~ 2.2 m g).
    """

    m: float = 0.52
    g: float = 9.8
    kt: float = 0.95
    kr: float = 0.105
    d: float = 7.5e-7
    ix: float = 0.0069
    iy: float = 0.0069
    iz: float = 0.0129
    L: float = 0.205
    ir: float = 3.36e-5
    b: float = 3.13e-5
    omega_max: float = 300.0

    @property
    def inertia(self) -> np.ndarray:
        """Diagonal of the body inertia tensor, shape (3,)."""
        return np.array([self.ix, self.iy, self.iz])

    @property
    def hover_speed(self) -> float:
        """Rotor speed (rad/s) at which the four rotors carry the weight: sqrt(m g / (4 b))."""
        return float(np.sqrt(self.m * self.g / (4.0 * self.b)))

    @property
    def max_thrust(self) -> float:
        """Total thrust with every rotor at ``omega_max`` (N)."""
        return 4.0 * self.b * self.omega_max**2


@dataclass(frozen=True)
class MaresParams:
    """MARES parameters (Tables 3-5, SI). Added-mass entries are the hydrodynamic derivatives
    (Xu' etc., the table's values with the signs of docs/DYNAMICS.md); ``M_A = -derivatives``.

    ``volume`` defaults to ``m / rho_nominal`` (neutral buoyancy); the world may change ``rho``
    (density uncertainty) without touching the volume. ``d_quad`` (kg/m, kg m^2) multiplies
    diag(|nu|) in eq. (15) (1.0 = the paper's literal D); ``d_lin`` is an optional linear term.
    ``tau_max`` are the per-component actuator limits.
    """

    m: float = 32.0
    g: float = 9.81
    rho: float = RHO_SEAWATER
    volume: float = 32.0 / RHO_SEAWATER
    length: float = 1.5
    diameter: float = 0.2
    ixx: float = 1.55e-1
    iyy: float = 4.73
    izz: float = 4.73
    r_g: tuple[float, ...] = _tup(0.0, 0.0, 0.01)
    r_b: tuple[float, ...] = _tup(0.0, 0.0, 0.0)
    # diagonal hydrodynamic derivatives
    x_udot: float = -1.74
    y_vdot: float = -42.8
    z_wdot: float = -41.2
    k_pdot: float = -8.61e-3
    m_qdot: float = -6.07
    n_rdot: float = -6.40
    # off-diagonal derivatives, as printed (symmetric pairs)
    x_qdot: float = 3.05e-2  # = M_udot
    y_pdot: float = 3.05e-2  # = K_vdot
    y_rdot: float = 1.13e-1  # = N_vdot
    z_qdot: float = 1.23e-1  # = M_wdot
    d_quad: tuple[float, ...] = field(default_factory=lambda: _tup(1, 1, 1, 1, 1, 1))
    d_lin: tuple[float, ...] = field(default_factory=lambda: _tup(0, 0, 0, 0, 0, 0))
    tau_max: tuple[float, ...] = field(default_factory=lambda: _tup(60, 60, 60, 5, 30, 30))

    @property
    def weight(self) -> float:
        """W = m g (N)."""
        return self.m * self.g

    @property
    def buoyancy(self) -> float:
        """B = rho g V (N)."""
        return self.rho * self.g * self.volume


# a x b = a[I1] b[I2] - a[I2] b[I1], row-wise
CROSS_I1 = np.array([1, 2, 0])
CROSS_I2 = np.array([2, 0, 1])


def cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise cross product of (N, 3) arrays (much faster than np.cross for small N)."""
    out: np.ndarray = a[:, CROSS_I1] * b[:, CROSS_I2] - a[:, CROSS_I2] * b[:, CROSS_I1]
    return out


def rotation_zyx(euler: np.ndarray) -> np.ndarray:
    """Body-to-NED rotation J1 (eq. (2)) for (N, 3) ZYX Euler angles, shape (N, 3, 3)."""
    cf, sf = np.cos(euler[:, 0]), np.sin(euler[:, 0])
    ct, st = np.cos(euler[:, 1]), np.sin(euler[:, 1])
    cp, sp = np.cos(euler[:, 2]), np.sin(euler[:, 2])
    spsf, cpsf, cfst = sp * sf, cp * sf, cf * st
    return np.stack(
        [
            cp * ct,
            -sp * cf + cp * st * sf,
            spsf + cp * cfst,
            sp * ct,
            cp * cf + spsf * st,
            -cpsf + sp * cfst,
            -st,
            ct * sf,
            cf * ct,
        ],
        axis=1,
    ).reshape(-1, 3, 3)


def euler_rates(euler: np.ndarray, omega: np.ndarray) -> np.ndarray:
    """ZYX Euler angle rates from body rates, ``R2(eta) nu2`` (eq. (18)), shape (N, 3).

    Singular at theta = +-pi/2 (not reached by these vehicles in normal flight).
    """
    phi, theta = euler[:, 0], euler[:, 1]
    cf, sf = np.cos(phi), np.sin(phi)
    ct, tt = np.cos(theta), np.tan(theta)
    p, q, r = omega[:, 0], omega[:, 1], omega[:, 2]
    return np.stack(
        [p + sf * tt * q + cf * tt * r, cf * q - sf * r, (sf * q + cf * r) / ct], axis=1
    )


def skew(a: np.ndarray) -> np.ndarray:
    """S(a) with S(a) b = a x b (eq. (11)), for (N, 3) -> (N, 3, 3) or (3,) -> (3, 3)."""
    a = np.asarray(a, float)
    z = np.zeros_like(a[..., 0])
    return np.stack(
        [
            np.stack([z, -a[..., 2], a[..., 1]], axis=-1),
            np.stack([a[..., 2], z, -a[..., 0]], axis=-1),
            np.stack([-a[..., 1], a[..., 0], z], axis=-1),
        ],
        axis=-2,
    )


def rigid_body_mass(p: MaresParams) -> np.ndarray:
    """M_RB (eq. (10)), 6x6; the Table 4 inertia is taken about the body origin CO."""
    s = skew(np.asarray(p.r_g))
    m = np.zeros((6, 6))
    m[:3, :3] = p.m * np.eye(3)
    m[:3, 3:] = -p.m * s
    m[3:, :3] = p.m * s
    m[3:, 3:] = np.diag([p.ixx, p.iyy, p.izz])
    return m


def added_mass(p: MaresParams) -> np.ndarray:
    """M_A = -[derivatives] (eq. (12)) with the Table 5 reading; symmetric by construction."""
    der = np.diag([p.x_udot, p.y_vdot, p.z_wdot, p.k_pdot, p.m_qdot, p.n_rdot])
    for (i, j), val in {
        (0, 4): p.x_qdot,
        (1, 3): p.y_pdot,
        (1, 5): p.y_rdot,
        (2, 4): p.z_qdot,
    }.items():
        der[i, j] = der[j, i] = val
    return -der


def restoring(p: MaresParams, euler: np.ndarray) -> np.ndarray:
    """g(eta): gravity and buoyancy in body coordinates (Fossen's eq. 4.6), (N, 3) -> (N, 6).

    agents/outer_loops.py evaluates it on floats (tests/test_outer_loops.py: the two agree).
    """
    w, b = p.weight, p.buoyancy
    xg, yg, zg = p.r_g
    xb, yb, zb = p.r_b
    cf, sf = np.cos(euler[:, 0]), np.sin(euler[:, 0])
    ct, st = np.cos(euler[:, 1]), np.sin(euler[:, 1])
    return np.stack(
        [
            (w - b) * st,
            -(w - b) * ct * sf,
            -(w - b) * ct * cf,
            -(yg * w - yb * b) * ct * cf + (zg * w - zb * b) * ct * sf,
            (zg * w - zb * b) * st + (xg * w - xb * b) * ct * cf,
            -(xg * w - xb * b) * ct * sf - (yg * w - yb * b) * st,
        ],
        axis=1,
    )
