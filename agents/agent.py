"""The agent process: state in, flocking + local controller, command and shared state out.

Lock-step protocol (DESIGN.md "Clock"): on the world's state for tick k the agent publishes its
shared state for tick k, then computes its command from its neighbours' shared states of tick
k - 1 (waiting for them up to ``neighbour_timeout``), and publishes the command for tick k.
Using k - 1 for every neighbour, whatever arrived first, is what makes runs bit-reproducible.
In realtime mode it uses the latest neighbour data it has and never waits.
"""

from __future__ import annotations

import logging
import queue
import threading

import numpy as np

from zfleet.middleware.keys import FleetKeys
from zfleet.middleware.messages import (
    AgentDiag,
    Command,
    Obstacles,
    SharedState,
    VehicleState,
    WorldStatus,
)
from zfleet.middleware.pubsub import Node
from zfleet.middleware.qos import CONTROL, LATCHED, TABLE6

from . import flocking
from .control import Cascade, Reference
from .guidance import Path, convex_combination
from .spec import AgentSpec

log = logging.getLogger("zfleet.agent")
EXIT_OK, EXIT_WORLD_LOST = 0, 3
DIAG_EVERY = 100


class NeighbourTable:
    """Shared states of the neighbours, a few ticks deep, for exact-tick lookup."""

    def __init__(self, ids: tuple[str, ...], keep: int = 8) -> None:
        self.ids = ids
        self.keep = keep
        self._by_id: dict[str, dict[int, SharedState]] = {i: {} for i in ids}
        self._cond = threading.Condition()

    def put(self, msg: SharedState) -> None:
        with self._cond:
            table = self._by_id.get(msg.id)
            if table is None:
                return
            table[msg.k] = msg
            if len(table) > self.keep:
                for old in sorted(table)[: len(table) - self.keep]:
                    del table[old]
            self._cond.notify_all()

    def latest(self, nid: str) -> SharedState | None:
        with self._cond:
            table = self._by_id[nid]
            return table[max(table)] if table else None

    def at_tick(self, k: int, timeout: float) -> tuple[dict[str, SharedState], int]:
        """Every neighbour's sample of tick k (waiting up to ``timeout``); falls back to the
        latest sample for those that did not deliver it. Returns (samples, missing count)."""
        with self._cond:
            self._cond.wait_for(lambda: all(k in self._by_id[i] for i in self.ids), timeout)
            out: dict[str, SharedState] = {}
            missing = 0
            for i in self.ids:
                table = self._by_id[i]
                if k in table:
                    out[i] = table[k]
                else:
                    missing += 1
                    if table:
                        out[i] = table[max(table)]
            return out, missing


class Agent:
    """One vehicle's agent on one Zenoh node."""

    def __init__(self, node: Node, spec: AgentSpec, controller: Cascade) -> None:
        self.node = node
        self.spec = spec
        self.controller = controller
        self.keys = FleetKeys(spec.fleet)
        self.path = Path(spec.path) if spec.path is not None else None
        self.neighbours = NeighbourTable(spec.neighbours)
        self.obstacles = np.zeros((0, 5))
        self._states: queue.Queue[VehicleState] = queue.Queue()
        self._stop = threading.Event()
        self._world_seen = False
        self._initialised = False
        self.exit_code = EXIT_OK
        k = self.keys
        self.cmd_pub = node.publisher(k.cmd(spec.id), CONTROL)
        self.shared_pub = node.publisher(k.shared(spec.id), TABLE6)
        self.diag_pub = node.publisher(k.diag(spec.id), CONTROL)
        node.subscriber(k.state(spec.id), VehicleState, CONTROL, lambda m, _k: self._states.put(m))
        for nid in spec.neighbours:
            node.subscriber(k.shared(nid), SharedState, TABLE6, self._on_shared)
        node.subscriber(k.obstacles, Obstacles, LATCHED, self._on_obstacles)
        node.subscriber(k.status, WorldStatus, LATCHED, self._on_status)
        node.liveliness(k.alive("world", "*"), self._on_world_alive)
        # Declared last: when the world sees this token, every subscription above exists.
        node.declare_token(k.alive("agent", spec.id))

    def _on_shared(self, msg: SharedState, _key: str) -> None:
        self.neighbours.put(msg)

    def _on_obstacles(self, msg: Obstacles, _key: str) -> None:
        rows = [(*o.center, o.radius, 1.0 if o.shape == "sphere" else 0.0) for o in msg.obstacles]
        self.obstacles = np.array(rows, float).reshape(-1, 5)

    def _on_status(self, msg: WorldStatus, _key: str) -> None:
        if msg.state in ("done", "failed"):
            self.stop()

    def _on_world_alive(self, _key: str, up: bool) -> None:
        if up:
            self._world_seen = True
        elif self._world_seen:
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

    def _send_diag(self, state: VehicleState | None, final: bool) -> None:
        self.diag_pub.put(
            AgentDiag(
                k=state.k if state else -1,
                t=state.t if state else 0.0,
                id=self.spec.id,
                counters=self.node.counters.snapshot(),
                controller=self.controller.diagnostics(),
                final=final,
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
        if spec.mode == "lockstep":
            nbrs, missing = self.neighbours.at_tick(max(state.k - 1, 0), spec.neighbour_timeout)
            if missing:
                self.node.counters.add("neighbour_timeouts", missing)
        else:
            nbrs = {i: m for i in spec.neighbours if (m := self.neighbours.latest(i))}
        ref = self.reference(state, nbrs)
        u = self.controller.command(state, ref, spec.dt)
        if not np.all(np.isfinite(u)):
            self.node.counters.add("nonfinite_commands")
            self.node.ratelog.warning("nonfinite", "%s: non-finite command %s", spec.id, u)
            u = np.zeros_like(u)
        self.cmd_pub.put(Command(k=state.k, t=state.t, id=spec.id, u=tuple(map(float, u))))

    def desired(self, t: float, nbrs: dict[str, SharedState]) -> tuple[np.ndarray, np.ndarray]:
        """Desired point and its velocity (NED) from the path or the leaders' shared states."""
        spec = self.spec
        off = np.asarray(spec.offset, float)
        if self.path is not None:
            pos2, vel2 = self.path.at(t)
            p_d = np.array([pos2[0], pos2[1], spec.cruise_z]) + off
            return p_d, np.array([vel2[0], vel2[1], 0.0])
        leaders = [nbrs[i] for i in spec.leaders if i in nbrs]
        if len(leaders) < len(spec.leaders) or not leaders:
            return np.full(3, np.nan), np.zeros(3)
        lp = np.array([m.position for m in leaders])
        lv = np.array([m.velocity for m in leaders])
        w = spec.weights or (1.0 / len(leaders),) * len(leaders)
        p_d = convex_combination(lp, w) + off
        v_d = convex_combination(lv, w)
        p_d[2] = spec.cruise_z + off[2]
        v_d[2] = 0.0
        return p_d, v_d

    def reference(self, state: VehicleState, nbrs: dict[str, SharedState]) -> Reference:
        """Flocking law (eq. 49) as a velocity reference around the desired point."""
        p = np.asarray(state.position, float)
        v = np.asarray(state.velocity, float)
        p_d, v_d = self.desired(state.t, nbrs)
        if not np.all(np.isfinite(p_d)):  # no leader data yet: hold station
            p_d, v_d = p.copy(), np.zeros(3)
        others = list(nbrs.values())
        p_j = np.array([m.position for m in others]).reshape(-1, 3)
        v_j = np.array([m.velocity for m in others]).reshape(-1, 3)
        g = self.spec.flocking
        u_r = flocking.total(g, p, v, p_d, p_j, v_j, self.obstacles)
        v_ref = flocking.velocity_reference(g, v_d, u_r)
        return Reference(position=p, velocity=v_ref)
