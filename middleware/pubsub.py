"""The typed publish/subscribe seam: msgspec on the wire, QoS profiles mapped onto Zenoh.

No other module of zfleet calls Zenoh's put / subscribe / liveliness directly: a :class:`Node`
owns the session and hands out :class:`Publisher` and :class:`Subscriber` objects. Decoding
failures are counted per key and logged (rate-limited); nothing raises out of a Zenoh callback.
"""

from __future__ import annotations

import logging
import threading
from collections import defaultdict, deque
from collections.abc import Callable
from typing import Any, Generic, TypeVar

import msgspec
import zenoh
import zenoh.ext as zext

from .qos import Durability, History, QoSProfile, Reliability
from .ratelimit import RateLimitedLog

T = TypeVar("T", bound=msgspec.Struct)
log = logging.getLogger("zfleet.pubsub")


class Counters:
    """Thread-safe per-process counters (decode errors, callback errors, samples)."""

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


def _congestion(qos: QoSProfile) -> zenoh.CongestionControl:
    if qos.blocks_when_congested:
        return zenoh.CongestionControl.BLOCK
    return zenoh.CongestionControl.DROP


def _reliability(qos: QoSProfile) -> zenoh.Reliability:
    if qos.reliability is Reliability.RELIABLE:
        return zenoh.Reliability.RELIABLE
    return zenoh.Reliability.BEST_EFFORT


class Publisher(Generic[T]):
    """Publishes one msgspec type on one key with a QoS profile."""

    def __init__(self, node: Node, key: str, qos: QoSProfile) -> None:
        self.key = key
        self.qos = qos
        self._encoder = msgspec.msgpack.Encoder()
        common: dict[str, Any] = {
            "congestion_control": _congestion(qos),
            "reliability": _reliability(qos),
        }
        if qos.durability is Durability.TRANSIENT_LOCAL:
            self._pub: Any = zext.declare_advanced_publisher(
                node.session,
                key,
                cache=zext.CacheConfig(
                    qos.depth,
                    replies_config=zext.RepliesConfig(
                        congestion_control=zenoh.CongestionControl.BLOCK
                    ),
                ),
                publisher_detection=True,
                **common,
            )
        else:
            self._pub = node.session.declare_publisher(key, **common)
        self.sent = 0

    def put(self, msg: T) -> None:
        self._pub.put(self._encoder.encode(msg))
        self.sent += 1

    def undeclare(self) -> None:
        self._pub.undeclare()


class Subscriber(Generic[T]):
    """Decodes one msgspec type from a key expression and hands it to ``callback(msg, key)``.

    The callback runs on a Zenoh thread: keep it short. Payloads that fail to decode, and
    exceptions from the callback, are counted in the node's counters and logged rate-limited.
    Under KEEP_LAST the subscriber also keeps the last ``depth`` samples per key (see
    :meth:`latest` / :meth:`history`); under KEEP_ALL it keeps nothing (the callback sees all).
    """

    def __init__(
        self,
        node: Node,
        key: str,
        msg_type: type[T],
        qos: QoSProfile,
        callback: Callable[[T, str], None] | None = None,
    ) -> None:
        self.key = key
        self.qos = qos
        self._node = node
        self._decoder = msgspec.msgpack.Decoder(msg_type)
        self._callback = callback
        self._lock = threading.Lock()
        depth = qos.depth if qos.history is History.KEEP_LAST else 0
        self._depth = depth
        self._per_key: dict[str, deque[T]] = {}
        self.received = 0
        self.decode_errors = 0
        if qos.durability is Durability.TRANSIENT_LOCAL:
            self._sub: Any = zext.declare_advanced_subscriber(
                node.session,
                key,
                self._on_sample,
                history=zext.HistoryConfig(detect_late_publishers=True, max_samples=qos.depth),
            )
        else:
            self._sub = node.session.declare_subscriber(key, self._on_sample)

    def _on_sample(self, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        try:
            msg = self._decoder.decode(sample.payload.to_bytes())
        except (msgspec.DecodeError, msgspec.ValidationError, ValueError, TypeError) as exc:
            self.decode_errors += 1
            self._node.counters.add("decode_errors")
            self._node.ratelog.warning(f"decode:{key}", "undecodable payload on %s: %s", key, exc)
            return
        self.received += 1
        if self._depth:
            with self._lock:
                q = self._per_key.get(key)
                if q is None:
                    q = self._per_key[key] = deque(maxlen=self._depth)
                q.append(msg)
        if self._callback is not None:
            try:
                self._callback(msg, key)
            except Exception as exc:  # never raise into Zenoh's thread
                self._node.counters.add("callback_errors")
                self._node.ratelog.warning(
                    f"callback:{self.key}", "callback for %s failed: %r", key, exc
                )

    def latest(self, key: str) -> T | None:
        """Last sample received on ``key`` (KEEP_LAST only)."""
        with self._lock:
            q = self._per_key.get(key)
            return q[-1] if q else None

    def history(self, key: str) -> list[T]:
        """The kept samples of ``key``, oldest first (KEEP_LAST only)."""
        with self._lock:
            return list(self._per_key.get(key, ()))

    def undeclare(self) -> None:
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
    """One Zenoh entity of the fleet (a world, an agent, an observer): the only door to Zenoh."""

    def __init__(self, session: zenoh.Session, name: str) -> None:
        self.session = session
        self.name = name
        self.counters = Counters()
        self.ratelog = RateLimitedLog(logging.getLogger(f"zfleet.{name}"))
        self._entities: list[Any] = []
        self._closed = False

    def publisher(self, key: str, qos: QoSProfile) -> Publisher[Any]:
        pub: Publisher[Any] = Publisher(self, key, qos)
        self._entities.append(pub)
        return pub

    def subscriber(
        self,
        key: str,
        msg_type: type[T],
        qos: QoSProfile,
        callback: Callable[[T, str], None] | None = None,
    ) -> Subscriber[T]:
        sub = Subscriber(self, key, msg_type, qos, callback)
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
        """Undeclare everything and close the session (idempotent)."""
        if self._closed:
            return
        self._closed = True
        for entity in reversed(self._entities):
            try:
                entity.undeclare()
            except Exception:  # already gone with the session
                pass
        self.session.close()

    def __enter__(self) -> Node:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
