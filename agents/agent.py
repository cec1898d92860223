"""The agent process: state in, flocking + local controller, command and shared state out.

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
import math
import os
import queue
import threading
import time
from collections.abc import Sequence

import numpy as np

from zfleet.middleware.exitcodes import ExitCode
from zfleet.middleware.faults import CRASH_EXIT, SELF_CRASH_ENV, FaultPlan, TickStore
from zfleet.middleware.keys import FleetKeys
from zfleet.middleware.messages import (
    TRACKING_MAX_S,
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
from zfleet.middleware.obstacles import COLUMNS, obstacle_array
from zfleet.middleware.pubsub import Node
from zfleet.middleware.qos import CONTROL, QoSProfile, topic_profile

from . import flocking
from .control import Cascade, Reference
from .guidance import ExternalReference, Path, convex_combination_rows, project_into_hull
from .safety import SafetyFilter, margin_for
from .spec import AgentSpec

log = logging.getLogger("zfleet.agent")
DIAG_EVERY = 100


class Agent:
    """One vehicle's agent on one Zenoh node."""

    def __init__(self, node: Node, spec: AgentSpec, controller: Cascade,
                 host_fed: bool = False) -> None:
        """``host_fed``: the host process feeds this agent the world-wide topics (obstacles,
        status, the world's liveliness) and its neighbours' liveliness through a
        :class:`~zfleet.agents.host.HostFeeds`, instead of the agent subscribing to them itself."""
        self.node = node
        self.spec = spec
        self.controller = controller
        self.keys = FleetKeys(spec.fleet)
        self.path = Path(spec.path) if spec.path is not None else None
        # an external leader's desired point follows VelocityCommands instead of the path
        self.external = (ExternalReference(spec.flocking.max_speed)
                         if spec.external and spec.role == "leader" else None)
        self._here: Sequence[float] = (0.0, 0.0, 0.0)  # own position, this tick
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
            spec.id, spec.neighbours, self.plan,
            produced=lambda src, k: (not self.plan.dropped("world", src, k)
                                     and not self._was_away(src, k)))
        self.alive: set[str] = set(spec.neighbours)  # optimistic until liveliness says more
        self._leader_lost_logged: set[str] = set()
        self._leaders_heard: set[str] = set()  # leaders whose shared state came in at least once
        # containment: desired point minus the leaders' centroid
        self._shape: Sequence[float] = (0.0, 0.0, 0.0)
        self.obstacles = np.zeros((0, COLUMNS))
        self._obstacle_rows: list[list[float]] = []  # self.obstacles as rows of floats
        self._obstacle_src = self.obstacles  # ... of this array
        self._offset = tuple(float(x) for x in spec.offset)
        self._weights: tuple[float, ...] | None = None  # the leaders' (default: equal)
        self._states: queue.Queue[VehicleState] = queue.Queue()
        self._stop = threading.Event()
        self._serving = threading.Lock()  # one tick at a time: inline or on run()'s thread
        self._last_k = -1
        self._lockstep = spec.mode == "lockstep"
        self._world_done = threading.Event()
        self._world_seen = False
        self._initialised = False
        self._p_d: Sequence[float] | None = None  # this tick's desired point (own reference)
        self._track_sq: list[float] = []  # per whole second: sum of |p - p_d|^2
        self._track_n: list[int] = []
        self.safety = (SafetyFilter(*margin_for(spec.model)) if spec.flocking.safety == "cbf"
                       else None)
        self._held_logged = False
        self.exit_code = ExitCode.OK
        k = self.keys
        def q(topic: str) -> QoSProfile:
            return topic_profile(spec.qos, topic)

        self.cmd_pub = node.publisher(k.cmd(spec.id), q("cmd"))
        self.shared_pub = node.publisher(k.shared(spec.id), q("shared"))
        self.diag_pub = node.publisher(k.diag(spec.id), q("diag"))
        node.subscriber(k.state(spec.id), VehicleState, q("state"), self._on_state)
        if self.external is not None:
            node.subscriber(k.external(spec.id), VelocityCommand, q("external"),
                            self._on_external)
        for nid in spec.neighbours:
            node.subscriber(k.shared(nid), SharedState, q("shared"), self._on_shared)
        if not host_fed:
            node.subscriber(k.obstacles, Obstacles, q("obstacles"), self._on_obstacles)
            node.subscriber(k.status, WorldStatus, q("status"), self._on_status)
            node.liveliness(k.alive("world", "*"), self._on_world_alive)
            # one watcher per neighbour, not alive/agent/*: start-up events grow with the
            # graph's edges instead of N^2
            for nid in spec.neighbours:
                node.liveliness(k.alive("agent", nid), self._on_agent_alive)
        node.subscriber(k.chaos, ChaosRequest, CONTROL, self._on_chaos)
        self.ack_pub = node.publisher(k.roster_ack(spec.id), CONTROL)
        node.subscriber(k.roster, Roster, CONTROL, self._on_roster)
        # Declared last: when the world sees this token, every subscription above exists.
        node.declare_token(k.alive("agent", spec.id))

    def _on_external(self, msg: VelocityCommand, _key: str) -> None:
        assert self.external is not None
        if msg.id == self.spec.id:
            self.external.command(msg.velocity[0], msg.velocity[1], time.monotonic())
            self.node.counters.add("external_commands")

    def _on_state(self, msg: VehicleState, _key: str) -> None:
        """The world's state for a tick. Served right here, on the thread that received it,
        when nothing has to be waited for (lock-step: every live neighbour's tick k - 1 is in);
        otherwise queued for run()'s thread, which may wait. Inline saves two thread hand-offs
        per tick (docs/adr/0004-threads.md)."""
        if (not self._stop.is_set() and self._serving.acquire(blocking=False)):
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
        threading.Thread(target=self._apply_roster, args=(msg,), daemon=True,
                         name=f"roster-{self.spec.id}").start()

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
            return store.has_all(self._present(), max(k - 1, 0))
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
        elif (msg.fault.kind == "crash" and self.spec.id in msg.fault.agents
              and os.environ.get(SELF_CRASH_ENV) == "1"):
            # No launcher holds this process's pid (a container): crash it here. os._exit,
            # as PID 1 of a container ignores a SIGKILL it sends itself.
            log.warning("%s: chaos kill from %s: exiting with %d", self.spec.id, msg.origin,
                        CRASH_EXIT)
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
        self.obstacles = obstacle_array(msg.obstacles)

    def _on_status(self, msg: WorldStatus, _key: str) -> None:
        if msg.state in ("done", "failed"):
            self._world_done.set()
            self.stop()

    def _on_world_alive(self, key: str, up: bool) -> None:
        if key != self.keys.world_alive:  # not this scenario's world: never a reason to stop
            self.node.ratelog.warning(
                "foreign-world", "%s: ignoring world token %s %s (following %s)", self.spec.id,
                key, "declared" if up else "undeclared", self.keys.world_alive)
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
        log.info("%s: %s %s, neighbours [%s], law %s, model %s", spec.id, spec.kind, spec.role,
                 ", ".join(spec.neighbours), spec.controller.law, spec.model)
        while not self._stop.is_set():
            try:
                state = self._states.get(timeout=0.2)
            except queue.Empty:
                continue
            with self._serving:
                self._serve(state)
        with self._serving:  # a tick being served inline finishes first
            self._send_diag(None, final=True)
        log.info("%s: stopped after tick %d (%s)", spec.id, self._last_k,
                 ", ".join(f"{k}={v}" for k, v in self.node.counters.snapshot().items()) or "ok")
        return self.exit_code

    def law_name(self) -> str:
        c = self.spec.controller
        return f"l1/{c.adaptation}" if c.law == "l1" else c.law

    def tracking_ms(self) -> tuple[float, ...]:
        """Mean squared distance to the own desired point per whole second of sim time."""
        return tuple(s / n if n else 0.0 for s, n in zip(self._track_sq, self._track_n,
                                                          strict=True))

    def _track(self, t: float, p: Sequence[float]) -> None:
        p_d = self._p_d
        if p_d is None or not _finite(p_d):
            return
        sec = int(t)
        if sec >= TRACKING_MAX_S:
            return
        while len(self._track_sq) <= sec:
            self._track_sq.append(0.0)
            self._track_n.append(0)
        dx, dy, dz = p[0] - p_d[0], p[1] - p_d[1], p[2] - p_d[2]
        self._track_sq[sec] += dx * dx + dy * dy + dz * dz
        self._track_n[sec] += 1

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
        """One control tick: share, gather neighbours, flock, control, command."""
        spec = self.spec
        if not self._initialised:
            self.controller.reset(state)
            self._initialised = True
        self.shared_pub.put(
            SharedState(k=state.k, t=state.t, id=spec.id, position=state.position,
                        velocity=state.velocity)
        )
        nbrs = self.gather(state.k)
        ref = self.reference(state, nbrs)
        self._track(state.t, _floats(state.position))
        u = self.controller.command(state, ref, spec.dt)
        values = _floats(u)
        if not _finite(values):
            self.node.counters.add("nonfinite_commands")
            self.node.ratelog.warning("nonfinite", "%s: non-finite command %s", spec.id, u)
            values = [0.0] * len(values)
        self.cmd_pub.put(Command(k=state.k, t=state.t, id=spec.id, u=tuple(values)))

    def gather(self, k: int) -> dict[str, SharedState]:
        """Every live neighbour's shared state for use at tick k (tick k-1, or what the fault
        plan leaves of it). Lock-step waits for it; realtime takes what has arrived."""
        spec = self.spec
        wait = spec.neighbour_timeout if spec.mode == "lockstep" else 0.0
        before = self.neighbours.dropped
        out: dict[str, SharedState] = {}
        for nid in self._present():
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
        """Desired point and its velocity (NED) from the path or the leaders' shared states.

        Degradation when leaders are lost: formation -> the backup leader, else hold station;
        containment -> keep the star's offset from the leaders' centroid, translated with the
        remaining leaders' centroid and projected into their hull (renormalising the weights
        instead would collapse several followers onto one point).
        """
        p_d, v_d = self._desired(t, nbrs)
        return np.array(p_d, float), np.array(v_d, float)

    def _desired(self, t: float,
                 nbrs: dict[str, SharedState]) -> tuple[Sequence[float], Sequence[float]]:
        """:meth:`desired` as float sequences (the per-tick path: numpy only once leaders are
        lost)."""
        spec = self.spec
        off = self._offset
        if self.external is not None:
            x, y, vx, vy = self.external.at_xy(t, self._here, time.monotonic())
            return (x, y, spec.cruise_z + off[2]), (vx, vy, 0.0)
        if self.path is not None:
            x, y, vx, vy = self.path.at_xy(t)
            return (x + off[0], y + off[1], spec.cruise_z + off[2]), (vx, vy, 0.0)
        if self._weights is None:
            self._weights = tuple(float(x) for x in (
                spec.weights or (1.0 / len(spec.leaders),) * len(spec.leaders)))
        w = self._weights
        leaders = spec.leaders
        live = [i for i, lid in enumerate(leaders) if lid in nbrs]
        if len(live) == len(leaders) and len(self._leaders_heard) < len(leaders):
            self._leaders_heard = set(leaders)
        if len(live) < len(leaders) or self._leader_lost_logged:
            present = {leaders[i] for i in live}
            self._leaders_heard |= present
            lost = set(leaders) - present
            for lid in sorted(lost - self._leader_lost_logged):
                if lid in self._leaders_heard:
                    log.warning("%s: leader %s unavailable: re-targeting", spec.id, lid)
                else:  # realtime start-up: its first state is not in yet
                    log.info("%s: leader %s not heard from yet: re-targeting", spec.id, lid)
            self._leader_lost_logged = lost
        if not live:
            backup = spec.backup_leader
            if backup and backup in nbrs:
                m = nbrs[backup]
                p = m.position
                return ((p[0] + off[0], p[1] + off[1], spec.cruise_z + off[2]),
                        (m.velocity[0], m.velocity[1], 0.0))
            return (math.nan,) * 3, (0.0, 0.0, 0.0)  # hold station
        if len(live) == len(leaders):
            lp = [nbrs[lid].position for lid in leaders]
            lv = [nbrs[lid].velocity for lid in leaders]
            cx, cy, cz = convex_combination_rows(lp, w)
            vx, vy, _ = convex_combination_rows(lv, w)
            p_d = (cx + off[0], cy + off[1], cz + off[2])
            n = len(lp)
            mx = my = mz = 0.0
            for px, py, pz in lp:
                mx += px
                my += py
                mz += pz
            # the star's offset from the centroid
            self._shape = (p_d[0] - mx / n, p_d[1] - my / n, p_d[2] - mz / n)
            return (p_d[0], p_d[1], spec.cruise_z + off[2]), (vx, vy, 0.0)
        lpa = np.array([nbrs[leaders[i]].position for i in live], float)
        lva = np.array([nbrs[leaders[i]].velocity for i in live], float)
        p_da = lpa.mean(axis=0) + np.asarray(self._shape, float)
        p_da[:2] = project_into_hull(p_da[:2], lpa[:, :2], margin=0.5)
        v_da = lva.mean(axis=0)
        p_da[2] = spec.cruise_z + off[2]
        v_da[2] = 0.0
        return p_da.tolist(), v_da.tolist()

    def reference(self, state: VehicleState, nbrs: dict[str, SharedState]) -> Reference:
        """Flocking law (eq. 49) as a velocity reference around the desired point."""
        p = _floats(state.position)
        v = _floats(state.velocity)
        self._here = p
        p_d, v_d = self._desired(state.t, nbrs)
        if not _finite(p_d):  # no leader data yet: hold station
            self._p_d = None
            p_d, v_d = p, (0.0, 0.0, 0.0)
        else:
            self._p_d = p_d
        obstacles = self.obstacles  # (replaced whole by _on_obstacles)
        if obstacles is not self._obstacle_src:
            self._obstacle_rows = obstacles.tolist()
            self._obstacle_src = obstacles
        others = nbrs.values()
        p_j = [m.position for m in others]
        v_j = [m.velocity for m in others]
        g = self.spec.flocking
        if len(p_j) <= flocking.ROWS_MAX and len(self._obstacle_rows) <= flocking.ROWS_MAX:
            u_r = flocking.total_rows(g, p, v, p_d, p_j, v_j, self._obstacle_rows)
        else:  # many rows: the vectorised law
            u_r = flocking.total(g, np.asarray(p, float), np.asarray(v, float),
                                 np.asarray(p_d, float), np.array(p_j, float).reshape(-1, 3),
                                 np.array(v_j, float).reshape(-1, 3), obstacles).tolist()
        v_ref: Sequence[float] = flocking.velocity_reference_rows(g, v_d, u_r)
        if self.safety is not None and self._obstacle_rows:
            v_ref = self._safe(p, v, v_ref)
        return Reference(position=np.array(p, float), velocity=np.array(v_ref, float))

    def _safe(self, p: Sequence[float], v: Sequence[float],
              v_ref: Sequence[float]) -> Sequence[float]:
        """The barrier filter on the whole velocity reference (feed-forward included);
        counts what it did (safety_*_ticks reach metrics.json with the agent's counters)."""
        assert self.safety is not None
        res = self.safety.filter(p, v, v_ref, self._p_d, self._obstacle_rows,
                                 self.spec.flocking.max_speed)
        counters = self.node.counters
        if res.active:
            counters.add("safety_active_ticks")
        if res.infeasible:
            counters.add("safety_infeasible_ticks")
            self.node.ratelog.warning("safety-infeasible", "%s: no velocity keeps every "
                                      "obstacle's margin at %s: leaving along their normals",
                                      self.spec.id, tuple(round(x, 2) for x in p))
        if res.held:
            counters.add("safety_held_ticks")
            if not self._held_logged:
                self._held_logged = True
                o = self._obstacle_rows[res.held_obstacle]
                log.warning("%s: desired point %s is inside the safety margin of obstacle %d "
                            "(centre %s, radius %g): holding off at the margin (counted in "
                            "safety_held_ticks; logged once)", self.spec.id,
                            tuple(round(x, 2) for x in self._p_d or p), res.held_obstacle,
                            tuple(round(x, 2) for x in o[:3]), o[3])
        return res.velocity


def _floats(v: object) -> Sequence[float]:
    """A vector (tuple from a message, array from a controller) as a sequence of floats."""
    if type(v) is tuple and v and type(v[0]) is float:  # a message's vector
        return v
    if type(v) is np.ndarray:
        floats: list[float] = v.astype(float, copy=False).tolist()
        return floats
    return [float(x) for x in v]  # type: ignore[attr-defined]


def _finite(v: Sequence[float]) -> bool:
    return all(map(math.isfinite, v))
