"""``zfleet run``: router + world + one process per agent, supervised, then the report.

Every child runs ``python -m zfleet.launch.cli world|agent ...`` in its own process group; its
output is prefixed with its name. On Ctrl-C / SIGTERM, or when the world finishes, children get
SIGTERM, then SIGKILL after a grace period; every pid is reaped before the launcher returns.
With ``agents_per_process`` K > 1 the vehicles are hosted K per child (``zfleet agents --ids``,
children ``agents-0``, ``agents-1``, ...); supervision, restarts and pids are per child.

Process faults in lock-step are executed at the world's holds (:class:`FaultHold` -> act ->
:class:`FaultDone`), so they land on the same tick in every run; restarts after their backoff
and thaws are scheduled in sim ticks and held for the same way. Realtime runs act on the sim
time of the clock. An output error (a bad ``--out``, a full disk) ends the run at once: the
children are stopped, the router session closed, the folder marked ``PARTIAL`` and
:attr:`RunResult.output_error` set.
"""

from __future__ import annotations

import json
import logging
import math
import os
import re
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path
from typing import IO, Any

import msgspec

from zfleet.middleware.dds.pubsub import Node
from zfleet.middleware.dds.qos import CONTROL, SENSOR_DATA
from zfleet.middleware.dds.session import free_port, open_router, tcp_endpoint
from zfleet.middleware.fleet import isolation
from zfleet.middleware.fleet.acl import OPERATOR_CN
from zfleet.middleware.fleet.faults import (
    MAX_TICK,
    PROCESS_FAULTS,
    SUPERVISED_ENV,
    Fault,
    fault_tick,
)
from zfleet.middleware.fleet.keys import FleetKeys, host_groups
from zfleet.middleware.fleet.messages import ChaosRequest, ClockTick, FaultDone, FaultHold
from zfleet.world import rundir
from zfleet.world.outputs import OutputError, mark_partial, output_error, write_json

from .endpoints import register
from .scenario import Scenario, to_toml

log = logging.getLogger("zfleet.launch")
# Where the lock-step traffic flows: through the launcher's router (every session a client of
# it), or peer to peer between the world and the agents (docs/ARCHITECTURE.md "Large fleets").
DATA_PATHS = ("router", "p2p")


@dataclass
class Child:
    name: str
    proc: subprocess.Popen[bytes]
    pump: threading.Thread | None = None
    code: int | None = None
    optional: bool = False  # an observer: its exit code never fails the run
    args: list[str] = field(default_factory=list)
    replaced: bool = False  # a restarted agent's earlier incarnation
    held: bool = False  # killed or frozen at a lock-step hold: its restart is held for too


@dataclass
class RunResult:
    out_dir: Path
    codes: dict[str, int | None] = field(default_factory=dict)
    interrupted: bool = False
    optional_codes: dict[str, int | None] = field(default_factory=dict)
    output_error: str = ""  # one line: a run file could not be written

    @property
    def ok(self) -> bool:
        return (
            not self.interrupted
            and not self.output_error
            and all(c == 0 for c in self.codes.values())
        )


def _pump(name: str, stream: IO[bytes], width: int, log_file: Path | None = None) -> None:
    """Copy a child's output to the console, prefixed with its name, and unprefixed to its
    ``logs/<name>.log`` (appended: a restarted agent continues the same file). A log file that
    cannot be written (disk full) stops the file copy, never the console's."""
    prefix = f"[{name:<{width}}] "
    sink: IO[bytes] | None = None
    if log_file is not None:
        try:
            log_file.parent.mkdir(parents=True, exist_ok=True)
            sink = open(log_file, "ab")  # noqa: SIM115 - closed below
        except OSError:
            sink = None
    for line in iter(stream.readline, b""):
        sys.stdout.write(prefix + line.decode(errors="replace"))
        sys.stdout.flush()
        if sink is not None:
            try:
                sink.write(line)
                sink.flush()
            except OSError:
                sink.close()
                sink = None
    stream.close()
    if sink is not None:
        sink.close()


LOG_DIR = "logs"  # <run folder>/logs/<process name>.log


def default_out_dir(sc: Scenario, root: Path = Path("runs")) -> Path:
    """``root/<name>-<timestamp>``: the name reduced to one path component of safe characters,
    so no scenario name (``../../x``, ``/etc``) puts the run folder outside ``root``."""
    stamp = datetime.now().strftime("%Y%m%d-%H%M%S")
    name = re.sub(r"[^A-Za-z0-9_.-]+", "_", sc.name).strip("._")[:64] or "run"
    out = root / f"{name}-{stamp}"
    n = 1
    while out.exists():
        n += 1
        out = root / f"{name}-{stamp}-{n}"
    return out


def _signal(c: Child, sig: int) -> None:
    """Signal a child's process group; one that is already gone is not an error."""
    try:
        os.killpg(c.proc.pid, sig)
    except ProcessLookupError:
        log.warning("%s: already gone (signal %s)", c.name, signal.Signals(sig).name)


class Launcher:
    """Starts and supervises the processes of one run."""

    def __init__(
        self,
        sc: Scenario,
        out_dir: Path,
        listen: Sequence[str] = (),
        grace: float = 20.0,
        observers: Sequence[tuple[str, list[str]]] = (),
        secure: bool = False,
        agents_per_process: int = 1,
        share_session: bool = False,
        ros2_domain: int | None = None,
        batch: bool = True,
        data_path: str = "router",
    ) -> None:
        self.sc = sc
        self.ros2_domain = ros2_domain  # --ros2: the world also speaks rmw_zenoh on this domain
        if data_path not in DATA_PATHS:
            raise ValueError(f"data path {data_path!r}: one of {', '.join(DATA_PATHS)}")
        # p2p: the world and the agents are Zenoh peers linked directly (the world listens on
        # a loopback port of its own), the router only for discovery, observers and tools
        self.data_path = data_path
        self.share_session = share_session
        # K > 1: the world and the hosts exchange one batch per host and tick (agents/host.py)
        self.batch = batch
        # K > 1: vehicles are hosted K per child ``agents-<i>`` (``zfleet agents --ids ...``)
        self.agents_per_process = max(1, int(agents_per_process))
        self.group_of: dict[str, str] = {}  # vehicle id -> the child that hosts it
        # (name, zfleet argv without --connect): read-only observers, supervised but optional
        self.observers = list(observers)
        self.out_dir = out_dir
        self.listen = list(listen)
        self.grace = grace
        self.secure = secure  # mutual TLS + router ACL (launch/secure.py)
        self._secure: Any = None
        self.children: list[Child] = []
        self._interrupted = threading.Event()
        self._abort = threading.Event()  # an output error: stop the fleet at once
        self._force = threading.Event()
        self._lock = threading.Lock()
        self._width = 5
        self.sim_time = 0.0
        self.lockstep = sc.clock.mode == "lockstep"
        # realtime: process faults run on the clock's sim time; lock-step: at the world's holds
        # (a fault on the world itself is never held for: it runs on the clock in both modes)
        self._process_faults: list[Fault] = [
            f
            for f in sc.faults
            if f.kind in PROCESS_FAULTS and (not self.lockstep or "world" in f.agents)
        ]
        self._thaw: list[tuple[float, Child]] = []
        self._hold_q: list[FaultHold] = []
        self._at_tick: dict[int, list[tuple[str, str]]] = {}  # tick -> (restart|thaw, child)
        self.executed: list[dict[str, Any]] = []
        self.restarts: dict[str, int] = {}
        self.down_since: dict[str, float] = {}
        self._seed = isolation.new_seed()  # the fleet sessions' Zenoh ids

    def _spawn(self, name: str, args: list[str], width: int, fleet: bool = True) -> Child:
        cmd = [
            sys.executable,
            "-m",
            "zfleet.launch.cli",
            *args,
            *(self._secure.child_args(name) if self._secure is not None else ()),
        ]
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        env.pop(isolation.SEED_ENV, None)
        env[SUPERVISED_ENV] = "1"  # this launcher answers the world's fault holds
        if fleet:  # the world and the agents take the Zenoh ids the router knows
            env[isolation.SEED_ENV] = self._seed
        proc = subprocess.Popen(
            cmd,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
            env=env,
            start_new_session=True,
        )
        child = Child(name, proc, args=list(args))
        assert proc.stdout is not None
        child.pump = threading.Thread(
            target=_pump,
            args=(name, proc.stdout, width, self.out_dir / LOG_DIR / f"{name}.log"),
            daemon=True,
        )
        child.pump.start()
        self.children.append(child)
        return child

    def _on_signal(self, signum: int, _frame: object) -> None:
        if self._interrupted.is_set():
            log.warning("second %s: killing the fleet now", signal.Signals(signum).name)
            self._force.set()
            return
        log.warning(
            "received %s: stopping the fleet (again to kill at once)", signal.Signals(signum).name
        )
        self._interrupted.set()

    def run(self) -> RunResult:
        """Raises OutputError (before anything started) when the run folder is unusable."""
        scenario_file = self.out_dir / rundir.SCENARIO
        try:
            self.out_dir.mkdir(parents=True, exist_ok=True)
            scenario_file.write_text(to_toml(self.sc))
        except OSError as exc:
            raise output_error(scenario_file, exc) from None
        # readers outside the fleet get a DROP path (middleware/fleet/isolation.py)
        iso = isolation.router_overrides(self._seed, [v.id for v in self.sc.vehicles])
        if self.secure:
            from .secure import for_scenario

            self._secure = for_scenario(self.sc, self.out_dir, self.listen)
            router, endpoints = open_router(
                self._secure.listen, overrides=iso, config_file=self._secure.router_config
            )
        else:
            router, endpoints = open_router(self.listen, overrides=iso)
        node = Node(router, "launcher")  # owns the router session; closed last
        unregister = register("run", endpoints, self.sc.fleet, self.out_dir)
        result = RunResult(self.out_dir)
        errors: list[OutputError] = []
        old = {s: signal.signal(s, self._on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
        try:
            print(
                f"zfleet: router listening on {', '.join(endpoints)} (fleet {self.sc.fleet!r})",
                flush=True,
            )
            print(f"zfleet: run folder {self.out_dir}", flush=True)
            if self._secure is not None:
                print(
                    f"zfleet: faults at runtime: zfleet chaos ... --connect {endpoints[0]} "
                    f"--zenoh-config {self._secure.client_configs[OPERATOR_CN]}",
                    flush=True,
                )
            connect = ["--connect", endpoints[0]]
            groups = self.agent_groups()
            width = self._width = max(
                [5] + [len(n) for n in groups] + [len(n) for n, _ in self.observers]
            )
            keys = FleetKeys(self.sc.fleet)
            node.subscriber(keys.clock, ClockTick, SENSOR_DATA, self._on_clock)
            node.subscriber(keys.chaos, ChaosRequest, CONTROL, self._on_chaos)
            node.subscriber(keys.hold, FaultHold, CONTROL, self._on_hold)
            self._done_pub = node.publisher(keys.fault_done, CONTROL)
            for name, args in self.observers:  # first, so they see the run from its start
                # readers outside the fleet: no fleet id, so the router drops for them
                self._spawn(name, [*args, *connect], width, fleet=False).optional = True
            ros2 = (
                []
                if self.ros2_domain is None
                else ["--ros2", "--ros-domain", str(self.ros2_domain)]
            )
            batch = (
                ["--batch", str(self.agents_per_process)]
                if self.batch and self.agents_per_process > 1
                else []
            )
            world_p2p: list[str] = []
            agent_p2p: list[str] = []
            if self.data_path == "p2p":
                world_ep = tcp_endpoint(free_port())
                world_p2p = ["--zmode", "peer", "--listen", world_ep]
                agent_p2p = ["--zmode", "peer", "--connect", world_ep]
            world = self._spawn(
                "world",
                [
                    "world",
                    "--scenario",
                    str(scenario_file),
                    "--out",
                    str(self.out_dir),
                    *ros2,
                    *batch,
                    *world_p2p,
                    *connect,
                ],
                width,
            )
            for name, ids in groups.items():
                if self.agents_per_process == 1:
                    args = ["agent", "--id", ids[0]]
                else:
                    args = ["agents", "--ids", ",".join(ids), *batch]
                    if self.share_session:
                        args.append("--share-session")
                self._spawn(
                    name, [*args, "--scenario", str(scenario_file), *agent_p2p, *connect], width
                )
            self._write_pids()
            self._supervise(world)
        except OutputError as exc:
            log.error("%s: stopping the fleet", exc)
            errors.append(exc)
            self._abort.set()
        finally:
            # Each step on its own: a write that raises must not skip the rest, above all not
            # node.close() (an open router session kept `zfleet run` alive, deaf to SIGTERM).
            try:
                for _, c in self._thaw:  # never leave a frozen process behind
                    if c.proc.poll() is None:
                        os.killpg(c.proc.pid, signal.SIGCONT)
                self._stop_all()
                for step in (self._write_pids, self._merge_fault_report):
                    try:
                        step()
                    except OutputError as exc:
                        errors.append(exc)
            finally:
                for s, h in old.items():
                    signal.signal(s, h)
                try:
                    unregister()
                except OSError as exc:  # the endpoint registry: never a reason to hang
                    log.warning("endpoint registry: %s", exc)
                node.close()
        if errors:
            result.output_error = str(errors[0])
            mark_partial(self.out_dir, f"zfleet run: {errors[0]}")
        result.codes = {c.name: c.code for c in self.children if not c.optional and not c.replaced}
        result.optional_codes = {c.name: c.code for c in self.children if c.optional}
        result.interrupted = self._interrupted.is_set()
        return result

    def agent_groups(self) -> dict[str, list[str]]:
        """Child name -> the vehicle ids it hosts: each vehicle alone (named by its id) when
        ``agents_per_process`` is 1, else ``agents-0``, ``agents-1``, ... with K ids each."""
        ids = [v.id for v in self.sc.vehicles]
        per = self.agents_per_process
        if per == 1:
            groups = {i: [i] for i in ids}
        else:
            groups = host_groups(ids, per)
        self.group_of = {i: name for name, members in groups.items() for i in members}
        return groups

    def _supervise(self, world: Child) -> None:
        """Wait for the world to finish; apply process faults; restart agents per policy.

        An agent that dies is restarted under ``supervision.restart`` (on-failure: a non-zero
        exit or a kill; always: any exit before the world is done) after ``backoff * 2^n`` s,
        at most ``max_restarts`` times; otherwise it is reported and the world treats its
        vehicle as uncontrolled. The new process recovers its vehicle's state from the world.
        """
        sup = self.sc.supervision
        reported: set[str] = set()
        pending: dict[str, float] = {}  # agent -> wall time of its restart
        while not self._interrupted.is_set():
            if world.proc.poll() is not None:
                return
            if self.lockstep:
                self._serve_holds()
            self._apply_process_faults()
            now = time.monotonic()
            for c in list(self.children):
                if c is world or c.optional or c.replaced or c.held or c.proc.poll() is None:
                    continue
                code = c.proc.returncode
                failed = code != 0
                restart = sup.restart == "always" or (sup.restart == "on-failure" and failed)
                n = self.restarts.get(c.name, 0)
                if restart and n < sup.max_restarts and c.name not in pending:
                    delay = sup.backoff * 2**n
                    log.warning(
                        "%s exited with code %s: restart %d/%d in %.1f s",
                        c.name,
                        code,
                        n + 1,
                        sup.max_restarts,
                        delay,
                    )
                    pending[c.name] = now + delay
                    self.down_since.setdefault(c.name, now)
                elif c.name not in reported and c.name not in pending and failed:
                    reported.add(c.name)
                    log.warning("%s exited early with code %s", c.name, code)
            for name, when in list(pending.items()):
                if now >= when:
                    del pending[name]
                    old = next(c for c in self.children if c.name == name and not c.replaced)
                    old.replaced = True
                    self.restarts[name] = self.restarts.get(name, 0) + 1
                    self._spawn(name, old.args, self._width, fleet=not old.optional)
                    self.down_since.pop(name, None)
                    self._write_pids()
            time.sleep(0.02 if self.lockstep else 0.05)

    # ---- faults ----------------------------------------------------------------------------
    def _on_clock(self, msg: ClockTick, _key: str) -> None:
        self.sim_time = msg.t

    def _on_hold(self, msg: FaultHold, _key: str) -> None:
        with self._lock:
            self._hold_q.append(msg)

    def _serve_holds(self) -> None:
        """Lock-step: do what is due at each hold of the world, then answer FaultDone."""
        with self._lock:
            holds, self._hold_q = self._hold_q, []
        for h in holds:
            gone: set[str] = set()
            frozen: set[str] = set()
            up: set[str] = set()
            later: list[int] = []
            sup, dt = self.sc.supervision, self.sc.clock.dt
            for f in h.faults:
                for name in f.agents:
                    host = self.group_of.get(name, name)
                    c = self._live_child(host)
                    if host == "world":
                        continue  # on the clock, _apply_process_faults
                    if c is None:
                        log.warning(
                            "fault %s at tick %d: no running agent process %r", f.kind, h.k, name
                        )
                        continue
                    if host != name:
                        log.warning("fault %s on %s hits its whole process %s", f.kind, name, host)
                    members = set(self.agent_groups().get(host, [host]))
                    log.warning("fault: %s %s at tick %d (t=%.2f s)", f.kind, name, h.k, h.t)
                    self.executed.append({"kind": f.kind, "target": name, "t": h.t, "tick": h.k})
                    c.held = True
                    if f.kind == "crash":
                        _signal(c, signal.SIGKILL)
                        c.proc.wait()
                        gone |= members
                        n = self.restarts.get(host, 0)
                        if sup.restart != "never" and n < sup.max_restarts:
                            when = min(MAX_TICK, h.k + max(1, fault_tick(sup.backoff * 2**n, dt)))
                            self._at_tick.setdefault(when, []).append(("restart", host))
                            later.append(when)
                            log.warning(
                                "%s killed: restart %d/%d at tick %d",
                                host,
                                n + 1,
                                sup.max_restarts,
                                when,
                            )
                    else:
                        _signal(c, signal.SIGSTOP)
                        self._thaw.append((math.inf, c))
                        frozen |= members
                        when = min(MAX_TICK, h.k + max(1, fault_tick(f.duration, dt)))
                        self._at_tick.setdefault(when, []).append(("thaw", host))
                        later.append(when)
            for action, host in self._at_tick.pop(h.k, []):
                old = next((c for c in self.children if c.name == host and not c.replaced), None)
                if old is None:
                    continue
                members = set(self.agent_groups().get(host, [host]))
                if action == "restart" and old.proc.poll() is not None:
                    old.replaced = True
                    self.restarts[host] = self.restarts.get(host, 0) + 1
                    self._spawn(host, old.args, self._width)
                    self._write_pids()
                    up |= members
                elif action == "thaw" and old.proc.poll() is None:
                    _signal(old, signal.SIGCONT)
                    self._thaw = [(w, c) for w, c in self._thaw if c is not old]
                    old.held = False
                    log.warning("fault: thawed %s at tick %d", host, h.k)
                    up |= members
            self._done_pub.put(
                FaultDone(
                    k=h.k,
                    gone=tuple(sorted(gone)),
                    frozen=tuple(sorted(frozen)),
                    up=tuple(sorted(up)),
                    holds=tuple(sorted(set(later))),
                )
            )

    def _on_chaos(self, msg: ChaosRequest, _key: str) -> None:
        if self.lockstep and "world" not in msg.fault.agents:
            return  # the world holds for it and hands it over in its FaultHold
        if msg.fault.kind in ("crash", "freeze"):
            with self._lock:
                self._process_faults.append(
                    msgspec.structs.replace(msg.fault, start=min(msg.fault.start, self.sim_time))
                )
            log.warning(
                "chaos request from %s: %s %s",
                msg.origin,
                msg.fault.kind,
                ", ".join(msg.fault.agents),
            )

    def _live_child(self, name: str) -> Child | None:
        return next(
            (
                c
                for c in self.children
                if c.name == name and not c.replaced and c.proc.poll() is None
            ),
            None,
        )

    def _apply_process_faults(self) -> None:
        now = time.monotonic()
        with self._lock:
            due = [f for f in self._process_faults if f.start <= self.sim_time]
            self._process_faults = [f for f in self._process_faults if f not in due]
        for f in due:
            for name in f.agents:
                if self.lockstep and name != "world":
                    continue  # done at the world's hold
                host = self.group_of.get(name, name)
                if host != name:
                    log.warning("fault %s on %s hits its whole process %s", f.kind, name, host)
                c = self._live_child(host)
                if c is None:
                    log.warning("fault %s: no running process %r", f.kind, name)
                    continue
                sig = signal.SIGKILL if f.kind == "crash" else signal.SIGSTOP
                log.warning("fault: %s %s at t=%.2f s", f.kind, name, self.sim_time)
                os.killpg(c.proc.pid, sig)
                self.executed.append({"kind": f.kind, "target": name, "t": self.sim_time})
                if f.kind == "freeze":
                    self._thaw.append((now + f.duration, c))
        for when, c in list(self._thaw):
            if now >= when:
                self._thaw.remove((when, c))
                if c.proc.poll() is None:
                    os.killpg(c.proc.pid, signal.SIGCONT)
                    log.warning("fault: thawed %s", c.name)

    def _write_pids(self) -> None:
        """pids.json (raises OutputError)."""
        pids: dict[str, Any] = {}
        for c in self.children:
            if c.name in pids:
                pids[f"{c.name}#{sum(k.startswith(c.name) for k in pids)}"] = c.proc.pid
            else:
                pids[c.name] = c.proc.pid
        path = self.out_dir / rundir.PIDS
        try:
            path.write_text(json.dumps(pids, indent=1))
        except OSError as exc:
            raise output_error(path, exc) from None

    def _merge_fault_report(self) -> None:
        """Add the launcher's share (process faults, restarts) to metrics.json (downtime is the
        world's: uncontrolled ticks x dt). Raises OutputError."""
        path = self.out_dir / rundir.METRICS
        try:
            if not path.is_file():
                return
            metrics = json.loads(path.read_text())
            faults = metrics.setdefault(rundir.Metric.faults, {})
            faults[rundir.FaultStat.process_faults] = self.executed
            faults[rundir.FaultStat.restarts] = self.restarts
            write_json(path, metrics)
        except (OSError, ValueError) as exc:
            if isinstance(exc, OSError):
                raise output_error(path, exc) from None
            raise OutputError(f"cannot read {path}: {exc}") from None

    def _stop_all(self) -> None:
        """Let agents finish on their own (the world said done), then TERM, then KILL."""
        now_please = self._interrupted.is_set() or self._abort.is_set()
        deadline = time.monotonic() + (0.0 if now_please else self.grace)
        while time.monotonic() < deadline and any(c.proc.poll() is None for c in self.children):
            time.sleep(0.05)
        for sig, wait in ((signal.SIGTERM, self.grace), (signal.SIGKILL, 5.0)):
            alive = [c for c in self.children if c.proc.poll() is None]
            for c in alive:
                try:
                    os.killpg(c.proc.pid, sig)
                except ProcessLookupError:
                    pass
            end = time.monotonic() + wait
            while (
                time.monotonic() < end
                and not (self._force.is_set() and sig != signal.SIGKILL)
                and any(c.proc.poll() is None for c in alive)
            ):
                time.sleep(0.05)
        for c in self.children:
            c.code = c.proc.wait()
            if c.pump is not None:
                c.pump.join(timeout=2.0)
