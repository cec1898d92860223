"""The benchmark payload: one VehicleState, as the world publishes it, in every encoding."""

from __future__ import annotations

from typing import Any

import msgspec

from zfleet.middleware.fleet.messages import VehicleState

STATE_LEN = 12  # both vehicle models carry a 12-element state vector


def sample_state(k: int = 0) -> VehicleState:
    """A representative AUV state (the wire content of ``fleet/state/<id>`` at tick k)."""
    return VehicleState(
        k=k,
        t=k * 0.01,
        id="auv1",
        kind="auv",
        position=(12.345678, -3.14159, 5.0),
        velocity=(0.512, -0.0031, 0.00012),
        euler=(0.001, -0.002, 1.5707),
        omega=(0.0001, 0.0002, -0.0003),
        x=tuple(0.1 * i + 0.012345 for i in range(STATE_LEN)),
    )


def sample_bytes() -> bytes:
    """The msgpack bytes of :func:`sample_state` (what raw zenoh sends)."""
    return msgspec.msgpack.encode(sample_state())


def dds_type(octets: bool = False) -> Any:
    """The CycloneDDS IdlStruct with VehicleState's fields, or (``octets``) the octet sequence
    that carries its msgpack bytes (imported lazily)."""
    from .dds_types import OctetsDDS, VehicleStateDDS

    return OctetsDDS if octets else VehicleStateDDS


def dds_sample(cls: Any, k: int = 0) -> Any:
    """A DDS sample with the same values as :func:`sample_state`."""
    s = sample_state(k)
    return cls(
        v=s.v,
        k=k,
        t=s.t,
        id=s.id,
        kind=s.kind,
        position=list(s.position),
        velocity=list(s.velocity),
        euler=list(s.euler),
        omega=list(s.omega),
        x=list(s.x),
    )
