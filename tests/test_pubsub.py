"""The typed pub/sub seam over real Zenoh sessions (router + clients on loopback)."""

import threading
import time

import msgspec
import pytest

from zfleet.middleware.dds.qos import LATCHED, QoSProfile
from zfleet.middleware.fleet.messages import Obstacle, Obstacles, SharedState
from zfleet.middleware.fleet.topics import TABLE6, profile

from .conftest import wait_until


def _state(k):
    return SharedState(k=k, t=k * 0.01, id="a", position=(1.0, 2.0, 3.0), velocity=(0, 0, 0))


@pytest.mark.system
def test_typed_roundtrip_in_order(fleet):
    client, _ = fleet
    a, b = client("a"), client("b")
    got = []
    b.subscriber("zfleet/t/shared/*", SharedState, TABLE6, lambda m, k: got.append((m, k)))
    pub = a.publisher("zfleet/t/shared/a", TABLE6)
    time.sleep(0.3)
    for k in range(100):
        pub.put(_state(k))
    assert wait_until(lambda: len(got) == 100)
    assert [m.k for m, _ in got] == list(range(100))
    assert got[0][1] == "zfleet/t/shared/a" and got[0][0].position == (1.0, 2.0, 3.0)


@pytest.mark.system
def test_bad_payloads_are_counted_never_raised(fleet):
    client, _ = fleet
    a, b = client("a"), client("b")
    got = []
    sub = b.subscriber("zfleet/t/shared/*", SharedState, TABLE6, lambda m, k: got.append(m))
    time.sleep(0.3)
    raw = a.session
    garbage = [
        b"",
        b"\xff\xfe",
        msgspec.msgpack.encode({"k": "x"}),
        msgspec.msgpack.encode(
            {"k": 1, "t": 0.0, "id": "a", "position": [1, 2], "velocity": [0, 0, 0]}
        ),
    ]
    for g in garbage:
        raw.put("zfleet/t/shared/a", g)
    pub = a.publisher("zfleet/t/shared/a", TABLE6)
    pub.put(_state(7))
    assert wait_until(lambda: len(got) == 1)
    assert wait_until(lambda: sub.decode_errors == len(garbage))
    assert b.counters.get("decode_errors") == len(garbage)


@pytest.mark.system
def test_callback_exception_is_counted(fleet):
    client, _ = fleet
    a, b = client("a"), client("b")

    def boom(m, k):
        raise RuntimeError("bug in user code")

    b.subscriber("zfleet/t/x", SharedState, TABLE6, boom)
    pub = a.publisher("zfleet/t/x", TABLE6)
    time.sleep(0.3)
    pub.put(_state(1))
    pub.put(_state(2))
    assert wait_until(lambda: b.counters.get("callback_errors") == 2)


@pytest.mark.system
def test_transient_local_late_joiner_gets_last_sample(fleet):
    client, _ = fleet
    a = client("a")
    pub = a.publisher("zfleet/t/world/obstacles", LATCHED)
    pub.put(Obstacles(obstacles=(Obstacle(center=(1.0, 2.0, 0.0), radius=3.0),)))
    time.sleep(0.3)
    late = client("late")
    got = []
    late.subscriber("zfleet/t/world/obstacles", Obstacles, LATCHED, lambda m, k: got.append(m))
    assert wait_until(lambda: len(got) == 1)
    assert got[0].obstacles[0].radius == 3.0


@pytest.mark.system
def test_keep_last_depth_per_key(fleet):
    client, _ = fleet
    a, b = client("a"), client("b")
    qos = QoSProfile(depth=3)
    sub = b.subscriber("zfleet/t/s/*", SharedState, qos)
    pa, pb = a.publisher("zfleet/t/s/a", qos), a.publisher("zfleet/t/s/b", qos)
    time.sleep(0.3)
    for k in range(10):
        pa.put(_state(k))
    pb.put(_state(99))
    assert wait_until(lambda: sub.latest("zfleet/t/s/b") is not None)
    assert wait_until(lambda: [m.k for m in sub.history("zfleet/t/s/a")] == [7, 8, 9])


@pytest.mark.system
def test_liveliness_tracks_tokens(fleet):
    client, _ = fleet
    a, b = client("a"), client("b")
    watcher = b.liveliness("@zfleet/t/alive/agent/*")
    a.declare_token("@zfleet/t/alive/agent/a")
    assert not watcher.wait_for({"@zfleet/t/alive/agent/a"}, 5.0)
    a.close()
    assert wait_until(lambda: "@zfleet/t/alive/agent/a" not in watcher.alive)


@pytest.mark.unit
def test_profiles_by_name_and_table6():
    t6 = profile("table6")
    assert (t6.reliability, t6.durability, t6.history) == ("RELIABLE", "VOLATILE", "KEEP_ALL")
    assert t6.blocks_when_congested
    with pytest.raises(ValueError, match="unknown QoS profile"):
        profile("nope")
    with pytest.raises(ValueError, match="depth"):
        QoSProfile(depth=0)


@pytest.mark.system
def test_threads_do_not_leak(fleet):
    before = threading.active_count()
    client, _ = fleet
    n = client("x")
    n.close()
    assert threading.active_count() <= before + 2
