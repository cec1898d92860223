"""The world server: owns the clock, the plant, the obstacles and the ground truth.

Lock-step (docs/ARCHITECTURE.md): publish every vehicle's state for tick k, wait for every live
agent's command for tick k (up to ``step_timeout``; on timeout hold the last command and count a
late command), push the commands through the actuator delay line, integrate, advance.
Realtime: tick on the wall clock and use whatever commands have arrived by the tick's end.

Lock-step process faults (crash, freeze, restart, thaw) happen at holds: the world reaches tick
k, publishes :class:`FaultHold`, waits for the launcher's :class:`FaultDone`, its own liveliness
view and every present agent's :class:`RosterAck` of the new :class:`Roster`, and only then
publishes tick k (docs/ARCHITECTURE.md "Faults and supervision").
"""

from __future__ import annotations

import logging
import math
import os
import threading
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

import msgspec
import numpy as np

from zfleet.middleware.dds.demand import Demand
from zfleet.middleware.dds.pubsub import Node
from zfleet.middleware.dds.qos import CONTROL, QoSProfile
from zfleet.middleware.fleet.exitcodes import ExitCode
from zfleet.middleware.fleet.faults import (
    PROCESS_FAULTS,
    SUPERVISED_ENV,
    Fault,
    FaultPlan,
    fault_tick,
)
from zfleet.middleware.fleet.keys import FleetKeys, host_groups
from zfleet.middleware.fleet.messages import (
    AgentDiag,
    ChaosEnvelope,
    ChaosReply,
    ClockTick,
    Command,
    Commands,
    FaultDone,
    FaultHold,
    MetricsSample,
    Obstacles,
    Roster,
    RosterAck,
    ScenarioSummary,
    States,
    VehicleState,
    WorldStatus,
    gate_chaos,
)
from zfleet.middleware.fleet.startup import freeze_start_up_objects
from zfleet.middleware.fleet.tickstore import TickStore
from zfleet.middleware.fleet.topics import topic_profile
from zfleet.middleware.models.obstacles import obstacle_array

from .actuators import DelayLine
from .environment import Disturbances
from .outputs import OutputError, mark_partial, output_error
from .plant import NonFiniteState, Plant
from .recorder import Recorder
from .spec import WorldSpec

if TYPE_CHECKING:
    from zfleet.middleware.ros2.publisher import RmwZenohPublisher

log = logging.getLogger("zfleet.world")


class WorldServer:
    """Runs one scenario on one Zenoh node and writes trajectories.npz + metrics.json."""

    def __init__(self, node: Node, spec: WorldSpec, out_dir: Path, batch: int = 0) -> None:
        """``batch`` K > 0: the agents run K per host process (``keys.host_groups``); the world
        puts one :class:`States` per host and tick, takes the hosts' :class:`Commands`, and
        puts the per-vehicle states only while someone reads them (agents/host.py)."""
        self.node = node
        self.spec = spec
        self.out_dir = out_dir
        self.keys = k = FleetKeys(spec.fleet)
        self.plant = Plant(spec)
        self.ids = self.plant.ids
        self.index = {vid: i for i, vid in enumerate(self.ids)}
        self._id_kind = [(v.id, v.kind) for v in spec.vehicles]  # per vehicle, per tick
        self.dims = self.plant.input_dims()
        self.recorder = Recorder(spec, obstacle_array(spec.obstacles), spool_dir=out_dir)
        self.recorder.input_names = self.plant.input_names()
        self.disturbances = Disturbances(spec.environment, self.plant.n, spec.seed)
        hover = self.plant.hover_inputs()
        self.delay = DelayLine(DelayLine.ticks([v.tau for v in spec.vehicles], spec.dt), hover)
        self.held = [h.copy() for h in hover]
        self.tick = 0
        self.idle = hover if spec.uncontrolled == "hover" else [np.zeros_like(h) for h in hover]
        self.late = np.zeros(self.plant.n, int)
        self.received = np.zeros(self.plant.n, int)
        self.uncontrolled = np.zeros(self.plant.n, int)
        self.faulted = np.zeros(self.plant.n, int)
        self.plan = FaultPlan(spec.faults, seed=spec.seed, dt=spec.dt)
        self.injected: list[Fault] = list(spec.faults)
        # the world expects agent a's command k only if a received its state k
        self.cmds = TickStore(
            "world", self.ids, self.plan, produced=lambda a, k: not self.plan.dropped("world", a, k)
        )
        # lock-step process faults: the ticks to hold at, the faults due at each, and the
        # roster (agents with no process from a hold on, the tick each rejoined at)
        self._lockstep = spec.mode == "lockstep"
        # only a world under `zfleet run` has a launcher to answer its holds
        self._supervised = os.environ.get(SUPERVISED_ENV) == "1"
        self._holds_faults = self._lockstep and self._supervised
        self._hold_lock = threading.Lock()
        self.process_faults: list[tuple[int, Fault]] = []
        self.holds: set[int] = set()
        if self._holds_faults:
            for f in spec.faults:
                self._schedule(f, fault_tick(f.start, spec.dt))
        elif self._lockstep and any(f.kind in PROCESS_FAULTS for f in spec.faults):
            log.warning(
                "process faults without zfleet run's launcher: no tick holds, so "
                "crashes and freezes land on whatever tick they happen to"
            )
        self.held_at: list[int] = []
        self.absent: set[str] = set()
        self.joined: dict[str, int] = {}
        self._done: dict[int, FaultDone] = {}
        self._acks: dict[int, set[str]] = {}
        self._sync = threading.Condition()
        # agents gone without a fault saying so: id -> first tick without them
        self.lost: dict[str, int] = {}
        self._new_loss = False
        self.failure = ""  # why the run is not complete ("" while it is)
        self._diags: dict[str, AgentDiag] = {}
        self._cond = threading.Condition()
        self._stop = threading.Event()
        # this tick's outstanding commands: agent -> the tick of its command the world waits
        # for; _on_cmd clears entries and sets _woken when none is left (one wake-up per tick
        # instead of one per command, and no O(N) re-check per command)
        self._pending: dict[str, int] = {}
        self._pending_lock = threading.Lock()
        self._woken = threading.Event()

        def q(topic: str) -> QoSProfile:
            return topic_profile(spec.qos, topic)

        self.clock_pub = node.publisher(k.clock, q("clock"))
        self.state_pubs = [node.publisher(k.state(vid), q("state")) for vid in self.ids]
        # batching (issue 23.1): host -> its vehicles' indices, the States writers, and
        # whether anyone reads each per-vehicle state key
        self.hosts = host_groups(self.ids, batch) if batch else {}
        self._host_ids = {h: frozenset(ids) for h, ids in self.hosts.items()}
        self._host_of = [""] * len(self.ids)
        for h, ids in self.hosts.items():
            for vid in ids:
                self._host_of[self.index[vid]] = h
        self.host_pubs = {h: node.publisher(k.host_states(h), q("state")) for h in self.hosts}
        self._state_demand = [Demand(p) for p in self.state_pubs] if batch else []
        self.metrics_pub = node.publisher(k.metrics, q("metrics"))
        # the live metrics are for observers and bridges only: computed and put while one
        # reads them (metrics.json is computed from the recording either way)
        self._metrics_demand = Demand(self.metrics_pub)
        self._metrics_every = max(1, int(round(0.1 / spec.dt)))  # ticks between samples
        self.status_pub = node.publisher(k.status, q("status"))
        self.obstacles_pub = node.publisher(k.obstacles, q("obstacles"))
        self.scenario_pub = node.publisher(k.scenario, q("scenario"))
        if batch:  # the hosts' batches; cmd/<id> is then put only for its readers
            node.subscriber(k.host_cmds("*"), Commands, q("cmd"), self._on_cmds)
        else:
            node.subscriber(k.cmd("*"), Command, q("cmd"), self._on_cmd)
        node.subscriber(k.diag("*"), AgentDiag, q("diag"), self._on_diag)
        # the envelope: a request whose fault fails the gate is still answered (ChaosReply)
        node.subscriber(k.chaos, ChaosEnvelope, CONTROL, self._on_chaos)
        self.chaos_reply_pub = node.publisher(k.chaos_reply, CONTROL)
        self.hold_pub = node.publisher(k.hold, CONTROL)
        self.roster_pub = node.publisher(k.roster, CONTROL)
        node.subscriber(k.fault_done, FaultDone, CONTROL, self._on_fault_done)
        node.subscriber(k.roster_ack("*"), RosterAck, CONTROL, self._on_roster_ack)
        self._alive_key = {vid: k.alive("agent", vid) for vid in self.ids}
        self.agents = node.liveliness(k.alive("agent", "*"), lambda _k, _up: self._woken.set())
        node.declare_token(k.world_alive)
        # zfleet world --ros2: the same states, clock and obstacles as ROS 2 topics on rmw_zenoh
        self.ros2: RmwZenohPublisher | None = None

    # ---- inbound -------------------------------------------------------------------------
    def _on_cmds(self, msg: Commands, key: str) -> None:
        """A host's batch: each command as if on its own key, if the host hosts its vehicle."""
        host = FleetKeys.last_chunk(key)
        ids = self._host_ids.get(host)
        if ids is None or msg.host != host:
            self.node.counters.add("rejected")
            self.node.ratelog.warning("cmds", "rejected Commands on %s (host %r)", key, msg.host)
            return
        for c in msg.commands:
            if c.id in ids:
                self._take_cmd(c.id, c, key)
            else:
                self.node.counters.add("rejected")
                self.node.ratelog.warning(
                    "cmds", "rejected command for %r in %s's batch", c.id, host
                )

    def _on_cmd(self, msg: Command, key: str) -> None:
        self._take_cmd(FleetKeys.last_chunk(key), msg, key)

    def _take_cmd(self, vid: str, msg: Command, key: str) -> None:
        i = self.index.get(vid)
        if (
            i is None or msg.id != vid or len(msg.u) != self.dims[i] or msg.k > self.tick + 1
        ):  # a command from the future is forged or broken
            self.node.counters.add("rejected")
            self.node.ratelog.warning(
                "cmd", "rejected command on %s (id %r, %d values)", key, msg.id, len(msg.u)
            )
            return
        self.cmds.put(vid, msg.k, msg)
        # Under the lock, after the put: either _wait_commands already sees the command in
        # the store, or it has published its pending set and this clears the entry. (Checked
        # without the lock, a command landing while the set was being computed was missed and
        # the world sat out the whole step_timeout.)
        with self._pending_lock:
            if self._pending.get(vid) == msg.k:
                del self._pending[vid]
                if not self._pending:
                    self._woken.set()

    def _on_diag(self, msg: AgentDiag, key: str) -> None:
        if msg.id in self.index and msg.id == FleetKeys.last_chunk(key):
            with self._cond:
                self._diags[msg.id] = msg
                if not msg.final:
                    self.recorder.record_diag(msg.t, msg.id, msg.controller)
                self._cond.notify_all()

    def _on_chaos(self, env: ChaosEnvelope, _key: str) -> None:
        """Gate a runtime fault request and answer it; apply the link faults that pass. A
        refused one is counted as a decode error, as every agent's decoder counts it."""
        msg, problem = gate_chaos(env)
        self.chaos_reply_pub.put(
            ChaosReply(
                request_id=env.request_id,
                origin=env.origin,
                accepted=msg is not None,
                problem=problem,
            )
        )
        if msg is None:
            self.node.counters.add("decode_errors")
            self.node.counters.add("chaos_refused")
            self.node.ratelog.warning(
                "chaos", "refused a runtime fault from %s: %s", env.origin, problem
            )
            return
        if msg.fault.kind in ("drop", "delay", "partition"):
            self.plan.add(msg.fault)
            self.injected.append(msg.fault)
            log.warning("runtime fault %s from %s: %s", msg.fault.kind, msg.origin, msg.fault)
        elif msg.fault.kind in PROCESS_FAULTS and not self._holds_faults:
            self.injected.append(msg.fault)  # its loss is expected (_crashed_by_plan)
            log.warning(
                "runtime fault %s from %s on %s (no launcher: no hold)",
                msg.fault.kind,
                msg.origin,
                ", ".join(msg.fault.agents),
            )
        elif msg.fault.kind in PROCESS_FAULTS:
            with self._hold_lock:  # never on a tick the run loop has already passed
                tick = max(fault_tick(msg.fault.start, self.spec.dt), self.tick + 1)
                self._schedule(msg.fault, tick)
            self.injected.append(msg.fault)
            log.warning(
                "runtime fault %s from %s on %s: hold at tick %d",
                msg.fault.kind,
                msg.origin,
                ", ".join(msg.fault.agents),
                tick,
            )

    def _crashed_by_plan(self, vid: str, k: int) -> bool:
        """Realtime, or no launcher: a crash fault (scheduled or runtime) has hit ``vid`` by
        tick ``k``, so its loss is expected (the launcher kills on the wall clock there; an
        agent in a container exits when the request reaches it, before the fault's start;
        lock-step under `zfleet run` uses holds)."""
        t = k * self.spec.dt
        early = 0.0 if self._supervised else math.inf
        return any(
            f.kind == "crash" and vid in f.agents and f.start <= t + self.spec.dt + early
            for f in self.injected
        )

    def _schedule(self, f: Fault, tick: int) -> None:
        """Hold at ``tick`` for process fault ``f`` (lock-step; the world itself is not held
        for: a crash of the world is the launcher's business)."""
        if f.kind in PROCESS_FAULTS and any(a != "world" for a in f.agents):
            self.process_faults.append((tick, f))
            self.holds.add(tick)

    def _on_fault_done(self, msg: FaultDone, _key: str) -> None:
        with self._sync:
            self._done[msg.k] = msg
            self._sync.notify_all()

    def _on_roster_ack(self, msg: RosterAck, key: str) -> None:
        if msg.id not in self.index or msg.id != FleetKeys.last_chunk(key):
            self.node.counters.add("rejected")
            return
        with self._sync:
            self._acks.setdefault(msg.k, set()).add(msg.id)
            self._sync.notify_all()

    def stop(self) -> None:
        self._stop.set()
        self._woken.set()

    # ---- outbound ------------------------------------------------------------------------
    def _publish_states(self, k: int, t: float) -> None:
        p = self.plant
        # rows as floats once per array, not per vehicle (N numpy calls less per array)
        pos, vel = p.positions().tolist(), p.velocities().tolist()
        eul, om, xs = p.eulers().tolist(), p.omegas().tolist(), p.full_states()
        self.clock_pub.put(ClockTick(k=k, t=t, dt=self.spec.dt))
        ros2 = self.ros2
        if ros2 is not None:
            ros2.clock(t)
        faulty = not self.plan.empty
        absent = self.absent
        batches: dict[str, list[VehicleState]] | None = (
            {h: [] for h in self.hosts} if self.hosts else None
        )
        demand, host_of = self._state_demand, self._host_of
        rows = zip(
            self._id_kind,
            map(tuple, pos),
            map(tuple, vel),
            map(tuple, eul),
            map(tuple, om),
            xs,
            strict=True,
        )
        for i, ((vid, kind), position, velocity, euler, omega, x) in enumerate(rows):
            if absent and vid in absent:  # no process to read it (a frozen one would later)
                continue
            if faulty and self.plan.dropped("world", vid, k):
                self.node.counters.add("fault_dropped")
                continue
            msg = VehicleState(
                k=k,
                t=t,
                id=vid,
                kind=kind,
                position=position,
                velocity=velocity,
                euler=euler,
                omega=omega,
                x=tuple(x),
            )
            if ros2 is not None:
                ros2.state(msg)
            if batches is None:
                self.state_pubs[i].put(msg)
                continue
            batches[host_of[i]].append(msg)
            if demand[i].wanted:  # an observer, a tool, a bridge reads state/<id>
                self.state_pubs[i].put(msg)
        if batches is not None:
            for h, states in batches.items():
                if states:
                    self.host_pubs[h].put(States(k=k, t=t, host=h, states=tuple(states)))

    def _alive_agents(self) -> set[str]:
        """The fleet's agents whose liveliness token is up (the same test as _missing)."""
        alive, absent = self.agents.alive, self.absent
        return {a for a in self.ids if self._alive_key[a] in alive and a not in absent}

    def _wait_commands(self, k: int, deadline: float) -> None:
        """Until every live agent's command for tick k (as the fault plan leaves it) is in."""
        while not self._stop.is_set():
            with self._pending_lock:
                self._pending = self._missing(k)
                if not self._pending:
                    return
                self._woken.clear()
            rest = deadline - time.monotonic()
            if rest <= 0 or not self._woken.wait(rest):
                if self._lockstep and not self._router_reachable():
                    self._fail(f"router gone at tick {k}")
                    self._stop.set()
                return  # timed out: _collect_inputs counts what is late
            # all in, an agent's liveliness changed, or stop(): look again

    def _missing(self, k: int) -> dict[str, int]:
        """Live agents whose command for tick k is not in yet -> the tick wanted from them."""
        alive, absent = self.agents.alive, self.absent
        cmds = self.cmds
        if self.plan.empty:  # every wanted tick is k: one lock, no fault-plan walk per agent
            live = [a for a in self.ids if self._alive_key[a] in alive and a not in absent]
            return dict.fromkeys(cmds.lacking(live, k), k)
        out: dict[str, int] = {}
        for a in self.ids:
            if self._alive_key[a] in alive and a not in absent:
                want = cmds.wanted_tick(a, k)
                if want is not None and not cmds.has(a, want):
                    out[a] = want
        return out

    def _collect_inputs(self, k: int) -> list[np.ndarray]:
        live = self._alive_agents()
        # Without link faults every live agent's wanted tick is k (TickStore.wanted_tick): when
        # all of them are in, take them under one lock instead of a fault-plan walk and a lock
        # per agent (the same commands: the store keys each by its own tick).
        fresh = None
        if self.plan.empty:
            fresh = self.cmds.take_all([vid for vid in self.ids if vid in live], k)
        on_time = iter(fresh or ())
        for i, vid in enumerate(self.ids):
            if fresh is not None and vid in live:
                self.held[i] = np.asarray(next(on_time).u, float)  # type: ignore[attr-defined, type-var]
                self.received[i] += 1
                continue
            if vid not in live:
                self.uncontrolled[i] += 1
                if (
                    vid not in self.absent
                    and vid not in self.lost
                    and not self._crashed_by_plan(vid, k)
                ):
                    self.lost[vid] = k
                    self._new_loss = True
                if self.spec.uncontrolled != "hold":
                    self.held[i] = self.idle[i].copy()
                continue
            want = self.cmds.wanted_tick(vid, k)
            c = self.cmds.get(vid, want)
            if c is None:
                self.late[i] += 1
                continue
            self.held[i] = np.asarray(c.u, float)  # type: ignore[attr-defined, type-var]
            if c.k == k:  # type: ignore[attr-defined]
                self.received[i] += 1
            elif want == k:
                self.late[i] += 1
            else:
                self.faulted[i] += 1
        return self.held

    # ---- main loop -----------------------------------------------------------------------
    def run(self) -> int:
        spec = self.spec
        try:  # an unwritable run folder fails now, not after the whole run
            self.recorder.open()
        except OSError as exc:
            err = output_error(self.out_dir, exc)
            log.error("%s", err)
            self.status_pub.put(WorldStatus(state="failed", detail=str(err)[:4096]))
            return ExitCode.FAILED
        self.obstacles_pub.put(Obstacles(obstacles=spec.obstacles))
        if self.ros2 is not None:
            self.ros2.obstacles(spec.obstacles)
        roles = tuple((v.id, v.kind, v.role) for v in spec.vehicles)
        self.scenario_pub.put(
            ScenarioSummary(name=spec.name, task=spec.task, vehicles=roles, toml=spec.scenario_toml)
        )
        self.status_pub.put(WorldStatus(state="waiting"))
        wanted = {self.keys.alive("agent", vid) for vid in self.ids}
        end = time.monotonic() + spec.start_timeout
        missing = wanted
        next_query = time.monotonic() + 2.0
        next_progress = time.monotonic() + 5.0
        seen = 0  # agents up at the last query check
        query: threading.Thread | None = None
        while missing and not self._stop.is_set() and time.monotonic() < end:
            missing = self.agents.wait_for(wanted, min(0.2, max(0.0, end - time.monotonic())))
            if missing and time.monotonic() >= next_progress:  # long start-ups show progress
                log.info(
                    "waiting for agents: %d of %d up (%.0f s left)",
                    len(wanted) - len(missing),
                    len(wanted),
                    end - time.monotonic(),
                )
                next_progress = time.monotonic() + 5.0
            if missing and time.monotonic() >= next_query:
                # the subscriber's history query can come back partial when hundreds of
                # agents start at once on a loaded machine: when no token came for 2 s, ask
                # for the tokens that exist now. On a thread of its own: this loop sees the
                # last agents come up while a query of hundreds of tokens is still answered
                # (it can take seconds), and no query loads the router while tokens still flow.
                up = len(wanted) - len(missing)
                if up == seen and (query is None or not query.is_alive()):
                    query = threading.Thread(
                        target=self._query_agent_tokens, daemon=True, name="world-query"
                    )
                    query.start()
                seen = up
                next_query = time.monotonic() + 2.0
        if missing:
            names = sorted(FleetKeys.last_chunk(m) for m in missing)
            why = "stopped" if self._stop.is_set() else f"not up after {spec.start_timeout:.0f} s"
            log.error("agents %s: %s", why, ", ".join(names))
            self.status_pub.put(WorldStatus(state="failed", detail=f"agents {why}"))
            self.failure = "interrupted" if self._stop.is_set() else f"agents {why}"
            if not self._write(0, 0.0):
                return ExitCode.FAILED
            return ExitCode.OK if self._stop.is_set() else ExitCode.START_TIMEOUT
        self.status_pub.put(WorldStatus(state="running"))
        log.info(
            "all %d agents up; %s run of %.1f s at dt=%.3f s",
            len(self.ids),
            spec.mode,
            spec.duration,
            spec.dt,
        )
        ticks = int(round(spec.duration / spec.dt))
        freeze_start_up_objects()
        wall0 = time.monotonic()
        next_progress = wall0 + 2.0
        code, detail, k = ExitCode.OK, "", 0
        try:
            for k in range(ticks):
                if self._stop.is_set():
                    detail = "stopped"
                    self._fail("interrupted")
                    break
                t = k * spec.dt
                with self._hold_lock:
                    self.tick = k
                    hold = k in self.holds
                if hold:
                    self._hold(k)
                self._step(k, t, wall0)
                if self._new_loss and self._check_losses(k):
                    detail = self.failure
                    break
                now = time.monotonic()
                if now >= next_progress:
                    next_progress = now + 2.0
                    log.info(
                        "t=%.1f/%.1f s  rtf %.2fx  late %d",
                        t + spec.dt,
                        spec.duration,
                        (t + spec.dt) / (now - wall0),
                        int(self.late.sum()),
                    )
            else:
                k = ticks
        except NonFiniteState as exc:
            log.error("%s", exc)
            code, detail = ExitCode.FAILED, str(exc)
        except OSError as exc:  # the spool file: disk full, folder gone
            err = output_error(self.recorder.spool or self.out_dir, exc)
            log.error("%s (tick %d)", err, k)
            code, detail = ExitCode.FAILED, str(err)
        except Exception as exc:  # a bug must still leave a valid, incomplete run folder
            log.exception("world failed at tick %d", k)
            code, detail = ExitCode.FAILED, f"{type(exc).__name__}: {exc}"
        if detail:
            self._fail(detail)
        if not detail:  # the final state, after the last integration
            p = self.plant
            self.recorder.record(k * spec.dt, p.positions(), p.velocities(), p.eulers())
        wall = time.monotonic() - wall0
        failed = code != ExitCode.OK or self.failure not in ("", "interrupted")
        self.status_pub.put(
            WorldStatus(
                state="failed" if failed else "done", k=k, t=k * spec.dt, detail=self.failure[:4096]
            )
        )
        self._gather_final_diags(timeout=2.0)
        if not self._write(k, wall):
            return ExitCode.FAILED
        if failed:
            log.error("run not complete: %s", self.failure)
            return ExitCode.FAILED
        return code

    def _fail(self, reason: str) -> None:
        """Record why the run is not complete (the first reason wins)."""
        if not self.failure:
            self.failure = reason

    def _write(self, k: int, wall: float) -> bool:
        """trajectories.npz + metrics.json; on an output error, one line, ``PARTIAL``."""
        try:
            result = self.recorder.write(
                self.out_dir, self._extra(k, wall, complete=not self.failure)
            )
        except (OSError, OutputError) as exc:
            err = exc if isinstance(exc, OutputError) else output_error(self.out_dir, exc)
            log.error("%s", err)
            self.recorder.close(remove=False)
            mark_partial(self.out_dir, f"world: {err}")
            return False
        log.info(
            "wrote %s (formation_rms %.3f m, %d late commands)",
            self.out_dir,
            result["formation_rms_m"],
            result["late_commands"],
        )
        return True

    # ---- lock-step process faults ----------------------------------------------------------
    def _hold(self, k: int) -> None:
        """Hold at tick ``k`` until the launcher has done what is due and every process of the
        fleet sees the same roster (docs/ARCHITECTURE.md "Faults and supervision")."""
        spec = self.spec
        limit = max(spec.start_timeout, spec.step_timeout)
        with self._hold_lock:
            due = tuple(f for tick, f in self.process_faults if tick == k)
        self.held_at.append(k)
        log.info("hold at tick %d (t=%.3f s) for %d process fault(s)", k, k * spec.dt, len(due))
        self.hold_pub.put(FaultHold(k=k, t=k * spec.dt, faults=due))
        with self._sync:
            if not self._sync.wait_for(lambda: k in self._done or self._stop.is_set(), limit):
                self._fail(f"no launcher answered the fault hold at tick {k} in {limit:g} s")
                log.error("%s", self.failure)
                return
            done = self._done.pop(k, None)
        if done is None:
            return
        ids = set(self.ids)
        gone, frozen, up = (set(done.gone) & ids, set(done.frozen) & ids, set(done.up) & ids)
        with self._hold_lock:
            self.holds.update(h for h in done.holds if h > k)
        self.absent = (self.absent | gone | frozen) - up
        for a in up:
            self.joined[a] = k
        # the world's own liveliness view agrees: killed tokens gone, (re)started ones up
        want_up = {self._alive_key[a] for a in up}
        want_gone = {self._alive_key[a] for a in gone}
        end = time.monotonic() + limit
        while not self._stop.is_set():
            missing = self.agents.wait_for(want_up, 0.05)
            if not missing and not (want_gone & self.agents.alive):
                break
            if time.monotonic() >= end:
                late = sorted(
                    FleetKeys.last_chunk(x) for x in missing | (want_gone & self.agents.alive)
                )
                self._fail(
                    f"hold at tick {k}: liveliness of {', '.join(late)} did not "
                    f"follow the fault in {limit:g} s"
                )
                log.error("%s", self.failure)
                self.absent |= {FleetKeys.last_chunk(x) for x in missing}
                break
        present = self._alive_agents()
        self.roster_pub.put(
            Roster(
                k=k, absent=tuple(sorted(self.absent)), joined=tuple(sorted(self.joined.items()))
            )
        )
        with self._sync:
            if not self._sync.wait_for(
                lambda: present <= self._acks.get(k, set()) or self._stop.is_set(), limit
            ):
                slow = sorted(present - self._acks.get(k, set()))
                self._fail(f"hold at tick {k}: no roster ack from {', '.join(slow)}")
                log.error("%s", self.failure)
            self._acks.pop(k, None)
        log.info(
            "hold at tick %d done: absent [%s]%s",
            k,
            ", ".join(sorted(self.absent)),
            f", {done.detail}" if done.detail else "",
        )

    def _check_losses(self, k: int) -> bool:
        """Agents went away without a fault saying so: the run is not complete. Returns
        whether to stop (the router is gone, or no agent is left to control anything)."""
        self._new_loss = False
        lost = sorted(self.lost)
        names = ", ".join(lost[:20]) + (f" and {len(lost) - 20} more" if len(lost) > 20 else "")
        everyone = not self._alive_agents()
        # every token vanishes at once when the router link drops, a moment before the
        # session stops listing the router: give it up to 2 s before blaming the agents
        end = time.monotonic() + (2.0 if everyone else 0.0)
        reachable = self._router_reachable()
        while reachable and time.monotonic() < end:
            time.sleep(0.05)
            reachable = self._router_reachable()
        if not reachable:
            if self.failure.startswith("agents lost"):  # that was the router going away
                self.failure = ""
            self._fail(f"router gone at tick {k} (lost agents: {names})")
            log.error("%s: stopping", self.failure)
            return True
        if self.failure.startswith("agents lost"):  # the list grew
            self.failure = ""
        self._fail(f"agents lost without a fault: {names} (from tick {min(self.lost.values())})")
        log.warning("%s", self.failure)
        if everyone:
            log.error("no agent left at tick %d: stopping", k)
            return True
        return False

    def _router_reachable(self) -> bool:
        try:
            info = self.node.session.info
            return bool(info.routers_zid()) or bool(info.peers_zid())
        except Exception:  # a closed session
            return False

    def _step(self, k: int, t: float, wall0: float) -> None:
        spec = self.spec
        self.tick = k
        p = self.plant
        pos, vel = p.positions(), p.velocities()
        self._publish_states(k, t)
        # recorded while the agents compute tick k (the same state: nothing has moved yet)
        self.recorder.record(t, pos, vel, p.eulers())
        if self._metrics_demand.wanted and k % self._metrics_every == 0:
            self.metrics_pub.put(MetricsSample(k=k, t=t, **self.recorder.instant()))  # type: ignore[arg-type]
        # With every actuator delay >= 1 tick, the input applied over tick k was issued at
        # k - 1 or earlier: integrate now, while the agents compute tick k (same numbers, the
        # world's physics and the agents' control overlap instead of alternating).
        overlap = spec.overlap and self.delay.min_delay >= 1
        if overlap:
            wind, current = self.disturbances.step(spec.dt)
            p.step(self.delay.peek(), wind, current, spec.dt, k)
        if spec.mode == "lockstep":
            self._wait_commands(k, time.monotonic() + spec.step_timeout)
        else:
            deadline = wall0 + (k + 1) * spec.dt
            self._wait_commands(k, deadline)
            rest = deadline - time.monotonic()
            if rest > 0:
                time.sleep(rest)
            else:
                self.node.counters.add("overrun_ticks")
        inputs = self._collect_inputs(k)
        self.recorder.record_inputs(t, inputs)
        if overlap:
            self.delay.store(inputs)
        else:
            applied = self.delay.push(inputs)
            wind, current = self.disturbances.step(spec.dt)
            p.step(applied, wind, current, spec.dt, k)

    def _query_agent_tokens(self) -> None:
        """Add every agent liveliness token the router knows now to ``self.agents``."""
        new = self.agents.query()
        if new:
            log.info("liveliness query found %d agent(s) the subscription had not", len(new))

    def _gather_final_diags(self, timeout: float) -> None:
        live = self._alive_agents()
        with self._cond:
            self._cond.wait_for(
                lambda: all((d := self._diags.get(a)) is not None and d.final for a in live),
                timeout,
            )

    def _extra(self, ticks: int, wall: float, complete: bool) -> dict[str, Any]:
        sim = ticks * self.spec.dt
        counters = self.node.counters.snapshot()
        per_agent: dict[str, dict[str, Any]] = {}
        agent_decode = agent_rejected = agent_dropped = 0
        safety: dict[str, Any] = {
            "active_ticks": 0,
            "held_ticks": 0,
            "infeasible_ticks": 0,
            "held_agents": [],
        }
        with self._cond:
            diags = dict(self._diags)
        for i, vid in enumerate(self.ids):
            d = diags.get(vid)
            row: dict[str, Any] = {
                "late_commands": int(self.late[i]),
                "commands": int(self.received[i]),
                "uncontrolled_ticks": int(self.uncontrolled[i]),
                "downtime_s": int(self.uncontrolled[i]) * self.spec.dt,
                "fault_held_commands": int(self.faulted[i]),
            }
            if d is not None:
                row["counters"] = dict(d.counters)
                row["controller"] = dict(d.controller)
                row["law"] = d.law
                row["tracking_ms"] = list(d.tracking_ms)
                agent_decode += d.counters.get("decode_errors", 0)
                agent_rejected += d.counters.get("rejected", 0)
                agent_dropped += d.counters.get("fault_dropped", 0)
                for name in ("active", "held", "infeasible"):  # agents/safety.py
                    safety[f"{name}_ticks"] += d.counters.get(f"safety_{name}_ticks", 0)
                if d.counters.get("safety_held_ticks", 0):
                    safety["held_agents"].append(vid)
            per_agent[vid] = row
        return {
            "ticks": ticks,
            "sim_time_s": sim,
            "wall_time_s": wall,
            "realtime_factor": sim / wall if wall > 0 else None,
            "ticks_per_s": ticks / wall if wall > 0 else None,
            "late_commands": int(self.late.sum()),
            "decode_errors": counters.get("decode_errors", 0) + agent_decode,
            "rejected": counters.get("rejected", 0) + agent_rejected,
            "overrun_ticks": counters.get("overrun_ticks", 0),
            "scenario": self.spec.name,
            "task": self.spec.task,
            "mode": self.spec.mode,
            "seed": self.spec.seed,
            "dt": self.spec.dt,
            "complete": complete,
            "failure": self.failure or None,
            "faults": {
                "injected": [msgspec.to_builtins(f) for f in self.injected],
                "dropped_messages": counters.get("fault_dropped", 0) + agent_dropped,
                "held_commands": int(self.faulted.sum()),
                "uncontrolled_ticks": int(self.uncontrolled.sum()),
                # downtime is uncontrolled sim time: uncontrolled ticks x dt, per agent
                "downtime_s": {
                    vid: int(n) * self.spec.dt
                    for vid, n in zip(self.ids, self.uncontrolled, strict=True)
                    if n
                },
                "holds": list(self.held_at),
                "lost_agents": dict(self.lost),
            },
            # the obstacle safety filter: ticks it changed a reference, held a vehicle off at a
            # margin because its desired point was inside it, found no safe velocity
            "safety": safety,
            "per_agent": per_agent,
        }
