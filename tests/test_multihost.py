"""Multi-host emulation: every process in its own network namespace, one bridge between them.

The topology stands for a fleet spread over machines: a "switch" namespace holds a Linux bridge;
router, world and each agent get their own namespace with one veth port on it (10.77.0.0/24)
and their own loopback. Each process is started with ``ip netns exec NS python -m
zfleet.launch.cli ...`` and knows only the router's address. Nothing is added to the host's
own namespace, so no traffic leaves the namespaces made here. The formation scenario must
complete with the same bounds as on one host, and, lockstep being deterministic, with the very
same trajectories as a single-host ``zfleet run`` of the same scenario.
"""

from __future__ import annotations

import json
import os
import secrets
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest

from .conftest import run_zfleet

pytestmark = [
    pytest.mark.skipif(sys.platform != "linux", reason="network namespaces are Linux-only"),
    pytest.mark.skipif(shutil.which("ip") is None, reason="iproute2 `ip` not installed"),
    pytest.mark.skipif(os.geteuid() != 0, reason="network namespaces need root"),
    pytest.mark.system,
    pytest.mark.serial,  # packet loss and cut links against timeouts
]

SCENARIO, DURATION = "formation", "10"
# about the network, not the law: the PD baseline (its step is far cheaper than L1, the default)
LAW = ["--controller", "baseline"]
AGENTS = ("uav1", "auv1", "auv2", "auv3")
SUBNET = "10.77.0"
ROUTER_EP = f"tcp/{SUBNET}.1:7447"


def _ip(*args: str) -> None:
    r = subprocess.run(["ip", *args], capture_output=True, text=True, timeout=20)
    if r.returncode != 0:
        raise RuntimeError(f"ip {' '.join(args)}: {r.stderr.strip()}")


@dataclass
class NetLab:
    """Namespaces on one bridge, and the processes started in them."""

    prefix: str
    logs: Path
    hosts: dict[str, str] = field(default_factory=dict)  # service -> namespace
    addrs: dict[str, str] = field(default_factory=dict)  # service -> IPv4 address
    procs: dict[str, subprocess.Popen[bytes]] = field(default_factory=dict)
    namespaces: list[str] = field(default_factory=list)

    @property
    def switch(self) -> str:
        return f"{self.prefix}-sw"

    def up(self, services: list[str]) -> None:
        self._add_ns(self.switch)
        _ip("-n", self.switch, "link", "add", "br0", "type", "bridge")
        _ip("-n", self.switch, "link", "set", "br0", "up")
        for i, name in enumerate(services, start=1):
            ns = f"{self.prefix}-{name}"
            self._add_ns(ns)
            port = f"p{i}"
            _ip(
                "-n",
                self.switch,
                "link",
                "add",
                port,
                "type",
                "veth",
                "peer",
                "name",
                "eth0",
                "netns",
                ns,
            )
            _ip("-n", self.switch, "link", "set", port, "master", "br0", "up")
            _ip("-n", ns, "link", "set", "lo", "up")
            _ip("-n", ns, "addr", "add", f"{SUBNET}.{i}/24", "dev", "eth0")
            _ip("-n", ns, "link", "set", "eth0", "up")
            self.hosts[name], self.addrs[name] = ns, f"{SUBNET}.{i}"

    def _add_ns(self, ns: str) -> None:
        _ip("netns", "add", ns)
        self.namespaces.append(ns)

    def start(self, name: str, args: list[str]) -> subprocess.Popen[bytes]:
        cmd = [
            "ip",
            "netns",
            "exec",
            self.hosts[name],
            sys.executable,
            "-m",
            "zfleet.launch.cli",
            *args,
        ]
        log = open(self.logs / f"{name}.log", "wb")
        proc = subprocess.Popen(
            cmd,
            stdout=log,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
            start_new_session=True,
            env=dict(os.environ, PYTHONUNBUFFERED="1"),
        )
        log.close()  # the child holds its own descriptor
        self.procs[name] = proc
        return proc

    def router_peers(self) -> set[str]:
        """Addresses with an established TCP connection to the router's namespace."""
        r = subprocess.run(
            ["ip", "netns", "exec", self.hosts["router"], "ss", "-Htn", "state", "established"],
            capture_output=True,
            text=True,
            timeout=10,
        )
        return {line.split()[-1].rsplit(":", 1)[0] for line in r.stdout.splitlines() if line}

    def log(self, name: str) -> str:
        path = self.logs / f"{name}.log"
        return path.read_text(errors="replace") if path.exists() else ""

    def down(self) -> None:
        for sig, wait in ((signal.SIGTERM, 5.0), (signal.SIGKILL, 5.0)):
            alive = [p for p in self.procs.values() if p.poll() is None]
            for p in alive:
                try:
                    os.killpg(p.pid, sig)
                except ProcessLookupError:
                    pass
            end = time.monotonic() + wait
            while time.monotonic() < end and any(p.poll() is None for p in alive):
                time.sleep(0.05)
        for p in self.procs.values():
            if p.poll() is None:
                p.wait(timeout=5)
        # deleting a namespace destroys its veth end, and with it the peer on the bridge
        for ns in reversed(self.namespaces):
            subprocess.run(["ip", "netns", "del", ns], capture_output=True, timeout=20)


@pytest.fixture
def netlab(tmp_path: Path) -> Iterator[NetLab]:
    logs = tmp_path / "logs"
    logs.mkdir()
    lab = NetLab(prefix=f"zf{secrets.token_hex(3)}", logs=logs)
    try:
        yield lab
    finally:
        lab.down()
        left = subprocess.run(["ip", "netns", "list"], capture_output=True, text=True).stdout
        assert lab.prefix not in left, f"namespaces left behind: {left}"


def _wait_for(pred, timeout: float, what: str, lab: NetLab) -> None:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if pred():
            return
        time.sleep(0.1)
    logs = "\n".join(f"--- {n}\n{lab.log(n)[-1500:]}" for n in lab.procs)
    raise AssertionError(f"timed out waiting for {what}\n{logs}")


def _summary(m: dict) -> str:
    return ", ".join(
        f"{k}={m[k]:.4g}" if isinstance(m[k], float) else f"{k}={m[k]}"
        for k in (
            "formation_rms_m",
            "settling_time_s",
            "realtime_factor",
            "wall_time_s",
            "late_commands",
            "collisions",
        )
    )


def test_formation_across_namespaces_matches_single_host(netlab: NetLab, tmp_path: Path):
    netlab.up(["router", "world", *AGENTS])
    assert netlab.addrs["router"] == f"{SUBNET}.1"

    router = netlab.start("router", ["router", "--listen", ROUTER_EP])
    _wait_for(
        lambda: "listening on" in netlab.log("router") or router.poll() is not None,
        30,
        "the router",
        netlab,
    )
    assert router.poll() is None, netlab.log("router")

    multi = tmp_path / "multi"
    world = netlab.start(
        "world",
        [
            "world",
            "--scenario",
            SCENARIO,
            "--duration",
            DURATION,
            "--out",
            str(multi),
            "--connect",
            ROUTER_EP,
        ],
    )
    for a in AGENTS:
        netlab.start(
            a,
            [
                "agent",
                "--id",
                a,
                "--scenario",
                SCENARIO,
                "--duration",
                DURATION,
                *LAW,
                "--connect",
                ROUTER_EP,
            ],
        )
    # the traffic really crosses the bridge: the router sees one TCP link per client address
    clients = {netlab.addrs[n] for n in ("world", *AGENTS)}
    seen: set[str] = set()

    def all_linked() -> bool:
        seen.update(netlab.router_peers())
        return clients <= seen

    _wait_for(all_linked, 60, f"links to the router from {sorted(clients)}", netlab)
    _wait_for(lambda: world.poll() is not None, 150, "the world to finish", netlab)
    assert world.returncode == 0, netlab.log("world")[-3000:]
    # agents leave on their own once the world says done
    _wait_for(
        lambda: all(netlab.procs[a].poll() is not None for a in AGENTS),
        20,
        "the agents to exit",
        netlab,
    )
    codes = {a: netlab.procs[a].returncode for a in AGENTS}
    assert set(codes.values()) == {0}, codes

    m = json.loads((multi / "metrics.json").read_text())
    assert m["complete"] is True and m["ticks"] == 1000
    assert m["formation_rms_m"] < 0.3, m
    assert m["collisions"] == 0 and m["late_commands"] == 0 and m["decode_errors"] == 0

    # the same scenario on one host, through the launcher, after the multi-host run (run one
    # after the other, the two realtime factors compare)
    single = tmp_path / "single"
    r = run_zfleet(
        ["run", SCENARIO, "--duration", DURATION, *LAW, "--out", str(single), "--no-report"],
        timeout=150,
    )
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    s = json.loads((single / "metrics.json").read_text())
    print(
        f"\nmulti-host  ({len(AGENTS) + 2} namespaces): {_summary(m)}"
        f"\nsingle-host (zfleet run):         {_summary(s)}"
    )
    (tmp_path / "comparison.json").write_text(json.dumps({"multi": m, "single": s}, indent=1))

    # lockstep: the network in between changes nothing in the trajectories
    a, b = np.load(multi / "trajectories.npz"), np.load(single / "trajectories.npz")
    assert np.array_equal(a["position"], b["position"])
    assert m["formation_rms_m"] == s["formation_rms_m"]
    assert m["settling_time_s"] == s["settling_time_s"]
