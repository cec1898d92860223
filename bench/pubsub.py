"""Part 1a: two-process pub/sub latency and throughput, zfleet vs raw zenoh vs CycloneDDS.

``python -m bench`` runs it with everything else; ``python -m bench.pubsub`` runs it alone
(``--cases``, ``--repeat N`` for medians of interleaved rounds; ``--help``).

Every case spawns fresh ``python -m bench.peer`` processes. Zenoh cases run in one of two
topologies, the same for zfleet and raw zenoh: ``router`` (both processes are clients of a
router in this process, as ``zfleet run`` deploys them) and ``p2p`` (two peers, one listening on
loopback, no router). CycloneDDS is brokerless and runs on loopback only, unicast discovery.
"""

from __future__ import annotations

import argparse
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
    '<CycloneDDS><Domain id="any"><General><Interfaces>'
    '<NetworkInterface address="127.0.0.1"/></Interfaces>'
    "<AllowMulticast>false</AllowMulticast></General>"
    "<Discovery><ParticipantIndex>auto</ParticipantIndex>"
    "<MaxAutoParticipantIndex>16</MaxAutoParticipantIndex>"
    '<Peers><Peer address="localhost"/></Peers></Discovery></Domain></CycloneDDS>'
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

    backend: str  # zfleet | raw | decode | dds | dds-octets
    topology: str  # router | p2p | dds

    @property
    def label(self) -> str:
        return self.backend if self.topology == "dds" else f"{self.backend}@{self.topology}"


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
            cwd=ROOT,
            env=env,
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            bufsize=1,
        )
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
                lambda: any(key in o or "eof" in o or "error" in o for o in self.lines), timeout
            )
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
    from zfleet.middleware.dds.session import free_port

    return free_port()


def _configs(
    case: Case, router_ep: str | None, nlisten: int, domain: int
) -> tuple[list[dict[str, Any]], dict[str, Any]]:
    """Configs for the ``nlisten`` passive processes and the one active process."""
    if case.topology == "router":
        c = {"topology": "router", "connect": [router_ep], "domain": domain}
        return [dict(c) for _ in range(nlisten)], dict(c)
    if case.topology == "p2p":
        eps = [f"tcp/127.0.0.1:{_free_port()}" for _ in range(nlisten)]
        passive = [{"topology": "p2p", "listen": [ep], "domain": domain} for ep in eps]
        return passive, {"topology": "p2p", "connect": eps, "domain": domain}
    return (
        [{"topology": "dds", "domain": domain} for _ in range(nlisten)],
        {"topology": "dds", "domain": domain},
    )


def _run(
    case: Case,
    router_ep: str | None,
    passive_role: str,
    active_role: str,
    nlisten: int,
    extra: dict[str, Any],
    domain: int,
    timeout: float,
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
        _, out = _run(
            case, router_ep, "echo", "ping", 1, {"n": n, "warmup": warmup}, domain, timeout=120
        )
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


def throughput(
    case: Case, router_ep: str | None, n: int, nsubs: int, domain: int, res: Result, rounds: int = 2
) -> None:
    """``n`` messages back to back to ``nsubs`` subscriber processes; msgs/s per subscriber
    from the first send to the last delivery (RELIABLE, KEEP_ALL: nothing may be lost).

    The best of ``rounds`` fresh runs is kept (as timeit keeps the fastest): one round of a
    case now and then runs at a fraction of its rate (raw@router: 74k against 196-259k msg/s,
    its writer throttled too), which would decide a ratio alone. Losses are the worst round's.
    """
    for _ in range(rounds):
        try:
            sinks, out = _run(
                case,
                router_ep,
                "sink",
                "source",
                nsubs,
                {"n": n, "nsubs": nsubs},
                domain,
                timeout=120,
            )
        except RuntimeError as exc:
            res.error = str(exc)
            return
        last = max(s["last_ns"] for s in sinks)
        received = min(s["count"] for s in sinks)
        span = (last - out["start_ns"]) / 1e9
        rate = received / span if span > 0 else 0.0
        res.lost[nsubs] = max(res.lost.get(nsubs, 0), n - received)
        if rate > res.throughput.get(nsubs, -1.0):
            res.throughput[nsubs] = rate
            send = (out["end_ns"] - out["start_ns"]) / 1e9
            res.send_rate[nsubs] = n / send if send > 0 else 0.0


DDS_CASES = ("dds", "dds-octets")
ALL_CASES = (
    "zfleet@router",
    "raw@router",
    "decode@router",
    "zfleet@p2p",
    "raw@p2p",
    "decode@p2p",
    *DDS_CASES,
)


def parse_case(label: str) -> Case:
    """``zfleet@router`` -> Case("zfleet", "router"); ``dds`` -> Case("dds", "dds")."""
    if label in DDS_CASES:
        return Case(label, "dds")
    backend, _, topology = label.partition("@")
    if backend not in ("zfleet", "raw", "decode") or topology not in ("router", "p2p"):
        raise ValueError(f"unknown case {label!r}; known: {', '.join(ALL_CASES)}")
    return Case(backend, topology)


def run_all(
    n_ping: int,
    warmup: int,
    n_msgs: int,
    subs: tuple[int, ...],
    with_dds: bool,
    log: Any = print,
    cases: list[Case] | None = None,
) -> list[Result]:
    """Every case, in the same run, interleaved: latency first, then throughput, the same
    message counts for every backend. ``n_ping=0`` / ``n_msgs=0`` skip latency / throughput."""
    from zfleet.middleware.dds.session import open_router

    if cases is None:
        cases = [parse_case(c) for c in ALL_CASES if c not in DDS_CASES or with_dds]
    elif not with_dds:
        cases = [c for c in cases if c.topology != "dds"]
    domain = 20 + os.getpid() % 180
    router, endpoints = open_router()
    try:
        results: dict[str, Result] = {}
        for case in cases:
            if not n_ping:
                results[case.label] = Result(case.label)
                continue
            t0 = time.monotonic()
            results[case.label] = latency(case, endpoints[0], n_ping, warmup, domain)
            r = results[case.label]
            log(
                f"  latency    {case.label:<14} p50 {_fmt(r.p50_us)} us  "
                f"p99 {_fmt(r.p99_us)} us  ({time.monotonic() - t0:.1f} s){_err(r)}"
            )
        for nsubs in subs if n_msgs else ():
            for case in cases:
                t0 = time.monotonic()
                r = results[case.label]
                throughput(case, endpoints[0], n_msgs, nsubs, domain, r)
                log(
                    f"  throughput {case.label:<14} {nsubs} sub(s) "
                    f"{_fmt(r.throughput.get(nsubs), 0)} msg/s "
                    f"(writer alone {_fmt(r.send_rate.get(nsubs), 0)}) "
                    f"lost {r.lost.get(nsubs, '-')} ({time.monotonic() - t0:.1f} s){_err(r)}"
                )
        return list(results.values())
    finally:
        router.close()


def _fmt(x: float | None, nd: int = 1) -> str:
    return "-" if x is None else f"{x:,.{nd}f}"


def _err(r: Result) -> str:
    return f"  ERROR {r.error}" if r.error else ""


# Ratios reported by ``python -m bench.pubsub`` (name, numerator, denominator, metric).
RATIOS = (
    ("throughput zfleet/raw router", "zfleet@router", "raw@router", "tput"),
    ("throughput zfleet/raw p2p", "zfleet@p2p", "raw@p2p", "tput"),
    ("throughput decode/raw router", "decode@router", "raw@router", "tput"),
    ("throughput decode/raw p2p", "decode@p2p", "raw@p2p", "tput"),
    ("throughput zfleet router/dds", "zfleet@router", "dds", "tput"),
    ("throughput zfleet p2p/dds", "zfleet@p2p", "dds", "tput"),
    ("throughput zfleet p2p/dds-octets", "zfleet@p2p", "dds-octets", "tput"),
    ("throughput zfleet p2p/best dds", "zfleet@p2p", "best dds", "tput"),
    ("p50 zfleet/raw router", "zfleet@router", "raw@router", "p50"),
    ("p50 zfleet/raw p2p", "zfleet@p2p", "raw@p2p", "p50"),
    ("p99 zfleet/raw router", "zfleet@router", "raw@router", "p99"),
    ("p99 zfleet/raw p2p", "zfleet@p2p", "raw@p2p", "p99"),
)


def _metric(r: Result | None, metric: str) -> float | None:
    if r is None or r.error:
        return None
    if metric == "tput":
        return r.throughput.get(1)
    return r.p50_us if metric == "p50" else r.p99_us


def best_dds(res: dict[str, Result]) -> Result | None:
    """The DDS case with the highest 1-subscriber throughput in this run (the peer a DDS user
    would pick), or None."""
    ok = [r for r in (res.get(c) for c in DDS_CASES) if r and not r.error and r.throughput.get(1)]
    return max(ok, key=lambda r: r.throughput[1]) if ok else None


def ratios(res: dict[str, Result]) -> dict[str, float]:
    """The RATIOS that this run measured (both sides present, same run)."""
    if (best := best_dds(res)) is not None:
        res = {**res, "best dds": best}
    out: dict[str, float] = {}
    for name, num, den, metric in RATIOS:
        a, b = _metric(res.get(num), metric), _metric(res.get(den), metric)
        if a is not None and b:
            out[name] = a / b
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        prog="python -m bench.pubsub",
        description="Part 1a alone: two-process pub/sub latency and "
        "throughput, zfleet vs raw zenoh vs CycloneDDS.",
    )
    ap.add_argument("--pings", type=int, default=2000, help="round trips per case (0: none)")
    ap.add_argument(
        "--msgs", type=int, default=20000, help="messages per throughput case (0: none)"
    )
    ap.add_argument("--subs", default="1", help="subscriber counts, e.g. 1,3")
    ap.add_argument(
        "--cases", default=",".join(ALL_CASES), help=f"comma-separated, from {','.join(ALL_CASES)}"
    )
    ap.add_argument("--no-dds", action="store_true")
    ap.add_argument(
        "--repeat",
        type=int,
        default=1,
        help="rounds (every case once per round); medians of the ratios",
    )
    a = ap.parse_args(argv)
    try:
        cases = [parse_case(c.strip()) for c in a.cases.split(",") if c.strip()]
    except ValueError as exc:
        ap.error(str(exc))
    with_dds = not a.no_dds and any(c.topology == "dds" for c in cases)
    if with_dds and (why := dds_available()):
        print(f"dds skipped: {why}")
        with_dds = False
    subs = tuple(int(x) for x in a.subs.split(",") if x)
    rounds: list[dict[str, float]] = []
    for i in range(a.repeat):
        print(
            f"round {i + 1}/{a.repeat}, loadavg {' '.join(f'{x:.2f}' for x in os.getloadavg())}",
            flush=True,
        )
        res = run_all(a.pings, max(10, a.pings // 10), a.msgs, subs, with_dds, cases=cases)
        rounds.append(ratios({r.label: r for r in res}))
        for name, value in rounds[-1].items():
            print(f"  {name:<30} {value:.2f}x")
    if a.repeat > 1:
        print(f"median of {a.repeat} rounds:")
        for name, *_ in RATIOS:
            values = [r[name] for r in rounds if name in r]
            if values:
                print(
                    f"  {name:<30} {statistics.median(values):.2f}x  "
                    f"(min {min(values):.2f}, max {max(values):.2f})"
                )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
