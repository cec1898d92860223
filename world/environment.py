"""Seeded disturbances: wind gusts on UAVs, ocean current on AUVs (Ornstein-Uhlenbeck)."""

from __future__ import annotations

import numpy as np

from .spec import EnvironmentSpec


class OrnsteinUhlenbeck:
    """x' = -x / T_c + sqrt(2 / T_c) std w(t), integrated exactly per step; (n, 3) processes."""

    def __init__(self, n: int, std: float, correlation_time: float, rng: np.random.Generator):
        self.std = std
        self.tc = max(correlation_time, 1e-6)
        self.rng = rng
        self.x = np.zeros((n, 3)) if std == 0 else rng.normal(0.0, std, (n, 3))

    def step(self, dt: float) -> np.ndarray:
        if self.std == 0:
            return self.x
        a = np.exp(-dt / self.tc)
        self.x = a * self.x + np.sqrt(1 - a * a) * self.std * self.rng.normal(size=self.x.shape)
        return self.x


class Disturbances:
    """Wind (mean + gusts) and current (mean + fluctuation) for every vehicle, from one seed."""

    def __init__(self, spec: EnvironmentSpec, n: int, seed: int) -> None:
        rng = np.random.default_rng(seed)
        self.spec = spec
        self.gusts = OrnsteinUhlenbeck(n, spec.gust_std, spec.correlation_time, rng)
        self.eddies = OrnsteinUhlenbeck(n, spec.current_std, spec.correlation_time, rng)

    def step(self, dt: float) -> tuple[np.ndarray, np.ndarray]:
        """(wind, current), each (n, 3), for the next control interval."""
        wind = np.asarray(self.spec.wind) + self.gusts.step(dt)
        current = np.asarray(self.spec.current) + self.eddies.step(dt)
        current[:, 2] = 0.0  # horizontal current
        return wind, current
