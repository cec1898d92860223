"""The RELIABLE + KEEP_ALL writer history's accounting (middleware/dds/writer_history.py), on
its own: the sender notifies only when a put or a flush waits, and a waiting put is still
admitted as soon as one sample leaves a full history, refused only after max_blocking_time.
The Zenoh side (a real sender thread, real links) is tests/test_qos.py's."""

from __future__ import annotations

import threading
import time
from typing import Any

import pytest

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
