"""Typed QoS events (DDS "communication statuses") raised by publishers and subscribers.

Each event is a msgspec Struct tagged by ``event`` (``deadline_missed``, ...), so
``msgspec.json.encode(ev)`` gives ``{"event": "deadline_missed", "policy": "deadline", ...}``.
They reach the optional ``on_event(event)`` callback of a publisher / subscriber and are counted
in ``node.counters`` under their tag.
"""

from __future__ import annotations

from typing import Literal

import msgspec

Side = Literal["writer", "reader"]


class QosEvent(msgspec.Struct, frozen=True, kw_only=True, tag_field="event"):
    """Base of all events: the local entity's side, its key, and the policy concerned."""

    side: Side
    key: str
    policy: str
    t: float = 0.0  # time.time() when raised


class DeadlineMissed(QosEvent, frozen=True, kw_only=True, tag="deadline_missed"):
    """No sample on ``key`` for longer than ``deadline`` (writer: offered, reader: requested)."""

    deadline: float
    total_count: int
    writer: str = ""


class LivelinessChanged(QosEvent, frozen=True, kw_only=True, tag="liveliness_changed"):
    """A matched writer became alive or not alive (token appeared/went, or lease expired)."""

    writer: str
    alive: bool
    alive_count: int
    not_alive_count: int
    reason: str = ""


class LivelinessLost(QosEvent, frozen=True, kw_only=True, tag="liveliness_lost"):
    """A MANUAL_BY_TOPIC writer did not publish within its lease."""

    lease: float
    total_count: int


class OwnershipChanged(QosEvent, frozen=True, kw_only=True, tag="ownership_changed"):
    """The owner of an EXCLUSIVE instance changed (``owner`` empty: nobody owns it now)."""

    previous: str
    owner: str
    strength: int
    reason: str = ""


class IncompatibleQos(QosEvent, frozen=True, kw_only=True, tag="incompatible_qos"):
    """A remote entity on an intersecting key has a QoS that fails the RxO rules."""

    remote: str
    remote_key: str
    policies: tuple[str, ...]
    offered: str
    requested: str
    total_count: int


class SampleLost(QosEvent, frozen=True, kw_only=True, tag="sample_lost"):
    """Samples detected missing and not recovered. Reader side: a sequence gap (or a writer's
    heartbeat past the last sample seen). Writer side (RELIABLE + KEEP_ALL): a reader reported
    ``count`` samples missing that the writer had handed to Zenoh (a link cut while they were
    on their way); ``reader`` names it. Samples the writer refused itself are not in it."""

    writer: str
    count: int
    total_count: int
    reader: str = ""


class LifespanExpired(QosEvent, frozen=True, kw_only=True, tag="lifespan_expired"):
    """A sample arrived (or was replayed) older than its lifespan and was dropped."""

    writer: str
    age: float
    lifespan: float


class BlockingTimeout(QosEvent, frozen=True, kw_only=True, tag="blocking_timeout"):
    """A RELIABLE + KEEP_ALL writer's history stayed full for ``max_blocking_time``
    (congestion: a slow or frozen reader): the put waited ``blocked`` seconds and the sample
    was refused (DDS RETCODE_TIMEOUT). Its sequence number ``seq`` is spent, so readers count
    it in ``sample_lost``; ``pending`` samples were in the history then."""

    blocked: float
    max_blocking_time: float
    total_count: int
    seq: int = 0
    pending: int = 0


AnyEvent = (
    DeadlineMissed
    | LivelinessChanged
    | LivelinessLost
    | OwnershipChanged
    | IncompatibleQos
    | SampleLost
    | LifespanExpired
    | BlockingTimeout
)


def event_name(ev: QosEvent) -> str:
    """The tag of an event (``deadline_missed``, ...), also its counter name."""
    return str(type(ev).__struct_config__.tag)
