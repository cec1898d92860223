"""The fleet's QoS: the paper's Table 6 and the other named profiles, and which profile each
fleet topic uses (a scenario's ``[qos]`` table overrides it per topic)."""

from __future__ import annotations

from ..dds.qos import (
    CONTROL,
    DEFAULT,
    LATCHED,
    SENSOR_DATA,
    Durability,
    History,
    Ownership,
    QoSProfile,
    Reliability,
)

# The paper's Table 6: what every agent uses for the shared states.
TABLE6 = QoSProfile(
    reliability=Reliability.RELIABLE,
    durability=Durability.VOLATILE,
    history=History.KEEP_ALL,
    ownership=Ownership.SHARED,
)

# Leader redundancy: the leader reference, owned by the strongest alive leader (strength is
# set per writer with ``LEADER.replace(ownership_strength=...)``); 0.5 s deadline.
LEADER = QoSProfile(
    reliability=Reliability.RELIABLE,
    history=History.KEEP_LAST,
    depth=1,
    ownership=Ownership.EXCLUSIVE,
    deadline=0.5,
)

PROFILES: dict[str, QoSProfile] = {
    "table6": TABLE6,
    "sensor_data": SENSOR_DATA,
    "latched": LATCHED,
    "control": CONTROL,
    "default": DEFAULT,
    "leader": LEADER,
}


def profile(name: str) -> QoSProfile:
    """The named profile, or ValueError listing the known names."""
    try:
        return PROFILES[name]
    except KeyError:
        raise ValueError(f"unknown QoS profile {name!r}; known: {', '.join(PROFILES)}") from None


# Which profile each fleet topic uses unless a scenario's [qos] table says otherwise.
TOPIC_DEFAULTS: dict[str, str] = {
    "state": "control",  # world -> agent, lock-step: nothing may be lost
    "cmd": "control",  # agent -> world
    "clock": "control",
    "diag": "control",
    "shared": "table6",  # agent <-> agent: the paper's Table 6
    "obstacles": "latched",  # late joiners get them
    "scenario": "latched",
    "status": "latched",
    "metrics": "sensor_data",
    "external": "sensor_data",  # outside -> an external leader: the latest command wins
}


def topic_profile(overrides: dict[str, str], topic: str) -> QoSProfile:
    """The profile of ``topic``: the scenario's choice, else TOPIC_DEFAULTS."""
    return profile(overrides.get(topic, TOPIC_DEFAULTS[topic]))
