"""The typed publish/subscribe seam: msgspec on the wire, QoS profiles mapped onto Zenoh.

No other module of zfleet calls Zenoh's put / subscribe / liveliness directly: a :class:`Node`
owns the session and hands out :class:`Publisher` and :class:`Subscriber` objects. Decoding
failures are counted per key and logged (rate-limited); nothing raises out of a Zenoh callback.

QoS beyond what Zenoh offers natively is enforced here (docs/QOS.md has the table):

- every publisher / subscriber declares a discovery liveliness token
  ``@zfqos/<key>/<w|r>/<QoSProfile.to_token()>/<entity id>`` (middleware/discovery.py); the
  other side checks the DDS
  request-vs-offered rules and raises ``incompatible_qos`` (a reader then drops that writer's
  samples);
- every sample carries a Zenoh attachment: an 8-byte little-endian sequence number followed by
  ``[writer id, ownership strength, lifespan, flags]`` (msgpack, the same bytes for every sample
  of a writer), never inside the msgspec payload;
- Zenoh *advanced* publishers / subscribers (cache, history, miss recovery) are used only where
  the profile needs them: TRANSIENT_LOCAL (late joiners), and RELIABLE + KEEP_LAST, whose
  writers DROP under congestion and recover from the cache. RELIABLE + KEEP_ALL writers BLOCK
  instead, lose nothing, and are plain Zenoh publishers; their readers (and any RELIABLE reader
  of a writer without miss detection) raise ``sample_lost`` on gaps of the attachment sequence,
  and on the writer's heartbeats (its last sequence number, sent once it is idle), so a lost
  tail is counted too; a writer's sequence state outlives a token flap;
- EXCLUSIVE ownership, deadline, lifespan and MANUAL_BY_TOPIC leases are enforced on the reader
  side, deadline and lease also on the writer side, by one QoS timer thread per process
  (:data:`TIMER`, shared by every node; it runs while a node has something to check).
"""

from __future__ import annotations

import logging
import os
import queue
import struct
import threading
import time
from collections import OrderedDict, defaultdict, deque
from collections.abc import Callable
from typing import Any, Generic, Literal, NamedTuple, TypeVar

import msgspec
import zenoh
import zenoh.ext as zext

from .discovery import Discovery, token_key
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
from .lossreport import SpentSeqs, decode_report, encode_report, loss_key, loss_keyexpr
from .messages import MAX_PAYLOAD_BYTES
from .nodeinfo import node_token
from .ownership import Change, OwnershipArbiter
from .qos import Durability, History, Ownership, QoSProfile, Reliability, incompatible_policies
from .qos import Liveliness as LivelinessKind
from .ratelimit import RateLimitedLog

T = TypeVar("T", bound=msgspec.Struct)
log = logging.getLogger("zfleet.pubsub")

# Sporadic heartbeat period of advanced RELIABLE writers (last-sample miss detection), seconds,
# and the period at which plain RELIABLE writers check whether they owe their readers one.
HEARTBEAT_S = 0.5
# A plain RELIABLE writer idle for this many heartbeat periods repeats its heartbeat (a first
# one may have been lost with a link), doubling the gap up to the last value: 0.5, 1, 2, 4, 8 s.
HEARTBEAT_REPEAT = (1, 2, 4, 8, 16)
TICK_S = 0.01
EventCallback = Callable[[QosEvent], None]
# Events logged as (rate-limited) warnings; the others (liveliness, ownership) at debug level.
_WARN_EVENTS = frozenset({"deadline_missed", "sample_lost", "blocking_timeout", "liveliness_lost",
                          "lifespan_expired"})
# Attachment: sequence number (u64 LE, first sample 1), then the writer's constant msgpack part.
_SEQ = struct.Struct("<Q")
SEQ_BYTES = _SEQ.size
# A sequence number with this bit set is a heartbeat (empty payload): the writer's last
# sequence number so far, as the RTPS HEARTBEAT submessage carries; it lets a reader count a
# lost tail. It travels on the sample's own key, so it cannot overtake the data it counts.
HEARTBEAT_BIT = 1 << 63
# Attachment flags: the writer is an advanced publisher with Zenoh sample-miss detection.
FLAG_MISS_DETECTION = 1
# Attachment flags: the writer refuses samples when its history stays full (RELIABLE +
# KEEP_ALL); Zenoh's miss detection never sees a refused sample, so readers check this
# writer's sequence numbers themselves (and leave its Zenoh miss reports aside).
FLAG_REFUSES = 2
# Distinct writers a subscriber remembers attachments of (a bound against garbage senders),
# and the sequence numbers of writers whose token went (they may come back: a token flap).
MAX_WRITERS = 1024
# A RELIABLE + KEEP_ALL writer's history (samples accepted by put() and not yet handed to
# Zenoh) holds at most ``qos.history_bound`` samples (RESOURCE_LIMITS max_samples) and at most
# this many payload bytes (a memory bound DDS leaves to max_samples; one sample is always
# admitted, whatever its size).
MAX_PENDING_BYTES = 8 * 1024 * 1024
# How long closing a publisher waits for its history to reach Zenoh before it gives up (the
# samples left are counted in ``put_errors`` and logged).
CLOSE_FLUSH_S = 2.0
_monotonic = time.monotonic
_wall = time.time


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
    subscription, fed by a channel. At scale that was one thread per subscription (2,867 in a
    63-agent process, issue 9) and a thread hand-off per message. Every callback given to this
    only decodes, updates a few fields under a short lock, notifies, or runs an agent's tick
    (which only puts): safe on Zenoh's receive thread.

    Not for advanced subscribers: undeclaring one waits for its internal callbacks with the GIL
    held, and a direct callback waiting for the GIL would never finish (docs/ARCHITECTURE.md
    "Threads").
    """
    return zenoh.handlers.Callback(fn, indirect=False)


def _congestion(qos: QoSProfile) -> zenoh.CongestionControl:
    if qos.blocks_when_congested:
        return zenoh.CongestionControl.BLOCK
    return zenoh.CongestionControl.DROP


def _reliability(qos: QoSProfile) -> zenoh.Reliability:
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


def _entity_id(gid: Any) -> str:
    return f"{gid.zid}.{gid.eid}"


def _short(exc: BaseException, limit: int = 200) -> str:
    """An exception's text cut to ``limit`` characters (a log line, not a payload dump)."""
    text = f"{type(exc).__name__}: {exc}"
    return text if len(text) <= limit else text[:limit] + "..."


def _min_opt(a: float | None, b: float | None) -> float | None:
    if a is None:
        return b
    return a if b is None else min(a, b)


_attach_decoder = msgspec.msgpack.Decoder(tuple[str, int, float | None, int])


class QosTimer:
    """The process-wide QoS timer: one thread ticks every registered node each ``period``.

    Nodes register when they first have something to check (a deadline, a lease, an EXCLUSIVE
    arbiter with a deadline) and unregister on close; the thread starts with the first node
    and stops (joined, unless it is the caller) when the last one leaves.
    """

    def __init__(self, period: float = TICK_S) -> None:
        self.period = period
        self._lock = threading.Lock()
        self._nodes: tuple[Node, ...] = ()  # replaced, never mutated: read without the lock
        self._thread: threading.Thread | None = None
        self._stop: threading.Event | None = None

    @property
    def running(self) -> bool:
        return self._thread is not None

    def add(self, node: Node) -> None:
        with self._lock:
            if node in self._nodes:
                return
            self._nodes = (*self._nodes, node)
            if self._thread is None:
                self._stop = threading.Event()
                self._thread = threading.Thread(target=self._run, args=(self._stop,),
                                                daemon=True, name="zfleet-qos")
                self._thread.start()

    def remove(self, node: Node) -> None:
        with self._lock:
            if node not in self._nodes:
                return
            self._nodes = tuple(n for n in self._nodes if n is not node)
            if self._nodes or self._thread is None:
                return
            thread, stop = self._thread, self._stop
            self._thread = self._stop = None
        assert stop is not None
        stop.set()
        if thread is not threading.current_thread():
            thread.join(timeout=2.0)

    def _run(self, stop: threading.Event) -> None:
        while not stop.wait(self.period):
            now = _monotonic()
            for node in self._nodes:
                node._tick(now)

    def _after_fork(self) -> None:
        self._lock = threading.Lock()
        self._nodes = ()
        self._thread = self._stop = None


TIMER = QosTimer()
if hasattr(os, "register_at_fork"):
    os.register_at_fork(after_in_child=TIMER._after_fork)


class _Sender:
    """One thread per node that hands RELIABLE + KEEP_ALL writers' samples to Zenoh.

    A Zenoh put with congestion control BLOCK waits, inside Zenoh and without a bound short of
    closing the link (``wait_before_close``), for room in the link's queue: a writer to a slow
    or frozen reader blocked for 22 s. So such a writer's ``put`` only queues the sample in
    the writer's history (bounded, :meth:`Publisher.put`) and this thread does the blocking
    Zenoh put, in the order the samples were accepted (FIFO over the node's writers, as they
    share the session's link anyway)."""

    def __init__(self, name: str) -> None:
        self._q: queue.SimpleQueue[Any] = queue.SimpleQueue()
        self.submit = self._q.put
        self._thread = threading.Thread(target=self._run, daemon=True,
                                        name=f"zfleet-send-{name}")
        self._thread.start()

    def _run(self) -> None:
        get = self._q.get
        while True:
            item = get()
            if item is None:
                return
            item[0]._send(item[1], item[2], item[3])

    def stop(self, timeout: float) -> None:
        """Let the thread finish what is queued (each item fails fast once its publisher is
        undeclared) and join it for at most ``timeout`` seconds."""
        self._q.put(None)
        if self._thread is not threading.current_thread():
            self._thread.join(timeout)


class _Entity:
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
            token_key(self.role, self.id, self.qos, self.key))

    def _emit(self, ev: QosEvent) -> None:
        self._node._emit(ev, self._on_event)

    def _remote_incompatible(self, remote: str, remote_key: str, offered: QoSProfile,
                             requested: QoSProfile, policies: list[str]) -> None:
        if remote in self._incompatible:
            return
        self._incompatible.add(remote)
        self._incompat_count += 1
        side: Literal["writer", "reader"] = "writer" if self.role == "w" else "reader"
        self._emit(IncompatibleQos(
            side=side, key=self.key, policy=",".join(policies), t=time.time(), remote=remote,
            remote_key=remote_key, policies=tuple(policies), offered=offered.to_token(),
            requested=requested.to_token(), total_count=self._incompat_count))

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


class Publisher(_Entity, Generic[T]):
    """Publishes one msgspec type on one key with a QoS profile.

    A RELIABLE + KEEP_ALL writer (congestion control BLOCK) has a writer history, as in DDS:
    ``put`` queues the sample in it and the node's sender thread hands it to Zenoh. When the
    history is full (``qos.history_bound`` samples, or :data:`MAX_PENDING_BYTES`: a slow or
    frozen reader holds the link) ``put`` waits for room for at most ``qos.max_blocking_time``,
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

    def __init__(self, node: Node, key: str, qos: QoSProfile,
                 on_event: EventCallback | None = None) -> None:
        super().__init__(node, on_event)
        self.key = key
        self.qos = qos
        self._encode = msgspec.msgpack.Encoder().encode
        common: dict[str, Any] = {
            "congestion_control": _congestion(qos),
            "reliability": _reliability(qos),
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
                sample_miss_detection=(zext.MissDetectionConfig(sporadic_heartbeat=HEARTBEAT_S)  # type: ignore[call-arg]
                                       if miss_detection else None),
                publisher_detection=latched,
                **common,
            )
        else:
            self._pub = node.session.declare_publisher(key, **common)
        self._zput = self._pub.put
        self.id = _entity_id(self._pub.id)
        self._flags = ((FLAG_MISS_DETECTION if miss_detection else 0)
                       | (FLAG_REFUSES if qos.blocks_when_congested else 0))
        self._attach_tail = self._make_tail(qos)
        self._seq = 0
        self._seq_lock = threading.RLock()
        self._pack_seq = _SEQ.pack
        # BLOCK writers: a bounded history in front of the sender thread (see put()).
        self._queued = qos.blocks_when_congested
        self._room = threading.Condition(self._seq_lock)
        self._pending = 0  # samples accepted and not yet handed to Zenoh
        self._pending_bytes = 0
        self._max_pending = qos.history_bound
        self._undeclared = False
        self._manual = (qos.lease is not None
                        and qos.liveliness is LivelinessKind.MANUAL_BY_TOPIC)
        self._deadline = qos.deadline
        self._max_blocking = qos.max_blocking_time
        self.needs_tick = self._deadline is not None or self._manual
        self.sent = 0
        self.put_errors = 0
        self.heartbeats = 0
        self.max_blocked = 0.0
        self.max_send_blocked = 0.0
        # Heartbeats: plain RELIABLE writers (advanced ones have Zenoh's miss detection)
        # and writers that refuse samples (a refused tail is no gap Zenoh can see).
        self.heartbeating = reliable and (not self.advanced or qos.blocks_when_congested)
        self._hb_sent_seq = 0  # last sequence number a heartbeat announced
        self._hb_seen_seq = 0  # sequence number at the previous heartbeat check
        self._hb_idle = 0  # heartbeat checks in a row with no put
        self.blocking_timeouts = 0
        # Readers report their gaps to writers that refuse samples (middleware/lossreport.py):
        # the sequence numbers this writer spent itself are told apart from those lost on
        # the way.
        self.reports_loss = qos.blocks_when_congested
        self._spent = SpentSeqs()
        self.samples_lost_on_link_cut = 0
        self.deadline_missed = 0
        self.liveliness_lost = 0
        self._last_put: float | None = None
        self._deadline_next: float | None = None
        self._lease_lost = False
        self._submit: Callable[[Any], None] | None = (
            node._sender().submit if self._queued else None)
        self._declare_discovery()
        node._register(self)

    def _make_tail(self, qos: QoSProfile) -> bytes:
        """The constant part of the attachment; put() prefixes the sequence number."""
        strength = qos.ownership_strength if qos.ownership is Ownership.EXCLUSIVE else 0
        return msgspec.msgpack.encode((self.id, strength, qos.lifespan, self._flags))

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
        if seq != self._hb_seen_seq or self._pending:  # puts since the last check, or
            self._hb_seen_seq = seq  # samples still on their way to Zenoh: not idle
            self._hb_idle = 0
            return
        self._hb_idle += 1
        if seq == self._hb_sent_seq and self._hb_idle not in HEARTBEAT_REPEAT and (
                self._hb_idle % HEARTBEAT_REPEAT[-1]):
            return
        if not self._seq_lock.acquire(blocking=False):
            return  # a put is in flight: it will be newer than this heartbeat
        try:
            seq = self._seq
            if self._pending:  # queued meanwhile: the heartbeat would overtake them
                return
            try:
                # DROP: the timer thread must never block; a dropped heartbeat is repeated.
                self._node.session.put(
                    self.key, b"", attachment=self._pack_seq(seq | HEARTBEAT_BIT)
                    + self._attach_tail, congestion_control=zenoh.CongestionControl.DROP)
            except Exception as exc:  # the session is closing
                self._node.ratelog.warning(f"heartbeat:{self.key}", "heartbeat on %s failed: "
                                           "%r", self.key, exc)
                return
            self._hb_sent_seq = seq
            self.heartbeats += 1
        finally:
            self._seq_lock.release()

    def put(self, msg: T) -> bool:
        """Publish ``msg``. False: refused after waiting ``max_blocking_time`` for room in a
        full history (RELIABLE + KEEP_ALL), or refused by Zenoh (see the class)."""
        payload = self._encode(msg)
        if self._queued:
            return self._put_queued(payload)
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

    def _has_room(self, size: int) -> bool:
        return not self._pending or (self._pending < self._max_pending
                                     and self._pending_bytes + size <= MAX_PENDING_BYTES)

    def _put_queued(self, payload: bytes) -> bool:
        """Accept ``payload`` into the writer history, waiting for room at most
        ``max_blocking_time`` (DDS RELIABILITY max_blocking_time), else refuse it."""
        size = len(payload)
        room = self._room
        waited = 0.0
        with room:  # the sequence lock: samples enter the history in sequence order
            admitted = self._has_room(size)
            if not admitted and not self._undeclared:
                t0 = _monotonic()
                admitted = room.wait_for(lambda: self._undeclared or self._has_room(size),
                                         self._max_blocking)
                waited = _monotonic() - t0
            seq = self._seq = self._seq + 1
            if self._undeclared:
                self._put_failed(seq, RuntimeError("publisher undeclared"))
                return False
            if admitted:
                self._pending += 1
                self._pending_bytes += size
                self._submit((self, seq, payload, self._pack_seq(seq)  # type: ignore[misc]
                              + self._attach_tail))
            else:
                self.blocking_timeouts += 1
                total = self.blocking_timeouts
                self._spent.add(seq)
            if waited > self.max_blocked:
                self.max_blocked = waited
        if self._deadline is not None or self._manual:
            self._touch(_monotonic())
        if not admitted:
            # The sample is dropped, its sequence number spent: RELIABLE readers count it.
            self._emit(BlockingTimeout(
                side="writer", key=self.key, policy="reliability", t=time.time(),
                blocked=waited, max_blocking_time=self._max_blocking, total_count=total,
                seq=seq, pending=self._pending))
        return admitted

    def _send(self, seq: int, payload: bytes, attachment: bytes) -> None:
        """The sender thread's half of :meth:`_put_queued`: the (blocking) Zenoh put."""
        t0 = _monotonic()
        try:
            if self._undeclared:
                raise RuntimeError("publisher undeclared before the sample was sent")
            self._zput(payload, attachment=attachment)
        except Exception as exc:  # zenoh.ZError: the session is closed or closing
            self._put_failed(seq, exc)
        else:
            self.sent += 1
        blocked = _monotonic() - t0
        with self._room:
            if blocked > self.max_send_blocked:
                self.max_send_blocked = blocked
            self._pending -= 1
            self._pending_bytes -= len(payload)
            self._room.notify_all()

    def _put_failed(self, seq: int, exc: BaseException) -> None:
        with self._seq_lock:
            self._spent.add(seq)
        self.put_errors += 1
        self._node.counters.add("put_errors")
        self._node.ratelog.warning(f"put:{self.key}", "put %d on %s failed: %s", seq, self.key,
                                   _short(exc))

    def _reader_lost(self, reader: str, first: int, last: int) -> None:
        """Reader ``reader`` reported samples ``first..last`` missing: those this writer did
        not spend itself were lost after it handed them to Zenoh (a cut link). Counted in
        :attr:`samples_lost_on_link_cut` (and the node's counter of that name), raised as a
        writer-side ``sample_lost`` naming the reader, logged (rate-limited)."""
        with self._seq_lock:
            last = min(last, self._seq)  # never more than was written
            if last < first:
                return
            n = last - first + 1 - self._spent.count_in(first, last)
            if n <= 0:
                return
            self.samples_lost_on_link_cut += n
            total = self.samples_lost_on_link_cut
        self._node.counters.add("samples_lost_on_link_cut", n)
        self._emit(SampleLost(side="writer", key=self.key, policy="reliability", t=time.time(),
                              writer=self.id, count=n, total_count=total, reader=reader))

    def _touch(self, now: float) -> None:
        """A sample was written at ``now``: the deadline and the MANUAL lease restart."""
        self._last_put = now
        if self._deadline is not None:
            self._deadline_next = now + self._deadline
        self._lease_lost = False

    @property
    def pending(self) -> int:
        """Samples accepted by put() and not yet handed to Zenoh (RELIABLE + KEEP_ALL)."""
        return self._pending

    def flush(self, timeout: float) -> bool:
        """Wait until every accepted sample has been handed to Zenoh, at most ``timeout``
        seconds; False if some are still pending."""
        with self._room:
            return self._room.wait_for(lambda: not self._pending, timeout)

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
            self._emit(DeadlineMissed(side="writer", key=self.key, policy="deadline",
                                      t=time.time(), deadline=dl,
                                      total_count=self.deadline_missed, writer=self.id))
        lease = self.qos.lease
        if (self._manual and lease is not None and self._last_put is not None
                and not self._lease_lost and now - self._last_put > lease):
            self._lease_lost = True
            self.liveliness_lost += 1
            self._emit(LivelinessLost(side="writer", key=self.key, policy="liveliness",
                                      t=time.time(), lease=lease,
                                      total_count=self.liveliness_lost))

    def undeclare(self, flush: float = CLOSE_FLUSH_S) -> None:
        """Undeclare, after waiting at most ``flush`` seconds for the history to reach Zenoh;
        samples still pending then are not sent (counted in ``put_errors``, logged)."""
        if self._queued and not self.flush(flush):
            self._node.ratelog.warning(f"close:{self.key}", "closing %s with %d samples not "
                                       "sent after %.1f s", self.key, self._pending, flush)
        with self._room:
            self._undeclared = True
            self._room.notify_all()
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


class _WriterInfo:
    """What a subscriber knows from one writer's attachment (cached by its constant part)."""

    __slots__ = ("writer", "strength", "span", "check_seq", "report", "seq")

    def __init__(self, writer: str, strength: int, span: float | None, check_seq: bool,
                 report: bool = False) -> None:
        self.writer = writer
        self.strength = strength
        self.span = span  # min(reader, writer) lifespan
        self.check_seq = check_seq  # this reader detects gaps of this writer itself
        self.report = report  # and reports them to the writer (middleware/lossreport.py)
        self.seq = 0  # last sequence number seen (0: none yet)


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
        # A key without wildcards only ever matches itself: no per-sample key string.
        self._fixed_key = "" if "*" in key else str(self._keyexpr)
        self._decode = msgspec.msgpack.Decoder(msg_type).decode
        self._infos: dict[bytes, _WriterInfo] = {}  # attachment tail -> writer info
        self._info_tails: dict[str, bytes] = {}  # writer id -> attachment tail
        # Last sequence numbers of writers whose token went (oldest first): a writer whose
        # token flaps (a transport reconnect) continues its sequence, and a gap across the
        # flap is a loss like any other.
        self._departed: OrderedDict[str, int] = OrderedDict()
        self._anonymous = _WriterInfo("", 0, qos.lifespan, False)
        self._callback = callback
        self._info_callback = info_callback
        self._lock = threading.Lock()
        depth = qos.depth if qos.history is History.KEEP_LAST else 0
        self._depth = depth
        # key -> (expiry time by the sample's source timestamp or None, sample), oldest first
        self._per_key: dict[str, deque[tuple[float | None, T]]] = {}
        self._writers: dict[str, _WriterState] = {}
        self._deadline = qos.deadline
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
        self.advanced = uses_advanced(qos)
        self._reliable = reliable
        self._recovers = self.advanced and reliable  # Zenoh miss detection + recovery
        # An advanced VOLATILE reader drops samples written before it existed (source
        # timestamps): miss recovery would replay the writers' caches to it. Plain readers
        # never get replays.
        self._volatile_since = time.time() if self.advanced and not latched else None
        # Per-sample work that is only done when some policy needs it.
        self._need_time = (self._volatile_since is not None or info_callback is not None
                           or (depth > 0 and qos.lifespan is not None))
        self._track = (qos.liveliness is LivelinessKind.MANUAL_BY_TOPIC
                       and qos.lease is not None)  # per-writer last-sample times (leases)
        self.needs_tick = self._deadline is not None or self._track
        # No per-sample policy at all (but a writer's lifespan, incompatible writers and leases
        # learnt later, checked per sample): the fast path of _on_sample.
        self._plain = (callback is not None and not self._need_time and not depth
                       and self._deadline is None and self._arbiter is None)
        if self.advanced:
            # Late joiners ask for the last depth (KEEP_LAST) or max_samples (KEEP_ALL) per key;
            # a writer keeps at most its own bound, so they get min(the two).
            history = (zext.HistoryConfig(detect_late_publishers=True,
                                          max_samples=qos.history_bound,
                                          max_age=qos.lifespan) if latched else None)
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
            handler = (direct(self._on_sample) if node.callbacks == "direct"
                       else self._on_sample)
            self._sub = node.session.declare_subscriber(key, handler)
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
                tail = self._info_tails.pop(remote, None)
                if tail is not None:
                    info = self._infos.pop(tail, None)
                    if info is not None and info.seq:
                        self._departed[remote] = info.seq
                        while len(self._departed) > MAX_WRITERS:
                            self._departed.popitem(last=False)
            if w is not None and w.matched and w.alive:
                self._liveliness(remote, False, "token gone")
            if self._arbiter is not None:
                self._ownership(self._arbiter.forget(remote, now, "owner's token gone"))
            return
        bad = incompatible_policies(qos, self.qos)
        if bad:
            self._remote_incompatible(remote, key, qos, self.qos, bad)
            return
        if (not self._track and qos.liveliness is LivelinessKind.MANUAL_BY_TOPIC
                and qos.lease is not None):
            self._track = True  # this writer's lease is checked from now on
            self.needs_tick = True
            self._node._start_ticking(self)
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

    def _lost(self, writer: str, count: int) -> None:
        with self._lock:
            self.samples_lost += count
            total = self.samples_lost
        self._emit(SampleLost(side="reader", key=self.key, policy="reliability", t=time.time(),
                              writer=writer, count=count, total_count=total))

    def _on_miss(self, miss: Any) -> None:
        writer = _entity_id(miss.source)
        tail = self._info_tails.get(writer)
        info = self._infos.get(tail) if tail is not None else None
        if info is not None and info.check_seq:
            return  # this reader counts that writer's gaps from its sequence numbers
        self._lost(writer, int(miss.nb))

    # ---- samples -----------------------------------------------------------------------------
    def _decode_sample(self, sample: zenoh.Sample, key: str) -> Any:
        """The typed message of ``sample``, or None after counting and logging a bad payload
        (over the size cap, which is checked before any decoding, or failing validation)."""
        data = sample.payload.to_bytes()
        if len(data) > MAX_PAYLOAD_BYTES:
            self._bad_payload(key, ValueError(f"{len(data)} bytes is over the "
                                              f"{MAX_PAYLOAD_BYTES} cap"))
            return None
        try:
            return self._decode(data)
        except Exception as exc:  # any failure of decoding, RecursionError included
            self._bad_payload(key, exc)
            return None

    def _writer_info(self, raw: bytes) -> _WriterInfo:
        """Decode (once per writer) the constant part of an attachment."""
        tail = raw[SEQ_BYTES:]
        try:
            if len(raw) <= SEQ_BYTES:
                raise ValueError("short attachment")
            writer, strength, lifespan, flags = _attach_decoder.decode(tail)
        except Exception:  # not a zfleet attachment: an anonymous writer
            info = self._anonymous
        else:
            # Gaps are this reader's to detect unless Zenoh's miss detection covers the pair.
            check = self._reliable and not (self._recovers and flags & FLAG_MISS_DETECTION
                                            and not flags & FLAG_REFUSES)
            info = _WriterInfo(writer, strength, _min_opt(self.qos.lifespan, lifespan), check,
                               check and bool(flags & FLAG_REFUSES))
        with self._lock:
            if info.writer:
                # The writer's sequence goes on across a new attachment (its strength changed)
                # and across a token flap.
                old_tail = self._info_tails.get(info.writer)
                old = self._infos.pop(old_tail, None) if old_tail is not None else None
                info.seq = old.seq if old is not None else self._departed.pop(info.writer, 0)
            if len(self._infos) < MAX_WRITERS:
                self._infos[tail] = info
                if info.writer:
                    self._info_tails[info.writer] = tail
        return info

    def _bad_payload(self, key: str, exc: Exception) -> None:
        self.decode_errors += 1
        self._node.counters.add("decode_errors")
        # Keyed on the subscription's key expression, not the sample's key: a sender making up
        # keys must not grow the log's memory (ratelimit bounds it anyway).
        self._node.ratelog.warning(f"decode:{self.key}", "undecodable payload on %s: %s", key,
                                   _short(exc))

    def _heartbeat(self, info: _WriterInfo, last: int) -> None:
        """A writer's heartbeat: it has sent ``last`` samples; what this reader has not seen
        of them is lost (a lost tail)."""
        if not info.check_seq:
            return
        seen = info.seq
        if last > seen:
            info.seq = last
            if seen:
                self._gap(info, seen + 1, last)

    def _gap(self, info: _WriterInfo, first: int, last: int) -> None:
        """Samples ``first..last`` of a writer never arrived: count them, and tell a writer
        that refuses samples which ones (it tells its refusals from losses on the way)."""
        self._lost(info.writer, last - first + 1)
        if info.report:
            self._node._report_loss(info.writer, self.id, first, last)

    def _on_sample(self, sample: zenoh.Sample) -> None:  # noqa: C901 - to be split
        # The hot path: every policy test below is one attribute check when it is off.
        key = self._fixed_key or str(sample.key_expr)
        att = sample.attachment
        if att is None:
            info = self._anonymous
        else:
            raw = att.to_bytes()
            info = self._infos.get(raw[SEQ_BYTES:]) or self._writer_info(raw)
            if info.writer and raw[SEQ_BYTES - 1] & 0x80:  # HEARTBEAT_BIT (u64 LE): zfleet only
                self._heartbeat(info, _SEQ.unpack_from(raw)[0] & ~HEARTBEAT_BIT)
                return
            if info.check_seq:
                seq = _SEQ.unpack_from(raw)[0]
                last = info.seq
                if seq > last:
                    info.seq = seq
                    if last and seq != last + 1:
                        self._gap(info, last + 1, seq - 1)
        if self._plain and info.span is None and not self._incompatible and not self._track:
            # No policy to apply to this sample: decode and deliver (the common case).
            msg = self._decode_sample(sample, key)
            if msg is None:
                return
            self.received += 1
            try:
                self._callback(msg, key)  # type: ignore[misc]  # _plain: there is one
            except Exception as exc:  # never raise into Zenoh's thread
                self._callback_failed(key, exc)
            return
        writer = info.writer
        if self._incompatible and writer in self._incompatible:
            self._node.counters.add("incompatible_dropped")
            return
        src_time: float | None = None
        span = info.span
        if self._need_time or span is not None:
            ts = sample.timestamp
            if ts is not None:
                src_time = ts.get_time_as_ntp64().as_secs_f64()
                if self._volatile_since is not None and src_time < self._volatile_since:
                    # Miss recovery replays a writer's cache to new readers: VOLATILE must not
                    # see it.
                    self._node.counters.add("volatile_dropped")
                    return
                if span is not None:
                    age = _wall() - src_time
                    if age > span:
                        self._node.counters.add("lifespan_dropped")
                        self._emit(LifespanExpired(side="reader", key=key, policy="lifespan",
                                                   t=_wall(), writer=writer, age=age,
                                                   lifespan=span))
                        return
        arbiter = self._arbiter
        now = _monotonic() if (self._track or arbiter is not None or self._deadline) else 0.0
        if self._track and writer:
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
                if arbiter is not None:
                    self._ownership(arbiter.set_alive(writer, True, now, "writer back"))
        if arbiter is not None:
            accept, change = arbiter.offer(key, writer, info.strength, now)
            if change is not None:
                self._ownership([change])
            if not accept:
                self._node.counters.add("ownership_dropped")
                return
        msg = self._decode_sample(sample, key)
        if msg is None:
            return
        self.received += 1
        if self._depth:
            q = self._per_key.get(key)
            if q is None:
                q = self._per_key.setdefault(key, deque(maxlen=self._depth))
            # The writer's lifespan (or the reader's, if shorter) bounds how long latest() and
            # history() return the sample. deque.append is atomic; readers copy with tuple().
            q.append((src_time + span if span is not None and src_time is not None else None,
                      msg))
        if self._deadline is not None:
            with self._lock:
                self._deadline_next[key] = now + self._deadline
        try:
            if self._callback is not None:
                self._callback(msg, key)
            if self._info_callback is not None:
                self._info_callback(msg, SampleInfo(key, writer, info.strength, src_time))
        except Exception as exc:  # never raise into Zenoh's thread
            self._callback_failed(key, exc)

    def _callback_failed(self, key: str, exc: Exception) -> None:
        self._node.counters.add("callback_errors")
        self._node.ratelog.warning(f"callback:{self.key}", "callback for %s failed: %r", key, exc)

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
        if self._track:
            expired: list[str] = []
            with self._lock:
                for wid, w in self._writers.items():
                    lease = self._lease_of(w)
                    if (lease is not None and w.alive and w.last is not None
                            and now - w.last > lease):
                        w.alive = False
                        expired.append(wid)
            for wid in expired:
                self._liveliness(wid, False, "lease expired")
                if self._arbiter is not None:
                    self._ownership(self._arbiter.set_alive(wid, False, now,
                                                            "owner's lease expired"))
        if self._arbiter is not None:
            self._ownership(self._arbiter.tick(now))

    def _live(self, key: str) -> list[T]:
        # tuple() copies the deque atomically (the sample thread appends without a lock).
        q = tuple(self._per_key.get(key, ()))
        now = _wall()
        return [m for expiry, m in q if expiry is None or expiry >= now]

    def latest(self, key: str) -> T | None:
        """Last sample received on ``key`` that is within its lifespan (the writer's, or the
        reader's if shorter; KEEP_LAST only)."""
        q = self._per_key.get(key)
        try:
            expiry, msg = q[-1] if q else (None, None)
        except IndexError:  # pragma: no cover - deques never shrink
            return None
        if expiry is None or expiry >= _wall():
            return msg
        live = self._live(key)  # samples of another writer may outlive the last one
        return live[-1] if live else None

    def history(self, key: str) -> list[T]:
        """The kept samples of ``key`` within their lifespan, oldest first (KEEP_LAST only)."""
        return self._live(key)

    def keys(self) -> list[str]:
        """The keys (instances) seen so far under KEEP_LAST."""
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
        self._key = key
        self._sub = node.session.liveliness().declare_subscriber(
            key, direct(self._on_sample), history=True)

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

    def query(self, timeout: float = 5.0) -> set[str]:
        """Ask the network for the tokens alive now (a liveliness get) and add them: the
        subscription's history can come back partial when hundreds of sessions start at once.
        Returns the keys that were new; ``on_change`` is called for each. One get can come
        back partial too (4 of 15 raw Zenoh gets of 400 tokens did): call again until what
        is wanted is in, as the world does every 2 s."""
        # Replies go to a callback, not to zenoh-python's default FIFO channel: the replies a
        # session knows locally are pushed into the channel inside get(), with the session's
        # lock held; past the channel's 256 slots get() waited for a reader that was itself,
        # and the whole session froze (no keep-alives: its router dropped it). That was the
        # "world went away" of N = 500 (issue 9; tests/test_pubsub_fast.py).
        replies: set[str] = set()
        done = threading.Event()
        lock = threading.Lock()  # a reply can still come after a timed-out wait below

        def on_reply(reply: zenoh.Reply) -> None:
            if reply.ok is not None:
                key = str(reply.ok.key_expr)
                with lock:
                    replies.add(key)

        try:
            self._node.session.liveliness().get(
                self._key, zenoh.handlers.Callback(on_reply, drop=done.set, indirect=False),
                timeout=timeout)
        except Exception as exc:  # a failed query is simply retried by the caller
            self._node.ratelog.warning("liveliness-query", "liveliness query failed: %r", exc)
            return set()
        if not done.wait(timeout + 1.0):
            self._node.ratelog.warning("liveliness-query", "liveliness query on %s did not "
                                       "finish in %.1f s", self._key, timeout + 1.0)
        with lock:
            found = set(replies)
        with self._cond:
            new = found - self.alive
            self.alive |= new
            self._cond.notify_all()
        for key in sorted(new):
            if self._on_change is not None:
                try:
                    self._on_change(key, True)
                except Exception as exc:
                    self._node.ratelog.warning("liveliness", "liveliness callback failed: %r",
                                               exc)
        return new

    def wait_for(self, keys: set[str], timeout: float) -> set[str]:
        """Block until every key in ``keys`` is alive or ``timeout`` passes; return the missing."""
        with self._cond:
            self._cond.wait_for(lambda: keys <= self.alive, timeout)
            return keys - self.alive

    def undeclare(self) -> None:
        self._sub.undeclare()


def _has_direct_callback(entity: object) -> bool:
    return isinstance(entity, Liveliness) or (isinstance(entity, Subscriber)
                                              and not entity.advanced)


class Node:
    """One Zenoh entity of the fleet (a world, an agent, an observer): the only door to Zenoh.

    ``on_event`` (optional) receives every QoS event of the node's publishers and subscribers,
    in addition to their own ``on_event`` callbacks; every event is also counted in
    :attr:`counters` under its tag (``deadline_missed``, ``incompatible_qos``, ...).
    """

    def __init__(self, session: zenoh.Session, name: str,
                 on_event: EventCallback | None = None, owns_session: bool = True,
                 callbacks: Literal["thread", "direct"] = "thread",
                 discovery: Discovery | None = None) -> None:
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
        self._ticking: tuple[_Entity, ...] = ()  # entities the QoS timer checks (replaced)
        self._heartbeaters: tuple[Publisher[Any], ...] = ()  # plain RELIABLE writers (replaced)
        self._hb_next = 0.0
        self._tick_lock = threading.RLock()  # held while the timer ticks this node
        self._timer = TIMER
        self._send_thread: _Sender | None = None  # started by the first RELIABLE+KEEP_ALL writer
        # Loss reports to this node's RELIABLE + KEEP_ALL writers (middleware/lossreport.py):
        # one subscription, declared with the first such writer; writer eid -> publisher.
        self._loss_sub: Any = None
        self._reporting: dict[str, Publisher[Any]] = {}
        self._closed = False
        self._node_token = self._declare_node_token()

    def _declare_node_token(self) -> Any:
        """The node's ``@zfnode`` token (middleware/nodeinfo.py): the tools' name for it. A
        router that denies it (an ACL) costs the node nothing but its name in the tools."""
        try:
            return self.session.liveliness().declare_token(
                node_token(self.name, str(self.session.zid())))
        except Exception as exc:  # zenoh.ZError
            log.debug("%s: no node token: %r", self.name, exc)
            return None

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
                    loss_keyexpr(str(self.session.zid())), direct(self._on_loss_report))
            except Exception as exc:  # zenoh.ZError (an ACL): losses stay the readers' count
                self.ratelog.warning("loss-reports", "%s: no loss reports: %r", self.name, exc)

    def _on_loss_report(self, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        pub = self._reporting.get(key.rpartition("/")[2])
        if pub is None:
            return  # a writer of another node of this session, or one already closed
        try:
            reader, first, last = decode_report(sample.payload.to_bytes())
        except ValueError as exc:
            self.counters.add("bad_loss_reports")
            self.ratelog.warning("loss-report", "%s: bad loss report on %s: %s", self.name,
                                 key, exc)
            return
        pub._reader_lost(reader, first, last)

    def _report_loss(self, writer: str, reader: str, first: int, last: int) -> None:
        """Tell ``writer`` that ``reader`` missed its samples ``first..last`` (DROP: a
        reader's receive thread must never block on it)."""
        try:
            self.session.put(loss_key(writer), encode_report(reader, first, last),
                             congestion_control=zenoh.CongestionControl.DROP)
        except Exception as exc:  # zenoh.ZError: the session is closing, or an ACL
            self.counters.add("loss_report_errors")
            self.ratelog.warning("loss-report-put", "%s: loss report to %s failed: %s",
                                 self.name, writer, _short(exc))

    @property
    def _known(self) -> dict[str, tuple[str, str, QoSProfile, str]]:
        """The discovery tokens seen (token key -> role, entity id, profile, key)."""
        return self._discovery.known

    def _start_ticking(self, entity: _Entity) -> None:
        """Have the process-wide QoS timer call ``entity._tick`` from now on."""
        with self._reg_lock:
            if self._closed or entity in self._ticking:
                return
            self._ticking = (*self._ticking, entity)
            self._timer.add(self)  # under _reg_lock: close() cannot slip in between

    def _forget(self, entity: _Entity) -> None:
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

    def _sender(self) -> _Sender:
        with self._reg_lock:
            if self._send_thread is None:
                self._send_thread = _Sender(self.name)
            return self._send_thread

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
        direct_first = [*(e for e in self._entities if _has_direct_callback(e)),
                        *([self._loss_sub] if self._loss_sub is not None else []),
                        *([self._discovery] if self._owns_discovery else [])]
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
