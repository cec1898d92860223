"""The controller interface: a reference in, an actuator command for the vehicle model out.

Control is a cascade of two parts:

* a :class:`PositionLaw` (PD baseline, PID, L1 adaptive, ...) turns the measured state and the
  :class:`Reference` into a desired Earth-frame (NED) acceleration;
* an :class:`Allocator` (the vehicle's outer loop) turns that acceleration and a yaw into the
  input vector ``u`` that the world's model of that kind expects: acceleration for the point
  model, rotor speeds for the quadrotor, generalized forces for the AUV.

:class:`Cascade` joins them and is what the agent calls once per tick.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from zfleet.middleware.fleet.messages import VehicleState


@dataclass
class Reference:
    """Desired motion of the vehicle at this tick (NED, SI)."""

    position: np.ndarray
    velocity: np.ndarray = field(default_factory=lambda: np.zeros(3))
    acceleration: np.ndarray = field(default_factory=lambda: np.zeros(3))
    yaw: float = 0.0


class PositionLaw(Protocol):
    """Translational control law: desired NED acceleration from state and reference."""

    def reset(self, state: VehicleState) -> None:
        """(Re-)initialise internal state from a measured state (start, or restart)."""
        ...

    def accel(self, state: VehicleState, ref: Reference, dt: float) -> np.ndarray:
        """Desired acceleration, shape (3,)."""
        ...

    def applied(self, accel: np.ndarray) -> None:
        """Told the acceleration the allocator really commanded (after saturation)."""
        ...

    def diagnostics(self) -> dict[str, float]:
        """Internal values worth logging (adaptive estimates, saturation), may be empty."""
        ...


class Allocator(Protocol):
    """Vehicle outer loop: desired acceleration + yaw -> actuator input of the world's model."""

    input_dim: int

    def reset(self, state: VehicleState) -> None: ...

    def allocate(
        self, state: VehicleState, accel: np.ndarray, yaw: float, dt: float
    ) -> tuple[np.ndarray, np.ndarray]:
        """Return (u, achieved_accel): the input and the acceleration it is meant to produce."""
        ...


class RealisingAllocator(Allocator, Protocol):
    """An allocator that can say what acceleration an input produces at a measured state."""

    def realised(self, state: VehicleState, u: np.ndarray) -> np.ndarray:
        """Nominal NED acceleration that input ``u`` produces at ``state``."""
        ...


def _row(v: object) -> Sequence[float]:
    """A 3-vector (array, tuple, list) as a sequence of Python numbers."""
    if type(v) is np.ndarray:
        out: list[float] = v.tolist()
        return out
    return v  # type: ignore[return-value]


def clip_norm(v: np.ndarray, limit: float) -> np.ndarray:
    """``v`` scaled down so that its Euclidean norm is at most ``limit``."""
    n = float(np.linalg.norm(v))
    return v if n <= limit or n == 0.0 else v * (limit / n)


class PDLaw:
    """Baseline law: a = a_ref + kp (p_ref - p) + kd (v_ref - v)."""

    def __init__(self, kp: float = 1.0, kd: float = 2.0) -> None:
        self.kp = kp
        self.kd = kd

    def reset(self, state: VehicleState) -> None:
        return None

    def accel(self, state: VehicleState, ref: Reference, dt: float) -> np.ndarray:
        # on floats: per component the same operations, in the same order, as the array
        # expression a_ref + kp (p_ref - p) + kd (v_ref - v), so the same bits (elementwise
        # IEEE arithmetic), without seven numpy calls on 3-vectors
        p, v = state.position, state.velocity
        rp, rv, ra = _row(ref.position), _row(ref.velocity), _row(ref.acceleration)
        kp, kd = self.kp, self.kd
        return np.array(
            [
                ra[0] + kp * (rp[0] - p[0]) + kd * (rv[0] - v[0]),
                ra[1] + kp * (rp[1] - p[1]) + kd * (rv[1] - v[1]),
                ra[2] + kp * (rp[2] - p[2]) + kd * (rv[2] - v[2]),
            ],
            float,
        )

    def applied(self, accel: np.ndarray) -> None:
        return None

    def diagnostics(self) -> dict[str, float]:
        return {}


class PointAllocator:
    """Outer loop of the point-mass placeholder: the input is the acceleration, clipped."""

    input_dim = 3

    def __init__(self, max_accel: float = 2.0) -> None:
        self.max_accel = max_accel

    def reset(self, state: VehicleState) -> None:
        return None

    def allocate(
        self, state: VehicleState, accel: np.ndarray, yaw: float, dt: float
    ) -> tuple[np.ndarray, np.ndarray]:
        a = clip_norm(np.asarray(accel, float), self.max_accel)
        return a, a


class Cascade:
    """Position law followed by the vehicle's allocator: what an agent runs each tick.

    With ``delay_steps`` (the actuator delay in ticks) the cascade keeps the inputs it issued;
    if the law takes a realised acceleration (``law.realised``, the L1 law) and the allocator
    can compute one (``allocator.realised``), every tick it tells the law the acceleration that
    the input the plant applied over the last period (issued ``delay_steps`` ticks before it)
    produced at the measured states, averaged over the period's two ends.
    """

    def __init__(self, law: PositionLaw, allocator: Allocator, delay_steps: int = 0) -> None:
        self.law = law
        self.allocator = allocator
        self._inputs: deque[np.ndarray] = deque(maxlen=max(0, delay_steps) + 1)
        self._prev: VehicleState | None = None
        self._observe = getattr(law, "realised", None)
        self._realise = getattr(allocator, "realised", None)

    def reset(self, state: VehicleState) -> None:
        self.law.reset(state)
        self.allocator.reset(state)
        self._inputs.clear()
        self._prev = None

    def command(self, state: VehicleState, ref: Reference, dt: float) -> np.ndarray:
        if (
            self._observe is not None
            and self._realise is not None
            and self._prev is not None
            and len(self._inputs) == self._inputs.maxlen
        ):
            applied = self._inputs[0]
            a_end = self._realise(state, applied)
            self._observe(0.5 * (self._realise(self._prev, applied) + a_end))
        a = self.law.accel(state, ref, dt)
        u, achieved = self.allocator.allocate(state, a, ref.yaw, dt)
        self.law.applied(achieved)
        self._inputs.append(np.asarray(u, float))
        self._prev = state
        return u

    def diagnostics(self) -> dict[str, float]:
        return self.law.diagnostics()
