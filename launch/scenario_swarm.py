"""The swarm generator: a raw scenario's ``[swarm]`` table becomes its vehicles.

Expanded by the loader before validation (:class:`~zfleet.launch.scenario_schema.Swarm`), so
generated vehicles are checked and addressable (``--set vehicles.auv7.tau=...``) like
written ones.
"""

from __future__ import annotations

import math
from typing import Any

import msgspec

from zfleet.middleware.dds import gate

from .scenario_errors import Bad, Overrides, ScenarioError, source_of
from .scenario_schema import Swarm


def expand_swarm(raw: dict[str, Any], label: str = "<scenario>", overrides: Overrides = ()) -> None:
    """Replace a raw scenario's ``swarm`` table by its generated vehicles, in place.

    ScenarioError names the ``swarm.*`` field at fault. Without a ``swarm`` table: no-op.
    """
    table = raw.pop("swarm", None)
    if table is None:
        return
    try:
        sw = _swarm_table(table)
        _check_swarm_fits(raw)
        cruise = {
            key: _cruise(raw, key, default)
            for key, default in (("uav_altitude", 10.0), ("auv_depth", 5.0))
        }
    except Bad as bad:
        source = source_of(bad.path, overrides) or label
        raise ScenarioError(
            f"{source}: field {gate.format_path(bad.path)!r}: {bad.problem}"
        ) from None
    raw["vehicles"] = swarm_vehicles(sw, cruise["uav_altitude"], cruise["auv_depth"])


def _swarm_table(table: Any) -> Swarm:
    try:
        return msgspec.convert(table, Swarm, strict=False)
    except msgspec.ValidationError as exc:
        path, problem = gate.explain(exc, table, Swarm)
        raise Bad(("swarm", *path), problem) from None


def _check_swarm_fits(raw: dict[str, Any]) -> None:
    """A swarm is the whole fleet of a containment task."""
    if raw.get("vehicles"):
        raise Bad(
            ("swarm",),
            f"give either [swarm] or [[vehicles]], got both ({len(raw['vehicles'])} vehicles)",
        )
    if raw.get("task", "containment") != "containment":
        raise Bad(
            ("swarm",), f"generates a containment fleet, task is {gate.show(raw.get('task'))}"
        )


def _cruise(raw: dict[str, Any], key: str, default: float) -> float:
    """``uav_altitude`` / ``auv_depth`` of the raw scenario (not decoded yet)."""
    value = raw.get(key, default)
    if not isinstance(value, int | float) or not -1e6 <= value <= 1e6:
        raise Bad((key,), f"must be a number in [-1e6, 1e6], got {gate.show(value)}")
    return float(value)


def swarm_vehicles(
    sw: Swarm, uav_altitude: float = 10.0, auv_depth: float = 5.0
) -> list[dict[str, Any]]:
    """The raw vehicle tables of a swarm: 4 UAV leaders, then the AUV followers row by row."""
    n = sw.followers
    cols = math.ceil(math.sqrt(n))
    rows = math.ceil(n / cols)
    half = max(cols - 1, rows - 1) * sw.spacing / 2 + sw.margin
    half = max(half, sw.spacing)  # one follower: still a square around it
    corners = {
        "uav1": (half, half),
        "uav2": (half, -half),
        "uav3": (-half, -half),
        "uav4": (-half, half),
    }
    out: list[dict[str, Any]] = [
        {
            "id": lid,
            "kind": "uav",
            "role": "leader",
            "offset": [x, y, 0.0],
            "start": [x, y, -uav_altitude],
        }
        for lid, (x, y) in corners.items()
    ]
    x0, y0 = -(cols - 1) * sw.spacing / 2, -(rows - 1) * sw.spacing / 2
    for i in range(n):
        r, c = divmod(i, cols)
        x, y = x0 + c * sw.spacing, y0 + r * sw.spacing
        u, v = (x + half) / (2 * half), (y + half) / (2 * half)  # bilinear over the corners
        w = {"uav1": u * v, "uav2": u * (1 - v), "uav3": (1 - u) * (1 - v), "uav4": (1 - u) * v}
        out.append(
            {
                "id": f"auv{i + 1}",
                "kind": "auv",
                "role": "follower",
                "start": [x, y, auv_depth],
                "weights": w,
            }
        )
    return out
