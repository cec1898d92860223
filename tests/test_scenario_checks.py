"""Every rule of launch/scenario_checks.py fires, on the field it names; the model names are
one list (middleware/models/vehicles.py MODEL_KINDS) that the world's plants and the agents'
allocators are keyed by."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import pytest

from zfleet.launch import scenario as S
from zfleet.launch import scenario_checks as checks

pytestmark = pytest.mark.unit

Edit = Callable[[dict[str, Any]], None]


def _set(path: str, value: Any) -> Edit:
    """An edit of the raw scenario: ``path`` (dotted, list items by index) set to ``value``."""

    def edit(raw: dict[str, Any]) -> None:
        *head, last = path.split(".")
        node: Any = raw
        for part in head:
            node = node[int(part)] if isinstance(node, list) else node.setdefault(part, {})
        if isinstance(node, list):
            node[int(last)] = value
        else:
            node[last] = value

    return edit


def _drop(path: str) -> Edit:
    def edit(raw: dict[str, Any]) -> None:
        *head, last = path.split(".")
        node: Any = raw
        for part in head:
            node = node[int(part)] if isinstance(node, list) else node[part]
        del node[last]

    return edit


def _both(*edits: Edit) -> Edit:
    def edit(raw: dict[str, Any]) -> None:
        for e in edits:
            e(raw)

    return edit


def _all_followers(raw: dict[str, Any]) -> None:
    for v in raw["vehicles"]:
        v["role"] = "follower"


_BIG_LINKS = [f"uav1->{'x' * 240}{i}" for i in range(1024)]

# (rule, scenario, edit, the field the error names, words of the problem)
CASES: list[tuple[str, str, Edit, str, str]] = [
    ("check_names", "containment", _set("fleet", "a.b"), "fleet", "must match"),
    ("check_names", "containment", _set("name", ".hidden"), "name", "names the run folder"),
    (
        "check_clock",
        "containment",
        _set("clock", {"physics_dt": 0.02}),
        "clock.physics_dt",
        "exceeds clock.dt",
    ),
    (
        "check_clock",
        "containment",
        _both(_set("duration", 86400.0), _set("clock", {"dt": 0.001, "physics_dt": 0.0005})),
        "duration",
        "ticks, over",
    ),
    ("check_has_leader", "containment", _all_followers, "vehicles", "role = 'leader'"),
    (
        "check_vehicle_id",
        "containment",
        _set("vehicles.0.id", "a.b"),
        "vehicles[0] (a.b).id",
        "must match",
    ),
    (
        "check_vehicle_id",
        "containment",
        _set("vehicles.1.id", "uav1"),
        "vehicles[1] (uav1).id",
        "duplicate id",
    ),
    (
        "check_vehicle_model",
        "containment",
        _set("models", {"uav": "mares"}),
        "models.uav",
        "is not a uav model",
    ),
    (
        "check_vehicle_model",
        "containment",
        _set("vehicles.0.model", "quadcopter"),
        "vehicles[0] (uav1).model",
        "is not a uav model",
    ),
    (
        "check_vehicle_leaders",
        "formation",
        _drop("vehicles.1.leader"),
        ".leader",
        "must name its leader",
    ),
    (
        "check_vehicle_leaders",
        "formation",
        _set("vehicles.1.leader", "auv2"),
        ".leader",
        "is not a leader",
    ),
    (
        "check_vehicle_leaders",
        "containment",
        _set("vehicles.4.weights", {"uav9": 1.0}),
        ".weights",
        "unknown leaders",
    ),
    (
        "check_vehicle_leaders",
        "containment",
        _set("vehicles.4.weights", {"uav1": 0.5}),
        ".weights",
        "must sum to 1",
    ),
    (
        "check_vehicle_leaders",
        "containment",
        _set("vehicles.4.backup_leader", "auv2"),
        ".backup_leader",
        "is not a leader",
    ),
    (
        "check_vehicle_external",
        "containment",
        _set("vehicles.4.external", True),
        ".external",
        "only a leader",
    ),
    ("check_qos", "containment", _set("qos", {"nosuch": "latched"}), "qos.nosuch", "unknown topic"),
    ("check_qos", "containment", _set("qos", {"state": "nosuch"}), "qos.state", "unknown profile"),
    (
        "check_faults",
        "containment",
        _set("faults", [{"kind": "drop"}]),
        "faults[0].links",
        "needs at least one",
    ),
    (
        "check_faults",
        "containment",
        _set("faults", [{"kind": "crash", "agents": ["nobody"]}]),
        "faults[0].agents",
        "unknown nodes",
    ),
    (
        "check_faults",
        "containment",
        _set("faults", [{"kind": "partition", "agents": ["world"]}]),
        "faults[0].agents",
        "not the world",
    ),
    (
        "check_obstacles",
        "containment",
        _set("obstacles", [{"shape": "sphere", "center": [0, 0, 0], "radius": 1.0, "z_min": 1.0}]),
        "obstacles[0].z_min",
        "no vertical limits",
    ),
    (
        "check_obstacles",
        "containment",
        _set("obstacles", [{"center": [0, 0, 0], "radius": 1.0, "z_min": 2.0, "z_max": 1.0}]),
        "obstacles[0].z_max",
        "must be > z_min",
    ),
    (
        "check_payload",
        "containment",
        _set("faults", [{"kind": "drop", "links": _BIG_LINKS} for _ in range(5)]),
        "vehicles",
        "payload cap",
    ),
]


@pytest.mark.parametrize(
    ("rule", "base", "edit", "field", "words"), CASES, ids=[f"{c[0]}-{c[3]}-{c[4]}" for c in CASES]
)
def test_every_rule_fires_and_names_its_field(
    rule: str, base: str, edit: Edit, field: str, words: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    raw, _ = S.load_raw(base)
    edit(raw)
    with pytest.raises(S.ScenarioError) as err:
        S.decode(raw, "f.toml")
    msg = str(err.value)
    assert msg.startswith("f.toml: field '") and words in msg, msg
    assert f"{field}'" in msg.split(": ")[1], msg
    # the rule named is the one that refused it: without it, that refusal is gone
    fn = getattr(checks, rule)
    for table in ("CHECKS", "VEHICLE_CHECKS"):
        monkeypatch.setattr(checks, table, tuple(f for f in getattr(checks, table) if f is not fn))
    try:
        S.decode(raw, "f.toml")
    except S.ScenarioError as exc:
        assert words not in str(exc), exc


def test_every_rule_has_a_case() -> None:
    """No rule without a case that makes it fire (no check that can never fire)."""
    rules = {f.__name__ for f in (*checks.CHECKS, *checks.VEHICLE_CHECKS)} - {"check_vehicles"}
    assert rules == {c[0] for c in CASES}


@pytest.mark.parametrize("name", S.builtin_names())
def test_builtins_pass_every_rule(name: str) -> None:
    sc = S.load(name)
    for rule in checks.CHECKS:
        rule(sc)


def test_one_list_of_law_names() -> None:
    """The laws the schema accepts are the ones the factory builds and the CLI offers."""
    from zfleet.agents.factory import LAWS
    from zfleet.agents.spec import LAW_NAMES
    from zfleet.launch.cli import CONTROLLERS

    assert set(LAW_NAMES) == set(LAWS) and tuple(CONTROLLERS) == LAW_NAMES


def test_one_list_of_model_names() -> None:
    """The scenario's models, the world's true plants and the agents' allocators and safety
    radii are keyed by the same names (middleware/models/vehicles.py MODEL_KINDS)."""
    from zfleet.agents.factory import ALLOCATORS
    from zfleet.agents.safety import LAG_S, RADIUS
    from zfleet.middleware.models.vehicles import MODEL_KINDS
    from zfleet.world.plant import MODELS

    names = set(MODEL_KINDS)
    assert set(MODELS) == names and set(ALLOCATORS) == names
    assert set(RADIUS) == names and set(LAG_S) == names
    assert {k for kinds in MODEL_KINDS.values() for k in kinds} == {"uav", "auv"}
    for kind in ("uav", "auv"):  # the schema's default model of each kind is one of its own
        assert kind in MODEL_KINDS[S.load("containment").models[kind]]
