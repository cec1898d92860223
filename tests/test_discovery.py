"""Shared QoS discovery (issue 9): the nodes of one session watch the discovery tokens through
one liveliness subscription, and each change still reaches exactly the entities it concerns."""

from __future__ import annotations

import logging
import time

import pytest

from zfleet.middleware.dds.discovery import WATCH_ALL, Discovery
from zfleet.middleware.dds.events import IncompatibleQos, QosEvent
from zfleet.middleware.dds.pubsub import Node
from zfleet.middleware.dds.qos import SENSOR_DATA
from zfleet.middleware.dds.ratelimit import RateLimitedLog
from zfleet.middleware.dds.session import open_session
from zfleet.middleware.fleet.messages import SharedState
from zfleet.middleware.fleet.topics import TABLE6

from .conftest import wait_until


def _hub(session) -> Discovery:
    return Discovery(session, RateLimitedLog(logging.getLogger("test.discovery")), watch_all=True)


@pytest.mark.system
def test_shared_discovery_one_subscription_and_right_entities(fleet):
    client, eps = fleet
    session = open_session("client", connect=eps)
    hub = _hub(session)
    nodes = [Node(session, f"n{i}", owns_session=False, discovery=hub) for i in range(3)]
    try:
        events: dict[str, list[QosEvent]] = {"x": [], "y": [], "all": []}
        # three nodes of one host: readers on two exact keys and on a wildcard
        nodes[0].subscriber("zfleet/t/sd/x", SharedState, TABLE6, on_event=events["x"].append)
        nodes[1].subscriber("zfleet/t/sd/y", SharedState, TABLE6, on_event=events["y"].append)
        nodes[2].subscriber("zfleet/t/sd/*", SharedState, TABLE6, on_event=events["all"].append)
        assert list(hub._subs) == [WATCH_ALL]  # one subscription for every entity
        # a remote best-effort writer on x: incompatible with the reliable readers of x and *
        remote = client("remote")
        remote.publisher("zfleet/t/sd/x", SENSOR_DATA)
        assert wait_until(lambda: events["x"] and events["all"], timeout=10.0)
        time.sleep(0.3)
        assert [type(e) for e in events["x"]] == [IncompatibleQos]
        assert [type(e) for e in events["all"]] == [IncompatibleQos]
        assert events["y"] == []  # y's reader is not told of x's writer
        # an entity added later is told of the tokens already known
        late: list[QosEvent] = []
        nodes[1].subscriber("zfleet/t/sd/x", SharedState, TABLE6, on_event=late.append)
        assert [type(e) for e in late] == [IncompatibleQos]
        # the nodes of the host see each other's entities too
        mine = nodes[0].publisher("zfleet/t/sd/y", SENSOR_DATA)
        assert wait_until(lambda: len(events["y"]) == 1, timeout=10.0)
        assert events["y"][0].remote == mine.id  # type: ignore[attr-defined]
        # a wildcard token (the world's kind of reader) reaches the exact writers it covers
        wev: list[QosEvent] = []
        w = nodes[0].publisher("zfleet/t/sd/z", SENSOR_DATA, on_event=wev.append)
        far = remote.subscriber("zfleet/t/sd/*", SharedState, TABLE6)
        # (n2's local wildcard reader reaches w at once; wait for the remote one)
        assert wait_until(lambda: far.id in {e.remote for e in wev}, timeout=10.0)  # type: ignore[attr-defined]
        assert all(e.remote_key == "zfleet/t/sd/*" for e in wev)  # type: ignore[attr-defined]
        assert w.id not in {e.remote for e in wev}  # type: ignore[attr-defined]
        # a gone token is forgotten
        gone = {
            far.id,
            next(v[1] for v in hub.known.values() if v[3] == "zfleet/t/sd/x" and v[0] == "w"),
        }
        remote.close()
        assert wait_until(
            lambda: not any(v[1] in gone for v in list(hub.known.values())), timeout=10.0
        ), hub.known
    finally:
        for n in nodes:
            n.close()
        hub.close()
        session.close()


@pytest.mark.system
def test_node_close_leaves_a_shared_discovery_running(fleet):
    client, eps = fleet
    session = open_session("client", connect=eps)
    hub = _hub(session)
    a = Node(session, "a", owns_session=False, discovery=hub)
    b = Node(session, "b", owns_session=False, discovery=hub)
    try:
        got: list[QosEvent] = []
        a.subscriber("zfleet/t/sc/x", SharedState, TABLE6)
        b.subscriber("zfleet/t/sc/x", SharedState, TABLE6, on_event=got.append)
        a.close()  # one node leaves: the host's subscription stays, and so does b
        assert hub._subs and not hub._closed
        client("remote").publisher("zfleet/t/sc/x", SENSOR_DATA)
        assert wait_until(lambda: got, timeout=10.0)
    finally:
        b.close()
        hub.close()
        session.close()


@pytest.mark.unit
def test_token_layout_round_trips_and_rejects_garbage():
    from zfleet.middleware.dds.discovery import parse_token, token_key
    from zfleet.middleware.fleet.topics import LEADER

    tok = token_key("w", "0123abcd.7", LEADER, "zfleet/f/leader/*")
    assert tok.startswith("@zfqos/zfleet/f/leader/~/w/")  # the key first, the id last
    assert parse_token(tok) == ("w", "0123abcd.7", LEADER, "zfleet/f/leader/*")
    for bad in (
        "@zfqos/x",
        "@other/k/w/R;V;A1;S0;-;-;A-/id",
        "@zfqos/k/q/R;V;A1;S0;-;-;A-/id",
        "@zfqos/k/w/garbage/id",
        "@zfqos/w/R;V;A1;S0;-;-;A-/id",
    ):
        try:
            parse_token(bad)
        except ValueError:
            continue
        raise AssertionError(f"accepted {bad!r}")
