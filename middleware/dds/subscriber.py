"""The reader: a :class:`Subscriber` decoding one msgspec type from a key expression.

Per sample: the writer and its sequence number (middleware/dds/reader_sequence.py), then the
policy pipeline built once from the profile (middleware/dds/reader_policies.py), then delivery.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from typing import TYPE_CHECKING, Any, Generic, TypeVar

import msgspec
import zenoh
import zenoh.ext as zext

from .entity import Entity, EventCallback, SampleInfo, direct, entity_id, short, uses_advanced
from .events import LivelinessChanged, OwnershipChanged, SampleLost
from .limits import MAX_PAYLOAD_BYTES
from .ownership import Change, OwnershipArbiter
from .qos import Durability, History, Ownership, QoSProfile, Reliability, incompatible_policies
from .qos import Liveliness as LivelinessKind
from .reader_policies import (
    Arrival,
    Deadline,
    Exclusive,
    KeepLast,
    Lease,
    Pipeline,
    WriterState,
    always,
    build,
)
from .reader_sequence import Sequence, WriterInfo

if TYPE_CHECKING:
    from .node import Node

T = TypeVar("T", bound=msgspec.Struct)


class Subscriber(Entity, Generic[T]):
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
        # A key without wildcards only ever matches itself: no per-sample key string.
        self._fixed_key = "" if "*" in key else str(self._keyexpr)
        self._decode = msgspec.msgpack.Decoder(msg_type).decode
        self._callback = callback
        self._info_callback = info_callback
        self._lock = threading.Lock()
        self._writers: dict[str, WriterState] = {}
        self._arbiter = (
            OwnershipArbiter(qos.deadline) if qos.ownership is Ownership.EXCLUSIVE else None
        )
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
        self.advanced = uses_advanced(qos)
        self._sequence = Sequence(self, reliable, self.advanced and reliable, qos.lifespan)
        # The policies of the profile, each built once.
        depth = qos.depth if qos.history is History.KEEP_LAST else 0
        self._history = KeepLast(depth) if depth else None
        self._deadline = Deadline(self, qos.deadline) if qos.deadline is not None else None
        self._exclusive = Exclusive(self, self._arbiter) if self._arbiter is not None else None
        # An advanced VOLATILE reader drops samples written before it existed (source
        # timestamps): miss recovery would replay the writers' caches to it. Plain readers
        # never get replays.
        self._volatile_since = time.time() if self.advanced and not latched else None
        self._need_time = (
            self._volatile_since is not None
            or info_callback is not None
            or (depth > 0 and qos.lifespan is not None)
        )
        # Per-writer last-sample times (MANUAL_BY_TOPIC leases); switched on later too, when a
        # writer with a lease is discovered.
        self._lease = (
            Lease(self)
            if qos.liveliness is LivelinessKind.MANUAL_BY_TOPIC and qos.lease is not None
            else None
        )
        self._build()
        if self.advanced:
            # Late joiners ask for the last depth (KEEP_LAST) or max_samples (KEEP_ALL) per key;
            # a writer keeps at most its own bound, so they get min(the two).
            history = (
                zext.HistoryConfig(
                    detect_late_publishers=True, max_samples=qos.history_bound, max_age=qos.lifespan
                )
                if latched
                else None
            )
            self._sub: Any = zext.declare_advanced_subscriber(
                node.session,
                key,
                self._on_sample,  # indirect: see direct()
                history=history,
                # (the stub lacks the binding's None defaults)
                recovery=zext.RecoveryConfig(heartbeat=True) if reliable else None,  # type: ignore[call-arg]
            )
            if reliable:
                self._miss = self._sub.sample_miss_listener(self._on_miss)
        else:
            handler = direct(self._on_sample) if node.callbacks == "direct" else self._on_sample
            self._sub = node.session.declare_subscriber(key, handler)
        self.id = entity_id(self._sub.id)
        self._declare_discovery()
        node._register(self)

    def _build(self) -> None:
        """(Re)build the pipeline: at creation, and when a lease starts being tracked."""
        pipeline = build(
            self,
            need_time=self._need_time,
            volatile_since=self._volatile_since,
            lease=self._lease,
            exclusive=self._exclusive,
            history=self._history,
            deadline=self._deadline,
        )
        # No policy at all: the fast path (decode, deliver), unless a sample's writer has a
        # lifespan or writers were found incompatible (checked per sample).
        self._plain = self._callback is not None and pipeline.empty
        self._pipeline: Pipeline = pipeline if not pipeline.empty else always(self)
        self._tickers = self._pipeline.tickers
        self.needs_tick = self._deadline is not None or self._lease is not None

    # ---- discovery / liveliness --------------------------------------------------------------
    def _on_discovery(self, role: str, remote: str, qos: QoSProfile, key: str, up: bool) -> None:
        if role != "w" or not self._keyexpr.intersects(zenoh.KeyExpr(key)):
            return
        now = time.monotonic()
        if not up:
            self._incompatible.discard(remote)
            with self._lock:
                w = self._writers.pop(remote, None)
                self._sequence.depart(remote)
            if w is not None and w.matched and w.alive:
                self._liveliness(remote, False, "token gone")
            if self._arbiter is not None:
                self._ownership(self._arbiter.forget(remote, now, "owner's token gone"))
            return
        bad = incompatible_policies(qos, self.qos)
        if bad:
            self._remote_incompatible(remote, key, qos, self.qos, bad)
            return
        if (
            self._lease is None
            and qos.liveliness is LivelinessKind.MANUAL_BY_TOPIC
            and qos.lease is not None
        ):
            self._lease = Lease(self)  # this writer's lease is checked from now on
            self._build()
            self._node._start_ticking(self)
        with self._lock:
            w = self._writers.get(remote)
            if w is None:
                w = self._writers[remote] = WriterState(qos, key)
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
        self._emit(
            LivelinessChanged(
                side="reader",
                key=self.key,
                policy="liveliness",
                t=time.time(),
                writer=writer,
                alive=alive,
                alive_count=a,
                not_alive_count=n,
                reason=reason,
            )
        )

    def _ownership(self, changes: list[Change]) -> None:
        for c in changes:
            self._emit(
                OwnershipChanged(
                    side="reader",
                    key=c.key,
                    policy="ownership",
                    t=time.time(),
                    previous=c.previous,
                    owner=c.owner,
                    strength=c.strength,
                    reason=c.reason,
                )
            )

    # ---- losses ------------------------------------------------------------------------------
    def _lost(self, writer: str, count: int) -> None:
        with self._lock:
            self.samples_lost += count
            total = self.samples_lost
        self._emit(
            SampleLost(
                side="reader",
                key=self.key,
                policy="reliability",
                t=time.time(),
                writer=writer,
                count=count,
                total_count=total,
            )
        )

    def _gap(self, info: WriterInfo, first: int, last: int) -> None:
        """Samples ``first..last`` of a writer never arrived: count them, and tell a writer
        that refuses samples which ones (it tells its refusals from losses on the way)."""
        self._lost(info.writer, last - first + 1)
        if info.recent is not None:
            info.recent.append((first, last))
            self._report(info)

    def _report(self, info: WriterInfo) -> None:
        """Send ``info``'s writer the latest gaps (middleware/dds/lossreport.py)."""
        assert info.recent is not None
        self._node._report_loss(info.writer, self.id, list(info.recent))

    def _on_miss(self, miss: Any) -> None:
        writer = entity_id(miss.source)
        if self._sequence.counts_gaps_of(writer):
            return  # this reader counts that writer's gaps from its sequence numbers
        self._lost(writer, int(miss.nb))

    # ---- samples -----------------------------------------------------------------------------
    def _decode_sample(self, sample: zenoh.Sample, key: str) -> Any:
        """The typed message of ``sample``, or None after counting and logging a bad payload
        (over the size cap, which is checked before any decoding, or failing validation)."""
        data = sample.payload.to_bytes()
        if len(data) > MAX_PAYLOAD_BYTES:
            self._bad_payload(
                key, ValueError(f"{len(data)} bytes is over the {MAX_PAYLOAD_BYTES} cap")
            )
            return None
        try:
            return self._decode(data)
        except Exception as exc:  # any failure of decoding, RecursionError included
            self._bad_payload(key, exc)
            return None

    def _bad_payload(self, key: str, exc: Exception) -> None:
        self.decode_errors += 1
        self._node.counters.add("decode_errors")
        # Keyed on the subscription's key expression, not the sample's key: a sender making up
        # keys must not grow the log's memory (ratelimit bounds it anyway).
        self._node.ratelog.warning(
            f"decode:{self.key}", "undecodable payload on %s: %s", key, short(exc)
        )

    def _on_sample(self, sample: zenoh.Sample) -> None:
        key = self._fixed_key or str(sample.key_expr)
        info = self._sequence.arrive(sample)
        if info is None:
            return  # a heartbeat
        if self._plain and info.span is None and not self._incompatible:
            # No policy to apply to this sample: decode and deliver (the common case; the
            # decoding of _decode_sample inlined, a call less per sample).
            data = sample.payload.to_bytes()
            try:
                if len(data) > MAX_PAYLOAD_BYTES:
                    raise ValueError(f"{len(data)} bytes is over the {MAX_PAYLOAD_BYTES} cap")
                msg = self._decode(data)
            except Exception as exc:  # any failure of decoding, RecursionError included
                self._bad_payload(key, exc)
                return
            self.received += 1
            try:
                self._callback(msg, key)  # type: ignore[misc]  # _plain: there is one
            except Exception as exc:  # never raise into Zenoh's thread
                self._callback_failed(key, exc)
            return
        a = Arrival(key, info)
        pipeline = self._pipeline
        for f in pipeline.filters:
            if not f.admit(sample, a):
                return
        msg = self._decode_sample(sample, key)
        if msg is None:
            return
        self.received += 1
        for k in pipeline.keepers:
            k.keep(a, msg)
        try:
            if self._callback is not None:
                self._callback(msg, key)
            if self._info_callback is not None:
                self._info_callback(msg, SampleInfo(key, info.writer, info.strength, a.src_time))
        except Exception as exc:  # never raise into Zenoh's thread
            self._callback_failed(key, exc)

    def _callback_failed(self, key: str, exc: Exception) -> None:
        self._node.counters.add("callback_errors")
        self._node.ratelog.warning(f"callback:{self.key}", "callback for %s failed: %r", key, exc)

    def _tick(self, now: float) -> None:
        for t in self._tickers:
            t.tick(now)

    # ---- KEEP_LAST history -------------------------------------------------------------------
    def latest(self, key: str) -> T | None:
        """Last sample received on ``key`` that is within its lifespan (the writer's, or the
        reader's if shorter; KEEP_LAST only)."""
        return self._history.latest(key) if self._history is not None else None

    def history(self, key: str) -> list[T]:
        """The kept samples of ``key`` within their lifespan, oldest first (KEEP_LAST only)."""
        return self._history.live(key) if self._history is not None else []

    def keys(self) -> list[str]:
        """The keys (instances) seen so far under KEEP_LAST."""
        return list(self._history.per_key) if self._history is not None else []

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
