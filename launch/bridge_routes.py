"""What ``zfleet bridge dds`` maps (docs/INTEROP.md): the fleet -> DDS routes, the DDS writer
that mirrors one fleet writer, and the leaders a scenario lets the outside drive."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from zfleet.middleware.dds.qos import LATCHED, QoSProfile
from zfleet.middleware.fleet.keys import FleetKeys
from zfleet.middleware.fleet.messages import (
    ClockTick,
    MetricsSample,
    Obstacles,
    ScenarioSummary,
    SharedState,
    VehicleState,
    WorldStatus,
)
from zfleet.middleware.fleet.topics import topic_profile

from . import bridge_msgs as bm


def external_leaders(summary: ScenarioSummary) -> list[str]:
    """The leaders of a running scenario that are driven from outside (``external = true`` in
    the scenario TOML the world publishes)."""
    import tomllib

    try:
        vehicles = tomllib.loads(summary.toml).get("vehicles", [])
    except tomllib.TOMLDecodeError:
        return []
    return [
        str(v["id"])
        for v in vehicles
        if isinstance(v, dict)
        and v.get("external") is True
        and v.get("role") == "leader"
        and "id" in v
    ]


@dataclass(frozen=True)
class Route:
    """One fleet topic mapped to DDS: the fleet key expression it reads, the profile of the
    bridge's Zenoh reader (also the QoS assumed for a writer not discovered yet), the ROS name
    of a fleet key, the ROS type, the conversion, and whether the bridge latches it
    (TRANSIENT_LOCAL, ``depth`` samples; None: ``--depth``)."""

    what: str
    pattern: str
    msg_type: type
    profile: QoSProfile
    ros_name: Callable[[str], str]
    ros_type: Any
    convert: Callable[[Any], Any]
    latched: bool = False
    depth: int | None = None


def routes(fleet: str, keys: FleetKeys, types: Any, extra: Any) -> list[Route]:
    """The fleet -> DDS table (docs/INTEROP.md)."""
    last = FleetKeys.last_chunk
    q = topic_profile
    return [
        Route(
            "odom",
            keys.state("*"),
            VehicleState,
            q({}, "state"),
            lambda k: bm.odom_topic(fleet, last(k)),
            types.Odometry,
            lambda m: bm.odometry(m, types),
            latched=True,
        ),
        Route(
            "shared",
            keys.shared("*"),
            SharedState,
            q({}, "shared"),
            lambda k: bm.vehicle_topic(fleet, last(k), "shared"),
            types.Odometry,
            lambda m: bm.shared_odometry(m, types),
        ),
        Route(
            "clock",
            keys.clock,
            ClockTick,
            q({}, "clock"),
            lambda _k: "/clock",
            types.Clock,
            lambda m: bm.clock(m.t, types),
        ),
        Route(
            "obstacles",
            keys.obstacles,
            Obstacles,
            LATCHED,
            lambda _k: bm.fleet_topic(fleet, "obstacles"),
            types.MarkerArray,
            lambda m: bm.markers(m, types),
            latched=True,
            depth=1,
        ),
        Route(
            "metrics",
            keys.metrics,
            MetricsSample,
            q({}, "metrics"),
            lambda _k: bm.fleet_topic(fleet, "metrics"),
            extra.DiagnosticArray,
            lambda m: bm.metrics_diagnostics(fleet, m, extra, types),
        ),
        Route(
            "status",
            keys.status,
            WorldStatus,
            LATCHED,
            lambda _k: bm.fleet_topic(fleet, "status"),
            extra.DiagnosticArray,
            lambda m: bm.status_diagnostics(fleet, m, extra, types),
            latched=True,
            depth=1,
        ),
    ]


class Undiscovered(Exception):
    """A sample of a fleet writer whose discovery token has not been seen."""


class Mirror:
    """The DDS writer of one fleet writer on one key, and the profile it mirrors."""

    __slots__ = ("profile", "provisional", "route", "strength", "writer")

    def __init__(self, route: Route, writer: Any, profile: QoSProfile, provisional: bool) -> None:
        self.route, self.writer, self.profile = route, writer, profile
        self.provisional = provisional  # made before the fleet writer's token was seen
        self.strength = profile.ownership_strength
