"""The :class:`Node`: one Zenoh entity of the fleet and the only door to Zenoh.

It owns (or shares) the session and hands out publishers (middleware/dds/publisher.py),
subscribers (middleware/dds/subscriber.py) and liveliness watchers
(middleware/dds/liveliness.py); it
routes their QoS events, ticks them on the process-wide QoS timer (middleware/dds/qostimer.py),
runs the sender thread of its RELIABLE + KEEP_ALL writers (middleware/dds/writer_history.py) and
carries its readers' loss reports to its writers (middleware/dds/lossreport.py).
"""

from __future__ import annotations

import inspect
import logging
import threading
import time
from collections.abc import Callable
from typing import Any, Literal, TypeVar, overload

import msgspec
import zenoh

from .discovery import Discovery
from .entity import Counters, Entity, EventCallback, SampleInfo, direct, short
from .events import QosEvent, event_name
from .liveliness import Liveliness
from .lossreport import decode_report, encode_report, loss_key, loss_keyexpr
from .nodeinfo import node_token
from .publisher import Publisher
from .qos import QoSProfile
from .qostimer import TIMER
from .ratelimit import RateLimitedLog
from .subscriber import Subscriber
from .wire import HEARTBEAT_S
from .writer_history import CLOSE_FLUSH_S, Sender

T = TypeVar("T", bound=msgspec.Struct)
log = logging.getLogger("zfleet.pubsub")
# Events logged as (rate-limited) warnings; the others (liveliness, ownership) at debug level.
_WARN_EVENTS = frozenset(
    {"deadline_missed", "sample_lost", "blocking_timeout", "liveliness_lost", "lifespan_expired"}
)
_monotonic = time.monotonic


def _has_direct_callback(entity: object) -> bool:
    return isinstance(entity, Liveliness) or (
        isinstance(entity, Subscriber) and not entity.advanced
    )


class Node:
    """One Zenoh entity of the fleet (a world, an agent, an observer): the only door to Zenoh.

    ``on_event`` (optional) receives every QoS event of the node's publishers and subscribers,
    in addition to their own ``on_event`` callbacks; every event is also counted in
    :attr:`counters` under its tag (``deadline_missed``, ``incompatible_qos``, ...).
    """

    def __init__(
        self,
        session: zenoh.Session,
        name: str,
        on_event: EventCallback | None = None,
        owns_session: bool = True,
        callbacks: Literal["thread", "direct"] = "thread",
        discovery: Discovery | None = None,
    ) -> None:
        """``discovery``: a :class:`Discovery` shared by the nodes of one session (made with
        ``watch_all=True``, closed by its owner after them); by default the node has its own,
        watching its entities' keys only."""
        self.session = session
        # How plain subscribers run their callback (liveliness and discovery always run
        # direct()): "thread", zenoh-python's default, decodes on a Python thread of the
        # subscription's own while Zenoh reads on (the higher throughput: 60.4k against 37.9k
        # msg/s in bench 1a, two runs); "direct" on Zenoh's receive thread (no thread per
        # subscription, one hand-off less per message: the world and the agents,
        # docs/ARCHITECTURE.md "Threads").
        if callbacks not in ("thread", "direct"):
            raise ValueError(f"Node callbacks={callbacks!r}: expected 'thread' or 'direct'")
        self.callbacks = callbacks
        # False: several nodes share one session (``zfleet agents --share-session``); close()
        # then undeclares this node's entities and leaves the session to its owner
        self.owns_session = owns_session
        self.name = name
        self.counters = Counters()
        self.ratelog = RateLimitedLog(logging.getLogger(f"zfleet.{name}"))
        self.on_event = on_event
        self._entities: list[Any] = []
        self._reg_lock = threading.Lock()
        self._owns_discovery = discovery is None
        self._discovery = discovery or Discovery(session, self.ratelog)
        self._ticking: tuple[Entity, ...] = ()  # entities the QoS timer checks (replaced)
        self._heartbeaters: tuple[Publisher[Any], ...] = ()  # plain RELIABLE writers (replaced)
        self._hb_next = 0.0
        self._tick_lock = threading.RLock()  # held while the timer ticks this node
        self._timer = TIMER
        self._send_thread: Sender | None = None  # started by the first RELIABLE+KEEP_ALL writer
        # Loss reports to this node's RELIABLE + KEEP_ALL writers (middleware/dds/lossreport.py):
        # one subscription, declared with the first such writer; writer eid -> publisher.
        self._loss_sub: Any = None
        self._reporting: dict[str, Publisher[Any]] = {}
        self._closed = False
        self._node_token = self._declare_node_token()

    def _declare_node_token(self) -> Any:
        """The node's ``@zfnode`` token (middleware/dds/nodeinfo.py): the tools' name for it. A
        router that denies it (an ACL) costs the node nothing but its name in the tools."""
        try:
            return self.session.liveliness().declare_token(
                node_token(self.name, str(self.session.zid()))
            )
        except Exception as exc:  # zenoh.ZError
            log.debug("%s: no node token: %r", self.name, exc)
            return None

    # ---- QoS plumbing ------------------------------------------------------------------------
    def _emit(self, ev: QosEvent, callback: EventCallback | None) -> None:
        name = event_name(ev)
        self.counters.add(name)
        if name == "incompatible_qos":
            log.warning(
                "%s: incompatible QoS on %s (%s side): policy %s; remote %s on %s "
                "offers %s, requested %s",
                self.name,
                ev.key,
                ev.side,
                ev.policy,
                ev.remote,  # type: ignore[attr-defined]
                ev.remote_key,  # type: ignore[attr-defined]
                ev.offered,  # type: ignore[attr-defined]
                ev.requested,  # type: ignore[attr-defined]
            )
        elif name in _WARN_EVENTS:
            self.ratelog.warning(
                f"{name}:{ev.key}",
                "%s: %s on %s: %s",
                self.name,
                name,
                ev.key,
                msgspec.json.encode(ev).decode(),
            )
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

    def _register(self, entity: Entity) -> None:
        self._discovery.add(entity)
        if entity.needs_tick:
            self._start_ticking(entity)
        if isinstance(entity, Publisher) and entity.reports_loss:
            self._receive_loss_reports(entity)
        if isinstance(entity, Publisher) and entity.heartbeating:
            with self._reg_lock:
                if self._closed:
                    return
                self._heartbeaters = (*self._heartbeaters, entity)
                self._timer.add(self)

    def _receive_loss_reports(self, pub: Publisher[Any]) -> None:
        with self._reg_lock:
            if self._closed:
                return
            self._reporting[pub.id.partition(".")[2]] = pub
            if self._loss_sub is not None:
                return
            try:
                self._loss_sub = self.session.declare_subscriber(
                    loss_keyexpr(str(self.session.zid())), direct(self._on_loss_report)
                )
            except Exception as exc:  # zenoh.ZError (an ACL): losses stay the readers' count
                self.ratelog.warning("loss-reports", "%s: no loss reports: %r", self.name, exc)

    def _on_loss_report(self, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        pub = self._reporting.get(key.rpartition("/")[2])
        if pub is None:
            return  # a writer of another node of this session, or one already closed
        try:
            reader, ranges = decode_report(sample.payload.to_bytes())
        except ValueError as exc:
            self.counters.add("bad_loss_reports")
            self.ratelog.warning(
                "loss-report", "%s: bad loss report on %s: %s", self.name, key, exc
            )
            return
        pub._reader_lost(reader, ranges)

    def _report_loss(self, writer: str, reader: str, ranges: list[tuple[int, int]]) -> None:
        """Tell ``writer`` that ``reader`` missed its samples in ``ranges`` (DROP: a reader's
        receive thread must never block on it; a lost report is repeated by the next)."""
        try:
            self.session.put(
                loss_key(writer),
                encode_report(reader, ranges),
                congestion_control=zenoh.CongestionControl.DROP,
            )
        except Exception as exc:  # zenoh.ZError: the session is closing, or an ACL
            self.counters.add("loss_report_errors")
            self.ratelog.warning(
                "loss-report-put", "%s: loss report to %s failed: %s", self.name, writer, short(exc)
            )

    @property
    def _known(self) -> dict[str, tuple[str, str, QoSProfile, str]]:
        """The discovery tokens seen (token key -> role, entity id, profile, key)."""
        return self._discovery.known

    def _start_ticking(self, entity: Entity) -> None:
        """Have the process-wide QoS timer call ``entity._tick`` from now on."""
        with self._reg_lock:
            if self._closed or entity in self._ticking:
                return
            self._ticking = (*self._ticking, entity)
            self._timer.add(self)  # under _reg_lock: close() cannot slip in between

    def _forget(self, entity: Entity) -> None:
        self._discovery.remove(entity)
        with self._reg_lock:
            if entity in self._ticking:
                self._ticking = tuple(e for e in self._ticking if e is not entity)
            if entity in self._heartbeaters:
                self._heartbeaters = tuple(e for e in self._heartbeaters if e is not entity)
            if isinstance(entity, Publisher):
                self._reporting.pop(entity.id.partition(".")[2], None)

    def _tick(self, now: float) -> None:
        """Called by the QoS timer thread every TICK_S."""
        with self._tick_lock:
            if self._closed:
                return
            for e in self._ticking:
                try:
                    e._tick(now)
                except Exception as exc:
                    self.ratelog.warning("qos-timer", "qos timer failed: %r", exc)
            if self._heartbeaters and now >= self._hb_next:
                # Writers are checked every HEARTBEAT_S, not every tick: a node may have
                # hundreds of them, and a heartbeat is only owed after an idle period.
                self._hb_next = now + HEARTBEAT_S
                for p in self._heartbeaters:
                    try:
                        p._heartbeat()
                    except Exception as exc:
                        self.ratelog.warning("qos-timer", "heartbeat failed: %r", exc)

    def _sender(self) -> Sender:
        with self._reg_lock:
            if self._send_thread is None:
                self._send_thread = Sender(self.name)
            return self._send_thread

    # ---- public API --------------------------------------------------------------------------
    @overload
    def publisher(
        self, key: str, qos: QoSProfile, /, on_event: EventCallback | None = None
    ) -> Publisher[Any]: ...

    @overload
    def publisher(
        self, key: str, msg_type: type[T], qos: QoSProfile, /, on_event: EventCallback | None = None
    ) -> Publisher[T]: ...

    def publisher(
        self, key: str, *args: Any, on_event: EventCallback | None = None
    ) -> Publisher[Any]:
        """A writer on ``key``: ``publisher(key, Type, qos)`` (typed: its ``put`` takes a
        ``Type``, as rclpy's ``create_publisher(Type, topic, qos)``) or ``publisher(key,
        qos)``. TypeError naming the argument for anything else."""
        msg_type, qos, on_event = _publisher_args(key, args, on_event)
        pub: Publisher[Any] = Publisher(self, key, qos, on_event)
        pub.msg_type = msg_type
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

    def subscription(
        self,
        key: str,
        msg_type: type[T],
        qos: QoSProfile,
        callback: Callable[[T], None] | Callable[[T, SampleInfo], None],
        on_event: EventCallback | None = None,
    ) -> Subscriber[T]:
        """A reader with rclpy's one callback signature: ``callback(msg)``, or
        ``callback(msg, info)`` with the :class:`SampleInfo` (key, writer, strength, source
        time) when it takes two positional parameters. :meth:`subscriber` is the older form
        (``callback(msg, key)``, ``info_callback(msg, info)``), kept for its callers."""
        if _positional_params(callback) >= 2:
            return self.subscriber(key, msg_type, qos, None, on_event, info_callback=callback)  # type: ignore[arg-type]
        one: Callable[[T], None] = callback  # type: ignore[assignment]
        return self.subscriber(key, msg_type, qos, lambda msg, _key: one(msg), on_event)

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
        """Leave the QoS timer, undeclare everything and close the session (idempotent)."""
        with self._reg_lock:
            if self._closed:
                return
            self._closed = True
        self._timer.remove(self)
        # A tick of this node in progress finishes first (at most 2 s, as the old per-node
        # timer's join; immediately if this is the timer thread itself).
        if self._tick_lock.acquire(timeout=2.0):
            self._ticking = ()
            self._tick_lock.release()
        # Entities with direct callbacks go first (their undeclare releases the GIL and waits
        # for callbacks in flight); then no callback of this node can be waiting for the GIL
        # while an advanced entity's undeclare holds it (see direct()).
        direct_first = [
            *(e for e in self._entities if _has_direct_callback(e)),
            *([self._loss_sub] if self._loss_sub is not None else []),
            *([self._discovery] if self._owns_discovery else []),
        ]
        rest = [e for e in reversed(self._entities) if not _has_direct_callback(e)]
        # Writers' histories get one CLOSE_FLUSH_S in all to reach Zenoh (a final diagnostic
        # must not be lost to the close; a stuck link must not hold it for ever).
        flush_until = _monotonic() + CLOSE_FLUSH_S
        for entity in (*direct_first, *rest):
            try:
                if isinstance(entity, Publisher):
                    entity.undeclare(flush=max(0.0, flush_until - _monotonic()))
                else:
                    entity.undeclare()
            except Exception:  # already gone with the session
                pass
        if self._node_token is not None:
            try:
                self._node_token.undeclare()
            except Exception:  # already gone with the session
                pass
        if self.owns_session:
            self.session.close()  # returns a sender blocked in a Zenoh put, if any
        if self._send_thread is not None:
            self._send_thread.stop(timeout=2.0)

    def __enter__(self) -> Node:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _publisher_args(
    key: str, args: tuple[Any, ...], on_event: EventCallback | None
) -> tuple[type[Any] | None, QoSProfile, EventCallback | None]:
    """(message type or None, profile, on_event) of ``Node.publisher``'s two forms."""
    if args and isinstance(args[0], QoSProfile) and len(args) <= 2:
        return None, args[0], args[1] if len(args) == 2 else on_event
    if (
        len(args) in (2, 3)
        and isinstance(args[0], type)
        and issubclass(args[0], msgspec.Struct)
        and isinstance(args[1], QoSProfile)
    ):
        return args[0], args[1], args[2] if len(args) == 3 else on_event
    raise TypeError(
        f"Node.publisher({key!r}, ...): expected (key, qos) or (key, Type, qos) "
        f"with Type a msgspec.Struct, got {tuple(type(a).__name__ for a in args)}"
    )


def _positional_params(fn: Callable[..., Any]) -> int:
    """How many positional parameters ``fn`` takes (a ``*args`` counts as many)."""
    try:
        params = inspect.signature(fn).parameters.values()
    except (TypeError, ValueError):  # a builtin without a signature: the two-argument form
        return 2
    kinds = [p.kind for p in params]
    if inspect.Parameter.VAR_POSITIONAL in kinds:
        return 2
    return sum(
        k in (inspect.Parameter.POSITIONAL_ONLY, inspect.Parameter.POSITIONAL_OR_KEYWORD)
        for k in kinds
    )
