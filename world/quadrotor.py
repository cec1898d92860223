"""6-DOF quadrotor plant of the paper's Sec. 2.2, eqs. (1)-(8), batched over vehicles.

Frames: NED world frame (x north, y east, z down) and an FRD body frame (x forward, y right,
z down). Thrust acts along -z_body. '+' configuration: rotor 1 front (+x_b), rotor 2 right
(+y_b), rotor 3 back (-x_b), rotor 4 left (-y_b); rotors 1 and 3 spin about +z_b, rotors 2 and 4
about -z_b, so Omega_r = Omega_1 - Omega_2 + Omega_3 - Omega_4 (the paper's eq. (6)).

State (N, 12): ``[x, y, z, vx, vy, vz, phi, theta, psi, p, q, r]`` (NED position, NED velocity,
ZYX Euler angles, body rates). Input (N, 4): rotor speeds Omega_1..4 in rad/s.

Equations (``eta1`` = position, ``nu2`` = body rates, ``J1`` = body-to-NED rotation, eq. (2)):

* eq. (1): ``m eta1'' = m g e3 - J1 e3 T - kt (eta1' - wind) + F_ext`` with ``T = sum f_i``
  (eq. (4)), ``f_i = b Omega_i^2``;
* eq. (5): ``I nu2' = -nu2 x I nu2 - IR (nu2 x e3) Omega_r - kr nu2 + tau``;
* eq. (7) (mixer, signs restored for NED/FRD): ``tau_p = L (f4 - f2)``, ``tau_q = L (f1 - f3)``,
  ``tau_r = d (-O1^2 + O2^2 - O3^2 + O4^2)``, i.e. ``(d/b)(-f1 + f2 - f3 + f4)``;
* Euler kinematics: ``[phi, theta, psi]' = R2(eta) nu2`` (the same map as the paper's eq. (18)).

The paper's ``d`` (Table 2, 7.5e-7 kg m^2 = N m s^2) is read as the rotor drag coefficient
(reaction torque ``d Omega^2``), as in Bouabdallah's OS4 model the table comes from; the
thrust coefficient ``b = 3.13e-5 N s^2`` is taken from the same source (hover at ~202 rad/s).
"""

from __future__ import annotations

import numpy as np

from zfleet.middleware.models.vehicles import QuadrotorParams, cross
from zfleet.world import fast
from zfleet.world.model import Environment


def mixer_matrix(L: float, b: float, d: float) -> np.ndarray:
    """Eq. (7): ``[tau_p, tau_q, tau_r, T] = A @ [f1, f2, f3, f4]`` (rotor lifts in N).

    The yaw row is ``d/b`` so that ``tau_r = d sum(+-Omega_i^2)`` with ``f_i = b Omega_i^2``.
    """
    k = d / b
    return np.array(
        [
            [0.0, -L, 0.0, L],
            [L, 0.0, -L, 0.0],
            [-k, k, -k, k],
            [1.0, 1.0, 1.0, 1.0],
        ]
    )


class Quadrotor(fast.KernelDispatch):
    """Batch of quadrotors, paper eqs. (1)-(8); implements ``VehicleModel`` (kind "uav").

    ``jit``: evaluate the derivative and the RK4 loop with the compiled kernels of
    :mod:`zfleet.world.kernels` (None = when numba is available and ``ZFLEET_NO_JIT`` is
    unset; False = always :meth:`derivative_numpy`, the reference).
    """

    kind = "uav"
    KERNEL = "quad"  # kernels.quad_derivative, kernels.quad_integrate
    state_dim = 12
    input_dim = 4
    input_names = ("Ω1 [rad/s]", "Ω2 [rad/s]", "Ω3 [rad/s]", "Ω4 [rad/s]")  # rotor speeds

    def __init__(self, params: QuadrotorParams | None = None, jit: bool | None = None) -> None:
        self.params = params if params is not None else QuadrotorParams()
        p = self.params
        self._inertia = p.inertia
        self._mix = mixer_matrix(p.L, p.b, p.d)
        self.jit = fast.resolve(jit)
        self._prm = np.array([p.m, p.g, p.kt, p.kr, p.ir, p.ix, p.iy, p.iz], np.float64)

    def initial_state(self, position: np.ndarray, velocity: np.ndarray) -> np.ndarray:
        """Level attitude, zero yaw and body rates, at the given NED positions/velocities."""
        pos = np.atleast_2d(np.asarray(position, float))
        vel = np.atleast_2d(np.asarray(velocity, float))
        return np.hstack([pos, vel, np.zeros((pos.shape[0], 6))])

    def forces(self, u: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Total thrust T (N,), body torques tau (N, 3) and Omega_r (N,) from rotor speeds u."""
        p = self.params
        f = p.b * u * u  # f_i = b Omega_i^2 (eq. (4))
        wrench = f @ self._mix.T  # eq. (7)
        omega_r = u[:, 0] - u[:, 1] + u[:, 2] - u[:, 3]  # eq. (6)
        return wrench[:, 3], wrench[:, 0:3], omega_r

    def _kernel_args(self, x: np.ndarray, u: np.ndarray, env: Environment) -> tuple | None:
        """(kernels module, kernel arguments) when ``jit`` and the kernels load, else None."""
        k = fast.kernels() if self.jit else None
        if k is None:
            return None
        n = x.shape[0]
        return k, (
            fast.rows(x, n, 12),
            fast.rows(u, n, 4),
            fast.rows(env.wind, n, 3),
            fast.rows(env.force, n, 3),
            self.params.b,
            self._mix,
            self._prm,
        )

    def derivative_numpy(self, x: np.ndarray, u: np.ndarray, env: Environment) -> np.ndarray:
        """dx/dt from eqs. (1) (translation) and (5) (rotation); u is used as given.

        The numpy reference (and the fallback without numba) of the compiled kernels.
        """
        p = self.params
        v = x[:, 3:6]
        eul = x[:, 6:9]
        w = x[:, 9:12]
        thrust, tau, omega_r = self.forces(u)
        phi, theta, psi = eul[:, 0], eul[:, 1], eul[:, 2]
        cf, sf = np.cos(phi), np.sin(phi)
        ct, st = np.cos(theta), np.sin(theta)
        cp, sp = np.cos(psi), np.sin(psi)
        out = np.empty_like(x)
        out[:, 0:3] = v
        # eq. (1): -J1 e3 T / m + g e3 - kt/m (v - wind) + F/m
        a_t = thrust / p.m
        out[:, 3:6] = (env.force - p.kt * (v - env.wind)) / p.m
        out[:, 3] -= (sp * sf + cp * cf * st) * a_t
        out[:, 4] -= (-cp * sf + sp * cf * st) * a_t
        out[:, 5] -= cf * ct * a_t - p.g
        # Euler kinematics (R2 of eq. (18))
        q_, r_ = w[:, 1], w[:, 2]
        out[:, 6] = w[:, 0] + (sf * q_ + cf * r_) * (st / ct)
        out[:, 7] = cf * q_ - sf * r_
        out[:, 8] = (sf * q_ + cf * r_) / ct
        # eq. (5); the gyroscopic term IR (nu2 x e3) Omega_r with nu2 x e3 = (q, -p, 0)
        wdot = tau - cross(w, w * self._inertia) - p.kr * w
        g_r = p.ir * omega_r
        wdot[:, 0] -= g_r * q_
        wdot[:, 1] += g_r * w[:, 0]
        out[:, 9:12] = wdot / self._inertia
        return out

    def saturate(self, u: np.ndarray) -> np.ndarray:
        """Rotor speeds clipped to [0, omega_max]."""
        return np.clip(u, 0.0, self.params.omega_max)

    def hover_input(self, n: int) -> np.ndarray:
        """All four rotors at the hover speed sqrt(m g / (4 b))."""
        return np.full((n, 4), self.params.hover_speed)

    def position(self, x: np.ndarray) -> np.ndarray:
        return x[:, 0:3]

    def velocity(self, x: np.ndarray) -> np.ndarray:
        return x[:, 3:6]

    def euler(self, x: np.ndarray) -> np.ndarray:
        return x[:, 6:9]

    def omega(self, x: np.ndarray) -> np.ndarray:
        return x[:, 9:12]
