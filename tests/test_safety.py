"""The obstacle safety layer (issue 17 item 2): geometry with a vertical extent, the barrier
filter's QP, the filter on the real vehicle models in closed loop, the schema."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import assume, example, given, settings
from hypothesis import strategies as st

from bench.safety import approach, tracking_lag
from zfleet.agents import flocking
from zfleet.agents.safety import GAMMA, LAG_S, RADIUS, SafetyFilter, margin_for, project
from zfleet.agents.spec import FlockingGains
from zfleet.launch import scenario as S
from zfleet.middleware.fleet.messages import Obstacle
from zfleet.middleware.models.obstacles import (
    as_rows,
    clearance,
    obstacle_array,
    surface,
    surfaces,
    vertical_gap,
)
from zfleet.world import metrics

pytestmark = pytest.mark.unit

coord = st.floats(-8.0, 8.0, allow_nan=False)
point = st.tuples(coord, coord, coord)


@st.composite
def rows(draw: st.DrawFn) -> list[float]:
    """An obstacle row: a sphere, or a cylinder with 0-2 finite vertical limits."""
    c = draw(point)
    r = draw(st.floats(0.2, 3.0))
    if draw(st.booleans()):
        return [*c, r, 1.0, -math.inf, math.inf]
    lo = draw(st.one_of(st.just(-math.inf), st.floats(-6.0, 4.0)))
    hi = draw(st.one_of(st.just(math.inf), st.floats(-4.0, 6.0)))
    assume(lo < hi)
    return [*c, r, 0.0, lo, hi]


def _brute_distance(p: np.ndarray, row: list[float]) -> float:
    """Distance from an outside point to the capped cylinder, by the nearest point of the
    solid found by clamping (independent of surface()'s case analysis)."""
    c, r, lo, hi = np.array(row[:3]), row[3], row[5], row[6]
    d = p[:2] - c[:2]
    rho = float(np.linalg.norm(d))
    q_xy = c[:2] + (d * min(1.0, r / rho) if rho > 0 else 0.0)
    q_z = min(max(p[2], lo), hi)
    return float(np.linalg.norm([p[0] - q_xy[0], p[1] - q_xy[1], p[2] - q_z]))


@settings(max_examples=300, deadline=None)
@given(point, rows())
def test_surface_is_the_distance_and_its_normal_the_gradient(p, row):
    d, nx, ny, nz = surface(p, row)
    dv, nv = surfaces(np.array(p), np.array([row]))
    assert dv[0] == pytest.approx(d, abs=1e-12)
    np.testing.assert_allclose(nv[0], [nx, ny, nz], atol=1e-12)
    on_axis = (
        math.hypot(p[0] - row[0], p[1] - row[1], (p[2] - row[2]) if row[4] == 1.0 else 0.0) < 1e-6
    )
    size = math.hypot(nx, ny, nz)  # a unit normal, or none on the axis / at the centre
    assert math.isclose(size, 1.0, rel_tol=1e-9) or (on_axis and size < 1.0)
    if row[4] == 0.0 and d > 1e-3:  # outside a cylinder: the true distance to the solid
        assert d == pytest.approx(_brute_distance(np.array(p), row), abs=1e-9)
    if d > 1e-3:  # moving along the normal moves away by as much
        q = [p[0] + 1e-4 * nx, p[1] + 1e-4 * ny, p[2] + 1e-4 * nz]
        assert surface(q, row)[0] == pytest.approx(d + 1e-4, abs=1e-9)


def test_a_water_column_is_not_in_a_uavs_way():
    """A rock from the sea floor up to 2 m depth: a UAV 10 m up straight above it is 12 m
    from it (no push, no filter); an AUV at 5 m depth beside it is 0.5 m from its side."""
    rock = obstacle_array([Obstacle(center=(0.0, 0.0, 0.0), radius=1.0, z_min=2.0)])
    assert vertical_gap(-10.0, 2.0, math.inf) == 12.0
    c = clearance(np.array([[0.0, 0.0, -10.0], [1.5, 0.0, 5.0], [1.5, 0.0, -10.0]]), rock)
    np.testing.assert_allclose(c[:, 0], [12.0, 0.5, math.hypot(0.5, 12.0)])
    g = FlockingGains()
    assert not flocking.obstacle_avoidance(np.array([1.5, 0.0, -10.0]), rock, g.ko, g.r0).any()
    push = flocking.obstacle_avoidance(np.array([1.5, 0.0, 5.0]), rock, g.ko, g.r0)
    assert push[0] > 0 and push[1] == 0 and push[2] == 0
    f = SafetyFilter(*margin_for("quadrotor"))
    toward = (-1.5, 0.0, 0.0)
    assert (
        f.filter((1.5, 0.0, -10.0), (0.0, 0.0, 0.0), toward, None, rock.tolist(), 1.5).velocity
        == toward
    )
    assert f.filter((1.5, 0.0, 5.0), (0.0, 0.0, 0.0), toward, None, rock.tolist(), 1.5).active
    # and the metrics use the same rule
    assert metrics.obstacle_clearance(np.array([[1.5, 0.0, -10.0]]), rock)[0, 0] > 12.0


def test_unbounded_rows_are_the_five_column_rows():
    """What every obstacle was before the extent: a column through air and water."""
    rng = np.random.default_rng(3)
    five = np.hstack(
        [
            rng.uniform(-5, 5, (6, 3)),
            rng.uniform(0.5, 2, (6, 1)),
            rng.integers(0, 2, (6, 1)).astype(float),
        ]
    )
    pos = rng.uniform(-8, 8, (20, 3))
    np.testing.assert_array_equal(clearance(pos, five), clearance(pos, as_rows(five)))


def test_the_paper_scenarios_obstacles_are_columns_every_vehicle_avoids():
    """The six paper scenarios' obstacles have no extent (both kinds avoid them, as before)."""
    seen = 0
    for name in S.builtin_names():
        for o in S.load(name).obstacles:
            assert o.shape == "cylinder" and o.z_min is None and o.z_max is None
            row = obstacle_array([o])[0].tolist()
            for z in (-10.0, 5.0):  # the UAVs' altitude, the AUVs' depth
                d = surface((o.center[0] + 2.0, o.center[1], z), row)[0]
                assert d == pytest.approx(2.0 - o.radius)
            seen += 1
    assert seen == 4


# ---- the QP ------------------------------------------------------------------------------
unit = (
    st.tuples(coord, coord, coord)
    .filter(lambda n: math.hypot(*n) > 0.1)
    .map(lambda n: tuple(x / math.hypot(*n) for x in n))
)


@settings(max_examples=300, deadline=None)
@given(point, st.lists(st.tuples(unit, st.floats(-2.0, 0.0)), min_size=1, max_size=8))
# two sets hypothesis found: Hildreth stalled on repeated rows, and stopped feasible but short
# of the optimum on seven distinct ones
@example(
    (2.0, 0.0, 0.0),
    [((0.0, 0.0, 1.0), 0.0)] * 5
    + [((0.0, -1.0, 0.0), 0.0), ((-0.19611613513818404, 0.9805806756909202, 0.0), 0.0)],
)
@example(
    (0.0, 1.0, 0.0),
    [
        ((0.0, 0.0, -1.0), 0.0),
        ((0.0, 1.0, 0.0), 0.0),
        ((0.0, 0.7071067811865475, 0.7071067811865475), 0.0),
        ((0.0, -0.4472135954999579, -0.8944271909999159), 0.0),
        ((1.0, 0.0, 0.0), -0.0078125),
        ((-0.4472135954999579, 0.0, 0.8944271909999159), 0.0),
        ((0.0, 0.0, 1.0), 0.0),
    ],
)
@example(  # nearly opposite normals: within the 1e-7 feasibility tolerance x may move
    # 1e-7 / 6.1e-5 = 1.6e-3 m/s, so the optimum's excess is relative to its size (found by
    # hypothesis: 49.0000019 against 49)
    (0.0, -7.0, 0.0),
    [
        ((0.0, 0.0, -1.0), 0.0),
        ((0.7071067811865475, 0.7071067811865475, 0.0), 0.0),
        ((-6.103515625e-05, 0.0, 0.9999999981373549), 0.0),
    ],
)
def test_project_solves_the_qp(v0, cons_in):
    """With every b <= 0 (every h >= 0) v = 0 is feasible: the projection meets every
    constraint, is no longer than v0, and is the optimum (KKT against scipy's SLSQP)."""
    from scipy.optimize import minimize

    cons = [(*n, b) for n, b in cons_in]
    v, ok = project(v0, cons)
    assert ok
    for nx, ny, nz, b in cons:
        assert nx * v[0] + ny * v[1] + nz * v[2] >= b - 1e-7
    assert math.hypot(*v) <= math.hypot(*v0) + 1e-9
    ref = minimize(
        lambda x: float(np.sum((x - v0) ** 2)),
        np.zeros(3),
        method="SLSQP",
        constraints=[
            {"type": "ineq", "fun": lambda x, c=c: c[0] * x[0] + c[1] * x[1] + c[2] * x[2] - c[3]}
            for c in cons
        ],
        options={"ftol": 1e-12, "maxiter": 500},
    )
    assert float(np.sum((np.array(v) - v0) ** 2)) <= float(ref.fun) + 1e-6 * max(1.0, ref.fun)


@settings(max_examples=200, deadline=None)
@given(
    point, point, point, st.lists(rows(), min_size=1, max_size=4), st.sampled_from(sorted(RADIUS))
)
def test_the_filter_meets_every_barrier(p, v, v_ref, obs, model):
    """n . v_out >= -gamma h for every obstacle outside its margin, and the filter does not
    speed the vehicle up; inside no margin and far away it changes nothing."""
    f = SafetyFilter(*margin_for(model))
    hs = [f.barrier(p, v, r) for r in obs]
    assume(all(h[0] >= 0.0 for h in hs))
    res = f.filter(p, v, v_ref, None, obs, 1.5)
    out = res.velocity
    assert not res.infeasible
    for h, nx, ny, nz in hs:
        assert nx * out[0] + ny * out[1] + nz * out[2] >= -GAMMA * h - 1e-7
    assert math.hypot(*out) <= math.hypot(*v_ref) + 1e-9
    if all(GAMMA * h[0] >= math.hypot(*v_ref) for h in hs):
        assert out == tuple(float(x) for x in v_ref) and not res.active


def test_head_on_goes_round_and_a_goal_inside_holds_off():
    """Straight at a pillar: the approach is turned sideways (no deadlock). A desired point
    inside the margin: the filter holds the vehicle and says so."""
    f = SafetyFilter(radius=0.5, lag=0.5)
    row = [5.0, 0.0, 0.0, 1.0, 0.0, -math.inf, math.inf]
    res = f.filter((3.0, 0.0, 0.0), (0.0, 0.0, 0.0), (1.0, 0.0, 0.0), (10.0, 0.0, 0.0), [row], 1.5)
    assert res.active and not res.held and abs(res.velocity[1]) > 0.1
    assert res.velocity[0] <= GAMMA * (2.0 - 1.0 - 0.5) + 1e-12
    res = f.filter((3.0, 0.0, 0.0), (0.0, 0.0, 0.0), (1.0, 0.0, 0.0), (4.8, 0.0, 0.0), [row], 1.5)
    assert res.held and res.held_obstacle == 0 and res.velocity[1] == 0.0


# ---- on the real vehicles ----------------------------------------------------------------
@pytest.mark.parametrize("model", ["mares", "quadrotor"])
def test_lag_table_covers_the_measured_lag(model):
    """LAG_S (in the margin) is at least the lag measured on the true plant, sideways (the
    slower axis), at max_speed, baseline and L1."""
    for law in ("baseline", "l1"):
        assert tracking_lag(model, law, step=1.5, axis=1) <= LAG_S[model]


@pytest.mark.parametrize("model", ["mares", "quadrotor"])
@pytest.mark.parametrize("law", ["baseline", "l1"])
def test_the_filter_keeps_the_real_vehicles_out(model, law):
    """A desired point moving straight through a pillar (issue 17's failure): the field alone
    drives the vehicle in; with the filter it stays outside its own radius, goes round and
    reaches its desired point."""
    assert approach(model, law, offset=0.3, safety=False, seconds=30.0)[0] < 0.0
    clear, held, final = approach(model, law, offset=0.3, seconds=40.0)
    assert clear > RADIUS[model]
    assert held > 0  # the desired point crossed the pillar: held off meanwhile
    assert final < 0.05


# ---- schema ------------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("extra", "field"),
    [
        ({"shape": "sphere", "z_min": 1.0}, "obstacles[0].z_min"),
        ({"z_min": 3.0, "z_max": 2.0}, "obstacles[0].z_max"),
        ({"z_min": "deep"}, "z_min"),
    ],
)
def test_bad_vertical_limits_name_the_field(tmp_path, extra, field):
    o = {"center": [1.0, 2.0, 0.0], "radius": 1.0, **extra}
    body = ", ".join(f"{k} = {v!r}".replace("'", '"') for k, v in o.items())
    f = tmp_path / "s.toml"
    f.write_text(f'extends = "containment"\nname = "x"\nobstacles = [{{ {body} }}]\n')
    with pytest.raises(S.ScenarioError, match=field.replace("[", r"\[").replace("]", r"\]")):
        S.load(str(f))


def test_safety_switch_reaches_the_agents():
    sc = S.load("containment-obstacles")
    assert S.agent_spec(sc, "auv1").flocking.safety == "cbf"
    off = S.load("containment-obstacles", ["flocking.safety=off"])
    assert S.agent_spec(off, "auv1").flocking.safety == "off"
    with pytest.raises(S.ScenarioError, match="safety"):
        S.load("containment-obstacles", ["flocking.safety=maybe"])


def test_the_agent_filters_its_reference_and_counts_the_hold():
    """Agent.reference = the field's reference (safety off) through the filter; a desired point
    inside a margin is counted in safety_held_ticks and logged once."""
    import msgspec

    from bench.agent_tick import FakeNode
    from zfleet.agents.agent import Agent
    from zfleet.agents.factory import build_controller
    from zfleet.middleware.fleet.messages import Obstacles, SharedState, VehicleState

    class Counting(FakeNode):
        def __init__(self) -> None:
            super().__init__()
            self.counts: dict[str, int] = {}
            outer = self

            class C:
                def add(self, name: str, n: int = 1) -> None:
                    outer.counts[name] = outer.counts.get(name, 0) + n

            self.counters = C()

    sc = S.load("formation")
    spec = S.agent_spec(sc, "auv1")  # desired point: the leader + (4, 0, 0)
    off = msgspec.structs.replace(
        spec, flocking=msgspec.structs.replace(spec.flocking, safety="off")
    )
    agents = {}
    for name, sp in (("cbf", spec), ("off", off)):
        node = Counting()
        agents[name] = (Agent(node, sp, build_controller(sp)), node)
    pillar = Obstacles(obstacles=(Obstacle(center=(4.0, 0.0, 0.0), radius=1.0),))
    for a, _ in agents.values():
        a._on_obstacles(pillar, "")
    lead = {
        "uav1": SharedState(
            k=0, t=0.0, id="uav1", position=(0.0, 0.0, -10.0), velocity=(0.5, 0.0, 0.0)
        )
    }
    st = VehicleState(
        k=1,
        t=0.01,
        id="auv1",
        kind="auv",
        position=(1.5, 0.2, 5.0),
        velocity=(0.6, 0.0, 0.0),
        euler=(0.0, 0.0, 0.0),
        omega=(0.0, 0.0, 0.0),
    )
    cbf, node = agents["cbf"]
    r_off = agents["off"][0].reference(st, lead)
    r_cbf = cbf.reference(st, lead)
    f = SafetyFilter(*margin_for(spec.model))
    want = f.filter(
        st.position,
        st.velocity,
        r_off.velocity.tolist(),
        (4.0, 0.0, 5.0),
        [[4.0, 0.0, 0.0, 1.0, 0.0, -math.inf, math.inf]],
        spec.flocking.max_speed,
    )
    assert want.held and want.active
    np.testing.assert_allclose(r_cbf.velocity, want.velocity, rtol=0, atol=1e-15)
    assert r_cbf.velocity[0] < r_off.velocity[0]
    cbf.reference(st, lead)
    assert node.counts["safety_held_ticks"] == 2 and node.counts["safety_active_ticks"] == 2
    assert cbf._held_logged


def test_reuse_off_takes_only_the_same_draw(tmp_path):
    """bench.safety --reuse-off: a case's field-alone row is re-read from the earlier sweep's
    metrics.json only when its case.toml is this draw's, and the run completed."""
    import json

    from bench.safety import reused_off, sweep_case, to_toml

    sc = sweep_case(0, 3)
    off = tmp_path / "case003" / "off"
    (off / "run").mkdir(parents=True)
    (off / "case.toml").write_text(to_toml(sc))
    m = {
        "collisions": 2,
        "min_clearance_m": -0.5,
        "min_separation_m": 2.2,
        "complete": True,
        "per_agent": {"uav1": {"law": "l1/projection", "counters": {}}},
    }
    (off / "run" / "metrics.json").write_text(json.dumps(m))
    row = reused_off(tmp_path, 3, sc)
    assert row is not None and row["collisions"] == 2 and row["min_separation_m"] == 2.2
    assert reused_off(tmp_path, 3, sweep_case(0, 4)) is None  # another draw
    assert reused_off(tmp_path, 5, sc) is None  # no such case
    (off / "run" / "metrics.json").write_text(json.dumps({**m, "complete": False}))
    assert reused_off(tmp_path, 3, sc) is None
