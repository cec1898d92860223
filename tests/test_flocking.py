"""Each flocking term (paper eqs. 44-49) against hand-computed cases."""

import numpy as np
import pytest

from zfleet.agents import flocking
from zfleet.agents.spec import FlockingGains

pytestmark = pytest.mark.unit


def test_separation_inside_d0_pushes_away_with_eq45_gain():
    # one neighbour 1 m away along x, d0 = 2: xi = 1/1 - 1/2 = 0.5; k = 10 -> 5 along +x
    s = flocking.separation(np.zeros(3), np.array([[-1.0, 0, 0]]), k=10.0, d0=2.0)
    np.testing.assert_allclose(s, [5.0, 0, 0])


def test_separation_outside_d0_is_zero_and_averages_over_n():
    far = flocking.separation(np.zeros(3), np.array([[3.0, 0, 0]]), k=10.0, d0=2.0)
    np.testing.assert_allclose(far, 0.0)
    # two neighbours: one at 1 m (push 5 along -y), one far: n counts those within d0 -> 5
    s = flocking.separation(np.zeros(3), np.array([[0, 1.0, 0], [10.0, 0, 0]]), k=10.0, d0=2.0)
    np.testing.assert_allclose(s, [0, -5.0, 0])
    # two within d0: the mean of their pushes
    s = flocking.separation(np.zeros(3), np.array([[0, 1.0, 0], [0, -1.0, 0.0]]), k=10.0, d0=2.0)
    np.testing.assert_allclose(s, [0, 0, 0])


def test_separation_no_neighbours():
    np.testing.assert_allclose(flocking.separation(np.zeros(3), np.zeros((0, 3)), 10, 2), 0)


def test_alignment_is_mean_relative_velocity_eq46():
    a = flocking.alignment(np.array([1.0, 0, 0]), np.array([[2.0, 0, 0], [1.0, 2.0, 0]]))
    np.testing.assert_allclose(a, [0.5, 1.0, 0])


def test_cohesion_eq47():
    c = flocking.cohesion(np.array([1.0, 1.0, 0]), np.array([3.0, 0.0, 0]), kcoh=10.0)
    np.testing.assert_allclose(c, [20.0, -10.0, 0])


def test_obstacle_cylinder_ignores_z_and_uses_surface_distance():
    # cylinder at origin radius 1; agent at (2, 0, 7): surface distance 1, r0 = 3 -> xi = 2
    obs = np.array([[0.0, 0, 0, 1.0, 0]])
    s = flocking.obstacle_avoidance(np.array([2.0, 0, 7.0]), obs, ko=10.0, r0=3.0)
    np.testing.assert_allclose(s, [20.0, 0, 0])


def test_obstacle_sphere_uses_3d_direction_and_far_is_zero():
    obs = np.array([[0.0, 0, 0, 1.0, 1]])
    s = flocking.obstacle_avoidance(np.array([0.0, 0, 2.0]), obs, ko=1.0, r0=3.0)
    np.testing.assert_allclose(s, [0, 0, 2.0])
    far = flocking.obstacle_avoidance(np.array([0.0, 0, 5.0]), obs, ko=1.0, r0=3.0)
    np.testing.assert_allclose(far, 0.0)


def test_total_is_weighted_sum_eq49():
    g = FlockingGains(S=2.0, M=3.0, C=5.0, So=7.0, k=10, kcoh=10, ko=10, d0=2, r0=3)
    p, v, pd = np.zeros(3), np.array([0.5, 0, 0]), np.array([1.0, 0, 0])
    pj, vj = np.array([[0, 1.0, 0]]), np.array([[1.0, 0, 0]])
    obs = np.array([[-2.0, 0, 0, 0.5, 0]])
    expected = (
        2 * flocking.separation(p, pj, 10, 2)
        + 3 * flocking.alignment(v, vj)
        + 5 * flocking.cohesion(p, pd, 10)
        + 7 * flocking.obstacle_avoidance(p, obs, 10, 3)
    )
    np.testing.assert_allclose(flocking.total(g, p, v, pd, pj, vj, obs), expected)


@pytest.mark.parametrize("u_r", [[0.0, 0, 0], [1000.0, 0, 0], [3.0, -4.0, 0]])
def test_velocity_reference_caps_speed(u_r):
    g = FlockingGains(velocity_scale=0.02, max_speed=1.5)
    v = flocking.velocity_reference(g, np.array([0.5, 0, 0]), np.array(u_r))
    assert np.linalg.norm(v) <= 1.5 + 1e-12
    if u_r == [0.0, 0, 0]:
        np.testing.assert_allclose(v, [0.5, 0, 0])
