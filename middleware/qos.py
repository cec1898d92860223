"""Quality of service in DDS / rclpy vocabulary, and its mapping onto Zenoh.

A :class:`QoSProfile` reads like an ``rclpy.qos.QoSProfile``; :mod:`zfleet.middleware.pubsub`
is the only place that turns it into Zenoh settings (see docs/QOS.md for the table).
"""

from __future__ import annotations

from enum import StrEnum

import msgspec


class Reliability(StrEnum):
    BEST_EFFORT = "BEST_EFFORT"
    RELIABLE = "RELIABLE"


class Durability(StrEnum):
    VOLATILE = "VOLATILE"
    TRANSIENT_LOCAL = "TRANSIENT_LOCAL"


class History(StrEnum):
    KEEP_LAST = "KEEP_LAST"
    KEEP_ALL = "KEEP_ALL"


class QoSProfile(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """A DDS-style QoS profile.

    ``depth`` counts samples kept per instance (per key) under KEEP_LAST, and the number of
    samples a TRANSIENT_LOCAL writer keeps for late joiners.
    """

    reliability: Reliability = Reliability.RELIABLE
    durability: Durability = Durability.VOLATILE
    history: History = History.KEEP_LAST
    depth: int = 1

    def __post_init__(self) -> None:
        if self.depth < 1:
            raise ValueError(f"qos depth must be >= 1, got {self.depth}")

    @property
    def blocks_when_congested(self) -> bool:
        """RELIABLE + KEEP_ALL must not lose samples: the writer blocks instead of dropping."""
        return self.reliability is Reliability.RELIABLE and self.history is History.KEEP_ALL


# The paper's Table 6: what every agent uses for the shared states.
TABLE6 = QoSProfile(
    reliability=Reliability.RELIABLE,
    durability=Durability.VOLATILE,
    history=History.KEEP_ALL,
)
# Latest value only, never blocks the writer: sensor-like streams and observers' feeds.
SENSOR_DATA = QoSProfile(reliability=Reliability.BEST_EFFORT, history=History.KEEP_LAST, depth=1)
# Late joiners get the last value at once (obstacles, scenario, status).
LATCHED = QoSProfile(
    reliability=Reliability.RELIABLE,
    durability=Durability.TRANSIENT_LOCAL,
    history=History.KEEP_LAST,
    depth=1,
)
# Lock-step control traffic: every sample matters, in order.
CONTROL = QoSProfile(reliability=Reliability.RELIABLE, history=History.KEEP_ALL)

PROFILES: dict[str, QoSProfile] = {
    "table6": TABLE6,
    "sensor_data": SENSOR_DATA,
    "latched": LATCHED,
    "control": CONTROL,
}


def profile(name: str) -> QoSProfile:
    """The named profile, or ValueError listing the known names."""
    try:
        return PROFILES[name]
    except KeyError:
        raise ValueError(f"unknown QoS profile {name!r}; known: {', '.join(PROFILES)}") from None
