"""The RELIABLE + KEEP_ALL writer history's accounting (middleware/dds/writer_history.py), on
its own: the sender notifies only when a put or a flush waits, and a waiting put is still
admitted as soon as one sample leaves a full history, refused only after max_blocking_time.
The Zenoh side (a real sender thread, real links) is tests/test_qos.py's."""

from __future__ import annotations

import queue
import threading
import time
from typing import Any

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from zfleet.middleware.dds.lossreport import SpentSeqs
from zfleet.middleware.dds.qos import CONTROL
from zfleet.middleware.dds.wire import SEQ
from zfleet.middleware.dds.writer_history import WriterHistory

pytestmark = pytest.mark.unit


class _Writer:
    """The fields of a Publisher that WriterHistory uses (no Zenoh: the sender is the test)."""

    def __init__(self) -> None:
        self._seq_lock = threading.RLock()
        self._seq = 0
        self._pack_seq = SEQ.pack
        self._attach_tail = b"tail"
        self._spent = SpentSeqs()
        self._deadline = None
        self._manual = False
        self.key = "t/key"
        self.sent = 0
        self.events: list[Any] = []
        self.zput_calls: list[bytes] = []

    def _zput(self, payload: bytes, attachment: bytes) -> None:
        self.zput_calls.append(payload)

    def _put_failed(self, seq: int, exc: BaseException) -> None:  # pragma: no cover - unused
        raise AssertionError(f"put {seq} failed: {exc}")

    def _emit(self, event: Any) -> None:
        self.events.append(event)


def _history(bound: int, blocking: float) -> tuple[WriterHistory, _Writer, list[Any]]:
    w = _Writer()
    queued: list[Any] = []
    qos = CONTROL.replace(max_samples=bound, max_blocking_time=blocking)  # RELIABLE KEEP_ALL
    assert qos.history_bound == bound
    return WriterHistory(w, qos, queued.append), w, queued  # type: ignore[arg-type]


def _send(h: WriterHistory, queued: list[Any], n: int) -> None:
    """The sender thread's half, for the ``n`` oldest queued samples."""
    for _ in range(n):
        _, seq, payload, att = queued.pop(0)
        h._send(seq, payload, att)


def _put_in_thread(h: WriterHistory) -> tuple[threading.Thread, dict[str, Any]]:
    out: dict[str, Any] = {}

    def run() -> None:
        t0 = time.monotonic()
        out["ok"] = h.put(b"x" * 10)
        out["took"] = time.monotonic() - t0

    t = threading.Thread(target=run, daemon=True)
    t.start()
    return t, out


@pytest.mark.parametrize("bound", [1, 7, 64])
def test_a_waiting_put_is_admitted_as_soon_as_one_sample_is_sent(bound: int) -> None:
    h, w, queued = _history(bound, blocking=5.0)
    for _ in range(bound):
        assert h.put(b"x" * 10)
    assert h.pending == bound
    t, out = _put_in_thread(h)
    t.join(0.2)
    assert t.is_alive() and "ok" not in out  # full: it waits
    _send(h, queued, 1)
    t.join(2.0)
    assert not t.is_alive() and out["ok"] is True and out["took"] < 2.0
    assert h.pending == bound and h.blocking_timeouts == 0 and w._seq == bound + 1
    assert len(w.zput_calls) == 1 and w.sent == 1 and not w.events


def test_a_put_without_room_is_refused_after_max_blocking_time() -> None:
    h, w, queued = _history(4, blocking=0.2)
    for _ in range(4):
        h.put(b"x")
    t0 = time.monotonic()
    assert h.put(b"x") is False
    took = time.monotonic() - t0
    assert 0.15 <= took < 2.0 and h.max_blocked >= 0.15
    assert h.blocking_timeouts == 1 and w._spent.count_in(5, 5) == 1
    assert [e.seq for e in w.events] == [5]


def test_flush_returns_when_the_last_sample_is_sent() -> None:
    h, _, queued = _history(1000, blocking=0.1)
    for _ in range(3):
        h.put(b"x")
    done: list[bool] = []
    t = threading.Thread(target=lambda: done.append(h.flush(5.0)), daemon=True)
    t.start()
    _send(h, queued, 2)
    t.join(0.2)
    assert t.is_alive()  # one still pending
    _send(h, queued, 1)
    t.join(2.0)
    assert done == [True] and h.pending == 0


@settings(max_examples=25, deadline=None)
@given(
    bound=st.integers(1, 8),
    producers=st.integers(1, 3),
    puts=st.integers(1, 60),
    pause_every=st.integers(1, 10),
)
def test_concurrent_puts_and_a_sender_lose_no_wake_up(
    bound: int, producers: int, puts: int, pause_every: int
) -> None:
    """Puts from several threads against a real sender thread that keeps freeing room (with a
    short pause every few samples, so puts do wait): a lost wake-up would leave a put waiting
    out its 5 s max_blocking_time with room free, or refuse it. Every put is admitted within
    2.5 s (half of it; a loaded machine's scheduling is the rest), every sample is sent once
    and in sequence order, a flush sees the history empty."""
    q: queue.SimpleQueue[Any] = queue.SimpleQueue()
    w = _Writer()
    qos = CONTROL.replace(max_samples=bound, max_blocking_time=5.0)
    h = WriterHistory(w, qos, q.put)  # type: ignore[arg-type]
    sent: list[int] = []

    def sender() -> None:
        n = 0
        while (item := q.get()) is not None:
            n += 1
            if n % pause_every == 0:
                time.sleep(0.002)
            sent.append(item[1])
            item[0]._send(item[1], item[2], item[3])

    results: list[tuple[bool, float]] = []
    lock = threading.Lock()

    def producer() -> None:
        for _ in range(puts):
            t0 = time.monotonic()
            ok = h.put(b"x" * 10)
            with lock:
                results.append((ok, time.monotonic() - t0))

    s = threading.Thread(target=sender, daemon=True)
    s.start()
    ts = [threading.Thread(target=producer, daemon=True) for _ in range(producers)]
    for t in ts:
        t.start()
    for t in ts:
        t.join(30.0)
    assert h.flush(5.0) and h.pending == 0
    q.put(None)
    s.join(5.0)
    assert all(ok for ok, _ in results) and len(results) == producers * puts
    assert max(took for _, took in results) < 2.5, max(took for _, took in results)
    assert sent == list(range(1, producers * puts + 1))
    assert w.sent == producers * puts and h.blocking_timeouts == 0 and not w.events
