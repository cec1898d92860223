"""Rate-limited logging, so a flood of bad payloads cannot flood the log (nor the memory)."""

from __future__ import annotations

import logging
import threading
import time

# Distinct rate-limit keys remembered at once. Callers key on patterns (a subscriber's key
# expression, an event name), so a process has a few dozen; the bound only matters against a
# sender that makes up keys, whose lines then share one overflow key.
MAX_KEYS = 512
OVERFLOW_KEY = "(other keys)"


class RateLimitedLog:
    """Logs at most one line per ``period`` seconds per key, reporting how many were suppressed.

    At most :data:`MAX_KEYS` keys are tracked: when full, keys idle for a whole period are
    forgotten, and if none is, the line is rate-limited under :data:`OVERFLOW_KEY`.
    """

    def __init__(
        self, logger: logging.Logger, period: float = 5.0, max_keys: int = MAX_KEYS
    ) -> None:
        self._logger = logger
        self._period = period
        self._max_keys = max_keys
        self._last: dict[str, float] = {}
        self._suppressed: dict[str, int] = {}
        self._lock = threading.Lock()

    def __len__(self) -> int:
        with self._lock:
            return len(self._last)

    def _make_room(self, now: float) -> None:
        idle = [
            k
            for k, t in self._last.items()
            if now - t >= self._period and k not in self._suppressed
        ]
        for k in idle:
            del self._last[k]

    def warning(self, key: str, msg: str, *args: object) -> bool:
        """Log ``msg`` unless ``key`` logged within the period; return True if it was logged."""
        now = time.monotonic()
        with self._lock:
            if key not in self._last and len(self._last) >= self._max_keys:
                self._make_room(now)
                if len(self._last) >= self._max_keys:
                    key = OVERFLOW_KEY
            last = self._last.get(key)
            if last is not None and now - last < self._period:
                self._suppressed[key] = self._suppressed.get(key, 0) + 1
                return False
            self._last[key] = now
            suppressed = self._suppressed.pop(key, 0)
        if suppressed:
            msg = f"{msg} (+{suppressed} similar suppressed)"
        self._logger.warning(msg, *args)
        return True
