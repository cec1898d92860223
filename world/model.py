"""The interface every vehicle model of the world implements, batched over vehicles of a kind.

State and input are numpy arrays with one row per vehicle: ``x`` has shape (N, state_dim),
``u`` (N, input_dim). Frames: NED world frame (x north, y east, z down), as the paper's eq. (1)
(gravity along +z) and Fossen's eq. (9).
"""

from __future__ import annotations

import math
from typing import Protocol, runtime_checkable

import numpy as np


class Environment:
    """Per-vehicle exogenous inputs for one integration step (NED, SI units).

    ``wind`` (N, 3) is the air velocity for UAVs, ``current`` (N, 3) the water velocity for AUVs,
    ``force`` (N, 3) an extra external force (gusts). Models ignore what does not apply to them.
    """

    def __init__(self, n: int) -> None:
        self.wind = np.zeros((n, 3))
        self.current = np.zeros((n, 3))
        self.force = np.zeros((n, 3))


@runtime_checkable
class VehicleModel(Protocol):
    """A batch of vehicles of one kind integrated together."""

    kind: str
    state_dim: int
    input_dim: int

    def initial_state(self, position: np.ndarray, velocity: np.ndarray) -> np.ndarray:
        """(N, state_dim) state at rest attitude from (N, 3) positions and velocities."""
        ...

    def derivative(self, x: np.ndarray, u: np.ndarray, env: Environment) -> np.ndarray:
        """dx/dt for every vehicle, shape (N, state_dim)."""
        ...

    def saturate(self, u: np.ndarray) -> np.ndarray:
        """The input the actuators can really apply (limits per kind)."""
        ...

    def hover_input(self, n: int) -> np.ndarray:
        """(n, input_dim) input that holds a vehicle at rest (applied before the delay fills)."""
        ...

    def position(self, x: np.ndarray) -> np.ndarray:
        """(N, 3) NED positions."""
        ...

    def velocity(self, x: np.ndarray) -> np.ndarray:
        """(N, 3) NED velocities (Earth frame)."""
        ...

    def euler(self, x: np.ndarray) -> np.ndarray:
        """(N, 3) roll, pitch, yaw."""
        ...

    def omega(self, x: np.ndarray) -> np.ndarray:
        """(N, 3) body angular rates p, q, r."""
        ...


def rk4_step(
    model: VehicleModel, x: np.ndarray, u: np.ndarray, env: Environment, dt: float
) -> np.ndarray:
    """One classical Runge-Kutta 4 step with the input held constant (zero-order hold)."""
    k1 = model.derivative(x, u, env)
    k2 = model.derivative(x + 0.5 * dt * k1, u, env)
    k3 = model.derivative(x + 0.5 * dt * k2, u, env)
    k4 = model.derivative(x + dt * k3, u, env)
    return x + (dt / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)


def integrate(
    model: VehicleModel,
    x: np.ndarray,
    u: np.ndarray,
    env: Environment,
    duration: float,
    max_dt: float,
) -> np.ndarray:
    """Integrate over ``duration`` with RK4 sub-steps no longer than ``max_dt``.

    A model with an ``integrate_steps(x, u, env, steps, h)`` method (the compiled kernels of
    :mod:`zfleet.world.kernels`) runs all the sub-steps in one call; it returns None when its
    kernels are off, and the sub-steps then go through :func:`rk4_step` and ``derivative``.
    """
    steps = max(1, math.ceil(duration / max_dt - 1e-9))  # np.ceil's value, without numpy
    h = duration / steps
    fused = getattr(model, "integrate_steps", None)
    if fused is not None:
        out = fused(x, u, env, steps, h)
        if out is not None:
            return out
    for _ in range(steps):
        x = rk4_step(model, x, u, env, h)
    return x


class DoubleIntegrator:
    """Placeholder point-mass model: state (p, v), input the commanded acceleration (NED).

    p' = v, v' = g_u u + env.force / mass - c_d (v - flow): a 3-D double integrator with linear
    drag against the air/water, the stand-in that the paper's models replace. ``input_gain``
    g_u = m_nominal / m_true carries the plant's inertia uncertainty.
    """

    state_dim = 6
    input_dim = 3
    input_names = ("a_x [m/s²]", "a_y [m/s²]", "a_z [m/s²]")

    def __init__(
        self,
        kind: str,
        max_accel: float = 2.0,
        drag: float = 0.1,
        mass: float = 1.0,
        input_gain: float = 1.0,
    ) -> None:
        self.kind = kind
        self.input_gain = input_gain
        self.max_accel = max_accel
        self.drag = drag
        self.mass = mass

    def initial_state(self, position: np.ndarray, velocity: np.ndarray) -> np.ndarray:
        return np.hstack([np.asarray(position, float), np.asarray(velocity, float)])

    def derivative(self, x: np.ndarray, u: np.ndarray, env: Environment) -> np.ndarray:
        v = x[:, 3:6]
        flow = env.wind if self.kind == "uav" else env.current
        a = self.input_gain * u + env.force / self.mass - self.drag * (v - flow)
        return np.hstack([v, a])

    def integrate_steps(
        self, x: np.ndarray, u: np.ndarray, env: Environment, steps: int, h: float
    ) -> np.ndarray:
        """``steps`` :func:`rk4_step` s of ``h``, the very same floats: the input term
        ``g_u u + F / m`` of :meth:`derivative` is computed once instead of in each of the four
        stages of each step, and the stages write into one array instead of stacking two (a
        swarm world integrates ~100 point vehicles this way every tick)."""
        drive = self.input_gain * u + env.force / self.mass  # derivative()'s left-hand terms
        flow = env.wind if self.kind == "uav" else env.current
        drag = self.drag

        def f(y: np.ndarray) -> np.ndarray:
            v = y[:, 3:6]
            out = np.empty_like(y)
            out[:, 0:3] = v
            out[:, 3:6] = drive - drag * (v - flow)
            return out

        for _ in range(steps):
            k1 = f(x)
            k2 = f(x + 0.5 * h * k1)
            k3 = f(x + 0.5 * h * k2)
            k4 = f(x + h * k3)
            x = x + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        return x

    def saturate(self, u: np.ndarray) -> np.ndarray:
        norm = np.linalg.norm(u, axis=1, keepdims=True)
        scale = np.minimum(1.0, self.max_accel / np.maximum(norm, 1e-12))
        return u * scale

    def hover_input(self, n: int) -> np.ndarray:
        return np.zeros((n, 3))

    def position(self, x: np.ndarray) -> np.ndarray:
        return x[:, 0:3]

    def velocity(self, x: np.ndarray) -> np.ndarray:
        return x[:, 3:6]

    def euler(self, x: np.ndarray) -> np.ndarray:
        return np.zeros((x.shape[0], 3))

    def omega(self, x: np.ndarray) -> np.ndarray:
        return np.zeros((x.shape[0], 3))
