"""Builds an agent's controller cascade (position law + vehicle allocator) from its spec."""

from __future__ import annotations

from collections.abc import Callable

from .control import Allocator, Cascade, PDLaw, PointAllocator, PositionLaw
from .spec import AgentSpec


def _baseline(spec: AgentSpec) -> PositionLaw:
    return PDLaw(kp=spec.controller.kp, kd=spec.controller.kd)


LAWS: dict[str, Callable[[AgentSpec], PositionLaw]] = {"baseline": _baseline}
ALLOCATORS: dict[str, Callable[[AgentSpec], Allocator]] = {
    "point": lambda spec: PointAllocator(max_accel=spec.controller.max_accel),
}


def build_controller(spec: AgentSpec) -> Cascade:
    """The cascade for ``spec``; ValueError names the unknown law or model."""
    law = LAWS.get(spec.controller.law)
    if law is None:
        raise ValueError(f"controller.law {spec.controller.law!r} unknown; known: {sorted(LAWS)}")
    alloc = ALLOCATORS.get(spec.model)
    if alloc is None:
        raise ValueError(f"model {spec.model!r} has no allocator; known: {sorted(ALLOCATORS)}")
    return Cascade(law(spec), alloc(spec))
