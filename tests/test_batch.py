"""Hosts that batch (issue 23.1, agents/host.py) and the router off the lock-step path (23.2).
With K agents per process the world puts one States per host and tick, a host one Commands and
one SharedStates batch, neighbours on a host get shared states in process.

- lock-step trajectories equal those of one process per agent, array by array (containment with
  and without a shared session; a swarm whose last host is short, and --no-batch);
- the per-vehicle keys are still there for the tools: topic list / echo of state, cmd and shared
  on a batched realtime fleet, with the lock-step traffic through the router or peer to peer;
- the batcher's rule (one batch per tick holding exactly the agents the world served, in tick
  order, shared states delivered in process), over generated interleavings.
"""

from __future__ import annotations

import json
import subprocess
from collections.abc import Iterator
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import msgspec
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from zfleet.agents.host import BatchedNode, Batcher, host_name
from zfleet.middleware.fleet.keys import FleetKeys, host_groups
from zfleet.middleware.fleet.messages import (
    Command,
    Commands,
    SharedState,
    SharedStates,
    States,
    VehicleState,
)
from zfleet.middleware.fleet.tickstore import TickStore

from .conftest import ZFLEET, assert_no_orphans, run_zfleet
from .live_run import registered_fleet

POINT = ["--set", "models.uav=point", "--set", "models.auv=point"]


# ---- lock-step: batched K = one process per agent, bit for bit -------------------------------
def _run(out: Path, scenario: str, args: list[str]) -> dict[str, Any]:
    r = run_zfleet(["run", scenario, "--out", str(out), "--no-report", *args], timeout=240)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    assert_no_orphans(out)
    return json.loads((out / "metrics.json").read_text())


def _assert_same_arrays(a: Path, b: Path) -> None:
    x, y = np.load(a / "trajectories.npz"), np.load(b / "trajectories.npz")
    assert sorted(x.files) == sorted(y.files)
    for name in x.files:  # NaN rows (a leader's desired point) are equal NaN rows
        assert x[name].shape == y[name].shape, name
        assert np.array_equal(x[name], y[name], equal_nan=x[name].dtype.kind == "f"), name


@pytest.mark.system
def test_containment_batched_hosts_equal_one_process_per_agent(tmp_path):
    """Three runs: one process per agent; 4 a host sharing a session, through the router; 3 a
    host, a session each, peer to peer (the router off the lock-step path)."""
    common = ["--duration", "1.5"]
    m1 = _run(tmp_path / "k1", "containment", [*common, "--agents-per-process", "1"])
    m4 = _run(
        tmp_path / "k4", "containment", [*common, "--agents-per-process", "4", "--share-session"]
    )
    m3 = _run(
        tmp_path / "k3", "containment", [*common, "--agents-per-process", "3", "--data-path", "p2p"]
    )
    for m in (m1, m4, m3):
        assert m["complete"] and m["late_commands"] == 0 and m["ticks"] == 150
        assert m["rejected"] == 0 and m["decode_errors"] == 0
        # none twice, none lost
        assert all(a["commands"] == 150 for a in m["per_agent"].values())
        assert all(not a["counters"].get("neighbour_timeouts") for a in m["per_agent"].values())
    _assert_same_arrays(tmp_path / "k1", tmp_path / "k4")
    _assert_same_arrays(tmp_path / "k1", tmp_path / "k3")
    pids = json.loads((tmp_path / "k4" / "pids.json").read_text())
    assert set(pids) == {"world", "agents-0", "agents-1", "agents-2"}  # 9 vehicles, 4 a host


@pytest.mark.system
def test_swarm_batched_hosts_equal_one_process_per_agent(tmp_path):
    common = ["--set", "swarm.followers=8", "--duration", "2", *POINT]
    _run(tmp_path / "k1", "swarm", [*common, "--agents-per-process", "1"])
    m = _run(tmp_path / "k5", "swarm", [*common, "--agents-per-process", "5", "--share-session"])
    assert m["late_commands"] == 0 and m["ticks"] == 100  # hosts of 5, 5 and 2 vehicles
    _run(
        tmp_path / "nb",
        "swarm",
        [*common, "--agents-per-process", "5", "--share-session", "--no-batch"],
    )
    _assert_same_arrays(tmp_path / "k1", tmp_path / "k5")
    _assert_same_arrays(tmp_path / "k1", tmp_path / "nb")


def _faulty(tmp_path: Path, body: str) -> str:
    f = tmp_path / "s.toml"
    f.write_text('extends = "formation"\nname = "batch-faults"\n' + body)
    return str(f)


@pytest.mark.system
def test_drops_and_delays_batched_equal_one_process_per_agent(tmp_path):
    """World -> agent drops leave agents out of their host's States (a batch then holds only
    the agents served); agent -> agent drops and a delayed command link apply where the
    samples are used, as with one process per agent."""
    sc = _faulty(
        tmp_path,
        """
[[faults]]
kind = "drop"
links = ["world->auv2", "uav1->auv*", "auv1->*"]
rate = 0.3
start = 0.5
duration = 1.5

[[faults]]
kind = "delay"
links = ["auv3->world"]
delay = 0.05
start = 0.5
duration = 1.5
""",
    )
    common = ["--duration", "2.5", *POINT]
    m1 = _run(tmp_path / "k1", sc, common)
    m2 = _run(tmp_path / "k2", sc, [*common, "--agents-per-process", "2", "--share-session"])
    _assert_same_arrays(tmp_path / "k1", tmp_path / "k2")
    for m in (m1, m2):
        assert m["late_commands"] == 0 and m["complete"]
    assert m1["faults"]["dropped_messages"] > 20
    assert m1["faults"]["dropped_messages"] == m2["faults"]["dropped_messages"]
    assert m1["faults"]["held_commands"] == m2["faults"]["held_commands"] > 0


@pytest.mark.system
def test_a_frozen_batched_host_is_held_for_as_an_unbatched_one(tmp_path):
    """A freeze of auv3 stops its host (auv2, auv3) at a lock-step hold, batched or not: the
    same ticks held, the same uncontrolled ticks, the same trajectories."""
    sc = _faulty(
        tmp_path,
        """
[[faults]]
kind = "freeze"
agents = ["auv3"]
start = 1.0
duration = 0.3
""",
    )
    common = ["--duration", "2", "--agents-per-process", "2", *POINT]
    mb = _run(tmp_path / "b", sc, common)
    mn = _run(tmp_path / "n", sc, [*common, "--no-batch"])
    _assert_same_arrays(tmp_path / "b", tmp_path / "n")
    for m in (mb, mn):
        assert m["complete"] and m["faults"]["holds"] == [100, 130]
        ticks = {a: row["uncontrolled_ticks"] for a, row in m["per_agent"].items()}
        assert ticks == {"uav1": 0, "auv1": 0, "auv2": 30, "auv3": 30}


# ---- what a user sees: the per-vehicle keys, on demand ----------------------------------------
@pytest.fixture(scope="module", params=["router", "p2p"])
def batched(
    request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory
) -> Iterator[dict[str, str]]:
    """A realtime formation fleet, 2 agents per host, registered in a private registry; its
    lock-step traffic through the router or peer to peer (the tools attach to the router)."""
    extra = ["--agents-per-process", "2", "--share-session", "--data-path", request.param]
    with registered_fleet(tmp_path_factory.mktemp("batched"), extra) as (env, _out):
        yield env


def _tool(args: list[str], env: dict[str, str]) -> subprocess.CompletedProcess[str]:
    return subprocess.run([*ZFLEET, *args], capture_output=True, text=True, timeout=60, env=env)


@pytest.mark.system
def test_topic_list_shows_the_per_vehicle_keys_and_the_batches(batched):
    r = _tool(["topic", "list", "-v"], batched)
    assert r.returncode == 0, r.stderr
    for line in (
        "zfleet/default/state/auv1 [VehicleState] 1 writer(s)",
        "zfleet/default/cmd/auv1 [Command] 1 writer(s)",
        "zfleet/default/shared/auv1 [SharedState] 1 writer(s)",
        "zfleet/default/batch/states/agents-0 [States] 1 writer(s)",
        "zfleet/default/batch/cmds/agents-0 [Commands] 1 writer(s)",
    ):
        assert line in r.stdout, r.stdout


@pytest.mark.system
@pytest.mark.parametrize("topic", ["state", "cmd", "shared"])
def test_echo_of_a_per_vehicle_key_sees_consecutive_ticks(batched, topic):
    r = _tool(["topic", "echo", f"zfleet/default/{topic}/auv2", "--count", "5"], batched)
    assert r.returncode == 0, r.stderr
    samples = [json.loads(x) for x in r.stdout.splitlines()]
    assert len(samples) == 5 and all(s["data"]["id"] == "auv2" for s in samples)
    ks = [s["data"]["k"] for s in samples]
    assert ks == list(range(ks[0], ks[0] + 5)), ks  # every tick from the moment it attached


@pytest.mark.system
def test_echo_of_a_batch_decodes_it(batched):
    r = _tool(["topic", "echo", "zfleet/default/batch/states/agents-1", "--count", "2"], batched)
    assert r.returncode == 0, r.stderr
    data = [json.loads(x)["data"] for x in r.stdout.splitlines()]
    # formation: uav1, auv1 | auv2, auv3
    assert [[s["id"] for s in d["states"]] for d in data] == [["auv2", "auv3"]] * 2


# ---- the batcher's rule ------------------------------------------------------------------------
class _Pub:
    def __init__(self, key: str, sink: list[tuple[str, Any]]) -> None:
        self.key, self._sink = key, sink

    def put(self, msg: Any) -> bool:
        self._sink.append((self.key, msg))
        return True


class _FakeNode:
    """Records what a Batcher publishes and subscribes (the rule, not the network, is tested)."""

    def __init__(self) -> None:
        self.sent: list[tuple[str, Any]] = []
        self.subs: dict[str, Any] = {}
        self.counters = SimpleNamespace(add=lambda *_a: None)
        self.ratelog = SimpleNamespace(warning=lambda *_a: None)

    def publisher(self, key: str, _qos: object) -> _Pub:
        return _Pub(key, self.sent)

    def subscriber(self, key: str, _tp: type, _qos: object, cb: Any) -> None:
        self.subs[key] = cb


def _spec(vid: str, neighbours: tuple[str, ...]) -> Any:
    return SimpleNamespace(id=vid, fleet="default", qos={}, neighbours=neighbours)


@pytest.mark.unit
@settings(max_examples=60, deadline=None)
@given(st.data())
def test_one_batch_per_tick_with_exactly_the_served_agents(data):
    n_host = data.draw(st.integers(1, 5), label="agents on the host")
    fleet = [f"a{i}" for i in range(n_host + 2)]  # two more on another host
    mine = fleet[:n_host]
    groups = host_groups(fleet, n_host)
    assert host_name(fleet, mine, n_host) == "agents-0"
    node = _FakeNode()
    specs = [_spec(v, tuple(x for x in fleet if x != v)) for v in mine]
    b = Batcher(node, "agents-0", specs, fleet, n_host)  # type: ignore[arg-type]
    k = FleetKeys("default")
    others = [h for h in groups if h != "agents-0"]
    assert set(node.subs) == {k.host_states("agents-0"), *(k.host_shares(h) for h in others)}
    got: dict[str, list[tuple[str, int]]] = {v: [] for v in mine}
    # every agent listens to every other one's shared state: by a callback, and (as an Agent
    # on a BatchedNode does) by its neighbour store, fed by the host directly
    stores = {v: TickStore(v, [x for x in fleet if x != v]) for v in mine}
    for v in mine:
        proxy = BatchedNode(node, b, v)  # type: ignore[arg-type]
        for src in fleet:
            if src != v:
                b.shared_cbs.setdefault(src, []).append(
                    lambda m, key, v=v: got[v].append((m.id, m.k))
                )
                assert proxy.feed_shared(src, stores[v])
        assert not proxy.feed_shared("not-in-the-fleet", stores[v])
    ticks = data.draw(st.integers(1, 4), label="ticks")
    for tick in range(ticks):
        served = data.draw(st.lists(st.sampled_from(mine), unique=True), label=f"served {tick}")
        states = tuple(
            VehicleState(k=tick, t=0.0, id=v, kind="auv", position=(0.0,) * 3, velocity=(0.0,) * 3)
            for v in mine
            if v in served
        )
        b.state_cbs.update({v: lambda *_a: None for v in mine})
        node.subs[k.host_states("agents-0")](
            States(k=tick, t=0.0, host="agents-0", states=states), k.host_states("agents-0")
        )
        # each served agent shares, then commands; the agents interleave at random
        steps = [(v, "shared") for v in served] + [(v, "cmd") for v in served]
        order: list[tuple[str, str]] = []
        for v, what in data.draw(st.permutations(steps), label=f"order {tick}"):
            if (v, "shared") not in order:  # an agent's share comes before its command
                order.append((v, "shared"))
            if what == "cmd":
                order.append((v, what))
        for v, what in order:
            if what == "shared":
                b.add_shared(
                    SharedState(k=tick, t=0.0, id=v, position=(0.0,) * 3, velocity=(0.0,) * 3)
                )
            else:
                b.add_command(Command(k=tick, t=0.0, id=v, u=(0.0,)))
        for h in others:
            remote = SharedStates(
                k=tick,
                host=h,
                shared=tuple(
                    SharedState(k=tick, t=0.0, id=v, position=(0.0,) * 3, velocity=(0.0,) * 3)
                    for v in groups[h]
                ),
            )
            node.subs[k.host_shares(h)](remote, k.host_shares(h))
        cmds = [m for key, m in node.sent if isinstance(m, Commands) and m.k == tick]
        shares = [m for key, m in node.sent if isinstance(m, SharedStates) and m.k == tick]
        if served:
            assert len(cmds) == 1 and sorted(c.id for c in cmds[0].commands) == sorted(served)
            assert len(shares) == 1 and sorted(s.id for s in shares[0].shared) == sorted(served)
        else:
            assert not cmds and not shares
        for v in mine:  # in process from the host, from the batch of the other host
            want = sorted(
                [(s, tick) for s in served if s != v] + [(s, tick) for s in fleet[n_host:]]
            )
            assert sorted(x for x in got[v] if x[1] == tick) == want
            have = [(src, tick) for src in fleet if src != v and stores[v].has(src, tick)]
            assert sorted(have) == want
    ks = [m.k for _key, m in node.sent if isinstance(m, Commands)]
    assert ks == sorted(ks)


@pytest.mark.unit
def test_a_batch_is_refused_naming_the_bad_host():
    with pytest.raises(msgspec.ValidationError, match="host"):
        msgspec.msgpack.decode(
            msgspec.msgpack.encode({"k": 0, "host": "a b", "commands": []}), type=Commands
        )


@pytest.mark.unit
def test_ids_that_are_not_one_host_are_refused():
    with pytest.raises(ValueError, match="not one host of --batch 2"):
        host_name(["a", "b", "c"], ["b", "c"], 2)


class _Matching:
    """The Zenoh publisher behind a fake one: its matching status and listener (what Demand
    reads), switched by the test as a subscriber would attach or leave."""

    def __init__(self) -> None:
        self.matching_status = SimpleNamespace(matching=False)
        self.listeners: list[Any] = []

    def declare_matching_listener(self, cb: Any) -> Any:
        self.listeners.append(cb)
        return SimpleNamespace(undeclare=lambda: self.listeners.remove(cb))

    def set(self, matching: bool) -> None:
        self.matching_status.matching = matching
        for cb in list(self.listeners):
            cb(SimpleNamespace(matching=matching))


class _DemandNode(_FakeNode):
    def __init__(self) -> None:
        super().__init__()
        self.raw: dict[str, _Matching] = {}

    def publisher(self, key: str, _qos: object) -> _Pub:
        pub = _Pub(key, self.sent)
        pub._pub = self.raw.setdefault(key, _Matching())  # type: ignore[attr-defined]
        return pub


@pytest.mark.unit
@settings(max_examples=30, deadline=None)
@given(watched=st.lists(st.booleans(), min_size=1, max_size=6))
def test_the_only_host_puts_its_shared_batch_only_while_watched(watched):
    """One host for the whole fleet: no agent reads its SharedStates batch (each gets the
    shared states in process), so it is put only while a reader matches it (an echo, a bag);
    the commands batch and the in-process delivery go on at every tick."""
    fleet = ["a0", "a1", "a2"]
    node = _DemandNode()
    b = Batcher(
        node, "agents-0", [_spec(v, tuple(x for x in fleet if x != v)) for v in fleet], fleet, 3
    )  # type: ignore[arg-type]
    k = FleetKeys("default")
    assert set(node.subs) == {k.host_states("agents-0")}  # no other host to listen to
    stores = {v: TickStore(v, [x for x in fleet if x != v]) for v in fleet}
    for v in fleet:
        for src in fleet:
            if src != v:
                b.shared_stores.setdefault(src, []).append(stores[v])
    b.state_cbs.update({v: lambda *_a: None for v in fleet})
    for tick, on in enumerate(watched):
        node.raw[k.host_shares("agents-0")].set(on)
        node.subs[k.host_states("agents-0")](
            States(
                k=tick,
                t=0.0,
                host="agents-0",
                states=tuple(
                    VehicleState(
                        k=tick, t=0.0, id=v, kind="auv", position=(0.0,) * 3, velocity=(0.0,) * 3
                    )
                    for v in fleet
                ),
            ),
            k.host_states("agents-0"),
        )
        for v in fleet:
            b.add_shared(SharedState(k=tick, t=0.0, id=v, position=(0.0,) * 3, velocity=(0.0,) * 3))
            b.add_command(Command(k=tick, t=0.0, id=v, u=(0.0,)))
        shares = [m for _key, m in node.sent if isinstance(m, SharedStates) and m.k == tick]
        cmds = [m for _key, m in node.sent if isinstance(m, Commands) and m.k == tick]
        assert len(cmds) == 1 and len(cmds[0].commands) == 3
        assert len(shares) == (1 if on else 0)
        if on:
            assert sorted(s.id for s in shares[0].shared) == fleet
        for v in fleet:  # the neighbours on the host: in process, watched or not
            assert all(stores[v].has(src, tick) for src in fleet if src != v)
    b.close_demand()
    assert not node.raw[k.host_shares("agents-0")].listeners


@pytest.mark.system
def test_the_only_hosts_shared_batch_reaches_an_echo(tmp_path):
    """The whole formation on one host: its SharedStates batch has no fleet reader and is put
    on demand; an echo attaching to it gets every tick from then on, as for a per-vehicle key."""
    extra = ["--agents-per-process", "4", "--share-session"]
    with registered_fleet(tmp_path, extra) as (env, _out):
        r = _tool(["topic", "echo", "zfleet/default/batch/shares/agents-0", "--count", "4"], env)
    assert r.returncode == 0, r.stderr
    data = [json.loads(x)["data"] for x in r.stdout.splitlines()]
    ks = [d["k"] for d in data]
    assert ks == list(range(ks[0], ks[0] + 4)), ks
    assert all(
        sorted(s["id"] for s in d["shared"]) == ["auv1", "auv2", "auv3", "uav1"] for d in data
    )
