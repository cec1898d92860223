"""HostFeeds (issue 9): a host's agents on one session get the world-wide topics from one
subscription each; an agent added late gets the latest values at once."""

from __future__ import annotations

import threading
from types import SimpleNamespace
from typing import Any

import pytest

from zfleet.agents.host import HostFeeds
from zfleet.middleware.dds.qos import CONTROL
from zfleet.middleware.fleet.faults import Fault
from zfleet.middleware.fleet.keys import FleetKeys
from zfleet.middleware.fleet.messages import (
    ChaosRequest,
    Obstacle,
    Obstacles,
    Roster,
    WorldStatus,
)
from zfleet.middleware.fleet.topics import topic_profile

from .conftest import wait_until

pytestmark = pytest.mark.system


class _Sink:
    """What HostFeeds calls on an agent."""

    def __init__(self) -> None:
        self.obstacles: list[int] = []
        self.status: list[str] = []
        self.world: list[tuple[str, bool]] = []
        self.agents: list[tuple[str, bool]] = []
        self.chaos: list[str] = []
        self.rosters: list[int] = []
        self.lock = threading.Lock()

    def _on_obstacles(self, msg: Obstacles, _key: str) -> None:
        with self.lock:
            self.obstacles.append(len(msg.obstacles))

    def _on_status(self, msg: WorldStatus, _key: str) -> None:
        with self.lock:
            self.status.append(msg.state)

    def _on_world_alive(self, key: str, up: bool) -> None:
        with self.lock:
            self.world.append((key, up))

    def _on_agent_alive(self, key: str, up: bool) -> None:
        with self.lock:
            self.agents.append((key, up))

    def _on_chaos(self, msg: ChaosRequest, _key: str) -> None:
        with self.lock:
            self.chaos.append(msg.fault.kind)

    def _on_roster(self, msg: Roster, _key: str) -> None:
        with self.lock:
            self.rosters.append(msg.k)


def host_feeds(client, fleet: str) -> tuple[FleetKeys, HostFeeds, Any]:  # noqa: ANN001
    """A fleet's keys, and a HostFeeds on a new direct-callback node of ``client`` (the node)."""
    host = client("host", callbacks="direct")
    spec = SimpleNamespace(fleet=fleet, qos={})
    return FleetKeys(fleet), HostFeeds(host, spec), host  # type: ignore[arg-type]


def test_one_subscription_fans_out_and_late_agents_get_the_latest(fleet):
    client, _ = fleet
    keys, feeds, _ = host_feeds(client, "feeds")
    early, late = _Sink(), _Sink()
    feeds.add(early)  # type: ignore[arg-type]
    world = client("world")
    obstacles = world.publisher(keys.obstacles, topic_profile({}, "obstacles"))
    status = world.publisher(keys.status, topic_profile({}, "status"))
    world.declare_token(keys.alive("world", "world"))
    neighbour = client("auv9")
    token = neighbour.declare_token(keys.alive("agent", "auv9"))
    two = Obstacles(
        obstacles=(
            Obstacle(center=(1.0, 2.0, 0.0), radius=1.0),
            Obstacle(center=(5.0, 2.0, 0.0), radius=0.5),
        )
    )
    assert wait_until(
        lambda: (
            obstacles.put(two),
            status.put(WorldStatus(state="running")),
            bool(early.obstacles and early.status and early.world and early.agents),
        )[-1],
        timeout=10.0,
    )
    assert early.obstacles[-1] == 2 and early.status[-1] == "running"
    assert early.world[-1] == (keys.alive("world", "world"), True)
    feeds.add(late)  # type: ignore[arg-type]
    assert late.obstacles == [2] and late.status == ["running"]
    assert late.world == [(keys.alive("world", "world"), True)]
    assert early.agents == late.agents == [(keys.alive("agent", "auv9"), True)]
    token.undeclare()  # a neighbour leaving reaches every agent of the host
    assert wait_until(
        lambda: early.agents[-1] == late.agents[-1] == (keys.alive("agent", "auv9"), False),
        timeout=10.0,
    )
    status.put(WorldStatus(state="done"))
    assert wait_until(
        lambda: early.status[-1] == "done" and late.status[-1] == "done", timeout=10.0
    )


def test_chaos_and_rosters_reach_every_agent_from_one_reader_each(fleet):
    """One chaos and one roster reader per host (not per agent); an agent added later gets
    the latest roster (the world's whole view) but not an earlier chaos request (an event)."""
    client, _ = fleet
    keys, feeds, host = host_feeds(client, "feeds3")
    a, b = _Sink(), _Sink()
    feeds.add(a)  # type: ignore[arg-type]
    feeds.add(b)  # type: ignore[arg-type]
    world = client("world")
    chaos = world.publisher(keys.chaos, CONTROL)
    roster = world.publisher(keys.roster, CONTROL)
    drop = ChaosRequest(
        fault=Fault(kind="drop", start=1.0, duration=1.0, links=("auv1->*",), rate=0.5),
        origin="test",
    )
    assert wait_until(
        lambda: (
            chaos.put(drop),
            roster.put(Roster(k=7, absent=("auv2",))),
            bool(a.chaos and b.chaos and a.rosters and b.rosters),
        )[-1],
        timeout=10.0,
    )
    assert set(a.chaos) == set(b.chaos) == {"drop"} and a.rosters[-1] == b.rosters[-1] == 7
    readers = [e for e in host._entities if getattr(e, "key", None) in (keys.chaos, keys.roster)]
    assert sorted(e.key for e in readers) == sorted([keys.chaos, keys.roster])
    late = _Sink()
    feeds.add(late)  # type: ignore[arg-type]
    assert late.rosters == [7] and late.chaos == []
