"""EXCLUSIVE ownership, arbitrated per instance (per key) on the reader side.

The owner of a key is the strongest *eligible* writer of that key; ties go to the smaller
writer id. A writer is eligible while it is alive (its liveliness token is present and, under
MANUAL_BY_TOPIC, its lease has not expired) and, if the reader requests a deadline, while it
has published on the key within that deadline. Replayed history goes through :meth:`offer`
like live samples, so it is filtered the same way. Pure logic, no Zenoh: the subscriber feeds
it samples, token changes and clock ticks, and turns the returned changes into events.
"""

from __future__ import annotations

import threading
from typing import NamedTuple


class Change(NamedTuple):
    """The owner of ``key`` changed from ``previous`` to ``owner`` ("" = nobody)."""

    key: str
    previous: str
    owner: str
    strength: int
    reason: str


class OwnershipArbiter:
    """Per-key owner selection among writers; thread-safe."""

    def __init__(self, deadline: float | None = None) -> None:
        self.deadline = deadline
        self._lock = threading.Lock()
        self._strength: dict[str, int] = {}
        self._alive: dict[str, bool] = {}
        self._last: dict[str, dict[str, float]] = {}  # key -> writer -> last sample time
        self._owner: dict[str, str] = {}

    def owner(self, key: str) -> str:
        """The current owner of ``key`` ("" if none)."""
        with self._lock:
            return self._owner.get(key, "")

    def _eligible(self, key: str, writer: str, now: float) -> bool:
        if not self._alive.get(writer, False):
            return False
        if self.deadline is None:
            return True
        return now - self._last[key][writer] <= self.deadline

    def _recompute(self, key: str, now: float, reason: str) -> Change | None:
        candidates = [w for w in self._last.get(key, {}) if self._eligible(key, w, now)]
        best = min(candidates, key=lambda w: (-self._strength[w], w), default="")
        previous = self._owner.get(key, "")
        if best == previous:
            return None
        self._owner[key] = best
        return Change(key, previous, best, self._strength.get(best, 0), reason)

    def register(self, key: str, writer: str, strength: int, now: float) -> Change | None:
        """A writer of ``key`` was discovered (its token appeared): it may own ``key`` now."""
        with self._lock:
            self._strength[writer] = strength
            self._alive[writer] = True
            self._last.setdefault(key, {}).setdefault(writer, now)
            return self._recompute(key, now, "writer appeared")

    def offer(self, key: str, writer: str, strength: int, now: float) -> tuple[bool, Change | None]:
        """A sample of ``key`` from ``writer``: returns (deliver it?, ownership change)."""
        with self._lock:
            if self._owner.get(key) == writer and self._strength.get(writer) == strength:
                # The owner's own sample: nobody else became eligible (their samples, tokens and
                # leases re-arbitrate when they change; time only makes writers ineligible).
                self._last[key][writer] = now
                return True, None
            self._strength[writer] = strength
            if writer not in self._alive:
                self._alive[writer] = True
            self._last.setdefault(key, {})[writer] = now
            change = self._recompute(key, now, "sample")
            return self._owner.get(key, "") == writer, change

    def set_alive(self, writer: str, alive: bool, now: float, reason: str) -> list[Change]:
        """A writer's liveliness changed (token gone, lease expired, back): re-arbitrate."""
        with self._lock:
            self._alive[writer] = alive
            changes = [
                self._recompute(k, now, reason) for k, ws in self._last.items() if writer in ws
            ]
            return [c for c in changes if c is not None]

    def forget(self, writer: str, now: float, reason: str) -> list[Change]:
        """A writer is gone for good (its token was deleted)."""
        changes = self.set_alive(writer, False, now, reason)
        with self._lock:
            for ws in self._last.values():
                ws.pop(writer, None)
            self._strength.pop(writer, None)
            self._alive.pop(writer, None)
        return changes

    def tick(self, now: float) -> list[Change]:
        """Re-arbitrate every key (deadline expiry of owners)."""
        if self.deadline is None:
            return []
        with self._lock:
            changes = [self._recompute(k, now, "owner missed deadline") for k in self._last]
            return [c for c in changes if c is not None]
