"""The conformance cases, each written once against :class:`driver.Driver`.

Names and setups follow the OMG DDS-RTPS interoperability suite (``omg-dds/dds-rtps``,
``test_suite.py``): ``Test_<Policy>_<n>`` there, ``<Policy>_<n>`` here. Times are scaled where
the suite waits seconds (Deadline: 1/10; Lifespan_2/3/6/7: 1/2), which the case says. Cases
the suite does not have are named for what they test (``Durability_KeepAll_LateJoiner``, ...)
and the congestion cases of issue 19 (``SlowReader_*``, ``FrozenReader``, ``TokenFlap``).
Suite cases that need what zfleet does not have (TRANSIENT / PERSISTENT durability, data
representation, partitions, content filters) are listed in :data:`NOT_APPLICABLE`.

A case returns an :class:`Outcome`: ``ok`` (the case's check passed), a short ``verdict``
compared across implementations, and ``detail`` with the numbers.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from typing import Any, NamedTuple

from zfleet.middleware.dds.qos import (
    CONTROL,
    Durability,
    History,
    Liveliness,
    Ownership,
    QoSProfile,
    Reliability,
)

from .driver import Driver, Peer

R = QoSProfile(reliability=Reliability.RELIABLE, history=History.KEEP_ALL)
BE = QoSProfile(reliability=Reliability.BEST_EFFORT, history=History.KEEP_ALL)
# The slow-reader case's size in the suite; bench/conformance_slow.py runs 100k.
SLOW_N = int(os.environ.get("ZFLEET_CONF_SLOW_N", "5000"))


class Outcome(NamedTuple):
    ok: bool
    verdict: str
    detail: str


class Case(NamedTuple):
    name: str
    title: str
    run: Callable[[Driver], Outcome]


CASES: dict[str, Case] = {}


def case(
    name: str, title: str
) -> Callable[[Callable[[Driver], Outcome]], Callable[[Driver], Outcome]]:
    def deco(fn: Callable[[Driver], Outcome]) -> Callable[[Driver], Outcome]:
        CASES[name] = Case(name, title, fn)
        return fn

    return deco


# ---- helpers ----------------------------------------------------------------------------------
def _exchange(
    drv: Driver, wq: QoSProfile, rq: QoSProfile, n: int = 20, period: float = 0.02, **wcfg: Any
) -> tuple[dict[str, Any], dict[str, Any]]:
    """One writer of ``n`` samples, one reader; both results."""
    r = drv.reader(rq)
    w = drv.writer(wq, count=n, period=period, **wcfg)
    drv.ready()
    w.send("go")
    w.expect("written", 30.0)
    r.drain(n, 5.0, idle=1.0)
    return r.result(), w.result()


def _communicates(drv: Driver, wq: QoSProfile, rq: QoSProfile) -> Outcome:
    res, wres = _exchange(drv, wq, rq)
    ok = res["count"] > 0 and not res["events"].get("incompatible_qos")
    return Outcome(
        ok, "communicates" if res["count"] else "no data", f"{res['count']}/{wres['sent']} received"
    )


def _incompatible(drv: Driver, wq: QoSProfile, rq: QoSProfile) -> Outcome:
    res, wres = _exchange(drv, wq, rq, n=10)
    r_inc = res["events"].get("incompatible_qos", 0)
    w_inc = wres["events"].get("incompatible_qos", 0)
    ok = res["count"] == 0 and r_inc > 0 and w_inc > 0
    verdict = "incompatible" if res["count"] == 0 else "communicates"
    return Outcome(
        ok, verdict, f"{res['count']} received; incompatible_qos reader {r_inc}, writer {w_inc}"
    )


def _sequence(res: dict[str, Any], writer: int = 0, color: str = "BLUE") -> list[int]:
    return [n for c, w, n in res["samples"] or [] if w == writer and c == color]


# ---- reliability ------------------------------------------------------------------------------
@case("Reliability_0", "BEST_EFFORT writer and reader: no out-of-order or duplicate samples")
def reliability_0(drv: Driver) -> Outcome:
    res, wres = _exchange(drv, BE, BE, n=100, period=0.005)
    per = res["per"].get("0/BLUE")
    ok = per is not None and per["increasing"]
    return Outcome(
        ok,
        "increasing" if ok else "not increasing",
        f"{res['count']}/{wres['sent']} received, increasing",
    )


@case("Reliability_1", "BEST_EFFORT writer, RELIABLE reader: incompatible")
def reliability_1(drv: Driver) -> Outcome:
    return _incompatible(drv, BE, R)


@case("Reliability_2", "RELIABLE writer, BEST_EFFORT reader: communicate")
def reliability_2(drv: Driver) -> Outcome:
    return _communicates(drv, R, BE)


@case("Reliability_3", "RELIABLE writer and reader: communicate")
def reliability_3(drv: Driver) -> Outcome:
    return _communicates(drv, R, R)


@case("Reliability_4", "RELIABLE KEEP_ALL: every sample, in order, no duplicates")
def reliability_4(drv: Driver) -> Outcome:
    n = 500
    res, wres = _exchange(drv, R, R, n=n, period=0.0)
    ok = _sequence(res) == list(range(1, n + 1))
    return Outcome(
        ok,
        "all in order" if ok else "lost or reordered",
        f"{res['count']}/{n} received, in order: {ok}",
    )


# ---- history ----------------------------------------------------------------------------------
@case("History_0", "KEEP_LAST 5 writer and reader, reader reads 4x slower: no losses")
def history_0(drv: Driver) -> Outcome:
    q = QoSProfile(history=History.KEEP_LAST, depth=5)
    r = drv.reader(q, read_period=0.08)
    w = drv.writer(q, count=40, period=0.02)
    drv.ready()
    w.send("go")
    w.expect("written", 30.0)
    time.sleep(0.5)
    res = r.result()
    seq = _sequence(res)
    ok = bool(seq) and seq == list(range(seq[0], 41))
    return Outcome(
        ok,
        "no losses" if ok else "losses",
        f"{len(seq)} taken in {len(res['reads'])} reads, consecutive: {ok}",
    )


@case("History_1", "KEEP_LAST 3 writer, KEEP_ALL reader: communicate (earlier suite)")
def history_1(drv: Driver) -> Outcome:
    return _communicates(drv, QoSProfile(history=History.KEEP_LAST, depth=3), R)


# ---- durability -------------------------------------------------------------------------------
TL = R.replace(durability=Durability.TRANSIENT_LOCAL)


@case("Durability_0", "VOLATILE writer and reader: communicate")
def durability_0(drv: Driver) -> Outcome:
    return _communicates(drv, R, R)


@case("Durability_1", "VOLATILE writer, TRANSIENT_LOCAL reader: incompatible")
def durability_1(drv: Driver) -> Outcome:
    return _incompatible(drv, R, TL)


@case("Durability_4", "TRANSIENT_LOCAL writer, VOLATILE reader: communicate")
def durability_4(drv: Driver) -> Outcome:
    return _communicates(drv, TL, R)


@case("Durability_5", "TRANSIENT_LOCAL writer and reader: communicate")
def durability_5(drv: Driver) -> Outcome:
    return _communicates(drv, TL, TL)


def _late_joiner(drv: Driver, wq: QoSProfile, rq: QoSProfile, **wcfg: Any) -> dict[str, Any]:
    """A writer writes (``wcfg``), then a reader joins 1 s later (the suite's delay)."""
    w = drv.writer(wq, **wcfg)
    drv.ready(settle=False)
    w.send("go")
    if wcfg.get("count"):
        w.expect("written", 30.0)
    time.sleep(1.0)
    r = drv.reader(rq)
    drv.ready()
    time.sleep(1.0)
    res = r.result()
    w.result()
    return res


@case("Durability_16", "VOLATILE late joiner: its first sample is not the writer's first")
def durability_16(drv: Driver) -> Outcome:
    res = _late_joiner(drv, R, R, count=0, period=0.02)
    seq = _sequence(res)
    ok = bool(seq) and seq[0] != 1
    return Outcome(
        ok,
        "starts late" if ok else ("no data" if not seq else "got the first"),
        f"first {seq[0] if seq else None}, {len(seq)} received",
    )


@case("Durability_17", "TRANSIENT_LOCAL late joiner: its first sample is the writer's first")
def durability_17(drv: Driver) -> Outcome:
    res = _late_joiner(drv, TL, TL, count=0, period=0.02)
    seq = _sequence(res)
    ok = bool(seq) and seq[0] == 1 and seq == list(range(1, len(seq) + 1))
    return Outcome(
        ok,
        "from the first, in order" if ok else "not from the first",
        f"first {seq[0] if seq else None}, {len(seq)} received in order: {ok}",
    )


@case(
    "Durability_KeepAll_LateJoiner",
    "TRANSIENT_LOCAL KEEP_ALL (max_samples 1000): a late joiner gets all 100, in order",
)
def durability_keep_all(drv: Driver) -> Outcome:
    q = TL.replace(max_samples=1000)
    res = _late_joiner(drv, q, q, count=100, period=0.0)
    seq = _sequence(res)
    ok = seq == list(range(1, 101))
    return Outcome(
        ok, "all 100 in order" if ok else "not all", f"{len(seq)} of 100, in order: {ok}"
    )


@case(
    "Durability_KeepLast_LateJoiner",
    "TRANSIENT_LOCAL KEEP_LAST 5 writer, KEEP_LAST 100 late joiner: the last 5 per key",
)
def durability_keep_last(drv: Driver) -> Outcome:
    wq = TL.replace(history=History.KEEP_LAST, depth=5)
    rq = TL.replace(history=History.KEEP_ALL)
    res = _late_joiner(drv, wq, rq, count=10, period=0.0, instances=["BLUE", "RED"])
    got = {c: _sequence(res, color=c) for c in ("BLUE", "RED")}
    ok = all(v == [6, 7, 8, 9, 10] for v in got.values())
    return Outcome(
        ok, "last 5 per key" if ok else "not the last 5", f"BLUE {got['BLUE']}, RED {got['RED']}"
    )


# ---- deadline (times 1/10 of the suite's) -----------------------------------------------------
@case("Deadline_0", "writer deadline 0.3 s < reader 0.5 s: communicate")
def deadline_0(drv: Driver) -> Outcome:
    return _communicates(drv, R.replace(deadline=0.3), R.replace(deadline=0.5))


@case("Deadline_1", "writer and reader deadline 0.5 s: communicate")
def deadline_1(drv: Driver) -> Outcome:
    return _communicates(drv, R.replace(deadline=0.5), R.replace(deadline=0.5))


@case("Deadline_2", "writer deadline 0.7 s > reader 0.5 s: incompatible")
def deadline_2(drv: Driver) -> Outcome:
    return _incompatible(drv, R.replace(deadline=0.7), R.replace(deadline=0.5))


@case("Deadline_3", "deadline 0.2 s, write period 0.3 s: missed on both sides")
def deadline_3(drv: Driver) -> Outcome:
    q = R.replace(deadline=0.2)
    res, wres = _exchange(drv, q, q, n=6, period=0.3)
    rm = res["events"].get("deadline_missed", 0)
    wm = wres["events"].get("deadline_missed", 0)
    ok = rm > 0 and wm > 0 and res["count"] > 0
    return Outcome(
        ok,
        "missed on both" if ok else "not missed",
        f"deadline_missed reader {rm}, writer {wm}; {res['count']} received",
    )


# ---- lifespan ---------------------------------------------------------------------------------
def _lifespan(
    drv: Driver, rel: Reliability, write: float, span: float, read: float, instances: int
) -> Outcome:
    colors = ["BLUE", "RED", "GREEN", "YELLOW"][:instances]
    wq = QoSProfile(reliability=rel, history=History.KEEP_ALL, lifespan=span)
    rq = QoSProfile(reliability=rel, history=History.KEEP_ALL)
    r = drv.reader(rq, read_period=read)
    w = drv.writer(wq, count=0, period=write, instances=colors)
    drv.ready(settle=False)
    w.send("go")
    time.sleep(read * 5.5)
    res = r.result()
    w.result()
    reads = [rd for rd in res["reads"] if rd][1:-1]  # the first and last may be partial
    sizes = sorted({sum(1 for s in rd if s[0] == c) for rd in reads for c in colors})
    ok = len(reads) >= 2 and all(s in (2, 3) for s in sizes)
    return Outcome(
        ok,
        "2-3 per read" if ok else f"{sizes} per read",
        f"{len(reads)} reads, samples per read and instance: {sizes}",
    )


@case("Lifespan_0", "lifespan 250 ms, writes every 100 ms, reads every 500 ms: 2-3 per read")
def lifespan_0(drv: Driver) -> Outcome:
    return _lifespan(drv, Reliability.RELIABLE, 0.1, 0.25, 0.5, 1)


@case("Lifespan_1", "as Lifespan_0 with 4 instances")
def lifespan_1(drv: Driver) -> Outcome:
    return _lifespan(drv, Reliability.RELIABLE, 0.1, 0.25, 0.5, 4)


@case("Lifespan_2", "lifespan 1 s, writes every 400 ms, reads every 2 s (times 1/2)")
def lifespan_2(drv: Driver) -> Outcome:
    return _lifespan(drv, Reliability.RELIABLE, 0.2, 0.5, 1.0, 1)


@case("Lifespan_3", "as Lifespan_2 with 4 instances (times 1/2)")
def lifespan_3(drv: Driver) -> Outcome:
    return _lifespan(drv, Reliability.RELIABLE, 0.2, 0.5, 1.0, 4)


@case("Lifespan_4", "as Lifespan_0, BEST_EFFORT")
def lifespan_4(drv: Driver) -> Outcome:
    return _lifespan(drv, Reliability.BEST_EFFORT, 0.1, 0.25, 0.5, 1)


@case("Lifespan_5", "as Lifespan_1, BEST_EFFORT")
def lifespan_5(drv: Driver) -> Outcome:
    return _lifespan(drv, Reliability.BEST_EFFORT, 0.1, 0.25, 0.5, 4)


@case("Lifespan_6", "as Lifespan_2, BEST_EFFORT (times 1/2)")
def lifespan_6(drv: Driver) -> Outcome:
    return _lifespan(drv, Reliability.BEST_EFFORT, 0.2, 0.5, 1.0, 1)


@case("Lifespan_7", "as Lifespan_3, BEST_EFFORT (times 1/2)")
def lifespan_7(drv: Driver) -> Outcome:
    return _lifespan(drv, Reliability.BEST_EFFORT, 0.2, 0.5, 1.0, 4)


# ---- ownership --------------------------------------------------------------------------------
EX = R.replace(ownership=Ownership.EXCLUSIVE)


@case("Ownership_0", "SHARED writer and reader: communicate")
def ownership_0(drv: Driver) -> Outcome:
    return _communicates(drv, R, R)


@case("Ownership_1", "SHARED writer, EXCLUSIVE reader: incompatible")
def ownership_1(drv: Driver) -> Outcome:
    return _incompatible(drv, R, EX)


@case("Ownership_2", "EXCLUSIVE writer (strength 3), SHARED reader: incompatible")
def ownership_2(drv: Driver) -> Outcome:
    return _incompatible(drv, EX.replace(ownership_strength=3), R)


def _two_writers(
    drv: Driver, q1: QoSProfile, q2: QoSProfile, rq: QoSProfile, colors: tuple[str, str]
) -> tuple[dict[str, Any], list[Peer]]:
    r = drv.reader(rq)
    ws = [
        drv.writer(q, count=0, period=0.05, tag=tag, instances=[c])
        for tag, q, c in ((1, q1, colors[0]), (2, q2, colors[1]))
    ]
    drv.ready()
    for w in ws:
        w.send("go")
    time.sleep(1.5)
    return r.result(), ws


def _writers_seen(res: dict[str, Any]) -> list[int]:
    return sorted({w for _, w, _ in res["samples"] or []})


@case("Ownership_3", "EXCLUSIVE, strengths 3 and 4, one instance: only the stronger, once seen")
def ownership_3(drv: Driver) -> Outcome:
    res, _ = _two_writers(
        drv,
        EX.replace(ownership_strength=3),
        EX.replace(ownership_strength=4),
        EX,
        ("BLUE", "BLUE"),
    )
    ws = [w for _, w, _ in res["samples"] or []]
    after = ws[ws.index(2) :] if 2 in ws else []
    ok = bool(after) and set(after) == {2}
    return Outcome(
        ok,
        "only the stronger" if ok else "both",
        f"{len(after)} samples after the stronger's first, from {sorted(set(after))}",
    )


@case("Ownership_4", "EXCLUSIVE, strengths 3 and 4, two instances: both received")
def ownership_4(drv: Driver) -> Outcome:
    res, _ = _two_writers(
        drv, EX.replace(ownership_strength=3), EX.replace(ownership_strength=4), EX, ("BLUE", "RED")
    )
    seen = _writers_seen(res)
    return Outcome(
        seen == [1, 2], "both" if seen == [1, 2] else f"from {seen}", f"writers seen {seen}"
    )


@case("Ownership_5", "SHARED, one instance: both received")
def ownership_5(drv: Driver) -> Outcome:
    res, _ = _two_writers(drv, R, R, R, ("BLUE", "BLUE"))
    seen = _writers_seen(res)
    return Outcome(
        seen == [1, 2], "both" if seen == [1, 2] else f"from {seen}", f"writers seen {seen}"
    )


@case("Ownership_6", "SHARED, two instances: both received")
def ownership_6(drv: Driver) -> Outcome:
    res, _ = _two_writers(drv, R, R, R, ("BLUE", "RED"))
    seen = _writers_seen(res)
    return Outcome(
        seen == [1, 2], "both" if seen == [1, 2] else f"from {seen}", f"writers seen {seen}"
    )


@case(
    "Ownership_Runtime",
    "EXCLUSIVE 3 and 4; the weaker's strength set to 5 at run time: it owns from then on",
)
def ownership_runtime(drv: Driver) -> Outcome:
    r = drv.reader(EX)
    w1 = drv.writer(EX.replace(ownership_strength=3), count=0, period=0.05, tag=1)
    w2 = drv.writer(EX.replace(ownership_strength=4), count=0, period=0.05, tag=2)
    drv.ready()
    w1.send("go")
    w2.send("go")
    time.sleep(1.0)
    w1.send("strength 5")
    w1.expect("strength", 5.0)
    time.sleep(1.0)
    res = r.result()
    ws = [w for _, w, _ in res["samples"] or []]
    # Before the change: writer 2 owns. After writer 1's first sample following it: only 1.
    last2 = max((i for i, w in enumerate(ws) if w == 2), default=-1)
    first1 = ws.index(1, ws.index(2)) if 2 in ws and 1 in ws[ws.index(2) :] else -1
    ok = 2 in ws and first1 > 0 and last2 < first1 and len(ws) - first1 >= 10
    return Outcome(
        ok,
        "switched to the new strongest" if ok else "did not switch",
        f"{len(ws)} samples; writer 2 until #{last2}, writer 1 from #{first1}; "
        f"ownership_changed {res['events'].get('ownership_changed', 'n/a')}",
    )


# ---- liveliness -------------------------------------------------------------------------------
@case("Liveliness_0", "MANUAL_BY_TOPIC, lease 0.5 s, writer stops writing: lost on both sides")
def liveliness_0(drv: Driver) -> Outcome:
    q = R.replace(liveliness=Liveliness.MANUAL_BY_TOPIC, lease=0.5)
    r = drv.reader(q)
    w = drv.writer(q, count=10, period=0.05)  # then the writer stays, silent
    drv.ready()
    w.send("go")
    w.expect("written", 30.0)
    time.sleep(1.5)
    res, wres = r.result(), w.result()
    lost = wres["events"].get("liveliness_lost", 0)
    ok = lost > 0 and res["liveliness"][:1] == [True] and False in res["liveliness"]
    return Outcome(
        ok,
        "not alive after the lease" if ok else "still alive",
        f"writer liveliness_lost {lost}; reader alive changes {res['liveliness']}",
    )


@case("Liveliness_1", "AUTOMATIC (lease 1 s), writer process killed: reader sees it not alive")
def liveliness_1(drv: Driver) -> Outcome:
    q = R.replace(lease=1.0)
    r = drv.reader(q)
    w = drv.writer(q, count=0, period=0.05)
    drv.ready()
    w.send("go")
    time.sleep(0.5)
    w.kill()
    time.sleep(2.0)
    res = r.result()
    ok = res["liveliness"][:1] == [True] and False in res["liveliness"]
    return Outcome(
        ok,
        "not alive" if ok else "still alive",
        f"alive changes {res['liveliness']} within 2 s of SIGKILL",
    )


# ---- congestion (issue 19) --------------------------------------------------------------------
def _accounted(res: dict[str, Any], wres: dict[str, Any], sent: int) -> Outcome:
    """No silent loss: all in order, or every missing sample counted by the reader (sample_lost)
    or refused to the writer (a failed write). A DDS reader never hears of a refused write; a
    zfleet one counts it as well (its sequence number is a gap), so either sum must match.
    A zfleet writer also counts what its reader lost after it was sent (``lost_on_link_cut``,
    from the reader's loss reports): there the writer's refused + lost must be the reader's
    sample_lost, or the writer missed a loss."""
    per = res["per"].get("0/BLUE", {"count": 0, "increasing": True, "in_order": True})
    got, lost = res["count"], res["lost"]
    refused = wres["put_errors"]
    slow = wres["blocking_timeouts"]
    cut = wres.get("lost_on_link_cut")
    missing = sent - got
    if got == sent and per["in_order"]:
        verdict = "all in order"
    elif not (per["increasing"] and missing in (lost, lost + refused)):
        verdict = "SILENT LOSS"
    elif cut is not None and refused + cut != lost:
        verdict = "NOT COUNTED BY THE WRITER"
    else:
        verdict = "losses counted"
    detail = (
        f"{got}/{sent} received (increasing: {per['increasing']}), sample_lost {lost}, "
        f"writer: {refused} refused, {slow} puts over max_blocking_time, longest "
        f"{wres['max_blocked'] * 1000:.0f} ms"
    )
    if wres.get("max_send_blocked") is not None:
        detail += f" (longest Zenoh put behind it {wres['max_send_blocked'] * 1000:.0f} ms)"
    if cut is not None:
        detail += f", {cut} lost on a cut link"
    return Outcome(verdict in ("all in order", "losses counted"), verdict, detail)


def slow_reader(drv: Driver, n: int) -> Outcome:
    bound = max(600.0, n * 0.02)  # 20 ms a sample: 40 times the reader's work
    r = drv.reader(CONTROL, work=0.0005, max_seconds=2 * bound)
    w = drv.writer(CONTROL, count=n, pad=100, max_seconds=2 * bound)
    drv.ready()
    w.send("go")
    refused = w.expect("written", bound, whole=True)["refused"]
    # A DDS reader never hears of a refused write: it is done at n - refused. A zfleet reader
    # counts refused samples as gaps, so it is drained to n; its idle wait is longer than
    # wait_before_close, so a cut link shows.
    want = n - refused if drv.backend == "dds" else n
    r.drain(want, bound, idle=70.0)
    res = r.result(60.0)
    return _accounted(res, w.result(), n)


@case("SlowReader", f"control profile, {SLOW_N} samples, reader 0.5 ms per sample")
def slow_reader_suite(drv: Driver) -> Outcome:
    return slow_reader(drv, SLOW_N)


@case("FrozenReader", "control profile, 1 kHz writer, reader SIGSTOPped 3 s mid-stream")
def frozen_reader(drv: Driver) -> Outcome:
    n = 4000
    r = drv.reader(CONTROL)
    w = drv.writer(CONTROL, count=n, period=0.001, pad=1000)
    drv.ready()
    w.send("go")
    time.sleep(0.5)
    r.freeze()
    time.sleep(3.0)
    r.thaw()
    w.expect("written", 120.0)
    r.drain(n, 60.0, idle=5.0)
    return _accounted(r.result(), w.result(), n)


@case("TokenFlap", "control profile, 100 Hz writer, the router restarted (1 s down) mid-stream")
def token_flap(drv: Driver) -> Outcome:
    n = 400
    r = drv.reader(CONTROL)
    w = drv.writer(CONTROL, count=n, period=0.01)
    drv.ready()
    w.send("go")
    time.sleep(1.0)
    if not drv.restart_broker(1.0):
        w.result()
        r.result()
        return Outcome(True, "n/a", "no broker: peers discover each other directly")
    w.expect("written", 60.0)
    time.sleep(2.0)  # heartbeats (0.5 s) tell the reader about a lost tail
    r.drain(n, 20.0, idle=3.0)
    return _accounted(r.result(), w.result(), n)


# The interoperability suite's cases that need what zfleet does not offer.
NOT_APPLICABLE: dict[str, str] = {
    "Durability_2, 3, 6-15": "TRANSIENT / PERSISTENT durability (a durability service): "
    "zfleet has VOLATILE and TRANSIENT_LOCAL only",
    "Domain_0-2, Topic_0-1": "DDS domains and topic/type matching: zfleet keys are the topic",
    "DataRepresentation_0-3": "XCDR data representation: zfleet payloads are msgpack",
    "Partition_0-2, Cft_0": "partitions and content-filtered topics: not implemented",
}
