"""What one agent process needs to know, compiled from a scenario by zfleet.launch."""

from __future__ import annotations

from typing import Annotated, Literal, get_args

import msgspec

from zfleet.middleware.fleet.faults import Fault
from zfleet.middleware.fleet.messages import VehicleKind
from zfleet.middleware.fleet.units import (
    ControlPeriod,
    Delay,
    Fraction,
    Gain,
    Id,
    Meters,
    NonNegativeMeters,
    PositiveAccel,
    PositiveGain,
    PositiveSpeed,
    Seconds,
    Seed,
    Timeout,
    Vec3,
)

MAX_WAYPOINTS = 10_000


class FlockingGains(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """Gains of the paper's eqs. (44)-(49): U_r = S Ssep + M Malig + C Ccoh + So Sobs.

    ``d0`` is the separation distance (eq. 45), ``r0`` the obstacle influence distance from the
    obstacle's surface (eq. 49). ``velocity_scale`` (s) turns U_r into a velocity reference,
    ``max_speed`` caps it (MARES: 0-1.5 m/s, Table 3). ``safety`` switches the barrier filter
    that bounds the reference's approach to obstacles (the field shapes, the filter holds).
    """

    k: Gain = 10.0
    kcoh: Gain = 10.0
    ko: Gain = 10.0
    S: Gain = 1.0
    M: Gain = 1.0
    C: Gain = 5.0
    So: Gain = 1.0
    d0: NonNegativeMeters = 2.0
    r0: NonNegativeMeters = 3.0
    velocity_scale: Annotated[float, msgspec.Meta(ge=0.0, le=10.0)] = 0.02  # s
    max_speed: PositiveSpeed = 1.5
    # the safety layer on the velocity reference (agents/safety.py, docs/SAFETY.md): "cbf"
    # keeps every vehicle out of every obstacle it reaches; "off" leaves the field alone
    safety: Literal["cbf", "off"] = "cbf"


class PathSpec(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """A polyline in the horizontal plane, flown at ``speed`` after ``start_time``."""

    waypoints: Annotated[
        tuple[tuple[Meters, Meters], ...], msgspec.Meta(min_length=1, max_length=MAX_WAYPOINTS)
    ]
    speed: PositiveSpeed = 0.5
    start_time: Seconds = 0.0


# the position laws (agents/factory.py LAWS builds them; the CLI's --controller offers them)
LawName = Literal["baseline", "pid", "l1"]
LAW_NAMES: tuple[str, ...] = get_args(LawName)


class ControllerSpec(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    law: LawName = "baseline"
    # L1 adaptation: the paper's projection law (eq. 29) or the piecewise-constant law
    adaptation: Literal["projection", "piecewise"] = "projection"
    # what drives the L1 predictor: the acceleration the allocator computes the actuators
    # realise ("realised", default; the delayed command where the model cannot say), the
    # delayed command u(t - tau) (the paper's modified law), or the undelayed one
    predictor_input: Literal["realised", "delayed", "undelayed"] = "realised"
    # > 0: the L1 reference model A_m needs kp, kd > 0 (Hurwitz) and the PID law all three
    kp: PositiveGain = 1.0
    kd: PositiveGain = 3.0
    ki: PositiveGain = 1.0  # PID: integral of the velocity error (the agents give a velocity field)
    max_accel: PositiveAccel = 2.0


class AgentSpec(msgspec.Struct, frozen=True, kw_only=True):
    """Compiled from a validated scenario; the same value types, so a spec decoded from
    anywhere else (e.g. a file on a real vehicle) passes the same gate."""

    id: Id
    kind: VehicleKind
    role: Literal["leader", "follower"]
    model: Id = "point"
    fleet: Id = "default"
    mode: Literal["lockstep", "realtime"] = "lockstep"
    dt: ControlPeriod = 0.01
    tau: Delay = 0.1
    cruise_z: Meters = 0.0
    neighbours: tuple[Id, ...] = ()
    # the models of ``neighbours``, same order (the safety filter's pair margins: their radii);
    # empty or shorter: the unknown ones get the largest radius
    neighbour_models: tuple[Id, ...] = ()
    leaders: tuple[Id, ...] = ()
    weights: tuple[Fraction, ...] = ()
    offset: Vec3 = (0.0, 0.0, 0.0)
    path: PathSpec | None = None
    flocking: FlockingGains = FlockingGains()
    controller: ControllerSpec = ControllerSpec()
    neighbour_timeout: Timeout = 2.0
    backup_leader: Id | None = None
    seed: Seed = 0
    faults: tuple[Fault, ...] = ()
    qos: dict[str, str] = {}  # topic -> QoS profile name (TOPIC_DEFAULTS otherwise)
    # a leader that follows VelocityCommands on keys.external(id) instead of its path
    external: bool = False
