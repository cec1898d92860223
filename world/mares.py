"""6-DOF MARES AUV plant of the paper's Sec. 2.3 (Fossen), eqs. (9)-(18), batched over vehicles.

Frames: NED world frame, FRD body frame with origin CO at the centre of buoyancy-ish reference
point; ``r_g``/``r_b`` are the centres of gravity/buoyancy in body coordinates (z down, so a
positive ``r_g[2]`` puts the CG below the CO: the vehicle is bottom-heavy and self-righting).

State (N, 12): ``eta = [x, y, z, phi, theta, psi]`` then ``nu = [u, v, w, p, q, r]``.
Input (N, 6): generalized body forces/moments ``tau = [X, Y, Z, K, M, N]`` (N, N m).

Equations (Fossen, with an irrotational Earth-fixed current ``V_c``, ``nu_r = nu - nu_c``,
``nu_c = [R1^T V_c, 0]``):

* eq. (9): ``M_RB nu' + C_RB(nu) nu + M_A nu_r' + C_A(nu_r) nu_r + D(nu_r) nu_r + g(eta) = tau``
  which is the paper's ``M nu' + C(nu) nu + D(nu) nu + g(eta) = tau`` when the current is zero;
* eq. (10)-(12): ``M = M_RB + M_A``, ``M_RB = [[m I, -m S(r_g)], [m S(r_g), I_0]]``,
  ``M_A = -[hydrodynamic derivatives]`` (Table 5, reading in docs/DYNAMICS.md);
* eq. (13)-(14): ``C(nu) = [[0, -S(M11 nu1 + M12 nu2)], [-S(M11 nu1 + M12 nu2),
  -S(M21 nu1 + M22 nu2)]]`` applied to M_RB and M_A separately;
* eq. (15): ``D(nu) = diag(d_quad * |nu|) + diag(d_lin)``;
* restoring forces g(eta) from W = m g and B = rho g V at r_g and r_b (Fossen eq. 4.6);
* eq. (16)-(18): ``eta' = J(eta) nu`` with ``J = diag(R1, R2)``; eq. (17) in :func:`earth_frame`.
"""

from __future__ import annotations

import numpy as np

from zfleet.middleware.models.vehicles import (
    CROSS_I1,
    CROSS_I2,
    MaresParams,
    added_mass,
    cross,
    euler_rates,
    restoring,
    rigid_body_mass,
    rotation_zyx,
    skew,
)
from zfleet.world import fast
from zfleet.world.model import Environment


def coriolis_force(mass: np.ndarray, nu: np.ndarray) -> np.ndarray:
    """C(nu) nu for the mass matrix ``mass`` (eq. (14)), batched: (N, 6) -> (N, 6).

    With ``h1 = M11 nu1 + M12 nu2`` and ``h2 = M21 nu1 + M22 nu2``,
    ``C(nu) nu = [nu2 x h1, nu1 x h1 + nu2 x h2]`` (``-S(h1) nu2 = nu2 x h1`` etc.).
    """
    h = nu @ mass.T
    v1, v2 = nu[:, :3], nu[:, 3:]
    h1, h2 = h[:, :3], h[:, 3:]
    return np.hstack([np.cross(v2, h1), np.cross(v1, h1) + np.cross(v2, h2)])


def coriolis_matrix(mass: np.ndarray, nu: np.ndarray) -> np.ndarray:
    """C(nu) of eq. (14) as (N, 6, 6) matrices (skew-symmetric when ``mass`` is symmetric)."""
    h = nu @ mass.T
    s1, s2 = skew(h[:, :3]), skew(h[:, 3:])
    c = np.zeros((nu.shape[0], 6, 6))
    c[:, :3, 3:] = -s1
    c[:, 3:, :3] = -s1
    c[:, 3:, 3:] = -s2
    return c


def euler_rate_matrix(euler: np.ndarray) -> np.ndarray:
    """R2(eta) of eq. (18): Euler rates = R2 @ (p, q, r), shape (N, 3, 3)."""
    cf, sf = np.cos(euler[:, 0]), np.sin(euler[:, 0])
    ct, tt = np.cos(euler[:, 1]), np.tan(euler[:, 1])
    r = np.zeros((euler.shape[0], 3, 3))
    r[:, 0, 0] = 1.0
    r[:, 0, 1] = sf * tt
    r[:, 0, 2] = cf * tt
    r[:, 1, 1] = cf
    r[:, 1, 2] = -sf
    r[:, 2, 1] = sf / ct
    r[:, 2, 2] = cf / ct
    return r


def kinematics_matrix(euler: np.ndarray) -> np.ndarray:
    """J(eta) = diag(R1, R2) of eq. (18), shape (N, 6, 6)."""
    j = np.zeros((euler.shape[0], 6, 6))
    j[:, :3, :3] = rotation_zyx(euler)
    j[:, 3:, 3:] = euler_rate_matrix(euler)
    return j


def kinematics_matrix_dot(euler: np.ndarray, nu: np.ndarray) -> np.ndarray:
    """dJ/dt along the motion: R1' = R1 S(omega), R2' from the Euler rates, (N, 6, 6)."""
    phi, theta = euler[:, 0], euler[:, 1]
    eul_dot = euler_rates(euler, nu[:, 3:])
    dphi, dtheta = eul_dot[:, 0], eul_dot[:, 1]
    cf, sf = np.cos(phi), np.sin(phi)
    ct, tt = np.cos(theta), np.tan(theta)
    sec2 = 1.0 / ct**2
    jd = np.zeros((euler.shape[0], 6, 6))
    jd[:, :3, :3] = rotation_zyx(euler) @ skew(nu[:, 3:])
    jd[:, 3, 4] = cf * tt * dphi + sf * sec2 * dtheta
    jd[:, 3, 5] = -sf * tt * dphi + cf * sec2 * dtheta
    jd[:, 4, 4] = -sf * dphi
    jd[:, 4, 5] = -cf * dphi
    jd[:, 5, 4] = cf / ct * dphi + sf * tt / ct * dtheta
    jd[:, 5, 5] = -sf / ct * dphi + cf * tt / ct * dtheta
    return jd


class Mares(fast.KernelDispatch):
    """Batch of MARES AUVs, paper eqs. (9)-(18); implements ``VehicleModel`` (kind "auv").

    ``jit``: evaluate the derivative and the RK4 loop with the compiled kernels of
    :mod:`zfleet.world.kernels` (None = when numba is available and ``ZFLEET_NO_JIT`` is
    unset; False = always :meth:`derivative_numpy`, the reference).
    """

    kind = "auv"
    KERNEL = "mares"  # kernels.mares_derivative, kernels.mares_integrate
    state_dim = 12
    input_dim = 6
    # generalized forces tau (eq. 9): surge, sway, heave forces; roll, pitch, yaw moments
    input_names = ("X [N]", "Y [N]", "Z [N]", "K [N m]", "M [N m]", "N [N m]")

    def __init__(self, params: MaresParams | None = None, jit: bool | None = None) -> None:
        self.params = params if params is not None else MaresParams()
        p = self.params
        self.m_rb = rigid_body_mass(p)
        self.m_a = added_mass(p)
        self.mass = self.m_rb + self.m_a
        self._mass_inv = np.linalg.inv(self.mass)
        self._d_quad = np.asarray(p.d_quad, float)
        self._d_lin = np.asarray(p.d_lin, float)
        self._tau_max = np.asarray(p.tau_max, float)
        # restoring terms: g = [-(W - B) k, -(W r_g - B r_b) x k] with k = R1^T e3
        self._dw = p.weight - p.buoyancy
        self._moment_arm = (
            p.weight * np.asarray(p.r_g, float) - p.buoyancy * np.asarray(p.r_b, float)
        )[None, :]
        self.jit = fast.resolve(jit)

    def initial_state(self, position: np.ndarray, velocity: np.ndarray) -> np.ndarray:
        """Level attitude, zero yaw, body velocity = the given NED velocity, zero rates."""
        pos = np.atleast_2d(np.asarray(position, float))
        vel = np.atleast_2d(np.asarray(velocity, float))
        return np.hstack([pos, np.zeros_like(pos), vel, np.zeros_like(pos)])

    def damping(self, nu: np.ndarray) -> np.ndarray:
        """D(nu) nu of eq. (15) (diagonal quadratic + linear), (N, 6)."""
        return (self._d_quad * np.abs(nu) + self._d_lin) * nu

    def generalized_forces(
        self, x: np.ndarray, env: Environment, rot: np.ndarray | None = None
    ) -> np.ndarray:
        """Everything but tau and the inertia term: C, D, g and current terms, (N, 6).

        ``C_RB(nu) nu + C_A(nu_r) nu_r + D(nu_r) nu_r + g(eta) - M_A nu_c' - [R1^T F_ext, 0]``;
        the body acceleration is ``nu' = M^-1 (tau - generalized_forces(x, env))``.
        Written with one stacked cross product (numpy call overhead dominates at small N);
        tests check it against the matrix forms :func:`coriolis_matrix` and :func:`restoring`.
        """
        nu = x[:, 6:]
        if rot is None:
            rot = rotation_zyx(x[:, 3:6])
        rot_t = np.swapaxes(rot, 1, 2)
        v_c = (rot_t @ env.current[:, :, None])[:, :, 0]  # R1^T V_c
        nu_r = nu.copy()
        nu_r[:, :3] -= v_c
        h_rb = nu @ self.m_rb.T
        h_a = nu_r @ self.m_a.T
        w = nu[:, 3:]
        n = x.shape[0]
        a = np.empty((n, 5, 3))
        b = np.empty((n, 5, 3))
        a[:, 0] = w  # omega x (h_rb1 + h_a1): top of C_RB nu + C_A nu_r (eq. (14))
        b[:, 0] = h_rb[:, :3] + h_a[:, :3]
        a[:, 1] = w  # omega x (h_rb2 + h_a2)
        b[:, 1] = h_rb[:, 3:] + h_a[:, 3:]
        a[:, 2] = nu[:, :3]  # nu1 x h_rb1
        b[:, 2] = h_rb[:, :3]
        a[:, 3] = nu_r[:, :3]  # nu_r1 x h_a1
        b[:, 3] = h_a[:, :3]
        a[:, 4] = w  # omega x v_c = -d/dt(R1^T V_c)
        b[:, 4] = v_c
        c = a[..., CROSS_I1] * b[..., CROSS_I2] - a[..., CROSS_I2] * b[..., CROSS_I1]
        k = rot[:, 2, :]  # R1^T e3: the down direction in body axes
        f = self.damping(nu_r)
        f[:, :3] += c[:, 0] - self._dw * k - (rot_t @ env.force[:, :, None])[:, :, 0]
        f[:, 3:] += c[:, 1] + c[:, 2] + c[:, 3] - cross(self._moment_arm, k)
        # - M_A nu_c' with nu_c' = [-omega x v_c, 0]
        f += c[:, 4] @ self.m_a[:, :3].T
        return f

    def _kernel_args(self, x: np.ndarray, u: np.ndarray, env: Environment) -> tuple | None:
        """(kernels module, kernel arguments) when ``jit`` and the kernels load, else None."""
        k = fast.kernels() if self.jit else None
        if k is None:
            return None
        n = x.shape[0]
        return k, (
            fast.rows(x, n, 12),
            fast.rows(u, n, 6),
            fast.rows(env.current, n, 3),
            fast.rows(env.force, n, 3),
            self.m_rb,
            self.m_a,
            self._mass_inv,
            self._d_quad,
            self._d_lin,
            float(self._dw),
            self._moment_arm[0],
        )

    def derivative_numpy(self, x: np.ndarray, u: np.ndarray, env: Environment) -> np.ndarray:
        """[eta', nu'] with eta' = J(eta) nu (eq. (16), (18)) and nu' from eq. (9).

        The numpy reference (and the fallback without numba) of the compiled kernels.
        """
        rot = rotation_zyx(x[:, 3:6])
        out = np.empty_like(x)
        out[:, 6:] = (u - self.generalized_forces(x, env, rot)) @ self._mass_inv.T
        out[:, 0:3] = (rot @ x[:, 6:9, None])[:, :, 0]
        out[:, 3:6] = euler_rates(x[:, 3:6], x[:, 9:12])
        return out

    def saturate(self, u: np.ndarray) -> np.ndarray:
        """tau clipped per component to +-tau_max."""
        return np.clip(u, -self._tau_max, self._tau_max)

    def hover_input(self, n: int) -> np.ndarray:
        """tau that cancels the net weight (W - B) at level attitude; zero when neutral."""
        tau = np.zeros((n, 6))
        tau[:] = restoring(self.params, np.zeros((1, 3)))[0]
        return tau

    def position(self, x: np.ndarray) -> np.ndarray:
        return x[:, 0:3]

    def velocity(self, x: np.ndarray) -> np.ndarray:
        """Earth-frame linear velocity R1(eta) nu1."""
        return np.einsum("nij,nj->ni", rotation_zyx(x[:, 3:6]), x[:, 6:9])

    def euler(self, x: np.ndarray) -> np.ndarray:
        return x[:, 3:6]

    def omega(self, x: np.ndarray) -> np.ndarray:
        return x[:, 9:12]

    def kinetic_energy(self, x: np.ndarray) -> np.ndarray:
        """0.5 nu^T M nu per vehicle (N,) (the Lyapunov function of the unforced system)."""
        nu = x[:, 6:]
        return 0.5 * np.einsum("ni,ij,nj->n", nu, self.mass, nu)

    def earth_frame(
        self, eta: np.ndarray, nu: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(M_e, C_e, D_e, g_e) of eq. (17) for (N, 6) eta and nu, no current:

        ``M_e = J^-T M J^-1``, ``C_e = J^-T (C(nu) - M J^-1 J') J^-1``, ``D_e = J^-T D(nu) J^-1``,
        ``g_e = J^-T g(eta)``, so that ``M_e eta'' + C_e eta' + D_e eta' + g_e = J^-T tau``.
        """
        return earth_frame_terms(self.params, self.mass, self.m_rb, self.m_a, eta, nu)


def earth_frame_terms(
    p: MaresParams,
    mass: np.ndarray,
    m_rb: np.ndarray,
    m_a: np.ndarray,
    eta: np.ndarray,
    nu: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Eq. (17) for given mass matrices (see :meth:`Mares.earth_frame`)."""
    eta = np.atleast_2d(eta)
    nu = np.atleast_2d(nu)
    j = kinematics_matrix(eta[:, 3:])
    j_inv = np.linalg.inv(j)
    j_inv_t = np.swapaxes(j_inv, 1, 2)
    c = coriolis_matrix(m_rb, nu) + coriolis_matrix(m_a, nu)
    d = np.einsum("ni,ij->nij", p.d_quad * np.abs(nu) + np.asarray(p.d_lin), np.eye(6))
    m_e = j_inv_t @ mass @ j_inv
    c_e = j_inv_t @ (c - mass @ j_inv @ kinematics_matrix_dot(eta[:, 3:], nu)) @ j_inv
    d_e = j_inv_t @ d @ j_inv
    g_e = np.einsum("nij,nj->ni", j_inv_t, restoring(p, eta[:, 3:]))
    return m_e, c_e, d_e, g_e
