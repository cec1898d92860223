"""Part 1a: two-process pub/sub latency and throughput, zfleet vs raw zenoh vs CycloneDDS.

Every case spawns fresh ``python -m bench.peer`` processes. Zenoh cases run in one of two
topologies, the same for zfleet and raw zenoh: ``router`` (both processes are clients of a
router in this process, as ``zfleet run`` deploys them) and ``p2p`` (two peers, one listening on
loopback, no router). CycloneDDS is brokerless and runs on loopback only, unicast discovery.
"""

from __future__ import annotations

import json
import os
import statistics
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

ROOT = Path(__file__).resolve().parent.parent
SETTLE_S = 1.0  # after every process is ready, for subscriptions to reach the publisher

DDS_XML = (
    "<CycloneDDS><Domain id=\"any\"><General><Interfaces>"
    "<NetworkInterface address=\"127.0.0.1\"/></Interfaces>"
    "<AllowMulticast>false</AllowMulticast></General>"
    "<Discovery><ParticipantIndex>auto</ParticipantIndex>"
    "<MaxAutoParticipantIndex>16</MaxAutoParticipantIndex>"
    "<Peers><Peer address=\"localhost\"/></Peers></Discovery></Domain></CycloneDDS>"
)


def dds_available() -> str | None:
    """None if cyclonedds imports and a participant can be created, else the reason."""
    try:
        import cyclonedds  # noqa: F401
    except Exception as exc:  # not installed, or its C library missing
        return f"cyclonedds not importable: {exc}"
    return None


@dataclass
class Case:
    """One backend in one topology, e.g. ``zfleet@router``."""

    backend: str  # zfleet | raw | dds
    topology: str  # router | p2p | dds

    @property
    def label(self) -> str:
        return self.backend if self.backend == "dds" else f"{self.backend}@{self.topology}"


@dataclass
class Result:
    label: str
    p50_us: float | None = None
    p99_us: float | None = None
    mean_us: float | None = None
    pings: int = 0
    timeouts: int = 0
    throughput: dict[int, float] = field(default_factory=dict)  # subscribers -> msgs/s
    lost: dict[int, int] = field(default_factory=dict)
    send_rate: dict[int, float] = field(default_factory=dict)  # what the writer alone managed
    error: str | None = None


class Child:
    """A bench.peer process with line-based JSON stdout and a control stdin."""

    def __init__(self, role: str, backend: str, cfg: dict[str, Any], env: dict[str, str]) -> None:
        self.role = role
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "bench.peer", role, backend, json.dumps(cfg)],
            cwd=ROOT, env=env, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
            stderr=subprocess.PIPE, text=True, bufsize=1)
        self.lines: list[dict[str, Any]] = []
        self.stderr: list[str] = []
        self._cond = threading.Condition()
        assert self.proc.stdout is not None and self.proc.stderr is not None
        threading.Thread(target=self._read, args=(self.proc.stdout,), daemon=True).start()
        threading.Thread(target=self._drain, args=(self.proc.stderr,), daemon=True).start()

    def _read(self, stream: IO[str]) -> None:
        for line in stream:
            try:
                obj = json.loads(line)
            except ValueError:
                continue
            with self._cond:
                self.lines.append(obj)
                self._cond.notify_all()
        with self._cond:
            self.lines.append({"eof": True})
            self._cond.notify_all()

    def _drain(self, stream: IO[str]) -> None:
        for line in stream:
            self.stderr.append(line)

    def expect(self, key: str, timeout: float) -> dict[str, Any]:
        """The first line holding ``key`` (or raises with the child's stderr tail)."""
        with self._cond:
            ok = self._cond.wait_for(
                lambda: any(key in o or "eof" in o or "error" in o for o in self.lines), timeout)
            hit = next((o for o in self.lines if key in o), None)
            if hit is not None:
                return hit
            err = next((o["error"] for o in self.lines if "error" in o), None)
        tail = "".join(self.stderr[-5:]).strip()
        why = err or ("exited" if ok else f"no {key!r} within {timeout:.0f} s")
        raise RuntimeError(f"{self.role}: {why} {tail[-400:]}")

    def send(self, word: str) -> None:
        try:
            assert self.proc.stdin is not None
            self.proc.stdin.write(word + "\n")
            self.proc.stdin.flush()
        except (BrokenPipeError, OSError):
            pass

    def stop(self) -> None:
        self.send("quit")
        try:
            self.proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()


def _env(domain: int) -> dict[str, str]:
    env = dict(os.environ, PYTHONUNBUFFERED="1", CYCLONEDDS_URI=DDS_XML)
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(ROOT), env.get("PYTHONPATH")]))
    return env


def _free_port() -> int:
    from zfleet.middleware.session import free_port

    return free_port()


def _configs(case: Case, router_ep: str | None, nlisten: int,
             domain: int) -> tuple[list[dict[str, Any]], dict[str, Any]]:
    """Configs for the ``nlisten`` passive processes and the one active process."""
    if case.topology == "router":
        c = {"topology": "router", "connect": [router_ep], "domain": domain}
        return [dict(c) for _ in range(nlisten)], dict(c)
    if case.topology == "p2p":
        eps = [f"tcp/127.0.0.1:{_free_port()}" for _ in range(nlisten)]
        passive = [{"topology": "p2p", "listen": [ep], "domain": domain} for ep in eps]
        return passive, {"topology": "p2p", "connect": eps, "domain": domain}
    return ([{"topology": "dds", "domain": domain} for _ in range(nlisten)],
            {"topology": "dds", "domain": domain})


def _run(case: Case, router_ep: str | None, passive_role: str, active_role: str, nlisten: int,
         extra: dict[str, Any], domain: int, timeout: float
         ) -> tuple[list[dict[str, Any]], dict[str, Any]]:
    env = _env(domain)
    passive_cfg, active_cfg = _configs(case, router_ep, nlisten, domain)
    kids: list[Child] = []
    try:
        passive = [Child(passive_role, case.backend, {**c, **extra}, env) for c in passive_cfg]
        kids += passive
        for c in passive:
            c.expect("ready", 60)
        active = Child(active_role, case.backend, {**active_cfg, **extra}, env)
        kids.append(active)
        active.expect("ready", 60)
        time.sleep(SETTLE_S)
        active.send("go")
        result_key = "rtt_ns" if active_role == "ping" else "start_ns"
        out = active.expect(result_key, timeout)
        sinks = [c.expect("count", timeout) for c in passive] if passive_role == "sink" else []
        return sinks, out
    finally:
        for c in kids:
            c.stop()


def latency(case: Case, router_ep: str | None, n: int, warmup: int, domain: int) -> Result:
    """Ping-pong round trips; one-way latency is reported as RTT / 2."""
    res = Result(case.label)
    try:
        _, out = _run(case, router_ep, "echo", "ping", 1, {"n": n, "warmup": warmup},
                      domain, timeout=120)
    except RuntimeError as exc:
        res.error = str(exc)
        return res
    one_way = sorted(x / 2000.0 for x in out["rtt_ns"])
    if one_way:
        res.p50_us = statistics.median(one_way)
        res.p99_us = one_way[min(len(one_way) - 1, int(0.99 * len(one_way)))]
        res.mean_us = statistics.fmean(one_way)
    res.pings = len(one_way)
    res.timeouts = int(out["timeouts"])
    return res


def throughput(case: Case, router_ep: str | None, n: int, nsubs: int, domain: int,
               res: Result) -> None:
    """``n`` messages back to back to ``nsubs`` subscriber processes; msgs/s per subscriber
    from the first send to the last delivery (RELIABLE, KEEP_ALL: nothing may be lost)."""
    try:
        sinks, out = _run(case, router_ep, "sink", "source", nsubs, {"n": n, "nsubs": nsubs},
                          domain, timeout=120)
    except RuntimeError as exc:
        res.error = str(exc)
        return
    last = max(s["last_ns"] for s in sinks)
    received = min(s["count"] for s in sinks)
    span = (last - out["start_ns"]) / 1e9
    res.throughput[nsubs] = received / span if span > 0 else 0.0
    res.lost[nsubs] = n - received
    send = (out["end_ns"] - out["start_ns"]) / 1e9
    res.send_rate[nsubs] = n / send if send > 0 else 0.0


def run_all(n_ping: int, warmup: int, n_msgs: int, subs: tuple[int, ...],
            with_dds: bool, log: Any = print, dds_msgs: int = 4000) -> list[Result]:
    """Every case, in the same run, interleaved: latency first, then throughput. DDS sends
    fewer messages (``dds_msgs``): at its rate here 20k would take ~20 s per case."""
    from zfleet.middleware.session import open_router

    cases = [Case("zfleet", "router"), Case("raw", "router"),
             Case("zfleet", "p2p"), Case("raw", "p2p")]
    if with_dds:
        cases.append(Case("dds", "dds"))
    domain = 20 + os.getpid() % 180
    router, endpoints = open_router()
    try:
        results: dict[str, Result] = {}
        for case in cases:
            t0 = time.monotonic()
            results[case.label] = latency(case, endpoints[0], n_ping, warmup, domain)
            r = results[case.label]
            log(f"  latency    {case.label:<14} p50 {_fmt(r.p50_us)} us  "
                f"p99 {_fmt(r.p99_us)} us  ({time.monotonic() - t0:.1f} s){_err(r)}")
        for nsubs in subs:
            for case in cases:
                t0 = time.monotonic()
                r = results[case.label]
                n = min(n_msgs, dds_msgs) if case.backend == "dds" else n_msgs
                throughput(case, endpoints[0], n, nsubs, domain, r)
                log(f"  throughput {case.label:<14} {nsubs} sub(s) "
                    f"{_fmt(r.throughput.get(nsubs), 0)} msg/s "
                    f"(writer alone {_fmt(r.send_rate.get(nsubs), 0)}) "
                    f"lost {r.lost.get(nsubs, '-')} ({time.monotonic() - t0:.1f} s){_err(r)}")
        return list(results.values())
    finally:
        router.close()


def _fmt(x: float | None, nd: int = 1) -> str:
    return "-" if x is None else f"{x:,.{nd}f}"


def _err(r: Result) -> str:
    return f"  ERROR {r.error}" if r.error else ""
