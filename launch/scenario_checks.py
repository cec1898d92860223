"""The rules between a scenario's fields (each value's own bounds are its type's).

One small function per concern, run in order by :func:`check`; each raises
:class:`~zfleet.launch.scenario_errors.Bad` naming the field and the value. The per-vehicle
rules run vehicle by vehicle (:data:`VEHICLE_CHECKS`), so the first vehicle at fault is the one
named. ``tests/test_scenario_checks.py`` makes every rule fire.
"""

from __future__ import annotations

import re
from collections.abc import Callable

import msgspec

from zfleet.middleware.dds import gate
from zfleet.middleware.dds.limits import MAX_PAYLOAD_BYTES
from zfleet.middleware.fleet.faults import check_fault
from zfleet.middleware.fleet.keys import check_name
from zfleet.middleware.fleet.messages import ScenarioSummary
from zfleet.middleware.fleet.topics import PROFILES, TOPIC_DEFAULTS
from zfleet.middleware.models.vehicles import MODEL_KINDS

from .scenario_errors import Bad
from .scenario_schema import MAX_TICKS, Scenario, Vehicle, model_of, to_toml

_RUN_NAME = re.compile(r"(?!.*\.\.)[A-Za-z0-9_][A-Za-z0-9_.-]*").fullmatch


def _named(path: gate.Path, value: str, what: str) -> None:
    try:
        check_name(value, what)
    except ValueError as exc:
        raise Bad(path, str(exc)) from None


def leader_ids(sc: Scenario) -> list[str]:
    """Ids of the scenario's leaders, in declaration order."""
    return [v.id for v in sc.vehicles if v.role == "leader"]


def check_names(sc: Scenario) -> None:
    """The fleet names a key chunk, the scenario its run folder."""
    _named(("fleet",), sc.fleet, "fleet")
    if not _RUN_NAME(sc.name):
        raise Bad(
            ("name",),
            f"names the run folder: A-Z a-z 0-9 _ . - only, not starting "
            f"with '.', no '..', got {gate.show(sc.name)}",
        )


def check_clock(sc: Scenario) -> None:
    """The physics step fits in a tick; the run has at most :data:`MAX_TICKS` ticks."""
    if sc.clock.physics_dt > sc.clock.dt:
        raise Bad(
            ("clock", "physics_dt"), f"{sc.clock.physics_dt!r} exceeds clock.dt {sc.clock.dt!r}"
        )
    ticks = sc.duration / sc.clock.dt
    if ticks > MAX_TICKS:
        raise Bad(
            ("duration",),
            f"{sc.duration!r} s at clock.dt {sc.clock.dt!r} s is "
            f"{ticks:.3g} ticks, over the {MAX_TICKS:.3g} a run may have",
        )


def check_has_leader(sc: Scenario) -> None:
    if not leader_ids(sc):
        raise Bad(("vehicles",), "needs at least one vehicle with role = 'leader', got none")


# -- per vehicle: (scenario, index, vehicle, leader ids, ids seen before it) ------------------
VehicleCheck = Callable[[Scenario, int, Vehicle, list[str], set[str]], None]


def check_vehicle_id(sc: Scenario, i: int, v: Vehicle, leaders: list[str], seen: set[str]) -> None:
    """An id is a key chunk and unique."""
    _named(("vehicles", i, "id"), v.id, "id")
    if v.id in seen:
        raise Bad(("vehicles", i, "id"), f"duplicate id {v.id!r}")


def check_vehicle_model(
    sc: Scenario, i: int, v: Vehicle, leaders: list[str], seen: set[str]
) -> None:
    """The vehicle's model (its own, else the scenario's for its kind) exists for its kind."""
    model = model_of(sc, v)
    known = [name for name, kinds in MODEL_KINDS.items() if v.kind in kinds]
    if model not in known:
        path = ("vehicles", i, "model") if v.model else ("models", v.kind)
        raise Bad(path, f"{gate.show(model)} is not a {v.kind} model ({known})")


def check_vehicle_leaders(
    sc: Scenario, i: int, v: Vehicle, leaders: list[str], seen: set[str]
) -> None:
    """A formation follower names a leader; a containment follower's weights are convex over
    leaders; a backup leader is a leader."""
    at = ("vehicles", i)
    if v.role == "follower" and sc.task == "formation":
        if v.leader is None:
            raise Bad(
                (*at, "leader"),
                f"a formation follower must name its leader (task = {sc.task!r}), got none",
            )
        if v.leader not in leaders:
            raise Bad((*at, "leader"), f"{v.leader!r} is not a leader ({leaders})")
    if v.role == "follower" and v.weights is not None:
        unknown = sorted(set(v.weights) - set(leaders))
        if unknown:
            raise Bad((*at, "weights"), f"unknown leaders {unknown}")
        w = list(v.weights.values())
        if abs(sum(w) - 1.0) > 1e-6:
            raise Bad((*at, "weights"), f"must sum to 1, got {gate.show(w)} (sum {sum(w)!r})")
    if v.backup_leader is not None and v.backup_leader not in leaders:
        raise Bad((*at, "backup_leader"), f"{v.backup_leader!r} is not a leader ({leaders})")


def check_vehicle_external(
    sc: Scenario, i: int, v: Vehicle, leaders: list[str], seen: set[str]
) -> None:
    """Only a leader is driven from outside the fleet."""
    if v.external and v.role != "leader":
        raise Bad(
            ("vehicles", i, "external"),
            f"only a leader can be driven from outside, got role {v.role!r}",
        )


VEHICLE_CHECKS: tuple[VehicleCheck, ...] = (
    check_vehicle_id,
    check_vehicle_model,
    check_vehicle_leaders,
    check_vehicle_external,
)


def check_vehicles(sc: Scenario) -> None:
    """:data:`VEHICLE_CHECKS` on each vehicle in turn."""
    leaders = leader_ids(sc)
    seen: set[str] = set()
    for i, v in enumerate(sc.vehicles):
        for rule in VEHICLE_CHECKS:
            rule(sc, i, v, leaders, seen)
        seen.add(v.id)


def check_qos(sc: Scenario) -> None:
    """``[qos]`` maps known topics to known profiles."""
    for topic, name in sc.qos.items():
        if topic not in TOPIC_DEFAULTS:
            raise Bad(
                ("qos", topic),
                f"unknown topic {gate.show(topic)}; topics: {', '.join(TOPIC_DEFAULTS)}",
            )
        if name not in PROFILES:
            raise Bad(
                ("qos", topic),
                f"unknown profile {gate.show(name)}; profiles: {', '.join(PROFILES)}",
            )


def check_faults(sc: Scenario) -> None:
    """Each fault passes :func:`~zfleet.middleware.fleet.faults.check_fault` and names known nodes;
    a partition cuts agents off, not the world."""
    nodes = {v.id for v in sc.vehicles} | {"world"}
    for j, f in enumerate(sc.faults):
        problem = check_fault(f)
        if problem:
            name, _, text = problem.partition(": ")
            raise Bad(("faults", j, name), text)
        unknown = sorted(set(f.agents) - nodes)
        if unknown:
            raise Bad(("faults", j, "agents"), f"unknown nodes {unknown} (known: {sorted(nodes)})")
        if f.kind == "partition" and "world" in f.agents:
            raise Bad(
                ("faults", j, "agents"),
                f"partition the agents, not the world, got {gate.show(list(f.agents))}",
            )


def check_obstacles(sc: Scenario) -> None:
    """A sphere has no vertical limits; a cylinder's top is above its bottom."""
    for j, o in enumerate(sc.obstacles):
        if o.shape == "sphere":
            for name in ("z_min", "z_max"):
                if getattr(o, name) is not None:
                    raise Bad(
                        ("obstacles", j, name),
                        f"a sphere has no vertical limits, got {getattr(o, name)}",
                    )
        elif o.z_min is not None and o.z_max is not None and not o.z_min < o.z_max:
            raise Bad(
                ("obstacles", j, "z_max"),
                f"must be > z_min (NED, z_max is the bottom), got z_min = {o.z_min}, "
                f"z_max = {o.z_max}",
            )


def check_payload(sc: Scenario) -> None:
    """The world publishes the resolved scenario (a ScenarioSummary): it must fit the payload
    cap, or the fleet's late joiners would drop it undecoded."""
    # Its TOML is a few times the scenario's msgpack size; the exact (4 ms) check only when it
    # could come near the cap.
    size = len(msgspec.msgpack.encode(sc))
    if size * 8 > MAX_PAYLOAD_BYTES:
        size = len(
            msgspec.msgpack.encode(
                ScenarioSummary(
                    name=sc.name,
                    task=sc.task,
                    toml=to_toml(sc),
                    vehicles=tuple((v.id, v.kind, v.role) for v in sc.vehicles),
                )
            )
        )
    if size > MAX_PAYLOAD_BYTES:
        raise Bad(
            ("vehicles",),
            f"the resolved scenario is {size} bytes on the wire, over "
            f"the {MAX_PAYLOAD_BYTES}-byte payload cap "
            f"({len(sc.vehicles)} vehicles)",
        )


CHECKS: tuple[Callable[[Scenario], None], ...] = (
    check_names,
    check_clock,
    check_has_leader,
    check_vehicles,
    check_qos,
    check_faults,
    check_obstacles,
    check_payload,
)


def check(sc: Scenario) -> None:
    """Every rule of :data:`CHECKS`, in order; the first one broken raises :class:`Bad`."""
    for rule in CHECKS:
        rule(sc)
