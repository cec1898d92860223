"""The one 2-D convex hull of zfleet: containment's leader polygon (the paper's Sec. 4.2:
followers "within the space delimited by their leaders"), as the agents re-target into it, the
world scores it, the report and the observer draw it.

Andrew's monotone chain in numpy and pure Python, not :class:`scipy.spatial.ConvexHull`: an
agent calls it when it re-targets, possibly on its first realtime tick, and importing
scipy.spatial there stalls it for ~0.5 s (docs/adr/0003-agent-start-up-imports.md). Degenerate
inputs are answers, not errors: one point if all coincide, the two extremes if all are collinear.
"""

from __future__ import annotations

import numpy as np

INSIDE_TOL = 1e-12  # a point this far outside an edge (in cross-product units) is on it


def hull_indices(points: np.ndarray) -> np.ndarray:
    """Indices of the convex hull of 2-D ``points`` (the first two columns), counter-clockwise,
    without collinear points; rows with a non-finite coordinate are ignored, and of coincident
    rows the first stands for all."""
    pts = np.atleast_2d(np.asarray(points, float))[:, :2]
    seen: dict[tuple[float, float], int] = {}
    for i, (x, y) in enumerate(pts.tolist()):
        if np.isfinite(x) and np.isfinite(y):
            seen.setdefault((x, y), i)
    order = sorted(seen)
    if len(order) <= 2:
        return np.array([seen[p] for p in order], int)

    def cross(o: tuple[float, float], a: tuple[float, float], b: tuple[float, float]) -> float:
        return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])

    def chain(seq: list[tuple[float, float]]) -> list[tuple[float, float]]:
        out: list[tuple[float, float]] = []
        for q in seq:
            while len(out) >= 2 and cross(out[-2], out[-1], q) <= 0.0:
                out.pop()
            out.append(q)
        return out

    lower, upper = chain(order), chain(order[::-1])
    return np.array([seen[p] for p in lower[:-1] + upper[:-1]], int)


def hull_ring(vertices: np.ndarray) -> np.ndarray:
    """The hull's vertices as an (m, 2) counter-clockwise ring (m = 1, 2 when degenerate)."""
    v = np.atleast_2d(np.asarray(vertices, float))[:, :2]
    ring: np.ndarray = v[hull_indices(v)].reshape(-1, 2)
    return ring


def segment_distance(points: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distance from each of (P, 2) points to the segment a-b."""
    ab = b - a
    denom = float(ab @ ab)
    s = np.zeros(len(points)) if denom == 0.0 else np.clip((points - a) @ ab / denom, 0.0, 1.0)
    closest = a + s[:, None] * ab
    return np.asarray(np.linalg.norm(points - closest, axis=1))


def hull_distance(points: np.ndarray, vertices: np.ndarray) -> np.ndarray:
    """Distance of each 2-D point to the convex hull of ``vertices`` (0 inside or on it); a
    degenerate hull is its point or its segment (the containment error)."""
    pts = np.atleast_2d(np.asarray(points, float))[:, :2]
    ring = hull_ring(vertices)
    if len(ring) == 1:
        return np.asarray(np.linalg.norm(pts - ring[0], axis=1))
    if len(ring) == 2:
        return segment_distance(pts, ring[0], ring[1])
    a, b = ring, np.roll(ring, -1, axis=0)
    # left of (or on) every edge of a counter-clockwise ring: inside
    side = (b[:, 0] - a[:, 0])[None, :] * (pts[:, 1:2] - a[None, :, 1]) - (b[:, 1] - a[:, 1])[
        None, :
    ] * (pts[:, 0:1] - a[None, :, 0])
    inside = np.all(side >= -INSIDE_TOL, axis=1)
    edges = np.stack([segment_distance(pts, a[i], b[i]) for i in range(len(ring))], axis=1)
    return np.where(inside, 0.0, edges.min(axis=1))
