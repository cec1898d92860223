"""Part 1c: scale. N agents of the generated ``swarm`` packed K per process.

For every N (total vehicles: 4 leaders + N - 4 followers, k-nearest follower graph) one
``zfleet run swarm --agents-per-process K`` with K = ceil(N / processes), in lock-step and (for
small enough N) realtime. Reported per run: real-time factor (world metrics), CPU per agent-tick
(utime + stime of the whole run from ``os.times()`` children, minus what every process of the
run had used, read from /proc, when the world started ticking; divided by N * ticks; the whole
run including start-up is reported too), messages per tick counted from the graph (N states +
the shared-state edges + N commands + 1 clock tick; the all-to-all count is shown beside it),
and late ticks (the world's late commands + realtime overruns).

Once an N takes longer than ``--budget`` wall seconds (or fails) in a mode, the larger N of that
mode are skipped and reported as such. ``python -m bench.scale [--ns 10,50,100] [--duration S]``.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import re
import subprocess
import tempfile
import threading
import time
from dataclasses import dataclass
from pathlib import Path

from .scenarios import ROOT, zfleet_bin

CLK_TCK = os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100
NS = (10, 50, 100, 200, 500)
PROCESSES = 8
DT = 0.02
# from this N on, the agents of a host share one Zenoh session (--share-session): a session per
# agent does not start at N = 200 on 2 cores, and at N = 100 realtime it kept the world to RTF
# 0.39 against 0.98 shared (docs/ARCHITECTURE.md, "Large fleets")
SHARE_FROM = 50
# the large-fleet target: 500 agents in lock-step complete a 30 s scenario (RTF ~0.11
# at N = 500 on 2 cores: about 5 min of wall time with start-up)
TARGET_N = 500
TARGET_DURATION = 30.0
TARGET_TIMEOUT = 900.0


@dataclass
class ScaleResult:
    n: int
    k: int
    mode: str
    processes: int = 0
    ticks: int | None = None
    realtime_factor: float | None = None
    cpu_us_per_agent_tick: float | None = None  # run loop only
    cpu_whole_us_per_agent_tick: float | None = None  # start-up and shutdown included
    msgs_per_tick: int = 0
    msgs_per_tick_all: int = 0  # the same fleet with an all-to-all follower graph
    late: int | None = None  # the world's late commands (one per agent and tick at most)
    overruns: int | None = None  # realtime ticks the world itself finished after their end
    startup_s: float | None = None  # launch until the world's first tick
    wall_s: float | None = None  # the whole `zfleet run`
    skipped: str | None = None
    error: str | None = None


def messages_per_tick(n: int, graph: str = "k_nearest") -> int:
    """States + shared-state deliveries (graph edges) + commands + the clock tick."""
    from zfleet.launch.scenario import graph_edges, load

    sc = load("swarm", [f"swarm.followers={n - 4}", f'graph.follower_neighbours="{graph}"'])
    return 2 * len(sc.vehicles) + graph_edges(sc) + 1


def _cpu_s(pids: list[int]) -> float:
    """utime + stime (s) of the live processes among ``pids``."""
    total = 0
    for pid in pids:
        try:
            fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        except (OSError, IndexError):
            continue
        total += int(fields[11]) + int(fields[12])  # utime, stime (fields 14, 15)
    return total / CLK_TCK


def run_one(
    n: int,
    k: int,
    mode: str,
    duration: float,
    root: Path,
    timeout: float = 180.0,
    extra: tuple[str, ...] = (),
) -> ScaleResult:
    """One swarm run of ``n`` vehicles, ``k`` per agent process (hosts batch when k > 1:
    agents/host.py; ``extra``: more ``zfleet run`` flags, e.g. ``--no-batch``)."""
    res = ScaleResult(n, k, mode, processes=math.ceil(n / k))
    res.msgs_per_tick = messages_per_tick(n)
    res.msgs_per_tick_all = messages_per_tick(n, "all")
    out = root / f"n{n}-{mode}{''.join(extra).replace('-', '_')}"
    cmd = [
        *zfleet_bin(),
        "run",
        "swarm",
        "--set",
        f"swarm.followers={n - 4}",
        "--set",
        f"clock.dt={DT}",
        "--set",
        "clock.physics_dt=0.01",
        "--mode",
        mode,
        "--duration",
        str(duration),
        "--agents-per-process",
        str(k),
        "--out",
        str(out),
        "--no-report",
        *(["--share-session"] if n >= SHARE_FROM and k > 1 else []),
        *extra,
    ]
    before = os.times()
    t0 = time.monotonic()
    proc = subprocess.Popen(
        cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True
    )
    marks: dict[str, float] = {}
    tail: list[str] = []

    def pids() -> list[int]:
        try:
            return [proc.pid, *json.loads((out / "pids.json").read_text()).values()]
        except (OSError, ValueError):
            return [proc.pid]

    def read() -> None:
        assert proc.stdout is not None
        for line in proc.stdout:
            tail[:] = [*tail[-5:], line.rstrip()]
            if "start" not in marks and re.search(r"zfleet\.world: all \d+ agents up", line):
                marks["start"], marks["start_cpu"] = time.monotonic(), _cpu_s(pids())

    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    try:
        proc.wait(timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.terminate()
        proc.wait(timeout=60)
        res.error = f"timeout after {timeout:.0f} s"
    reader.join(timeout=5)
    res.wall_s = time.monotonic() - t0
    after = os.times()
    metrics = out / "metrics.json"
    if res.error is None and (proc.returncode != 0 or not metrics.is_file()):
        res.error = f"exit {proc.returncode}: {' | '.join(tail[-3:])}"
    if not metrics.is_file():
        return res
    m = json.loads(metrics.read_text())
    res.ticks, res.realtime_factor = m.get("ticks"), m.get("realtime_factor")
    res.late = int(m.get("late_commands") or 0)
    res.overruns = int(m.get("overrun_ticks") or 0)
    if "start" in marks:
        res.startup_s = marks["start"] - t0
    if res.ticks:
        agent_ticks = n * res.ticks
        whole = (
            after.children_user
            - before.children_user
            + after.children_system
            - before.children_system
        )
        res.cpu_whole_us_per_agent_tick = 1e6 * whole / agent_ticks
        if "start" in marks:  # everything after the first tick (the short shutdown included)
            res.cpu_us_per_agent_tick = 1e6 * (whole - marks["start_cpu"]) / agent_ticks
    return res


def run(
    ns: tuple[int, ...] = NS,
    duration: float = 4.0,
    processes: int = PROCESSES,
    budget: float = 60.0,
    realtime_max: int = 100,
    log: object = print,
    target_n: int = TARGET_N,
    target_duration: float = TARGET_DURATION,
    target_timeout: float = TARGET_TIMEOUT,
) -> list[ScaleResult]:
    """Lock-step for every N (realtime too up to ``realtime_max``), skipping what won't fit.

    N = ``target_n`` in lock-step is the issue's target: a whole ``target_duration`` s scenario,
    allowed ``target_timeout`` s of wall time, whatever the budget said of smaller N."""
    results: list[ScaleResult] = []
    over: dict[str, str] = {}  # mode -> why larger N are skipped
    with tempfile.TemporaryDirectory(prefix="zfleet-scale-") as tmp:
        for n in ns:
            for mode in ("lockstep", "realtime"):
                if mode == "realtime" and n > realtime_max:
                    continue
                k = max(1, math.ceil(n / processes))
                target = n == target_n and mode == "lockstep"
                if mode in over and not target:
                    r = ScaleResult(
                        n,
                        k,
                        mode,
                        processes=math.ceil(n / k),
                        msgs_per_tick=messages_per_tick(n),
                        msgs_per_tick_all=messages_per_tick(n, "all"),
                        skipped=over[mode],
                    )
                elif target:
                    r = run_one(n, k, mode, target_duration, Path(tmp), timeout=target_timeout)
                else:
                    r = run_one(n, k, mode, duration, Path(tmp), timeout=2 * budget)
                    if r.error is not None:
                        over[mode] = f"N={n} failed"
                    elif r.wall_s is not None and r.wall_s > budget:
                        over[mode] = f"N={n} took {r.wall_s:.0f} s > {budget:.0f} s"
                results.append(r)
                if callable(log):
                    log("  " + line(r))
    return results


def _f(x: float | None, nd: int = 1) -> str:
    return "-" if x is None else f"{x:,.{nd}f}"


def line(r: ScaleResult) -> str:
    """A one-line summary of one run."""
    head = f"N={r.n:<4} K={r.k:<3} {r.mode:<8}"
    if r.skipped:
        return f"{head} skipped: {r.skipped}"
    s = (
        f"{head} rtf {_f(r.realtime_factor, 2)}x  cpu {_f(r.cpu_us_per_agent_tick, 0)} us/"
        f"agent-tick  msgs/tick {r.msgs_per_tick}  late {r.late}  overruns {r.overruns}  "
        f"wall {_f(r.wall_s)} s"
    )
    return s + (f"  ERROR {r.error}" if r.error else "")


HEAD = [
    "N",
    "K",
    "processes",
    "mode",
    "ticks",
    "real-time factor",
    "CPU us / agent-tick",
    "CPU us / agent-tick (whole run)",
    "msgs / tick",
    "msgs / tick (all-to-all)",
    "late cmds",
    "overrun ticks",
    "start-up s",
    "wall s",
]


def rows(results: list[ScaleResult]) -> list[list[str]]:
    """Table rows (strings) in :data:`HEAD` order."""
    out = []
    for r in results:
        if r.skipped:
            out.append(
                [
                    str(r.n),
                    str(r.k),
                    str(r.processes + 1),
                    r.mode,
                    f"skipped: {r.skipped}",
                    *["-"] * 3,
                    str(r.msgs_per_tick),
                    str(r.msgs_per_tick_all),
                    "-",
                    "-",
                    "-",
                    "-",
                ]
            )
            continue
        name = r.mode + (f" (error: {r.error[:50]})" if r.error else "")
        out.append(
            [
                str(r.n),
                str(r.k),
                str(r.processes + 1),
                name,
                _f(r.ticks, 0),
                _f(r.realtime_factor, 2) + "x",
                _f(r.cpu_us_per_agent_tick, 0),
                _f(r.cpu_whole_us_per_agent_tick, 0),
                str(r.msgs_per_tick),
                str(r.msgs_per_tick_all),
                _f(r.late, 0),
                _f(r.overruns, 0),
                _f(r.startup_s),
                _f(r.wall_s),
            ]
        )
    return out


def verdicts(results: list[ScaleResult]) -> list[str]:
    """The issue's scale targets, PASS / MISS / N/A, one line each."""
    rt = next((r for r in results if r.n == 100 and r.mode == "realtime" and not r.skipped), None)
    if rt is None or rt.ticks is None:
        a = "N/A   100 agents at 50 Hz realtime, no late ticks: not run"
    else:
        ok = rt.late == 0 and not rt.overruns and (rt.realtime_factor or 0) >= 0.99
        # what the fleet asks of the machine at the CPU per agent-tick it measured
        need = rt.n / DT * rt.cpu_us_per_agent_tick * 1e-6 if rt.cpu_us_per_agent_tick else None
        cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else None
        a = (
            f"{'PASS' if ok else 'MISS'}  100 agents at 50 Hz realtime, no late ticks: "
            f"{rt.late} late commands of {rt.ticks * rt.n} ({rt.ticks} ticks x {rt.n} agents),"
            f" {rt.overruns} overrun ticks, rtf {_f(rt.realtime_factor, 2)}x; at "
            f"{_f(rt.cpu_us_per_agent_tick, 0)} us of CPU per agent-tick the fleet needs "
            f"{_f(need, 1)} cores in real time, the machine has {cores}"
        )
    big = next((r for r in results if r.n == TARGET_N and r.mode == "lockstep"), None)
    want = int(round(TARGET_DURATION / DT))
    if big is None or big.skipped:
        b = f"N/A   {TARGET_N} agents lock-step, a {TARGET_DURATION:.0f} s scenario: not run"
    elif big.ticks is None or big.error:
        b = (
            f"MISS  {TARGET_N} agents lock-step, a {TARGET_DURATION:.0f} s scenario: "
            f"{big.error or 'no metrics'}"
        )
    else:
        ok = big.ticks >= want
        b = (
            f"{'PASS' if ok else 'MISS'}  {TARGET_N} agents lock-step, a "
            f"{TARGET_DURATION:.0f} s scenario: {big.ticks} of {want} ticks at rtf "
            f"{_f(big.realtime_factor, 2)}x, start-up {_f(big.startup_s)} s, wall "
            f"{_f(big.wall_s)} s"
        )
    return [f"- {a}", f"- {b}"]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.scale", description=__doc__.splitlines()[0])
    ap.add_argument("--ns", default=",".join(map(str, NS)), help="fleet sizes, e.g. 10,50,100")
    ap.add_argument("--duration", type=float, default=4.0, help="sim seconds per run")
    ap.add_argument("--processes", type=int, default=PROCESSES, help="agent processes per run")
    ap.add_argument(
        "--budget",
        type=float,
        default=60.0,
        help="skip larger N once a run takes longer than this many wall seconds",
    )
    ap.add_argument("--realtime-max", type=int, default=100, help="largest N run in realtime")
    ap.add_argument(
        "--startup",
        type=int,
        metavar="N",
        help="only N agents' lock-step start-up (launch to tick 0), batched hosts "
        "and --no-batch, 1 s of sim each",
    )
    a = ap.parse_args(argv)
    if a.startup:
        k = max(1, math.ceil(a.startup / a.processes))
        with tempfile.TemporaryDirectory(prefix="zfleet-scale-") as tmp:
            for extra in ((), ("--no-batch",)):
                r = run_one(
                    a.startup, k, "lockstep", 1.0, Path(tmp), timeout=TARGET_TIMEOUT, extra=extra
                )
                print(
                    f"  {' '.join(extra) or 'batched':<10} {line(r)}  start-up {_f(r.startup_s)} s",
                    flush=True,
                )
        return 0
    ns = tuple(int(x) for x in a.ns.split(",") if x)
    res = run(ns, a.duration, a.processes, a.budget, a.realtime_max)
    print()
    print("  ".join(HEAD))
    for r in rows(res):
        print("  ".join(r))
    print("\n".join(verdicts(res)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
