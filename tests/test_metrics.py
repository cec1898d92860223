"""Ground-truth metrics against hand-computed cases."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from zfleet.middleware.models.hull import hull_distance
from zfleet.world import metrics as m

pytestmark = pytest.mark.unit

SQUARE = np.array([[0.0, 0], [4, 0], [4, 4], [0, 4]])


def test_hull_distance_inside_is_zero_outside_is_euclidean():
    pts = np.array([[2.0, 2], [6, 2], [7, 8], [2, -1], [4, 4]])
    np.testing.assert_allclose(hull_distance(pts, SQUARE), [0, 2, 5, 1, 0])


def test_hull_distance_degenerate_hulls():
    np.testing.assert_allclose(hull_distance(np.array([[3.0, 4]]), np.array([[0.0, 0]])), [5])
    seg = np.array([[0.0, 0], [2, 0], [4, 0]])  # collinear: the segment 0..4
    np.testing.assert_allclose(hull_distance(np.array([[2.0, 3], [6, 0]]), seg), [3, 2])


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

    tracking = {"a": [100.0, 4.0, 4.0], "b": [9.0, 1.0, 1.0]}
    rows: dict = {"c": {"law": "baseline"}}
    pooled = tracking_rms(tracking, 1.2, rows, "tracking_rms_m")  # seconds 1 and 2 only
    assert rows["a"]["tracking_rms_m"] == 2.0 and rows["b"]["tracking_rms_m"] == 1.0
    assert "tracking_rms_m" not in rows["c"]
    assert pooled == np.sqrt((4 + 4 + 1 + 1) / 4)
    assert tracking_rms({}, 0.0, {}, "x") is None
    # past the end: the last second counts, unless strict (the window started after the run)
    assert tracking_rms({"a": [4.0]}, 5.0, rows, "late") == 2.0
    assert tracking_rms({"a": [4.0]}, 5.0, rows, "late", strict=True) is None
    assert rows["a"]["late"] is None


def test_window_mask_counts_the_tick_at_the_start():
    t = np.cumsum(np.full(300, 0.01))  # a clock summed tick by tick: t[9] = 0.09999999999999999
    assert t[9] < 0.1
    assert m.window_mask(t, 0.1).sum() == 291 and m.window_mask(t, 0.0).all()
    assert not m.window_mask(t, 3.5).any()


def _recorder(window_start: float, task: str = "formation"):
    from zfleet.world.recorder import Recorder
    from zfleet.world.spec import MetricsSpec, WorldSpec, WorldVehicle

    vs = (
        WorldVehicle(id="uav1", kind="uav", role="leader", start=(0.0, 0.0, -10.0), cruise_z=-10.0),
        WorldVehicle(
            id="auv1",
            kind="auv",
            role="follower",
            start=(0.0, 0.0, 5.0),
            leaders=("uav1",),
            offset=(2.0, 0.0, 15.0),
            cruise_z=5.0,
        ),
        WorldVehicle(
            id="auv2",
            kind="auv",
            role="follower",
            start=(0.0, 0.0, 5.0),
            leaders=("uav1",),
            offset=(-2.0, 0.0, 15.0),
            cruise_z=5.0,
        ),
    )
    spec = WorldSpec(
        name="w",
        task=task,
        vehicles=vs,
        metrics=MetricsSpec(window_start=window_start, settle_threshold_m=0.5),
    )
    return Recorder(spec, np.zeros((0, 5)))


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**31), w0=st.floats(0.0, 2.5), n=st.integers(5, 80))
def test_window_metrics_equal_a_hand_computation(seed, w0, n):
    """formation_rms_window_m, per-agent rms_error_window_m and z_rms_window_m over
    t >= window_start, computed here from the positions by their definitions."""
    rng = np.random.default_rng(seed)
    rec = _recorder(w0)
    dt = 0.05
    ex, ez = rng.normal(0, 1.0, (n, 2, 2)), rng.normal(0, 0.3, (n, 3))
    rows = []
    for k in range(n):
        lead = np.array([0.3 * k, 0.1 * k, -10.0 + ez[k, 0]])
        f1 = lead + [2.0, 0, 15.0] + [ex[k, 0, 0], ex[k, 0, 1], 0.0]
        f2 = lead + [-2.0, 0, 15.0] + [ex[k, 1, 0], ex[k, 1, 1], 0.0]
        f1[2], f2[2] = 5.0 + ez[k, 1], 5.0 + ez[k, 2]
        p = np.array([lead, f1, f2])
        rows.append(p)
        rec.record(k * dt, p, np.zeros((3, 3)), np.zeros((3, 3)))
    summary = rec.summary(rec.arrays())
    t = np.arange(n) * dt
    win = [k for k in range(n) if t[k] >= w0 - 1e-9]
    assert summary["window_start_s"] == w0
    if not win:
        assert summary["formation_rms_window_m"] is None
        assert summary["z_rms_window_m"] is None
        return
    sq = [ex[k, j, 0] ** 2 + ex[k, j, 1] ** 2 for k in win for j in (0, 1)]
    assert np.isclose(summary["formation_rms_window_m"], np.sqrt(np.mean(sq)))
    for j, aid in enumerate(("auv1", "auv2")):
        own = [ex[k, j, 0] ** 2 + ex[k, j, 1] ** 2 for k in win]
        assert np.isclose(summary["per_agent"][aid]["rms_error_window_m"], np.sqrt(np.mean(own)))
    dz = [ez[k, i] ** 2 for k in win for i in range(3)]
    assert np.isclose(summary["z_rms_window_m"], np.sqrt(np.mean(dz)))
    assert summary["containment_error_max_window_m"] is None  # formation task


def test_settled_means_inside_the_band_until_the_end():
    """An error that dips into the band and leaves it again has not settled then."""
    rec = _recorder(0.0)
    errors = [3.0, 0.2, 0.2, 0.9, 0.3, 0.1, 0.1]  # dips at k=1, settles at k=4
    for k, e in enumerate(errors):
        p = np.array([[0.0, 0, -10], [2.0 + e, 0, 5], [-2.0 - e, 0, 5]])
        rec.record(k * 1.0, p, np.zeros((3, 3)), np.zeros((3, 3)))
    summary = rec.summary(rec.arrays())
    assert summary["settled"] is True and summary["settling_time_s"] == 4.0
    assert summary["settle_threshold_m"] == 0.5


def _min_norm_matrix(positions: np.ndarray) -> float:
    """The definition: the smallest off-diagonal entry of the full norm matrix."""
    d = np.linalg.norm(positions[:, None, :] - positions[None, :, :], axis=-1)
    d[np.diag_indices(len(positions))] = np.inf
    return float(d.min())


@settings(max_examples=300, deadline=None)
@given(
    n=st.integers(2, 40),
    scale=st.floats(1e-6, 1e4),
    near=st.floats(0.0, 1e-6),
    seed=st.integers(0, 2**31),
)
def test_pairwise_min_distance_is_bit_identical_to_the_norm_matrix(n, scale, near, seed):
    """The per-axis squared sum and one square root give the very float of the norm matrix's
    minimum (the world's recorded min_separation may not move by one bit)."""
    rng = np.random.default_rng(seed)
    p = rng.normal(size=(n, 3)) * scale
    p[1] = p[0] + near * rng.normal(size=3)  # a near-coincident pair (and exactly one at 0)
    assert m.pairwise_min_distance(p) == _min_norm_matrix(p)
