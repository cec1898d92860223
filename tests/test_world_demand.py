"""The world's live metrics are computed and put only while someone reads them (real Zenoh
sessions through a router on loopback): an unwatched run pays nothing for them, an observer
gets every sample from the moment its subscription matches, with the recorder's values."""

from __future__ import annotations

import time
from collections.abc import Callable

import pytest

from zfleet.launch.scenario import load, world_spec
from zfleet.middleware.dds.pubsub import Node
from zfleet.middleware.dds.session import open_router, open_session
from zfleet.middleware.fleet.messages import MetricsSample
from zfleet.middleware.fleet.topics import topic_profile
from zfleet.world.server import WorldServer

pytestmark = [pytest.mark.system, pytest.mark.timeout(60)]


def _until(cond: Callable[[], bool], timeout: float = 10.0) -> bool:
    end = time.monotonic() + timeout
    while not cond() and time.monotonic() < end:
        time.sleep(0.02)
    return cond()


def test_live_metrics_are_put_only_while_a_reader_matches(tmp_path):
    spec = world_spec(load("containment"))
    router, endpoints = open_router()
    world = Node(open_session("client", connect=endpoints), "world", callbacks="direct")
    reader = Node(open_session("client", connect=endpoints), "test-reader")
    try:
        server = WorldServer(world, spec, tmp_path)
        server.recorder.open()
        every = server._metrics_every
        assert every == 10  # 0.1 s at dt = 0.01
        k = 0

        def run(ticks: int) -> None:
            # no agent is up: each tick publishes, records and integrates without waiting
            nonlocal k
            for _ in range(ticks):
                server._step(k, k * spec.dt, 0.0)
                k += 1

        assert not server._metrics_demand.wanted
        run(2 * every)
        assert world.counters.snapshot().get("put_errors", 0) == 0
        got: list[MetricsSample] = []
        sub = reader.subscriber(
            server.keys.metrics,
            MetricsSample,
            topic_profile(spec.qos, "metrics"),
            lambda m, _k: got.append(m),
        )
        assert _until(lambda: server._metrics_demand.wanted)
        start = k
        run(2 * every + 1)  # its last tick is a metrics tick
        assert _until(lambda: len(got) == 3), got
        assert [m.k for m in got] == [start, start + every, start + 2 * every]
        # the last sample carries the recorder's metrics of that tick's state, to the bit
        last = server.recorder.instant()
        assert {f: getattr(got[-1], f) for f in last} == last
        sub.undeclare()
        assert _until(lambda: not server._metrics_demand.wanted)
        n = len(got)
        run(2 * every)
        time.sleep(0.3)
        assert len(got) == n  # nobody reads: nothing computed, nothing put
    finally:
        reader.close()
        world.close()
        router.close()
