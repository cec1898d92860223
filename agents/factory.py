"""Builds an agent's controller cascade (position law + vehicle allocator) from its spec."""

from __future__ import annotations

import logging
from collections.abc import Callable

from .control import Allocator, Cascade, PDLaw, PointAllocator, PositionLaw
from .l1 import L1Law, L1Params
from .l1_condition import l1_condition
from .outer_loops import AuvAllocator, QuadrotorAllocator
from .pid import PIDLaw
from .spec import AgentSpec

log = logging.getLogger("zfleet.agent")


def _baseline(spec: AgentSpec) -> PositionLaw:
    return PDLaw(kp=spec.controller.kp, kd=spec.controller.kd)


def _pid(spec: AgentSpec) -> PositionLaw:
    c = spec.controller
    # the agent's reference is a velocity field (flocking): integrate the velocity error
    return PIDLaw(kp=c.kp, kd=c.kd, ki=c.ki, integrate="velocity")


def _l1(spec: AgentSpec) -> PositionLaw:
    """The modified L1 law (Sec. 3.1); logs the L1 condition of eq. (38) at start."""
    c = spec.controller
    params = L1Params(
        tau=spec.tau,
        control_period=spec.dt,
        kp=c.kp,
        kd=c.kd,
        adaptation=c.adaptation,
        predictor_input=c.predictor_input,
    )
    norm, holds = l1_condition(params, params.theta_bound)
    msg = "%s: L1 condition ||G||_L1 L = %.3g * %.3g = %.3g (%s)"
    args = (
        spec.id,
        norm,
        params.theta_bound,
        norm * params.theta_bound,
        "holds" if holds else "VIOLATED",
    )
    (log.info if holds else log.warning)(msg, *args)
    return L1Law(params)


LAWS: dict[str, Callable[[AgentSpec], PositionLaw]] = {
    "baseline": _baseline,
    "pid": _pid,
    "l1": _l1,
}
ALLOCATORS: dict[str, Callable[[AgentSpec], Allocator]] = {
    "point": lambda spec: PointAllocator(max_accel=spec.controller.max_accel),
    "quadrotor": lambda spec: QuadrotorAllocator(),
    "mares": lambda spec: AuvAllocator(),
}


def build_controller(spec: AgentSpec) -> Cascade:
    """The cascade for ``spec``; ValueError names the unknown law or model."""
    law = LAWS.get(spec.controller.law)
    if law is None:
        raise ValueError(f"controller.law {spec.controller.law!r} unknown; known: {sorted(LAWS)}")
    alloc = ALLOCATORS.get(spec.model)
    if alloc is None:
        raise ValueError(f"model {spec.model!r} has no allocator; known: {sorted(ALLOCATORS)}")
    delay_steps = int(round(spec.tau / spec.dt)) if spec.dt > 0 else 0
    return Cascade(law(spec), alloc(spec), delay_steps=delay_steps)
