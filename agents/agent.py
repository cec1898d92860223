"""The agent node: state in, shared state and command out, around the pure tick.

The maths of a tick (guidance, flocking, safety filter, cascade) is ``agents/tick.py``, with no
Node, Zenoh or clock; this module is the protocol around it: subscriptions become the tick's
inputs, the tick runs, its command is published and what it reports is counted and logged.

Lock-step protocol (docs/ARCHITECTURE.md): on the world's state for tick k the agent publishes its
shared state for tick k, then computes its command from its neighbours' shared states of tick
k - 1 (waiting for them up to ``neighbour_timeout``), and publishes the command for tick k.
Using k - 1 for every neighbour, whatever arrived first, is what makes runs bit-reproducible;
the scenario's fault plan (drops, delays, partitions) is applied to those tick indices, so
faulty lock-step runs are reproducible too. In realtime mode it uses the latest neighbour data
it has and never waits. Neighbours whose liveliness token is gone are not waited for; a
follower that loses leaders re-targets to the remaining ones (or its backup leader).

Lock-step process faults: the world's :class:`Roster` (sent at a fault hold, before the states
of tick k) names the agents with no process from k on and the tick each rejoined agent started
at. Absent neighbours produce nothing (never waited for); for a neighbour that (re)joined at j,
and for this agent after its own (re)start at j, the first shared states used are those of j
itself, as at tick 0. The agent acks the roster once its liveliness view agrees.
"""

from __future__ import annotations

import logging
import os
import queue
import threading
import time
from collections.abc import Sequence
from typing import Protocol

import numpy as np

from zfleet.middleware.dds.pubsub import Node
from zfleet.middleware.dds.qos import CONTROL, QoSProfile
from zfleet.middleware.fleet.exitcodes import ExitCode
from zfleet.middleware.fleet.faults import CRASH_EXIT, SELF_CRASH_ENV, FaultPlan
from zfleet.middleware.fleet.keys import FleetKeys
from zfleet.middleware.fleet.messages import (
    AgentDiag,
    ChaosRequest,
    Command,
    Obstacles,
    Roster,
    RosterAck,
    SharedState,
    VehicleState,
    VelocityCommand,
    WorldStatus,
)
from zfleet.middleware.fleet.tickstore import TickStore
from zfleet.middleware.fleet.topics import topic_profile
from zfleet.middleware.models.obstacles import obstacle_array

from . import tick as pure
from .control import Cascade, Reference
from .safety import Filtered
from .spec import AgentSpec
from .tick import NO_OBSTACLES, ExternalCommand, ObstacleTable, TickDiagnostics, TickInputs

log = logging.getLogger("zfleet.agent")
DIAG_EVERY = 100


class Feeds(Protocol):
    """What feeds an agent the topics every agent of a host reads (agents/host.py HostFeeds)."""

    def add(self, agent: Agent) -> None: ...


class Agent:
    """One vehicle's agent on one Zenoh node: the lock-step protocol around the pure tick
    (:func:`zfleet.agents.tick.tick`)."""

    def __init__(
        self, node: Node, spec: AgentSpec, controller: Cascade, feeds: Feeds | None = None
    ) -> None:
        """``feeds``: the host process feeds this agent the world-wide topics (obstacles,
        status, chaos requests, rosters, the world's liveliness) and its neighbours' liveliness
        through a :class:`~zfleet.agents.host.HostFeeds`, instead of the agent subscribing to
        them itself; the agent joins it just before its liveliness token."""
        self.node = node
        self.spec = spec
        self.controller = controller
        self.keys = FleetKeys(spec.fleet)
        # the maths: what never changes, and what the tick keeps from one tick to the next
        self.params = pure.TickParams.from_spec(spec)
        self.tick_state = pure.TickState.initial(self.params, controller)
        self._external: ExternalCommand | None = None  # an external leader's latest command
        self.plan = FaultPlan(spec.faults, seed=spec.seed, dt=spec.dt)
        # a neighbour shares tick k only if the world's state k reached it
        # lock-step fault holds (Roster): neighbours with no process, the [from, to) tick spans
        # each had none, the tick each agent's current incarnation joined at (0: the start)
        self._absent: frozenset[str] = frozenset()
        self._away: dict[str, list[list[int]]] = {}
        self._joined: dict[str, int] = {}
        self._roster_k = -1
        self._roster_lock = threading.Lock()
        self.neighbours = TickStore(
            spec.id,
            spec.neighbours,
            self.plan,
            produced=lambda src, k: (
                not self.plan.dropped("world", src, k) and not self._was_away(src, k)
            ),
        )
        self.alive: set[str] = set(spec.neighbours)  # optimistic until liveliness says more
        self._obstacles: ObstacleTable = NO_OBSTACLES  # replaced whole by _on_obstacles
        self._states: queue.Queue[VehicleState] = queue.Queue()
        self._stop = threading.Event()
        self._serving = threading.Lock()  # one tick at a time: inline or on run()'s thread
        self._last_k = -1
        # (tick, neighbours, their shared states) that _ready() took for gather() at that tick
        self._taken: tuple[int, list[str], list[object]] | None = None
        self._lockstep = spec.mode == "lockstep"
        self._world_done = threading.Event()
        self._world_seen = False
        self._held_logged = False
        self.exit_code = ExitCode.OK
        k = self.keys

        def q(topic: str) -> QoSProfile:
            return topic_profile(spec.qos, topic)

        self.cmd_pub = node.publisher(k.cmd(spec.id), q("cmd"))
        self.shared_pub = node.publisher(k.shared(spec.id), q("shared"))
        self.diag_pub = node.publisher(k.diag(spec.id), q("diag"))
        node.subscriber(k.state(spec.id), VehicleState, q("state"), self._on_state)
        if self.params.external:
            node.subscriber(k.external(spec.id), VelocityCommand, q("external"), self._on_external)
        # a batching host hands the neighbours' shared states to the store itself
        feed = getattr(node, "feed_shared", None)
        for nid in spec.neighbours:
            if feed is None or not feed(nid, self.neighbours):
                node.subscriber(k.shared(nid), SharedState, q("shared"), self._on_shared)
        if feeds is None:
            node.subscriber(k.obstacles, Obstacles, q("obstacles"), self._on_obstacles)
            node.subscriber(k.status, WorldStatus, q("status"), self._on_status)
            node.liveliness(k.alive("world", "*"), self._on_world_alive)
            # one watcher per neighbour, not alive/agent/*: start-up events grow with the
            # graph's edges instead of N^2
            for nid in spec.neighbours:
                node.liveliness(k.alive("agent", nid), self._on_agent_alive)
            node.subscriber(k.chaos, ChaosRequest, CONTROL, self._on_chaos)
            node.subscriber(k.roster, Roster, CONTROL, self._on_roster)
        self.ack_pub = node.publisher(k.roster_ack(spec.id), CONTROL)
        if feeds is not None:
            feeds.add(self)
        # Declared last: when the world sees this token, every subscription above exists
        # (and the host's feeds reach this agent).
        node.declare_token(k.alive("agent", spec.id))

    def _on_external(self, msg: VelocityCommand, _key: str) -> None:
        if msg.id == self.spec.id:
            self._external = ExternalCommand(msg.velocity[0], msg.velocity[1], time.monotonic())
            self.node.counters.add("external_commands")

    def _on_state(self, msg: VehicleState, _key: str) -> None:
        """The world's state for a tick. Served right here, on the thread that received it,
        when nothing has to be waited for (lock-step: every live neighbour's tick k - 1 is in);
        otherwise queued for run()'s thread, which may wait. Inline saves two thread hand-offs
        per tick (docs/adr/0004-threads.md)."""
        if not self._stop.is_set() and self._serving.acquire(blocking=False):
            try:
                if self._states.empty() and self._ready(msg.k):
                    self._serve(msg)
                    return
            finally:
                self._serving.release()
        self._states.put(msg)

    def _want(self, nid: str, k: int) -> int:
        """The tick of ``nid``'s shared state used at tick k: k - 1, but never one before the
        neighbour's or this agent's (re)start (there, as at tick 0, the same tick)."""
        if not self._joined:
            return max(k - 1, 0)
        return max(k - 1, self._joined.get(nid, 0), self._joined.get(self.spec.id, 0))

    def _was_away(self, src: str, k: int) -> bool:
        spans = self._away.get(src)
        return spans is not None and any(a <= k < b for a, b in spans)

    def _present(self) -> list[str]:
        """Neighbours to use: liveliness up and not absent by the roster."""
        alive, absent = self.alive, self._absent
        return [n for n in self.spec.neighbours if n in alive and n not in absent]

    def _on_roster(self, msg: Roster, _key: str) -> None:
        # applied on a thread of its own: it may wait for liveliness, which arrives on the
        # Zenoh thread this callback runs on
        threading.Thread(
            target=self._apply_roster, args=(msg,), daemon=True, name=f"roster-{self.spec.id}"
        ).start()

    def _apply_roster(self, msg: Roster) -> None:
        spec = self.spec
        absent, joined = set(msg.absent), dict(msg.joined)
        # neighbours that (re)joined now: wait until liveliness shows them (bounded), or a
        # late "up" would change which neighbours the next ticks use
        need = [n for n in spec.neighbours if joined.get(n) == msg.k and n not in absent]
        end = time.monotonic() + spec.neighbour_timeout + 10.0
        while any(n not in self.alive for n in need) and time.monotonic() < end:
            time.sleep(0.005)
        with self._roster_lock:
            if msg.k <= self._roster_k:
                return  # an older roster (e.g. buffered while this process was frozen)
            self._roster_k = msg.k
            with self._serving:  # between ticks
                for n in spec.neighbours:
                    spans = self._away.setdefault(n, [])
                    if n in absent and n not in self._absent:
                        spans.append([msg.k, 2**62])
                    elif n not in absent and n in self._absent and spans:
                        spans[-1][1] = msg.k
                self._absent = frozenset(absent)
                self._joined = joined
        if spec.id not in absent:
            self.ack_pub.put(RosterAck(k=msg.k, id=spec.id))

    def _ready(self, k: int) -> bool:
        if not self._lockstep:
            return True  # realtime never waits for neighbours
        store = self.neighbours
        if self.plan.empty and not self._joined:
            # every wanted tick is k - 1 (a profile: 14 % of a host's GIL time)
            present = self._present()
            if self._away:
                return store.has_all(present, max(k - 1, 0))
            # what gather() would take: taken now, under the same lock, and kept for it
            got = store.take_all(present, max(k - 1, 0))
            if got is None:
                return False
            self._taken = (k, present, got)
            return True
        for nid in self._present():
            tick = store.wanted_tick(nid, self._want(nid, k))
            if tick is not None and not store.has(nid, tick):
                return False
        return True

    def _serve(self, state: VehicleState) -> None:
        if state.k <= self._last_k:
            self.node.counters.add("stale_states")
            return
        self._last_k = state.k
        self.step(state)
        if state.k % DIAG_EVERY == 0:
            self._send_diag(state, final=False)

    def _on_shared(self, msg: SharedState, key: str) -> None:
        if msg.id != FleetKeys.last_chunk(key):
            self.node.counters.add("rejected")
            self.node.ratelog.warning("shared-id", "shared state on %s claims id %r", key, msg.id)
            return
        self.neighbours.put(msg.id, msg.k, msg)

    def _on_chaos(self, msg: ChaosRequest, _key: str) -> None:
        if msg.fault.kind in ("drop", "delay", "partition"):
            self.plan.add(msg.fault)
            log.warning("%s: runtime fault %s from %s", self.spec.id, msg.fault.kind, msg.origin)
        elif (
            msg.fault.kind == "crash"
            and self.spec.id in msg.fault.agents
            and os.environ.get(SELF_CRASH_ENV) == "1"
        ):
            # No launcher holds this process's pid (a container): crash it here. os._exit,
            # as PID 1 of a container ignores a SIGKILL it sends itself.
            log.warning(
                "%s: chaos kill from %s: exiting with %d", self.spec.id, msg.origin, CRASH_EXIT
            )
            logging.shutdown()
            os._exit(CRASH_EXIT)

    def _on_agent_alive(self, key: str, up: bool) -> None:
        aid = FleetKeys.last_chunk(key)
        if aid not in self.spec.neighbours:
            return
        if up:
            self.alive.add(aid)
        else:
            self.alive.discard(aid)
            # once the world is done, neighbours leaving is the normal end of the run
            level = logging.DEBUG if self._world_done.is_set() else logging.WARNING
            log.log(level, "%s: neighbour %s lost (liveliness)", self.spec.id, aid)

    def _on_obstacles(self, msg: Obstacles, _key: str) -> None:
        self._obstacles = ObstacleTable.of(obstacle_array(msg.obstacles))

    @property
    def obstacles(self) -> np.ndarray:
        """The obstacles this agent knows, (n, COLUMNS)."""
        return self._obstacles.array

    def _on_status(self, msg: WorldStatus, _key: str) -> None:
        if msg.state in ("done", "failed"):
            self._world_done.set()
            self.stop()

    def _on_world_alive(self, key: str, up: bool) -> None:
        if key != self.keys.world_alive:  # not this scenario's world: never a reason to stop
            self.node.ratelog.warning(
                "foreign-world",
                "%s: ignoring world token %s %s (following %s)",
                self.spec.id,
                key,
                "declared" if up else "undeclared",
                self.keys.world_alive,
            )
            return
        if up:
            self._world_seen = True
        elif self._world_seen and not self._world_done.is_set():
            # the token can vanish just before the world's "done" status arrives: give the
            # status a moment before calling it a loss
            timer = threading.Timer(2.0, self._world_lost)
            timer.daemon = True
            timer.start()

    def _world_lost(self) -> None:
        if not self._world_done.is_set():
            log.warning("%s: world went away (%s), stopping", self.spec.id, self._link_state())
            self.exit_code = ExitCode.WORLD_LOST
            self.stop()

    def _link_state(self) -> str:
        """Whether this agent still reaches Zenoh: a world that is gone for everyone and a link
        of this process that dropped (every remote token gone at once) look the same here."""
        try:
            info = self.node.session.info
            routers, peers = len(info.routers_zid()), len(info.peers_zid())
        except Exception as exc:  # a closed session
            return f"session unusable: {exc!r}"
        if routers or peers:
            return f"this process still reaches {routers} router(s) and {peers} peer(s)"
        return "this process has lost its link to the router: check the log for overload"

    def stop(self) -> None:
        self._stop.set()

    def run(self) -> int:
        """Serve ticks until the world is done, the world disappears, or stop() is called."""
        spec = self.spec
        log.info(
            "%s: %s %s, neighbours [%s], law %s, model %s",
            spec.id,
            spec.kind,
            spec.role,
            ", ".join(spec.neighbours),
            spec.controller.law,
            spec.model,
        )
        while not self._stop.is_set():
            try:
                state = self._states.get(timeout=0.2)
            except queue.Empty:
                continue
            with self._serving:
                self._serve(state)
        with self._serving:  # a tick being served inline finishes first
            self._send_diag(None, final=True)
        log.info(
            "%s: stopped after tick %d (%s)",
            spec.id,
            self._last_k,
            ", ".join(f"{k}={v}" for k, v in self.node.counters.snapshot().items()) or "ok",
        )
        return self.exit_code

    def law_name(self) -> str:
        c = self.spec.controller
        return f"l1/{c.adaptation}" if c.law == "l1" else c.law

    def tracking_ms(self) -> tuple[float, ...]:
        """Mean squared distance to the own desired point per whole second of sim time."""
        return self.tick_state.tracking_ms()

    def _send_diag(self, state: VehicleState | None, final: bool) -> None:
        self.diag_pub.put(
            AgentDiag(
                k=state.k if state else -1,
                t=state.t if state else 0.0,
                id=self.spec.id,
                counters=self.node.counters.snapshot(),
                controller=self.controller.diagnostics(),
                final=final,
                law=self.law_name(),
                tracking_ms=self.tracking_ms() if final else (),
            )
        )

    def step(self, state: VehicleState) -> None:
        """One control tick: share, gather neighbours, the pure tick, command."""
        spec = self.spec
        self.shared_pub.put(
            SharedState(
                k=state.k, t=state.t, id=spec.id, position=state.position, velocity=state.velocity
            )
        )
        u, diag = pure.tick(self.tick_state, self._inputs(state, self.gather(state.k)), self.params)
        self._account(diag)
        self.cmd_pub.put(Command(k=state.k, t=state.t, id=spec.id, u=u))

    def _inputs(self, state: VehicleState, nbrs: dict[str, SharedState]) -> TickInputs:
        if not self.params.external:
            return TickInputs(state, nbrs, self._obstacles)
        return TickInputs(state, nbrs, self._obstacles, time.monotonic(), self._external)

    def gather(self, k: int) -> dict[str, SharedState]:
        """Every live neighbour's shared state for use at tick k (tick k-1, or what the fault
        plan leaves of it). Lock-step waits for it; realtime takes what has arrived."""
        spec = self.spec
        fast = self.plan.empty and not self._joined and not self._away
        taken, self._taken = self._taken, None
        if fast and taken is not None and taken[0] == k:  # _ready(k) took them just now
            return dict(zip(taken[1], taken[2], strict=True))  # type: ignore[arg-type]
        present = self._present()
        if fast:
            # no fault plan, no roster: every wanted tick is k - 1, and the usual case is that
            # all are in (one lock for all instead of a pick per neighbour)
            got = self.neighbours.take_all(present, max(k - 1, 0))
            if got is not None:
                return dict(zip(present, got, strict=True))  # type: ignore[arg-type]
        wait = spec.neighbour_timeout if spec.mode == "lockstep" else 0.0
        before = self.neighbours.dropped
        out: dict[str, SharedState] = {}
        for nid in present:
            msg, on_time = self.neighbours.pick(nid, self._want(nid, k), wait)
            if msg is None:  # nothing that old (we just (re)started): the newest will do
                msg = self.neighbours.latest(nid)
            if msg is not None:
                out[nid] = msg  # type: ignore[assignment]
            if not on_time and spec.mode == "lockstep":
                self.node.counters.add("neighbour_timeouts")
        if self.neighbours.dropped > before:
            self.node.counters.add("fault_dropped", self.neighbours.dropped - before)
        return out

    def desired(self, t: float, nbrs: dict[str, SharedState]) -> tuple[np.ndarray, np.ndarray]:
        """Desired point and its velocity (NED) from the path or the leaders' shared states
        (:func:`zfleet.agents.tick.desired`; updates the tick's state as a tick does)."""
        p_d, v_d = self._desired(t, nbrs)
        return np.array(p_d, float), np.array(v_d, float)

    def _desired(
        self, t: float, nbrs: dict[str, SharedState]
    ) -> tuple[Sequence[float], Sequence[float]]:
        now = time.monotonic() if self.params.external else 0.0
        p_d, v_d, lost = pure.desired(self.tick_state, self.params, t, nbrs, now)
        self._log_lost(lost)
        return p_d, v_d

    def reference(self, state: VehicleState, nbrs: dict[str, SharedState]) -> Reference:
        """Flocking law (eq. 49) and safety filter as a velocity reference around the desired
        point (:func:`zfleet.agents.tick.reference`), counted and logged as a tick is."""
        ref, diag = pure.reference(self.tick_state, self.params, self._inputs(state, nbrs))
        self._account(diag)
        return ref

    def _account(self, diag: TickDiagnostics) -> None:
        """Counts and logs what a tick reports: leaders lost, the safety filter's work (the
        safety_*_ticks counters reach metrics.json with the agent's counters), a non-finite
        command."""
        if diag.leaders_lost:
            self._log_lost(diag.leaders_lost)
        res = diag.safety
        if res is not None and (res.active or res.infeasible or res.held):
            self._account_safety(diag, res)
        if diag.nonfinite:
            self.node.counters.add("nonfinite_commands")
            self.node.ratelog.warning(
                "nonfinite", "%s: non-finite command %s", self.spec.id, diag.raw
            )

    def _log_lost(self, lost: Sequence[tuple[str, bool]]) -> None:
        for lid, heard in lost:
            if heard:
                log.warning("%s: leader %s unavailable: re-targeting", self.spec.id, lid)
            else:  # realtime start-up: its first state is not in yet
                log.info("%s: leader %s not heard from yet: re-targeting", self.spec.id, lid)

    def _account_safety(self, diag: TickDiagnostics, res: Filtered) -> None:
        counters = self.node.counters
        p = diag.reference.position.tolist()
        if res.active:
            counters.add("safety_active_ticks")
        if res.pair_active:
            counters.add("safety_pair_ticks")
        if res.infeasible:
            counters.add("safety_infeasible_ticks")
            self.node.ratelog.warning(
                "safety-infeasible",
                "%s: no velocity keeps every obstacle's margin at %s: leaving along their normals",
                self.spec.id,
                tuple(round(x, 2) for x in p),
            )
        if res.held:
            counters.add("safety_held_ticks")
            if not self._held_logged:
                self._held_logged = True
                o = self._obstacles.rows[res.held_obstacle]
                log.warning(
                    "%s: desired point %s is inside the safety margin of obstacle %d "
                    "(centre %s, radius %g): holding off at the margin (counted in "
                    "safety_held_ticks; logged once)",
                    self.spec.id,
                    tuple(round(x, 2) for x in diag.desired or p),
                    res.held_obstacle,
                    tuple(round(x, 2) for x in o[:3]),
                    o[3],
                )
