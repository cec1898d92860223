"""A RELIABLE + KEEP_ALL writer's history and the node's sender thread (DDS writer history).

A Zenoh put with congestion control BLOCK waits, inside Zenoh and without a bound short of
closing the link (``wait_before_close``), for room in the link's queue: a writer to a slow or
frozen reader blocked for 22 s. So such a writer's ``put`` only queues the sample in its
:class:`WriterHistory` (bounded: RESOURCE_LIMITS ``max_samples`` and
:data:`MAX_PENDING_BYTES`), waiting for room at most RELIABILITY ``max_blocking_time`` and
then refusing the sample (DDS RETCODE_TIMEOUT); the node's :class:`Sender` thread makes the
blocking Zenoh puts, in the order the samples were accepted (FIFO over the node's writers, as
they share the session's link anyway).
"""

from __future__ import annotations

import queue
import threading
import time
from typing import TYPE_CHECKING, Any

from .events import BlockingTimeout
from .qos import QoSProfile

if TYPE_CHECKING:
    from .publisher import Publisher

# A writer history holds at most ``qos.history_bound`` samples (RESOURCE_LIMITS max_samples)
# and at most this many payload bytes (a memory bound DDS leaves to max_samples; one sample is
# always admitted, whatever its size).
MAX_PENDING_BYTES = 8 * 1024 * 1024
# How long closing a publisher waits for its history to reach Zenoh before it gives up (the
# samples left are counted in ``put_errors`` and logged).
CLOSE_FLUSH_S = 2.0
_monotonic = time.monotonic


class Sender:
    """One thread per node that hands its writers' accepted samples to Zenoh."""

    def __init__(self, name: str) -> None:
        self._q: queue.SimpleQueue[Any] = queue.SimpleQueue()
        self.submit = self._q.put
        self._thread = threading.Thread(target=self._run, daemon=True, name=f"zfleet-send-{name}")
        self._thread.start()

    def _run(self) -> None:
        get, get_nowait, clock = self._q.get, self._q.get_nowait, _monotonic
        t = 0.0
        while True:
            try:
                item = get_nowait()
            except queue.Empty:
                item = get()  # idle: block, then time the next put from now
                t = clock()
            if item is None:
                return
            # While samples queue, the end of one put is the start of the next: one clock
            # read per sample.
            t = item[0]._send(item[1], item[2], item[3], t)

    def stop(self, timeout: float) -> None:
        """Let the thread finish what is queued (each item fails fast once its publisher is
        undeclared) and join it for at most ``timeout`` seconds."""
        self._q.put(None)
        if self._thread is not threading.current_thread():
            self._thread.join(timeout)


class WriterHistory:
    """The samples a writer accepted and has not handed to Zenoh yet.

    It shares the publisher's sequence lock: samples enter the history in sequence order.
    The sender thread takes no lock per sample: what is pending is the difference of counters
    that each have one writer (puts, under the lock, count what they accept; the sender counts
    what it sent), and it notifies only when a put waits for room or a flush for the end.
    :attr:`max_blocked` is the longest a put waited for room (seconds),
    :attr:`max_send_blocked` the longest the sender's Zenoh put blocked.
    """

    def __init__(self, pub: Publisher[Any], qos: QoSProfile, submit: Any) -> None:
        self._pub = pub
        self._lock = pub._seq_lock
        self._room = threading.Condition(pub._seq_lock)
        self._submit = submit
        self._accepted = self._accepted_bytes = 0  # written by puts, under the lock
        self._sent = self._sent_bytes = 0  # written by the sender thread only
        self._max_pending = qos.history_bound
        # Set by a put about to wait for room, cleared by the sender when it notifies: one
        # notify per wait, not one per sample sent while a put waits.
        self._room_wanted = False
        self._flushing = 0  # flush() calls waiting for an empty history
        self._max_blocking = qos.max_blocking_time
        self._undeclared = False
        self.blocking_timeouts = 0
        self.max_blocked = 0.0
        self.max_send_blocked = 0.0

    @property
    def pending(self) -> int:
        return self._accepted - self._sent

    def _has_room(self, size: int) -> bool:
        pending = self._accepted - self._sent
        return not pending or (
            pending < self._max_pending
            and self._accepted_bytes - self._sent_bytes + size <= MAX_PENDING_BYTES
        )

    def _wait_for_room(self, size: int) -> bool:
        """Wait (lock held) at most ``max_blocking_time`` for room for ``size`` bytes."""
        end = _monotonic() + self._max_blocking
        room = self._room
        while True:
            # Wanted before the check: a sample sent after the check sees it and notifies.
            self._room_wanted = True
            if self._undeclared or self._has_room(size):
                return True
            left = end - _monotonic()
            if left <= 0:
                return False
            room.wait(left)

    def put(self, payload: bytes) -> bool:
        """Accept ``payload``, waiting for room at most ``max_blocking_time`` (DDS
        RELIABILITY max_blocking_time), else refuse it: False, ``blocking_timeout``."""
        pub = self._pub
        size = len(payload)
        waited = 0.0
        lock = self._lock
        lock.acquire()  # (acquire/release, not ``with room``: Condition.__enter__ is Python)
        try:
            pending = self._accepted - self._sent
            if not pending or (
                pending < self._max_pending
                and self._accepted_bytes - self._sent_bytes + size <= MAX_PENDING_BYTES
            ):
                admitted = not self._undeclared
            elif self._undeclared:
                admitted = False
            else:
                t0 = _monotonic()
                admitted = self._wait_for_room(size)
                waited = _monotonic() - t0
            seq = pub._seq = pub._seq + 1
            if self._undeclared:
                pub._put_failed(seq, RuntimeError("publisher undeclared"))
                return False
            if admitted:
                self._accepted += 1
                self._accepted_bytes += size
                self._submit((self, seq, payload, pub._pack_seq(seq) + pub._attach_tail))
            else:
                self.blocking_timeouts += 1
                total = self.blocking_timeouts
                pub._spent.add(seq)
            if waited > self.max_blocked:
                self.max_blocked = waited
        finally:
            lock.release()
        if pub._deadline is not None or pub._manual:
            pub._touch(_monotonic())
        if not admitted:
            # The sample is dropped, its sequence number spent: RELIABLE readers count it.
            pub._emit(
                BlockingTimeout(
                    side="writer",
                    key=pub.key,
                    policy="reliability",
                    t=time.time(),
                    blocked=waited,
                    max_blocking_time=self._max_blocking,
                    total_count=total,
                    seq=seq,
                    pending=self.pending,
                )
            )
        return admitted

    def _send(self, seq: int, payload: bytes, attachment: bytes, t0: float = 0.0) -> float:
        """The sender thread's half of :meth:`put`: the (blocking) Zenoh put, started at
        ``t0`` (monotonic; 0: now). Returns when it ended."""
        pub = self._pub
        if not t0:
            t0 = _monotonic()
        try:
            if self._undeclared:
                raise RuntimeError("publisher undeclared before the sample was sent")
            pub._zput(payload, attachment=attachment)
        except Exception as exc:  # zenoh.ZError: the session is closed or closing
            pub._put_failed(seq, exc)
        else:
            pub.sent += 1
        t1 = _monotonic()
        if t1 - t0 > self.max_send_blocked:
            self.max_send_blocked = t1 - t0
        # The counters first, then the flags: a put or flush that set its flag after this
        # read checks the counters after they moved (the lock is only for the notify).
        self._sent_bytes += len(payload)
        sent = self._sent = self._sent + 1
        if self._room_wanted or (self._flushing and sent == self._accepted):
            self._room_wanted = False
            lock = self._lock
            lock.acquire()
            try:
                self._room.notify_all()
            finally:
                lock.release()
        return t1

    def flush(self, timeout: float) -> bool:
        """Wait until every accepted sample has been handed to Zenoh, at most ``timeout``
        seconds; False if some are still pending."""
        with self._room:
            self._flushing += 1
            try:
                return self._room.wait_for(lambda: self._accepted == self._sent, timeout)
            finally:
                self._flushing -= 1

    def close(self, flush: float) -> None:
        """Wait at most ``flush`` seconds for the history to reach Zenoh, then refuse the
        rest (the sender counts them in ``put_errors``) and every later put."""
        if not self.flush(flush):
            pub = self._pub
            pub._node.ratelog.warning(
                f"close:{pub.key}",
                "closing %s with %d samples not sent after %.1f s",
                pub.key,
                self.pending,
                flush,
            )
        with self._room:
            self._undeclared = True
            self._room.notify_all()
