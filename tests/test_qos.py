"""DDS QoS over Zenoh: profiles, RxO rules, ownership, deadline, lifespan, durability, blocking.

Real Zenoh sessions: an in-process router and client sessions on loopback.
"""

import json
import os
import signal
import subprocess
import sys
import threading
import time

import msgspec
import pytest

from zfleet.middleware.dds.events import IncompatibleQos, OwnershipChanged, QosEvent
from zfleet.middleware.dds.ownership import OwnershipArbiter
from zfleet.middleware.dds.pubsub import Node
from zfleet.middleware.dds.qos import (
    LATCHED,
    SENSOR_DATA,
    Durability,
    History,
    Ownership,
    QoSProfile,
    Reliability,
    incompatible_policies,
)
from zfleet.middleware.dds.session import free_port, open_session, tcp_endpoint
from zfleet.middleware.fleet.messages import SharedState
from zfleet.middleware.fleet.topics import PROFILES, TABLE6

from .conftest import wait_until

pytestmark = pytest.mark.serial  # deadline, lease and lifespan against the wall clock

EXCL = QoSProfile(ownership=Ownership.EXCLUSIVE, depth=1)
# What a put may take beyond max_blocking_time on the loaded 2-core test machine (waking up,
# taking the GIL back from the sender thread).
SLACK_S = 0.25


def _st(k, who="a"):
    return SharedState(k=k, t=k * 0.01, id=who, position=(0.0, 0.0, 0.0), velocity=(0, 0, 0))


class _Pump:
    """Publishes ``_st(k, who)`` at ``hz`` from a thread until stopped."""

    def __init__(self, pub, who, hz=50.0):
        self.pub, self.who, self.period = pub, who, 1.0 / hz
        self.run = threading.Event()
        self.run.set()
        self._stop = threading.Event()
        self._t = threading.Thread(target=self._loop, daemon=True)
        self._t.start()

    def _loop(self):
        k = 0
        while not self._stop.wait(self.period):
            if self.run.is_set():
                self.pub.put(_st(k, self.who))
                k += 1

    def stop(self):
        self._stop.set()
        self._t.join(2)


# ---- pure logic ----------------------------------------------------------------------------
@pytest.mark.unit
def test_profiles_tokens_and_table6():
    t6 = PROFILES["table6"]
    assert (t6.durability, t6.reliability, t6.history, t6.ownership) == (
        Durability.VOLATILE,
        Reliability.RELIABLE,
        History.KEEP_ALL,
        Ownership.SHARED,
    )
    for q in [
        *PROFILES.values(),
        QoSProfile(
            deadline=0.25,
            lifespan=1.5,
            lease=2.0,
            ownership=Ownership.EXCLUSIVE,
            ownership_strength=7,
        ),
    ]:
        assert QoSProfile.from_token(q.to_token()) == q.replace(max_blocking_time=0.1)
    with pytest.raises(ValueError, match="deadline"):
        QoSProfile(deadline=0)


@pytest.mark.unit
def test_rxo_rules():
    be, rel = SENSOR_DATA, QoSProfile()
    assert incompatible_policies(offered=be, requested=rel) == ["reliability"]
    assert incompatible_policies(offered=rel, requested=be) == []
    assert incompatible_policies(offered=rel, requested=LATCHED) == ["durability"]
    assert incompatible_policies(offered=LATCHED, requested=rel) == []
    assert incompatible_policies(rel.replace(deadline=1.0), rel.replace(deadline=0.5)) == [
        "deadline"
    ]
    assert incompatible_policies(rel.replace(deadline=0.5), rel.replace(deadline=1.0)) == []
    assert incompatible_policies(rel, rel.replace(deadline=1.0)) == ["deadline"]
    assert incompatible_policies(rel, EXCL) == ["ownership"]


@pytest.mark.unit
def test_arbiter_strength_ties_and_deadline():
    arb = OwnershipArbiter(deadline=0.5)
    ok, ch = arb.offer("k", "w3", 3, 0.0)
    assert ok and ch.owner == "w3" and ch.previous == ""
    ok, ch = arb.offer("k", "w4", 4, 0.1)
    assert ok and ch.owner == "w4" and ch.previous == "w3"
    assert arb.offer("k", "w3", 3, 0.2)[0] is False
    assert arb.offer("k", "a4", 4, 0.25)[0] is True  # tie on strength: smaller id wins
    assert arb.offer("k", "w3", 3, 0.5)[0] is False
    assert [c.owner for c in arb.tick(0.8)] == ["w3"]  # a4, w4 missed the deadline
    assert arb.forget("w3", 1.0, "gone")[0].owner == ""


# ---- over Zenoh --------------------------------------------------------------------------------
@pytest.mark.system
def test_transient_local_late_joiner_gets_last_depth_per_key(fleet):
    client, _ = fleet
    a = client("a")
    q = LATCHED.replace(depth=3)
    pubs = {w: a.publisher(f"zfleet/t/late/{w}", q) for w in ("a", "b")}
    for k in range(10):
        for w, p in pubs.items():
            p.put(_st(k, w))
    time.sleep(0.2)
    t0 = time.monotonic()
    late = client("late")
    got: dict[str, list[int]] = {}
    late.subscriber(
        "zfleet/t/late/*", SharedState, q, lambda m, k: got.setdefault(k, []).append(m.k)
    )
    vol = []
    late.subscriber("zfleet/t/late/*", SharedState, QoSProfile(), lambda m, k: vol.append(m))
    assert wait_until(lambda: sum(map(len, got.values())) >= 6)
    took = time.monotonic() - t0
    time.sleep(0.3)
    assert got == {"zfleet/t/late/a": [7, 8, 9], "zfleet/t/late/b": [7, 8, 9]}
    assert vol == []  # a VOLATILE late joiner gets none of the old samples
    print(f"late joiner got 2 keys x 3 samples in {took * 1000:.0f} ms")


@pytest.mark.system
def test_exclusive_only_stronger_then_failover_on_close(fleet):
    client, _ = fleet
    reader = client("reader")
    events: list[QosEvent] = []
    seen: list[tuple[str, float]] = []
    sub = reader.subscriber(
        "zfleet/t/lead/*",
        SharedState,
        EXCL,
        lambda m, k: seen.append((f"{k}:{m.id}", time.monotonic())),
        on_event=events.append,
    )
    weak, strong = client("weak"), client("strong")
    p3 = weak.publisher("zfleet/t/lead/x", EXCL.replace(ownership_strength=3))
    p4 = strong.publisher("zfleet/t/lead/x", EXCL.replace(ownership_strength=4))
    other = weak.publisher("zfleet/t/lead/y", EXCL.replace(ownership_strength=3))
    pumps = [_Pump(p3, "weak"), _Pump(p4, "strong"), _Pump(other, "weak")]
    try:
        assert wait_until(lambda: sub.owner("zfleet/t/lead/x") == p4.id)
        time.sleep(0.5)
        seen.clear()
        time.sleep(0.5)
        names = {s for s, _ in seen}
        assert names == {"zfleet/t/lead/x:strong", "zfleet/t/lead/y:weak"}  # different keys: both
        pumps[1].stop()
        t0 = time.monotonic()
        strong.close()
        assert wait_until(lambda: any(s == "zfleet/t/lead/x:weak" and t > t0 for s, t in seen), 5.0)
        failover = min(t for s, t in seen if s == "zfleet/t/lead/x:weak" and t > t0) - t0
    finally:
        for p in pumps:
            p.stop()
    changes = [e for e in events if isinstance(e, OwnershipChanged) and e.key.endswith("/x")]
    assert changes[-1].owner == p3.id and "token" in changes[-1].reason
    assert reader.counters.get("ownership_dropped") > 0
    assert failover < 2.0
    print(f"failover after close: {failover * 1000:.0f} ms")


@pytest.mark.system
def test_exclusive_failover_when_owner_misses_deadline_and_back(fleet):
    client, _ = fleet
    reader = client("reader")
    seen: list[str] = []
    q = EXCL.replace(deadline=0.3)
    sub = reader.subscriber("zfleet/t/dl/x", SharedState, q, lambda m, k: seen.append(m.id))
    w = client("w")
    p3 = w.publisher("zfleet/t/dl/x", q.replace(ownership_strength=3, deadline=0.2))
    p4 = w.publisher("zfleet/t/dl/x", q.replace(ownership_strength=4, deadline=0.2))
    weak, strong = _Pump(p3, "weak"), _Pump(p4, "strong")
    try:
        assert wait_until(lambda: sub.owner("zfleet/t/dl/x") == p4.id and "strong" in seen)
        strong.run.clear()
        t0 = time.monotonic()
        assert wait_until(lambda: sub.owner("zfleet/t/dl/x") == p3.id, 2.0)
        took = time.monotonic() - t0
        assert 0.25 < took < 1.0
        assert wait_until(lambda: p4.deadline_missed >= 1)  # the writer side saw it too
        seen.clear()
        strong.run.set()
        assert wait_until(lambda: sub.owner("zfleet/t/dl/x") == p4.id, 2.0)
        time.sleep(0.2)
        assert seen[-1] == "strong"
    finally:
        weak.stop()
        strong.stop()
    print(f"deadline failover: {took * 1000:.0f} ms (deadline 300 ms)")


@pytest.mark.system
def test_deadline_missed_both_sides(fleet):
    client, _ = fleet
    a, b = client("a"), client("b")
    q = QoSProfile(deadline=0.1)
    sub = b.subscriber("zfleet/t/d/a", SharedState, q)
    pub = a.publisher("zfleet/t/d/a", q)
    time.sleep(0.3)
    for k in range(5):
        pub.put(_st(k))
        time.sleep(0.02)
    assert sub.deadline_missed == 0 and pub.deadline_missed == 0
    time.sleep(0.45)
    assert 3 <= sub.deadline_missed <= 5 and 3 <= pub.deadline_missed <= 5
    assert b.counters.get("deadline_missed") == sub.deadline_missed
    assert a.counters.get("deadline_missed") == pub.deadline_missed


@pytest.mark.system
def test_lifespan_expiry(fleet):
    client, _ = fleet
    a = client("a")
    q = LATCHED.replace(lifespan=0.3, depth=2)
    pub = a.publisher("zfleet/t/ls/a", q)
    live = client("live").subscriber("zfleet/t/ls/a", SharedState, q)
    time.sleep(0.3)
    pub.put(_st(1))
    assert wait_until(lambda: live.latest("zfleet/t/ls/a") is not None)
    time.sleep(0.5)
    assert live.latest("zfleet/t/ls/a") is None  # expired in the reader's queue
    late_node = client("late")
    got = []
    late_node.subscriber("zfleet/t/ls/a", SharedState, q, lambda m, k: got.append(m))
    time.sleep(0.8)
    assert got == []  # the cached sample is past its lifespan
    pub.put(_st(2))
    assert wait_until(lambda: [m.k for m in got] == [2])


@pytest.mark.system
def test_incompatible_qos_both_sides_no_data(fleet):
    client, _ = fleet
    a, b = client("a"), client("b")
    rev: list[QosEvent] = []
    wev: list[QosEvent] = []
    got = []
    b.subscriber(
        "zfleet/t/ix/*", SharedState, QoSProfile(), lambda m, k: got.append(m), on_event=rev.append
    )
    b.subscriber(
        "zfleet/t/ix/*",
        SharedState,
        EXCL.replace(reliability=Reliability.BEST_EFFORT),
        on_event=rev.append,
    )
    pub = a.publisher("zfleet/t/ix/a", SENSOR_DATA, on_event=wev.append)
    assert wait_until(lambda: len(rev) >= 2 and len(wev) >= 2)
    for k in range(5):
        pub.put(_st(k))
    time.sleep(0.3)
    assert got == []
    pols = sorted(e.policy for e in rev if isinstance(e, IncompatibleQos))
    assert pols == ["ownership", "reliability"]
    assert sorted(e.policy for e in wev if isinstance(e, IncompatibleQos)) == pols
    assert a.counters.get("incompatible_qos") == 2 and b.counters.get("incompatible_qos") == 2
    assert all(e.side == "writer" for e in wev) and all(e.side == "reader" for e in rev)


class Blob(msgspec.Struct):
    data: bytes


_FROZEN_READER = """
import sys, time
from zfleet.middleware.dds.pubsub import Node
from zfleet.middleware.dds.session import open_router
from zfleet.middleware.dds.qos import SENSOR_DATA
import msgspec

s, eps = open_router([sys.argv[1]])
n = Node(s, "reader")
n.subscriber("zfleet/t/blk/*", msgspec.Raw, SENSOR_DATA)
print("ready", flush=True)
sys.stdin.readline()
n.close()
"""


@pytest.mark.system
def test_best_effort_never_blocks_reliable_keep_all_blocks_at_most_max_blocking_time():
    """The reader is a separate process (the router too), frozen with SIGSTOP: its socket
    fills up. DROP puts never block; BLOCK puts wait for room in the writer's history at most
    max_blocking_time each, and are then refused, counted, and the rest delivered after
    SIGCONT."""
    ep = tcp_endpoint(free_port())
    proc = subprocess.Popen(
        [sys.executable, "-c", _FROZEN_READER, ep],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
    )
    wnode = None
    thaw = None
    try:
        assert proc.stdout.readline().strip() == "ready"
        wnode = Node(open_session("client", connect=[ep]), "w")
        drop = wnode.publisher("zfleet/t/blk/drop", SENSOR_DATA)
        block = wnode.publisher("zfleet/t/blk/block", TABLE6.replace(max_blocking_time=0.05))
        time.sleep(0.3)
        os.kill(proc.pid, signal.SIGSTOP)
        big = Blob(data=b"x" * 200_000)
        worst_drop = 0.0
        for _ in range(100):
            t = time.monotonic()
            drop.put(big)
            worst_drop = max(worst_drop, time.monotonic() - t)
        thaw = threading.Timer(1.0, os.kill, (proc.pid, signal.SIGCONT))
        thaw.start()
        t0 = time.monotonic()
        results, worst_block = [], 0.0
        for _ in range(300):  # more than Zenoh's queues and the 8 MB history hold
            t = time.monotonic()
            results.append(block.put(big))
            worst_block = max(worst_block, time.monotonic() - t)
        took_block = time.monotonic() - t0
        assert worst_drop < 0.5 and drop.sent == 100
        assert 0.5 < took_block and worst_block < 0.05 + SLACK_S
        assert block.blocking_timeouts >= 1 and results.count(False) == block.blocking_timeouts
        assert wnode.counters.get("blocking_timeout") == block.blocking_timeouts
        assert block.flush(30.0) and block.sent == results.count(True)
        print(
            f"worst DROP put {worst_drop * 1000:.1f} ms; 300 BLOCK puts {took_block:.2f} s, "
            f"worst {worst_block * 1000:.0f} ms, {block.blocking_timeouts} refused"
        )
    finally:
        if thaw is not None:
            thaw.cancel()
        os.kill(proc.pid, signal.SIGCONT)
        if wnode is not None:
            wnode.close()
        proc.stdin.write("\n")
        proc.stdin.flush()
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            proc.kill()


_FROZEN_RELIABLE_READER = """
import json, sys
import msgspec
from zfleet.middleware.dds.pubsub import Node
from zfleet.middleware.dds.session import open_session
from zfleet.middleware.fleet.topics import TABLE6

class Blob(msgspec.Struct):
    k: int
    data: bytes

got = {"count": 0, "last": 0, "increasing": True, "lost": 0, "lost_events": 0}
def on_sample(m, key):
    got["increasing"] &= m.k > got["last"]
    got["last"] = m.k
    got["count"] += 1
def on_event(ev):
    if type(ev).__name__ == "SampleLost":
        got["lost"] += ev.count
        got["lost_events"] += 1
n = Node(open_session("client", connect=[sys.argv[1]]), "frozen-reader", on_event=on_event)
n.subscriber("zfleet/t/frz/a", Blob, TABLE6, on_sample)
print("ready", flush=True)
for line in sys.stdin:
    if not line.strip():
        break
    print(json.dumps(got), flush=True)
n.close()
"""


class KBlob(msgspec.Struct):
    k: int
    data: bytes


@pytest.mark.system
def test_writer_to_a_frozen_reliable_reader_blocks_at_most_max_blocking_time(fleet):
    """A RELIABLE + KEEP_ALL writer to a RELIABLE reader (another process, behind the router)
    that is SIGSTOPped for 2 s: every put returns within max_blocking_time + slack; the puts
    that found the history full are refused and counted; after SIGCONT the reader has every
    sample the writer accepted, in order, and a sample_lost for exactly the refused ones
    (their sequence numbers are gaps; a refused tail is counted by the heartbeats)."""
    client, eps = fleet
    mbt = 0.1
    proc = subprocess.Popen(
        [sys.executable, "-c", _FROZEN_RELIABLE_READER, eps[0]],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        assert proc.stdout.readline().strip() == "ready"
        w = client("w")
        pub = w.publisher("zfleet/t/frz/a", TABLE6.replace(max_blocking_time=mbt, max_samples=200))
        assert wait_until(lambda: any(v[0] == "r" for v in w._known.values()), 5.0)
        pad = b"x" * 1000
        k, worst, results = 0, 0.0, []
        os.kill(proc.pid, signal.SIGSTOP)
        t_end = time.monotonic() + 2.0
        while time.monotonic() < t_end:  # as fast as possible while the reader is frozen
            k += 1
            t = time.monotonic()
            results.append(pub.put(KBlob(k, pad)))
            worst = max(worst, time.monotonic() - t)
        os.kill(proc.pid, signal.SIGCONT)
        for _ in range(50):  # and a little after, the refused ones then are not the tail
            k += 1
            results.append(pub.put(KBlob(k, pad)))
        refused = results.count(False)
        assert refused >= 1 and refused == pub.blocking_timeouts
        assert w.counters.get("blocking_timeout") == refused
        assert worst < mbt + SLACK_S, worst
        assert pub.flush(30.0) and pub.sent == k - refused and pub.sequence == k

        def reader() -> dict:
            proc.stdin.write("?\n")
            proc.stdin.flush()
            return json.loads(proc.stdout.readline())

        deadline = time.monotonic() + 30.0
        res = reader()
        while res["count"] + res["lost"] < k and time.monotonic() < deadline:
            time.sleep(0.3)
            res = reader()
        print(f"{k} puts, worst {worst * 1000:.0f} ms, {refused} refused; reader: {res}")
        assert res["count"] == k - refused and res["lost"] == refused
        assert res["last"] == k and res["increasing"] and res["lost_events"] >= 1
    finally:
        os.kill(proc.pid, signal.SIGCONT)
        try:
            proc.stdin.write("\n")
            proc.stdin.flush()
            proc.wait(10)
        except (subprocess.TimeoutExpired, BrokenPipeError):
            proc.kill()
            proc.wait(5)


@pytest.mark.system
def test_exclusive_failover_when_owner_process_is_killed(fleet):
    """The strong writer is a separate ``zfleet topic pub`` process; SIGKILL it."""
    client, eps = fleet
    reader = client("reader")
    seen: list[tuple[str, float]] = []
    reader.subscriber(
        "zfleet/t/kill/x", SharedState, EXCL, lambda m, k: seen.append((m.id, time.monotonic()))
    )
    data = msgspec.json.encode(_st(0, "strong")).decode()
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "zfleet.launch.cli",
            "topic",
            "pub",
            "zfleet/t/kill/x",
            "--data",
            data,
            "--ownership",
            "exclusive",
            "--strength",
            "4",
            "--rate",
            "20",
            "--count",
            "0",
            "--connect",
            eps[0],
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    weak = _Pump(
        client("weak").publisher("zfleet/t/kill/x", EXCL.replace(ownership_strength=3)),
        "weak",
        hz=20,
    )
    try:
        assert wait_until(lambda: any(w == "strong" for w, _ in seen), 10.0)
        time.sleep(0.3)
        recent = [w for w, t in seen if t > time.monotonic() - 0.25]
        assert recent and set(recent) == {"strong"}
        t0 = time.monotonic()
        proc.kill()
        assert wait_until(lambda: any(w == "weak" and t > t0 for w, t in seen), 5.0)
        failover = min(t for w, t in seen if w == "weak" and t > t0) - t0
    finally:
        weak.stop()
        proc.kill()
        proc.wait(5)
    assert failover < 2.0
    print(f"failover after SIGKILL of the owner process: {failover * 1000:.0f} ms")


_STRONG_WRITER = """
import sys, time
import msgspec
from zfleet.middleware.fleet.messages import SharedState
from zfleet.middleware.dds.pubsub import Node
from zfleet.middleware.dds.qos import QoSProfile, Ownership, lease_overrides
from zfleet.middleware.dds.session import open_session
lease = float(sys.argv[2])
n = Node(open_session("client", connect=[sys.argv[1]], overrides=lease_overrides(lease)), "strong")
pub = n.publisher("zfleet/t/stop/x", QoSProfile(ownership=Ownership.EXCLUSIVE,
                                                 ownership_strength=4, depth=1))
k = 0
while True:
    pub.put(SharedState(k=k, t=0.0, id="strong", position=(0, 0, 0), velocity=(0, 0, 0)))
    k += 1
    time.sleep(0.05)
"""


@pytest.mark.system
@pytest.mark.parametrize("lease", [1.0, 2.0])
def test_exclusive_failover_when_owner_is_frozen_is_bounded_by_its_lease(fleet, lease):
    """SIGSTOP the strong writer: its liveliness token stays until the router misses its
    keep-alives for one lease, then the weak writer owns the key."""
    client, eps = fleet
    reader = client("reader")
    seen: list[tuple[str, float]] = []
    reader.subscriber(
        "zfleet/t/stop/x", SharedState, EXCL, lambda m, k: seen.append((m.id, time.monotonic()))
    )
    proc = subprocess.Popen(
        [sys.executable, "-c", _STRONG_WRITER, eps[0], str(lease)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    weak = _Pump(
        client("weak").publisher("zfleet/t/stop/x", EXCL.replace(ownership_strength=3)),
        "weak",
        hz=20,
    )
    try:
        assert wait_until(lambda: any(w == "strong" for w, _ in seen), 15.0)
        time.sleep(0.5)
        t0 = time.monotonic()
        os.kill(proc.pid, signal.SIGSTOP)
        assert wait_until(lambda: any(w == "weak" and t > t0 for w, t in seen), 4 * lease + 5)
        failover = min(t for w, t in seen if w == "weak" and t > t0) - t0
    finally:
        weak.stop()
        os.kill(proc.pid, signal.SIGCONT)
        proc.kill()
        proc.wait(5)
    print(f"failover after SIGSTOP of the owner, lease {lease} s: {failover * 1000:.0f} ms")
    assert 0.3 * lease < failover < 2.0 * lease + 0.5


# ---- issue 19: no silent loss, durability limits, writer lifespan, runtime strength ----------
def _collect():
    got, ev = [], []
    return got, ev, (lambda m, k: got.append(m.k)), ev.append


@pytest.mark.system
def test_heartbeat_counts_a_lost_tail(fleet):
    """A RELIABLE KEEP_ALL writer's heartbeat carries its last sequence number: samples lost
    at the end of a burst (nothing follows them) are counted by the reader."""
    client, _ = fleet
    a, b = client("a"), client("b")
    got, ev, cb, on_ev = _collect()
    sub = b.subscriber("zfleet/t/tail/a", SharedState, TABLE6, cb, on_event=on_ev)
    pub = a.publisher("zfleet/t/tail/a", TABLE6)
    assert pub.heartbeating and not pub.advanced
    time.sleep(0.3)
    for k in range(3):
        pub.put(_st(k))
    pub._seq += 4  # as if the last four samples had been lost on the way
    assert wait_until(lambda: sub.samples_lost == 4, 3.0), sub.samples_lost
    assert got == [0, 1, 2]
    lost = [e for e in ev if e.__class__.__name__ == "SampleLost"]
    assert [e.count for e in lost] == [4]
    # Repeated heartbeats announce nothing new: no second event.
    time.sleep(1.2)
    assert sub.samples_lost == 4 and pub.heartbeats >= 2


@pytest.mark.system
def test_sequence_state_survives_a_token_flap(fleet):
    client, _ = fleet
    a, b = client("a"), client("b", callbacks="direct")
    got, ev, cb, on_ev = _collect()
    sub = b.subscriber("zfleet/t/flap/a", SharedState, TABLE6, cb, on_event=on_ev)
    pub = a.publisher("zfleet/t/flap/a", TABLE6)
    time.sleep(0.3)
    pub.put(_st(0))
    assert wait_until(lambda: got == [0])
    # The writer's token goes and comes back (a transport reconnect), two samples lost meanwhile.
    sub._on_discovery("w", pub.id, pub.qos, pub.key, False)
    sub._on_discovery("w", pub.id, pub.qos, pub.key, True)
    pub._seq += 2
    pub.put(_st(1))
    assert wait_until(lambda: got == [0, 1])
    assert sub.samples_lost == 2


@pytest.mark.system
def test_writer_lifespan_applies_to_latest_and_history(fleet):
    client, _ = fleet
    a, b = client("a"), client("b")
    sub = b.subscriber("zfleet/t/wls/*", SharedState, QoSProfile(depth=5))
    pub = a.publisher("zfleet/t/wls/a", QoSProfile(depth=5, lifespan=1.5))
    time.sleep(0.3)
    pub.put(_st(1))
    pub.put(_st(2))
    assert wait_until(lambda: [m.k for m in sub.history("zfleet/t/wls/a")] == [1, 2])
    assert sub.latest("zfleet/t/wls/a").k == 2
    time.sleep(1.7)  # past the writer's lifespan; the reader asked for none
    assert sub.latest("zfleet/t/wls/a") is None
    assert sub.history("zfleet/t/wls/a") == []


@pytest.mark.system
def test_reader_lifespan_only_shortens_the_writers(fleet):
    client, _ = fleet
    a, b = client("a"), client("b")
    short = b.subscriber("zfleet/t/rls/*", SharedState, QoSProfile(depth=5, lifespan=0.3))
    long = b.subscriber("zfleet/t/rls/*", SharedState, QoSProfile(depth=5, lifespan=60.0))
    pub = a.publisher("zfleet/t/rls/a", QoSProfile(depth=5, lifespan=1.0))
    time.sleep(0.3)
    pub.put(_st(1))
    assert wait_until(lambda: long.latest("zfleet/t/rls/a") is not None)
    time.sleep(0.5)
    assert short.latest("zfleet/t/rls/a") is None  # the reader's 0.3 s
    assert long.latest("zfleet/t/rls/a") is not None  # not the reader's 60 s: the writer's 1 s
    time.sleep(0.7)
    assert long.latest("zfleet/t/rls/a") is None


@pytest.mark.system
@pytest.mark.parametrize(
    "max_samples,expected", [(None, list(range(1, 81))), (50, list(range(31, 81)))]
)
def test_transient_local_keep_all_history_is_bounded_by_max_samples(fleet, max_samples, expected):
    client, _ = fleet
    a = client("a")
    q = QoSProfile(
        durability=Durability.TRANSIENT_LOCAL, history=History.KEEP_ALL, max_samples=max_samples
    )
    pub = a.publisher("zfleet/t/ka/a", q)
    for k in range(1, 81):
        pub.put(_st(k))
    time.sleep(0.2)
    got, _, cb, _ = _collect()
    client("late").subscriber("zfleet/t/ka/*", SharedState, q, cb)
    assert wait_until(lambda: len(got) >= len(expected), 5.0)
    time.sleep(0.2)
    assert got == expected


@pytest.mark.system
def test_keep_last_late_joiner_gets_exactly_the_writers_last_n_per_key(fleet):
    client, _ = fleet
    a = client("a")
    wq = QoSProfile(durability=Durability.TRANSIENT_LOCAL, depth=4)
    pubs = [a.publisher(f"zfleet/t/kl/{c}", wq) for c in "xy"]
    for k in range(1, 11):
        for p in pubs:
            p.put(_st(k))
    time.sleep(0.2)
    got: dict[str, list[int]] = {}
    rq = QoSProfile(durability=Durability.TRANSIENT_LOCAL, depth=100)  # asks beyond the 4 kept
    client("late").subscriber(
        "zfleet/t/kl/*", SharedState, rq, lambda m, k: got.setdefault(k, []).append(m.k)
    )
    assert wait_until(lambda: sum(map(len, got.values())) >= 8, 5.0)
    time.sleep(0.2)
    assert got == {"zfleet/t/kl/x": [7, 8, 9, 10], "zfleet/t/kl/y": [7, 8, 9, 10]}


@pytest.mark.system
def test_set_ownership_strength_rearbitrates_on_the_next_sample(fleet):
    client, _ = fleet
    a, b, c = client("a"), client("b"), client("c")
    ev: list[QosEvent] = []
    got: list[str] = []
    sub = c.subscriber(
        "zfleet/t/rs/x", SharedState, EXCL, lambda m, k: got.append(m.id), on_event=ev.append
    )
    weak = a.publisher("zfleet/t/rs/x", EXCL.replace(ownership_strength=3))
    strong = b.publisher("zfleet/t/rs/x", EXCL.replace(ownership_strength=4))
    time.sleep(0.3)
    for _ in range(3):
        weak.put(_st(0, "w"))
        strong.put(_st(0, "s"))
    assert wait_until(
        lambda: sub.owner("zfleet/t/rs/x") == strong.id and got.count("s") == 3
    )  # everything of the first round is in
    time.sleep(0.2)
    weak.set_ownership_strength(5)
    assert weak.qos.ownership_strength == 5
    got.clear()
    weak.put(_st(1, "w"))  # one sample period: the reader re-arbitrates on it
    assert wait_until(lambda: got == ["w"])
    strong.put(_st(1, "s"))  # no longer the owner: dropped
    weak.put(_st(2, "w"))
    assert wait_until(lambda: len(got) == 2)
    time.sleep(0.2)
    assert got == ["w", "w"] and sub.owner("zfleet/t/rs/x") == weak.id
    changes = [e for e in ev if isinstance(e, OwnershipChanged)]
    assert changes[-1].owner == weak.id and changes[-1].strength == 5


@pytest.mark.system
def test_set_lifespan_applies_from_the_next_sample(fleet):
    """DDS set_qos(LIFESPAN) on a writer: samples written before keep the lifespan they were
    written with (none here); the ones after expire at the reader by the new one."""
    client, _ = fleet
    a, b = client("a"), client("b")
    key = "zfleet/t/sls/a"
    sub = b.subscriber("zfleet/t/sls/*", SharedState, QoSProfile(depth=5))
    pub = a.publisher(key, QoSProfile(depth=5))
    time.sleep(0.3)
    pub.put(_st(1))
    pub.set_lifespan(0.4)
    pub.put(_st(2))
    pub.put(_st(3))
    assert wait_until(lambda: [m.k for m in sub.history(key)] == [1, 2, 3])
    time.sleep(0.6)
    assert [m.k for m in sub.history(key)] == [1] and sub.latest(key).k == 1
    pub.set_lifespan(None)  # infinite again
    pub.put(_st(4))
    assert wait_until(lambda: [m.k for m in sub.history(key)] == [1, 4])
    assert pub.qos.lifespan is None and sub.samples_lost == 0
    with pytest.raises(ValueError, match="lifespan"):
        pub.set_lifespan(-1.0)


@pytest.mark.system
def test_set_deadline_starts_and_stops_the_writers_deadline_checks(fleet):
    client, _ = fleet
    a = client("a")
    pub = a.publisher("zfleet/t/sdl/a", QoSProfile())
    assert not pub.needs_tick
    pub.put(_st(0))
    time.sleep(0.3)
    assert pub.deadline_missed == 0  # no deadline offered
    pub.set_deadline(0.1)
    pub.put(_st(1))
    time.sleep(0.45)
    missed = pub.deadline_missed
    assert 3 <= missed <= 5 and a.counters.get("deadline_missed") == missed
    pub.set_deadline(None)
    time.sleep(0.3)
    assert pub.deadline_missed == missed and pub.qos.deadline is None
    with pytest.raises(ValueError, match="deadline"):
        pub.set_deadline(0.0)


@pytest.mark.system
def test_topic_pub_strength_changes_on_sigusr1_and_sigusr2(fleet):
    client, eps = fleet
    heard: list[int] = []
    client("r").subscriber("zfleet/t/sig/a", SharedState, EXCL, lambda m, k: heard.append(m.k))
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "zfleet.launch.cli",
            "topic",
            "pub",
            "zfleet/t/sig/a",
            '{"k":1,"t":0,"id":"a","position":[0,0,0],"velocity":[0,0,0]}',
            "--connect",
            eps[0],
            "--ownership",
            "exclusive",
            "--strength",
            "4",
            "--rate",
            "20",
            "--count",
            "0",
            "--wait",
            "0",
        ],
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )
    try:
        # Publishing means its signal handlers are installed (before the first put).
        assert wait_until(lambda: heard, 30.0)
        for sig in (signal.SIGUSR1, signal.SIGUSR1, signal.SIGUSR2):
            os.kill(proc.pid, sig)
            time.sleep(0.3)
        lines = []
        assert proc.stderr is not None
        for _ in range(3):
            lines.append(proc.stderr.readline().strip())
        assert lines == [f"zfleet topic pub: ownership strength {n}" for n in (5, 6, 5)]
        assert proc.poll() is None  # still publishing
    finally:
        proc.kill()
        proc.wait(timeout=10)


@pytest.mark.system
def test_any_decode_exception_is_a_counted_decode_error(fleet):
    """msgpack nested 2,000 deep makes msgspec raise RecursionError decoding into Any."""
    from typing import Any

    client, eps = fleet
    b = client("b")
    sub = b.subscriber("zfleet/t/deep/*", Any, QoSProfile(), lambda m, k: None)  # type: ignore[arg-type]
    raw = open_session("client", connect=eps)
    try:
        time.sleep(0.3)
        raw.put("zfleet/t/deep/a", b"\x91" * 2000 + b"\x00")
        raw.put("zfleet/t/deep/a", b"\x91\x00")  # a valid one after it still arrives
        assert wait_until(lambda: sub.decode_errors == 1 and sub.received == 1, 3.0)
        assert b.counters.get("decode_errors") == 1
    finally:
        raw.close()


RSS_SCRIPT = r"""
import os, sys, time
import zenoh
from zfleet.middleware.fleet.messages import SharedState
from zfleet.middleware.dds.pubsub import Node
from zfleet.middleware.dds.qos import CONTROL
from zfleet.middleware.dds.session import open_session

def rss_mb():
    with open(f"/proc/{os.getpid()}/status") as f:
        return next(int(l.split()[1]) for l in f if l.startswith("VmRSS")) / 1024

node = Node(open_session("client", connect=[sys.argv[1]]), "r", callbacks="direct")
sub = node.subscriber("zfleet/t/rss/**", SharedState, CONTROL, lambda m, k: None)
print("ready", flush=True)
for line in sys.stdin:
    want = int(line)
    end = time.time() + 120
    while sub.decode_errors < want and time.time() < end:
        time.sleep(0.05)
    print(sub.decode_errors, rss_mb(), len(node.ratelog._last), flush=True)
"""


@pytest.mark.system
def test_decode_errors_on_60k_distinct_keys_keep_memory_flat(fleet):
    """Bad payloads on 60k made-up keys: counted, and the reader's RSS stays within 5 MB."""
    _, eps = fleet
    proc = subprocess.Popen(
        [sys.executable, "-c", RSS_SCRIPT, eps[0]],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )
    raw = open_session("client", connect=eps)
    import zenoh

    def burst(lo: int, hi: int) -> tuple[int, float, int]:
        for i in range(lo, hi):
            raw.put(f"zfleet/t/rss/k{i}", b"\xc1", congestion_control=zenoh.CongestionControl.BLOCK)
        proc.stdin.write(f"{hi}\n")
        proc.stdin.flush()
        n, rss, keys = proc.stdout.readline().split()
        return int(n), float(rss), int(keys)

    try:
        assert proc.stdout.readline().strip() == "ready"
        time.sleep(0.5)
        n0, rss0, _ = burst(0, 5_000)  # warm-up: allocator pools, Zenoh's tables
        n1, rss1, keys = burst(5_000, 65_000)
        assert n0 == 5_000 and n1 == 65_000
        assert rss1 - rss0 < 5.0, f"RSS grew {rss1 - rss0:.1f} MB over 60k distinct keys"
        assert keys <= 2  # the log is keyed on the key expression, not the 60k keys
    finally:
        raw.close()
        proc.kill()
        proc.wait(timeout=10)


@pytest.mark.unit
def test_rate_limited_log_remembers_a_bounded_number_of_keys(caplog):
    import logging

    from zfleet.middleware.dds.ratelimit import OVERFLOW_KEY, RateLimitedLog

    log = RateLimitedLog(logging.getLogger("zfleet.test.ratelimit"), period=60.0, max_keys=8)
    with caplog.at_level(logging.WARNING, logger="zfleet.test.ratelimit"):
        logged = [log.warning(f"k{i}", "bad %d", i) for i in range(1000)]
    assert len(log) <= 9  # 8 keys + the overflow key
    assert sum(logged) == 9  # each key once within the period, then one overflow line
    assert OVERFLOW_KEY in log._last
    assert log.warning("k0", "again") is False  # still rate-limited
