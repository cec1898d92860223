"""The pure agent tick (agents/tick.py) and the Agent node around it.

Unit: invariants of ``tick`` called directly, on generated inputs (desired points, the
reference's speed cap, the safety filter, hold station, leader loss, non-finite commands,
tracking error, determinism), and the flocking law's float-row and numpy implementations
against each other. Then the node: ``Agent.step`` (on an in-process fake node) publishes exactly
the commands the pure tick computes from the same inputs, over generated runs with leader loss
and obstacles; and once more through a real Node on a loopback router (system).

Behaviour against the code before the tick was pulled out is what tests/test_golden.py locks
(the six paper scenarios, lock-step, bit-identical).
"""

from __future__ import annotations

import ast
import functools
import math
import threading
from pathlib import Path

import msgspec
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from bench.agent_tick import FakeNode, flocking_inputs
from zfleet.agents import flocking, tick
from zfleet.agents.agent import Agent
from zfleet.agents.factory import build_controller
from zfleet.agents.guidance import project_into_hull
from zfleet.agents.safety import SafetyFilter, margin_for
from zfleet.agents.spec import AgentSpec, FlockingGains
from zfleet.agents.tick import (
    ExternalCommand,
    ObstacleTable,
    TickInputs,
    TickParams,
    TickState,
)
from zfleet.launch.scenario import agent_spec, load
from zfleet.middleware.fleet.faults import Fault, FaultPlan
from zfleet.middleware.fleet.keys import FleetKeys
from zfleet.middleware.fleet.messages import (
    Command,
    Obstacle,
    Obstacles,
    SharedState,
    VehicleState,
    VelocityCommand,
)
from zfleet.middleware.fleet.tickstore import TickStore
from zfleet.middleware.fleet.topics import topic_profile
from zfleet.middleware.models.obstacles import obstacle_array

from .conftest import wait_until

unit = pytest.mark.unit
DT = 0.01
OBSTACLES = Obstacles(
    obstacles=(
        Obstacle(center=(5.0, 5.0, 0.0), radius=2.0, shape="cylinder"),
        Obstacle(center=(-3.0, 2.0, 4.0), radius=1.0, shape="sphere"),
    )
)
TABLE = ObstacleTable.of(obstacle_array(OBSTACLES.obstacles))


@functools.cache
def _spec(
    scenario: str, vid: str, law: str = "baseline", safety: str = "cbf", backup: str | None = None
) -> AgentSpec:
    sc = load(scenario, [f"controller.law={law}", f"flocking.safety={safety}"])
    return msgspec.structs.replace(agent_spec(sc, vid), backup_leader=backup)


def _pure(spec: AgentSpec) -> tuple[TickState, TickParams]:
    params = TickParams.from_spec(spec)
    return TickState.initial(params, build_controller(spec)), params


def _state(
    rng: np.random.Generator, vid: str, kind: str, k: int, centre: np.ndarray, spread: float = 0.5
) -> VehicleState:
    return VehicleState(
        k=k,
        t=k * DT,
        id=vid,
        kind=kind,  # type: ignore[arg-type]
        position=tuple((centre + rng.normal(size=3) * spread).tolist()),
        velocity=tuple((rng.normal(size=3) * 0.5).tolist()),
        euler=tuple((rng.normal(size=3) * 0.1).tolist()),
        omega=tuple((rng.normal(size=3) * 0.1).tolist()),
    )


def _shared(rng: np.random.Generator, nid: str, k: int, centre: np.ndarray) -> SharedState:
    return SharedState(
        k=k,
        t=k * DT,
        id=nid,
        position=tuple((centre + rng.normal(size=3) * 0.3).tolist()),
        velocity=tuple((rng.normal(size=3) * 0.3).tolist()),
    )


def _run(spec: AgentSpec, seed: int, ticks: int, gone_at: dict[int, set[str]] | None = None):
    """Generated lock-step inputs for ``spec``'s agent: (state k, the neighbours' shared states
    of k - 1 in the spec's order, the neighbours gone at k) per tick, from tick 1."""
    rng = np.random.default_rng(seed)
    sc_starts = {v: np.asarray(rng.normal(size=3) * 6.0) for v in (spec.id, *spec.neighbours)}
    out = []
    gone: set[str] = set()
    for k in range(1, ticks + 1):
        if gone_at and k in gone_at:
            gone = gone_at[k]
        drift = np.array([0.02 * k, 0.0, 0.0])
        shared = [_shared(rng, nid, k - 1, sc_starts[nid] + drift) for nid in spec.neighbours]
        out.append(
            (
                _state(rng, spec.id, spec.kind, k, sc_starts[spec.id] + drift),
                shared,
                frozenset(gone),
            )
        )
    return out


def _nbrs(
    spec: AgentSpec, shared: list[SharedState], gone: frozenset[str]
) -> dict[str, SharedState]:
    return {m.id: m for m in shared if m.id not in gone}


# ---- the pure tick: invariants ---------------------------------------------------------------


@unit
def test_tick_module_needs_no_transport_and_no_clock():
    """agents/tick.py imports nothing of Zenoh, the pub/sub seam, threads or the clock."""
    src = Path(tick.__file__).read_text()
    names = set()
    for node in ast.walk(ast.parse(src)):
        if isinstance(node, ast.Import):
            names |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            names.add(node.module or "")
    banned = {
        "zenoh",
        "time",
        "threading",
        "queue",
        "zfleet.middleware.dds.pubsub",
        "zfleet.middleware.dds.session",
        "logging",
    }
    assert not names & banned, names & banned


CASES = [
    ("containment", "uav1"),
    ("containment", "auv2"),
    ("formation", "uav1"),
    ("formation", "auv3"),
]


@unit
@settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    case=st.sampled_from(CASES),
    law=st.sampled_from(["baseline", "pid", "l1"]),
    seed=st.integers(0, 2**31 - 1),
    obstacles=st.booleans(),
)
def test_tick_invariants(case, law, seed, obstacles):
    """On generated ticks: u has the model's input size and is finite; the field's velocity
    reference is no faster than max_speed; a leader's desired point is its path point plus offset at
    cruise depth; a containment follower's, with all leaders in, is the convex combination of
    their positions (inside their hull); the safety filter's output is what the filter gives for
    the unfiltered reference; the tracking error is the mean |p - p_d|^2 per second."""
    spec = _spec(*case, law=law)
    st_, params = _pure(spec)
    off_spec = msgspec.structs.replace(
        spec, flocking=msgspec.structs.replace(spec.flocking, safety="off")
    )
    raw_st, raw_params = _pure(off_spec)
    table = TABLE if obstacles else tick.NO_OBSTACLES
    sq: dict[int, list[float]] = {}
    for state, shared, gone in _run(spec, seed, 40):
        nbrs = _nbrs(spec, shared, gone)
        u, diag = tick.tick(st_, TickInputs(state, nbrs, table), params)
        ref_raw, _ = tick.reference(raw_st, raw_params, TickInputs(state, nbrs, table))
        assert len(u) == st_.cascade.allocator.input_dim
        assert all(type(x) is float and math.isfinite(x) for x in u) and not diag.nonfinite
        v_ref = diag.reference.velocity
        # the field's reference is capped (the filter may leave faster, out of a margin)
        assert float(np.linalg.norm(ref_raw.velocity)) <= spec.flocking.max_speed * (1 + 1e-12)
        np.testing.assert_array_equal(diag.reference.position, state.position)
        p_d = diag.desired
        assert p_d is not None
        off = spec.offset
        assert p_d[2] == spec.cruise_z + off[2]
        if spec.path is not None:
            x, y, _, _ = params.path.at_xy(state.t)  # type: ignore[union-attr]
            assert (p_d[0], p_d[1]) == (x + off[0], y + off[1])
        elif len(spec.leaders) > 1:
            lp = np.array([nbrs[lid].position for lid in spec.leaders])
            w = np.asarray(params.weights)
            np.testing.assert_allclose(
                p_d[:2], (w[:, None] * lp).sum(0)[:2] + off[:2], rtol=0, atol=1e-12
            )
        if obstacles or nbrs:  # the filter on the field's reference (obstacles and pairs)
            assert diag.safety is not None and params.safety is not None
            p, v = tick.floats(state.position), tick.floats(state.velocity)
            peers = tick._peers(params, params.safety, state.t, p, v, nbrs)
            want = SafetyFilter(*margin_for(spec.model)).filter(
                state.position,
                state.velocity,
                ref_raw.velocity.tolist(),
                p_d,
                table.rows,
                spec.flocking.max_speed,
                peers,
            )
            assert diag.safety.velocity == want.velocity == tuple(v_ref.tolist())
        else:
            assert diag.safety is None
            np.testing.assert_array_equal(v_ref, ref_raw.velocity)
        d = np.subtract(state.position, p_d)
        sq.setdefault(int(state.t), []).append(float(d @ d))
    np.testing.assert_allclose(st_.tracking_ms(), [np.mean(sq[s]) for s in sorted(sq)], rtol=1e-12)


@unit
@settings(max_examples=10, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    case=st.sampled_from(CASES),
    law=st.sampled_from(["baseline", "l1"]),
    seed=st.integers(0, 2**31 - 1),
)
def test_tick_is_deterministic_and_leaves_its_inputs_alone(case, law, seed):
    """Two tick states from the same spec fed the same inputs give bit-identical commands;
    the inputs (the neighbours' mapping, the obstacle rows) are not changed."""
    spec = _spec(*case, law=law)
    (a, pa), (b, pb) = _pure(spec), _pure(spec)
    rows_before = [list(r) for r in TABLE.rows]
    for state, shared, gone in _run(spec, seed, 30):
        nbrs = _nbrs(spec, shared, gone)
        keys = list(nbrs)
        ua, _ = tick.tick(a, TickInputs(state, nbrs, TABLE), pa)
        ub, _ = tick.tick(b, TickInputs(state, nbrs, TABLE), pb)
        assert ua == ub
        assert list(nbrs) == keys
    assert TABLE.rows == rows_before
    assert a.tracking_ms() == b.tracking_ms()


@unit
def test_containment_leader_loss_keeps_the_point_in_the_remaining_hull_and_reports_once():
    spec = _spec("containment", "auv2")
    st_, params = _pure(spec)
    leaders = list(spec.leaders)
    run = _run(spec, 3, 60, gone_at={20: {leaders[0]}, 40: set()})
    reports = []
    for state, shared, gone in run:
        nbrs = _nbrs(spec, shared, gone)
        _, diag = tick.tick(st_, TickInputs(state, nbrs), params)
        reports.extend((state.k, lid, heard) for lid, heard in diag.leaders_lost)
        if gone:
            rest = np.array([nbrs[lid].position for lid in leaders[1:]])[:, :2]
            p = np.asarray(diag.desired)[:2]
            assert np.allclose(project_into_hull(p, rest), p, atol=1e-9)  # inside already
    assert reports == [(20, leaders[0], True)]  # once, as a leader that had been heard
    assert st_.lost == set()  # recovered


@unit
def test_follower_with_no_leader_holds_station_or_follows_its_backup():
    for backup in (None, "auv1"):
        spec = _spec("formation", "auv3", backup=backup)
        st_, params = _pure(spec)
        for state, shared, _ in _run(spec, 5, 5):
            nbrs = _nbrs(spec, shared, frozenset(spec.leaders))
            u, diag = tick.tick(st_, TickInputs(state, nbrs), params)
            if backup is None:
                assert diag.desired is None and st_.p_d is None
                # the reference is the vehicle itself: only the flocking terms move it
                np.testing.assert_array_equal(diag.reference.position, state.position)
            else:
                b = nbrs[backup].position
                assert diag.desired == (
                    b[0] + spec.offset[0],
                    b[1] + spec.offset[1],
                    spec.cruise_z + spec.offset[2],
                )
            assert all(math.isfinite(x) for x in u)
        # no desired point, nothing to track; a backup leader's point is tracked
        assert (st_.tracking_ms() == ()) == (backup is None)


@unit
@pytest.mark.filterwarnings("ignore::RuntimeWarning")
def test_nonfinite_state_gives_a_zero_command_and_says_so():
    spec = _spec("formation", "uav1")
    st_, params = _pure(spec)
    rng = np.random.default_rng(1)
    good = _state(rng, "uav1", "uav", 1, np.zeros(3))
    tick.tick(st_, TickInputs(good, {}), params)
    bad = msgspec.structs.replace(good, k=2, t=0.02, velocity=(math.nan, 0.0, 0.0))
    u, diag = tick.tick(st_, TickInputs(bad, {}), params)
    assert diag.nonfinite and u == (0.0,) * len(u) and len(u) == 4
    assert not all(math.isfinite(x) for x in tick.floats(diag.raw))


@unit
def test_external_leader_follows_its_command_until_it_times_out():
    spec = msgspec.structs.replace(_spec("formation", "uav1"), external=True)
    st_, params = _pure(spec)
    rng = np.random.default_rng(2)
    s1 = _state(rng, "uav1", "uav", 1, np.zeros(3))
    cmd = ExternalCommand(1.0, 0.0, received=100.0)
    _, d1 = tick.tick(st_, TickInputs(s1, {}, now=100.1, external=cmd), params)
    assert d1.desired[:2] == s1.position[:2]  # starts where the vehicle is
    s2 = msgspec.structs.replace(s1, k=11, t=0.11)
    _, d2 = tick.tick(st_, TickInputs(s2, {}, now=100.2, external=cmd), params)
    assert d2.desired[0] == pytest.approx(s1.position[0] + 0.1, abs=1e-12)
    s3 = msgspec.structs.replace(s1, k=21, t=0.21)
    _, d3 = tick.tick(st_, TickInputs(s3, {}, now=101.0, external=cmd), params)  # timed out
    assert d3.desired[:2] == d2.desired[:2]


@unit
def test_agent_feeds_an_external_leaders_command_to_the_tick():
    """The node's VelocityCommand subscription becomes the tick's ExternalCommand: the leader's
    desired point starts where it is and moves with the command; another leader's id is not
    taken, and the counter counts the ones that were."""
    import time

    spec = msgspec.structs.replace(_spec("formation", "uav1"), external=True)

    class Counting(_RecordingNode):
        def __init__(self) -> None:
            super().__init__()
            self.counts: dict[str, int] = {}
            outer = self

            class C:
                def add(self, name: str, n: int = 1) -> None:
                    outer.counts[name] = outer.counts.get(name, 0) + n

            self.counters = C()  # type: ignore[assignment]

    node = Counting()
    agent = Agent(node, spec, build_controller(spec))  # type: ignore[arg-type]
    agent._on_external(VelocityCommand(t=time.time(), id="uav9", velocity=(5.0, 5.0, 0.0)), "")
    agent._on_external(VelocityCommand(t=time.time(), id="uav1", velocity=(1.0, 0.0, 0.0)), "")
    assert node.counts == {"external_commands": 1}
    rng = np.random.default_rng(4)
    s1 = _state(rng, "uav1", "uav", 1, np.zeros(3))
    agent.step(s1)
    assert agent.tick_state.p_d[:2] == s1.position[:2]
    agent.step(msgspec.structs.replace(s1, k=11, t=0.11))
    assert agent.tick_state.p_d[0] == pytest.approx(s1.position[0] + 0.1, abs=1e-12)
    assert agent.tick_state.p_d[1] == s1.position[1]


@unit
def test_flocking_float_rows_equal_the_vectorised_law():
    """The two implementations of eqs. (44)-(49) (float loops on the agent's per-tick path,
    numpy beyond ROWS_MAX rows) on seeded inputs, cylinders and spheres, in and beyond range."""
    rng = np.random.default_rng(44)
    for i in range(200):
        g, p, v, p_d, p_j, v_j, obs = flocking_inputs(
            int(rng.integers(0, 30)), int(rng.integers(0, 8)), seed=i
        )
        if i % 3 == 0:
            g = FlockingGains(
                k=float(rng.uniform(0.1, 20)),
                kcoh=float(rng.uniform(0, 20)),
                ko=float(rng.uniform(0.1, 20)),
                S=float(rng.uniform(0, 3)),
                M=float(rng.uniform(0, 3)),
                C=float(rng.uniform(0, 6)),
                So=float(rng.uniform(0, 3)),
                d0=float(rng.uniform(0.5, 4)),
                r0=float(rng.uniform(0.5, 4)),
            )
        rows = flocking.total_rows(
            g,
            tuple(p.tolist()),
            tuple(v.tolist()),
            tuple(p_d.tolist()),
            [tuple(r) for r in p_j.tolist()],
            [tuple(r) for r in v_j.tolist()],
            obs.tolist(),
        )
        vec = (
            g.S * flocking._separation_np(p, np.atleast_2d(p_j), g.k, g.d0)
            + g.M * flocking.alignment(v, v_j)
            + g.C * flocking.cohesion(p, p_d, g.kcoh)
            + g.So * flocking._obstacle_np(p, np.atleast_2d(obs), g.ko, g.r0)
        )
        scale = max(1.0, float(np.abs(vec).max()))
        np.testing.assert_allclose(rows, vec, rtol=1e-12, atol=1e-12 * scale)


# ---- the node around it ----------------------------------------------------------------------


class _Recorder:
    def __init__(self) -> None:
        self.sent: list[object] = []

    def put(self, msg: object, *_a: object, **_k: object) -> bool:
        self.sent.append(msg)
        return True


class _RecordingNode(FakeNode):
    def __init__(self) -> None:
        super().__init__()
        self.pubs: dict[str, _Recorder] = {}

    def publisher(self, key: str, *_a: object, **_k: object) -> _Recorder:  # type: ignore[override]
        return self.pubs.setdefault(key, _Recorder())


NODE_CASES = [
    ("containment", "uav1", None),
    ("containment", "auv2", None),
    ("formation", "uav1", None),
    ("formation", "auv3", None),
    ("formation", "auv3", "auv1"),
]


@unit
@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    case=st.sampled_from(NODE_CASES),
    law=st.sampled_from(["baseline", "pid", "l1"]),
    safety=st.sampled_from(["cbf", "off"]),
    seed=st.integers(0, 2**31 - 1),
    loss=st.sampled_from(["none", "one", "all"]),
    entry=st.sampled_from(["step", "on_state"]),
)
def test_agent_node_publishes_the_pure_ticks_commands(case, law, safety, seed, loss, entry):
    """``Agent.step`` on an in-process node, with the neighbours' states put into its store as
    the subscriptions would, against ``tick`` on the same inputs: the same Command (bit for bit)
    at every tick, through leader loss (the degraded desired point), a full loss (backup leader
    or hold station) and the recovery; the shared states it sends are its own state's.
    ``entry`` "on_state": each state through the subscription callback, served inline (lock-step:
    ``_ready`` takes the neighbours' states that ``gather`` then uses)."""
    scenario, vid, backup = case
    spec = _spec(scenario, vid, law=law, safety=safety, backup=backup)
    node = _RecordingNode()
    agent = Agent(node, spec, build_controller(spec))  # type: ignore[arg-type]
    agent._on_obstacles(OBSTACLES, "")
    st_, params = _pure(spec)
    leaders = set(spec.leaders)
    gone_at = {
        "none": {},
        "one": {15: set(list(spec.leaders)[:1]), 40: set()},
        "all": {15: leaders, 40: set()},
    }[loss]
    want, states = [], []
    for state, shared, gone in _run(spec, seed, 60, gone_at):
        states.append(state)
        agent.alive = set(spec.neighbours) - gone
        for m in shared:
            agent.neighbours.put(m.id, m.k, m)
        if entry == "step":
            agent.step(state)
        else:
            agent._on_state(state, "")
        u, _ = tick.tick(st_, TickInputs(state, _nbrs(spec, shared, gone), TABLE), params)
        want.append(Command(k=state.k, t=state.t, id=vid, u=u))
    keys = FleetKeys(spec.fleet)
    got = node.pubs[keys.cmd(vid)].sent
    assert got == want
    sent = node.pubs[keys.shared(vid)].sent
    assert [(m.k, m.position, m.velocity) for m in sent] == [
        (s.k, s.position, s.velocity) for s in states
    ]
    assert agent.tracking_ms() == st_.tracking_ms()


@unit
def test_faultplan_sees_added_faults():
    plan = FaultPlan(seed=2)
    assert plan.empty and not plan.dropped("a", "b", 10)
    plan.add(Fault(kind="crash", agents=("a",)))
    assert plan.empty  # not a link fault
    plan.add(Fault(kind="drop", links=("a->b",), rate=1.0))
    assert not plan.empty and plan.dropped("a", "b", 10) and not plan.dropped("b", "a", 10)
    plan.faults.append(Fault(kind="partition", agents=("c",)))  # appended directly
    assert plan.dropped("c", "b", 3)


@unit
@settings(max_examples=200, deadline=None)
@given(
    puts=st.lists(st.tuples(st.sampled_from("abc"), st.integers(0, 6)), max_size=30),
    srcs=st.lists(st.sampled_from("abcz"), max_size=4),
    k=st.integers(0, 6),
)
def test_tickstore_take_all_is_every_pick_or_none(puts, srcs, k):
    """``take_all`` (the agent's one-lock gather) returns what ``get`` of each source at
    exactly tick k returns, in the order asked, or None when one is missing."""
    store = TickStore("me", ["a", "b", "c"])
    for i, (src, tick_) in enumerate(puts):
        store.put(src, tick_, (src, tick_, i))
    got = store.take_all(srcs, k)
    if all(store.has(s, k) for s in srcs):
        assert got == [store.get(s, k) for s in srcs]
    else:
        assert got is None


@unit
def test_tickstore_pick_waits_for_a_late_sample():
    store = TickStore("me", ["a"])
    store.put("a", 0, "zero")
    timer = threading.Timer(0.05, lambda: store.put("a", 1, "one"))
    timer.start()
    assert store.pick("a", 1, timeout=5.0) == ("one", True)
    assert store.pick("a", 2, timeout=0.01) == ("one", False)


@pytest.mark.system
@pytest.mark.timeout(120)
@pytest.mark.parametrize("vid,law", [("auv2", "l1"), ("uav1", "baseline")])
def test_agent_on_a_real_node_commands_what_the_pure_tick_computes(fleet, vid, law):
    """An Agent on a real Node (a client of a loopback router), fed lock-step by a test world
    over Zenoh: obstacles (TRANSIENT_LOCAL), the neighbours' shared states of k - 1, its state
    k; every Command it publishes equals the pure tick's on the same inputs."""
    client, _ = fleet
    spec = msgspec.structs.replace(_spec("containment", vid, law=law), fleet="tick")
    keys = FleetKeys(spec.fleet)
    agent_node = client(vid, callbacks="direct")
    world = client("world")
    got: dict[int, Command] = {}
    cond = threading.Condition()

    def on_cmd(msg: Command, _key: str) -> None:
        with cond:
            got[msg.k] = msg
            cond.notify_all()

    world.subscriber(keys.cmd(vid), Command, topic_profile({}, "cmd"), on_cmd)
    up = threading.Event()
    world.liveliness(keys.alive("agent", vid), lambda _k, alive: up.set() if alive else None)
    obstacles = world.publisher(keys.obstacles, topic_profile({}, "obstacles"))
    obstacles.put(OBSTACLES)
    state_pub = world.publisher(keys.state(vid), topic_profile({}, "state"))
    shared_pubs = {
        n: world.publisher(keys.shared(n), topic_profile({}, "shared")) for n in spec.neighbours
    }
    agent = Agent(agent_node, spec, build_controller(spec))
    runner = threading.Thread(target=agent.run, daemon=True)
    runner.start()
    try:
        assert up.wait(20), "agent's liveliness token never seen"
        assert wait_until(lambda: len(agent.obstacles) == 2, timeout=20)
        st_, params = _pure(spec)
        ticks = 80
        for state, shared, gone in _run(spec, 7, ticks):
            for m in shared:
                shared_pubs[m.id].put(m)
            state_pub.put(state)
            u, _ = tick.tick(st_, TickInputs(state, _nbrs(spec, shared, gone), TABLE), params)
            with cond:
                assert cond.wait_for(lambda k=state.k: k in got, timeout=20), state.k
            assert got[state.k] == Command(k=state.k, t=state.t, id=vid, u=u), state.k
        assert sorted(got) == list(range(1, ticks + 1))
    finally:
        agent.stop()
        runner.join(timeout=10)
    assert not runner.is_alive()
