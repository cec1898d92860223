"""Ground-truth metrics against hand-computed cases."""

import numpy as np

from zfleet.world import metrics as m

SQUARE = np.array([[0.0, 0], [4, 0], [4, 4], [0, 4]])


def test_hull_distance_inside_is_zero_outside_is_euclidean():
    pts = np.array([[2.0, 2], [6, 2], [7, 8], [2, -1], [4, 4]])
    np.testing.assert_allclose(m.hull_distance(pts, SQUARE), [0, 2, 5, 1, 0])


def test_hull_distance_degenerate_hulls():
    np.testing.assert_allclose(m.hull_distance(np.array([[3.0, 4]]), np.array([[0.0, 0]])), [5])
    seg = np.array([[0.0, 0], [2, 0], [4, 0]])  # collinear: the segment 0..4
    np.testing.assert_allclose(m.hull_distance(np.array([[2.0, 3], [6, 0]]), seg), [3, 2])


def test_formation_errors_use_only_the_chosen_axes():
    p = np.array([[1.0, 0, 10], [0, 3, -5]])
    d = np.array([[0.0, 0, 0], [4, 0, 0]])
    np.testing.assert_allclose(m.formation_errors(p, d, (0, 1)), [1, 5])
    assert m.rms(np.array([3.0, 4.0])) == np.sqrt(12.5)


def test_pairwise_min_distance_and_close_pairs():
    p = np.array([[0.0, 0, 0], [3, 4, 0], [0, 0.2, 0]])
    assert np.isclose(m.pairwise_min_distance(p), 0.2)
    assert m.close_pairs(p, 0.5) == {(0, 2)}
    assert m.pairwise_min_distance(p[:1]) == float("inf")


def test_obstacle_clearance_cylinder_and_sphere():
    obs = np.array([[0.0, 0, 0, 1, m.CYLINDER], [10, 0, 0, 2, m.SPHERE]])
    p = np.array([[3.0, 0, 50], [10, 0, 5]])
    c = m.obstacle_clearance(p, obs)
    np.testing.assert_allclose(c, [[2, np.hypot(7, 50) - 2], [9, 3]])


def test_settling_index():
    e = np.array([5, 3, 0.4, 0.6, 0.3, 0.2, 0.1])
    assert m.settling_index(e, 0.5) == 4
    assert m.settling_index(np.array([0.1, 0.2]), 0.5) == 0
    assert m.settling_index(np.array([0.1, 0.9]), 0.5) is None


def test_tracking_rms_after_settling_per_agent_and_pooled():
    from zfleet.world.recorder import tracking_rms

    rows = {"a": {"tracking_ms": [100.0, 4.0, 4.0]}, "b": {"tracking_ms": [9.0, 1.0, 1.0]},
            "c": {"law": "baseline"}}
    pooled = tracking_rms(rows, start_s=1.2)  # seconds 1 and 2 only
    assert rows["a"]["tracking_rms_m"] == 2.0 and rows["b"]["tracking_rms_m"] == 1.0
    assert "tracking_ms" not in rows["a"] and "tracking_rms_m" not in rows["c"]
    assert pooled == np.sqrt((4 + 4 + 1 + 1) / 4)
    assert tracking_rms({"c": {}}, 0.0) is None
