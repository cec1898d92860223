"""``python -m bench`` (``make bench``): every benchmark in one run, a table, docs/BENCHMARKS.md.

Parts (issue 9): 1a two-process pub/sub latency + throughput (zfleet typed vs raw zenoh vs
CycloneDDS), 1b lock-step ticks/s of the built-in scenarios, 1d codec cost, 3 targets as
PASS/MISS, 4 a py-spy profile of a lock-step containment run. Baselines are always measured in
the same run as zfleet and compared as ratios: the machine is shared and absolute numbers move.
"""

from __future__ import annotations

import argparse
import os
import platform
import shlex
import statistics
import sys
import time
from dataclasses import dataclass
from datetime import datetime
from importlib import metadata
from pathlib import Path

from . import codec, pubsub, scenarios
from . import profile as prof_mod
from . import scale as scale_mod
from . import skeleton as skeleton_mod

ROOT = Path(__file__).resolve().parent.parent


@dataclass
class Target:
    name: str
    ratio: float | None
    limit: float
    higher_is_better: bool
    detail: str
    unit: str = "x"  # how the measured value and the limit print ("x": a ratio)

    @property
    def verdict(self) -> str:
        if self.ratio is None:
            return "N/A"
        ok = self.ratio >= self.limit if self.higher_is_better else self.ratio <= self.limit
        return "PASS" if ok else "MISS"

    def line(self) -> str:
        r = "-" if self.ratio is None else f"{self.ratio:.2f}{self.unit}"
        op = ">=" if self.higher_is_better else "<="
        return (
            f"{self.verdict:<4}  {self.name:<44} {r:>8} (target {op} "
            f"{self.limit:g}{self.unit})  {self.detail}"
        )


def _version(dist: str) -> str:
    try:
        return metadata.version(dist)
    except metadata.PackageNotFoundError:
        return "not installed"


def machine() -> dict[str, str]:
    model = "?"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    load = " ".join(f"{x:.2f}" for x in os.getloadavg()) if hasattr(os, "getloadavg") else "?"
    return {
        "nproc": str(
            len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
        ),
        "cpu": model,
        "os": platform.platform(),
        "python": platform.python_version(),
        "eclipse-zenoh": _version("eclipse-zenoh"),
        "msgspec": _version("msgspec"),
        "cyclonedds": _version("cyclonedds"),
        "py-spy": _version("py-spy"),
        "loadavg at start": load,
    }


def _f(x: float | None, nd: int = 1, suffix: str = "") -> str:
    return "-" if x is None else f"{x:,.{nd}f}{suffix}"


def _ratio(a: float | None, b: float | None) -> float | None:
    return a / b if a is not None and b else None


def host_targets(
    skel: dict[str, float] | None, scale: list[scale_mod.ScaleResult] | None
) -> list[Target]:
    """Issue 23's rows for hosts that batch and large fleets (bench/skeleton.py 1f cases,
    bench/scale.py): one host's real-time factor and its ratio to its skeleton, 100 agents at
    50 Hz realtime, 500 agents' lock-step start-up."""
    skel = skel or {}
    host, sk = skel.get("zfleet-host"), skel.get("skeleton-host")
    hp, skp = skel.get("zfleet-host-p2p"), skel.get("skeleton-host-p2p")
    why = ", ".join(f"{k} {skel[k]:.2f}x" for k in skeleton_mod.HOST_CASES if k in skel)
    out = [
        Target(
            "one host, batched: containment real-time factor",
            host,
            8.0,
            True,
            f"all 9 agents in one process (--share-session), router; p2p {_f(hp, 2, 'x')}"
            if host
            else "not run",
        ),
        Target(
            "one host, batched / its skeleton (router)",
            _ratio(host, sk),
            0.7,
            True,
            why or "not run",
        ),
        Target(
            "one host, batched / its skeleton (p2p)", _ratio(hp, skp), 0.7, True, why or "not run"
        ),
    ]
    scale = scale or []
    rt = next(
        (r for r in scale if r.n == 100 and r.mode == "realtime" and not r.skipped and r.ticks),
        None,
    )
    bad = None if rt is None else float((rt.late or 0) + (rt.overruns or 0))
    out.append(
        Target(
            "100 agents, 50 Hz realtime: late cmds + overrun ticks",
            bad,
            0.0,
            False,
            f"{rt.late} late, {rt.overruns} overrun of {rt.ticks} ticks, K = {rt.k}, batched hosts"
            if rt
            else "not run (python -m bench --scale)",
            unit="",
        )
    )
    big = next(
        (r for r in scale if r.n == scale_mod.TARGET_N and r.mode == "lockstep" and not r.skipped),
        None,
    )
    out.append(
        Target(
            f"{scale_mod.TARGET_N} agents lock-step start-up (launch to tick 0)",
            big.startup_s if big else None,
            10.0,
            False,
            f"K = {big.k}, batched hosts, wall {_f(big.wall_s)} s"
            if big
            else "not run (python -m bench --scale)",
            unit=" s",
        )
    )
    return out


def targets(
    res: dict[str, pubsub.Result],
    scen: list[scenarios.ScenarioResult],
    skel: dict[str, float] | None = None,
) -> list[Target]:
    def tput(label: str) -> float | None:
        r = res.get(label)
        return r.throughput.get(1) if r else None

    def p50(label: str) -> float | None:
        r = res.get(label)
        return r.p50_us if r else None

    dds = pubsub.best_dds(res)
    dds_why = "" if dds else "DDS unavailable"
    dds_tput = dds.throughput.get(1) if dds else None
    dds_name = f"best DDS case: {dds.label}" if dds else ""
    cont = next((s for s in scen if s.name == "containment"), None)

    def floor(topology: str) -> str:
        """What raw zenoh plus only the reader's msgspec decode reaches: no typed layer in
        Python can beat it."""
        r = _ratio(tput(f"decode@{topology}"), tput(f"raw@{topology}"))
        return "" if r is None else f"; raw + msgspec encode/decode by hand: {r:.2f}x"

    return [
        Target(
            "typed throughput / raw zenoh (router)",
            _ratio(tput("zfleet@router"), tput("raw@router")),
            0.8,
            True,
            "1 subscriber, clients of one router (as deployed)" + floor("router"),
        ),
        Target(
            "typed throughput / raw zenoh (p2p)",
            _ratio(tput("zfleet@p2p"), tput("raw@p2p")),
            0.8,
            True,
            "1 subscriber, peers" + floor("p2p"),
        ),
        Target(
            "typed throughput / best CycloneDDS (p2p)",
            _ratio(tput("zfleet@p2p"), dds_tput),
            3.0,
            True,
            dds_why or f"both brokerless; {dds_name}",
        ),
        Target(
            "typed throughput / best CycloneDDS (router)",
            _ratio(tput("zfleet@router"), dds_tput),
            3.0,
            True,
            dds_why or f"zfleet via its router; {dds_name}",
        ),
        Target(
            "typed p50 latency / raw zenoh (router)",
            _ratio(p50("zfleet@router"), p50("raw@router")),
            1.25,
            False,
            "RTT/2",
        ),
        Target(
            "typed p50 latency / raw zenoh (p2p)",
            _ratio(p50("zfleet@p2p"), p50("raw@p2p")),
            1.25,
            False,
            "RTT/2",
        ),
        Target(
            "containment lock-step / same-layout raw-zenoh skeleton",
            _ratio(skel.get("zfleet"), skel.get("skeleton")) if skel else None,
            0.9,
            True,
            "median real-time factors, interleaved (bench/skeleton.py): "
            + ", ".join(f"{k} {v:.2f}x" for k, v in skel.items() if k in skeleton_mod.CASES)
            if skel
            else "not run",
        ),
        Target(
            "containment lock-step real-time factor",
            cont.realtime_factor if cont else None,
            5.0,
            True,
            f"{cont.ticks} ticks, 9 vehicles" if cont and cont.ticks else "not run",
        ),
    ]


def tables(
    res: list[pubsub.Result],
    subs: tuple[int, ...],
    scen: list[scenarios.ScenarioResult],
    codecs: list[codec.CodecResult],
    tg: list[Target],
    prof: prof_mod.Profile | None,
    prof_rtf: float | None,
    md: bool,
    scale: list[scale_mod.ScaleResult] | None = None,
) -> list[str]:
    """The report, as Markdown tables (md=True) or aligned text for the terminal."""
    out: list[str] = []

    def table(head: list[str], rows: list[list[str]]) -> None:
        if md:
            out.append("| " + " | ".join(head) + " |")
            out.append("|" + "|".join("---" if i == 0 else "---:" for i in range(len(head))) + "|")
            out.extend("| " + " | ".join(r) + " |" for r in rows)
        else:
            w = [max(len(str(x)) for x in col) for col in zip(head, *rows, strict=True)]
            out.append(
                "  ".join(h.ljust(w[i]) if i == 0 else h.rjust(w[i]) for i, h in enumerate(head))
            )
            for r in rows:
                out.append(
                    "  ".join(c.ljust(w[i]) if i == 0 else c.rjust(w[i]) for i, c in enumerate(r))
                )
        out.append("")

    def h(title: str) -> None:
        out.append(f"## {title}" if md else f"== {title}")
        out.append("")

    if res:
        by = {r.label: r for r in res}
        h("1a. Two-process pub/sub: one-way latency (RTT/2) and throughput")
        base = {
            "zfleet@router": "raw@router",
            "zfleet@p2p": "raw@p2p",
            "decode@router": "raw@router",
            "decode@p2p": "raw@p2p",
        }
        rows = []
        for r in res:
            raw = by.get(base.get(r.label, ""))
            p50r = _ratio(r.p50_us, raw.p50_us) if raw else None
            row = [
                r.label,
                _f(r.p50_us),
                _f(r.p99_us),
                _f(r.mean_us),
                "-" if p50r is None else f"{p50r:.2f}x",
            ]
            for n in subs:
                row.append(_f(r.throughput.get(n), 0))
                row.append(_f(r.send_rate.get(n), 0))
            if r.error:
                row[0] += f" (error: {r.error[:60]})"
            rows.append(row)
        head = ["case", "p50 us", "p99 us", "mean us", "p50 / raw"]
        for n in subs:
            head += [f"msgs/s {n} sub", f"writer msgs/s {n} sub"]
        table(head, rows)
        lost = {r.label: r.lost for r in res if any(r.lost.values())}
        if lost:
            out.append(f"Lost messages (RELIABLE + KEEP_ALL should lose none): {lost}")
            out.append("")
        rrows = []
        for n in subs:
            zr, rr = by.get("zfleet@router"), by.get("raw@router")
            zp, rp = by.get("zfleet@p2p"), by.get("raw@p2p")
            dd = max(
                (
                    r
                    for r in (by.get(c) for c in pubsub.DDS_CASES)
                    if r and not r.error and r.throughput.get(n)
                ),
                key=lambda r, n=n: r.throughput[n],
                default=None,
            )

            def t(x: pubsub.Result | None, n: int = n) -> float | None:
                return x.throughput.get(n) if x and not x.error else None

            rrows.append(
                [
                    f"{n} subscriber(s)",
                    _f(_ratio(t(zr), t(rr)), 2, "x"),
                    _f(_ratio(t(zp), t(rp)), 2, "x"),
                    _f(_ratio(t(zp), t(dd)), 2, "x"),
                    _f(_ratio(t(zr), t(dd)), 2, "x"),
                ]
            )
        table(
            [
                "throughput ratio",
                "zfleet/raw router",
                "zfleet/raw p2p",
                "zfleet p2p/best dds",
                "zfleet router/best dds",
            ],
            rrows,
        )
    if scen:
        h("1b. Lock-step scenarios (`zfleet run NAME --duration S --no-report`)")
        table(
            [
                "scenario",
                "vehicles",
                "ticks",
                "wall s",
                "ticks/s",
                "real-time factor",
                "late cmds",
                "whole run s",
            ],
            [
                [
                    s.name + (f" (error: {s.error[:60]})" if s.error else ""),
                    str(s.vehicles),
                    _f(s.ticks, 0),
                    _f(s.wall_s, 2),
                    _f(s.ticks_per_s, 1),
                    _f(s.realtime_factor, 2, "x"),
                    _f(s.late_commands, 0),
                    _f(s.launch_s, 1),
                ]
                for s in scen
            ],
        )
    if scale:
        h("1c. Scale: N agents of `swarm`, K per process (`python -m bench.scale`)")
        table(scale_mod.HEAD, scale_mod.rows(scale))
        out.extend([*scale_mod.verdicts(scale), ""])
    if codecs:
        h("1d. Codec: encode + decode of one VehicleState (best of 5 x 20k, typed back)")
        ref = codecs[0].total_us
        table(
            ["codec", "encode us", "decode us", "total us", "vs msgspec", "bytes"],
            [
                [
                    c.name,
                    _f(c.encode_us, 2),
                    _f(c.decode_us, 2),
                    _f(c.total_us, 2),
                    f"{c.total_us / ref:.1f}x",
                    str(c.size),
                ]
                for c in codecs
            ],
        )
    if tg:
        h("3. Targets")
        if md:
            table(
                ["verdict", "target", "measured", "limit", "note"],
                [
                    [
                        t.verdict,
                        t.name,
                        _f(t.ratio, 2, t.unit),
                        (">= " if t.higher_is_better else "<= ") + f"{t.limit:g}{t.unit}",
                        t.detail,
                    ]
                    for t in tg
                ],
            )
        else:
            out.extend([*(t.line() for t in tg), ""])
    if prof is not None:
        h("4. Profile of a lock-step containment run (py-spy, all processes)")
        out.append(f"Real-time factor under py-spy: {_f(prof_rtf, 2, 'x')}.")
        out.append("")
        for kind in ("world", "agent"):
            if kind not in prof.samples:
                continue
            busy = dict(prof.share(kind, busy_only=True))
            n = prof.processes.get(kind, 0)
            table(
                [f"{kind} ({n} proc.) category", "% of samples", "% of busy"],
                [
                    [cat, f"{pct:.1f}", "-" if cat not in busy else f"{busy[cat]:.1f}"]
                    for cat, pct in prof.share(kind)[:14]
                ],
            )
    return out


NOTES = """\
## Method

- **1a.** Every case runs in fresh processes (`python -m bench.peer ROLE BACKEND CFG`). *Latency*:
  a pinger sends one VehicleState, an echo process returns it, the pinger waits for the reply
  (callback sets an Event, the main thread wakes: the same hand-off agents use) and records the
  round trip with `perf_counter_ns`; one-way = RTT/2, after a handshake and 10 % warm-up.
  *Throughput*: one source sends N messages back to back, each sink counts; msgs/s = N /
  (last delivery - first send), both on CLOCK_MONOTONIC (system-wide). "writer msgs/s" is the
  sender's own loop rate (back-pressure from a slow reader shows as writer ~= delivered).
  Each throughput case runs twice in fresh processes and the faster round is kept (a lone slow
  round of raw@router, 74k against 196-259k msg/s, once decided a ratio).
  - `zfleet@*`: `Node.publisher/subscriber` with the Table 6 profile (RELIABLE, VOLATILE,
    KEEP_ALL -> zenoh RELIABLE + CongestionControl.BLOCK), msgspec VehicleState built per
    message (`msgspec.structs.replace`), decoded to a typed Struct on the other side.
  - `raw@*`: `session.declare_publisher(key, congestion_control=BLOCK, reliability=RELIABLE)`
    `.put(same bytes)` and `declare_subscriber(key, cb)` with `sample.payload.to_bytes()`; same
    session config (`zfleet.middleware.dds.session.open_session`).
  - `decode@*`: `raw@*` plus, by hand, the least any typed layer in Python must do: the writer
    builds and encodes each VehicleState, the reader (and the echo) decodes it with msgspec.
    Its ratio to raw is the ceiling for zfleet's.
  - `@router`: both processes are zenoh clients of a router in the bench process (what
    `zfleet run` deploys); `@p2p`: two peers, the passive one listening on 127.0.0.1.
  - `dds`: cyclonedds-python as its best user writes it: RELIABLE (max_blocking_time 10 s) +
    KEEP_ALL + VOLATILE (as Table 6), an IdlStruct with VehicleState's fields, the reader
    drained by a WaitSet + `take(N=256)` loop on its own thread (no per-sample Listener), the
    same message count as every other case; loopback only (`CYCLONEDDS_URI`: NetworkInterface
    127.0.0.1, AllowMulticast false, peer localhost).
  - `dds-octets`: the same entities on an `octet[320]` (+ length) carrying VehicleState's msgpack
    bytes (msgspec encode per write, decode per take: zfleet's typed work, with CDR reduced to
    one memcpy). The targets compare zfleet against the faster of the two DDS cases.
- **1b.** `zfleet run NAME --duration S --out TMP --no-report`, one scenario at a time;
  `realtime_factor` / `ticks_per_s` come from the world's metrics.json (run loop only),
  "whole run s" includes process start-up and shutdown.
- **1e.** `python -m bench.skeleton`: `zfleet run containment` against the same processes,
  message pattern and compute (zfleet's own Agent, Plant, DelayLine and Disturbances) on raw
  zenoh + msgspec with zfleet's pub/sub layer taken out, and against that skeleton with no
  compute; three interleaved rounds, medians. The ratio zfleet / skeleton is what zfleet's
  layer costs in this layout.
- **1d.** `timeit.repeat`, best of 5, encode and decode of the same message separately; every
  codec must round-trip to an equal VehicleState (json needs lists -> tuples and the ctor).
- **4.** `py-spy record --pid P --idle --threads --nonblocking --format raw` on the world and two
  agents (auv1 follower, uav1 leader) of
  `zfleet run containment`; each sample is put in a category by its leaf frame (waiting) or its
  deepest zfleet frame (`python -m bench.profile --parse FILE` re-aggregates a raw file).
  "% of busy" leaves out waiting and start-up. C-level time (msgspec, zenoh, numpy) is charged to
  the zfleet frame that called it.
- The machine is shared: compare ratios measured in the same run, not absolute numbers across
  runs. On 2 cores a cross-process wake-up costs ~30-35 us each way, whatever the framework.
"""


def write_md(
    path: Path, body: list[str], info: dict[str, str], command: str, elapsed: float, findings: str
) -> None:
    lines = [
        "# zfleet benchmarks",
        "",
        "Generated by `make bench` (`python -m bench`); re-run to refresh. "
        "Numbers are from one run on a shared machine: read the ratios.",
        "",
        f"- Date: {datetime.now().astimezone().strftime('%Y-%m-%d %H:%M %Z')}",
        f"- Command: `{command}` ({elapsed:.0f} s)",
    ]
    lines += [f"- {k}: {v}" for k, v in info.items()]
    lines += ["", *body, findings, NOTES]
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(lines).rstrip() + "\n")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench", description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="small counts, 2 s scenarios")
    ap.add_argument("--pings", type=int, default=2000, help="round trips per case")
    ap.add_argument("--msgs", type=int, default=20000, help="messages per throughput case")
    ap.add_argument("--subs", default="1,3", help="subscriber counts, e.g. 1,3")
    ap.add_argument("--duration", type=float, default=5.0, help="sim seconds per scenario")
    ap.add_argument("--profile-duration", type=float, default=10.0)
    ap.add_argument("--no-pubsub", action="store_true")
    ap.add_argument("--no-dds", action="store_true")
    ap.add_argument("--no-scenarios", action="store_true")
    ap.add_argument("--no-codec", action="store_true")
    ap.add_argument("--no-profile", action="store_true")
    ap.add_argument(
        "--no-skeleton",
        action="store_true",
        help="skip 1e, containment against the raw-zenoh skeleton",
    )
    ap.add_argument(
        "--scale",
        action="store_true",
        help="also run 1c, N agents K per process (bench/scale.py; minutes)",
    )
    ap.add_argument(
        "--scale-ns", default=",".join(map(str, scale_mod.NS)), help="fleet sizes of --scale"
    )
    ap.add_argument(
        "--out",
        type=Path,
        default=ROOT / "docs" / "BENCHMARKS.md",
        help="Markdown report (default docs/BENCHMARKS.md); '-' for none",
    )
    a = ap.parse_args(argv)
    if a.quick:
        a.pings, a.msgs, a.duration, a.profile_duration = 300, 5000, 2.0, 4.0
    subs = tuple(int(x) for x in a.subs.split(",") if x)
    command = "python -m bench " + shlex.join(argv if argv is not None else sys.argv[1:])
    info = machine()
    t_start = time.monotonic()
    print("zfleet bench: " + ", ".join(f"{k} {v}" for k, v in info.items()), flush=True)

    res: list[pubsub.Result] = []
    dds_reason = "skipped (--no-dds)" if a.no_dds else pubsub.dds_available()
    if dds_reason:
        info["cyclonedds"] += f" (DDS row unavailable: {dds_reason})"
    if not a.no_pubsub:
        print("1a. pub/sub (two processes per case) ...", flush=True)
        res = pubsub.run_all(
            a.pings, max(10, a.pings // 10), a.msgs, subs, with_dds=dds_reason is None
        )
    codecs: list[codec.CodecResult] = []
    if not a.no_codec:
        print("1d. codecs ...", flush=True)
        codecs = codec.run()
    scen: list[scenarios.ScenarioResult] = []
    if not a.no_scenarios:
        print(f"1b. scenarios ({a.duration:g} s sim each, lock-step) ...", flush=True)
        scen = scenarios.run(a.duration)
    skel: dict[str, float] = {}
    if not a.no_skeleton:
        print(
            f"1e/1f. containment vs the raw-zenoh skeleton, one process per agent and one "
            f"batched host ({a.duration:g} s sim, 3 rounds) ...",
            flush=True,
        )
        rtf = skeleton_mod.run(
            "containment",
            a.duration,
            3,
            log=lambda line: print(line, flush=True),
            cases=skeleton_mod.CASES + skeleton_mod.HOST_CASES,
        )
        skel = {c: statistics.median(v) for c, v in rtf.items() if v}
    scale: list[scale_mod.ScaleResult] = []
    if a.scale:
        print("1c. scale (swarm, K agents per process) ...", flush=True)
        scale = scale_mod.run(
            tuple(int(x) for x in a.scale_ns.split(",") if x), duration=min(a.duration, 4.0)
        )
    prof: prof_mod.Profile | None = None
    prof_rtf: float | None = None
    findings = ""
    if not a.no_profile:
        print(f"4. py-spy profile of containment ({a.profile_duration:g} s sim) ...", flush=True)
        try:
            prof, prof_rtf = prof_mod.profile("containment", a.profile_duration)
            findings = summarize(prof)
        except (RuntimeError, OSError) as exc:
            print(f"  profile skipped: {exc}")
            findings = f"Profile not run: {exc}\n"

    tg = targets({r.label: r for r in res}, scen, skel) + host_targets(skel, scale)
    print()
    print("\n".join(tables(res, subs, scen, codecs, tg, prof, prof_rtf, md=False, scale=scale)))
    if findings:
        print(findings)
    elapsed = time.monotonic() - t_start
    if str(a.out) != "-":
        write_md(
            a.out,
            tables(res, subs, scen, codecs, tg, prof, prof_rtf, md=True, scale=scale),
            info,
            command,
            elapsed,
            findings,
        )
        print(f"wrote {a.out} ({elapsed:.0f} s)")
    return 0


def summarize(prof: prof_mod.Profile) -> str:
    """Two sentences per process kind: how much is waiting, what dominates the busy time."""
    lines = ["### What dominates", ""]
    for kind in ("world", "agent"):
        if kind not in prof.samples:
            continue
        allc = prof.share(kind)
        wait = sum(p for c, p in allc if c.startswith("waiting"))
        busy = prof.share(kind, busy_only=True)[:3]
        top = ", ".join(f"{c} {p:.0f} %" for c, p in busy)
        lines.append(f"- **{kind}**: waiting {wait:.0f} % of its samples; of the busy time: {top}.")
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    raise SystemExit(main())
