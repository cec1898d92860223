"""The lock-step tick store: which sample of each source a node uses at tick k.

The heart of lock-step: a reader keeps tick-indexed samples per source and answers through
the fault plan (:mod:`zfleet.middleware.fleet.faults`), so runs with faults stay
reproducible.
"""

from __future__ import annotations

import threading
from collections.abc import Callable, Iterable, Sequence

from .faults import FaultPlan


class TickStore:
    """Tick-indexed samples from several sources, read through a fault plan.

    ``pick(src, k)`` answers "which sample of ``src`` does this node use at tick k": the one
    the source sent at tick k minus the link delay, or if the plan drops it, the newest earlier
    one that was not dropped. Because the answer depends only on ticks, lock-step runs with
    faults stay reproducible.
    """

    def __init__(
        self,
        me: str,
        sources: Iterable[str],
        plan: FaultPlan | None = None,
        keep: int = 256,
        produced: Callable[[str, int], bool] | None = None,
    ) -> None:
        self.me = me
        self.plan = plan or FaultPlan()
        self.keep = keep
        # produced(src, tick): did src send anything at that tick (e.g. not if the world's
        # state to src was dropped); a sample that was never produced is never waited for.
        self.produced = produced or (lambda _src, _tick: True)
        self._by_src: dict[str, dict[int, object]] = {s: {} for s in sources}
        # the sources whose table holds its ticks in increasing order (the usual arrival
        # order): trimming then drops the first entries instead of sorting every put
        self._in_order: dict[str, int] = {}  # source -> its newest tick
        # the condition's own (re-entrant) lock, taken directly where nothing waits: the
        # Condition's Python-level __enter__/__exit__ cost ~1 us per put and pick
        self._lock = threading.RLock()
        self._cond = threading.Condition(self._lock)
        self._waiting = 0  # threads in pick()/wait_until(): put() notifies only if any
        self.dropped = 0

    def put(self, src: str, k: int, sample: object) -> bool:
        with self._lock:
            table = self._by_src.get(src)
            if table is None:
                return False
            newest = self._in_order.get(src)
            if not table:
                self._in_order[src] = k
            elif newest is not None and k not in table:
                if k > newest:
                    self._in_order[src] = k
                else:
                    del self._in_order[src]
            table[k] = sample
            if len(table) > self.keep:
                if src in self._in_order:
                    while len(table) > self.keep:
                        del table[next(iter(table))]
                else:
                    for old in sorted(table)[: len(table) - self.keep]:
                        del table[old]
                    # back in order (in place: pick() may be waiting on this dict)
                    items = sorted(table.items())
                    table.clear()
                    table.update(items)
                    if items:
                        self._in_order[src] = items[-1][0]
            if self._waiting:
                self._cond.notify_all()
            return True

    def wanted_tick(self, src: str, k: int) -> int | None:
        """The tick of src's sample this node uses at tick k (None: nothing usable)."""
        if self.plan.empty:
            return k if self.produced(src, k) else self._last_produced(src, k - 1)
        target = k - self.plan.delay_ticks(src, self.me, k)
        for tick in range(target, max(-1, target - self.keep), -1):
            if self.produced(src, tick) and not self.plan.dropped(src, self.me, tick):
                return tick
        return None

    def _last_produced(self, src: str, k: int) -> int | None:
        for tick in range(k, max(-1, k - self.keep), -1):
            if self.produced(src, tick):
                return tick
        return None

    def pick(
        self, src: str, k: int, timeout: float, alive: bool = True
    ) -> tuple[object | None, bool]:
        """(sample, on_time): waits up to ``timeout`` for the wanted sample if ``alive``.

        On timeout (or a dead source) returns the newest sample at or before the wanted tick,
        with on_time False.
        """
        want = self.wanted_tick(src, k)
        if want != k:
            self.dropped += 1
        if want is None:
            return None, True
        with self._lock:
            table = self._by_src[src]
            if want in table:
                return table[want], True
            if alive:
                self._waiting += 1
                try:
                    self._cond.wait_for(lambda: want in table, timeout)
                finally:
                    self._waiting -= 1
            if want in table:
                return table[want], True
            older = [t for t in table if t <= want]
            return (table[max(older)] if older else None), False

    def get(self, src: str, k: int | None) -> object | None:
        """The sample src sent at tick k, else its newest one before k (None if none)."""
        if k is None:
            return None
        with self._lock:
            table = self._by_src.get(src) or {}
            if k in table:
                return table[k]
            older = [t for t in table if t <= k]
            return table[max(older)] if older else None

    def has(self, src: str, k: int) -> bool:
        with self._lock:
            return k in self._by_src.get(src, {})

    def lacking(self, srcs: Iterable[str], k: int) -> list[str]:
        """The sources in ``srcs`` whose sample of tick ``k`` is not in yet (one lock)."""
        with self._lock:
            by_src = self._by_src
            return [src for src in srcs if k not in by_src.get(src, ())]

    def has_all(self, srcs: Iterable[str], k: int) -> bool:
        """Whether every source in ``srcs`` has its sample of tick ``k`` in (one lock)."""
        with self._lock:
            by_src = self._by_src
            return all(k in by_src.get(src, ()) for src in srcs)

    def take_all(self, srcs: Sequence[str], k: int) -> list[object] | None:
        """Every source's sample of tick ``k``, in the order of ``srcs``, if all are in (one
        lock, no fault-plan walk); None if one is missing."""
        with self._lock:
            by_src = self._by_src
            out = []
            for src in srcs:
                table = by_src.get(src)
                if table is None or k not in table:
                    return None
                out.append(table[k])
            return out

    def wait_until(self, predicate: Callable[[], bool], timeout: float) -> bool:
        """Wait (on this store's condition) until predicate() holds; True if it does."""
        with self._lock:
            self._waiting += 1
            try:
                return self._cond.wait_for(predicate, timeout)
            finally:
                self._waiting -= 1

    def notify(self) -> None:
        """Wake waiters (e.g. when a source's liveliness changes)."""
        with self._cond:
            self._cond.notify_all()

    def latest(self, src: str) -> object | None:
        with self._lock:
            table = self._by_src.get(src) or {}
            return table[max(table)] if table else None
