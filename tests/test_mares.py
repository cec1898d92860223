"""Physics checks of the MARES AUV plant (paper eqs. (9)-(18))."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from zfleet.middleware.models.vehicles import MaresParams, restoring, rotation_zyx
from zfleet.world.mares import (
    Mares,
    coriolis_force,
    coriolis_matrix,
    kinematics_matrix,
    kinematics_matrix_dot,
)
from zfleet.world.model import Environment, integrate

pytestmark = pytest.mark.unit

RNG = np.random.default_rng(7)


def test_mass_matrix_symmetric_positive_definite():
    m = Mares()
    assert np.allclose(m.mass, m.mass.T)
    assert np.allclose(m.m_a, m.m_a.T)
    assert np.linalg.eigvalsh(m.mass).min() > 0.1
    assert np.isclose(m.mass[1, 1], 32.0 + 42.8) and np.isclose(m.mass[3, 3], 0.155 + 8.61e-3)


def test_coriolis_skew_symmetric_and_matches_force_form():
    m = Mares()
    nu = RNG.normal(size=(5, 6))
    for mass in (m.m_rb, m.m_a, m.mass):
        c = coriolis_matrix(mass, nu)
        assert np.allclose(c, -np.swapaxes(c, 1, 2))
        cn = np.einsum("nij,nj->ni", c, nu)
        assert np.allclose(cn, coriolis_force(mass, nu))
        assert np.allclose(np.einsum("ni,ni->n", nu, cn), 0.0, atol=1e-9)


def test_damping_dissipative():
    m = Mares(MaresParams(d_lin=(1, 2, 3, 0.1, 0.2, 0.3)))
    nu = RNG.normal(size=(20, 6))
    assert np.all(np.einsum("ni,ni->n", nu, m.damping(nu)) >= 0.0)


def test_derivative_matches_matrix_form_with_current():
    p = MaresParams(rho=1100.0, r_b=(0.01, 0.02, -0.03), d_lin=(1, 2, 3, 4, 5, 6))
    m = Mares(p)
    x = RNG.normal(size=(3, 12)) * 0.5
    env = Environment(3)
    env.current[:] = RNG.normal(size=(3, 3))
    env.force[:] = RNG.normal(size=(3, 3))
    eta, nu = x[:, :6], x[:, 6:]
    rot = rotation_zyx(eta[:, 3:])
    v_c = np.einsum("nji,nj->ni", rot, env.current)
    nu_r = nu.copy()
    nu_r[:, :3] -= v_c
    nuc_dot = np.zeros_like(nu)
    nuc_dot[:, :3] = -np.cross(nu[:, 3:], v_c)
    f_ext = np.zeros_like(nu)
    f_ext[:, :3] = np.einsum("nji,nj->ni", rot, env.force)
    ref = (
        np.einsum("nij,nj->ni", coriolis_matrix(m.m_rb, nu), nu)
        + np.einsum("nij,nj->ni", coriolis_matrix(m.m_a, nu_r), nu_r)
        + (np.asarray(p.d_quad) * np.abs(nu_r) + np.asarray(p.d_lin)) * nu_r
        + restoring(p, eta[:, 3:])
        - nuc_dot @ m.m_a.T
        - f_ext
    )
    assert np.allclose(m.generalized_forces(x, env), ref)


def test_kinetic_energy_non_increasing_unforced():
    m = Mares(replace(MaresParams(), r_g=(0.0, 0.0, 0.0)))  # neutral, W = B at the same point
    x = m.initial_state(np.zeros((2, 3)), np.zeros((2, 3)))
    x[:, 6:] = RNG.normal(size=(2, 6)) * 0.5
    env = Environment(2)
    e = [m.kinetic_energy(x)]
    for _ in range(20):
        x = integrate(m, x, np.zeros((2, 6)), env, 0.1, 0.002)
        e.append(m.kinetic_energy(x))
    e = np.array(e)
    assert np.all(np.diff(e, axis=0) <= 1e-9)
    assert np.all(e[-1] < e[0])


def test_neutral_buoyancy_at_rest_stays_at_rest():
    m = Mares()
    assert np.isclose(m.params.buoyancy, m.params.weight)
    x = m.initial_state(np.array([[1.0, 2.0, 5.0]]), np.zeros((1, 3)))
    assert np.allclose(m.derivative(x, m.hover_input(1), Environment(1)), 0.0, atol=1e-12)
    x1 = integrate(m, x, m.hover_input(1), Environment(1), 2.0, 0.002)
    assert np.allclose(x1, x, atol=1e-12)


def test_positive_buoyancy_rises():
    m = Mares(replace(MaresParams(), rho=1025.0 * 1.1))
    x = m.initial_state(np.array([[0.0, 0.0, 5.0]]), np.zeros((1, 3)))
    d = m.derivative(x, np.zeros((1, 6)), Environment(1))
    assert d[0, 8] < 0.0  # w' < 0: up in NED


def test_righting_moment_restores_roll_and_pitch():
    m = Mares()
    x = m.initial_state(np.zeros((1, 3)), np.zeros((1, 3)))
    x[0, 3] = 0.3
    x[0, 4] = -0.2
    d = m.derivative(x, np.zeros((1, 6)), Environment(1))
    assert d[0, 9] < 0.0 and d[0, 10] > 0.0
    x1 = integrate(m, x, np.zeros((1, 6)), Environment(1), 1.0, 0.002)
    assert abs(x1[0, 3]) <= 0.3 + 1e-9  # oscillates about level, does not capsize


def test_current_drags_vehicle_along():
    m = Mares()
    x = m.initial_state(np.zeros((1, 3)), np.zeros((1, 3)))
    env = Environment(1)
    env.current[:] = [0.5, 0.0, 0.0]
    d = m.derivative(x, np.zeros((1, 6)), env)
    assert d[0, 6] > 0.0  # relative flow pushes the vehicle north


def test_velocity_is_earth_frame_and_kinematics():
    m = Mares()
    x = RNG.normal(size=(4, 12)) * 0.4
    rot = rotation_zyx(x[:, 3:6])
    assert np.allclose(m.velocity(x), np.einsum("nij,nj->ni", rot, x[:, 6:9]))
    d = m.derivative(x, np.zeros((4, 6)), Environment(4))
    assert np.allclose(d[:, :6], np.einsum("nij,nj->ni", kinematics_matrix(x[:, 3:6]), x[:, 6:]))


def test_earth_frame_equation_17():
    m = Mares()
    eta = RNG.normal(size=(3, 6)) * 0.3
    nu = RNG.normal(size=(3, 6))
    tau = RNG.normal(size=(3, 6))
    m_e, c_e, d_e, g_e = m.earth_frame(eta, nu)
    assert np.allclose(m_e, np.swapaxes(m_e, 1, 2))
    xd = m.derivative(np.hstack([eta, nu]), tau, Environment(3))
    j = kinematics_matrix(eta[:, 3:])
    jd = kinematics_matrix_dot(eta[:, 3:], nu)
    eta_d = np.einsum("nij,nj->ni", j, nu)
    eta_dd = np.einsum("nij,nj->ni", j, xd[:, 6:]) + np.einsum("nij,nj->ni", jd, nu)
    lhs = np.einsum("nij,nj->ni", m_e, eta_dd) + np.einsum("nij,nj->ni", c_e + d_e, eta_d) + g_e
    rhs = np.einsum("nji,nj->ni", np.linalg.inv(j), tau)
    assert np.allclose(lhs, rhs)
    # J' against a finite difference
    h = 1e-6
    num = (kinematics_matrix(eta[:, 3:] + h * eta_d[:, 3:]) - j) / h
    assert np.allclose(num, jd, atol=1e-4)


def test_saturation_and_batch():
    m = Mares()
    lim = np.asarray(m.params.tau_max)
    assert np.allclose(m.saturate(np.full((1, 6), 1e3)), lim)
    x = RNG.normal(size=(3, 12)) * 0.3
    u = RNG.normal(size=(3, 6)) * 5
    env = Environment(3)
    env.current[:] = RNG.normal(size=(3, 3)) * 0.3
    xb = integrate(m, x, u, env, 0.05, 0.002)
    for i in range(3):
        e1 = Environment(1)
        e1.current[:] = env.current[i]
        xi = integrate(m, x[i : i + 1], u[i : i + 1], e1, 0.05, 0.002)
        assert np.allclose(xb[i], xi[0], atol=1e-12)
