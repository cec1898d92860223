"""Actuator time delay (the paper's tau) as a command buffer in the world."""

from __future__ import annotations

from collections import deque

import numpy as np


class DelayLine:
    """Delays per-vehicle commands by a whole number of control ticks.

    ``push(u)`` stores the commands issued at tick k and returns the ones to apply at tick k,
    i.e. those issued at k - d with d = round(tau / dt) per vehicle; before the line fills it
    returns ``initial`` (the hover / zero input).
    """

    def __init__(self, delays_ticks: np.ndarray, initial: np.ndarray) -> None:
        self.delays = np.asarray(delays_ticks, int)
        if np.any(self.delays < 0):
            raise ValueError("actuator delay must be >= 0")
        self.initial = np.array(initial, float)
        self._depth = int(self.delays.max(initial=0)) + 1
        self._buf: deque[np.ndarray] = deque(maxlen=self._depth)

    @staticmethod
    def ticks(tau: np.ndarray | float, dt: float) -> np.ndarray:
        return np.rint(np.asarray(tau, float) / dt).astype(int)

    def push(self, u: np.ndarray) -> np.ndarray:
        self._buf.appendleft(np.array(u, float))
        out = self.initial.copy()
        for i, d in enumerate(self.delays):
            if d < len(self._buf):
                out[i] = self._buf[d][i]
        return out
