"""The writer: a :class:`Publisher` of one msgspec type on one key with a QoS profile.

Its sequence numbers, heartbeats and attachment are middleware/dds/wire.py's; a RELIABLE +
KEEP_ALL writer's history and sender are middleware/dds/writer_history.py's; the samples its
readers report lost are middleware/dds/lossreport.py's.
"""

from __future__ import annotations

import threading
import time
from collections import OrderedDict
from typing import TYPE_CHECKING, Any, Generic, TypeVar

import msgspec
import zenoh
import zenoh.ext as zext

from .entity import Entity, EventCallback, congestion, entity_id, reliability, short, uses_advanced
from .events import DeadlineMissed, LivelinessLost, SampleLost
from .lossreport import MAX_READERS, SpentSeqs
from .qos import Durability, Ownership, QoSProfile, Reliability, incompatible_policies
from .qos import Liveliness as LivelinessKind
from .wire import (
    FLAG_MISS_DETECTION,
    FLAG_REFUSES,
    HEARTBEAT_BIT,
    HEARTBEAT_REPEAT,
    HEARTBEAT_S,
    SEQ,
    attachment_tail,
)
from .writer_history import CLOSE_FLUSH_S, WriterHistory

if TYPE_CHECKING:
    from .node import Node

T = TypeVar("T", bound=msgspec.Struct)
_monotonic = time.monotonic


class Publisher(Entity, Generic[T]):
    """Publishes one msgspec type on one key with a QoS profile.

    A RELIABLE + KEEP_ALL writer (congestion control BLOCK) has a writer history, as in DDS:
    ``put`` queues the sample in it and the node's sender thread hands it to Zenoh. When the
    history is full (``qos.history_bound`` samples, or ``writer_history.MAX_PENDING_BYTES``:
    a slow or frozen reader holds the link) ``put`` waits for room at most
    ``qos.max_blocking_time``,
    and then *refuses* the sample (DDS RETCODE_TIMEOUT): it returns False, raises a
    ``blocking_timeout`` event, counts :attr:`blocking_timeouts` and logs (rate-limited). The
    refused sample's sequence number is spent, so its RELIABLE readers count it in a
    ``sample_lost`` (at the next sample, or the next heartbeat for a lost tail).
    :attr:`max_blocked` is the longest a put waited (seconds), :attr:`max_send_blocked` the
    longest the sender thread's Zenoh put of this writer blocked.

    Other writers put on the caller's thread (Zenoh DROPs instead of blocking). ``put`` also
    returns False, counting ``put_errors`` and logging, when Zenoh refuses the put (session
    closed); that sample's sequence number is spent too. Concurrent ``put`` calls on one
    publisher are safe.

    A plain RELIABLE writer (KEEP_ALL, VOLATILE: no Zenoh miss detection) sends heartbeats
    carrying its last sequence number once it has been idle for :data:`HEARTBEAT_S`, repeated
    with growing gaps (:data:`HEARTBEAT_REPEAT`), so its readers count a lost tail.
    """

    role = "w"

    def __init__(
        self, node: Node, key: str, qos: QoSProfile, on_event: EventCallback | None = None
    ) -> None:
        super().__init__(node, on_event)
        self.key = key
        self.qos = qos
        self._encode = msgspec.msgpack.Encoder().encode
        self.msg_type: type[Any] | None = None  # set by the typed Node.publisher(key, Type, qos)
        common: dict[str, Any] = {
            "congestion_control": congestion(qos),
            "reliability": reliability(qos),
        }
        reliable = qos.reliability is Reliability.RELIABLE
        latched = qos.durability is Durability.TRANSIENT_LOCAL
        self.advanced = uses_advanced(qos)
        miss_detection = self.advanced and reliable
        if self.advanced:
            # TRANSIENT_LOCAL KEEP_ALL keeps RESOURCE_LIMITS max_samples for late joiners.
            depth = qos.history_bound
            self._pub: Any = zext.declare_advanced_publisher(
                node.session,
                key,
                cache=zext.CacheConfig(
                    depth,
                    replies_config=zext.RepliesConfig(
                        congestion_control=zenoh.CongestionControl.BLOCK
                    ),
                ),
                # (the stub lacks the binding's None defaults)
                sample_miss_detection=(
                    zext.MissDetectionConfig(sporadic_heartbeat=HEARTBEAT_S)  # type: ignore[call-arg]
                    if miss_detection
                    else None
                ),
                publisher_detection=latched,
                **common,
            )
        else:
            self._pub = node.session.declare_publisher(key, **common)
        self._zput = self._pub.put
        self.id = entity_id(self._pub.id)
        self._flags = (FLAG_MISS_DETECTION if miss_detection else 0) | (
            FLAG_REFUSES if qos.blocks_when_congested else 0
        )
        self._attach_tail = self._make_tail(qos)
        self._seq = 0
        self._seq_lock = threading.RLock()
        self._pack_seq = SEQ.pack
        self._manual = qos.lease is not None and qos.liveliness is LivelinessKind.MANUAL_BY_TOPIC
        self._deadline = qos.deadline
        self.needs_tick = self._deadline is not None or self._manual
        self.sent = 0
        self.put_errors = 0
        self.heartbeats = 0
        # Heartbeats: plain RELIABLE writers (advanced ones have Zenoh's miss detection)
        # and writers that refuse samples (a refused tail is no gap Zenoh can see).
        self.heartbeating = reliable and (not self.advanced or qos.blocks_when_congested)
        self._hb_sent_seq = 0  # last sequence number a heartbeat announced
        self._hb_seen_seq = 0  # sequence number at the previous heartbeat check
        self._hb_idle = 0  # heartbeat checks in a row with no put
        # Readers report their gaps to writers that refuse samples (middleware/dds/lossreport.py):
        # the sequence numbers this writer spent itself are told apart from those lost on
        # the way.
        self.reports_loss = qos.blocks_when_congested
        self._spent = SpentSeqs()
        self._reported: OrderedDict[str, SpentSeqs] = OrderedDict()  # reader -> its gaps
        self.samples_lost_on_link_cut = 0
        self.deadline_missed = 0
        self.liveliness_lost = 0
        self._last_put: float | None = None
        self._deadline_next: float | None = None
        self._lease_lost = False
        # BLOCK writers: a bounded history in front of the node's sender thread (see put()).
        self._history = (
            WriterHistory(self, qos, node._sender().submit) if qos.blocks_when_congested else None
        )
        self._declare_discovery()
        node._register(self)

    def _make_tail(self, qos: QoSProfile) -> bytes:
        """The constant part of the attachment; put() prefixes the sequence number."""
        strength = qos.ownership_strength if qos.ownership is Ownership.EXCLUSIVE else 0
        return attachment_tail(self.id, strength, qos.lifespan, self._flags)

    @property
    def sequence(self) -> int:
        """The sequence number of the last sample put (0 before the first)."""
        return self._seq

    def set_ownership_strength(self, strength: int) -> None:
        """Change this writer's OWNERSHIP_STRENGTH at run time (DDS ``set_qos``): from the next
        sample on, readers arbitrate with the new value. The discovery token keeps the
        strength the writer was created with (re-declaring it would look like the writer
        leaving and coming back); readers take a writer's strength from its samples."""
        with self._seq_lock:
            self.qos = self.qos.replace(ownership_strength=int(strength))
            self._attach_tail = self._make_tail(self.qos)

    def set_lifespan(self, lifespan: float | None) -> None:
        """Change this writer's LIFESPAN at run time (DDS ``set_qos``; None: infinite): the
        attachment carries it from the next sample on, and readers apply it (or their own, if
        shorter) to that sample and the ones after it; samples already kept keep the
        expiry they arrived with. ValueError unless ``lifespan`` is None or > 0."""
        with self._seq_lock:
            self.qos = self.qos.replace(lifespan=lifespan)
            self._attach_tail = self._make_tail(self.qos)

    def set_deadline(self, deadline: float | None) -> None:
        """Change the DEADLINE this writer offers at run time (DDS ``set_qos``; None:
        infinite): from now on a gap of more than ``deadline`` between two puts raises
        ``deadline_missed`` on the writer, counting from the last put (or from now if it has
        not put yet). Readers check the deadline *they* requested; the request-vs-offered
        check of discovery keeps the writer's initial deadline (its token is not re-declared:
        that would look like the writer leaving). ValueError unless None or > 0."""
        with self._seq_lock:
            self.qos = self.qos.replace(deadline=deadline)
            self._deadline = deadline
            if deadline is None:
                self._deadline_next = None
            else:
                self._deadline_next = (self._last_put or _monotonic()) + deadline
        if deadline is not None and not self.needs_tick:
            self.needs_tick = True
            self._node._start_ticking(self)

    def _heartbeat(self) -> None:
        """Called every HEARTBEAT_S by the node's QoS timer: announce the last sequence number
        to readers once the writer is idle (the timer never blocks on a put in flight)."""
        seq = self._seq
        if seq == 0:
            return
        if seq != self._hb_seen_seq or self.pending:  # puts since the last check, or
            self._hb_seen_seq = seq  # samples still on their way to Zenoh: not idle
            self._hb_idle = 0
            return
        self._hb_idle += 1
        if (
            seq == self._hb_sent_seq
            and self._hb_idle not in HEARTBEAT_REPEAT
            and (self._hb_idle % HEARTBEAT_REPEAT[-1])
        ):
            return
        if not self._seq_lock.acquire(blocking=False):
            return  # a put is in flight: it will be newer than this heartbeat
        try:
            seq = self._seq
            if self.pending:  # queued meanwhile: the heartbeat would overtake them
                return
            try:
                # DROP: the timer thread must never block; a dropped heartbeat is repeated.
                self._node.session.put(
                    self.key,
                    b"",
                    attachment=self._pack_seq(seq | HEARTBEAT_BIT) + self._attach_tail,
                    congestion_control=zenoh.CongestionControl.DROP,
                )
            except Exception as exc:  # the session is closing
                self._node.ratelog.warning(
                    f"heartbeat:{self.key}", "heartbeat on %s failed: %r", self.key, exc
                )
                return
            self._hb_sent_seq = seq
            self.heartbeats += 1
        finally:
            self._seq_lock.release()

    def put(self, msg: T) -> bool:
        """Publish ``msg``. False: refused after waiting ``max_blocking_time`` for room in a
        full history (RELIABLE + KEEP_ALL), or refused by Zenoh (see the class)."""
        payload = self._encode(msg)
        if self._history is not None:
            return self._history.put(payload)
        # The lock keeps sequence numbers in sending order when threads share a publisher
        # (uncontended acquire/release: ~0.1 us; ``with`` costs twice that). Reentrant: a
        # signal handler may put again.
        lock = self._seq_lock
        lock.acquire()
        try:
            seq = self._seq = self._seq + 1
            try:
                self._zput(payload, attachment=self._pack_seq(seq) + self._attach_tail)
            except Exception as exc:  # zenoh.ZError: the session is closed or closing
                self._put_failed(seq, exc)
                return False
            self.sent += 1
        finally:
            lock.release()
        if self._deadline is not None or self._manual:
            self._touch(_monotonic())
        return True

    def _put_failed(self, seq: int, exc: BaseException) -> None:
        with self._seq_lock:
            self._spent.add(seq)
        self.put_errors += 1
        self._node.counters.add("put_errors")
        self._node.ratelog.warning(
            f"put:{self.key}", "put %d on %s failed: %s", seq, self.key, short(exc)
        )

    def _reader_lost(self, reader: str, ranges: list[tuple[int, int]]) -> None:
        """Reader ``reader`` reported samples ``[first, last]`` missing: those this writer did
        not spend itself, and that this reader had not reported yet (a report repeats the
        latest ranges), were lost after the writer handed them to Zenoh (a cut link).
        Counted in :attr:`samples_lost_on_link_cut` (and the node's counter of that name),
        raised as a writer-side ``sample_lost`` naming the reader, logged (rate-limited)."""
        n = 0
        with self._seq_lock:
            seen = self._reported.pop(reader, None) or SpentSeqs()
            self._reported[reader] = seen  # the most recent reader last
            while len(self._reported) > MAX_READERS:
                self._reported.popitem(last=False)
            for first, last in ranges:
                last = min(last, self._seq)  # never more than was written
                if last < first:
                    continue
                for a, b in seen.uncovered(first, last):
                    n += b - a + 1 - self._spent.count_in(a, b)
                seen.add_range(first, last)
            if n <= 0:
                return
            self.samples_lost_on_link_cut += n
            total = self.samples_lost_on_link_cut
        self._node.counters.add("samples_lost_on_link_cut", n)
        self._emit(
            SampleLost(
                side="writer",
                key=self.key,
                policy="reliability",
                t=time.time(),
                writer=self.id,
                count=n,
                total_count=total,
                reader=reader,
            )
        )

    def _touch(self, now: float) -> None:
        """A sample was written at ``now``: the deadline and the MANUAL lease restart."""
        self._last_put = now
        if self._deadline is not None:
            self._deadline_next = now + self._deadline
        self._lease_lost = False

    @property
    def pending(self) -> int:
        """Samples accepted by put() and not yet handed to Zenoh (RELIABLE + KEEP_ALL)."""
        return self._history.pending if self._history is not None else 0

    @property
    def blocking_timeouts(self) -> int:
        """Puts refused after ``max_blocking_time`` (DDS RETCODE_TIMEOUT)."""
        return self._history.blocking_timeouts if self._history is not None else 0

    @property
    def max_blocked(self) -> float:
        """The longest a put waited for room in the history, seconds."""
        return self._history.max_blocked if self._history is not None else 0.0

    @property
    def max_send_blocked(self) -> float:
        """The longest the sender thread's Zenoh put of this writer blocked, seconds."""
        return self._history.max_send_blocked if self._history is not None else 0.0

    def flush(self, timeout: float) -> bool:
        """Wait until every accepted sample has been handed to Zenoh, at most ``timeout``
        seconds; False if some are still pending."""
        return self._history.flush(timeout) if self._history is not None else True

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
        dl, nxt = self._deadline, self._deadline_next  # set_deadline() may change them
        if dl is not None and nxt is not None and now > nxt:
            self.deadline_missed += 1
            self._deadline_next = nxt + dl
            self._emit(
                DeadlineMissed(
                    side="writer",
                    key=self.key,
                    policy="deadline",
                    t=time.time(),
                    deadline=dl,
                    total_count=self.deadline_missed,
                    writer=self.id,
                )
            )
        lease = self.qos.lease
        if (
            self._manual
            and lease is not None
            and self._last_put is not None
            and not self._lease_lost
            and now - self._last_put > lease
        ):
            self._lease_lost = True
            self.liveliness_lost += 1
            self._emit(
                LivelinessLost(
                    side="writer",
                    key=self.key,
                    policy="liveliness",
                    t=time.time(),
                    lease=lease,
                    total_count=self.liveliness_lost,
                )
            )

    def undeclare(self, flush: float = CLOSE_FLUSH_S) -> None:
        """Undeclare, after waiting at most ``flush`` seconds for the history to reach Zenoh;
        samples still pending then are not sent (counted in ``put_errors``, logged)."""
        if self._history is not None:
            self._history.close(flush)
        super().undeclare()
        self._pub.undeclare()
