"""Scenario files: TOML decoded by msgspec into typed Structs, validated at the edge.

A bad file raises :class:`ScenarioError` whose one-line message names the file (or the
``--set`` override at fault), the field path, the problem and the value (the CLI prints it and
exits with code 2). Values are bounded by their types (``middleware/units.py``: finite,
physically bounded numbers, bounded lengths and counts); the rules between fields are code
(:func:`_check`). Tables deep-merge: an ``extends`` file over its built-in parent, the schema's
defaults under both (``models = {auv = "point"}`` keeps the UAV's model), a vehicle's
``controller`` table over the scenario's, and ``--set dotted.path=value`` over the result;
arrays and values replace. List items of ``vehicles`` can be addressed by index or by id
(``vehicles.auv1.tau``).
"""

from __future__ import annotations

import functools
import math
import re
import tomllib
from collections.abc import Callable, Sequence
from importlib import resources
from pathlib import Path
from typing import Annotated, Any, Literal

import msgspec
import numpy as np

from zfleet.agents.spec import AgentSpec, ControllerSpec, FlockingGains, PathSpec
from zfleet.middleware import gate
from zfleet.middleware.faults import Fault, check_fault
from zfleet.middleware.keys import check_name
from zfleet.middleware.messages import (
    MAX_OBSTACLES,
    MAX_PAYLOAD_BYTES,
    MAX_VEHICLES,
    Obstacle,
    ScenarioSummary,
    VehicleKind,
)
from zfleet.middleware.qos import PROFILES, TOPIC_DEFAULTS
from zfleet.middleware.units import (
    DAY_S,
    HOUR_S,
    ControlPeriod,
    Delay,
    Fraction,
    Id,
    Meters,
    PhysicsStep,
    PositiveAccel,
    PositiveSeconds,
    Seed,
    ShortText,
    Text,
    Timeout,
)
from zfleet.world.spec import EnvironmentSpec, MetricsSpec, WorldSpec, WorldVehicle

Point3 = tuple[Meters, Meters, Meters]
# A scenario name names its run folder (runs/<name>-<stamp>): 1-64 characters here, which
# ones in _check (no "/", no "..", no leading "."; a readable message, not a regex)
RunName = Annotated[str, msgspec.Meta(min_length=1, max_length=64)]
_RUN_NAME = re.compile(r"(?!.*\.\.)[A-Za-z0-9_][A-Za-z0-9_.-]*").fullmatch
MAX_TICKS = int(DAY_S * 100)  # duration / dt: a day at the paper's 100 Hz
MAX_DEPTH = 8  # tables / arrays in a scenario nest 4 deep (faults[0].links[0]); 8 is plenty
MAX_FAULTS = 1024
SWARM_MAX = MAX_VEHICLES - 4  # followers of a generated swarm (plus its 4 leaders)


class ScenarioError(ValueError):
    """A scenario problem, already phrased as 'FILE: field PATH: problem'."""


class _Strict(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    pass


class Clock(_Strict, frozen=True, kw_only=True):
    mode: Literal["lockstep", "realtime"] = "lockstep"
    dt: ControlPeriod = 0.01
    physics_dt: PhysicsStep = 0.002
    step_timeout: Timeout = 10.0
    # separate processes cannot start in less than a second
    start_timeout: Annotated[float, msgspec.Meta(ge=1.0, le=HOUR_S)] = 30.0
    # integrate tick k while the agents compute it (possible when every tau >= dt; same numbers)
    overlap: bool = True


class Vehicle(_Strict, frozen=True, kw_only=True):
    """One vehicle. Formation followers name their ``leader``; containment followers give
    ``weights`` over the leaders (a convex combination; default equal weights)."""

    id: Id
    kind: VehicleKind
    role: Literal["leader", "follower"]
    model: ShortText | None = None
    start: Point3
    tau: Delay = 0.1
    offset: Point3 = (0.0, 0.0, 0.0)
    leader: Id | None = None
    backup_leader: Id | None = None
    # a leader driven from outside the fleet (a ROS 2 cmd_vel through `zfleet bridge dds`)
    # instead of the scenario's path (docs/INTEROP.md)
    external: bool = False
    weights: Annotated[dict[Id, Fraction], msgspec.Meta(max_length=MAX_VEHICLES)] | None = None
    # merged over the scenario's [controller] table before decoding: give only what differs
    controller: ControllerSpec | None = None


class Supervision(_Strict, frozen=True, kw_only=True):
    """What the launcher does when an agent process dies.

    ``restart``: never | on-failure (non-zero exit or killed) | always; restarts wait
    ``backoff`` * 2^n seconds, at most ``max_restarts`` per agent. ``uncontrolled``: the input
    the world applies to a vehicle whose agent is not alive.
    """

    restart: Literal["never", "on-failure", "always"] = "never"
    max_restarts: Annotated[int, msgspec.Meta(ge=0, le=1000)] = 3
    backoff: Annotated[float, msgspec.Meta(ge=0.0, le=HOUR_S)] = 1.0
    uncontrolled: Literal["zero", "hold", "hover"] = "zero"


class Graph(_Strict, frozen=True, kw_only=True):
    """Which followers a follower listens to (its leaders it always hears).

    ``follower_neighbours``: ``all`` (every other follower: N^2 messages, the paper's cases),
    ``ring`` (the previous and next follower in declaration order, cyclic) or ``k_nearest``
    (the ``k`` nearest followers by start position, made symmetric: i hears j if either is
    among the other's k nearest). Fixed at start from the scenario, so runs stay deterministic.
    """

    follower_neighbours: Literal["all", "ring", "k_nearest"] = "all"
    k: Annotated[int, msgspec.Meta(ge=1, le=MAX_VEHICLES)] = 4


class Swarm(_Strict, frozen=True, kw_only=True):
    """An N-follower containment fleet generated by the loader (``[swarm]``, then removed).

    ``followers`` AUVs on a grid ``spacing`` m apart, at the bilinear (convex) weights of their
    grid point over four UAV leaders in a square whose half side is the grid's half extent plus
    ``margin``; ids ``uav1..uav4`` and ``auv1..auvN``. Generated before validation, so the
    vehicles are checked (and can be addressed by ``--set vehicles.auv7.tau=...``) like
    hand-written ones.
    """

    followers: Annotated[int, msgspec.Meta(ge=1, le=SWARM_MAX)] = 20
    spacing: Annotated[float, msgspec.Meta(gt=0.0, lt=1e4)] = 3.0
    margin: Annotated[float, msgspec.Meta(ge=0.0, lt=1e4)] = 4.0


class Scenario(_Strict, frozen=True, kw_only=True):
    name: RunName
    description: Text = ""
    task: Literal["formation", "containment"]
    fleet: Id = "default"
    duration: PositiveSeconds = 60.0
    seed: Seed = 0
    uav_altitude: Meters = 10.0
    auv_depth: Meters = 5.0
    clock: Clock = Clock()
    path: PathSpec
    flocking: FlockingGains = FlockingGains()
    controller: ControllerSpec = ControllerSpec()
    vehicles: Annotated[tuple[Vehicle, ...], msgspec.Meta(min_length=1, max_length=MAX_VEHICLES)]
    # the Obstacles message's cap (messages.MAX_OBSTACLES): what validates fits the wire
    obstacles: Annotated[tuple[Obstacle, ...], msgspec.Meta(max_length=MAX_OBSTACLES)] = ()
    environment: EnvironmentSpec = EnvironmentSpec()
    metrics: MetricsSpec = MetricsSpec()
    max_accel: dict[VehicleKind, PositiveAccel] = msgspec.field(
        default_factory=lambda: {"uav": 3.0, "auv": 1.0})
    # vehicle model per kind, unless a vehicle names its own: "point" is the placeholder
    models: dict[VehicleKind, ShortText] = msgspec.field(
        default_factory=lambda: {"uav": "quadrotor", "auv": "mares"})
    neighbour_timeout: Timeout = 2.0
    faults: Annotated[tuple[Fault, ...], msgspec.Meta(max_length=MAX_FAULTS)] = ()
    supervision: Supervision = Supervision()
    # QoS profile per topic (state, cmd, clock, diag, shared, obstacles, scenario, status,
    # metrics), by name (table6, control, latched, sensor_data, default, leader)
    qos: Annotated[dict[ShortText, ShortText], msgspec.Meta(max_length=64)] = {}
    graph: Graph = Graph()


# ---------------------------------------------------------------------------------------------
def builtin_names() -> list[str]:
    """Names of the built-in scenarios (the paper's six cases)."""
    files = resources.files("zfleet.launch.scenarios").iterdir()
    return sorted(f.name[:-5] for f in files if f.name.endswith(".toml"))


def _builtin_text(name: str) -> str:
    return resources.files("zfleet.launch.scenarios").joinpath(f"{name}.toml").read_text()


def _deep_merge(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    """``over`` on top of ``base``: tables merge key by key, arrays and values replace."""
    out = dict(base)
    for key, value in over.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = _deep_merge(out[key], value)
        else:
            out[key] = value
    return out


def _parse_value(text: str) -> Any:
    """A ``--set`` value: TOML (``0.2``, ``"l1"``, ``[1, 2]``, ``{a = 1}``), else the bare
    string (``--set models.auv=point``)."""
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text
    except RecursionError:
        raise ScenarioError(f"--set {_short(text)}: value nested too deep") from None


def _short(text: str) -> str:
    return text if len(text) <= 80 else f"{text[:60]}... ({len(text)} characters)"


def apply_set(raw: dict[str, Any], assignment: str, label: str | None = None) -> gate.Path:
    """Apply one ``dotted.path=value`` override to a raw scenario dict, in place.

    Only the addressed value changes: a missing table on the way is created, an existing one
    is descended into (the schema's defaults fill the rest at decode). Returns the field path
    it set, list items resolved to indices (``("vehicles", 2, "tau")``), so an error at that
    field can name the override: ``label`` (default ``--set ASSIGNMENT``; a CLI flag such as
    ``--duration 5`` passes its own).
    """
    label = label or f"--set {_short(assignment)}"
    if "=" not in assignment:
        raise ScenarioError(f"{label}: not of the form dotted.path=value")
    path, text = assignment.split("=", 1)
    parts = [p.strip() for p in path.strip().split(".")]
    if not parts or not all(parts):
        raise ScenarioError(f"{label}: empty field name in {path.strip()!r}")
    node: Any = raw
    resolved: list[str | int] = []
    for depth, part in enumerate(parts):
        last = depth == len(parts) - 1
        where = gate.format_path((*resolved, part))
        if isinstance(node, list):
            idx = _list_index(node, part)
            if idx is None:
                raise ScenarioError(f"{label}: field {where!r}: no item {part!r}")
            resolved.append(idx % len(node))
            if last:
                node[idx] = _parse_value(text)
            node = node[idx]
        elif isinstance(node, dict):
            resolved.append(part)
            if last:
                node[part] = _parse_value(text)
            else:
                node = node.setdefault(part, {})
        else:
            raise ScenarioError(f"{label}: field {where!r}: cannot descend into a value")
    return tuple(resolved)


def _list_index(items: list[Any], part: str) -> int | None:
    if re.fullmatch(r"-?\d+", part):
        i = int(part)
        return i if -len(items) <= i < len(items) else None
    for i, item in enumerate(items):
        if isinstance(item, dict) and item.get("id") == part:
            return i
    return None


def load_raw(source: str) -> tuple[dict[str, Any], str]:
    """The raw dict of a built-in name or a TOML file (``extends`` resolved), and its label.

    ``extends``: the file's tables merge into the built-in's key by key (recursively); a value
    or an array in the file replaces the parent's (``[[vehicles]]`` or ``[[obstacles]]`` in
    the file replace the parent's whole list).
    """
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
    except RecursionError:
        raise ScenarioError(f"{label}: TOML nested too deep to read") from None
    base = raw.pop("extends", None)
    if base is not None:
        if not isinstance(base, str) or base not in builtin_names():
            raise ScenarioError(f"{label}: field 'extends': {gate.show(base)} is not a "
                                f"built-in scenario ({', '.join(builtin_names())})")
        parent, _ = load_raw(base)
        raw = _deep_merge(parent, raw)
    return raw, label


def _field_path(path: gate.Path, raw: dict[str, Any]) -> str:
    """``("vehicles", 2, "start")`` -> ``vehicles[2] (auv2).start``."""
    text = gate.format_path(path)
    if len(path) >= 2 and path[0] == "vehicles" and isinstance(path[1], int):
        items = raw.get("vehicles", [])
        i = path[1]
        if 0 <= i < len(items) and isinstance(items[i], dict) and isinstance(
                items[i].get("id"), str) and len(items[i]["id"]) <= 64:
            head = f"vehicles[{i}]"
            text = f"{head} ({items[i]['id']}){text[len(head):]}"
    return text


class _Bad(Exception):
    """A problem at a field path (turned into a ScenarioError with the right label)."""

    def __init__(self, path: gate.Path, problem: str) -> None:
        super().__init__(problem)
        self.path, self.problem = path, problem


@functools.cache
def _dict_defaults() -> tuple[tuple[str, Callable[[], Any]], ...]:
    return tuple((f.name, f.default_factory) for f in msgspec.structs.fields(Scenario)
                 if f.default_factory is not msgspec.NODEFAULT
                 and isinstance(f.default_factory(), dict))


def _schema_defaults() -> dict[str, Any]:
    """The Scenario's table-valued (dict) defaults, raw (fresh copies): merged under every
    scenario so that giving one key of ``models`` / ``max_accel`` keeps the others."""
    return {name: factory() for name, factory in _dict_defaults()}


def resolve_tables(raw: dict[str, Any]) -> dict[str, Any]:
    """The raw scenario with the schema's table defaults under it and each vehicle's
    ``controller`` table merged over the scenario's (a new dict; ``raw`` is not changed)."""
    out = _deep_merge(_schema_defaults(), raw)
    vehicles = out.get("vehicles")
    scenario_ctl = out.get("controller", {})
    if isinstance(vehicles, list) and isinstance(scenario_ctl, dict):
        merged = []
        for v in vehicles:
            if isinstance(v, dict) and isinstance(v.get("controller"), dict):
                v = {**v, "controller": _deep_merge(scenario_ctl, v["controller"])}
            merged.append(v)
        out["vehicles"] = merged
    return out


def decode(raw: dict[str, Any], label: str,
           overrides: list[tuple[gate.Path, str]] | tuple[()] = ()) -> Scenario:
    """Typed, validated scenario from a raw dict; ScenarioError names the field at fault and
    its value, and the source: ``label`` (the file), or the ``--set`` override (of
    ``overrides``: (field path, assignment) pairs) that set that field."""
    full = resolve_tables(raw)
    try:
        deep = gate.too_deep(full, MAX_DEPTH)
        if deep is not None:
            raise _Bad(deep[:-1], f"nested more than {MAX_DEPTH} levels deep, got "
                                  f"{gate.show(gate.lookup(full, deep[:-1]))}")
        try:
            sc = msgspec.convert(full, Scenario, strict=False)
        except msgspec.ValidationError as exc:
            raise _Bad(*gate.explain(exc, full, Scenario)) from None
        except RecursionError:
            raise _Bad((), "nested too deep to decode") from None
        _check(sc)
    except _Bad as bad:
        source = _source_of(bad.path, overrides) or label
        where = f"field {_field_path(bad.path, full)!r}: " if bad.path else ""
        raise ScenarioError(f"{source}: {where}{bad.problem}") from None
    return sc


def _source_of(path: gate.Path, overrides: list[tuple[gate.Path, str]] | tuple[()]
               ) -> str | None:
    """The label of the most specific override on ``path`` (or under it)."""
    best: tuple[int, str] | None = None
    for set_path, assignment in overrides:
        n = min(len(set_path), len(path))
        if n and set_path[:n] == path[:n] and (best is None or len(set_path) >= best[0]):
            best = (len(set_path), assignment)
    return best[1] if best else None


def _check(sc: Scenario) -> None:  # noqa: C901 - to be split
    """The rules between fields (each value's own bounds are its type's)."""
    def bad(path: gate.Path, problem: str) -> _Bad:
        return _Bad(path, problem)

    def named(path: gate.Path, value: str, what: str) -> None:
        try:
            check_name(value, what)
        except ValueError as exc:
            raise bad(path, str(exc)) from None

    named(("fleet",), sc.fleet, "fleet")
    if not _RUN_NAME(sc.name):
        raise bad(("name",), f"names the run folder: A-Z a-z 0-9 _ . - only, not starting "
                             f"with '.', no '..', got {gate.show(sc.name)}")
    if sc.clock.physics_dt > sc.clock.dt:
        raise bad(("clock", "physics_dt"),
                  f"{sc.clock.physics_dt!r} exceeds clock.dt {sc.clock.dt!r}")
    ticks = sc.duration / sc.clock.dt
    if ticks > MAX_TICKS:
        raise bad(("duration",), f"{sc.duration!r} s at clock.dt {sc.clock.dt!r} s is "
                                 f"{ticks:.3g} ticks, over the {MAX_TICKS:.3g} a run may have")
    ids = [v.id for v in sc.vehicles]
    leaders = [v.id for v in sc.vehicles if v.role == "leader"]
    if not leaders:
        raise bad(("vehicles",), "needs at least one vehicle with role = 'leader', got none")
    seen: set[str] = set()
    for i, v in enumerate(sc.vehicles):
        at = ("vehicles", i)
        named((*at, "id"), v.id, "id")
        if v.id in seen:
            raise bad((*at, "id"), f"duplicate id {v.id!r}")
        seen.add(v.id)
        model = model_of(sc, v)
        if model not in KNOWN_MODELS[v.kind]:
            path = (*at, "model") if v.model else ("models", v.kind)
            raise bad(path, f"{gate.show(model)} is not a {v.kind} model "
                            f"({list(KNOWN_MODELS[v.kind])})")
        if v.role == "follower" and sc.task == "formation":
            if v.leader is None:
                raise bad((*at, "leader"), f"a formation follower must name its leader "
                                           f"(task = {sc.task!r}), got none")
            if v.leader not in leaders:
                raise bad((*at, "leader"), f"{v.leader!r} is not a leader ({leaders})")
        if v.role == "follower" and v.weights is not None:
            unknown = sorted(set(v.weights) - set(leaders))
            if unknown:
                raise bad((*at, "weights"), f"unknown leaders {unknown}")
            w = list(v.weights.values())
            if abs(sum(w) - 1.0) > 1e-6:
                raise bad((*at, "weights"), f"must sum to 1, got {gate.show(w)} "
                                            f"(sum {sum(w)!r})")
        if v.backup_leader is not None and v.backup_leader not in leaders:
            raise bad((*at, "backup_leader"),
                      f"{v.backup_leader!r} is not a leader ({leaders})")
        if v.external and v.role != "leader":
            raise bad((*at, "external"), f"only a leader can be driven from outside, "
                                         f"got role {v.role!r}")
    for topic, name in sc.qos.items():
        if topic not in TOPIC_DEFAULTS:
            raise bad(("qos", topic), f"unknown topic {gate.show(topic)}; topics: "
                                      f"{', '.join(TOPIC_DEFAULTS)}")
        if name not in PROFILES:
            raise bad(("qos", topic), f"unknown profile {gate.show(name)}; profiles: "
                                      f"{', '.join(PROFILES)}")
    nodes = set(ids) | {"world"}
    for j, f in enumerate(sc.faults):
        problem = check_fault(f)
        if problem:
            name, _, text = problem.partition(": ")
            raise bad(("faults", j, name), text)
        unknown = sorted(set(f.agents) - nodes)
        if unknown:
            raise bad(("faults", j, "agents"), f"unknown nodes {unknown} (known: "
                                               f"{sorted(nodes)})")
        if f.kind == "partition" and "world" in f.agents:
            raise bad(("faults", j, "agents"), f"partition the agents, not the world, got "
                                               f"{gate.show(list(f.agents))}")
    for j, o in enumerate(sc.obstacles):
        if o.shape == "sphere":
            for name in ("z_min", "z_max"):
                if getattr(o, name) is not None:
                    raise bad(("obstacles", j, name),
                              f"a sphere has no vertical limits, got {getattr(o, name)}")
        elif o.z_min is not None and o.z_max is not None and not o.z_min < o.z_max:
            raise bad(("obstacles", j, "z_max"),
                      f"must be > z_min (NED, z_max is the bottom), got z_min = {o.z_min}, "
                      f"z_max = {o.z_max}")
    # The world publishes the resolved TOML in a ScenarioSummary. Its TOML is a few times the
    # scenario's msgpack size; the exact (4 ms) check only when it could come near the cap.
    size = len(msgspec.msgpack.encode(sc))
    if size * 8 > MAX_PAYLOAD_BYTES:
        size = len(msgspec.msgpack.encode(ScenarioSummary(
            name=sc.name, task=sc.task, toml=to_toml(sc),
            vehicles=tuple((v.id, v.kind, v.role) for v in sc.vehicles))))
    if size > MAX_PAYLOAD_BYTES:  # the world publishes it; a larger one is dropped undecoded
        raise bad(("vehicles",), f"the resolved scenario is {size} bytes on the wire, over "
                                 f"the {MAX_PAYLOAD_BYTES}-byte payload cap "
                                 f"({len(sc.vehicles)} vehicles)")


Override = str | tuple[str, str]  # "path=value", or ("path=value", label naming its origin)


def load(source: str, sets: Sequence[Override] = ()) -> Scenario:
    """Load a built-in name or a TOML file, apply ``--set`` overrides, decode and validate.

    An override is ``"dotted.path=value"`` (an error at that field names ``--set
    dotted.path=value``) or ``(assignment, label)`` (it names ``label``, e.g. ``--duration 5``).
    A ``[swarm]`` table is expanded into vehicles after the ``swarm.*`` overrides and before
    the others (which may then address the generated vehicles) and before validation.
    """
    raw, label = load_raw(source)
    items = [(s, f"--set {_short(s)}") if isinstance(s, str) else s for s in sets]
    first = [s for s in items if s[0].strip().startswith("swarm.")]
    overrides: list[tuple[gate.Path, str]] = []
    for assignment, where in first:
        overrides.append((apply_set(raw, assignment, where), where))
    expand_swarm(raw, label, overrides)
    for assignment, where in items:
        if (assignment, where) not in first:
            overrides.append((apply_set(raw, assignment, where), where))
    return decode(raw, label, overrides)


def expand_swarm(raw: dict[str, Any], label: str = "<scenario>",
                 overrides: list[tuple[gate.Path, str]] | tuple[()] = ()) -> None:
    """Replace a raw scenario's ``swarm`` table by its generated vehicles, in place.

    ScenarioError names the ``swarm.*`` field at fault. Without a ``swarm`` table: no-op.
    """
    table = raw.pop("swarm", None)
    if table is None:
        return
    try:
        try:
            sw = msgspec.convert(table, Swarm, strict=False)
        except msgspec.ValidationError as exc:
            path, problem = gate.explain(exc, table, Swarm)
            raise _Bad(("swarm", *path), problem) from None
        if raw.get("vehicles"):
            raise _Bad(("swarm",), f"give either [swarm] or [[vehicles]], got both "
                                   f"({len(raw['vehicles'])} vehicles)")
        if raw.get("task", "containment") != "containment":
            raise _Bad(("swarm",), f"generates a containment fleet, task is "
                                   f"{gate.show(raw.get('task'))}")
        cruise = {}
        for key, default in (("uav_altitude", 10.0), ("auv_depth", 5.0)):
            value = raw.get(key, default)
            if not isinstance(value, int | float) or not -1e6 <= value <= 1e6:
                raise _Bad((key,), f"must be a number in [-1e6, 1e6], got {gate.show(value)}")
            cruise[key] = float(value)
    except _Bad as bad:
        source = _source_of(bad.path, overrides) or label
        raise ScenarioError(f"{source}: field {gate.format_path(bad.path)!r}: {bad.problem}") \
            from None
    raw["vehicles"] = swarm_vehicles(sw, cruise["uav_altitude"], cruise["auv_depth"])


def swarm_vehicles(sw: Swarm, uav_altitude: float = 10.0, auv_depth: float = 5.0
                   ) -> list[dict[str, Any]]:
    """The raw vehicle tables of a swarm: 4 UAV leaders, then the AUV followers row by row."""
    n = sw.followers
    cols = math.ceil(math.sqrt(n))
    rows = math.ceil(n / cols)
    half = max(cols - 1, rows - 1) * sw.spacing / 2 + sw.margin
    half = max(half, sw.spacing)  # one follower: still a square around it
    corners = {"uav1": (half, half), "uav2": (half, -half), "uav3": (-half, -half),
               "uav4": (-half, half)}
    out: list[dict[str, Any]] = [
        {"id": lid, "kind": "uav", "role": "leader", "offset": [x, y, 0.0],
         "start": [x, y, -uav_altitude]} for lid, (x, y) in corners.items()]
    x0, y0 = -(cols - 1) * sw.spacing / 2, -(rows - 1) * sw.spacing / 2
    for i in range(n):
        r, c = divmod(i, cols)
        x, y = x0 + c * sw.spacing, y0 + r * sw.spacing
        u, v = (x + half) / (2 * half), (y + half) / (2 * half)  # bilinear over the corners
        w = {"uav1": u * v, "uav2": u * (1 - v), "uav3": (1 - u) * (1 - v), "uav4": (1 - u) * v}
        out.append({"id": f"auv{i + 1}", "kind": "auv", "role": "follower",
                    "start": [x, y, auv_depth], "weights": w})
    return out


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


def _cruise_z(sc: Scenario, v: Vehicle) -> float:
    return -sc.uav_altitude if v.kind == "uav" else sc.auv_depth


def world_spec(sc: Scenario) -> WorldSpec:
    """What the world server needs."""
    vehicles = []
    for v in sc.vehicles:
        leaders, weights = _leader_weights(sc, v)
        vehicles.append(WorldVehicle(id=v.id, kind=v.kind, role=v.role, model=model_of(sc, v),
                                     start=v.start, tau=v.tau, leaders=leaders, weights=weights,
                                     offset=v.offset, cruise_z=_cruise_z(sc, v) + v.offset[2]))
    return WorldSpec(
        name=sc.name, task=sc.task, fleet=sc.fleet, mode=sc.clock.mode, dt=sc.clock.dt,
        physics_dt=sc.clock.physics_dt, duration=sc.duration,
        step_timeout=sc.clock.step_timeout, start_timeout=sc.clock.start_timeout, seed=sc.seed,
        overlap=sc.clock.overlap,
        vehicles=tuple(vehicles), obstacles=sc.obstacles, environment=sc.environment,
        # (a VehicleKind is a str, but dict is invariant)
        metrics=sc.metrics, max_accel=sc.max_accel, scenario_toml=to_toml(sc),  # type: ignore[arg-type]
        faults=sc.faults, uncontrolled=sc.supervision.uncontrolled, qos=sc.qos,
    )


def neighbours_of(sc: Scenario, vid: str) -> tuple[str, ...]:
    """The agent's neighbours in the formation / containment graph.

    Leaders see the other leaders; followers see their leader(s) and the followers that
    ``[graph] follower_neighbours`` gives them (default: all the other followers).
    """
    me = next(v for v in sc.vehicles if v.id == vid)
    if me.role == "leader":
        return tuple(v.id for v in sc.vehicles if v.role == "leader" and v.id != vid)
    leaders, _ = _leader_weights(sc, me)
    return leaders + follower_graph(sc)[vid]


_GRAPH_CACHE: list[tuple[Scenario, dict[str, tuple[str, ...]]]] = []


def follower_graph(sc: Scenario) -> dict[str, tuple[str, ...]]:
    """Follower id -> the followers it listens to, in declaration order (see :class:`Graph`).

    Computed once per scenario object (a host process asks for each of its agents).
    """
    for cached, graph in _GRAPH_CACHE:
        if cached is sc:
            return graph
    ids = [v.id for v in sc.vehicles if v.role == "follower"]
    n, mode = len(ids), sc.graph.follower_neighbours
    if mode == "all":
        sets = [set(range(n)) - {i} for i in range(n)]
    elif mode == "ring":
        sets = [{(i - 1) % n, (i + 1) % n} - {i} for i in range(n)]
    else:
        pos = np.array([v.start for v in sc.vehicles if v.role == "follower"], float)
        pos = pos.reshape(-1, 3)
        k = max(0, min(sc.graph.k, n - 1))
        sets = [set() for _ in range(n)]
        if k:
            d2 = ((pos[:, None, :] - pos[None, :, :]) ** 2).sum(axis=-1)
            np.fill_diagonal(d2, np.inf)
            near = np.argsort(d2, axis=1, kind="stable")[:, :k]  # ties: declaration order
            for i in range(n):
                for j in near[i]:
                    sets[i].add(int(j))
                    sets[int(j)].add(i)  # symmetric: separation acts on both sides
    graph = {ids[i]: tuple(ids[j] for j in sorted(sets[i])) for i in range(n)}
    _GRAPH_CACHE[:] = [(sc, graph)]
    return graph


def graph_edges(sc: Scenario) -> int:
    """Directed shared-state subscriptions of the whole fleet (sum of neighbour counts)."""
    return sum(len(neighbours_of(sc, v.id)) for v in sc.vehicles)


def agent_spec(sc: Scenario, vid: str) -> AgentSpec:
    """What the agent ``vid`` needs; ScenarioError if there is no such vehicle."""
    ids = [v.id for v in sc.vehicles]
    if vid not in ids:
        raise ScenarioError(f"{sc.name}: no vehicle with id {vid!r} (ids: {', '.join(ids)})")
    v = next(x for x in sc.vehicles if x.id == vid)
    leaders, weights = _leader_weights(sc, v)
    cruise = _cruise_z(sc, v)
    nbrs = neighbours_of(sc, vid)
    models = {x.id: x for x in sc.vehicles}
    return AgentSpec(
        id=v.id, kind=v.kind, role=v.role, model=model_of(sc, v), fleet=sc.fleet,
        mode=sc.clock.mode, dt=sc.clock.dt, tau=v.tau, cruise_z=cruise,
        neighbours=nbrs, neighbour_models=tuple(model_of(sc, models[n]) for n in nbrs),
        leaders=leaders, weights=weights, offset=v.offset,
        path=sc.path if v.role == "leader" else None, flocking=sc.flocking,
        controller=v.controller or sc.controller, neighbour_timeout=sc.neighbour_timeout,
        backup_leader=v.backup_leader, seed=sc.seed, faults=sc.faults, qos=sc.qos,
        external=v.external,
    )
