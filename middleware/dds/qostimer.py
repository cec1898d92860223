"""The process-wide QoS timer: deadlines, MANUAL_BY_TOPIC leases and writers' heartbeats.

One thread for every node of the process (not one per node or per entity: a 63-agent process
had thousands of threads), running only while some node has something to check.
"""

from __future__ import annotations

import os
import threading
import time
from typing import Protocol

TICK_S = 0.01


class Ticking(Protocol):
    def _tick(self, now: float) -> None: ...


class QosTimer:
    """The process-wide QoS timer: one thread ticks every registered node each ``period``.

    Nodes register when they first have something to check (a deadline, a lease, an EXCLUSIVE
    arbiter with a deadline) and unregister on close; the thread starts with the first node
    and stops (joined, unless it is the caller) when the last one leaves.
    """

    def __init__(self, period: float = TICK_S) -> None:
        self.period = period
        self._lock = threading.Lock()
        self._nodes: tuple[Ticking, ...] = ()  # replaced, never mutated: read without the lock
        self._thread: threading.Thread | None = None
        self._stop: threading.Event | None = None

    @property
    def running(self) -> bool:
        return self._thread is not None

    def add(self, node: Ticking) -> None:
        with self._lock:
            if node in self._nodes:
                return
            self._nodes = (*self._nodes, node)
            if self._thread is None:
                self._stop = threading.Event()
                self._thread = threading.Thread(
                    target=self._run, args=(self._stop,), daemon=True, name="zfleet-qos"
                )
                self._thread.start()

    def remove(self, node: Ticking) -> None:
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
            now = time.monotonic()
            for node in self._nodes:
                node._tick(now)

    def _after_fork(self) -> None:
        self._lock = threading.Lock()
        self._nodes = ()
        self._thread = self._stop = None


TIMER = QosTimer()
if hasattr(os, "register_at_fork"):
    os.register_at_fork(after_in_child=TIMER._after_fork)
