"""The controller interface: a reference in, an actuator command for the vehicle model out.

A :class:`Reference` comes from guidance / flocking; a :class:`Controller` turns the measured
:class:`~zfleet.middleware.messages.VehicleState` and the reference into the input vector ``u``
that the world's model of that kind expects (acceleration for the point model, rotor speeds for
the quadrotor, generalized forces for the AUV). L1 and the baselines implement the same interface.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from zfleet.middleware.messages import VehicleState


@dataclass
class Reference:
    """Desired motion of the vehicle at this tick (NED, SI)."""

    position: np.ndarray
    velocity: np.ndarray = field(default_factory=lambda: np.zeros(3))
    acceleration: np.ndarray = field(default_factory=lambda: np.zeros(3))
    yaw: float = 0.0


class Controller(Protocol):
    """Local controller of one vehicle, called once per control tick."""

    def reset(self, state: VehicleState) -> None:
        """(Re-)initialise internal state from a measured state (start, or restart)."""
        ...

    def command(self, state: VehicleState, ref: Reference, dt: float) -> np.ndarray:
        """The actuator input for this tick, shape (input_dim,)."""
        ...

    def diagnostics(self) -> dict[str, float]:
        """Internal values worth logging (adaptive estimates, saturation), may be empty."""
        ...


class PointTracker:
    """PD tracking for the point-mass placeholder model: a = a_ref + kp e_p + kd e_v (clipped)."""

    def __init__(self, kp: float = 1.0, kd: float = 2.0, max_accel: float = 2.0) -> None:
        self.kp = kp
        self.kd = kd
        self.max_accel = max_accel

    def reset(self, state: VehicleState) -> None:
        return None

    def command(self, state: VehicleState, ref: Reference, dt: float) -> np.ndarray:
        p = np.asarray(state.position)
        v = np.asarray(state.velocity)
        a = ref.acceleration + self.kp * (ref.position - p) + self.kd * (ref.velocity - v)
        n = float(np.linalg.norm(a))
        if n > self.max_accel:
            a = a * (self.max_accel / n)
        return a

    def diagnostics(self) -> dict[str, float]:
        return {}
