"""msgspec messages exchanged on the fleet's keys (msgpack on the wire).

One Struct per concept. Every message carries the schema version ``v``; a payload of another
version fails validation at ``$.v`` (counted and logged as a decode error by the subscriber:
fields of another version are not guessed at). Time-stamped messages carry the tick ``k`` and
sim time ``t``. Vectors are fixed-length tuples of floats so the decoder
rejects a wrong length at the edge.
"""

from __future__ import annotations

import re
from typing import Annotated, Literal

import msgspec

from ..dds import gate
from ..dds.limits import MAX_PAYLOAD_BYTES
from .faults import Fault, check_fault
from .keys import NAME_CHARS
from .units import (
    DAY_S,
    ID_MAX,
    Finite,
    Id,
    MeanSquare,
    Meters,
    PositiveMeters,
    Text,
    Tick,
    Vec3,
    WallTime,
)

__all__ = ["Finite", "Id", "Tick", "Vec3"]  # re-exported from units (older imports)

SCHEMA_VERSION = 1
SchemaVersion = Annotated[int, msgspec.Meta(ge=SCHEMA_VERSION, le=SCHEMA_VERSION)]
# Longest run (s) whose per-second tracking error an agent reports (AgentDiag.tracking_ms):
# the longest scenario duration (units.DAY_S), so what validates fits the wire.
TRACKING_MAX_S = int(DAY_S)
# Most obstacles one Obstacles message carries: the scenario schema allows no more.
MAX_OBSTACLES = 1024
# Most vehicles of a fleet (a ScenarioSummary lists them; the swarm generator's cap + leaders).
MAX_VEHICLES = 10_004

# The value types (finite and bounded: NaN and +-inf fail the bounds at decode time) are
# middleware/fleet/units.py's; these names stay importable from here.
VehicleKind = Literal["uav", "auv"]
# An id: 1-64 of a name's characters (keys.NAME_CHARS). msgspec bounds the length; the
# characters are checked by the message's __post_init__, which remembers the ids that passed (a
# msgspec ``pattern`` would run a regex on every decode: docs/adr/0002-ids-checked-in-code.md).
_id_ok = re.compile(f"[{NAME_CHARS}]{{1,{ID_MAX}}}").fullmatch
_good_ids: set[str] = set()
GOOD_IDS_MAX = 1 << 16  # past this many distinct ids every new one is checked afresh


def check_id(name: str, value: str) -> None:
    """ValueError naming ``name`` unless ``value`` is a valid id (msgspec reports it, on decode,
    as a ValidationError at the message's path)."""
    if value in _good_ids:
        return
    if _id_ok(value) is None:
        raise ValueError(f"{name} {value!r} is not 1-64 characters of A-Z a-z 0-9 _ -")
    if len(_good_ids) < GOOD_IDS_MAX:
        _good_ids.add(value)


def _check_own_id(self: msgspec.Struct) -> None:
    check_id("id", self.id)  # type: ignore[attr-defined]


class Message(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=False):
    """Base of every message: the schema version."""

    v: SchemaVersion = SCHEMA_VERSION


class ClockTick(Message, frozen=True, kw_only=True):
    """World clock: tick ``k`` at sim time ``t`` (seconds); ``dt`` is the control period."""

    k: Tick
    t: Finite
    dt: Finite


class VehicleState(Message, frozen=True, kw_only=True):
    """Measured state of one vehicle at tick k, NED world frame (z down, metres, radians).

    ``euler`` is (roll phi, pitch theta, yaw psi); ``omega`` the body angular rates (p, q, r).
    ``x`` is the model's full state vector, for controllers that need more than the above.
    """

    k: Tick
    t: Finite
    id: Id
    kind: VehicleKind
    position: Vec3
    velocity: Vec3
    euler: Vec3 = (0.0, 0.0, 0.0)
    omega: Vec3 = (0.0, 0.0, 0.0)
    x: Annotated[tuple[Finite, ...], msgspec.Meta(max_length=64)] = ()

    __post_init__ = _check_own_id  # type: ignore[misc]  # (a plain function is a method)


class SharedState(Message, frozen=True, kw_only=True):
    """What an agent shares with its peers (the paper's position + velocity), at tick k."""

    k: Tick
    t: Finite
    id: Id
    position: Vec3
    velocity: Vec3

    __post_init__ = _check_own_id  # type: ignore[misc]  # (a plain function is a method)


class Command(Message, frozen=True, kw_only=True):
    """Actuator command of one agent for tick k; ``u`` is interpreted by the vehicle model."""

    k: Tick
    t: Finite
    id: Id
    u: Annotated[tuple[Finite, ...], msgspec.Meta(max_length=16)]

    __post_init__ = _check_own_id  # type: ignore[misc]  # (a plain function is a method)


def _check_host(self: msgspec.Struct) -> None:
    check_id("host", self.host)  # type: ignore[attr-defined]


class States(Message, frozen=True, kw_only=True):
    """The world's :class:`VehicleState` of tick k for the agents of one host process, in one
    sample (issue 23.1: one put per host and tick instead of one per vehicle). ``states`` holds
    only the host's vehicles the world serves at k (an absent agent or a dropped state has
    none)."""

    k: Tick
    t: Finite
    host: Id
    states: Annotated[tuple[VehicleState, ...], msgspec.Meta(max_length=MAX_VEHICLES)]

    __post_init__ = _check_host  # type: ignore[misc]  # (a plain function is a method)


class Commands(Message, frozen=True, kw_only=True):
    """The :class:`Command` of tick k of every agent of one host that computed one."""

    k: Tick
    host: Id
    commands: Annotated[tuple[Command, ...], msgspec.Meta(max_length=MAX_VEHICLES)]

    __post_init__ = _check_host  # type: ignore[misc]  # (a plain function is a method)


class SharedStates(Message, frozen=True, kw_only=True):
    """The :class:`SharedState` of tick k of the agents of one host, for the agents of other
    hosts (neighbours on the same host get them in process)."""

    k: Tick
    host: Id
    shared: Annotated[tuple[SharedState, ...], msgspec.Meta(max_length=MAX_VEHICLES)]

    __post_init__ = _check_host  # type: ignore[misc]  # (a plain function is a method)


class VelocityCommand(Message, frozen=True, kw_only=True):
    """A velocity for a leader driven from outside the fleet (scenario ``external = true``),
    NED world frame, m/s; ``t`` the sender's wall-clock time (Unix s). The leader's desired
    point moves with the latest one (agents/guidance.py ExternalReference)."""

    t: WallTime
    id: Id
    velocity: Vec3

    __post_init__ = _check_own_id  # type: ignore[misc]  # (a plain function is a method)


class Obstacle(msgspec.Struct, frozen=True, kw_only=True):
    """A vertical cylinder or a sphere, NED centre, radius in metres.

    A cylinder spans ``z_min <= z <= z_max`` (NED: ``z_min`` is its top, ``z_max`` its
    bottom); a missing limit is unbounded, so the default is a column through the air and the
    water (what every obstacle was before the extent: UAVs and AUVs both avoid it). A rock on
    the sea floor reaching 2 m below the surface is ``z_min = 2.0``; a mast standing 15 m out of
    the water ``z_min = -15.0``. Spheres take no limits. Geometry: middleware/models/obstacles.py.
    """

    shape: Literal["cylinder", "sphere"] = "cylinder"
    center: Vec3
    radius: PositiveMeters
    z_min: Meters | None = None  # NED top of the obstacle (None: unbounded)
    z_max: Meters | None = None  # NED bottom


class Obstacles(Message, frozen=True, kw_only=True):
    """Every obstacle of the world (published TRANSIENT_LOCAL: late joiners get it)."""

    obstacles: Annotated[tuple[Obstacle, ...], msgspec.Meta(max_length=MAX_OBSTACLES)]


class WorldStatus(Message, frozen=True, kw_only=True):
    """Lifecycle of the world server."""

    state: Literal["waiting", "running", "done", "failed"]
    k: Tick = 0
    t: Finite = 0.0
    detail: Text = ""


class ScenarioSummary(Message, frozen=True, kw_only=True):
    """What an observer needs to draw the fleet: ids, kinds, roles, the scenario's TOML text."""

    name: Id
    task: Literal["formation", "containment"]
    vehicles: Annotated[
        tuple[tuple[Id, VehicleKind, Id], ...], msgspec.Meta(max_length=MAX_VEHICLES)
    ]
    toml: Annotated[str, msgspec.Meta(max_length=MAX_PAYLOAD_BYTES)] = ""


class MetricsSample(Message, frozen=True, kw_only=True):
    """Instantaneous ground-truth metrics the world publishes for observers.

    Plain floats on purpose: ``min_clearance_m`` is inf without obstacles, and a diverged
    run's NaN error must reach the observer rather than be dropped as a decode error.
    """

    k: int
    t: float
    formation_error_m: float
    containment_error_m: float
    min_separation_m: float
    min_clearance_m: float


class AgentDiag(Message, frozen=True, kw_only=True):
    """An agent's own counters and controller internals, sent periodically and at the end."""

    k: Tick
    t: Finite
    id: Id
    counters: Annotated[dict[str, int], msgspec.Meta(max_length=256)] = {}
    controller: Annotated[dict[str, float], msgspec.Meta(max_length=256)] = {}
    final: bool = False
    # position law in use ("baseline", "pid", "l1/projection", "l1/piecewise")
    law: Annotated[str, msgspec.Meta(max_length=64)] = ""
    # final diag only: mean squared distance (m^2) to the agent's own desired point, per whole
    # second of sim time (index = second), so the world can take the RMS after settling
    tracking_ms: Annotated[tuple[MeanSquare, ...], msgspec.Meta(max_length=TRACKING_MAX_S)] = ()

    __post_init__ = _check_own_id  # type: ignore[misc]  # (a plain function is a method)


class ChaosRequest(Message, frozen=True, kw_only=True):
    """A runtime fault from `zfleet chaos`: link faults are applied by every process from
    ``fault.start`` (sim time), crash / freeze by the launcher at once.

    The gate is the decoder: the Fault's field types (finite, bounded) and
    :func:`~zfleet.middleware.fleet.faults.check_fault` (run here), so every process of the fleet
    refuses the same requests. The world also answers each one with a :class:`ChaosReply`.
    """

    fault: Fault
    origin: Id = "chaos"
    request_id: Id = "0"  # echoed in the world's ChaosReply

    def __post_init__(self) -> None:
        check_id("origin", self.origin)
        check_id("request_id", self.request_id)
        problem = check_fault(self.fault)
        if problem:
            raise ValueError(f"fault.{problem}")


class ChaosEnvelope(Message, frozen=True, kw_only=True):
    """A ChaosRequest whose fault is not decoded yet: how the world reads the chaos key, so a
    refused request still gets a :class:`ChaosReply` naming the field and value."""

    fault: msgspec.Raw
    origin: Id = "chaos"
    request_id: Id = "0"


def gate_chaos(env: ChaosEnvelope) -> tuple[ChaosRequest | None, str]:
    """``(request, "")`` if the envelope's fault passes the gate every process applies
    (ChaosRequest's decoder), else ``(None, "fault.FIELD: problem, got VALUE")``."""
    try:
        fault = msgspec.msgpack.decode(env.fault, type=Fault)
        return ChaosRequest(fault=fault, origin=env.origin, request_id=env.request_id), ""
    except msgspec.ValidationError as exc:
        try:
            raw = msgspec.msgpack.decode(env.fault)
        except (msgspec.DecodeError, RecursionError):
            raw = None
        path, problem = gate.explain(exc, raw, Fault)
        return None, f"{gate.format_path(('fault', *path))}: {problem}"
    except (msgspec.DecodeError, RecursionError) as exc:
        return None, f"fault: not a msgpack Fault ({exc})"
    except ValueError as exc:  # ChaosRequest.__post_init__: check_fault, as "fault.field: ..."
        return None, str(exc)


class ChaosReply(Message, frozen=True, kw_only=True):
    """The world's answer to a ChaosRequest: accepted, or refused with the problem (one line
    naming the field and its value), which `zfleet chaos` prints (exit 2)."""

    request_id: Id
    origin: Id
    accepted: bool
    problem: Text = ""


# ---- lock-step process faults (docs/ARCHITECTURE.md "Faults and supervision") ---------------
Ids = Annotated[tuple[Id, ...], msgspec.Meta(max_length=1 << 16)]


class FaultHold(Message, frozen=True, kw_only=True):
    """World -> launcher: the world reached tick ``k`` and holds there until a
    :class:`FaultDone` for ``k``. ``faults`` are the process faults due at ``k``."""

    k: Tick
    t: Finite
    faults: Annotated[tuple[Fault, ...], msgspec.Meta(max_length=4096)] = ()


class FaultDone(Message, frozen=True, kw_only=True):
    """Launcher -> world: every process action due at tick ``k`` is done. ``gone``: agents
    whose process was killed (their tokens must vanish), ``frozen``: stopped, ``up``: agents
    (re)started or thawed, which join at ``k``; ``holds``: later ticks the launcher needs a
    hold at (a restart after its backoff, a thaw)."""

    k: Tick
    gone: Ids = ()
    frozen: Ids = ()
    up: Ids = ()
    holds: Annotated[tuple[Tick, ...], msgspec.Meta(max_length=4096)] = ()
    detail: Annotated[str, msgspec.Meta(max_length=4096)] = ""


class Roster(Message, frozen=True, kw_only=True):
    """World -> agents, before the states of tick ``k``: who has no process from ``k`` on
    (``absent``: crashed or frozen; they produce nothing until they rejoin) and the tick each
    rejoined agent's current incarnation started at (``joined``). Every present agent answers
    with a :class:`RosterAck` once its own view agrees."""

    k: Tick
    absent: Ids = ()
    joined: Annotated[tuple[tuple[Id, Tick], ...], msgspec.Meta(max_length=1 << 16)] = ()


class RosterAck(Message, frozen=True, kw_only=True):
    """Agent -> world: this agent applied the :class:`Roster` of tick ``k``."""

    k: Tick
    id: Id

    __post_init__ = _check_own_id  # type: ignore[misc]  # (a plain function is a method)
