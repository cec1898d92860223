"""Physics checks of the quadrotor plant (paper eqs. (1)-(8))."""

from __future__ import annotations

import numpy as np
import pytest

from zfleet.middleware.models.vehicles import QuadrotorParams, rotation_zyx
from zfleet.world.model import Environment, integrate
from zfleet.world.quadrotor import Quadrotor

pytestmark = pytest.mark.unit


def _rest(n=1):
    q = Quadrotor()
    return q, q.initial_state(np.zeros((n, 3)), np.zeros((n, 3)))


def test_hover_input_holds_at_rest():
    q, x = _rest(3)
    u = q.hover_input(3)
    assert np.allclose(q.derivative(x, u, Environment(3)), 0.0, atol=1e-12)
    assert 150.0 < u[0, 0] < 300.0  # a few hundred rad/s
    x1 = integrate(q, x, u, Environment(3), 2.0, 0.002)
    assert np.allclose(x1, x, atol=1e-9)


def test_free_fall_is_g():
    q, x = _rest()
    d = q.derivative(x, np.zeros((1, 4)), Environment(1))
    assert np.allclose(d[0, 3:6], [0.0, 0.0, q.params.g])
    assert np.allclose(d[0, 9:12], 0.0)


def test_mixer_torque_signs():
    q, x = _rest()
    h = q.params.hover_speed
    env = Environment(1)
    # left rotor (4) faster than right (2): roll right, p' > 0
    d = q.derivative(x, np.array([[h, h - 10, h, h + 10]]), env)
    assert d[0, 9] > 0 and abs(d[0, 10]) < 1e-12
    # front rotor (1) faster than back (3): nose up, q' > 0
    d = q.derivative(x, np.array([[h + 10, h, h - 10, h]]), env)
    assert d[0, 10] > 0 and abs(d[0, 9]) < 1e-12
    # rotors 2, 4 faster than 1, 3: yaw torque d (O2^2 + O4^2 - O1^2 - O3^2) > 0
    u = np.array([[h - 10, h + 10, h - 10, h + 10]])
    d = q.derivative(x, u, env)
    p = q.params
    tau_r = p.d * (u[0, 1] ** 2 + u[0, 3] ** 2 - u[0, 0] ** 2 - u[0, 2] ** 2)
    assert np.isclose(d[0, 11], tau_r / p.iz)
    assert abs(d[0, 9]) < 1e-12 and abs(d[0, 10]) < 1e-12


def test_tilted_thrust_accelerates_forward():
    """Pitch up (theta > 0) in NED tilts the thrust backwards: a_x < 0; roll right: a_y > 0."""
    q, x = _rest()
    u = q.hover_input(1)
    x[0, 7] = 0.1
    assert q.derivative(x, u, Environment(1))[0, 3] < 0
    x[0, 7], x[0, 6] = 0.0, 0.1
    assert q.derivative(x, u, Environment(1))[0, 4] > 0


def test_gyroscopic_term():
    q, x = _rest()
    p = q.params
    u = np.array([[210.0, 200.0, 210.0, 200.0]])  # Omega_r = 20
    x[0, 9] = 1.0  # roll rate p
    d = q.derivative(x, u, Environment(1))
    # q' gets +IR p Omega_r / Iy (from -IR (nu2 x e3) Omega_r, nu2 x e3 = (q, -p, 0))
    assert np.isclose(d[0, 10], p.ir * 1.0 * 20.0 / p.iy)


def test_drag_decays_energy_and_wind_pushes():
    q, x = _rest()
    x[0, 3:6] = [2.0, -1.0, 0.5]
    x[0, 9:12] = [1.0, -0.5, 0.3]
    u = q.hover_input(1)
    env = Environment(1)
    e0 = np.sum(x[0, 3:6] ** 2)
    x1 = integrate(q, x, u, env, 1.0, 0.002)
    assert np.sum(x1[0, 9:12] ** 2) < 0.01 * np.sum(x[0, 9:12] ** 2)  # kr damping
    still = q.initial_state(np.zeros((1, 3)), np.zeros((1, 3)))
    env.wind[:] = [3.0, 0.0, 0.0]
    d = q.derivative(still, u, env)
    assert np.isclose(d[0, 3], q.params.kt * 3.0 / q.params.m)
    # translational kinetic energy decays (no wind, level, hover thrust)
    x2 = x.copy()
    x2[0, 9:12] = 0.0
    x3 = integrate(q, x2, u, Environment(1), 1.0, 0.002)
    assert np.sum(x3[0, 3:6] ** 2) < 0.1 * e0


def test_saturation_and_rotation():
    q = Quadrotor(QuadrotorParams(omega_max=250.0))
    assert np.allclose(q.saturate(np.array([[-5.0, 100.0, 400.0, 250.0]])), [[0, 100, 250, 250]])
    r = rotation_zyx(np.random.default_rng(0).normal(size=(5, 3)))
    assert np.allclose(r @ np.swapaxes(r, 1, 2), np.eye(3))  # J1^-1 = J1^T (eq. (3))


def test_batch_equals_one_by_one():
    rng = np.random.default_rng(1)
    q = Quadrotor()
    x = q.initial_state(rng.normal(size=(4, 3)), rng.normal(size=(4, 3)))
    x[:, 6:12] = rng.normal(size=(4, 6)) * 0.2
    u = q.hover_input(4) + rng.normal(size=(4, 4)) * 5
    env = Environment(4)
    env.wind[:] = rng.normal(size=(4, 3))
    env.force[:] = rng.normal(size=(4, 3)) * 0.1
    xb = integrate(q, x, u, env, 0.05, 0.002)
    for i in range(4):
        e1 = Environment(1)
        e1.wind[:], e1.force[:] = env.wind[i], env.force[i]
        xi = integrate(q, x[i : i + 1], u[i : i + 1], e1, 0.05, 0.002)
        assert np.allclose(xb[i], xi[0], atol=1e-12)
