"""Actuator time delay (the paper's tau) as a command buffer in the world."""

from __future__ import annotations

from collections import deque
from collections.abc import Sequence

import numpy as np


class DelayLine:
    """Delays per-vehicle commands by a whole number of control ticks.

    ``push(u)`` stores the commands issued at tick k (one vector per vehicle; vehicles of
    different kinds have inputs of different sizes) and returns the ones to apply at tick k,
    i.e. those issued at k - d_i with d_i = round(tau_i / dt); before the line fills it returns
    ``initial`` (the hover / zero input).
    """

    def __init__(
        self, delays_ticks: Sequence[int] | np.ndarray, initial: Sequence[np.ndarray]
    ) -> None:
        self.delays = np.asarray(delays_ticks, int)
        if np.any(self.delays < 0):
            raise ValueError("actuator delay must be >= 0")
        if len(initial) != len(self.delays):
            raise ValueError("one initial input per vehicle")
        self.initial = [np.array(u, float) for u in initial]
        self._delay_list: list[int] = self.delays.tolist()  # Python ints: _select per tick
        self._min_delay = min(self._delay_list, default=0)
        self._buf: deque[list[np.ndarray]] = deque(maxlen=int(self.delays.max(initial=0)) + 1)

    @staticmethod
    def ticks(tau: Sequence[float] | np.ndarray | float, dt: float) -> np.ndarray:
        return np.rint(np.asarray(tau, float) / dt).astype(int)

    @property
    def min_delay(self) -> int:
        return self._min_delay

    def push(self, u: Sequence[np.ndarray]) -> list[np.ndarray]:
        """Store tick k's commands and return the inputs to apply over tick k."""
        self.store(u)
        return self._select(0)

    def peek(self) -> list[np.ndarray]:
        """The inputs to apply over tick k *before* tick k's commands are stored: possible when
        every delay is at least one tick (they were issued at k - d <= k - 1)."""
        if self.min_delay < 1:
            raise ValueError("peek() needs every actuator delay >= 1 tick")
        return self._select(1)

    def store(self, u: Sequence[np.ndarray]) -> None:
        self._buf.appendleft([np.array(x, float) for x in u])

    def _select(self, shift: int) -> list[np.ndarray]:
        buf, initial, n = self._buf, self.initial, len(self._buf)
        out = []
        for i, d in enumerate(self._delay_list):
            j = d - shift
            out.append(buf[j][i] if 0 <= j < n else initial[i])
        return out
