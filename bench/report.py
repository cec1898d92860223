"""The report of ``python -m bench``: every target's verdict and every section of
docs/BENCHMARKS.md, generated from the results of one run (pure: starts no process, times
nothing; tests/test_bench_report.py feeds it synthetic results).

Every part of the run stores what it measured in :class:`Results` (or why it has nothing:
``Results.failed``); :func:`targets` turns that into issue 23.6's rows and issue 9's older ones,
each PASS, MISS or N/A with the reason; :func:`sections` into the document, numbered once when
rendered (:func:`render`), each section with the command that reproduces it.
"""

from __future__ import annotations

import re
import statistics
from collections.abc import Callable
from dataclasses import dataclass, field
from datetime import datetime

from . import codec, pubsub, scenarios
from . import profile as prof_mod
from . import scale as scale_mod
from .agent_tick import L1_TARGET_US
from .l1_rtf import TARGET as L1_RTF_TARGET

# the parts of one run (``python -m bench``), in the order it runs them
PUBSUB, CODEC, SCENARIOS, SKELETON, THREADS = "pubsub", "codec", "scenarios", "skeleton", "threads"
SCALE, STARTUP, AGENT_TICK, L1_RTF, PHYSICS = "scale", "startup", "agent_tick", "l1_rtf", "physics"
PYSPY = "pyspy"
PARTS = (PUBSUB, CODEC, SCENARIOS, SKELETON, THREADS, SCALE, STARTUP, AGENT_TICK, L1_RTF, PHYSICS)

# the per-thread CPU runs of the "where the CPU goes" section: layout -> (processes, skeleton?,
# one host?); zfleet's router is its launcher, the skeleton's runs inside its world
THREAD_RUNS: dict[str, tuple[tuple[str, ...], bool, bool]] = {
    "zfleet": (("world", prof_mod.ROUTER, "auv2", "uav1"), False, False),
    "skeleton": (("world", "auv2", "uav1"), True, False),
    "zfleet-host": (("world", prof_mod.ROUTER, prof_mod.HOST), False, True),
    "skeleton-host": (("world", prof_mod.HOST), True, True),
}

STARTUP_N = scale_mod.TARGET_N  # the start-up target: 500 agents, lock-step
REALTIME_N = 100  # ... and 100 agents at 50 Hz realtime


@dataclass
class Target:
    """One row of the targets table; ``value`` None is N/A and ``detail`` says why."""

    key: str  # stable name ("23.6 ..." for issue 23's rows), what the tests look for
    name: str
    value: float | None
    limit: float
    higher_is_better: bool
    detail: str
    unit: str = "x"  # how the measured value and the limit print ("x": a ratio)
    digits: int = 2  # decimals of the measured value (0 for counts)

    @property
    def measured(self) -> str:
        return _f(self.value, self.digits, self.unit)

    @property
    def verdict(self) -> str:
        if self.value is None:
            return "N/A"
        ok = self.value >= self.limit if self.higher_is_better else self.value <= self.limit
        return "PASS" if ok else "MISS"

    @property
    def limit_text(self) -> str:
        return (">= " if self.higher_is_better else "<= ") + f"{self.limit:g}{self.unit}"

    def line(self) -> str:
        return (
            f"{self.verdict:<4}  {self.name:<52} {self.measured:>9} (target {self.limit_text})"
            f"  {self.detail}"
        )


@dataclass
class Results:
    """What each part of one run measured; a part that produced nothing is None here and says
    why in ``failed`` (an error, or the flag that skipped it)."""

    commands: dict[str, str] = field(default_factory=dict)  # part -> command reproducing it
    failed: dict[str, str] = field(default_factory=dict)  # part -> why it has no result
    seconds: dict[str, float] = field(default_factory=dict)  # part -> wall seconds it took
    loads: dict[str, str] = field(default_factory=dict)  # part -> load average at its start
    pubsub: list[pubsub.Result] | None = None
    subs: tuple[int, ...] = (1,)
    msgs: int = 0  # messages per throughput case (every case the same)
    codecs: list[codec.CodecResult] | None = None
    scenarios: list[scenarios.ScenarioResult] | None = None
    skeleton: dict[str, list[float]] | None = None  # case -> real-time factor per round
    skeleton_errors: dict[str, str] = field(default_factory=dict)  # case -> last error
    # layout (THREAD_RUNS) -> process -> thread kind -> CPU ms per tick; errors per layout
    threads: dict[str, dict[str, dict[str, float]]] | None = None
    thread_errors: dict[str, str] = field(default_factory=dict)
    scale: list[scale_mod.ScaleResult] | None = None  # N = 100, lock-step and realtime
    startup: scale_mod.ScaleResult | None = None  # N = 500, lock-step, batched
    agent_tick: dict[str, list[float]] | None = None  # bench.agent_tick.measure
    l1_rtf: dict[str, list[float]] | None = None  # law -> real-time factor per round
    l1_cpu: dict[str, list[float]] = field(default_factory=dict)  # law -> CPU s per run
    physics: list[str] | None = None  # bench.physics's Markdown
    pyspy: tuple[prof_mod.Profile, float | None] | None = None

    def why(self, part: str) -> str:
        """Why ``part`` has no result (for an N/A)."""
        return self.failed.get(part, "not run")


@dataclass
class Section:
    title: str
    command: str  # what reproduces it ("" for prose)
    body: list[str]


# ---- helpers ------------------------------------------------------------------------------
def _f(x: float | None, nd: int = 1, suffix: str = "") -> str:
    return "-" if x is None else f"{x:,.{nd}f}{suffix}"


def _ratio(a: float | None, b: float | None) -> float | None:
    return a / b if a is not None and b else None


def medians(rtf: dict[str, list[float]] | None) -> dict[str, float]:
    return {c: statistics.median(v) for c, v in (rtf or {}).items() if v}


NUMERIC = re.compile(r"^[-+<>=\s]*[\d,.]+\s*(x|us|s|ms|%)?$|^-$")  # a cell to right-align


def _numeric(cells: list[str]) -> bool:
    return bool(cells) and all(NUMERIC.match(c) for c in cells)


def _table(head: list[str], rows: list[list[str]], md: bool) -> list[str]:
    if md:
        return [
            "| " + " | ".join(head) + " |",
            "|"
            + "|".join(
                "---:" if i and _numeric([r[i] for r in rows if r[i]]) else "---"
                for i in range(len(head))
            )
            + "|",
            *("| " + " | ".join(r) + " |" for r in rows),
            "",
        ]
    w = [max(len(str(x)) for x in col) for col in zip(head, *rows, strict=True)]

    def fmt(r: list[str]) -> str:
        return "  ".join(c.ljust(w[i]) if i == 0 else c.rjust(w[i]) for i, c in enumerate(r))

    return [fmt(head), *(fmt(r) for r in rows), ""]


# ---- targets ------------------------------------------------------------------------------
def _tput(r: Results, label: str) -> float | None:
    x = next((p for p in r.pubsub or [] if p.label == label and not p.error), None)
    return x.throughput.get(1) if x else None


def _p50(r: Results, label: str) -> float | None:
    x = next((p for p in r.pubsub or [] if p.label == label and not p.error), None)
    return x.p50_us if x else None


def _cmd(r: Results, part: str) -> str:
    """The command that reproduces ``part`` (what the run recorded, or the bench's own)."""
    return r.commands.get(part) or f"python -m bench --only {part}"


def _missing(r: Results, part: str, what: str, have: object) -> str:
    """The reason of an N/A: the part did not run / failed, or it ran without ``what``."""
    if have is None:
        return r.why(part)
    return f"{what}: not measured in this run"


def targets_23(r: Results) -> list[Target]:
    """Issue 23.6's rows, in the issue's order."""
    med = medians(r.skeleton)

    def skel_detail(a: str, b: str) -> str:
        if r.skeleton is None:
            return r.why(SKELETON)
        for c in (a, b):
            if c not in med:
                return f"{c}: " + r.skeleton_errors.get(c, "no successful run")
        n = len(r.skeleton[a])
        return f"medians of {n} interleaved rounds: {a} {med[a]:.2f}x, {b} {med[b]:.2f}x"

    def host_rtf(case: str) -> tuple[float | None, str]:
        if r.skeleton is None:
            return None, r.why(SKELETON)
        if case not in med:
            return None, f"{case}: " + r.skeleton_errors.get(case, "no successful run")
        return med[case], f"median of {len(r.skeleton[case])} rounds (all 9 agents in one process)"

    out = [
        Target(
            "23.6 skeleton",
            "containment lock-step, one process per agent / same-layout skeleton",
            _ratio(med.get("zfleet"), med.get("skeleton")),
            0.9,
            True,
            skel_detail("zfleet", "skeleton"),
        )
    ]
    for topo, suffix in (("router", ""), ("p2p", "-p2p")):
        v, d = host_rtf(f"zfleet-host{suffix}")
        out.append(
            Target(
                f"23.6 host rtf {topo}",
                f"one host, batched: containment real-time factor ({topo})",
                v,
                8.0,
                True,
                d,
            )
        )
    for topo, suffix in (("router", ""), ("p2p", "-p2p")):
        a, b = f"zfleet-host{suffix}", f"skeleton-host{suffix}"
        out.append(
            Target(
                f"23.6 host skeleton {topo}",
                f"one host, batched / its skeleton ({topo})",
                _ratio(med.get(a), med.get(b)),
                0.7,
                True,
                skel_detail(a, b),
            )
        )
    rt = next(
        (
            s
            for s in r.scale or []
            if s.n == REALTIME_N and s.mode == "realtime" and not s.skipped and s.ticks
        ),
        None,
    )
    why_rt = _missing(r, SCALE, f"N={REALTIME_N} realtime", r.scale)
    if r.scale is not None and rt is None:
        bad = next((s for s in r.scale if s.n == REALTIME_N and s.mode == "realtime"), None)
        why_rt = f"N={REALTIME_N} realtime: {(bad.error or bad.skipped) if bad else 'not run'}"
    for key, name, attr in (
        ("late", "late commands", "late"),
        ("overrun", "overrun ticks", "overruns"),
    ):
        v = None if rt is None else float(getattr(rt, attr) or 0)
        out.append(
            Target(
                f"23.6 realtime {key}",
                f"{REALTIME_N} agents at 50 Hz realtime, batched hosts: {name}",
                v,
                0.0,
                False,
                f"of {(rt.ticks or 0) * (rt.n if key == 'late' else 1):,}; K = {rt.k}, "
                f"{rt.processes} hosts, rtf {_f(rt.realtime_factor, 2, 'x')}"
                if rt
                else why_rt,
                unit="",
                digits=0,
            )
        )
    st = r.startup
    out.append(
        Target(
            "23.6 startup",
            f"{STARTUP_N} agents lock-step start-up (launch to the world's first tick)",
            st.startup_s if st else None,
            10.0,
            False,
            f"K = {st.k}, batched hosts, whole run {_f(st.wall_s)} s"
            + (f" ({st.error})" if st.error else "")
            if st and st.startup_s is not None
            else (st.error or "no start-up mark")
            if st
            else r.why(STARTUP),
            unit=" s",
        )
    )
    dds = pubsub.best_dds({p.label: p for p in r.pubsub or []})
    dds_t = dds.throughput.get(1) if dds else None
    for topo in ("p2p", "router"):
        z = _tput(r, f"zfleet@{topo}")
        if r.pubsub is None:
            why = r.why(PUBSUB)
        elif dds is None:
            why = next(
                (f"{p.label}: {p.error}" for p in r.pubsub if p.label in pubsub.DDS_CASES),
                "no DDS case ran (cyclonedds unavailable or --no-dds)",
            )
        elif z is None:
            why = f"zfleet@{topo}: not measured"
        else:
            why = (
                f"zfleet@{topo} {z:,.0f} msg/s, best DDS case {dds.label} {dds_t:,.0f} msg/s, "
                f"{r.msgs:,} messages each"
            )
        out.append(
            Target(
                f"23.6 dds {topo}",
                f"typed throughput ({topo}) / best DDS case",
                _ratio(z, dds_t),
                3.0,
                True,
                why,
            )
        )
    l1 = {
        m: r.agent_tick[f"Cascade.command L1+{m}"][0]
        for m in ("quadrotor", "mares")
        if r.agent_tick and f"Cascade.command L1+{m}" in r.agent_tick
    }
    for m in ("quadrotor", "mares"):
        pd = (r.agent_tick or {}).get(f"Cascade.command PD+{m}")
        out.append(
            Target(
                f"23.6 l1 step {m}",
                f"L1 step: Cascade.command with L1 + {m}, CPU per call",
                l1.get(m),
                L1_TARGET_US,
                False,
                (f"PD + {m} {pd[0]:.1f} us in the same run" if pd else "in process, best window")
                if m in l1
                else _missing(r, AGENT_TICK, f"L1+{m}", r.agent_tick),
                unit=" us",
            )
        )
    lm = medians(r.l1_rtf)
    out.append(
        Target(
            "23.6 l1 rtf",
            "L1 / baseline containment real-time factor",
            _ratio(lm.get("l1"), lm.get("baseline")),
            L1_RTF_TARGET,
            True,
            f"medians of {len(r.l1_rtf['l1'])} alternating lock-step runs each: l1 "
            f"{lm['l1']:.2f}x, baseline {lm['baseline']:.2f}x"
            if r.l1_rtf and "l1" in lm and "baseline" in lm
            else _missing(r, L1_RTF, "both laws", r.l1_rtf),
        )
    )
    return out


def targets_9(r: Results) -> list[Target]:
    """Issue 9's older rows (pub/sub against raw zenoh, containment's real-time factor)."""

    def floor(topology: str) -> str:
        v = _ratio(_tput(r, f"decode@{topology}"), _tput(r, f"raw@{topology}"))
        return "" if v is None else f"; raw + msgspec encode/decode by hand: {v:.2f}x"

    why = r.why(PUBSUB) if r.pubsub is None else ""
    cont = next((s for s in r.scenarios or [] if s.name == "containment"), None)
    out = []
    for topo, what in (("router", "clients of one router (as deployed)"), ("p2p", "peers")):
        out.append(
            Target(
                f"9 throughput {topo}",
                f"typed throughput / raw zenoh ({topo})",
                _ratio(_tput(r, f"zfleet@{topo}"), _tput(r, f"raw@{topo}")),
                0.8,
                True,
                why or f"1 subscriber, {what}" + floor(topo),
            )
        )
    for topo in ("router", "p2p"):
        out.append(
            Target(
                f"9 latency {topo}",
                f"typed p50 latency / raw zenoh ({topo})",
                _ratio(_p50(r, f"zfleet@{topo}"), _p50(r, f"raw@{topo}")),
                1.25,
                False,
                why or "RTT/2",
            )
        )
    out.append(
        Target(
            "9 containment rtf",
            "containment lock-step real-time factor",
            cont.realtime_factor if cont else None,
            5.0,
            True,
            (f"{cont.ticks} ticks, 9 vehicles" if cont.ticks else cont.error or "no metrics")
            if cont
            else r.why(SCENARIOS),
        )
    )
    return out


def targets(r: Results) -> list[Target]:
    return targets_23(r) + targets_9(r)


# ---- sections -----------------------------------------------------------------------------
def _not_run(r: Results, part: str) -> list[str]:
    return [f"Not measured in this run: {r.why(part)}.", ""]


def sec_targets(r: Results, tg: list[Target], md: bool) -> Section:
    rows = [
        [t.verdict, t.name, t.measured, t.limit_text, t.detail]
        for t in tg
        if t.key.startswith("23.6")
    ]
    old = [
        [t.verdict, t.name, t.measured, t.limit_text, t.detail]
        for t in tg
        if not t.key.startswith("23.6")
    ]
    head = ["verdict", "target", "measured", "limit", "note"]
    body = ["Issue 23.6, measured side by side in this run:", ""]
    if md:
        body += _table(head, rows, md)
    else:
        body += [t.line() for t in tg if t.key.startswith("23.6")] + [""]
    body += ["Issue 9's targets (pub/sub against raw zenoh, the scenario's own speed):", ""]
    if md:
        body += _table(head, old, md)
    else:
        body += [t.line() for t in tg if not t.key.startswith("23.6")] + [""]
    return Section("Targets", r.commands.get("all", "python -m bench"), body)


def sec_pubsub(r: Results, md: bool) -> Section:
    cmd = _cmd(r, PUBSUB)
    title = "Two-process pub/sub: one-way latency (RTT/2) and throughput"
    if r.pubsub is None:
        return Section(title, cmd, _not_run(r, PUBSUB))
    res, subs = r.pubsub, r.subs
    by = {x.label: x for x in res}
    base = {f"{b}@{t}": f"raw@{t}" for b in ("zfleet", "decode") for t in ("router", "p2p")}
    rows = []
    for x in res:
        raw = by.get(base.get(x.label, ""))
        row = [
            x.label + (f" (error: {x.error[:60]})" if x.error else ""),
            _f(x.p50_us),
            _f(x.p99_us),
            _f(x.mean_us),
            _f(_ratio(x.p50_us, raw.p50_us) if raw else None, 2, "x"),
        ]
        for n in subs:
            row += [_f(x.throughput.get(n), 0), _f(x.send_rate.get(n), 0)]
        rows.append(row)
    head = ["case", "p50 us", "p99 us", "mean us", "p50 / raw"]
    for n in subs:
        head += [f"msgs/s {n} sub", f"writer msgs/s {n} sub"]
    body = _table(head, rows, md)
    lost = {x.label: x.lost for x in res if any(x.lost.values())}
    body += [
        f"Every throughput case sent the same {r.msgs:,} messages per subscriber count"
        + (f"; lost (RELIABLE + KEEP_ALL must lose none): {lost}." if lost else "; none was lost."),
        "",
    ]
    dds = pubsub.best_dds(by)
    body += [
        (
            f"Best DDS case of this run: `{dds.label}` ({dds.throughput[1]:,.0f} msg/s, 1 "
            "subscriber), beside "
            + ", ".join(
                f"`{c}` {_f(by[c].throughput.get(1), 0)}"
                for c in pubsub.DDS_CASES
                if c in by and c != dds.label
            )
            + "; the targets compare zfleet against it."
        )
        if dds
        else "No DDS case ran: "
        + (
            "; ".join(f"{x.label}: {x.error}" for x in res if x.label in pubsub.DDS_CASES)
            or "cyclonedds unavailable or --no-dds"
        )
        + ".",
        "",
    ]

    def t(label: str, n: int) -> float | None:
        x = by.get(label)
        return x.throughput.get(n) if x and not x.error else None

    rrows = []
    for n in subs:
        d = max((t(c, n) for c in pubsub.DDS_CASES if t(c, n)), default=None, key=lambda v: v or 0)
        rrows.append(
            [
                f"{n} subscriber(s)",
                _f(_ratio(t("zfleet@router", n), t("raw@router", n)), 2, "x"),
                _f(_ratio(t("zfleet@p2p", n), t("raw@p2p", n)), 2, "x"),
                _f(_ratio(t("zfleet@p2p", n), d), 2, "x"),
                _f(_ratio(t("zfleet@router", n), d), 2, "x"),
            ]
        )
    body += _table(
        [
            "throughput ratio",
            "zfleet/raw router",
            "zfleet/raw p2p",
            "zfleet p2p/best dds",
            "zfleet router/best dds",
        ],
        rrows,
        md,
    )
    return Section(title, cmd, body)


def sec_codec(r: Results, md: bool) -> Section:
    title = "Codec: encode + decode of one VehicleState (best of 5 x 20k, typed back)"
    cmd = _cmd(r, CODEC)
    if not r.codecs:
        return Section(title, cmd, _not_run(r, CODEC))
    ref = r.codecs[0].total_us
    rows = [
        [
            c.name,
            _f(c.encode_us, 2),
            _f(c.decode_us, 2),
            _f(c.total_us, 2),
            f"{c.total_us / ref:.1f}x",
            str(c.size),
        ]
        for c in r.codecs
    ]
    head = ["codec", "encode us", "decode us", "total us", "vs msgspec", "bytes"]
    return Section(title, cmd, _table(head, rows, md))


def sec_scenarios(r: Results, md: bool) -> Section:
    title = "Lock-step scenarios"
    cmd = _cmd(r, SCENARIOS)
    if r.scenarios is None:
        return Section(title, cmd, _not_run(r, SCENARIOS))
    head = ["scenario", "vehicles", "ticks", "wall s", "ticks/s", "real-time factor"]
    head += ["late cmds", "whole run s"]
    rows = [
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
        for s in r.scenarios
    ]
    return Section(title, cmd, _table(head, rows, md))


SKELETON_WHAT = {
    "zfleet": "`zfleet run containment`, one process per agent, router",
    "zfleet-p2p": "the same, `--data-path p2p`",
    "skeleton": "raw zenoh + msgspec, same layout, same compute",
    "skeleton-zero": "the skeleton with no compute (the layout's ceiling)",
    "zfleet-host": "`--agents-per-process 64 --share-session` (one batched host), router",
    "zfleet-host-p2p": "the same, `--data-path p2p`",
    "skeleton-host": "raw zenoh, one host, zfleet's `Batcher` on a `RawNode`, router",
    "skeleton-host-p2p": "the same, peers",
}


def sec_skeleton(r: Results, md: bool) -> Section:
    title = "Containment against its skeleton: one process per agent, one batched host"
    cmd = _cmd(r, SKELETON)
    if r.skeleton is None:
        return Section(title, cmd, _not_run(r, SKELETON))
    med = medians(r.skeleton)
    rounds = max((len(v) for v in r.skeleton.values()), default=0)
    rows = []
    for case, v in r.skeleton.items():
        err = r.skeleton_errors.get(case)
        rows.append(
            [
                case,
                SKELETON_WHAT.get(case, ""),
                ", ".join(f"{x:.2f}" for x in v) + (f" (error: {err[:50]})" if err else ""),
                _f(med.get(case), 2, "x"),
            ]
        )
    body = [
        f"Containment, 9 vehicles, the scenario's law, lock-step; {rounds} interleaved rounds "
        "of every case, real-time factors (sim time / wall time of the ticking loop).",
        "",
    ]
    body += _table(["case", "what runs", "rtf per round", "median"], rows, md)
    pairs = (
        ("zfleet", "skeleton", "zfleet's layer in the paper's layout"),
        ("skeleton", "skeleton-zero", "the skeleton's compute"),
        ("zfleet-p2p", "zfleet", "the router off the path, one process per agent"),
        ("zfleet-host", "zfleet", "one batched host against one process per agent"),
        ("zfleet-host", "skeleton-host", "zfleet's layer, one host, router"),
        ("zfleet-host-p2p", "skeleton-host-p2p", "zfleet's layer, one host, p2p"),
        ("zfleet-host-p2p", "zfleet-host", "the router off the path, one host"),
    )
    body += [
        f"- {a} / {b}: **{med[a] / med[b]:.2f}x** ({what})"
        for a, b, what in pairs
        if a in med and b in med
    ]
    return Section(title, cmd, [*body, ""])


def sec_threads(r: Results, md: bool) -> Section:
    title = "Where the CPU goes: per-thread CPU per tick, zfleet against the skeleton"
    cmd = _cmd(r, THREADS)
    if r.threads is None:
        return Section(title, cmd, _not_run(r, THREADS))
    body = [
        "CPU ms per tick of each thread kind, from `/proc/<pid>/task/*/stat` (utime + stime) "
        "between the world's progress lines of the running loop (start-up and shutdown left "
        "out), over the ticks between them. `rx-N`, `tx-N`, `app-N`, `acc-N` are Zenoh's runtime "
        "threads, `python` every thread Python started. The skeleton's router runs in its world "
        "process (its `tx`/`acc` threads), zfleet's in the launcher.",
        "",
    ]

    def cell(layout: str, proc: str) -> tuple[str, str, float | None]:
        kinds = (r.threads or {}).get(layout, {}).get(proc)
        if kinds is None:
            err = r.thread_errors.get(layout)
            return ("-" if not err else "error"), "", None
        total = sum(kinds.values())
        top = sorted(kinds.items(), key=lambda kv: -kv[1])
        return (
            f"{total:.2f}",
            ", ".join(f"{k} {v:.2f}" for k, v in top if v >= 0.005),
            total,
        )

    for zl, sl, what in (
        ("zfleet", "skeleton", "one process per agent"),
        ("zfleet-host", "skeleton-host", "one batched host"),
    ):
        rows: list[list[str]] = []
        tz: float | None = 0.0
        ts: float | None = 0.0
        for p in THREAD_RUNS[zl][0]:
            z, zby, zv = cell(zl, p)
            s, sby, sv = cell(sl, p)
            if p == prof_mod.ROUTER:  # the skeleton's share is in its world's row
                s, sby, sv = "(in the world's)", "", 0.0
            # a total only over what both runs measured (an errored run: no total)
            tz = None if tz is None or zv is None else tz + zv
            ts = None if ts is None or sv is None else ts + sv
            ok = zv is not None and sv is not None and p != prof_mod.ROUTER
            diff = _f(zv - sv, 2) if ok and zv is not None and sv is not None else "-"
            name = {prof_mod.ROUTER: "router (zfleet: the launcher)"}.get(p, p)
            rows.append([name, z, s, diff, zby, sby])
        excess = tz - ts if tz is not None and ts is not None else None
        rows.append(["all measured", _f(tz, 2), _f(ts, 2), _f(excess, 2), "", ""])
        errs = [f"{x}: {r.thread_errors[x]}" for x in (zl, sl) if x in r.thread_errors]
        body += [f"**{what}**" + (f" (errors: {'; '.join(errs)})" if errs else ""), ""]
        body += _table(
            [
                "process",
                "zfleet ms/tick",
                "skeleton ms/tick",
                "zfleet - skeleton",
                "zfleet by thread",
                "skeleton by thread",
            ],
            rows,
            md,
        )
        body += _where(r, zl, sl)
    return Section(title, cmd, body)


def _where(r: Results, zl: str, sl: str) -> list[str]:
    """Per process, zfleet's excess over the skeleton, largest first; and for one process per
    agent the fleet's estimate (containment: 4 leaders like uav1, 5 followers like auv2)."""
    z, s = (r.threads or {}).get(zl), (r.threads or {}).get(sl)
    if not z or not s:
        return []
    tot = {k: {p: sum(v.values()) for p, v in d.items()} for k, d in ((zl, z), (sl, s))}
    diffs = sorted(((tot[zl][p] - tot[sl][p], p) for p in tot[zl] if p in tot[sl]), reverse=True)
    excess = ", ".join(
        f"{p} {d:+.2f} ms ({tot[zl][p] / tot[sl][p]:.1f}x)" for d, p in diffs if tot[sl][p]
    )
    router = tot[zl].get(prof_mod.ROUTER)
    out = [
        f"zfleet's excess per process: {excess}"
        + (f"; its router {router:.2f} ms in the launcher" if router is not None else "")
        + ". zfleet's agents serve the tick on Zenoh's `rx` thread (their subscriptions' "
        "callbacks), the skeleton's on their own Python thread: compare a process's total, "
        "not its `rx` and `python` columns one by one.",
        "",
    ]
    if all(v in tot[zl] and v in tot[sl] for v in ("uav1", "auv2")):
        fleet = {k: sum(t.values()) + 3 * t["uav1"] + 4 * t["auv2"] for k, t in tot.items()}
        out += [
            f"Whole fleet, estimated as world + router + 4 x uav1 + 5 x auv2: zfleet "
            f"{fleet[zl]:.1f} ms, skeleton {fleet[sl]:.1f} ms of CPU per tick "
            f"({fleet[zl] / fleet[sl]:.2f}x).",
            "",
        ]
    return out


def sec_scale(r: Results, md: bool) -> Section:
    title = f"Large fleets: {REALTIME_N} agents at 50 Hz, {STARTUP_N} agents' start-up"
    cmd = f"{_cmd(r, SCALE)}; {_cmd(r, STARTUP)}"
    runs = [*(r.scale or []), *([r.startup] if r.startup else [])]
    body: list[str] = []
    if not runs:
        return Section(title, cmd, [*_not_run(r, SCALE), *_not_run(r, STARTUP)])
    body += [
        "`swarm` (4 leaders, N - 4 followers, k-nearest graph), K agents per process, hosts "
        "batched (but in the `--no-batch` row) and sharing one session; CPU per agent-tick is "
        "every process of the run after the world's first tick, over N x ticks.",
        "",
    ]
    body += _table(scale_mod.HEAD, scale_mod.rows(runs), md)
    for part, have in ((SCALE, r.scale), (STARTUP, r.startup)):
        if have is None:
            body += [f"- {part}: not measured ({r.why(part)})"]
    rt = next((s for s in r.scale or [] if s.mode == "realtime" and s.cpu_us_per_agent_tick), None)
    if rt is not None and rt.cpu_us_per_agent_tick:
        need = rt.n / scale_mod.DT * rt.cpu_us_per_agent_tick * 1e-6
        body += [
            f"- At {rt.cpu_us_per_agent_tick:,.0f} us of CPU per agent-tick, {rt.n} agents at "
            f"{1 / scale_mod.DT:g} Hz need {need:.1f} cores in real time."
        ]
    return Section(title, cmd, [*body, ""])


def sec_agent_tick(r: Results, md: bool) -> Section:
    title = "The agent's tick and the L1 step (CPU per call, in process)"
    cmd = _cmd(r, AGENT_TICK)
    if r.agent_tick is None:
        return Section(title, cmd, _not_run(r, AGENT_TICK))
    body = [
        "CPU microseconds per call (`time.thread_time`, so preemption does not count), best of "
        "alternating windows. `tick / containment ...`: the pure tick, `Agent.step` the node "
        "around it on a fake node (no Zenoh), `node` their difference; `host: ...`: CPU per "
        "agent-tick of every batched host of a scenario in one process (the Batcher and its "
        "agents on an in-process bus, no Zenoh; `caches evicted`: 16 MB written before each "
        "tick, as the world and the router do between two ticks of a real host).",
        "",
    ]
    rows = []
    for name, us in r.agent_tick.items():
        if name.startswith("containment") and len(us) == 2:
            rows.append([f"tick / {name}", f"{us[0]:.1f}", f"{us[1]:.1f}", f"{us[1] - us[0]:.1f}"])
        elif name.startswith("containment"):
            rows.append([name, "-", f"{us[-1]:.1f}", "-"])
        else:
            rows.append([name, f"{us[0]:.1f}", "", ""])
    body += _table(["case", "us", "Agent.step us", "node us"], rows, md)
    return Section(title, cmd, body)


def sec_l1_rtf(r: Results, md: bool) -> Section:
    title = "L1 against the baseline law: containment real-time factor"
    cmd = _cmd(r, L1_RTF)
    if not r.l1_rtf:
        return Section(title, cmd, _not_run(r, L1_RTF))
    med = medians(r.l1_rtf)
    rows = [
        [
            law,
            ", ".join(f"{x:.2f}" for x in v),
            _f(med.get(law), 2, "x"),
            ", ".join(f"{x:.1f}" for x in r.l1_cpu.get(law, [])) or "-",
        ]
        for law, v in r.l1_rtf.items()
    ]
    body = [
        "`zfleet run containment --controller LAW --mode lockstep`, the laws alternating "
        "(baseline first in odd rounds, L1 first in even ones): the real-time factor of each "
        "run, and its CPU seconds, every process of the run, start-up included "
        "(`getrusage(RUSAGE_CHILDREN)`; it moves less with the machine's load).",
        "",
        *_table(["law", "rtf per run", "median", "CPU s per run"], rows, md),
    ]
    if "l1" in med and "baseline" in med:
        body += [f"L1 / baseline: **{med['l1'] / med['baseline']:.2f}x**.", ""]
    return Section(title, cmd, body)


def sec_physics(r: Results, md: bool) -> Section:
    title = "Physics and controller cost"
    cmd = _cmd(r, PHYSICS)
    if r.physics is None:
        return Section(title, cmd, _not_run(r, PHYSICS))
    # bench.physics titles its tables with "## ": subsections here, so numbering stays ours
    body = [("###" + line[2:]) if line.startswith("## ") else line for line in r.physics]
    if not md:
        body = [line.replace("### ", "-- ") for line in body]
    return Section(title, cmd, [*body, ""])


def sec_pyspy(r: Results, md: bool) -> Section:
    title = "py-spy profile of a lock-step containment run"
    cmd = _cmd(r, PYSPY)
    assert r.pyspy is not None
    prof, rtf = r.pyspy
    body = [
        f"Real-time factor under py-spy: {_f(rtf, 2, 'x')}. On a loaded machine py-spy counts a "
        "thread that waits for a core as busy: the per-thread CPU above is the measure.",
        "",
    ]
    for kind in ("world", "agent"):
        if kind not in prof.samples:
            continue
        busy = dict(prof.share(kind, busy_only=True))
        n = prof.processes.get(kind, 0)
        body += _table(
            [f"{kind} ({n} proc.) category", "% of samples", "% of busy"],
            [
                [cat, f"{pct:.1f}", "-" if cat not in busy else f"{busy[cat]:.1f}"]
                for cat, pct in prof.share(kind)[:14]
            ],
            md,
        )
    return Section(title, cmd, body)


METHOD = """\
- **Pub/sub.** Every case runs in fresh processes (`python -m bench.peer ROLE BACKEND CFG`).
  *Latency*: a pinger sends one VehicleState, an echo process returns it, the pinger waits for
  the reply (callback sets an Event, the main thread wakes: the same hand-off agents use) and
  records the round trip with `perf_counter_ns`; one-way = RTT/2, after a handshake and 10 %
  warm-up. *Throughput*: one source sends N messages back to back (N the same for every case,
  DDS included), each sink counts; msgs/s = N / (last delivery - first send), both on
  CLOCK_MONOTONIC (system-wide). "writer msgs/s" is the sender's own loop rate (back-pressure
  from a slow reader shows as writer ~= delivered). Each throughput case runs twice in fresh
  processes and the faster round is kept (a lone slow round once decided a ratio).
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
  - `dds` and `dds-octets`: cyclonedds-python configured as its best user would for this
    test, and as zfleet is: QoS RELIABLE (max_blocking_time 10 s) + KEEP_ALL + VOLATILE on
    writer and reader (Table 6's profile, so a slow reader throttles the writer instead of
    losing samples); the reader drained by a `WaitSet` on a `ReadCondition` and a `take(N=256)`
    loop on its own thread (no per-sample Listener callback, which costs a Python call and a
    GIL hand-off per sample); one participant per process; loopback only (`CYCLONEDDS_URI`:
    NetworkInterface 127.0.0.1, AllowMulticast false, unicast discovery of localhost), so
    discovery and transport stay on the loopback interface as zenoh's do. `dds` is an
    `IdlStruct` with VehicleState's fields (CDR of strings, arrays and a sequence in
    cyclonedds-python); `dds-octets` a fixed `octet[320]` (+ length) carrying VehicleState's
    msgpack bytes (msgspec encode per write, decode per take: zfleet's typed work, with CDR
    reduced to one copy of a fixed array). The targets compare zfleet against the faster of the
    two in the same run. Cyclone's write batching (`Internal/WriteBatch`) stays off: it needs
    `dds_write_flush` to send a last partial batch, which cyclonedds-python does not expose.
- **Lock-step scenarios.** `zfleet run NAME --duration S --out TMP --no-report`, one scenario at
  a time; `realtime_factor` / `ticks_per_s` come from the world's metrics.json (run loop only),
  "whole run s" includes process start-up and shutdown.
- **Skeleton.** `python -m bench.skeleton --hosts`: `zfleet run containment` against the same
  processes, message pattern and compute (zfleet's own Agent, Plant, DelayLine and
  Disturbances) on raw zenoh + msgspec with zfleet's pub/sub layer, QoS, recording and
  diagnostics taken out, and against that skeleton with no compute; the one-host cases run
  zfleet's own `Batcher` on the skeleton's raw node. Every case once per round, rounds
  interleaved, medians: the ratio zfleet / skeleton is what zfleet's layer costs in a layout.
- **Per-thread CPU.** `python -m bench.profile containment --threads ...`: the kernel's
  per-thread accounting, not samples: py-spy's "on-CPU" samples count a thread that is
  runnable but waiting for a core, which on a loaded 2-core machine inflates every thread that
  wakes often.
- **Large fleets.** `bench/scale.py`: the realtime row's late commands and overrun ticks come
  from the world's metrics; start-up is launch to the world's "all N agents up" line.
- **Agent tick.** `bench/agent_tick.py`: the live `zfleet.agents` code, CPU time of the calling
  thread, best of alternating windows; `Cascade.command` with the delay line full (L1: the
  realised-input path runs every tick).
- **Codec.** `timeit.repeat`, best of 5, encode and decode of the same message separately;
  every codec must round-trip to an equal VehicleState.
- The machine is shared: compare ratios measured in the same run, not absolute numbers across
  runs; the header gives each part's wall time and the load average at its start.
"""


def sections(r: Results, md: bool = True) -> list[Section]:
    """Every section of the report, targets first (Markdown) or last (terminal)."""
    tg = sec_targets(r, targets(r), md)
    body = [
        sec_pubsub(r, md),
        sec_codec(r, md),
        sec_scenarios(r, md),
        sec_skeleton(r, md),
        sec_threads(r, md),
        sec_scale(r, md),
        sec_agent_tick(r, md),
        sec_l1_rtf(r, md),
        sec_physics(r, md),
    ]
    if r.pyspy is not None:
        body.append(sec_pyspy(r, md))
    if not md:
        return [*body, tg]
    return [tg, *body, Section("Method", "", METHOD.splitlines())]


def render(secs: list[Section], md: bool = True) -> list[str]:
    """The sections numbered 1, 2, ... in order, each with its command."""
    out: list[str] = []
    for i, s in enumerate(secs, 1):
        out += [f"## {i}. {s.title}" if md else f"== {i}. {s.title}", ""]
        if s.command:
            out += [f"Command: `{s.command}`" if md else f"command: {s.command}", ""]
        out += s.body
        if out[-1] != "":
            out.append("")
    return out


def document(
    r: Results,
    info: dict[str, str],
    command: str,
    elapsed: float,
    now: Callable[[], datetime] = lambda: datetime.now().astimezone(),
) -> str:
    """docs/BENCHMARKS.md, whole."""
    lines = [
        "# zfleet benchmarks",
        "",
        "Generated by `make bench` (`python -m bench`) from one run, every section of it: "
        "re-run to refresh, do not edit by hand. Numbers are from a shared machine: read the "
        "ratios, measured in the same run.",
        "",
        f"- Date: {now().strftime('%Y-%m-%d %H:%M %Z')}",
        f"- Command: `{command}` ({elapsed:.0f} s)",
        *(f"- {k}: {v}" for k, v in info.items()),
        "- Parts (wall seconds; load average at the part's start): "
        + ", ".join(
            f"{p} {r.seconds[p]:.0f} s ({r.loads.get(p, '?')})" for p in PARTS if p in r.seconds
        ),
        "",
        *render(sections(r, md=True), md=True),
    ]
    return "\n".join(lines).rstrip() + "\n"
