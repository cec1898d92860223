"""The fast paths of the typed pub/sub (issue 9): one QoS timer per process, plain Zenoh
entities where no advanced feature is needed, sequence numbers in the attachment (sample_lost
without a cache), and MANUAL_BY_TOPIC leases (timer-driven, both sides)."""

import subprocess
import sys
import threading
import time

import pytest

from zfleet.middleware.dds.events import LivelinessChanged, LivelinessLost, QosEvent, SampleLost
from zfleet.middleware.dds.ownership import OwnershipArbiter
from zfleet.middleware.dds.pubsub import TIMER, SampleInfo, uses_advanced
from zfleet.middleware.dds.qos import (
    CONTROL,
    DEFAULT,
    LATCHED,
    SENSOR_DATA,
    Durability,
    Liveliness,
    QoSProfile,
)
from zfleet.middleware.fleet.messages import SharedState
from zfleet.middleware.fleet.topics import LEADER, TABLE6

from .conftest import wait_until

pytestmark = pytest.mark.serial  # leases and liveliness against the wall clock


def _st(k, who="a"):
    return SharedState(k=k, t=k * 0.01, id=who, position=(0.0, 0.0, 0.0), velocity=(0, 0, 0))


def _qos_threads():
    return [t for t in threading.enumerate() if t.name.startswith("zfleet-qos")]


@pytest.mark.unit
def test_advanced_only_where_the_profile_needs_it():
    assert not uses_advanced(TABLE6) and not uses_advanced(CONTROL)
    assert not uses_advanced(SENSOR_DATA)
    assert uses_advanced(LATCHED)  # TRANSIENT_LOCAL: cache + history for late joiners
    assert uses_advanced(DEFAULT) and uses_advanced(LEADER)  # KEEP_LAST DROPs: recovery
    assert uses_advanced(SENSOR_DATA.replace(durability=LATCHED.durability))


@pytest.mark.system
def test_one_qos_timer_thread_for_many_nodes(fleet):
    client, _ = fleet
    q = QoSProfile(deadline=0.1)
    nodes = [client(f"n{i}") for i in range(6)]
    subs = [n.subscriber(f"zfleet/t/tm/{i}", SharedState, q) for i, n in enumerate(nodes)]
    pubs = [n.publisher(f"zfleet/t/tm/{i}", q) for i, n in enumerate(nodes)]
    time.sleep(0.3)
    for p in pubs:
        p.put(_st(1))
    assert len(_qos_threads()) == 1
    assert wait_until(
        lambda: (
            all(s.deadline_missed >= 2 for s in subs) and all(p.deadline_missed >= 2 for p in pubs)
        )
    )
    for n in nodes[:-1]:
        n.close()
    assert TIMER.running and len(_qos_threads()) == 1
    nodes[-1].close()
    assert not any(n in TIMER._nodes for n in nodes)
    if not TIMER._nodes:  # no other test left a node behind: the thread is gone
        assert not TIMER.running
        assert wait_until(lambda: not _qos_threads(), 2.0)


@pytest.mark.system
def test_no_timer_without_timed_policies(fleet):
    client, _ = fleet
    a, b = client("a"), client("b")
    b.subscriber("zfleet/t/nt/*", SharedState, TABLE6)
    a.publisher("zfleet/t/nt/a", SENSOR_DATA)
    assert a not in TIMER._nodes and b not in TIMER._nodes
    # A plain RELIABLE writer joins: it owes its readers heartbeats (a lost tail is counted).
    a.publisher("zfleet/t/nt/b", TABLE6)
    assert a in TIMER._nodes and b not in TIMER._nodes


@pytest.mark.system
def test_sequence_gap_raises_sample_lost_on_plain_reader(fleet):
    client, _ = fleet
    a, b = client("a"), client("b")
    ev: list[QosEvent] = []
    got = []
    sub = b.subscriber(
        "zfleet/t/gap/a", SharedState, TABLE6, lambda m, k: got.append(m), on_event=ev.append
    )
    pub = a.publisher("zfleet/t/gap/a", TABLE6)
    assert not pub.advanced and not sub.advanced
    time.sleep(0.3)
    pub.put(_st(0))
    pub.put(_st(1))
    pub._seq += 3  # as if three samples had been dropped on the way
    pub.put(_st(2))
    assert wait_until(lambda: len(got) == 3)
    lost = [e for e in ev if isinstance(e, SampleLost)]
    assert len(lost) == 1 and lost[0].count == 3 and lost[0].writer == pub.id
    assert sub.samples_lost == 3 and b.counters.get("sample_lost") == 1


@pytest.mark.system
def test_advanced_pair_leaves_gaps_to_zenoh(fleet):
    """An advanced reader of an advanced writer counts only Zenoh's misses (no double count);
    the same reader checks the sequence of a plain writer itself."""
    client, _ = fleet
    a, b = client("a"), client("b")
    ev: list[QosEvent] = []
    sub = b.subscriber("zfleet/t/adv/*", SharedState, DEFAULT, on_event=ev.append)
    adv = a.publisher("zfleet/t/adv/a", DEFAULT)
    plain = a.publisher("zfleet/t/adv/b", TABLE6)
    assert sub.advanced and adv.advanced and not plain.advanced
    time.sleep(0.3)
    for p in (adv, plain):
        p.put(_st(0))
        p._seq += 2
        p.put(_st(1))
    assert wait_until(lambda: [m.k for m in sub.history("zfleet/t/adv/b")] == [0, 1])
    assert wait_until(lambda: [m.k for m in sub.history("zfleet/t/adv/a")] == [0, 1])
    time.sleep(0.2)
    lost = [e for e in ev if isinstance(e, SampleLost)]
    assert [(e.writer, e.count) for e in lost] == [(plain.id, 2)]


@pytest.mark.system
def test_refused_samples_of_a_latched_keep_all_writer_are_counted_by_an_advanced_reader(fleet):
    """A TRANSIENT_LOCAL + KEEP_ALL writer refuses samples when its history stays full; Zenoh's
    miss detection never sees those, so its advanced reader checks the writer's sequence
    numbers itself: a refused sample in the middle (a gap) and a refused tail (a heartbeat)
    are counted exactly once."""
    client, _ = fleet
    a, b = client("a"), client("b")
    ev: list[QosEvent] = []
    got: list[int] = []
    q = TABLE6.replace(durability=Durability.TRANSIENT_LOCAL, max_samples=50)
    sub = b.subscriber(
        "zfleet/t/lka/*", SharedState, q, lambda m, k: got.append(m.k), on_event=ev.append
    )
    pub = a.publisher("zfleet/t/lka/a", q)
    assert sub.advanced and pub.advanced and pub.heartbeating
    time.sleep(0.3)
    pub.put(_st(0))
    pub._seq += 2  # as if two puts had been refused
    pub.put(_st(1))
    pub._seq += 3  # and the last three
    assert wait_until(lambda: sub.samples_lost == 5, 5.0), sub.samples_lost
    time.sleep(1.2)  # repeated heartbeats announce nothing new
    assert got == [0, 1] and sub.samples_lost == 5
    assert [e.count for e in ev if isinstance(e, SampleLost)] == [2, 3]


@pytest.mark.system
def test_concurrent_puts_keep_sequence_gap_free(fleet):
    client, _ = fleet
    a, b = client("a"), client("b")
    got = []
    sub = b.subscriber("zfleet/t/cc/a", SharedState, TABLE6, lambda m, k: got.append(m.k))
    pub = a.publisher("zfleet/t/cc/a", TABLE6)
    time.sleep(0.3)

    def burst(base):
        for k in range(300):
            pub.put(_st(base + k))

    threads = [threading.Thread(target=burst, args=(1000 * i,)) for i in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert wait_until(lambda: len(got) == 1200)
    assert pub.flush(5.0)  # the sender thread counts `sent` after Zenoh's put returns
    assert pub.sequence == pub.sent == 1200 and sub.samples_lost == 0


@pytest.mark.system
def test_attachment_carries_writer_and_strength(fleet):
    client, _ = fleet
    a, b = client("a"), client("b")
    infos: list[SampleInfo] = []
    keys = []
    q = LEADER.replace(ownership_strength=7, deadline=None)
    b.subscriber(
        "zfleet/t/att/*",
        SharedState,
        q,
        lambda m, k: keys.append(k),
        info_callback=lambda m, i: infos.append(i),
    )
    pub = a.publisher("zfleet/t/att/x", q)
    time.sleep(0.3)
    t0 = time.time()
    pub.put(_st(1))
    pub.put(_st(2))
    assert wait_until(lambda: len(infos) == 2)
    assert keys == ["zfleet/t/att/x"] * 2
    assert {(i.key, i.writer, i.strength) for i in infos} == {("zfleet/t/att/x", pub.id, 7)}
    assert all(i.source_time is not None and abs(i.source_time - t0) < 2.0 for i in infos)


@pytest.mark.system
def test_fixed_key_reader_gets_its_key(fleet):
    client, _ = fleet
    a, b = client("a"), client("b")
    keys = []
    sub = b.subscriber("zfleet/t/fk/a", SharedState, DEFAULT, lambda m, k: keys.append(k))
    pub = a.publisher("zfleet/t/fk/a", DEFAULT)
    time.sleep(0.3)
    pub.put(_st(5))
    assert wait_until(lambda: keys == ["zfleet/t/fk/a"])
    assert sub.latest("zfleet/t/fk/a").k == 5 and sub.keys() == ["zfleet/t/fk/a"]


@pytest.mark.system
def test_manual_lease_writer_side_and_reader_side(fleet):
    """MANUAL_BY_TOPIC: the writer raises liveliness_lost after a silent lease; a reader that
    only learns the lease from the writer's token marks it not alive, and alive again on its
    next sample."""
    client, _ = fleet
    a, b = client("a"), client("b")
    rev: list[QosEvent] = []
    wev: list[QosEvent] = []
    manual = QoSProfile(liveliness=Liveliness.MANUAL_BY_TOPIC, lease=0.2)
    sub = b.subscriber("zfleet/t/ml/a", SharedState, QoSProfile(), on_event=rev.append)
    pub = a.publisher("zfleet/t/ml/a", manual, on_event=wev.append)
    assert wait_until(lambda: any(isinstance(e, LivelinessChanged) and e.alive for e in rev))
    pub.put(_st(1))
    assert wait_until(lambda: sub.latest("zfleet/t/ml/a") is not None)
    assert wait_until(lambda: any(isinstance(e, LivelinessLost) for e in wev), 2.0)
    assert wait_until(
        lambda: any(
            isinstance(e, LivelinessChanged) and not e.alive and e.reason == "lease expired"
            for e in rev
        ),
        2.0,
    )
    pub.put(_st(2))
    assert wait_until(
        lambda: any(
            isinstance(e, LivelinessChanged) and e.alive and e.reason == "sample after lease expiry"
            for e in rev
        )
    )
    assert pub.liveliness_lost == 1 and sub.not_alive_count == 1


@pytest.mark.unit
def test_arbiter_owner_fast_path():
    arb = OwnershipArbiter()
    accept, change = arb.offer("k", "b", 3, 0.0)
    assert accept and change is not None and change.owner == "b"
    assert arb.offer("k", "b", 3, 1.0) == (True, None)
    accept, change = arb.offer("k", "a", 5, 1.1)
    assert accept and change is not None and change.owner == "a"
    assert arb.offer("k", "b", 3, 1.15) == (False, None)
    assert arb.offer("k", "a", 5, 1.2) == (True, None)
    accept, change = arb.offer("k", "a", 1, 1.3)  # the owner weakened: re-arbitrated
    assert not accept and change is not None and change.owner == "b"


@pytest.mark.system
def test_liveliness_query_finds_tokens_the_watcher_does_not_have(fleet):
    """The world re-queries agent tokens while it waits (a partial subscription history at
    scale); query() adds what exists and reports it through on_change."""
    client, _ = fleet
    a, b = client("a"), client("b")
    a.declare_token("zfleet/t/alive/agent/a1")
    changes: list[tuple[str, bool]] = []
    watcher = b.liveliness("zfleet/t/alive/agent/*", lambda k, up: changes.append((k, up)))
    assert wait_until(lambda: "zfleet/t/alive/agent/a1" in watcher.alive)
    with watcher._cond:
        watcher.alive.clear()  # as if the history reply had been lost
    changes.clear()
    # one liveliness get can come back empty on a loaded machine (its reply late): the world
    # re-queries every 2 s, so does this, and the token must be found exactly once
    found: set[str] = set()
    end = time.monotonic() + 10
    while not found and time.monotonic() < end:
        found = watcher.query()
    assert found == {"zfleet/t/alive/agent/a1"}
    assert "zfleet/t/alive/agent/a1" in watcher.alive
    assert changes == [("zfleet/t/alive/agent/a1", True)]
    assert watcher.query() == set()  # nothing new the second time


_MANY_TOKENS = """
import sys, time
from zfleet.middleware.dds.pubsub import Node
from zfleet.middleware.dds.session import open_router, open_session
router, eps = open_router()
a = open_session("client", connect=eps)
tokens = [a.liveliness().declare_token(f"zfleet/t/alive/agent/a{i}") for i in range(400)]
node = Node(open_session("client", connect=eps), "w", callbacks="direct")
watcher = node.liveliness("zfleet/t/alive/agent/*")
end = time.monotonic() + 20
while len(watcher.alive) < 400 and time.monotonic() < end:
    time.sleep(0.05)
watcher.alive.clear()
# one Zenoh liveliness get can come back partial (raw zenoh too, measured): query again, as the
# world does every 2 s while agents are missing
end = time.monotonic() + 20
queries = 0
while len(watcher.alive) < 400 and time.monotonic() < end:
    watcher.query()
    queries += 1
print("found", len(watcher.alive), "queries", queries, flush=True)
node.close(); a.close(); router.close()
"""


@pytest.mark.system
def test_liveliness_query_with_more_tokens_than_a_channel_holds(tmp_path):
    """400 tokens known to the querying session: with zenoh-python's default 256-slot reply
    channel, get() filled it under the session's lock and the session froze for good (the N =
    500 "world went away", issue 9). In a subprocess, so a regression cannot hang the suite."""
    script = tmp_path / "many.py"
    script.write_text(_MANY_TOKENS)
    try:
        out = subprocess.run(
            [sys.executable, str(script)], capture_output=True, text=True, timeout=60
        )
    except subprocess.TimeoutExpired:
        pytest.fail("Liveliness.query hung with 400 tokens (no exit within 60 s)")
    assert out.returncode == 0, out.stderr[-2000:]
    words = out.stdout.split()
    assert words[:2] == ["found", "400"], out.stdout


@pytest.mark.system
def test_discovery_watches_only_the_entitys_keys(fleet):
    """QoS discovery grows with edges: an exact key watches its own tokens and its
    last-chunk wildcard's; a wildcard key watches everything."""
    from zfleet.middleware.dds.discovery import DISCOVERY_ROOT, discovery_patterns

    assert discovery_patterns("zfleet/f/shared/auv1") == (
        f"{DISCOVERY_ROOT}/zfleet/f/shared/auv1/*/*/*",
        f"{DISCOVERY_ROOT}/zfleet/f/shared/~/*/*/*",
    )
    assert discovery_patterns("zfleet/f/cmd/*") == (f"{DISCOVERY_ROOT}/**",)
    client, _ = fleet
    a, b, c = client("a"), client("b"), client("c")
    a.publisher("zfleet/t/dw/x", TABLE6)
    c.publisher("zfleet/t/dw/other", TABLE6)  # not b's business
    b.subscriber("zfleet/t/dw/x", SharedState, TABLE6)

    def keys(node):
        return {v[3] for v in list(node._known.values())}

    assert wait_until(lambda: "zfleet/t/dw/x" in keys(b)), b._known
    time.sleep(0.3)
    assert "zfleet/t/dw/other" not in keys(b), b._known
    w = client("w")
    w.subscriber("zfleet/t/dw/*", SharedState, TABLE6)  # the world's kind of reader
    assert wait_until(lambda: "zfleet/t/dw/other" in keys(w))
    # a's writer sees w's wildcard reader
    assert wait_until(lambda: "zfleet/t/dw/*" in keys(a)), a._known
