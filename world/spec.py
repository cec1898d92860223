"""What the world server needs to know, compiled from a scenario by zfleet.launch."""

from __future__ import annotations

from typing import Annotated, Literal

import msgspec

from zfleet.middleware.fleet.faults import Fault
from zfleet.middleware.fleet.messages import Obstacle, VehicleKind
from zfleet.middleware.fleet.units import (
    ControlPeriod,
    Delay,
    Fraction,
    Id,
    Meters,
    NonNegativeMeters,
    PhysicsStep,
    PositiveAccel,
    PositiveMeters,
    PositiveSeconds,
    Scale,
    Seconds,
    Seed,
    Speed,
    Timeout,
    Vec3,
    Velocity3,
)


class WorldVehicle(msgspec.Struct, frozen=True, kw_only=True):
    """One vehicle of the plant; ``leaders``/``weights``/``offset`` define its desired point."""

    id: Id
    kind: VehicleKind
    role: Literal["leader", "follower"]
    model: Id = "point"
    start: Vec3
    tau: Delay = 0.1
    leaders: tuple[Id, ...] = ()
    weights: tuple[Fraction, ...] = ()
    offset: Vec3 = (0.0, 0.0, 0.0)
    cruise_z: Meters | None = None  # the altitude / depth it should hold (NED z)


class EnvironmentSpec(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """Disturbances and the true plant's deviation from the nominal parameters."""

    wind: Velocity3 = (0.0, 0.0, 0.0)  # m/s, NED
    gust_std: Speed = 0.0
    current: Velocity3 = (0.0, 0.0, 0.0)
    current_std: Speed = 0.0
    correlation_time: PositiveSeconds = 2.0
    density_scale: Scale = 1.0  # true / nominal water density
    inertia_scale: Scale = 1.0


class MetricsSpec(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    axes: Annotated[
        tuple[Annotated[int, msgspec.Meta(ge=0, le=2)], ...],
        msgspec.Meta(min_length=1, max_length=3),
    ] = (0, 1)
    settle_threshold_m: PositiveMeters = 0.5
    collision_distance_m: NonNegativeMeters = 0.5
    # fixed scoring window t >= window_start [s]: metrics.json's *_window_* errors
    window_start: Seconds = 10.0


class WorldSpec(msgspec.Struct, frozen=True, kw_only=True):
    """Everything the world server runs from."""

    name: Id
    task: Literal["formation", "containment"]
    fleet: Id = "default"
    mode: Literal["lockstep", "realtime"] = "lockstep"
    dt: ControlPeriod = 0.01
    physics_dt: PhysicsStep = 0.002
    duration: PositiveSeconds = 60.0
    step_timeout: Timeout = 10.0
    start_timeout: Timeout = 30.0
    overlap: bool = True
    seed: Seed = 0
    vehicles: tuple[WorldVehicle, ...]
    obstacles: tuple[Obstacle, ...] = ()
    environment: EnvironmentSpec = EnvironmentSpec()
    metrics: MetricsSpec = MetricsSpec()
    max_accel: dict[str, PositiveAccel] = msgspec.field(
        default_factory=lambda: {"uav": 3.0, "auv": 1.0}
    )
    scenario_toml: str = ""
    faults: tuple[Fault, ...] = ()
    qos: dict[str, str] = {}  # topic -> QoS profile name (TOPIC_DEFAULTS otherwise)
    uncontrolled: Literal["zero", "hold", "hover"] = "zero"
