"""Followers' re-targeting geometry: the hull ring and the projection into it, checked
against scipy's Qhull (the oracle here; the agents themselves never import scipy.spatial)."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from scipy.spatial import ConvexHull, QhullError

from zfleet.agents.guidance import project_into_hull
from zfleet.middleware.models.hull import hull_distance, hull_indices, hull_ring

# decimetre grid: leader positions, without sub-ulp near-duplicates that Qhull merges
coords = st.integers(-500, 500).map(lambda i: i / 10.0)
clouds = st.integers(3, 8).flatmap(lambda n: arrays(float, (n, 2), elements=coords))
points = arrays(float, (2,), elements=st.floats(-80.0, 80.0))


def _qhull(v: np.ndarray) -> ConvexHull | None:
    try:
        hull = ConvexHull(v)
    except QhullError:  # collinear or coincident
        return None
    return hull if hull.volume > 1e-6 else None


def _inside(hull: ConvexHull, p: np.ndarray, tol: float = 1e-7) -> bool:
    return bool(np.all(hull.equations[:, :2] @ p + hull.equations[:, 2] <= tol))


@pytest.mark.unit
@settings(max_examples=300, deadline=None)
@given(clouds)
def test_hull_ring_has_qhulls_vertices_counter_clockwise(v):
    hull = _qhull(v)
    if hull is None:
        return
    ring = hull_ring(v)
    assert sorted(map(tuple, ring.round(9))) == sorted(map(tuple, v[hull.vertices].round(9)))
    area2 = np.sum(ring[:, 0] * np.roll(ring[:, 1], -1) - np.roll(ring[:, 0], -1) * ring[:, 1])
    assert area2 > 0.0  # counter-clockwise


@pytest.mark.unit
@settings(max_examples=300, deadline=None)
@given(clouds, points, st.floats(0.0, 2.0), st.randoms(use_true_random=False))
def test_projection_is_the_nearest_hull_point_then_pulled_by_margin(v, p, margin, rnd):
    hull = _qhull(v)
    if hull is None:
        return
    q0 = project_into_hull(p, v)
    # strictly inside (by more than Qhull's tolerance): untouched; a point within 1e-7 of an
    # edge may be moved onto it (hypothesis: p = (-1.7e-11, -1.7e-11) on a corner at 0)
    if _inside(hull, p, -1e-7):
        np.testing.assert_array_equal(q0, p)  # inside: untouched
        np.testing.assert_array_equal(project_into_hull(p, v, margin), p)
        return
    assert _inside(hull, q0)
    # nearest: no point of the hull (random convex combinations of its vertices) is closer
    for _ in range(20):
        w = np.array([rnd.random() + 1e-3 for _ in v])
        other = (w / w.sum()) @ v
        assert np.linalg.norm(p - q0) <= np.linalg.norm(p - other) + 1e-9
    q = project_into_hull(p, v, margin)
    assert _inside(hull, q)
    assert np.linalg.norm(q - q0) <= margin + 1e-9


@pytest.mark.unit
def test_degenerate_hulls():
    seg = np.array([[0.0, 0.0], [4.0, 0.0], [2.0, 0.0]])  # collinear: the segment's extremes
    np.testing.assert_allclose(hull_ring(seg), [[0.0, 0.0], [4.0, 0.0]])
    np.testing.assert_allclose(project_into_hull(np.array([2.0, 3.0]), seg), [2.0, 0.0])
    np.testing.assert_allclose(project_into_hull(np.array([9.0, 0.0]), seg), [4.0, 0.0])
    one = np.array([[1.0, 2.0], [1.0, 2.0], [1.0, 2.0]])
    np.testing.assert_allclose(project_into_hull(np.array([5.0, 5.0]), one, margin=1.0), [1.0, 2.0])
    two = np.array([[0.0, 0.0], [0.0, 2.0]])
    np.testing.assert_allclose(project_into_hull(np.array([3.0, 1.0]), two), [0.0, 1.0])


@pytest.mark.system
def test_projection_imports_no_scipy():
    """A follower re-targets on its first realtime tick when leaders are not heard yet: a
    scipy.spatial import there stalled it ~0.5 s (37 overrun ticks at N = 10)."""
    code = (
        "import sys, numpy as np\n"
        "from zfleet.agents.guidance import project_into_hull\n"
        "project_into_hull(np.zeros(2), np.array([[1.0, 1], [2, 3], [4, 1]]))\n"
        "print('scipy.spatial' in sys.modules)\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=60, check=True
    ).stdout.strip()
    assert out == "False"


@pytest.mark.unit
def test_a_leader_never_heard_is_not_reported_lost(caplog):
    """Realtime start-up: a follower's first ticks can come before some leaders' first shared
    state. That is logged at INFO ("not heard from yet"); losing a leader that was heard is a
    WARNING ("unavailable")."""
    import logging

    from bench.agent_tick import FakeNode
    from zfleet.agents.agent import Agent
    from zfleet.agents.factory import build_controller
    from zfleet.launch.scenario import agent_spec, load
    from zfleet.middleware.fleet.messages import SharedState

    spec = agent_spec(load("containment"), "auv1")
    agent = Agent(FakeNode(), spec, build_controller(spec))
    msg = {
        lid: SharedState(
            k=0, t=0.0, id=lid, position=(float(i), 2.0 * i, -10.0), velocity=(0.0, 0.0, 0.0)
        )
        for i, lid in enumerate(spec.leaders)
    }
    first, *rest = spec.leaders
    with caplog.at_level(logging.INFO, logger="zfleet.agent"):
        agent._desired(0.0, {first: msg[first]})
        agent._desired(0.01, msg)
        agent._desired(0.02, {lid: msg[lid] for lid in rest})
    got = [(r.levelno, r.getMessage()) for r in caplog.records]
    assert got == [
        *(
            (logging.INFO, f"auv1: leader {lid} not heard from yet: re-targeting")
            for lid in sorted(rest)
        ),
        (logging.WARNING, f"auv1: leader {first} unavailable: re-targeting"),
    ]


def _qhull_distance(p: np.ndarray, v: np.ndarray) -> float:
    """The oracle: Qhull's facet equations for inside, else the nearest of its edges."""
    hull = ConvexHull(v)
    if _inside(hull, p, 0.0):
        return 0.0
    ring = v[hull.vertices]
    best = np.inf
    for a, b in zip(ring, np.roll(ring, -1, axis=0), strict=True):
        s = float(np.clip((p - a) @ (b - a) / ((b - a) @ (b - a)), 0.0, 1.0))
        best = min(best, float(np.linalg.norm(p - (a + s * (b - a)))))
    return best


@settings(max_examples=300, deadline=None)
@given(clouds, st.lists(points, min_size=1, max_size=6))
def test_hull_distance_matches_qhull(v, ps):
    """The world's containment error (middleware.hull) against scipy's Qhull."""
    if _qhull(v) is None:
        return
    pts = np.array(ps)
    got = hull_distance(pts, v)
    want = [_qhull_distance(p, v) for p in pts]
    np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-9)


@given(clouds)
def test_hull_indices_name_the_ring_and_skip_non_finite_rows(v):
    bad = np.vstack([v, [[np.nan, 0.0], [np.inf, 1.0]]])
    idx = hull_indices(bad)
    assert np.all(idx < len(v))
    np.testing.assert_array_equal(bad[idx], hull_ring(v))
