"""Scenario files: TOML decoded by msgspec into typed Structs, validated at the edge.

A bad file raises :class:`ScenarioError` whose message names the file, the field path and the
problem (the CLI prints it and exits with code 2). A scenario may ``extends`` a built-in one:
tables merge recursively, arrays and values replace. ``--set dotted.path=value`` overrides any
field; list items of ``vehicles`` can be addressed by index or by id (``vehicles.auv1.tau``).
"""

from __future__ import annotations

import re
import tomllib
from importlib import resources
from pathlib import Path
from typing import Any, Literal

import msgspec

from zfleet.agents.spec import AgentSpec, ControllerSpec, FlockingGains, PathSpec
from zfleet.middleware.faults import Fault, check_fault
from zfleet.middleware.keys import check_name
from zfleet.middleware.messages import Obstacle, Vec3, VehicleKind
from zfleet.world.spec import EnvironmentSpec, MetricsSpec, WorldSpec, WorldVehicle


class ScenarioError(ValueError):
    """A scenario problem, already phrased as 'FILE: field PATH: problem'."""


class _Strict(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    pass


class Clock(_Strict, frozen=True, kw_only=True):
    mode: Literal["lockstep", "realtime"] = "lockstep"
    dt: float = 0.01
    physics_dt: float = 0.002
    step_timeout: float = 10.0
    start_timeout: float = 30.0


class Vehicle(_Strict, frozen=True, kw_only=True):
    """One vehicle. Formation followers name their ``leader``; containment followers give
    ``weights`` over the leaders (a convex combination; default equal weights)."""

    id: str
    kind: VehicleKind
    role: Literal["leader", "follower"]
    model: str | None = None
    start: Vec3
    tau: float = 0.1
    offset: Vec3 = (0.0, 0.0, 0.0)
    leader: str | None = None
    backup_leader: str | None = None
    weights: dict[str, float] | None = None
    controller: ControllerSpec | None = None


class Supervision(_Strict, frozen=True, kw_only=True):
    """What the launcher does when an agent process dies.

    ``restart``: never | on-failure (non-zero exit or killed) | always; restarts wait
    ``backoff`` * 2^n seconds, at most ``max_restarts`` per agent. ``uncontrolled``: the input
    the world applies to a vehicle whose agent is not alive.
    """

    restart: Literal["never", "on-failure", "always"] = "never"
    max_restarts: int = 3
    backoff: float = 1.0
    uncontrolled: Literal["zero", "hold", "hover"] = "zero"


class Scenario(_Strict, frozen=True, kw_only=True):
    name: str
    description: str = ""
    task: Literal["formation", "containment"]
    fleet: str = "default"
    duration: float = 60.0
    seed: int = 0
    uav_altitude: float = 10.0
    auv_depth: float = 5.0
    clock: Clock = Clock()
    path: PathSpec
    flocking: FlockingGains = FlockingGains()
    controller: ControllerSpec = ControllerSpec()
    vehicles: tuple[Vehicle, ...]
    obstacles: tuple[Obstacle, ...] = ()
    environment: EnvironmentSpec = EnvironmentSpec()
    metrics: MetricsSpec = MetricsSpec()
    max_accel: dict[str, float] = msgspec.field(default_factory=lambda: {"uav": 3.0, "auv": 1.0})
    # vehicle model per kind, unless a vehicle names its own: "point" is the placeholder
    models: dict[str, str] = msgspec.field(
        default_factory=lambda: {"uav": "quadrotor", "auv": "mares"})
    neighbour_timeout: float = 2.0
    faults: tuple[Fault, ...] = ()
    supervision: Supervision = Supervision()


# ---------------------------------------------------------------------------------------------
def builtin_names() -> list[str]:
    """Names of the built-in scenarios (the paper's six cases)."""
    files = resources.files("zfleet.launch.scenarios").iterdir()
    return sorted(f.name[:-5] for f in files if f.name.endswith(".toml"))


def _builtin_text(name: str) -> str:
    return resources.files("zfleet.launch.scenarios").joinpath(f"{name}.toml").read_text()


def _deep_merge(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for key, value in over.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = _deep_merge(out[key], value)
        else:
            out[key] = value
    return out


def _parse_value(text: str) -> Any:
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def apply_set(raw: dict[str, Any], assignment: str, source: str = "--set") -> None:
    """Apply one ``dotted.path=value`` override to a raw scenario dict, in place."""
    if "=" not in assignment:
        raise ScenarioError(f"{source}: {assignment!r} is not of the form dotted.path=value")
    path, text = assignment.split("=", 1)
    parts = [p for p in path.strip().split(".") if p]
    if not parts:
        raise ScenarioError(f"{source}: empty field path in {assignment!r}")
    node: Any = raw
    for depth, part in enumerate(parts):
        last = depth == len(parts) - 1
        where = ".".join(parts[: depth + 1])
        if isinstance(node, list):
            idx = _list_index(node, part)
            if idx is None:
                raise ScenarioError(f"{source}: field {where!r}: no item {part!r}")
            if last:
                node[idx] = _parse_value(text)
            node = node[idx]
        elif isinstance(node, dict):
            if last:
                node[part] = _parse_value(text)
            else:
                node = node.setdefault(part, {})
        else:
            raise ScenarioError(f"{source}: field {where!r}: cannot descend into a value")


def _list_index(items: list[Any], part: str) -> int | None:
    if re.fullmatch(r"-?\d+", part):
        i = int(part)
        return i if -len(items) <= i < len(items) else None
    for i, item in enumerate(items):
        if isinstance(item, dict) and item.get("id") == part:
            return i
    return None


def load_raw(source: str) -> tuple[dict[str, Any], str]:
    """The raw dict of a built-in name or a TOML file (``extends`` resolved), and its label."""
    path = Path(source)
    if source in builtin_names() and not path.is_file():
        label, text = f"<builtin {source}>", _builtin_text(source)
    else:
        if not path.is_file():
            known = ", ".join(builtin_names())
            raise ScenarioError(f"{source}: no such file or built-in scenario (built-ins: {known})")
        label = str(path)
        try:
            text = path.read_text()
        except (OSError, UnicodeDecodeError) as exc:
            raise ScenarioError(f"{label}: cannot read: {exc}") from None
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{label}: TOML syntax: {exc}") from None
    base = raw.pop("extends", None)
    if base is not None:
        if not isinstance(base, str) or base not in builtin_names():
            raise ScenarioError(f"{label}: field 'extends': {base!r} is not a built-in scenario")
        parent, _ = load_raw(base)
        raw = _deep_merge(parent, raw)
    return raw, label


def _field_path(path: str, raw: dict[str, Any]) -> str:
    """'$.vehicles[2].start' -> 'vehicles[2] (auv2).start'."""
    p = path.removeprefix("$").lstrip(".")

    def name(m: re.Match[str]) -> str:
        i = int(m.group(1))
        items = raw.get("vehicles", [])
        if 0 <= i < len(items) and isinstance(items[i], dict) and "id" in items[i]:
            return f"vehicles[{i}] ({items[i]['id']})"
        return m.group(0)

    return re.sub(r"vehicles\[(\d+)\]", name, p)


def decode(raw: dict[str, Any], label: str) -> Scenario:
    """Typed, validated scenario from a raw dict; ScenarioError names the field at fault."""
    try:
        sc = msgspec.convert(raw, Scenario, strict=False)
    except msgspec.ValidationError as exc:
        msg = str(exc)
        m = re.search(r" - at `([^`]*)`$", msg)
        if m:
            field = _field_path(m.group(1), raw)
            problem = msg[: m.start()]
            raise ScenarioError(f"{label}: field {field!r}: {problem}") from None
        raise ScenarioError(f"{label}: {msg}") from None
    _check(sc, label)
    return sc


def _check(sc: Scenario, label: str) -> None:
    def bad(field: str, problem: str) -> ScenarioError:
        return ScenarioError(f"{label}: field {field!r}: {problem}")

    try:
        check_name(sc.fleet, "fleet")
    except ValueError as exc:
        raise bad("fleet", str(exc)) from None
    for field, value in (("duration", sc.duration), ("clock.dt", sc.clock.dt),
                         ("clock.physics_dt", sc.clock.physics_dt),
                         ("clock.step_timeout", sc.clock.step_timeout),
                         ("path.speed", sc.path.speed)):
        if not value > 0 or value != value or value == float("inf"):
            raise bad(field, f"must be a positive finite number, got {value!r}")
    if sc.clock.physics_dt > sc.clock.dt:
        raise bad("clock.physics_dt", f"{sc.clock.physics_dt} exceeds clock.dt {sc.clock.dt}")
    if not sc.path.waypoints:
        raise bad("path.waypoints", "needs at least one point")
    ids = [v.id for v in sc.vehicles]
    leaders = [v.id for v in sc.vehicles if v.role == "leader"]
    if not leaders:
        raise bad("vehicles", "needs at least one vehicle with role = 'leader'")
    for i, v in enumerate(sc.vehicles):
        where = f"vehicles[{i}] ({v.id})"
        try:
            check_name(v.id, "id")
        except ValueError as exc:
            raise bad(f"vehicles[{i}].id", str(exc)) from None
        if ids.count(v.id) > 1:
            raise bad(f"{where}.id", f"duplicate id {v.id!r}")
        model = model_of(sc, v)
        if model not in KNOWN_MODELS[v.kind]:
            field = f"{where}.model" if v.model else f"models.{v.kind}"
            known = list(KNOWN_MODELS[v.kind])
            raise bad(field, f"{model!r} is not a {v.kind} model ({known})")
        if not 0 <= v.tau < 5:
            raise bad(f"{where}.tau", f"must be in [0, 5) s, got {v.tau}")
        if v.role == "follower" and sc.task == "formation":
            if v.leader is None:
                raise bad(f"{where}.leader", "a formation follower must name its leader")
            if v.leader not in leaders:
                raise bad(f"{where}.leader", f"{v.leader!r} is not a leader ({leaders})")
        if v.role == "follower" and v.weights is not None:
            unknown = sorted(set(v.weights) - set(leaders))
            if unknown:
                raise bad(f"{where}.weights", f"unknown leaders {unknown}")
            w = list(v.weights.values())
            if any(x < 0 for x in w) or abs(sum(w) - 1.0) > 1e-6:
                raise bad(f"{where}.weights", f"must be >= 0 and sum to 1, got {w}")
    nodes = set(ids) | {"world"}
    for j, f in enumerate(sc.faults):
        problem = check_fault(f)
        if problem:
            name, _, text = problem.partition(": ")
            raise bad(f"faults[{j}].{name}", text)
        unknown = sorted(set(f.agents) - nodes)
        if unknown:
            raise bad(f"faults[{j}].agents", f"unknown nodes {unknown} (known: {sorted(nodes)})")
        if f.kind == "partition" and "world" in f.agents:
            raise bad(f"faults[{j}].agents", "partition the agents, not the world")
    for i, v in enumerate(sc.vehicles):
        if v.backup_leader is not None and v.backup_leader not in leaders:
            raise bad(f"vehicles[{i}] ({v.id}).backup_leader",
                      f"{v.backup_leader!r} is not a leader ({leaders})")
    for j, o in enumerate(sc.obstacles):
        if not o.radius > 0:
            raise bad(f"obstacles[{j}].radius", f"must be > 0, got {o.radius}")
    for j, axis in enumerate(sc.metrics.axes):
        if axis not in (0, 1, 2):
            raise bad(f"metrics.axes[{j}]", f"must be 0, 1 or 2, got {axis}")


def load(source: str, sets: list[str] | tuple[str, ...] = ()) -> Scenario:
    """Load a built-in name or a TOML file, apply ``--set`` overrides, decode and validate."""
    raw, label = load_raw(source)
    for s in sets:
        apply_set(raw, s)
    return decode(raw, label)


def to_toml(sc: Scenario) -> str:
    """The resolved scenario as TOML (what a run folder's scenario.toml holds)."""
    data = msgspec.to_builtins(sc)
    return msgspec.toml.encode(_drop_none(data)).decode()


def _drop_none(obj: Any) -> Any:
    if isinstance(obj, dict):
        return {k: _drop_none(v) for k, v in obj.items() if v is not None}
    if isinstance(obj, list | tuple):
        return [_drop_none(v) for v in obj]
    return obj


# ---------------------------------------------------------------------------------------------
KNOWN_MODELS = {"uav": ("quadrotor", "point"), "auv": ("mares", "point")}


def model_of(sc: Scenario, v: Vehicle) -> str:
    """The vehicle's model name: its own, else the scenario's default for its kind."""
    return v.model or sc.models.get(v.kind, "point")


def _leader_weights(sc: Scenario, v: Vehicle) -> tuple[tuple[str, ...], tuple[float, ...]]:
    if v.role != "follower":
        return (), ()
    if sc.task == "formation":
        return (v.leader or "",), (1.0,)
    leaders = tuple(x.id for x in sc.vehicles if x.role == "leader")
    if v.weights:
        names = tuple(v.weights)
        return names, tuple(v.weights[n] for n in names)
    return leaders, (1.0 / len(leaders),) * len(leaders)


def world_spec(sc: Scenario) -> WorldSpec:
    """What the world server needs."""
    vehicles = []
    for v in sc.vehicles:
        leaders, weights = _leader_weights(sc, v)
        vehicles.append(WorldVehicle(id=v.id, kind=v.kind, role=v.role, model=model_of(sc, v),
                                     start=v.start, tau=v.tau, leaders=leaders, weights=weights,
                                     offset=v.offset))
    return WorldSpec(
        name=sc.name, task=sc.task, fleet=sc.fleet, mode=sc.clock.mode, dt=sc.clock.dt,
        physics_dt=sc.clock.physics_dt, duration=sc.duration,
        step_timeout=sc.clock.step_timeout, start_timeout=sc.clock.start_timeout, seed=sc.seed,
        vehicles=tuple(vehicles), obstacles=sc.obstacles, environment=sc.environment,
        metrics=sc.metrics, max_accel=sc.max_accel, scenario_toml=to_toml(sc),
        faults=sc.faults, uncontrolled=sc.supervision.uncontrolled,
    )


def neighbours_of(sc: Scenario, vid: str) -> tuple[str, ...]:
    """The agent's neighbours in the formation / containment graph.

    Leaders see the other leaders; followers see their leader(s) and the other followers.
    """
    me = next(v for v in sc.vehicles if v.id == vid)
    if me.role == "leader":
        return tuple(v.id for v in sc.vehicles if v.role == "leader" and v.id != vid)
    leaders, _ = _leader_weights(sc, me)
    followers = tuple(v.id for v in sc.vehicles if v.role == "follower" and v.id != vid)
    return leaders + followers


def agent_spec(sc: Scenario, vid: str) -> AgentSpec:
    """What the agent ``vid`` needs; ScenarioError if there is no such vehicle."""
    ids = [v.id for v in sc.vehicles]
    if vid not in ids:
        raise ScenarioError(f"{sc.name}: no vehicle with id {vid!r} (ids: {', '.join(ids)})")
    v = next(x for x in sc.vehicles if x.id == vid)
    leaders, weights = _leader_weights(sc, v)
    cruise = -sc.uav_altitude if v.kind == "uav" else sc.auv_depth
    return AgentSpec(
        id=v.id, kind=v.kind, role=v.role, model=model_of(sc, v), fleet=sc.fleet,
        mode=sc.clock.mode, dt=sc.clock.dt, tau=v.tau, cruise_z=cruise,
        neighbours=neighbours_of(sc, vid),
        leaders=leaders, weights=weights, offset=v.offset,
        path=sc.path if v.role == "leader" else None, flocking=sc.flocking,
        controller=v.controller or sc.controller, neighbour_timeout=sc.neighbour_timeout,
        backup_leader=v.backup_leader, seed=sc.seed, faults=sc.faults,
    )
