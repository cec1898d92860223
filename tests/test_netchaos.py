"""Real network chaos: packet loss and a cut link between namespaces, on a realtime run.

Same topology as ``test_multihost``: one network namespace per service (router, world, each
agent), each with a veth port on one Linux bridge in a "switch" namespace. The formation
scenario runs in realtime mode (point-mass models, dt = 0.02 s, so it is cheap) while the test

* drops 30 % of the packets in and out of one agent's namespace with an iptables ``statistic``
  match for a few seconds, then removes the rules;
* pulls another agent's cable (its bridge port goes down) for ~3 s, then plugs it back.

A probe (a Zenoh client in the router's namespace, so it never crosses a faulty link) logs
every command and liveliness change with its arrival time: from it the test measures when the
cut agent's commands stop and resume, and whether anyone saw the agent as lost. The fleet must
go on and complete, the cut agent must come back, and every process, rule and namespace made
here is removed by finalizers even when the test fails. Nothing touches the host's namespace:
its iptables ruleset is compared before and after.
"""

from __future__ import annotations

import json
import os
import secrets
import shutil
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from .conftest import pid_alive
from .test_multihost import ROUTER_EP, NetLab, _wait_for

pytestmark = [
    pytest.mark.skipif(sys.platform != "linux", reason="network namespaces are Linux-only"),
    pytest.mark.skipif(shutil.which("ip") is None, reason="iproute2 `ip` not installed"),
    pytest.mark.skipif(shutil.which("iptables") is None, reason="iptables not installed"),
    pytest.mark.skipif(os.geteuid() != 0, reason="network namespaces need root"),
    pytest.mark.timeout(150),
    pytest.mark.system,
    pytest.mark.serial,  # packet loss and cut links against timeouts
]

AGENTS = ("uav1", "auv1", "auv2", "auv3")
SERVICES = ["router", "world", *AGENTS]
LOSSY, CUT = "auv2", "auv1"  # the agent behind a lossy link, the one whose cable is pulled
LOSS_AT, LOSS_FOR, LOSS_P = 2.0, 4.0, 0.3  # s after the world starts ticking
CUT_AT = 8.0
CUT_FOR = float(os.environ.get("ZFLEET_NETCHAOS_CUT_S", "3.0"))  # > 10 s: Zenoh's lease expires
DURATION, DT = max(20.0, CUT_AT + CUT_FOR + 9.0), 0.02  # 9 s of run left after the heal
TICKS = int(round(DURATION / DT))
RUN = [
    "--scenario",
    "formation",
    "--mode",
    "realtime",
    "--duration",
    f"{DURATION:g}",
    "--set",
    f"clock.dt={DT}",
    "--set",
    "models.uav=point",
    "--set",
    "models.auv=point",
    "--connect",
    ROUTER_EP,
]
LOSS_RULES = [
    ["INPUT", "-m", "statistic", "--mode", "random", "--probability", str(LOSS_P), "-j", "DROP"],
    ["OUTPUT", "-m", "statistic", "--mode", "random", "--probability", str(LOSS_P), "-j", "DROP"],
]

# A read-only Zenoh client: one line per command (any agent), world status and liveliness
# change, with its CLOCK_MONOTONIC arrival time (the same clock as the test's time.monotonic()).
PROBE = r"""
import signal, sys, threading, time
from zfleet.middleware.fleet.keys import FleetKeys
from zfleet.middleware.fleet.messages import ClockTick, Command, WorldStatus
from zfleet.middleware.dds.pubsub import Node
from zfleet.middleware.dds.qos import CONTROL, LATCHED
from zfleet.middleware.dds.session import open_session

keys, lock, clock, stop = FleetKeys("default"), threading.Lock(), [-1], threading.Event()
signal.signal(signal.SIGTERM, lambda *_: stop.set())
def emit(*fields):
    with lock:
        print(f"{time.monotonic():.4f}", *fields, flush=True)
node = Node(open_session("client", connect=[sys.argv[1]]), "netprobe")
node.subscriber(keys.clock, ClockTick, CONTROL, lambda m, _k: clock.__setitem__(0, m.k))
node.subscriber(keys.cmd("*"), Command, CONTROL, lambda m, _k: emit("cmd", m.id, m.k, clock[0]))
node.subscriber(keys.status, WorldStatus, LATCHED, lambda m, _k: emit("status", m.state))
node.liveliness(keys.alive("agent", "*"),
                lambda key, up: emit("alive", key.rsplit("/", 1)[-1], int(up)))
emit("ready")
stop.wait()
node.close()
"""


class ChaosLab(NetLab):
    """A NetLab that also remembers the iptables rules it added, to take them out again."""

    rules: list[tuple[str, list[str]]]

    def port(self, name: str) -> str:
        """The bridge-side veth of a service (NetLab.up numbers them p1, p2, ... in order)."""
        return f"p{SERVICES.index(name) + 1}"

    def iptables(self, name: str, op: str, rule: list[str]) -> None:
        cmd = ["ip", "netns", "exec", self.hosts[name], "iptables", op, *rule]
        r = subprocess.run(cmd, capture_output=True, text=True, timeout=20)
        if r.returncode != 0:
            raise RuntimeError(f"{' '.join(cmd)}: {r.stderr.strip()}")
        if op == "-A":
            self.rules.append((name, rule))
        elif op == "-D":
            self.rules.remove((name, rule))

    def ruleset(self, name: str) -> str:
        return subprocess.run(
            ["ip", "netns", "exec", self.hosts[name], "iptables", "-S"],
            capture_output=True,
            text=True,
            timeout=20,
        ).stdout

    def start_probe(self) -> subprocess.Popen[bytes]:
        cmd = ["ip", "netns", "exec", self.hosts["router"], sys.executable, "-c", PROBE, ROUTER_EP]
        log = open(self.logs / "probe.log", "wb")
        proc = subprocess.Popen(
            cmd,
            stdout=log,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
            start_new_session=True,
            env=dict(os.environ, PYTHONUNBUFFERED="1"),
        )
        log.close()
        self.procs["probe"] = proc  # NetLab.down() stops it with the others
        return proc

    def tcp_peers(self) -> set[str]:
        """``ip:port`` of every established TCP peer of the router (one per client session)."""
        r = subprocess.run(
            ["ip", "netns", "exec", self.hosts["router"], "ss", "-Htn", "state", "established"],
            capture_output=True,
            text=True,
            timeout=10,
        )
        return {line.split()[-1] for line in r.stdout.splitlines() if line}


def _host_ruleset() -> str:
    return subprocess.run(["iptables", "-S"], capture_output=True, text=True, timeout=20).stdout


@pytest.fixture
def chaoslab(tmp_path: Path) -> Iterator[ChaosLab]:
    logs = tmp_path / "logs"
    logs.mkdir()
    host_rules = _host_ruleset()
    lab = ChaosLab(prefix=f"zc{secrets.token_hex(3)}", logs=logs)
    lab.rules = []
    try:
        yield lab
    finally:
        errors = []
        for name, rule in list(lab.rules):  # a failed test may leave a rule in: take it out
            try:
                lab.iptables(name, "-D", rule)
            except Exception as exc:
                errors.append(repr(exc))
        if CUT in lab.hosts:  # and a cut cable plugged back (harmless if it already is)
            subprocess.run(
                ["ip", "-n", lab.switch, "link", "set", lab.port(CUT), "up"],
                capture_output=True,
                timeout=20,
            )
        lab.down()
        alive = {n: p.pid for n, p in lab.procs.items() if p.poll() is None or pid_alive(p.pid)}
        left = subprocess.run(["ip", "netns", "list"], capture_output=True, text=True).stdout
        assert not alive, f"processes left behind: {alive}"
        assert lab.prefix not in left, f"namespaces left behind: {left}"
        assert not errors, f"iptables rules not removed: {errors}"
        assert _host_ruleset() == host_rules, "the host's own iptables rules changed"


def _probe_events(lab: ChaosLab) -> list[list[str]]:
    return [
        line.split()
        for line in lab.log("probe").splitlines()
        if line[:1].isdigit() and len(line.split()) >= 2
    ]


def test_fleet_survives_packet_loss_and_a_cut_link(chaoslab: ChaosLab, tmp_path: Path):
    lab = chaoslab
    lab.up(SERVICES)
    router = lab.start("router", ["router", "--listen", ROUTER_EP])
    _wait_for(
        lambda: "listening on" in lab.log("router") or router.poll() is not None,
        30,
        "the router",
        lab,
    )
    assert router.poll() is None, lab.log("router")
    probe = lab.start_probe()
    _wait_for(
        lambda: " ready" in lab.log("probe") or probe.poll() is not None, 30, "the probe", lab
    )
    assert probe.poll() is None, lab.log("probe")

    out = tmp_path / "run"
    world = lab.start("world", ["world", *RUN, "--out", str(out)])
    for a in AGENTS:
        lab.start(a, ["agent", "--id", a, *RUN])
    _wait_for(
        lambda: "all 4 agents up" in lab.log("world") or world.poll() is not None,
        60,
        "the world to start ticking",
        lab,
    )
    assert world.poll() is None, lab.log("world")[-3000:]
    t0 = time.monotonic()
    cut_addr = lab.addrs[CUT]

    def sleep_until(at: float) -> None:
        time.sleep(max(0.0, t0 + at - time.monotonic()))

    # (a) 30 % packet loss, both ways, in LOSSY's namespace
    sleep_until(LOSS_AT)
    for rule in LOSS_RULES:
        lab.iptables(LOSSY, "-A", rule)
    assert "statistic" in lab.ruleset(LOSSY)
    loss_on = time.monotonic()
    sleep_until(LOSS_AT + LOSS_FOR)
    for rule in LOSS_RULES:
        lab.iptables(LOSSY, "-D", rule)
    loss_off = time.monotonic()
    assert "statistic" not in lab.ruleset(LOSSY)

    # (b) CUT's cable pulled at the switch for CUT_FOR s, then plugged back
    sleep_until(CUT_AT)
    conns_before = {p for p in lab.tcp_peers() if p.startswith(cut_addr + ":")}
    assert world.poll() is None, lab.log("world")[-3000:]
    subprocess.run(
        ["ip", "-n", lab.switch, "link", "set", lab.port(CUT), "down"], check=True, timeout=20
    )
    cut_on = time.monotonic()
    time.sleep(CUT_FOR)
    subprocess.run(
        ["ip", "-n", lab.switch, "link", "set", lab.port(CUT), "up"], check=True, timeout=20
    )
    healed = time.monotonic()
    assert world.poll() is None, "the world stopped during the cut\n" + lab.log("world")[-3000:]

    # the cut agent's commands come back while the run is still going
    def cmds_after(t: float) -> list[list[str]]:
        return [e for e in _probe_events(lab) if e[1] == "cmd" and e[2] == CUT and float(e[0]) > t]

    _wait_for(
        lambda: cmds_after(healed) or world.poll() is not None,
        30,
        f"{CUT}'s commands after the heal",
        lab,
    )
    assert lab.procs[CUT].poll() is None, f"{CUT} exited\n" + lab.log(CUT)[-3000:]
    conns_after = {p for p in lab.tcp_peers() if p.startswith(cut_addr + ":")}

    _wait_for(lambda: world.poll() is not None, 90, "the world to finish", lab)
    world_end = time.monotonic()
    assert world.returncode == 0, lab.log("world")[-3000:]
    _wait_for(
        lambda: all(lab.procs[a].poll() is not None for a in AGENTS), 20, "the agents to exit", lab
    )
    codes = {a: lab.procs[a].returncode for a in AGENTS}
    assert set(codes.values()) == {0}, codes

    m = json.loads((out / "metrics.json").read_text())
    assert m["complete"] is True and m["ticks"] == TICKS, m
    assert m["mode"] == "realtime" and m["decode_errors"] == 0 and m["collisions"] == 0

    # ---- what the probe saw --------------------------------------------------------------
    ev = _probe_events(lab)
    cut_cmds = [(float(e[0]), int(e[3]), int(e[4])) for e in ev if e[1] == "cmd" and e[2] == CUT]
    lossy_cmds = [float(e[0]) for e in ev if e[1] == "cmd" and e[2] == LOSSY]
    # agents drop their tokens when they leave after "done": only drops before it are losses
    done = next(
        (float(e[0]) for e in ev if e[1] == "status" and e[2] in ("done", "failed")), world_end
    )
    lost = [
        (float(e[0]), e[2]) for e in ev if e[1] == "alive" and e[3] == "0" and float(e[0]) < done
    ]
    before = [c for c in cut_cmds if c[0] <= cut_on]
    after = [c for c in cut_cmds if c[0] > healed]
    assert before and after, "no commands from the cut agent before the cut or after the heal"
    last_before, first_after = before[-1], after[0]
    # "fresh": a command for (about) the tick the world is at, not one from the backlog
    fresh = next((c for c in after if c[1] >= c[2] - 5), None)
    assert fresh is not None, f"{CUT}'s commands never caught up with the clock: {after[-5:]}"
    # it keeps up to the end of the run
    assert after[-1][1] >= TICKS - 50, after[-1]
    gaps = [
        b - a for a, b in zip(lossy_cmds, lossy_cmds[1:], strict=False) if loss_on <= a <= loss_off
    ]
    detected = [(t - cut_on, who) for t, who in lost if who == CUT and t >= cut_on]

    pa = m["per_agent"]
    print(
        f"\nrealtime run: rtf {m['realtime_factor']:.3f}, wall {m['wall_time_s']:.1f} s, "
        f"late {m['late_commands']}, overrun ticks {m['overrun_ticks']}"
    )
    for a in AGENTS:
        print(
            f"  {a}: commands {pa[a]['commands']}, late {pa[a]['late_commands']}, "
            f"uncontrolled {pa[a]['uncontrolled_ticks']}"
        )
    print(
        f"loss {LOSS_P:.0%} on {LOSSY} for {loss_off - loss_on:.1f} s: largest command gap "
        f"{max(gaps, default=0.0) * 1000:.0f} ms over {len(gaps)} commands"
    )
    print(
        f"cut {CUT} for {healed - cut_on:.1f} s: last command {last_before[0] - cut_on:+.3f} s "
        f"after the cut (k={last_before[1]}); first after the heal {first_after[0] - healed:.3f}"
        f" s after it (k={first_after[1]}, clock {first_after[2]}); caught up with the clock "
        f"{fresh[0] - healed:.3f} s after it (k={fresh[1]}, clock {fresh[2]})"
    )
    print(
        f"detection: {CUT} lost by liveliness "
        + (
            ", ".join(f"{d:.2f} s after the cut" for d, _ in detected)
            if detected
            else "never (lease not expired)"
        )
        + f"; others lost: {[w for _, w in lost if w != CUT] or 'none'}"
    )
    print(
        f"router TCP link from {CUT}: before {sorted(conns_before)}, after "
        f"{sorted(conns_after)} ({'same' if conns_before == conns_after else 'new'} "
        "connection)"
    )
    nb = [a for a in AGENTS if f"neighbour {CUT} lost" in lab.log(a)]
    print(f"agents that logged '{CUT} lost': {nb or 'none'}")
    (tmp_path / "netchaos.json").write_text(
        json.dumps(
            {
                "metrics": m,
                "loss_window": [loss_on - t0, loss_off - t0],
                "cut_window": [cut_on - t0, healed - t0],
                "recovery_s": first_after[0] - healed,
                "caught_up_s": fresh[0] - healed,
                "detected_s": [d for d, _ in detected],
            },
            indent=1,
        )
    )

    # bounded damage: next to the agents nobody disturbed (on a loaded machine realtime runs
    # have late commands anyway), the cut agent misses about the cut and its recovery only
    calm = [a for a in AGENTS if a not in (CUT, LOSSY)]
    budget = int((CUT_FOR + 5.0) / DT)
    assert pa[CUT]["commands"] >= min(pa[a]["commands"] for a in calm) - budget, pa
    assert pa[CUT]["late_commands"] <= max(pa[a]["late_commands"] for a in calm) + budget, pa
    assert pa[CUT]["uncontrolled_ticks"] == 0, pa[CUT]  # the world never gave it up
    assert not detected, f"a {CUT_FOR:g} s cut is shorter than the lease: {detected}"
    assert fresh[0] - healed < 10.0
