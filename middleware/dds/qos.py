"""Quality of service in DDS / rclpy vocabulary, and its mapping onto Zenoh.

A :class:`QoSProfile` reads like an ``rclpy.qos.QoSProfile``; :mod:`zfleet.middleware.dds.pubsub`
is the only place that turns it into Zenoh settings (see docs/QOS.md for the table).

Times are in seconds; ``None`` means infinite (DDS ``DURATION_INFINITE``).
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


class Ownership(StrEnum):
    SHARED = "SHARED"
    EXCLUSIVE = "EXCLUSIVE"


class Liveliness(StrEnum):
    AUTOMATIC = "AUTOMATIC"
    MANUAL_BY_TOPIC = "MANUAL_BY_TOPIC"


# RESOURCE_LIMITS max_samples of a TRANSIENT_LOCAL + KEEP_ALL writer when the profile leaves it
# unset: the most samples it keeps for late joiners (DDS's default is LENGTH_UNLIMITED; a
# history without a bound is a memory leak in a process that runs for days).
DEFAULT_MAX_SAMPLES = 1000


class QoSProfile(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """A DDS-style QoS profile.

    ``depth`` counts samples kept per instance (per key) under KEEP_LAST, and the number of
    samples a TRANSIENT_LOCAL KEEP_LAST writer keeps for late joiners. ``max_samples`` is DDS
    RESOURCE_LIMITS / DURABILITY_SERVICE ``max_samples``: the bound on a KEEP_ALL history (what a
    TRANSIENT_LOCAL KEEP_ALL writer keeps for late joiners, what a KEEP_ALL reader asks of
    them; ``None``: :data:`DEFAULT_MAX_SAMPLES`; also the bound of a RELIABLE + KEEP_ALL
    writer's history of samples not yet handed to Zenoh). ``max_blocking_time`` (DDS
    RELIABILITY ``max_blocking_time``, default 100 ms as in DDS) is the longest a RELIABLE +
    KEEP_ALL writer's ``put`` waits for room in a full history before it refuses the sample
    (``False``, a ``blocking_timeout`` event; readers count it in ``sample_lost``).
    ``ownership_strength`` only matters for EXCLUSIVE writers. ``deadline``: the longest gap
    between two samples of one key (writer: promised; reader: requested). ``lifespan``: a
    sample older than this (by its source timestamp) is never delivered. ``lease``: under
    MANUAL_BY_TOPIC a writer that publishes nothing for this long is not alive; under
    AUTOMATIC the Zenoh transport lease applies (see :func:`lease_overrides`).
    """

    reliability: Reliability = Reliability.RELIABLE
    durability: Durability = Durability.VOLATILE
    history: History = History.KEEP_LAST
    depth: int = 1
    max_blocking_time: float = 0.1
    ownership: Ownership = Ownership.SHARED
    ownership_strength: int = 0
    deadline: float | None = None
    lifespan: float | None = None
    liveliness: Liveliness = Liveliness.AUTOMATIC
    lease: float | None = None
    max_samples: int | None = None

    def __post_init__(self) -> None:
        if self.depth < 1:
            raise ValueError(f"qos depth must be >= 1, got {self.depth}")
        if self.max_samples is not None and self.max_samples < 1:
            raise ValueError(f"qos max_samples must be >= 1 or None, got {self.max_samples}")
        if self.max_blocking_time < 0:
            raise ValueError(f"qos max_blocking_time must be >= 0, got {self.max_blocking_time}")
        for name in ("deadline", "lifespan", "lease"):
            value = getattr(self, name)
            if value is not None and value <= 0:
                raise ValueError(f"qos {name} must be > 0 seconds or None, got {value}")

    @property
    def blocks_when_congested(self) -> bool:
        """RELIABLE + KEEP_ALL must not lose samples: the writer blocks instead of dropping."""
        return self.reliability is Reliability.RELIABLE and self.history is History.KEEP_ALL

    @property
    def history_bound(self) -> int:
        """How many samples per key this history keeps: ``depth`` under KEEP_LAST, the
        RESOURCE_LIMITS ``max_samples`` under KEEP_ALL."""
        if self.history is History.KEEP_LAST:
            return self.depth
        return self.max_samples if self.max_samples is not None else DEFAULT_MAX_SAMPLES

    def replace(self, **changes: object) -> QoSProfile:
        """A copy with some policies changed (``msgspec.structs.replace``)."""
        return msgspec.structs.replace(self, **changes)

    # ---- wire form (carried in discovery liveliness tokens: one key chunk, no '/') ------------
    def to_token(self) -> str:
        """A compact single-key-chunk encoding, e.g. ``R;V;A0;S0;d-;l-;A-``."""

        def t(v: float | None) -> str:
            return "-" if v is None else repr(float(v))

        hist = "A0" if self.history is History.KEEP_ALL else f"L{self.depth}"
        own = f"X{self.ownership_strength}" if self.ownership is Ownership.EXCLUSIVE else "S0"
        liv = "M" if self.liveliness is Liveliness.MANUAL_BY_TOPIC else "A"
        return ";".join(
            (
                "R" if self.reliability is Reliability.RELIABLE else "B",
                "T" if self.durability is Durability.TRANSIENT_LOCAL else "V",
                hist,
                own,
                f"d{t(self.deadline)}",
                f"l{t(self.lifespan)}",
                f"{liv}{t(self.lease)}",
            )
        )

    @classmethod
    def from_token(cls, text: str) -> QoSProfile:
        """Inverse of :meth:`to_token`; ValueError on malformed input."""

        def t(v: str) -> float | None:
            return None if v == "-" else float(v)

        try:
            rel, dur, hist, own, dl, ls, liv = text.split(";")
            return cls(
                reliability=Reliability.RELIABLE if rel == "R" else Reliability.BEST_EFFORT,
                durability=Durability.TRANSIENT_LOCAL if dur == "T" else Durability.VOLATILE,
                history=History.KEEP_ALL if hist[0] == "A" else History.KEEP_LAST,
                depth=max(1, int(hist[1:])),
                ownership=Ownership.EXCLUSIVE if own[0] == "X" else Ownership.SHARED,
                ownership_strength=int(own[1:]),
                deadline=t(dl[1:]),
                lifespan=t(ls[1:]),
                liveliness=Liveliness.MANUAL_BY_TOPIC if liv[0] == "M" else Liveliness.AUTOMATIC,
                lease=t(liv[1:]),
            )
        except (ValueError, IndexError) as exc:
            raise ValueError(f"malformed QoS token {text!r}: {exc}") from None


def _le(offered: float | None, requested: float | None) -> bool:
    """``offered <= requested`` with None meaning infinite."""
    if requested is None:
        return True
    return offered is not None and offered <= requested


def incompatible_policies(offered: QoSProfile, requested: QoSProfile) -> list[str]:
    """The DDS request-vs-offered (RxO) rules: the policies a writer's ``offered`` QoS fails
    for a reader's ``requested`` QoS (empty list: compatible).

    reliability: offered >= requested (BEST_EFFORT < RELIABLE); durability: offered >= requested
    (VOLATILE < TRANSIENT_LOCAL); deadline: offered <= requested; liveliness: offered kind >=
    requested kind (AUTOMATIC < MANUAL_BY_TOPIC) and offered lease <= requested lease;
    ownership: kinds equal.
    """
    bad: list[str] = []
    if requested.reliability is Reliability.RELIABLE and (
        offered.reliability is Reliability.BEST_EFFORT
    ):
        bad.append("reliability")
    if requested.durability is Durability.TRANSIENT_LOCAL and (
        offered.durability is Durability.VOLATILE
    ):
        bad.append("durability")
    if not _le(offered.deadline, requested.deadline):
        bad.append("deadline")
    if (
        requested.liveliness is Liveliness.MANUAL_BY_TOPIC
        and offered.liveliness is Liveliness.AUTOMATIC
    ) or not _le(offered.lease, requested.lease):
        bad.append("liveliness")
    if offered.ownership is not requested.ownership:
        bad.append("ownership")
    return bad


def lease_overrides(lease: float, keep_alive: int = 4) -> dict[str, object]:
    """Zenoh session overrides that make the transport lease ``lease`` seconds.

    That lease bounds how long a frozen (SIGSTOP) peer's liveliness tokens stay alive, i.e.
    the EXCLUSIVE-ownership failover time under AUTOMATIC liveliness. Pass to
    ``session.open_session(overrides=...)``.
    """
    return {
        "transport/link/tx/lease": int(lease * 1000),
        "transport/link/tx/keep_alive": keep_alive,
    }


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
# rclpy's default profile (RELIABLE, VOLATILE, KEEP_LAST 10).
DEFAULT = QoSProfile(depth=10)
