"""Where each agent wants to be: leader paths and followers' desired points."""

from __future__ import annotations

import bisect
import math
from collections.abc import Sequence

import numpy as np

from zfleet.middleware.models.hull import hull_ring

from .spec import PathSpec


class Path:
    """Constant-speed motion along a horizontal polyline; holds the last point at the end."""

    def __init__(self, spec: PathSpec) -> None:
        self.spec = spec
        pts = np.asarray(spec.waypoints, float).reshape(-1, 2)
        self.points = pts
        seg = np.diff(pts, axis=0)
        self.lengths = np.linalg.norm(seg, axis=1)
        self.cum = np.concatenate([[0.0], np.cumsum(self.lengths)])
        self._pts = [tuple(p) for p in pts.tolist()]
        self._cum = self.cum.tolist()
        self._lengths = self.lengths.tolist()

    def at(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """(position (2,), velocity (2,)) at time t."""
        x, y, vx, vy = self.at_xy(t)
        return np.array([x, y]), np.array([vx, vy])

    def at_xy(self, t: float) -> tuple[float, float, float, float]:
        """:meth:`at` on floats, (x, y, vx, vy): the agent's per-tick path."""
        s = max(0.0, t - self.spec.start_time) * self.spec.speed
        pts, cum, lengths = self._pts, self._cum, self._lengths
        if len(pts) == 1 or s >= cum[-1]:
            return pts[-1][0], pts[-1][1], 0.0, 0.0
        i = bisect.bisect_right(cum, s) - 1
        i = min(max(i, 0), len(lengths) - 1)
        (ax, ay), (bx, by) = pts[i], pts[i + 1]
        norm = max(lengths[i], 1e-12)
        dx, dy = (bx - ax) / norm, (by - ay) / norm
        along = s - cum[i]
        x, y = ax + dx * along, ay + dy * along
        if t >= self.spec.start_time:
            return x, y, dx * self.spec.speed, dy * self.spec.speed
        return x, y, 0.0, 0.0


class ExternalReference:
    """The desired point of a leader driven from outside (scenario ``external = true``): it
    starts where the vehicle is and moves, in the horizontal plane, with the latest commanded
    velocity (the path's role for such a leader: ``v_d`` of the flocking law, eq. 49, is the
    command). A command older than ``timeout`` seconds of wall clock, or none yet, is a zero
    velocity: the leader holds station when its operator goes silent (ROS teleop's usual
    cmd_vel timeout). Speeds above ``max_speed`` are scaled down to it."""

    def __init__(self, max_speed: float, timeout: float = 0.5) -> None:
        self.max_speed = float(max_speed)
        self.timeout = float(timeout)
        self._v = (0.0, 0.0)
        self._received = -math.inf  # time.monotonic() of the latest command
        self._xy: tuple[float, float] | None = None
        self._t = 0.0

    def command(self, vx: float, vy: float, received: float) -> None:
        """The latest command (NED m/s), received at ``received`` (time.monotonic())."""
        speed = math.hypot(vx, vy)
        scale = self.max_speed / speed if speed > self.max_speed else 1.0
        self._v = (vx * scale, vy * scale)
        self._received = received

    def at_xy(
        self, t: float, here: Sequence[float], now: float
    ) -> tuple[float, float, float, float]:
        """(x, y, vx, vy) of the desired point at sim time ``t``; ``here`` is the vehicle's
        position, where the point starts; ``now`` is time.monotonic()."""
        if self._xy is None:
            self._xy, self._t = (float(here[0]), float(here[1])), t
        vx, vy = self._v if now - self._received <= self.timeout else (0.0, 0.0)
        dt = max(0.0, t - self._t)
        self._xy = (self._xy[0] + vx * dt, self._xy[1] + vy * dt)
        self._t = t
        return self._xy[0], self._xy[1], vx, vy


def convex_combination(points: np.ndarray, weights: Sequence[float]) -> np.ndarray:
    """sum_j w_j p_j: a containment follower's desired point inside its leaders' hull."""
    w = np.asarray(weights, float)
    point: np.ndarray = (w[:, None] * np.asarray(points, float)).sum(axis=0)
    return point


def convex_combination_rows(
    points: Sequence[Sequence[float]], weights: Sequence[float]
) -> tuple[float, float, float]:
    """:func:`convex_combination` of 3-D points given as float rows (no numpy call)."""
    sx = sy = sz = 0.0
    for w, (x, y, z) in zip(weights, points, strict=True):
        sx += w * x
        sy += w * y
        sz += w * z
    return sx, sy, sz


def project_into_hull(point: np.ndarray, vertices: np.ndarray, margin: float = 0.0) -> np.ndarray:
    """The nearest point to a 2-D ``point`` inside the convex hull of ``vertices``, pulled
    ``margin`` metres towards the hull's centroid when it had to be moved (degenerate hulls:
    the nearest point of the segment, or the single vertex)."""
    p = np.asarray(point, float)
    v = np.atleast_2d(np.asarray(vertices, float))
    centre = v.mean(axis=0)
    ring = hull_ring(v)
    if len(ring) == 1:
        vertex: np.ndarray = ring[0].copy()
        return vertex
    if len(ring) >= 3:
        a, b = ring, np.roll(ring, -1, axis=0)
        # inside (or on the boundary) of a counter-clockwise ring: left of every edge
        side = (b[:, 0] - a[:, 0]) * (p[1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (p[0] - a[:, 0])
        if np.all(side >= -1e-12):
            return p
        edges = list(zip(a, b, strict=True))
    else:
        edges = [(ring[0], ring[1])]
    best, best_d = p, np.inf
    for a, b in edges:
        ab = b - a
        s = 0.0 if not ab.any() else float(np.clip((p - a) @ ab / (ab @ ab), 0.0, 1.0))
        q = a + s * ab
        d = float(np.linalg.norm(p - q))
        if d < best_d:
            best, best_d = q, d
    towards = centre - best
    n = float(np.linalg.norm(towards))
    return best + (towards / n) * min(margin, n) if n > 0 else best
