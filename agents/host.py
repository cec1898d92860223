"""The multi-agent host: K agents in one process (``zfleet agents``), and what they share.

:class:`Host` runs the K agents of one process, each its own :class:`~zfleet.agents.agent.Agent`
on its own ``Node`` (one Zenoh session each, or one for the host with ``share_session``) and
its own thread. :class:`HostFeeds` subscribes once per host to the world-wide topics and hands
them to each agent in-process.

**Batching** (issue 23.1; ``batch`` = K, the launcher's grouping, ``keys.host_groups``): the
world puts one :class:`States` per host and tick on ``batch/states/<host>``; the host puts one
:class:`Commands` and one :class:`SharedStates` per tick on ``batch/cmds/<host>`` and
``batch/shares/<host>``, and a shared state reaches the neighbours on the same host in process.
The agents do not know: each gets a :class:`BatchedNode` that routes its own state, command
and shared-state entities and its neighbours' shared-state subscriptions to the host's
:class:`Batcher` and everything else to its real ``Node`` (one thing the agent asks of it:
``feed_shared``, so the host puts the neighbours' shared states straight into the agent's
neighbour store, a put per delivery instead of a callback that checks the key first). The
per-vehicle keys stay declared and are put on demand (``middleware/dds/demand.py``) for
observers, tools and the bridges, and so is the SharedStates batch of a fleet's only host
(no agent reads it). An agent uses exactly tick k - 1 of every neighbour whichever
way it came, so lock-step trajectories are those of one process per agent, bit for bit
(tests/test_batch.py).
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable, Sequence
from typing import Any, cast

from zfleet.middleware.dds.demand import Demand
from zfleet.middleware.dds.pubsub import Node, Publisher
from zfleet.middleware.dds.qos import CONTROL, QoSProfile
from zfleet.middleware.fleet.exitcodes import ExitCode
from zfleet.middleware.fleet.keys import FleetKeys, host_groups
from zfleet.middleware.fleet.messages import (
    ChaosRequest,
    Command,
    Commands,
    Obstacles,
    Roster,
    SharedState,
    SharedStates,
    States,
    VehicleState,
    WorldStatus,
)
from zfleet.middleware.fleet.startup import freeze_start_up_objects
from zfleet.middleware.fleet.tickstore import TickStore
from zfleet.middleware.fleet.topics import topic_profile

from .agent import Agent
from .control import Cascade
from .spec import AgentSpec

log = logging.getLogger("zfleet.agent")
StateCallback = Callable[[VehicleState, str], None]
SharedCallback = Callable[[SharedState, str], None]


def host_name(fleet_ids: Sequence[str], ids: Sequence[str], batch: int) -> str:
    """The name of the host of ``ids`` in the launcher's grouping of ``fleet_ids`` by ``batch``
    (``agents-<n>``); ValueError naming the ids when they are not one of its groups."""
    for name, members in host_groups(list(fleet_ids), batch).items():
        if members == list(ids):
            return name
    raise ValueError(
        f"--ids {','.join(ids)}: not one host of --batch {batch} (the launcher "
        f"hosts the scenario's vehicles {batch} per process, in scenario order)"
    )


class Batcher:
    """A host's per-tick batches (see the module): the States subscription, the Commands and
    SharedStates writers, in-process delivery of shared states, and the subscriptions to the
    other hosts' SharedStates its agents need.

    A tick's batch goes out when every agent the world served at that tick (the ids in its
    :class:`States`) has put its sample; a batch still incomplete when a later tick's sample
    comes in (an agent skipped a tick) goes out as it is, first."""

    def __init__(
        self,
        node: Node,
        name: str,
        specs: Sequence[AgentSpec],
        fleet_ids: Sequence[str],
        batch: int,
    ) -> None:
        spec0 = specs[0]
        self.node = node
        self.name = name
        self.keys = k = FleetKeys(spec0.fleet)
        self.members = [s.id for s in specs]
        self.host_of = {
            vid: h for h, ids in host_groups(list(fleet_ids), batch).items() for vid in ids
        }

        def q(topic: str) -> QoSProfile:
            return topic_profile(spec0.qos, topic)

        self.state_cbs: dict[str, StateCallback] = {}
        self.shared_cbs: dict[str, list[SharedCallback]] = {}
        # vehicle id -> the tick stores of the agents here that use its shared state: filled
        # directly (no subscription callback, no key check: a batch's ids are checked here)
        self.shared_stores: dict[str, list[TickStore]] = {}
        self._state_key = {vid: k.state(vid) for vid in self.members}
        self._shared_key: dict[str, str] = {}
        self._lock = threading.Lock()
        self._expect: dict[int, int] = {}  # tick -> how many agents the world served at it
        self._cmds: dict[int, list[Command]] = {}
        self._shared: dict[int, list[SharedState]] = {}
        self.cmd_pub = node.publisher(k.host_cmds(name), q("cmd"))
        self.shared_pub = node.publisher(k.host_shares(name), q("shared"))
        # the only host of the fleet: no agent reads its shared-state batch (they all get the
        # shared states in process), so it is put only while an observer or a bag matches it,
        # like the per-vehicle keys: a put and a sender-thread hop per tick less
        self.shared_demand = (
            Demand(self.shared_pub) if self.host_of.keys() <= set(self.members) else None
        )
        # the other hosts whose agents ours listen to: subscribed now, before any agent's
        # liveliness token, so nothing of tick 0 can be missed
        remote = sorted(
            {self.host_of[n] for s in specs for n in s.neighbours if n in self.host_of} - {name}
        )
        for h in remote:
            node.subscriber(k.host_shares(h), SharedStates, q("shared"), self._on_remote)
        node.subscriber(k.host_states(name), States, q("state"), self._on_states)

    # ---- inbound ---------------------------------------------------------------------------
    def _on_states(self, msg: States, key: str) -> None:
        if msg.host != self.name or FleetKeys.last_chunk(key) != self.name:
            self.node.counters.add("rejected")
            self.node.ratelog.warning("states", "States on %s claims host %r", key, msg.host)
            return
        cbs = self.state_cbs
        served = [s for s in msg.states if s.id in cbs]
        if len(served) != len(msg.states):
            self.node.counters.add("rejected", len(msg.states) - len(served))
        with self._lock:
            self._expect[msg.k] = len(served)
        for s in served:
            cbs[s.id](s, self._state_key[s.id])

    def _on_remote(self, msg: SharedStates, key: str) -> None:
        host = FleetKeys.last_chunk(key)
        if msg.host != host:
            self.node.counters.add("rejected")
            self.node.ratelog.warning("shared", "SharedStates on %s claims host %r", key, msg.host)
            return
        for s in msg.shared:
            if self.host_of.get(s.id) != host:  # not one of that host's vehicles
                self.node.counters.add("rejected")
                self.node.ratelog.warning("shared", "SharedStates of %s carries %r", host, s.id)
                continue
            self._deliver(s)

    def _deliver(self, s: SharedState) -> None:
        stores = self.shared_stores.get(s.id)
        if stores:
            for store in stores:
                store.put(s.id, s.k, s)
        cbs = self.shared_cbs.get(s.id)
        if cbs:
            key = self._shared_key.get(s.id)
            if key is None:
                key = self._shared_key.setdefault(s.id, self.keys.shared(s.id))
            for cb in cbs:
                cb(s, key)

    # ---- outbound --------------------------------------------------------------------------
    def add_command(self, msg: Command) -> None:
        self._add(self._cmds, msg, self._put_cmds, last=True)

    def add_shared(self, msg: SharedState) -> None:
        self._deliver(msg)  # neighbours on this host: at once, in process
        d = self.shared_demand
        if d is None or d.wanted or self._shared:  # (a batch begun while watched: finished)
            self._add(self._shared, msg, self._put_shared, last=False)

    def _add(
        self,
        buckets: dict[int, list[Any]],
        msg: Any,
        put: Callable[[int, list[Any]], None],
        last: bool,
    ) -> None:
        """``last``: the command batch, the tick's last (an agent shares before it commands),
        whose flush ends the tick's expectation."""
        k = msg.k
        with self._lock:  # puts inside: batches leave in tick order
            if buckets and (len(buckets) > 1 or k not in buckets):
                for old in sorted(b for b in buckets if b < k):
                    put(old, buckets.pop(old))  # an agent skipped that tick
            bucket = buckets.setdefault(k, [])
            bucket.append(msg)
            if len(bucket) >= self._expect.get(k, len(self.members)):
                put(k, buckets.pop(k))
                if last:
                    for t in [t for t in self._expect if t <= k]:
                        del self._expect[t]

    def _put_cmds(self, k: int, cmds: list[Command]) -> None:
        self.cmd_pub.put(Commands(k=k, host=self.name, commands=tuple(cmds)))

    def _put_shared(self, k: int, shared: list[SharedState]) -> None:
        self.shared_pub.put(SharedStates(k=k, host=self.name, shared=tuple(shared)))

    def close_demand(self) -> None:
        if self.shared_demand is not None:
            self.shared_demand.close()


class _Slot:
    """An agent's command or shared-state writer under batching: into the host's batch, and on
    the per-vehicle key while someone reads it."""

    def __init__(self, add: Callable[[Any], None], real: Publisher[Any]) -> None:
        self._add = add
        self.real = real
        self.demand = Demand(real)

    def put(self, msg: Any) -> bool:
        self._add(msg)
        if self.demand.wanted:
            return self.real.put(msg)
        return True


class BatchedNode:
    """An agent's ``Node`` under batching: its own state, command and shared-state entities and
    its neighbours' shared-state subscriptions go to the host's :class:`Batcher`; everything
    else (diagnostics, roster, chaos, liveliness, counters) is the real node's."""

    def __init__(self, node: Node, batcher: Batcher, vid: str) -> None:
        self._node = node
        self._batcher = batcher
        k = batcher.keys
        self._cmd, self._shared_own, self._state = k.cmd(vid), k.shared(vid), k.state(vid)
        self._shared_prefix = k.shared("")
        self.slots: list[_Slot] = []

    def __getattr__(self, name: str) -> Any:
        return getattr(self._node, name)

    def publisher(self, key: str, qos: QoSProfile, *args: Any, **kwargs: Any) -> Any:
        real = self._node.publisher(key, qos, *args, **kwargs)
        b = self._batcher
        if key == self._cmd:
            slot = _Slot(b.add_command, real)
        elif key == self._shared_own:
            slot = _Slot(b.add_shared, real)
        else:
            return real
        self.slots.append(slot)
        return slot

    def subscriber(
        self,
        key: str,
        msg_type: type,
        qos: QoSProfile,
        callback: Callable[[Any, str], None] | None = None,
        *args: Any,
        **kwargs: Any,
    ) -> Any:
        b = self._batcher
        if callback is not None and key == self._state:
            b.state_cbs[FleetKeys.last_chunk(key)] = callback
            return None
        if (
            callback is not None
            and key.startswith(self._shared_prefix)
            and FleetKeys.last_chunk(key) in b.host_of
        ):
            b.shared_cbs.setdefault(FleetKeys.last_chunk(key), []).append(callback)
            return None
        return self._node.subscriber(key, msg_type, qos, callback, *args, **kwargs)

    def feed_shared(self, nid: str, store: TickStore) -> bool:
        """Put ``nid``'s shared states straight into ``store`` (an agent's neighbour store)
        instead of a subscription, if ``nid`` is a vehicle of the fleet (True); else False:
        the agent subscribes as usual."""
        b = self._batcher
        if nid not in b.host_of:
            return False
        b.shared_stores.setdefault(nid, []).append(store)
        return True

    def close_demand(self) -> None:
        for s in self.slots:
            s.demand.close()


class Host:
    """The agents of one process: each its own Node and liveliness token, each ``run()`` in its
    own thread. :meth:`stop` (SIGTERM / SIGINT) stops them all; :meth:`run` returns the first
    non-zero agent code (1 if an agent raised), else 0.

    ``open_session(name)`` opens a fleet session under that name (the isolation layer's Zenoh
    ids: an agent's id, ``host-<first id>``). ``batch`` > 0: batches as the module says, with
    ``fleet_ids`` the scenario's vehicle ids in order (ValueError if ``built``'s ids are not
    one host of that grouping)."""

    def __init__(
        self,
        built: Sequence[tuple[AgentSpec, Cascade]],
        open_session: Callable[[str], Any],
        share_session: bool = False,
        batch: int = 0,
        fleet_ids: Sequence[str] = (),
    ) -> None:
        self.built = list(built)
        self.ids = [s.id for s, _ in self.built]
        self._open = open_session
        self.share_session = share_session
        self.batch = batch
        self.fleet_ids = list(fleet_ids)
        self.name = host_name(self.fleet_ids, self.ids, batch) if batch else ""
        self.agents: list[Agent] = []
        self._stopping = threading.Event()
        self.codes: dict[str, int] = {}

    def stop(self) -> None:
        self._stopping.set()
        for a in list(self.agents):
            a.stop()

    def _serve(self, agent: Agent) -> None:
        try:
            self.codes[agent.spec.id] = agent.run()
        except Exception:
            log.exception("%s: agent failed", agent.spec.id)
            self.codes[agent.spec.id] = ExitCode.FAILED

    def run(self) -> int:
        from zfleet.middleware.dds.discovery import Discovery
        from zfleet.middleware.dds.ratelimit import RateLimitedLog
        from zfleet.middleware.fleet.isolation import host_session_name

        ids, built = self.ids, self.built
        threads: list[threading.Thread] = []
        nodes: list[Node] = []
        proxies: list[BatchedNode] = []
        shared = self._open(host_session_name(ids[0])) if self.share_session else None
        # without a shared session, the host's own entities go on the first agent's session:
        # its liveliness token, declared after them on the same link, vouches for them
        first = self._open(ids[0]) if shared is None and self.batch else None
        feeds: HostFeeds | None = None
        batcher: Batcher | None = None
        # one QoS discovery subscription for the whole host (middleware/dds/discovery.py)
        hub = (
            Discovery(shared, RateLimitedLog(logging.getLogger("zfleet.discovery")), watch_all=True)
            if shared is not None
            else None
        )
        try:
            host_session = shared if shared is not None else first
            if host_session is not None:
                host = Node(
                    host_session,
                    f"host-{ids[0]}",
                    owns_session=False,
                    callbacks="direct",
                    discovery=hub,
                )
                nodes.append(host)
                if shared is not None:  # the world-wide topics once per host, not per agent
                    feeds = HostFeeds(host, built[0][0])
                if self.batch:
                    batcher = Batcher(
                        host, self.name, [s for s, _ in built], self.fleet_ids, self.batch
                    )
            for n, (spec, controller) in enumerate(built):
                if self._stopping.is_set():
                    break
                if shared is not None:
                    node = Node(
                        shared, spec.id, owns_session=False, callbacks="direct", discovery=hub
                    )
                else:
                    session = first if n == 0 and first is not None else self._open(spec.id)
                    node = Node(session, spec.id, callbacks="direct")
                nodes.append(node)
                agent_node: Any = node
                if batcher is not None:
                    agent_node = BatchedNode(node, batcher, spec.id)
                    proxies.append(agent_node)
                agent = Agent(cast(Node, agent_node), spec, controller, feeds=feeds)
                self.agents.append(agent)
                if self._stopping.is_set():  # a signal between stop()'s loop and the append
                    agent.stop()
                t = threading.Thread(
                    target=self._serve, args=(agent,), name=f"agent-{spec.id}", daemon=True
                )
                t.start()
                threads.append(t)
            freeze_start_up_objects()
            while any(t.is_alive() for t in threads):
                for t in threads:
                    t.join(timeout=0.2)  # short joins: the main thread keeps handling signals
        finally:
            self.stop()
            for t in threads:
                t.join(timeout=5.0)
            for p in proxies:
                p.close_demand()
            if batcher is not None:
                batcher.close_demand()
            # the host node first: it may live on the first agent's session
            for node in nodes:
                node.close()
            if hub is not None:
                hub.close()
            if shared is not None:
                shared.close()
        failed = [
            self.codes.get(i, ExitCode.FAILED)
            for i in ids[: len(threads)]
            if self.codes.get(i, ExitCode.FAILED) != ExitCode.OK
        ]
        return failed[0] if failed else ExitCode.OK


class HostFeeds:
    """The world-wide topics, subscribed once for all the agents of a host process that share a
    Zenoh session (``zfleet agents --share-session``) and handed to each in-process: obstacles,
    status, chaos requests, rosters, the world's and the agents' liveliness.

    Obstacles and status are TRANSIENT_LOCAL: every subscription to them is an advanced
    subscriber with a history query and publisher detection. At N = 500, one per agent would be
    1,500 history queries to the world at start-up; with this, one per host and topic. The agents'
    liveliness is watched once per host too (``alive/agent/*``; each agent keeps its
    neighbours'), not once per agent and neighbour: 4,500 liveliness interests at N = 500. And
    one chaos and one roster reader per host instead of per agent: at N = 500, 1,000 Zenoh
    subscribers and discovery tokens less at start-up, and no host tells each of its K readers
    of a key about the other N - 1 readers of it (the discovery dispatch grew with N x K).
    Agents added later get the latest value of each at once (the latest roster too: a roster
    is the world's whole view, each agent ignores an older one); a chaos request is an event
    and goes only to the agents there when it arrives.
    """

    def __init__(self, node: Node, spec: AgentSpec) -> None:
        k = FleetKeys(spec.fleet)
        self._lock = threading.Lock()
        self._agents: list[Agent] = []
        # slot -> (the Agent method to call, its arguments): the latest value of each topic
        self._latest: dict[str, tuple[str, tuple[object, ...]]] = {}
        node.subscriber(
            k.obstacles,
            Obstacles,
            topic_profile(spec.qos, "obstacles"),
            lambda m, key: self._fan("obstacles", "_on_obstacles", m, key),
        )
        node.subscriber(
            k.status,
            WorldStatus,
            topic_profile(spec.qos, "status"),
            lambda m, key: self._fan("status", "_on_status", m, key),
        )
        # only this scenario's world token is replayed to agents added later: a foreign one
        # is passed on (each agent logs and ignores it) but not kept
        node.liveliness(
            k.alive("world", "*"),
            lambda key, up: self._fan(
                key if key == k.world_alive else None, "_on_world_alive", key, up
            ),
        )
        node.liveliness(
            k.alive("agent", "*"), lambda key, up: self._fan(key, "_on_agent_alive", key, up)
        )
        node.subscriber(
            k.chaos, ChaosRequest, CONTROL, lambda m, key: self._fan(None, "_on_chaos", m, key)
        )
        node.subscriber(
            k.roster, Roster, CONTROL, lambda m, key: self._fan("roster", "_on_roster", m, key)
        )

    def add(self, agent: Agent) -> None:
        """Feed ``agent`` from now on, starting with the latest value of each topic."""
        with self._lock:
            self._agents.append(agent)
            latest = list(self._latest.values())
        for method, args in latest:
            getattr(agent, method)(*args)

    def _fan(self, slot: str | None, method: str, *args: object) -> None:
        with self._lock:
            if slot is not None:
                self._latest[slot] = (method, args)
            agents = list(self._agents)
        for a in agents:
            getattr(a, method)(*args)
