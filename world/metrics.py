"""Ground-truth metrics of formation and containment (docs/ARCHITECTURE.md "Metrics"), vectorised.

All functions take NED positions; ``axes`` selects the components that count (normally the
horizontal plane, (0, 1)), since leaders fly and followers dive.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from zfleet.middleware.models import obstacles as obstacles_geometry

CYLINDER, SPHERE = obstacles_geometry.CYLINDER, obstacles_geometry.SPHERE  # row shape codes


def formation_errors(
    positions: np.ndarray, desired: np.ndarray, axes: Sequence[int] = (0, 1)
) -> np.ndarray:
    """|e_i| with e_i = p_i - p_d,i (p_d = leader + offset, or the leaders' convex combination)."""
    ax = list(axes)
    return np.linalg.norm(positions[..., ax] - desired[..., ax], axis=-1)


def rms(values: np.ndarray) -> float:
    """Root mean square of all entries (0 for an empty array)."""
    v = np.asarray(values, float)
    return float(np.sqrt(np.mean(v**2))) if v.size else 0.0


def pairwise_min_distance(positions: np.ndarray) -> float:
    """Smallest distance between any two of (N, 3) positions (inf for N < 2)."""
    n = len(positions)
    if n < 2:
        return float("inf")
    # The smallest squared distance, then one square root: the same number as the smallest of
    # the norms (sqrt is correctly rounded, so monotone; np.linalg.norm is sqrt of the same
    # sum), without N^2 square roots (the world computes this every 0.1 s of a run).
    # Per axis on contiguous (N, N) planes, summed in norm's order ((x^2 + y^2) + z^2): a
    # reduction over a length-3 last axis was most of the time.
    d2 = np.zeros((n, n))
    for c in np.asarray(positions, float).T:
        dc = c[:, None] - c[None, :]
        d2 += dc * dc
    d2[np.diag_indices(n)] = np.inf
    return float(np.sqrt(d2.min()))


def close_pairs(positions: np.ndarray, distance: float) -> set[tuple[int, int]]:
    """Index pairs (i < j) closer than ``distance``."""
    diff = positions[:, None, :] - positions[None, :, :]
    d = np.linalg.norm(diff, axis=-1)
    i, j = np.nonzero(np.triu(d < distance, k=1))
    return set(zip(i.tolist(), j.tolist(), strict=True))


def obstacle_clearance(positions: np.ndarray, obstacles: np.ndarray) -> np.ndarray:
    """(N, M) distance from each vehicle to each obstacle's surface (negative inside).

    ``obstacles`` rows are [x, y, z, radius, shape(, z_min, z_max)]: shape 0 a vertical
    cylinder spanning z_min..z_max (horizontal distance where it reaches the vehicle's z), 1 a
    sphere (3-D distance). The same geometry as the agents' field and safety filter
    (middleware.obstacles), so the metric counts what the agents avoid.
    """
    return obstacles_geometry.clearance(positions, obstacles)


def settling_index(error: np.ndarray, threshold: float) -> int | None:
    """First index after which ``error`` stays at or below ``threshold``; None if never."""
    e = np.asarray(error, float)
    above = np.nonzero(~(e <= threshold))[0]
    if len(above) == 0:
        return 0
    last = int(above[-1])
    return None if last == len(e) - 1 else last + 1


def window_mask(t: np.ndarray, start_s: float) -> np.ndarray:
    """Samples of the fixed scoring window ``t >= start_s`` (a tick at exactly ``start_s``,
    computed as k * dt, counts despite rounding)."""
    return np.asarray(t, float) >= start_s - 1e-9
