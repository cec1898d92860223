"""QoS across ``zfleet bridge dds``: zfleet profiles <-> DDS QoS, and the DDS graph in zfleet's.

- :func:`to_dds` is the QoS of the DDS writer that mirrors one zfleet writer: reliability,
  deadline, lifespan, liveliness (kind + lease), ownership + strength are the fleet writer's, so
  a DDS reader meets the same request-vs-offered (RxO) rules it would meet in the fleet;
  history is bounded (KEEP_ALL becomes KEEP_LAST ``depth``: the bridge holds no unbounded
  queue) and durability is TRANSIENT_LOCAL where the bridge latches a topic (its durability
  service sized like the history, which is what Cyclone replays to late joiners).
- :func:`from_dds` reads the QoS of a discovered DDS endpoint (DCPSPublication /
  DCPSSubscription) as a :class:`QoSProfile`.
- :class:`RelaySubscriber` is the bridge's Zenoh reader: it takes every fleet writer's samples
  whatever its ownership kind (DDS readers arbitrate, from the DDS writers' strengths) and
  tells the bridge of each fleet writer it discovers.
- :class:`DdsReflection` announces the DDS readers of the topics the bridge writes (and the
  DDS writers of the topics it reads) in zfleet's discovery, as ``@zfqos`` tokens with their
  QoS (middleware/dds/discovery.py), so fleet writers check RxO against them and raise
  ``incompatible_qos`` on the fleet side, and ``zfleet topic info -v`` lists them.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from typing import Any

from zfleet.middleware.dds.discovery import token_key
from zfleet.middleware.dds.pubsub import Subscriber
from zfleet.middleware.dds.qos import (
    Durability,
    History,
    Liveliness,
    Ownership,
    QoSProfile,
    Reliability,
)
from zfleet.middleware.dds.ratelimit import RateLimitedLog

INFINITE_NS = 0x7FFFFFFFFFFFFFFF  # DDS_INFINITY (dds_duration_t)
# DDS endpoints announced at most (a bound against a domain full of other software).
MAX_REFLECTED = 1024


def _ns(seconds: float | None) -> int:
    return INFINITE_NS if seconds is None else max(1, round(seconds * 1e9))


def _secs(ns: int | None) -> float | None:
    return None if ns is None or ns >= INFINITE_NS else max(ns, 1) * 1e-9


def to_dds(q: QoSProfile, depth: int, latched: bool = False) -> Any:
    """The DDS writer QoS mirroring the fleet writer profile ``q`` (module docstring); XCDR1."""
    from cyclonedds.core import Policy, Qos

    history = Policy.History.KeepLast(q.depth if q.history is History.KEEP_LAST else depth)
    if latched:
        history = Policy.History.KeepLast(depth)
    reliability = (
        Policy.Reliability.Reliable(_ns(q.max_blocking_time))
        if q.reliability is Reliability.RELIABLE
        else Policy.Reliability.BestEffort
    )
    lease = _ns(q.lease)
    liveliness = (
        Policy.Liveliness.ManualByTopic(lease)
        if q.liveliness is Liveliness.MANUAL_BY_TOPIC
        else Policy.Liveliness.Automatic(lease)
    )
    policies = [
        reliability,
        history,
        liveliness,
        Policy.Deadline(_ns(q.deadline)),
        Policy.Lifespan(_ns(q.lifespan)),
        Policy.DataRepresentation(use_cdrv0_representation=True),
    ]
    if latched or q.durability is Durability.TRANSIENT_LOCAL:
        policies += [
            Policy.Durability.TransientLocal,
            Policy.DurabilityService(
                cleanup_delay=0,
                history=history,
                max_samples=-1,
                max_instances=-1,
                max_samples_per_instance=-1,
            ),
        ]
    else:
        policies.append(Policy.Durability.Volatile)
    if q.ownership is Ownership.EXCLUSIVE:
        policies += [Policy.Ownership.Exclusive, Policy.OwnershipStrength(q.ownership_strength)]
    else:
        policies.append(Policy.Ownership.Shared)
    return Qos(*policies)


def latched_qos(depth: int = 10) -> Any:
    """RELIABLE, TRANSIENT_LOCAL, KEEP_LAST ``depth``, XCDR1: what the bridge offers for a
    latched topic written by a fleet writer with default QoS."""
    return to_dds(QoSProfile(depth=depth), depth, latched=True)


def from_dds(qos: Any, role: str) -> QoSProfile:
    """A discovered DDS endpoint's QoS as a profile. ``role``: ``"r"`` (a reader's request) or
    ``"w"`` (a writer's offer). DDS's MANUAL_BY_PARTICIPANT lies between zfleet's two kinds:
    a reader's request is read as MANUAL_BY_TOPIC, a writer's offer as AUTOMATIC, so whatever
    RxO refuses in DDS is refused in the fleet too."""
    from cyclonedds.core import Policy

    def get(policy: Any) -> Any:
        try:
            return qos[policy] if qos is not None else None
        except (KeyError, ValueError):
            return None

    rel = get(Policy.Reliability)
    reliable = rel is not None and rel != Policy.Reliability.BestEffort
    # DDS's defaults: readers BEST_EFFORT, writers RELIABLE, when the policy is absent
    if rel is None:
        reliable = role == "w"
    dur = get(Policy.Durability)
    latched = dur is not None and dur != Policy.Durability.Volatile
    hist = get(Policy.History)
    keep_all = hist == Policy.History.KeepAll
    depth = getattr(hist, "depth", 1) if not keep_all else 1
    liv = get(Policy.Liveliness)
    manual = isinstance(liv, Policy.Liveliness.ManualByTopic) or (
        role == "r" and isinstance(liv, Policy.Liveliness.ManualByParticipant)
    )
    own = get(Policy.Ownership)
    strength = get(Policy.OwnershipStrength)
    dl, ls = get(Policy.Deadline), get(Policy.Lifespan)
    return QoSProfile(
        reliability=Reliability.RELIABLE if reliable else Reliability.BEST_EFFORT,
        durability=Durability.TRANSIENT_LOCAL if latched else Durability.VOLATILE,
        history=History.KEEP_ALL if keep_all else History.KEEP_LAST,
        depth=max(1, int(depth)),
        max_blocking_time=(_secs(getattr(rel, "max_blocking_time", None)) or 0.1)
        if reliable
        else 0.1,
        ownership=Ownership.EXCLUSIVE if own == Policy.Ownership.Exclusive else Ownership.SHARED,
        ownership_strength=int(getattr(strength, "strength", 0) or 0),
        deadline=_secs(getattr(dl, "deadline", None)),
        lifespan=_secs(getattr(ls, "lifespan", None)),
        liveliness=Liveliness.MANUAL_BY_TOPIC if manual else Liveliness.AUTOMATIC,
        lease=_secs(getattr(liv, "lease_duration", None)),
    )


WriterHook = Callable[[str, str, QoSProfile, bool], None]


class RelaySubscriber(Subscriber):
    """A reader that relays every fleet writer of its key: an EXCLUSIVE writer is taken like a
    SHARED one (no arbitration here: the bridge gives each fleet writer its own DDS writer, and
    DDS readers arbitrate by strength). ``on_writer(writer id, key, profile, up)`` is told of
    each fleet writer of the key, with the profile its token announced."""

    def __init__(
        self,
        node: Any,
        key: str,
        msg_type: type,
        qos: QoSProfile,
        on_writer: WriterHook,
        info_callback: Callable[[Any, Any], None],
    ) -> None:
        self._on_writer = on_writer  # before super().__init__: known tokens arrive in it
        super().__init__(node, key, msg_type, qos, None, info_callback=info_callback)

    def _on_discovery(self, role: str, remote: str, qos: QoSProfile, key: str, up: bool) -> None:
        mine = qos.replace(ownership=self.qos.ownership) if role == "w" else qos
        super()._on_discovery(role, remote, mine, key, up)
        if role == "w" and "*" not in key and remote not in self._incompatible:
            import zenoh

            if self._keyexpr.intersects(zenoh.KeyExpr(key)):
                self._on_writer(remote, key, qos, up)


# (role of the DDS endpoint, DDS topic name) -> the fleet key it stands for, or None
FleetKeyOf = Callable[[str, str], "str | None"]


class DdsReflection:
    """DDS endpoints as zfleet discovery tokens (module docstring).

    A DDS reader on a topic the bridge writes is a reader (``r``) of that topic's fleet key; a
    DDS writer on a topic the bridge reads (cmd_vel) is a writer (``w``) of its fleet key. The
    entity id is ``<the bridge's zid>.dds-<DDS endpoint GUID>``, so the tools name the bridge
    as its node. The bridge's own endpoints are not announced. Endpoints on topics without a
    fleet key yet are kept (at most :data:`MAX_REFLECTED`) and announced by :meth:`refresh`.
    """

    def __init__(
        self,
        participant: Any,
        node: Any,
        fleet_key_of: FleetKeyOf,
        zid: str,
        ratelog: RateLimitedLog,
    ) -> None:
        from cyclonedds.builtin import (
            BuiltinDataReader,
            BuiltinTopicDcpsPublication,
            BuiltinTopicDcpsSubscription,
        )
        from cyclonedds.core import Listener

        self._node = node
        self._key_of = fleet_key_of
        self._zid = zid
        self._own = participant.guid
        self._ratelog = ratelog
        self._lock = threading.Lock()
        self._seen: dict[Any, tuple[str, str, QoSProfile]] = {}  # guid -> role, topic, qos
        self._tokens: dict[Any, Any] = {}  # guid -> declared token
        self.announced: dict[str, tuple[str, str, QoSProfile]] = {}  # entity -> role, key, qos
        self.refused = 0  # endpoints over MAX_REFLECTED
        self._readers = [
            BuiltinDataReader(
                participant,
                topic,
                listener=Listener(on_data_available=lambda r, role=role: self._on_data(role, r)),
            )
            for role, topic in (
                ("r", BuiltinTopicDcpsSubscription),
                ("w", BuiltinTopicDcpsPublication),
            )
        ]

        for role, reader in zip(("r", "w"), self._readers, strict=True):
            self._on_data(role, reader)  # what came while the readers were being made

    def _on_data(self, role: str, reader: Any) -> None:
        if reader is None:  # a listener run inside the reader's construction: drained after
            return
        while True:
            try:
                samples = reader.take(64)
            except Exception as exc:
                self._ratelog.warning("dds-discovery", "DDS discovery read failed: %r", exc)
                return
            if not samples:
                return
            self._handle(role, samples)

    def _handle(self, role: str, samples: list[Any]) -> None:
        from cyclonedds.core import InstanceState

        for s in samples:
            info = getattr(s, "sample_info", None)
            alive = info is None or info.instance_state == InstanceState.Alive
            guid = getattr(s, "key", None)
            if guid is None:
                continue
            if not alive:
                self._gone(guid)
            elif getattr(s, "participant_key", None) != self._own:
                self._found(guid, role, s.topic_name, from_dds(s.qos, role))

    def _found(self, guid: Any, role: str, topic: str, qos: QoSProfile) -> None:
        with self._lock:
            if guid not in self._seen and len(self._seen) >= MAX_REFLECTED:
                self.refused += 1
                full = True
            else:
                self._seen[guid] = (role, topic, qos)
                full = False
        if full:
            self._ratelog.warning(
                "dds-discovery-full",
                "more than %d DDS endpoints: %s on %s not shown in zfleet's discovery",
                MAX_REFLECTED,
                guid,
                topic,
            )
            return
        self._announce(guid)

    def _announce(self, guid: Any) -> None:
        with self._lock:
            seen = self._seen.get(guid)
            if seen is None or guid in self._tokens:
                return
            role, topic, qos = seen
            key = self._key_of(role, topic)
            if key is None:
                return
            entity = f"{self._zid}.dds-{guid.hex}"
            self._tokens[guid] = None  # claimed: declared below, outside the lock
            self.announced[entity] = (role, key, qos)
        try:
            token = self._node.declare_token(token_key(role, entity, qos, key))
        except Exception as exc:
            with self._lock:
                self._tokens.pop(guid, None)
                self.announced.pop(entity, None)
            self._ratelog.warning(
                "dds-token",
                "DDS %s on %s not announced: %r",
                "reader" if role == "r" else "writer",
                topic,
                exc,
            )
            return
        with self._lock:
            if guid in self._tokens:
                self._tokens[guid] = token
                return
        token.undeclare()  # it went while being declared

    def _gone(self, guid: Any) -> None:
        with self._lock:
            self._seen.pop(guid, None)
            token = self._tokens.pop(guid, None)
            self.announced.pop(f"{self._zid}.dds-{guid.hex}", None)
        if token is not None:
            try:
                token.undeclare()
            except Exception:  # the session is closing
                pass

    def refresh(self) -> None:
        """Announce the endpoints seen whose topic has a fleet key now."""
        with self._lock:
            pending = [g for g in self._seen if g not in self._tokens]
        for guid in pending:
            self._announce(guid)

    def close(self) -> None:
        """Stop reading DDS discovery (the tokens go with the bridge's node)."""
        self._readers.clear()
