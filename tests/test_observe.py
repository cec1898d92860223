"""`zfleet observe`: a read-only rerun observer attached to real fleets over a real router.

Run with ``-s`` to see the measured numbers of the frozen-observer test (docs/OBSERVER.md).

The frozen-observer test runs two realtime fleets side by side (so both see the same machine
load): in each an observer attaches mid-run and `--record` runs one from the start; in fleet
"frz" the mid-run observer is SIGSTOPped for 10 s. A monitor in this process timestamps every
clock tick it receives, so a router blocked on the frozen observer's link would show as a gap.
"""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import pytest

from zfleet.middleware.dds.pubsub import Node
from zfleet.middleware.dds.qos import SENSOR_DATA
from zfleet.middleware.dds.session import open_router, open_session
from zfleet.middleware.fleet.keys import FleetKeys
from zfleet.middleware.fleet.messages import Message

from .conftest import ZFLEET, assert_no_orphans, pid_alive

pytestmark = [pytest.mark.system, pytest.mark.serial]  # compares realtime factors

RERUN = Path(__file__).resolve().parents[1] / ".venv" / "bin" / "rerun"
FREEZE_S = 10.0
DURATION = 15.0  # sim seconds
DT = 0.02  # two realtime fleets side by side on a shared 2-core box: 50 Hz keeps up, 100 Hz not
ENV = dict(os.environ, RERUN_ANALYTICS="0", PYTHONUNBUFFERED="1")
KNOWN_KEYS = re.compile(
    r"^zfleet/(?P<fleet>[\w-]+)/(world/(clock|obstacles|scenario|status)|metrics"
    r"|(state|cmd|shared|diag)/[\w-]+)$"
)


def rrd_entities(path: Path) -> set[str]:
    """Entity paths of an .rrd, from `rerun rrd print` (one line per chunk: `... - /path - ...`)."""
    r = subprocess.run(
        [str(RERUN), "rrd", "print", str(path)], capture_output=True, text=True, timeout=60, env=ENV
    )
    assert r.returncode == 0, r.stderr[-2000:]
    return set(re.findall(r" - (/\S+) - ", r.stdout))


def rrd_verify(path: Path) -> None:
    r = subprocess.run(
        [str(RERUN), "rrd", "verify", str(path)],
        capture_output=True,
        text=True,
        timeout=60,
        env=ENV,
    )
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]


@dataclass
class Monitor:
    """A plain subscriber to ``zfleet/<fleet>/**``: every key seen, and clock arrival times."""

    node: Node
    fleet: str
    clock_times: list[float] = field(default_factory=list)
    keys: set[str] = field(default_factory=set)

    @classmethod
    def attach(cls, endpoint: str, fleet: str) -> Monitor:
        mon = cls(Node(open_session("client", connect=[endpoint]), "test-monitor"), fleet)
        clock = FleetKeys(fleet).clock

        def on_sample(_msg: Message, key: str) -> None:
            mon.keys.add(key)
            if key == clock:
                mon.clock_times.append(time.monotonic())

        # Message (only ``v``, unknown fields allowed) decodes every fleet payload
        mon.node.subscriber(f"{FleetKeys(fleet).root}/**", Message, SENSOR_DATA, on_sample)
        return mon

    def ticks_between(self, a: float, b: float) -> int:
        return sum(1 for t in self.clock_times if a <= t < b)

    def max_gap(self, a: float, b: float) -> float:
        ts = [a] + [t for t in self.clock_times if a <= t < b] + [b]
        return max(y - x for x, y in zip(ts, ts[1:], strict=False))


class Fleet:
    """`zfleet run` in the background, its output drained, the router endpoint parsed."""

    def __init__(self, out: Path, fleet: str, duration: float, extra: list[str]) -> None:
        self.out = out
        self.fleet = fleet
        self.lines: list[str] = []
        self.proc = subprocess.Popen(
            [
                *ZFLEET,
                "run",
                "formation",
                "--mode",
                "realtime",
                "--duration",
                str(duration),
                "--set",
                f"clock.dt={DT}",
                "--fleet",
                fleet,
                "--no-report",
                "--out",
                str(out),
                *extra,
            ],
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            env=ENV,
        )
        self._ep = threading.Event()
        self.endpoint = ""
        threading.Thread(target=self._drain, daemon=True).start()

    def _drain(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self.lines.append(line)
            m = re.search(r"zfleet: router listening on (tcp/[\d.]+:\d+)", line)
            if m:
                self.endpoint = m.group(1)
                self._ep.set()

    def wait_endpoint(self, timeout: float = 30.0) -> str:
        assert self._ep.wait(timeout), "".join(self.lines[-50:])
        return self.endpoint

    def output(self) -> str:
        return "".join(self.lines)

    def metrics(self) -> dict:
        return json.loads((self.out / "metrics.json").read_text())


def _observer(endpoint: str, fleet: str, rrd: Path, log: Path) -> subprocess.Popen:
    return subprocess.Popen(
        [*ZFLEET, "observe", "--connect", endpoint, "--fleet", fleet, "--save", str(rrd)],
        stdout=log.open("w"),
        stderr=subprocess.STDOUT,
        env=ENV,
        start_new_session=True,
    )


def _kill(procs: list[subprocess.Popen]) -> None:
    for p in procs:
        if p.poll() is None:
            try:
                os.kill(p.pid, signal.SIGCONT)
                p.kill()
            except ProcessLookupError:
                pass
        try:
            p.wait(timeout=10)
        except subprocess.TimeoutExpired:
            pass


@pytest.mark.timeout(150)
def test_frozen_observer_does_not_slow_the_fleet(tmp_path: Path) -> None:
    fleets = {name: Fleet(tmp_path / name, name, DURATION, ["--record"]) for name in ("frz", "ref")}
    observers: dict[str, subprocess.Popen] = {}
    monitors: dict[str, Monitor] = {}
    try:
        for name, f in fleets.items():
            monitors[name] = Monitor.attach(f.wait_endpoint(), name)
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and not all(m.clock_times for m in monitors.values()):
            time.sleep(0.1)
        assert all(m.clock_times for m in monitors.values()), fleets["frz"].output()[-3000:]
        time.sleep(1.0)  # mid-run
        for name, f in fleets.items():
            observers[name] = _observer(
                f.endpoint, name, tmp_path / f"{name}.rrd", tmp_path / f"{name}-observer.log"
            )
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline and not all(
            "attached to fleet" in (tmp_path / f"{n}-observer.log").read_text() for n in observers
        ):
            time.sleep(0.1)
        time.sleep(1.0)  # it is receiving states now
        t_stop = time.monotonic()
        os.kill(observers["frz"].pid, signal.SIGSTOP)
        time.sleep(FREEZE_S)
        os.kill(observers["frz"].pid, signal.SIGCONT)
        t_cont = time.monotonic()
        for f in fleets.values():
            f.proc.wait(timeout=90)
        for p in observers.values():  # they exit by themselves when the world is done
            p.wait(timeout=30)
    finally:
        _kill([*observers.values(), *(f.proc for f in fleets.values())])
        for m in monitors.values():
            m.node.close()

    for name, f in fleets.items():
        assert f.proc.returncode == 0, f.output()[-3000:]
        assert observers[name].returncode == 0, (tmp_path / f"{name}-observer.log").read_text()
        assert_no_orphans(f.out)
    frz, ref = fleets["frz"].metrics(), fleets["ref"].metrics()
    mf, mr = monitors["frz"], monitors["ref"]
    # the window of the freeze while both fleets still ran (on an idle machine the run may
    # end before SIGCONT)
    t_end = min(t_cont, mf.clock_times[-1], mr.clock_times[-1])
    assert t_end - t_stop > 5.0, "the fleets ended too early in the freeze"
    rate_frz = mf.ticks_between(t_stop, t_end) / (t_end - t_stop)
    rate_ref = mr.ticks_between(t_stop, t_end) / (t_end - t_stop)
    gap = mf.max_gap(t_stop + 0.5, t_end)
    gap_ref = mr.max_gap(t_stop + 0.5, t_end)  # what the machine's load alone does
    report = {
        "freeze_s": round(t_cont - t_stop, 2),
        "window_s": round(t_end - t_stop, 2),
        "ticks_per_s_during_freeze": {"frozen": round(rate_frz, 1), "ref": round(rate_ref, 1)},
        "max_clock_gap_during_freeze_s": {"frozen": round(gap, 3), "ref": round(gap_ref, 3)},
        **{
            k: {"frozen": frz[k], "ref": ref[k]}
            for k in (
                "realtime_factor",
                "ticks_per_s",
                "late_commands",
                "overrun_ticks",
                "formation_rms_m",
                "decode_errors",
                "rejected",
            )
        },
    }
    print("frozen-observer:", json.dumps(report))
    (tmp_path / "frozen_observer.json").write_text(json.dumps(report, indent=1))
    # a router blocked on the frozen observer's link would stall the world for seconds
    assert gap < max(2.0, 3.0 * gap_ref), report
    assert rate_frz > 0.7 * rate_ref, report
    # whole-run sanity bound only (load noise between two fleets is ~20 %); the gap is the test
    assert frz["realtime_factor"] > 0.6 * ref["realtime_factor"], report
    assert frz["ticks"] == ref["ticks"] == round(DURATION / DT) and frz["complete"]

    # read-only: every key seen comes from the world or the agents; nothing rejected
    for name, m in monitors.items():
        bad = {k for k in m.keys if not (KNOWN_KEYS.match(k) and k.split("/")[1] == name)}
        assert not bad, bad
    assert frz["decode_errors"] == ref["decode_errors"] == 0
    assert frz["rejected"] == ref["rejected"] == 0

    # the mid-run observers (a late joiner got the latched obstacles and scenario) and the
    # launcher's --record observer all wrote loadable recordings with the expected entities
    vehicles = {"uav1", "auv1", "auv2", "auv3"}
    expected = {
        "/world",
        "/world/surface",
        "/world/obstacles/cylinders",
        "/world/obstacles/spheres",
        "/world/links",
        "/metrics/formation_error_m",
        "/metrics/min_separation_m",
        "/status",
        *(f"/world/vehicles/{v}" for v in vehicles),
        *(f"/world/trails/{v}" for v in vehicles),
    }
    for rrd in (
        tmp_path / "frz.rrd",
        tmp_path / "ref.rrd",
        fleets["ref"].out / "recording.rrd",
        fleets["frz"].out / "recording.rrd",
    ):
        rrd_verify(rrd)
        missing = expected - rrd_entities(rrd)
        assert not missing, (rrd, missing)
    log = (tmp_path / "frz-observer.log").read_text()
    assert "'obstacles': 1" in log and "'scenario': 1" in log, log


@pytest.mark.timeout(60)
def test_observer_alone_publishes_nothing_and_stops_on_duration(tmp_path: Path) -> None:
    """On a bare router the observer's presence produces no sample on any zfleet key, and no
    process liveliness token; --duration stops it with code 0 and a valid .rrd."""
    router, endpoints = open_router()
    node = Node(open_session("client", connect=endpoints), "test-spy")
    seen: list[str] = []
    tokens: set[str] = set()
    proc = None
    try:
        node.subscriber("zfleet/**", Message, SENSOR_DATA, lambda _m, k: seen.append(k))
        node.liveliness(
            f"@{FleetKeys('default').root}/alive/**", lambda k, up: tokens.add(k) if up else None
        )
        rrd = tmp_path / "alone.rrd"
        proc = subprocess.Popen(
            [*ZFLEET, "observe", "--connect", endpoints[0], "--save", str(rrd), "--duration", "4"],
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            env=ENV,
        )
        out, _ = proc.communicate(timeout=40)
        assert proc.returncode == 0, out
        assert not seen and not node.counters.get("decode_errors"), seen
        assert not tokens, tokens
        rrd_verify(rrd)
        assert "/world" in rrd_entities(rrd)
    finally:
        if proc is not None and proc.poll() is None:
            proc.kill()
            proc.wait()
        node.close()
        router.close()
    assert proc is not None and not pid_alive(proc.pid)


def test_observe_rejects_bad_input(tmp_path: Path) -> None:
    r = subprocess.run(
        [*ZFLEET, "observe", "--fleet", "a/b", "--save", str(tmp_path / "x.rrd")],
        capture_output=True,
        text=True,
        timeout=30,
        env=ENV,
    )
    assert r.returncode == 2 and "fleet" in r.stderr
    r = subprocess.run(
        [*ZFLEET, "observe", "--spawn", "--save", "x.rrd"],
        capture_output=True,
        text=True,
        timeout=30,
        env=ENV,
    )
    assert r.returncode == 2 and "not allowed with" in r.stderr
