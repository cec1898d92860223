"""PID position law with anti-windup: the third option beside the PD baseline and L1."""

from __future__ import annotations

import numpy as np

from zfleet.agents.control import Reference
from zfleet.middleware.fleet.messages import VehicleState


class PIDLaw:
    """a = a_ref + kp e_p + kd e_v + ki int(e), per NED axis, a PositionLaw.

    ``integrate`` names the error e the integrator sees: ``"position"`` (e = e_p, the textbook
    PID on a position reference) or ``"velocity"`` (e = e_v): the agents give a velocity field
    (``Reference.position`` = the measured position, so e_p = 0), and a PID integrating e_p there
    would only ever integrate its anti-windup excess and keep the residue as a bias (measured:
    formation RMS 0.475 m vs 0.068 m for the PD).

    Anti-windup, both: back-calculation (``applied`` feeds the saturation excess
    ``achieved - desired`` back into the integrator with gain ``k_aw``) and a clamp of the
    integral contribution ``|ki int(e_p)| <= i_limit`` per axis.
    """

    def __init__(
        self,
        kp: float = 1.0,
        kd: float = 2.0,
        ki: float = 0.4,
        i_limit: float = 2.0,
        k_aw: float = 1.0,
        integrate: str = "position",
    ) -> None:
        if integrate not in ("position", "velocity"):
            raise ValueError(f"PIDLaw.integrate: 'position' or 'velocity', got {integrate!r}")
        self.integrate = integrate
        if min(kp, kd, ki, i_limit) <= 0.0 or k_aw < 0.0:
            raise ValueError(
                f"PIDLaw: gains must be > 0 (k_aw >= 0), got kp={kp} kd={kd} "
                f"ki={ki} i_limit={i_limit} k_aw={k_aw}"
            )
        self.kp = kp
        self.kd = kd
        self.ki = ki
        self.i_limit = i_limit
        self.k_aw = k_aw
        self.integral = np.zeros(3)
        self._desired = np.zeros(3)
        self._dt = 0.0
        self._saturated = False

    def reset(self, state: VehicleState) -> None:
        self.integral = np.zeros(3)
        self._desired = np.zeros(3)
        self._dt = 0.0
        self._saturated = False

    def accel(self, state: VehicleState, ref: Reference, dt: float) -> np.ndarray:
        e_p = np.asarray(ref.position, float) - np.asarray(state.position, float)
        e_v = np.asarray(ref.velocity, float) - np.asarray(state.velocity, float)
        self.integral = self.integral + dt * (e_p if self.integrate == "position" else e_v)
        lim = self.i_limit / self.ki
        self.integral = np.clip(self.integral, -lim, lim)
        self._dt = dt
        self._desired = (
            np.asarray(ref.acceleration, float)
            + self.kp * e_p
            + self.kd * e_v
            + self.ki * self.integral
        )
        return self._desired

    def applied(self, accel: np.ndarray) -> None:
        excess = np.asarray(accel, float) - self._desired
        self._saturated = bool(np.any(np.abs(excess) > 1e-9))
        if self.k_aw > 0.0:
            self.integral = self.integral + self._dt * self.k_aw * excess / self.ki
            lim = self.i_limit / self.ki
            self.integral = np.clip(self.integral, -lim, lim)

    def diagnostics(self) -> dict[str, float]:
        return {
            "pid_integral_norm": float(np.linalg.norm(self.ki * self.integral)),
            "pid_saturated": float(self._saturated),
        }
