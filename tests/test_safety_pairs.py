"""The vehicle-pair barrier of the safety filter (issue 17: followers going round an obstacle
passed 0.22-0.47 m from a neighbour): each agent's half of n_ij . (v_i - v_j) >= -gamma h_ij,
against invariants on generated relative states; then the agent passing its neighbours in."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from zfleet.agents.safety import GAMMA, RADIUS, Peer, SafetyFilter, margin_for, peer
from zfleet.launch import scenario as S
from zfleet.middleware.models.vehicles import MODEL_KINDS

pytestmark = pytest.mark.unit

coord = st.floats(-6.0, 6.0, allow_nan=False)
point = st.tuples(coord, coord, coord)
speed = st.floats(-1.5, 1.5, allow_nan=False)
velocity = st.tuples(speed, speed, speed)
model = st.sampled_from(sorted(RADIUS))


def _n(p, q):
    d = np.subtract(p, q)
    return d / np.linalg.norm(d)


@settings(max_examples=400, deadline=None)
@given(
    point,
    velocity,
    velocity,
    point,
    velocity,
    model,
    model,
    st.booleans(),
    st.one_of(st.none(), point),
)
def test_the_filtered_velocity_meets_its_half_of_the_pair_condition(
    p, v, v_ref, q, w, mine, theirs, yields, p_d
):
    """Outside the margin (h >= 0): the filtered velocity meets n . v >= -gamma h / 2 (a
    yielding neighbour) or n . (v - w) >= -gamma h (one that does not), and a yielding
    neighbour never makes the vehicle faster than its reference."""
    assume(math.dist(p, q) > 1e-3)
    f = SafetyFilter(*margin_for(mine))
    other = Peer(q, w, RADIUS[theirs], yields)
    h, *n = f.pair_barrier(p, v, other)
    assume(h >= 0.0)
    np.testing.assert_allclose(n, _n(p, q), atol=1e-12)
    res = f.filter(p, v, v_ref, p_d, [], 1.5, [other])
    out = np.array(res.velocity)
    if yields:
        assert not res.infeasible
        assert float(np.dot(n, out)) >= -0.5 * GAMMA * h - 1e-9
        assert float(np.linalg.norm(out)) <= math.hypot(*v_ref) + 1e-9
    elif not res.infeasible:
        assert float(np.dot(n, out - np.array(w))) >= -GAMMA * h - 1e-9
    assert res.min_pair_h == h


@settings(max_examples=300, deadline=None)
@given(point, velocity, velocity, point, velocity, velocity, model)
def test_the_two_halves_make_the_pairs_condition(p, v, v_ref, q, w, w_ref, m):
    """Both vehicles filter (each the other's yielding peer, the same model): the relative
    velocity of their two filtered references meets the pair's CBF condition
    n_ij . (v_i - v_j) >= -gamma h_ij; both see the same h."""
    assume(math.dist(p, q) > 1e-3)
    f = SafetyFilter(*margin_for(m))
    r = RADIUS[m]
    hi, *ni = f.pair_barrier(p, v, Peer(q, w, r))
    hj, *_ = f.pair_barrier(q, w, Peer(p, v, r))
    assert hi == pytest.approx(hj, abs=1e-12)
    assume(hi >= 0.0)
    vi = np.array(f.filter(p, v, v_ref, None, [], 1.5, [Peer(q, w, r)]).velocity)
    vj = np.array(f.filter(q, w, w_ref, None, [], 1.5, [Peer(p, v, r)]).velocity)
    assert float(np.dot(ni, vi - vj)) >= -GAMMA * hi - 1e-9


@settings(max_examples=400, deadline=None)
@given(point, velocity, velocity, point, velocity, model, model, st.booleans(), st.floats(0.0, 0.1))
def test_far_neighbours_change_nothing(p, v, v_ref, q, w, mine, theirs, yields, age):
    """Where the cheap bound says the pair cannot bind (the agent builds no Peer), the filter
    with that neighbour returns the reference bit for bit and does nothing; and the bound
    is one: wherever the filter does change the reference, may_bind is True."""
    f = SafetyFilter(*margin_for(mine))
    far = not f.may_bind(p, v, q, w, age, RADIUS[theirs], 1.5)
    cap = min(1.0, 1.5 / max(math.hypot(*v_ref), 1e-12))  # references are capped at max_speed
    ref = tuple(x * cap for x in v_ref)
    res = f.filter(p, v, ref, None, [], 1.5, [peer(q, w, age, RADIUS[theirs], yields)])
    if far:
        assert res.velocity == ref and not res.active and not res.pair_active
    if res.active:
        assert not far


@settings(max_examples=60, deadline=None)
@given(
    st.lists(st.tuples(st.tuples(coord, coord), st.tuples(coord, coord)), min_size=2, max_size=5),
    st.sampled_from(["mares", "quadrotor"]),
)
def test_single_integrators_never_come_closer_than_their_radii(starts_goals, m):
    """The construction, in closed loop: 2-5 vehicles that follow their filtered reference
    exactly (lag 0), each heading for its own goal through the others, every one filtering
    with the others as yielding peers. Starting outside each other's margin, no pair comes
    closer than r_i + r_j (discrete time: within gamma dt of it)."""
    r = RADIUS[m]
    starts = [s for s, _ in starts_goals]
    assume(
        all(math.dist(a, b) > 2 * r + 0.01 for i, a in enumerate(starts) for b in starts[i + 1 :])
    )
    f = SafetyFilter(r, 0.0)
    pos = [np.array([x, y, 0.0]) for x, y in starts]
    vel = [np.zeros(3) for _ in pos]
    goals = [np.array([x, y, 0.0]) for _, (x, y) in starts_goals]
    dt, closest = 0.01, math.inf
    for _ in range(1500):
        new = []
        for i, p in enumerate(pos):
            e = goals[i] - p
            ref = e * min(1.0, 1.5 / max(float(np.linalg.norm(e)), 1e-9))
            peers = [Peer(tuple(pos[j]), tuple(vel[j]), r) for j in range(len(pos)) if j != i]
            new.append(
                np.array(
                    f.filter(
                        tuple(p), tuple(vel[i]), tuple(ref), tuple(goals[i]), [], 1.5, peers
                    ).velocity
                )
            )
        vel = new
        pos = [p + dt * u for p, u in zip(pos, vel, strict=True)]
        closest = min(
            closest,
            min(float(np.linalg.norm(a - b)) for i, a in enumerate(pos) for b in pos[i + 1 :]),
        )
    assert closest >= 2 * r - 1e-3


def test_neighbour_models_reach_the_agent_spec():
    """The pair margin uses each neighbour's own radius: AgentSpec.neighbour_models holds their
    models in the order of neighbours."""
    sc = S.load("containment")
    spec = S.agent_spec(sc, "auv1")
    assert len(spec.neighbour_models) == len(spec.neighbours) > 1
    kinds = {v.id: v.kind for v in sc.vehicles}
    for n, mod in zip(spec.neighbours, spec.neighbour_models, strict=True):
        assert mod == S.model_of(sc, next(v for v in sc.vehicles if v.id == n))
        assert kinds[n] in MODEL_KINDS[mod]


def test_the_agent_filters_against_a_close_follower_and_counts_it():
    """Agent.reference with a neighbouring follower closing in: the pair constraint takes
    the agent's half (no obstacles at all), counted in safety_pair_ticks; the same neighbour
    far away leaves the reference as the field made it."""
    import msgspec

    from bench.agent_tick import FakeNode
    from zfleet.agents.agent import Agent
    from zfleet.agents.factory import build_controller
    from zfleet.middleware.fleet.messages import SharedState, VehicleState

    class Counting(FakeNode):
        def __init__(self) -> None:
            super().__init__()
            self.counts: dict[str, int] = {}
            outer = self

            class C:
                def add(self, name: str, n: int = 1) -> None:
                    outer.counts[name] = outer.counts.get(name, 0) + n

            self.counters = C()

    sc = S.load("containment")
    spec = S.agent_spec(sc, "auv1")
    other = next(n for n in spec.neighbours if n.startswith("auv"))
    off = msgspec.structs.replace(
        spec, flocking=msgspec.structs.replace(spec.flocking, safety="off")
    )
    node = Counting()
    cbf = Agent(node, spec, build_controller(spec))
    plain = Agent(Counting(), off, build_controller(off))
    leaders = {
        lid: SharedState(k=0, t=0.0, id=lid, position=(0.0, 0.0, -10.0), velocity=(0.0, 0.0, 0.0))
        for lid in spec.leaders
    }
    st = VehicleState(
        k=1,
        t=0.01,
        id="auv1",
        kind="auv",
        position=(0.0, 0.0, 5.0),
        velocity=(0.5, 0.0, 0.0),
        euler=(0.0, 0.0, 0.0),
        omega=(0.0, 0.0, 0.0),
    )
    for x, bound in ((2.0, True), (30.0, False)):
        nb = {
            **leaders,
            other: SharedState(
                k=0, t=0.0, id=other, position=(x, 0.0, 5.0), velocity=(-0.5, 0.0, 0.0)
            ),
        }
        want = plain.reference(st, nb).velocity
        got = cbf.reference(st, nb).velocity
        if not bound:
            assert np.array_equal(got, want)
            continue
        f = SafetyFilter(*margin_for(spec.model))
        q = peer((x, 0.0, 5.0), (-0.5, 0.0, 0.0), 0.01, RADIUS["mares"])
        h, *n = f.pair_barrier(st.position, st.velocity, q)
        assert h < 0.0  # 2 m apart, closing at 1 m/s: inside 1.5 m + lag * 1 m/s
        assert float(np.dot(n, got)) >= -0.5 * GAMMA * h - 1e-12
        assert float(np.dot(n, want)) < -0.5 * GAMMA * h
        assert node.counts["safety_pair_ticks"] == 1
    assert node.counts["safety_pair_ticks"] == 1
