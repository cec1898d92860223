"""The typed publish/subscribe seam: msgspec on the wire, QoS profiles mapped onto Zenoh.

No other module of zfleet calls Zenoh's put / subscribe / liveliness directly: a :class:`Node`
owns the session and hands out :class:`Publisher` and :class:`Subscriber` objects. Decoding
failures are counted per key and logged (rate-limited); nothing raises out of a Zenoh callback.

QoS beyond what Zenoh offers natively is enforced here (docs/QOS.md has the table):

- every publisher / subscriber declares a discovery liveliness token
  ``@zfqos/<w|r>/<entity id>/<QoSProfile.to_token()>/<key>``; the other side checks the DDS
  request-vs-offered rules and raises ``incompatible_qos`` (a reader then drops that writer's
  samples);
- every sample carries a Zenoh attachment ``[writer id, ownership strength, lifespan]``
  (msgpack), never inside the msgspec payload;
- EXCLUSIVE ownership, deadline, lifespan and MANUAL_BY_TOPIC leases are enforced on the reader
  side, deadline and lease also on the writer side, by one timer thread per node.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import defaultdict, deque
from collections.abc import Callable
from typing import Any, Generic, NamedTuple, TypeVar

import msgspec
import zenoh
import zenoh.ext as zext

from .events import (
    BlockingTimeout,
    DeadlineMissed,
    IncompatibleQos,
    LifespanExpired,
    LivelinessChanged,
    LivelinessLost,
    OwnershipChanged,
    QosEvent,
    SampleLost,
    event_name,
)
from .messages import MAX_PAYLOAD_BYTES
from .ownership import Change, OwnershipArbiter
from .qos import Durability, History, Ownership, QoSProfile, Reliability, incompatible_policies
from .qos import Liveliness as LivelinessKind
from .ratelimit import RateLimitedLog

T = TypeVar("T", bound=msgspec.Struct)
log = logging.getLogger("zfleet.pubsub")

DISCOVERY_ROOT = "@zfqos"
# Samples a RELIABLE KEEP_ALL writer keeps for miss recovery (KEEP_LAST keeps ``depth``).
KEEP_ALL_RECOVERY_CACHE = 64
# Sporadic heartbeat period of RELIABLE writers (last-sample miss detection), seconds.
HEARTBEAT_S = 0.5
TICK_S = 0.01
EventCallback = Callable[[QosEvent], None]
# Events logged as (rate-limited) warnings; the others (liveliness, ownership) at debug level.
_WARN_EVENTS = frozenset({"deadline_missed", "sample_lost", "blocking_timeout", "liveliness_lost",
                          "lifespan_expired"})


class Counters:
    """Thread-safe per-process counters (decode errors, callback errors, samples, QoS events)."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._values: dict[str, int] = defaultdict(int)

    def add(self, name: str, n: int = 1) -> None:
        with self._lock:
            self._values[name] += n

    def get(self, name: str) -> int:
        with self._lock:
            return self._values.get(name, 0)

    def snapshot(self) -> dict[str, int]:
        with self._lock:
            return dict(self._values)


class SampleInfo(NamedTuple):
    """Metadata of a delivered sample (for ``info_callback``)."""

    key: str
    writer: str
    strength: int
    source_time: float | None  # seconds since the epoch, from the sample's Zenoh timestamp


def _congestion(qos: QoSProfile) -> zenoh.CongestionControl:
    if qos.blocks_when_congested:
        return zenoh.CongestionControl.BLOCK
    return zenoh.CongestionControl.DROP


def _reliability(qos: QoSProfile) -> zenoh.Reliability:
    if qos.reliability is Reliability.RELIABLE:
        return zenoh.Reliability.RELIABLE
    return zenoh.Reliability.BEST_EFFORT


def _entity_id(gid: Any) -> str:
    return f"{gid.zid}.{gid.eid}"


def _encode_key(key: str) -> str:
    """A key expression as discovery-token chunks: wildcards are not allowed in tokens."""
    return key.replace("$*", "!").replace("*", "~")


def _decode_key(text: str) -> str:
    return text.replace("~", "*").replace("!", "$*")


def _min_opt(a: float | None, b: float | None) -> float | None:
    if a is None:
        return b
    return a if b is None else min(a, b)


_attach_decoder = msgspec.msgpack.Decoder(tuple[str, int, float | None])


class _Entity:
    """What publishers and subscribers share: identity, discovery token, event plumbing."""

    role = "?"
    key: str
    qos: QoSProfile

    def __init__(self, node: Node, on_event: EventCallback | None) -> None:
        self._node = node
        self._on_event = on_event
        self._incompat_count = 0
        self._incompatible: set[str] = set()  # remote entity ids

    def _declare_discovery(self) -> None:
        token_key = (f"{DISCOVERY_ROOT}/{self.role}/{self.id}/{self.qos.to_token()}/"
                     f"{_encode_key(self.key)}")
        self._token = self._node.session.liveliness().declare_token(token_key)

    def _emit(self, ev: QosEvent) -> None:
        self._node._emit(ev, self._on_event)

    def _remote_incompatible(self, remote: str, remote_key: str, offered: QoSProfile,
                             requested: QoSProfile, policies: list[str]) -> None:
        if remote in self._incompatible:
            return
        self._incompatible.add(remote)
        self._incompat_count += 1
        side = "writer" if self.role == "w" else "reader"
        self._emit(IncompatibleQos(
            side=side, key=self.key, policy=",".join(policies), t=time.time(), remote=remote,
            remote_key=remote_key, policies=tuple(policies), offered=offered.to_token(),
            requested=requested.to_token(), total_count=self._incompat_count))

    def _on_discovery(self, role: str, remote: str, qos: QoSProfile, key: str, up: bool) -> None:
        raise NotImplementedError

    def _tick(self, now: float) -> None:
        """Timer hook (deadline, lease); called every TICK_S by the node's timer thread."""

    def undeclare(self) -> None:
        self._node._forget(self)
        try:
            self._token.undeclare()
        except Exception:
            pass


class Publisher(_Entity, Generic[T]):
    """Publishes one msgspec type on one key with a QoS profile.

    ``put`` returns False when it blocked longer than ``qos.max_blocking_time`` (the sample was
    still sent: Zenoh cannot abort a blocked put without closing the transport); that also raises
    a ``blocking_timeout`` event.
    """

    role = "w"

    def __init__(self, node: Node, key: str, qos: QoSProfile,
                 on_event: EventCallback | None = None) -> None:
        super().__init__(node, on_event)
        self.key = key
        self.qos = qos
        self._encoder = msgspec.msgpack.Encoder()
        common: dict[str, Any] = {
            "congestion_control": _congestion(qos),
            "reliability": _reliability(qos),
        }
        reliable = qos.reliability is Reliability.RELIABLE
        latched = qos.durability is Durability.TRANSIENT_LOCAL
        if reliable or latched:
            depth = qos.depth if qos.history is History.KEEP_LAST else KEEP_ALL_RECOVERY_CACHE
            self._pub: Any = zext.declare_advanced_publisher(
                node.session,
                key,
                cache=zext.CacheConfig(
                    depth,
                    replies_config=zext.RepliesConfig(
                        congestion_control=zenoh.CongestionControl.BLOCK
                    ),
                ),
                sample_miss_detection=(zext.MissDetectionConfig(sporadic_heartbeat=HEARTBEAT_S)
                                       if reliable else None),
                publisher_detection=latched,
                **common,
            )
        else:
            self._pub = node.session.declare_publisher(key, **common)
        self.id = _entity_id(self._pub.id)
        strength = qos.ownership_strength if qos.ownership is Ownership.EXCLUSIVE else 0
        self._attachment = msgspec.msgpack.encode((self.id, strength, qos.lifespan))
        self.sent = 0
        self.blocking_timeouts = 0
        self.deadline_missed = 0
        self.liveliness_lost = 0
        self._last_put: float | None = None
        self._deadline_next: float | None = None
        self._lease_lost = False
        self._declare_discovery()
        node._register(self)

    def put(self, msg: T) -> bool:
        """Publish ``msg``; False if the put blocked longer than ``max_blocking_time``."""
        payload = self._encoder.encode(msg)
        t0 = time.monotonic()
        self._pub.put(payload, attachment=self._attachment)
        t1 = time.monotonic()
        self.sent += 1
        self._last_put = t1
        if self.qos.deadline is not None:
            self._deadline_next = t1 + self.qos.deadline
        self._lease_lost = False
        blocked = t1 - t0
        if blocked > self.qos.max_blocking_time and self.qos.blocks_when_congested:
            self.blocking_timeouts += 1
            self._emit(BlockingTimeout(
                side="writer", key=self.key, policy="reliability", t=time.time(),
                blocked=blocked, max_blocking_time=self.qos.max_blocking_time,
                total_count=self.blocking_timeouts))
            return False
        return True

    def _on_discovery(self, role: str, remote: str, qos: QoSProfile, key: str, up: bool) -> None:
        if role != "r":
            return
        if not up:
            self._incompatible.discard(remote)
            return
        if not zenoh.KeyExpr(key).intersects(zenoh.KeyExpr(self.key)):
            return
        bad = incompatible_policies(self.qos, qos)
        if bad:
            self._remote_incompatible(remote, key, self.qos, qos, bad)

    def _tick(self, now: float) -> None:
        dl = self.qos.deadline
        if dl is not None and self._deadline_next is not None and now > self._deadline_next:
            self.deadline_missed += 1
            self._deadline_next += dl
            self._emit(DeadlineMissed(side="writer", key=self.key, policy="deadline",
                                      t=time.time(), deadline=dl,
                                      total_count=self.deadline_missed, writer=self.id))
        lease = self.qos.lease
        if (lease is not None and self.qos.liveliness is LivelinessKind.MANUAL_BY_TOPIC
                and self._last_put is not None and not self._lease_lost
                and now - self._last_put > lease):
            self._lease_lost = True
            self.liveliness_lost += 1
            self._emit(LivelinessLost(side="writer", key=self.key, policy="liveliness",
                                      t=time.time(), lease=lease,
                                      total_count=self.liveliness_lost))

    def undeclare(self) -> None:
        super().undeclare()
        self._pub.undeclare()


class _WriterState:
    __slots__ = ("qos", "key", "alive", "last", "matched")

    def __init__(self, qos: QoSProfile | None, key: str) -> None:
        self.qos = qos
        self.key = key
        self.alive = True
        self.last: float | None = None
        self.matched = False


class Subscriber(_Entity, Generic[T]):
    """Decodes one msgspec type from a key expression and hands it to ``callback(msg, key)``.

    The callback runs on a Zenoh thread: keep it short. Payloads that fail to decode, and
    exceptions from the callback, are counted in the node's counters and logged rate-limited.
    Under KEEP_LAST the subscriber also keeps the last ``depth`` samples per key (see
    :meth:`latest` / :meth:`history`); under KEEP_ALL it keeps nothing (the callback sees all).
    ``info_callback(msg, SampleInfo)`` also gets the writer id and source time.
    """

    role = "r"

    def __init__(
        self,
        node: Node,
        key: str,
        msg_type: type[T],
        qos: QoSProfile,
        callback: Callable[[T, str], None] | None = None,
        on_event: EventCallback | None = None,
        info_callback: Callable[[T, SampleInfo], None] | None = None,
    ) -> None:
        super().__init__(node, on_event)
        self.key = key
        self.qos = qos
        self._keyexpr = zenoh.KeyExpr(key)
        self._decoder = msgspec.msgpack.Decoder(msg_type)
        self._attachments: dict[bytes, tuple[str, int, float | None]] = {}
        self._callback = callback
        self._info_callback = info_callback
        self._lock = threading.Lock()
        depth = qos.depth if qos.history is History.KEEP_LAST else 0
        self._depth = depth
        self._per_key: dict[str, deque[tuple[float | None, T]]] = {}
        self._writers: dict[str, _WriterState] = {}
        self._deadline_next: dict[str, float] = {}
        self._arbiter = (OwnershipArbiter(qos.deadline)
                         if qos.ownership is Ownership.EXCLUSIVE else None)
        self.received = 0
        self.decode_errors = 0
        self.deadline_missed = 0
        self.samples_lost = 0
        self.alive_count = 0
        self.not_alive_count = 0
        self.id = "?"
        self._miss: Any = None
        reliable = qos.reliability is Reliability.RELIABLE
        latched = qos.durability is Durability.TRANSIENT_LOCAL
        # VOLATILE readers drop samples written before they existed (source timestamps).
        self._volatile_since = None if latched else time.time()
        if reliable or latched:
            history = (zext.HistoryConfig(detect_late_publishers=True, max_samples=qos.depth,
                                          max_age=qos.lifespan) if latched else None)
            self._sub: Any = zext.declare_advanced_subscriber(
                node.session,
                key,
                self._on_sample,
                history=history,
                recovery=zext.RecoveryConfig(heartbeat=True) if reliable else None,
            )
            if reliable:
                self._miss = self._sub.sample_miss_listener(self._on_miss)
        else:
            self._sub = node.session.declare_subscriber(key, self._on_sample)
        self.id = _entity_id(self._sub.id)
        self._declare_discovery()
        node._register(self)

    # ---- discovery / liveliness --------------------------------------------------------------
    def _on_discovery(self, role: str, remote: str, qos: QoSProfile, key: str, up: bool) -> None:
        if role != "w" or not self._keyexpr.intersects(zenoh.KeyExpr(key)):
            return
        now = time.monotonic()
        if not up:
            self._incompatible.discard(remote)
            with self._lock:
                w = self._writers.pop(remote, None)
            if w is not None and w.matched and w.alive:
                self._liveliness(remote, False, "token gone")
            if self._arbiter is not None:
                self._ownership(self._arbiter.forget(remote, now, "owner's token gone"))
            return
        bad = incompatible_policies(qos, self.qos)
        if bad:
            self._remote_incompatible(remote, key, qos, self.qos, bad)
            return
        with self._lock:
            w = self._writers.get(remote)
            if w is None:
                w = self._writers[remote] = _WriterState(qos, key)
            w.qos = qos
            newly = not w.matched
            w.matched = True
        if newly:
            self._liveliness(remote, True, "token")
        if self._arbiter is not None:
            change = self._arbiter.register(key, remote, qos.ownership_strength, now)
            self._ownership([change] if change else [])

    def _liveliness(self, writer: str, alive: bool, reason: str) -> None:
        with self._lock:
            if alive:
                self.alive_count += 1
            else:
                self.not_alive_count += 1
            a, n = self.alive_count, self.not_alive_count
        self._emit(LivelinessChanged(side="reader", key=self.key, policy="liveliness",
                                     t=time.time(), writer=writer, alive=alive, alive_count=a,
                                     not_alive_count=n, reason=reason))

    def _ownership(self, changes: list[Change]) -> None:
        for c in changes:
            self._emit(OwnershipChanged(side="reader", key=c.key, policy="ownership",
                                        t=time.time(), previous=c.previous, owner=c.owner,
                                        strength=c.strength, reason=c.reason))

    def _lease_of(self, w: _WriterState) -> float | None:
        if w.qos is not None and w.qos.liveliness is LivelinessKind.MANUAL_BY_TOPIC:
            return w.qos.lease
        if self.qos.liveliness is LivelinessKind.MANUAL_BY_TOPIC:
            return self.qos.lease
        return None

    def _on_miss(self, miss: Any) -> None:
        writer = _entity_id(miss.source)
        with self._lock:
            self.samples_lost += int(miss.nb)
            total = self.samples_lost
        self._emit(SampleLost(side="reader", key=self.key, policy="reliability", t=time.time(),
                              writer=writer, count=int(miss.nb), total_count=total))

    # ---- samples -----------------------------------------------------------------------------
    def _on_sample(self, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        writer, strength, lifespan = "", 0, None
        att = sample.attachment
        if att is not None:
            raw = att.to_bytes()
            cached = self._attachments.get(raw)  # a writer sends the same bytes every time
            if cached is None:
                try:
                    cached = _attach_decoder.decode(raw)
                except (msgspec.DecodeError, msgspec.ValidationError, ValueError, TypeError):
                    cached = ("", 0, None)
                if len(self._attachments) < 1024:
                    self._attachments[raw] = cached
            writer, strength, lifespan = cached
        if writer and writer in self._incompatible:
            self._node.counters.add("incompatible_dropped")
            return
        src_time: float | None = None
        ts = sample.timestamp
        if ts is not None:
            src_time = ts.get_time().timestamp()
        if (self._volatile_since is not None and src_time is not None
                and src_time < self._volatile_since):
            # Miss recovery replays a writer's cache to new readers: VOLATILE must not see it.
            self._node.counters.add("volatile_dropped")
            return
        span = _min_opt(self.qos.lifespan, lifespan)
        if span is not None and src_time is not None:
            age = time.time() - src_time
            if age > span:
                self._node.counters.add("lifespan_dropped")
                self._emit(LifespanExpired(side="reader", key=key, policy="lifespan",
                                           t=time.time(), writer=writer, age=age, lifespan=span))
                return
        now = time.monotonic()
        if writer:
            back = False
            with self._lock:
                w = self._writers.get(writer)
                if w is None:
                    w = self._writers[writer] = _WriterState(None, key)
                w.last = now
                if not w.alive:
                    w.alive = back = True
            if back:
                self._liveliness(writer, True, "sample after lease expiry")
                if self._arbiter is not None:
                    self._ownership(self._arbiter.set_alive(writer, True, now, "writer back"))
        if self._arbiter is not None:
            accept, change = self._arbiter.offer(key, writer, strength, now)
            if change is not None:
                self._ownership([change])
            if not accept:
                self._node.counters.add("ownership_dropped")
                return
        data = sample.payload.to_bytes()
        try:
            if len(data) > MAX_PAYLOAD_BYTES:  # size cap before any decoding
                raise ValueError(f"{len(data)} bytes is over the {MAX_PAYLOAD_BYTES} cap")
            msg = self._decoder.decode(data)
        except (msgspec.DecodeError, msgspec.ValidationError, ValueError, TypeError) as exc:
            self.decode_errors += 1
            self._node.counters.add("decode_errors")
            self._node.ratelog.warning(f"decode:{key}", "undecodable payload on %s: %s", key, exc)
            return
        self.received += 1
        if self._depth or self.qos.deadline is not None:
            with self._lock:
                if self._depth:
                    q = self._per_key.get(key)
                    if q is None:
                        q = self._per_key[key] = deque(maxlen=self._depth)
                    q.append((src_time, msg))
                if self.qos.deadline is not None:
                    self._deadline_next[key] = now + self.qos.deadline
        try:
            if self._callback is not None:
                self._callback(msg, key)
            if self._info_callback is not None:
                self._info_callback(msg, SampleInfo(key, writer, strength, src_time))
        except Exception as exc:  # never raise into Zenoh's thread
            self._node.counters.add("callback_errors")
            self._node.ratelog.warning(
                f"callback:{self.key}", "callback for %s failed: %r", key, exc
            )

    def _tick(self, now: float) -> None:
        dl = self.qos.deadline
        if dl is not None:
            missed: list[str] = []
            with self._lock:
                for key, nxt in self._deadline_next.items():
                    if now > nxt:
                        self._deadline_next[key] = nxt + dl
                        self.deadline_missed += 1
                        missed.append(key)
                total = self.deadline_missed
            for key in missed:
                self._emit(DeadlineMissed(side="reader", key=key, policy="deadline",
                                          t=time.time(), deadline=dl, total_count=total))
        expired: list[str] = []
        with self._lock:
            for wid, w in self._writers.items():
                lease = self._lease_of(w)
                if lease is not None and w.alive and w.last is not None and now - w.last > lease:
                    w.alive = False
                    expired.append(wid)
        for wid in expired:
            self._liveliness(wid, False, "lease expired")
            if self._arbiter is not None:
                self._ownership(self._arbiter.set_alive(wid, False, now, "owner's lease expired"))
        if self._arbiter is not None:
            self._ownership(self._arbiter.tick(now))

    def _live(self, key: str) -> list[T]:
        q = self._per_key.get(key, ())
        span = self.qos.lifespan
        if span is None:
            return [m for _, m in q]
        cutoff = time.time() - span
        return [m for ts, m in q if ts is None or ts >= cutoff]

    def latest(self, key: str) -> T | None:
        """Last sample received on ``key`` (KEEP_LAST only; None once past its lifespan)."""
        with self._lock:
            live = self._live(key)
            return live[-1] if live else None

    def history(self, key: str) -> list[T]:
        """The kept samples of ``key``, oldest first (KEEP_LAST only; expired ones left out)."""
        with self._lock:
            return self._live(key)

    def keys(self) -> list[str]:
        """The keys (instances) seen so far under KEEP_LAST."""
        with self._lock:
            return list(self._per_key)

    def owner(self, key: str) -> str:
        """The writer id owning ``key`` under EXCLUSIVE ownership ("" if none / SHARED)."""
        return self._arbiter.owner(key) if self._arbiter is not None else ""

    def undeclare(self) -> None:
        super().undeclare()
        if self._miss is not None:
            try:
                self._miss.undeclare()
            except Exception:
                pass
        self._sub.undeclare()


class Liveliness:
    """Watches liveliness tokens under a key expression; tracks which are alive."""

    def __init__(
        self,
        node: Node,
        key: str,
        on_change: Callable[[str, bool], None] | None = None,
    ) -> None:
        self.alive: set[str] = set()
        self._on_change = on_change
        self._node = node
        self._cond = threading.Condition()
        self._sub = node.session.liveliness().declare_subscriber(key, self._on_sample, history=True)

    def _on_sample(self, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        up = sample.kind == zenoh.SampleKind.PUT
        with self._cond:
            (self.alive.add if up else self.alive.discard)(key)
            self._cond.notify_all()
        if self._on_change is not None:
            try:
                self._on_change(key, up)
            except Exception as exc:
                self._node.ratelog.warning("liveliness", "liveliness callback failed: %r", exc)

    def wait_for(self, keys: set[str], timeout: float) -> set[str]:
        """Block until every key in ``keys`` is alive or ``timeout`` passes; return the missing."""
        with self._cond:
            self._cond.wait_for(lambda: keys <= self.alive, timeout)
            return keys - self.alive

    def undeclare(self) -> None:
        self._sub.undeclare()


class Node:
    """One Zenoh entity of the fleet (a world, an agent, an observer): the only door to Zenoh.

    ``on_event`` (optional) receives every QoS event of the node's publishers and subscribers,
    in addition to their own ``on_event`` callbacks; every event is also counted in
    :attr:`counters` under its tag (``deadline_missed``, ``incompatible_qos``, ...).
    """

    def __init__(self, session: zenoh.Session, name: str,
                 on_event: EventCallback | None = None) -> None:
        self.session = session
        self.name = name
        self.counters = Counters()
        self.ratelog = RateLimitedLog(logging.getLogger(f"zfleet.{name}"))
        self.on_event = on_event
        self._entities: list[Any] = []
        self._qos_entities: list[_Entity] = []
        self._reg_lock = threading.Lock()
        self._discovery: Any = None
        self._known: dict[str, tuple[str, str, QoSProfile, str]] = {}  # token key -> parsed
        self._timer: threading.Thread | None = None
        self._stop = threading.Event()
        self._closed = False

    # ---- QoS plumbing ------------------------------------------------------------------------
    def _emit(self, ev: QosEvent, callback: EventCallback | None) -> None:
        name = event_name(ev)
        self.counters.add(name)
        if name == "incompatible_qos":
            log.warning("%s: incompatible QoS on %s (%s side): policy %s; remote %s on %s "
                        "offers %s, requested %s", self.name, ev.key, ev.side, ev.policy,
                        ev.remote, ev.remote_key, ev.offered, ev.requested)  # type: ignore[attr-defined]
        elif name in _WARN_EVENTS:
            self.ratelog.warning(f"{name}:{ev.key}", "%s: %s on %s: %s", self.name, name, ev.key,
                                 msgspec.json.encode(ev).decode())
        elif log.isEnabledFor(logging.DEBUG):
            log.debug("%s: %s", self.name, msgspec.json.encode(ev).decode())
        for cb in (callback, self.on_event):
            if cb is None:
                continue
            try:
                cb(ev)
            except Exception as exc:
                self.counters.add("callback_errors")
                self.ratelog.warning(f"event-cb:{name}", "event callback failed: %r", exc)

    def _register(self, entity: _Entity) -> None:
        with self._reg_lock:
            self._qos_entities.append(entity)
            known = list(self._known.values())
            if self._discovery is None:
                self._discovery = self.session.liveliness().declare_subscriber(
                    f"{DISCOVERY_ROOT}/**", self._on_discovery, history=True)
            needs_timer = (entity.qos.deadline is not None or entity.qos.lease is not None
                           or isinstance(entity, Subscriber))
            if needs_timer and self._timer is None:
                self._timer = threading.Thread(target=self._run_timer, daemon=True,
                                               name=f"zfleet-qos-{self.name}")
                self._timer.start()
        for role, remote, qos, key in known:
            if remote != entity.id:
                entity._on_discovery(role, remote, qos, key, True)

    def _forget(self, entity: _Entity) -> None:
        with self._reg_lock:
            if entity in self._qos_entities:
                self._qos_entities.remove(entity)

    def _on_discovery(self, sample: zenoh.Sample) -> None:
        token = str(sample.key_expr)
        up = sample.kind == zenoh.SampleKind.PUT
        try:
            _root, role, remote, qtext, key = token.split("/", 4)
            qos = QoSProfile.from_token(qtext)
        except ValueError as exc:
            self.ratelog.warning("discovery", "malformed discovery token %s: %s", token, exc)
            return
        key = _decode_key(key)
        with self._reg_lock:
            if up:
                self._known[token] = (role, remote, qos, key)
            else:
                self._known.pop(token, None)
            entities = list(self._qos_entities)
        for e in entities:
            if e.id == remote:
                continue
            try:
                e._on_discovery(role, remote, qos, key, up)
            except Exception as exc:
                self.ratelog.warning("discovery-cb", "discovery handling failed: %r", exc)

    def _run_timer(self) -> None:
        while not self._stop.wait(TICK_S):
            now = time.monotonic()
            with self._reg_lock:
                entities = list(self._qos_entities)
            for e in entities:
                try:
                    e._tick(now)
                except Exception as exc:
                    self.ratelog.warning("qos-timer", "qos timer failed: %r", exc)

    # ---- public API --------------------------------------------------------------------------
    def publisher(self, key: str, qos: QoSProfile,
                  on_event: EventCallback | None = None) -> Publisher[Any]:
        pub: Publisher[Any] = Publisher(self, key, qos, on_event)
        self._entities.append(pub)
        return pub

    def subscriber(
        self,
        key: str,
        msg_type: type[T],
        qos: QoSProfile,
        callback: Callable[[T, str], None] | None = None,
        on_event: EventCallback | None = None,
        info_callback: Callable[[T, SampleInfo], None] | None = None,
    ) -> Subscriber[T]:
        sub = Subscriber(self, key, msg_type, qos, callback, on_event, info_callback)
        self._entities.append(sub)
        return sub

    def liveliness(
        self, key: str, on_change: Callable[[str, bool], None] | None = None
    ) -> Liveliness:
        watcher = Liveliness(self, key, on_change)
        self._entities.append(watcher)
        return watcher

    def declare_token(self, key: str) -> Any:
        token = self.session.liveliness().declare_token(key)
        self._entities.append(token)
        return token

    def close(self) -> None:
        """Undeclare everything, stop the QoS timer and close the session (idempotent)."""
        if self._closed:
            return
        self._closed = True
        self._stop.set()
        if self._timer is not None:
            self._timer.join(timeout=2.0)
        for entity in reversed(self._entities):
            try:
                entity.undeclare()
            except Exception:  # already gone with the session
                pass
        if self._discovery is not None:
            try:
                self._discovery.undeclare()
            except Exception:
                pass
        self.session.close()

    def __enter__(self) -> Node:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
