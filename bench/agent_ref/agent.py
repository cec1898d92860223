# Frozen copy of agents/agent.py as of commit b7923dd (before the issue-9 agent speed-up): the
# baseline of bench/agent_tick.py and tests/test_agent_tick.py. Do not edit or "fix" it.
"""The agent process: state in, flocking + local controller, command and shared state out.

Lock-step protocol (DESIGN.md "Clock"): on the world's state for tick k the agent publishes its
shared state for tick k, then computes its command from its neighbours' shared states of tick
k - 1 (waiting for them up to ``neighbour_timeout``), and publishes the command for tick k.
Using k - 1 for every neighbour, whatever arrived first, is what makes runs bit-reproducible;
the scenario's fault plan (drops, delays, partitions) is applied to those tick indices, so
faulty lock-step runs are reproducible too. In realtime mode it uses the latest neighbour data
it has and never waits. Neighbours whose liveliness token is gone are not waited for; a
follower that loses leaders re-targets to the remaining ones (or its backup leader).
"""

from __future__ import annotations

import logging
import queue
import threading

import numpy as np

from zfleet.agents.control import Cascade, Reference
from zfleet.agents.spec import AgentSpec
from zfleet.middleware.keys import FleetKeys
from zfleet.middleware.messages import (
    TRACKING_MAX_S,
    AgentDiag,
    ChaosRequest,
    Command,
    Obstacles,
    SharedState,
    VehicleState,
    WorldStatus,
)
from zfleet.middleware.pubsub import Node
from zfleet.middleware.qos import CONTROL, QoSProfile, topic_profile

from . import flocking
from .faults import FaultPlan, TickStore
from .guidance import Path, convex_combination, project_into_hull

log = logging.getLogger("zfleet.agent")
EXIT_OK, EXIT_WORLD_LOST = 0, 3
DIAG_EVERY = 100


class Agent:
    """One vehicle's agent on one Zenoh node."""

    def __init__(self, node: Node, spec: AgentSpec, controller: Cascade) -> None:
        self.node = node
        self.spec = spec
        self.controller = controller
        self.keys = FleetKeys(spec.fleet)
        self.path = Path(spec.path) if spec.path is not None else None
        self.plan = FaultPlan(spec.faults, seed=spec.seed, dt=spec.dt)
        # a neighbour shares tick k only if the world's state k reached it
        self.neighbours = TickStore(
            spec.id, spec.neighbours, self.plan,
            produced=lambda src, k: not self.plan.dropped("world", src, k))
        self.alive: set[str] = set(spec.neighbours)  # optimistic until liveliness says more
        self._leader_lost_logged: set[str] = set()
        self._shape = np.zeros(3)  # containment: desired point minus the leaders' centroid
        self.obstacles = np.zeros((0, 5))
        self._states: queue.Queue[VehicleState] = queue.Queue()
        self._stop = threading.Event()
        self._world_done = threading.Event()
        self._world_seen = False
        self._initialised = False
        self._p_d: np.ndarray | None = None  # this tick's desired point (own reference)
        self._track_sq: list[float] = []  # per whole second: sum of |p - p_d|^2
        self._track_n: list[int] = []
        self.exit_code = EXIT_OK
        k = self.keys
        def q(topic: str) -> QoSProfile:
            return topic_profile(spec.qos, topic)

        self.cmd_pub = node.publisher(k.cmd(spec.id), q("cmd"))
        self.shared_pub = node.publisher(k.shared(spec.id), q("shared"))
        self.diag_pub = node.publisher(k.diag(spec.id), q("diag"))
        node.subscriber(k.state(spec.id), VehicleState, q("state"),
                        lambda m, _k: self._states.put(m))
        for nid in spec.neighbours:
            node.subscriber(k.shared(nid), SharedState, q("shared"), self._on_shared)
        node.subscriber(k.obstacles, Obstacles, q("obstacles"), self._on_obstacles)
        node.subscriber(k.status, WorldStatus, q("status"), self._on_status)
        node.subscriber(k.chaos, ChaosRequest, CONTROL, self._on_chaos)
        node.liveliness(k.alive("world", "*"), self._on_world_alive)
        # one watcher per neighbour, not alive/agent/*: start-up events grow with the graph's
        # edges instead of N^2 (issue 9)
        for nid in spec.neighbours:
            node.liveliness(k.alive("agent", nid), self._on_agent_alive)
        # Declared last: when the world sees this token, every subscription above exists.
        node.declare_token(k.alive("agent", spec.id))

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

    def _on_agent_alive(self, key: str, up: bool) -> None:
        aid = FleetKeys.last_chunk(key)
        if aid not in self.spec.neighbours:
            return
        if up:
            self.alive.add(aid)
        else:
            self.alive.discard(aid)
            log.warning("%s: neighbour %s lost (liveliness)", self.spec.id, aid)

    def _on_obstacles(self, msg: Obstacles, _key: str) -> None:
        rows = [(*o.center, o.radius, 1.0 if o.shape == "sphere" else 0.0) for o in msg.obstacles]
        self.obstacles = np.array(rows, float).reshape(-1, 5)

    def _on_status(self, msg: WorldStatus, _key: str) -> None:
        if msg.state in ("done", "failed"):
            self._world_done.set()
            self.stop()

    def _on_world_alive(self, _key: str, up: bool) -> None:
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
            log.warning("%s: world went away, stopping", self.spec.id)
            self.exit_code = EXIT_WORLD_LOST
            self.stop()

    def stop(self) -> None:
        self._stop.set()

    def run(self) -> int:
        """Serve ticks until the world is done, the world disappears, or stop() is called."""
        spec = self.spec
        log.info("%s: %s %s, neighbours [%s], law %s, model %s", spec.id, spec.kind, spec.role,
                 ", ".join(spec.neighbours), spec.controller.law, spec.model)
        last_k = -1
        while not self._stop.is_set():
            try:
                state = self._states.get(timeout=0.2)
            except queue.Empty:
                continue
            if state.k <= last_k:
                self.node.counters.add("stale_states")
                continue
            last_k = state.k
            self.step(state)
            if state.k % DIAG_EVERY == 0:
                self._send_diag(state, final=False)
        self._send_diag(None, final=True)
        log.info("%s: stopped after tick %d (%s)", spec.id, last_k,
                 ", ".join(f"{k}={v}" for k, v in self.node.counters.snapshot().items()) or "ok")
        return self.exit_code

    def law_name(self) -> str:
        c = self.spec.controller
        return f"l1/{c.adaptation}" if c.law == "l1" else c.law

    def tracking_ms(self) -> tuple[float, ...]:
        """Mean squared distance to the own desired point per whole second of sim time."""
        return tuple(s / n if n else 0.0 for s, n in zip(self._track_sq, self._track_n,
                                                          strict=True))

    def _track(self, t: float, p: np.ndarray) -> None:
        if self._p_d is None or not np.all(np.isfinite(self._p_d)):
            return
        sec = int(t)
        if sec >= TRACKING_MAX_S:
            return
        while len(self._track_sq) <= sec:
            self._track_sq.append(0.0)
            self._track_n.append(0)
        d = p - self._p_d
        self._track_sq[sec] += float(d @ d)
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
        self._track(state.t, np.asarray(state.position, float))
        u = self.controller.command(state, ref, spec.dt)
        if not np.all(np.isfinite(u)):
            self.node.counters.add("nonfinite_commands")
            self.node.ratelog.warning("nonfinite", "%s: non-finite command %s", spec.id, u)
            u = np.zeros_like(u)
        self.cmd_pub.put(Command(k=state.k, t=state.t, id=spec.id, u=tuple(map(float, u))))

    def gather(self, k: int) -> dict[str, SharedState]:
        """Every live neighbour's shared state for use at tick k (tick k-1, or what the fault
        plan leaves of it). Lock-step waits for it; realtime takes what has arrived."""
        spec = self.spec
        want = max(k - 1, 0)
        wait = spec.neighbour_timeout if spec.mode == "lockstep" else 0.0
        before = self.neighbours.dropped
        out: dict[str, SharedState] = {}
        for nid in spec.neighbours:
            if nid not in self.alive:
                continue
            msg, on_time = self.neighbours.pick(nid, want, wait)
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
        spec = self.spec
        off = np.asarray(spec.offset, float)
        if self.path is not None:
            pos2, vel2 = self.path.at(t)
            p_d = np.array([pos2[0], pos2[1], spec.cruise_z]) + off
            return p_d, np.array([vel2[0], vel2[1], 0.0])
        w = np.asarray(spec.weights or (1.0 / len(spec.leaders),) * len(spec.leaders))
        live = [i for i, lid in enumerate(spec.leaders) if lid in nbrs]
        lost = set(spec.leaders) - {spec.leaders[i] for i in live}
        for lid in lost - self._leader_lost_logged:
            log.warning("%s: leader %s unavailable: re-targeting", spec.id, lid)
        self._leader_lost_logged = lost
        if not live:
            backup = spec.backup_leader
            if backup and backup in nbrs:
                m = nbrs[backup]
                p_d = np.asarray(m.position, float) + off
                p_d[2] = spec.cruise_z + off[2]
                return p_d, np.array([m.velocity[0], m.velocity[1], 0.0])
            return np.full(3, np.nan), np.zeros(3)  # hold station
        lp = np.array([nbrs[spec.leaders[i]].position for i in live], float)
        lv = np.array([nbrs[spec.leaders[i]].velocity for i in live], float)
        if len(live) == len(spec.leaders):
            p_d, v_d = convex_combination(lp, w) + off, convex_combination(lv, w)
            self._shape = p_d - lp.mean(axis=0)  # the star's offset from the centroid
        else:
            p_d = lp.mean(axis=0) + self._shape
            p_d[:2] = project_into_hull(p_d[:2], lp[:, :2], margin=0.5)
            v_d = lv.mean(axis=0)
        p_d[2] = spec.cruise_z + off[2]
        v_d[2] = 0.0
        return p_d, v_d

    def reference(self, state: VehicleState, nbrs: dict[str, SharedState]) -> Reference:
        """Flocking law (eq. 49) as a velocity reference around the desired point."""
        p = np.asarray(state.position, float)
        v = np.asarray(state.velocity, float)
        p_d, v_d = self.desired(state.t, nbrs)
        if not np.all(np.isfinite(p_d)):  # no leader data yet: hold station
            self._p_d = None
            p_d, v_d = p.copy(), np.zeros(3)
        else:
            self._p_d = p_d
        others = list(nbrs.values())
        p_j = np.array([m.position for m in others]).reshape(-1, 3)
        v_j = np.array([m.velocity for m in others]).reshape(-1, 3)
        g = self.spec.flocking
        u_r = flocking.total(g, p, v, p_d, p_j, v_j, self.obstacles)
        v_ref = flocking.velocity_reference(g, v_d, u_r)
        return Reference(position=p, velocity=v_ref)
