"""What publishers and subscribers share: identity, discovery token, events, Zenoh mapping."""

from __future__ import annotations

import threading
import time
from collections import defaultdict
from collections.abc import Callable
from typing import TYPE_CHECKING, Any, Literal, NamedTuple

import zenoh

from .discovery import token_key
from .events import IncompatibleQos, QosEvent
from .qos import Durability, QoSProfile, Reliability

if TYPE_CHECKING:
    from .node import Node

EventCallback = Callable[[QosEvent], None]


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


def direct(fn: Callable[[Any], None]) -> zenoh.handlers.Callback[Any]:
    """``fn`` as a Zenoh callback run on the network thread that received the data.

    zenoh-python's default for a bare callable is an *indirect* callback: one Python thread per
    subscription, fed by a channel. At scale that was one thread per subscription and a thread
    hand-off per message. Every callback given to this only decodes, updates a few fields
    under a short lock, notifies, or runs an agent's tick (which only puts): safe on Zenoh's
    receive thread.

    Not for advanced subscribers: undeclaring one waits for its internal callbacks with the GIL
    held, and a direct callback waiting for the GIL would never finish (docs/ARCHITECTURE.md
    "Threads").
    """
    return zenoh.handlers.Callback(fn, indirect=False)


def congestion(qos: QoSProfile) -> zenoh.CongestionControl:
    if qos.blocks_when_congested:
        return zenoh.CongestionControl.BLOCK
    return zenoh.CongestionControl.DROP


def reliability(qos: QoSProfile) -> zenoh.Reliability:
    if qos.reliability is Reliability.RELIABLE:
        return zenoh.Reliability.RELIABLE
    return zenoh.Reliability.BEST_EFFORT


def uses_advanced(qos: QoSProfile) -> bool:
    """Whether a writer / reader of ``qos`` is a Zenoh advanced publisher / subscriber.

    TRANSIENT_LOCAL needs the cache and history query; RELIABLE + KEEP_LAST writers DROP under
    congestion, so they keep a cache for miss recovery. RELIABLE + KEEP_ALL writers BLOCK (they
    lose nothing) and BEST_EFFORT promises nothing: both are plain Zenoh entities.
    """
    if qos.durability is Durability.TRANSIENT_LOCAL:
        return True
    return qos.reliability is Reliability.RELIABLE and not qos.blocks_when_congested


def entity_id(gid: Any) -> str:
    return f"{gid.zid}.{gid.eid}"


def short(exc: BaseException, limit: int = 200) -> str:
    """An exception's text cut to ``limit`` characters (a log line, not a payload dump)."""
    text = f"{type(exc).__name__}: {exc}"
    return text if len(text) <= limit else text[:limit] + "..."


def min_opt(a: float | None, b: float | None) -> float | None:
    if a is None:
        return b
    return a if b is None else min(a, b)


class Entity:
    """What publishers and subscribers share: identity, discovery token, event plumbing."""

    role = "?"
    id: str
    key: str
    qos: QoSProfile
    needs_tick = False  # whether the QoS timer must call _tick

    def __init__(self, node: Node, on_event: EventCallback | None) -> None:
        self._node = node
        self._on_event = on_event
        self._incompat_count = 0
        self._incompatible: set[str] = set()  # remote entity ids

    def _declare_discovery(self) -> None:
        self._token = self._node.session.liveliness().declare_token(
            token_key(self.role, self.id, self.qos, self.key)
        )

    def _emit(self, ev: QosEvent) -> None:
        self._node._emit(ev, self._on_event)

    def _remote_incompatible(
        self,
        remote: str,
        remote_key: str,
        offered: QoSProfile,
        requested: QoSProfile,
        policies: list[str],
    ) -> None:
        if remote in self._incompatible:
            return
        self._incompatible.add(remote)
        self._incompat_count += 1
        side: Literal["writer", "reader"] = "writer" if self.role == "w" else "reader"
        self._emit(
            IncompatibleQos(
                side=side,
                key=self.key,
                policy=",".join(policies),
                t=time.time(),
                remote=remote,
                remote_key=remote_key,
                policies=tuple(policies),
                offered=offered.to_token(),
                requested=requested.to_token(),
                total_count=self._incompat_count,
            )
        )

    def _on_discovery(self, role: str, remote: str, qos: QoSProfile, key: str, up: bool) -> None:
        raise NotImplementedError

    def _tick(self, now: float) -> None:
        """Timer hook (deadline, lease); called every TICK_S by the QoS timer thread."""

    def undeclare(self) -> None:
        self._node._forget(self)
        try:
            self._token.undeclare()
        except Exception:
            pass
