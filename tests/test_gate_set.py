"""``--set`` deep-merges: an override changes the one field it names, in every table of the
schema. The tables and their fields are read from the msgspec schema, so a new table or field
is covered without touching this file (a type the value generator cannot handle fails)."""

from __future__ import annotations

import math
from typing import Any

import msgspec
import msgspec.inspect as mi
import pytest

from zfleet.launch import scenario as S

pytestmark = pytest.mark.unit

BASE = "containment"  # every table, per-vehicle weights, four leaders
# string-valued fields whose allowed values are a cross-field rule (known models / profiles)
VALID_TEXT = {("models",): "point", ("qos",): "sensor_data"}
DICT_KEYS = {("qos",): "shared"}  # a dict keyed by plain strings: which key to set


def _unwrap(t: mi.Type) -> mi.Type:
    if isinstance(t, mi.UnionType):  # Optional[X]: the X
        rest = [x for x in t.types if not isinstance(x, mi.NoneType)]
        assert len(rest) == 1, t
        return rest[0]
    return t


def _within(t: mi.FloatType | mi.IntType, x: float) -> bool:
    return (
        (t.ge is None or x >= t.ge)
        and (t.gt is None or x > t.gt)
        and (t.le is None or x <= t.le)
        and (t.lt is None or x < t.lt)
    )


def other_value(t: mi.Type, current: Any, where: tuple[str, ...]) -> Any:
    """A valid value of type ``t`` different from ``current`` (near it, so the rules between
    fields still hold: dt halves, physics_dt halves too)."""
    t = _unwrap(t)
    if isinstance(t, mi.BoolType):
        return not current
    if isinstance(t, mi.LiteralType):
        return next(v for v in t.values if v != current)
    if isinstance(t, mi.IntType):
        for x in (current + 1, current - 1):
            if _within(t, x):
                return x
    if isinstance(t, mi.FloatType):
        for x in (current * 0.5, current * 0.75, current + 0.5) if current else (0.5, 0.25):
            if _within(t, x) and x != current:
                return x
    if isinstance(t, mi.TupleType):
        return [other_value(it, c, where) for it, c in zip(t.item_types, current, strict=True)]
    if isinstance(t, mi.VarTupleType) and current:
        return [
            other_value(t.item_type, current[0], where),
            *[list(c) if isinstance(c, tuple) else c for c in current[1:]],
        ]
    if isinstance(t, mi.StrType) and where in VALID_TEXT:
        return VALID_TEXT[where]
    raise AssertionError(f"no generated value for {where} of type {t!r}: extend other_value")


def _toml(value: Any) -> str:
    return msgspec.toml.encode({"v": value}).decode().split("=", 1)[1].strip()


def table_cases() -> list[tuple[str, str, Any]]:
    """(table path, field, value) for every field of every table of Scenario (and [swarm])."""
    sc = S.load(BASE)
    cases: list[tuple[str, str, Any]] = []
    for f in mi.type_info(S.Scenario).fields:
        t = _unwrap(f.type)
        current = getattr(sc, f.name)
        if isinstance(t, mi.StructType):
            for g in t.fields:
                cases.append(
                    (
                        f.name,
                        g.name,
                        other_value(g.type, getattr(current, g.name), (f.name, g.name)),
                    )
                )
        elif isinstance(t, mi.DictType):
            if isinstance(t.key_type, mi.LiteralType):
                key = t.key_type.values[-1]
            else:
                key = DICT_KEYS[(f.name,)]
            cases.append((f.name, key, other_value(t.value_type, current.get(key, 0.0), (f.name,))))
    sw = S.Swarm()
    for g in mi.type_info(S.Swarm).fields:
        cases.append(("swarm", g.name, other_value(g.type, getattr(sw, g.name), ("swarm",))))
    return cases


def vehicle_table_cases() -> list[tuple[str, str, Any]]:
    """(per-vehicle table, field, value) for the Struct-valued tables of a vehicle."""
    sc = S.load(BASE)
    cases = []
    for f in mi.type_info(S.Vehicle).fields:
        t = _unwrap(f.type)
        if isinstance(t, mi.StructType):
            base = getattr(sc, f.name)  # the scenario-wide table it overrides
            for g in t.fields:
                cases.append(
                    (f.name, g.name, other_value(g.type, getattr(base, g.name), (f.name, g.name)))
                )
    return cases


def _as_builtins(x: Any) -> Any:
    """Plain JSON data (tuples as lists), to compare a Struct with raw values."""
    return msgspec.json.decode(msgspec.json.encode(x))


@pytest.mark.parametrize(
    "table,field,value", table_cases(), ids=lambda x: str(x) if isinstance(x, str) else ""
)
def test_set_changes_only_the_field(table: str, field: str, value: Any) -> None:
    source = "swarm" if table == "swarm" else BASE
    before = _as_builtins(S.load(source))
    after = _as_builtins(S.load(source, [f"{table}.{field}={_toml(value)}"]))
    if table == "swarm":  # generated, then removed: the fleet it generates changes, only
        assert after["vehicles"] != before["vehicles"]
        rest_b = {k: v for k, v in before.items() if k != "vehicles"}
        rest_a = {k: v for k, v in after.items() if k != "vehicles"}
        assert rest_a == rest_b
        return
    expected = dict(before[table])
    expected[field] = _as_builtins(value)
    assert after[table] == expected  # the other fields of the table kept their values
    assert {k: v for k, v in after.items() if k != table} == {
        k: v for k, v in before.items() if k != table
    }


@pytest.mark.parametrize(
    "table,field,value", vehicle_table_cases(), ids=lambda x: str(x) if isinstance(x, str) else ""
)
def test_set_in_a_vehicle_table_merges_over_the_scenario_table(table, field, value) -> None:
    sc = S.load(BASE, [f"vehicles.auv2.{table}.{field}={_toml(value)}"])
    v = next(x for x in sc.vehicles if x.id == "auv2")
    expected = msgspec.structs.replace(
        getattr(sc, table),
        **{field: msgspec.convert(value, type(getattr(getattr(sc, table), field)), strict=False)},
    )
    assert getattr(v, table) == expected
    assert all(getattr(x, table) is None for x in sc.vehicles if x.id != "auv2")


def test_set_a_vehicle_weight_keeps_the_others() -> None:
    sc = S.load(BASE, ["vehicles.auv2.weights.uav1=0.5", "vehicles.auv2.weights.uav2=0.2"])
    before = next(x for x in S.load(BASE).vehicles if x.id == "auv2").weights
    after = next(x for x in sc.vehicles if x.id == "auv2").weights
    assert after == {**before, "uav1": 0.5, "uav2": 0.2}


def test_models_auv_point_keeps_the_quadrotor() -> None:
    """The issue's case: --set models.auv=point changed the UAV into a point mass."""
    sc = S.load("formation", ["models.auv=point"])
    assert sc.models == {"uav": "quadrotor", "auv": "point"}
    assert {v.kind: S.model_of(sc, v) for v in sc.vehicles} == {"uav": "quadrotor", "auv": "point"}


def test_a_file_table_merges_over_the_schema_defaults(tmp_path) -> None:
    f = tmp_path / "s.toml"
    raw, _ = S.load_raw("formation")
    raw["models"] = {"auv": "point"}
    raw["max_accel"] = {"uav": 2.5}
    f.write_text(msgspec.toml.encode(raw).decode())
    sc = S.load(str(f))
    assert sc.models == {"uav": "quadrotor", "auv": "point"}
    assert sc.max_accel == {"uav": 2.5, "auv": 1.0}


def test_a_list_in_an_extends_file_replaces_the_parents(tmp_path) -> None:
    f = tmp_path / "s.toml"
    f.write_text(
        'extends = "containment-obstacles"\nname = "one-rock"\n'
        "[path]\nwaypoints = [[0.0, 0.0], [5.0, 5.0], [9.0, 0.0]]\n"
        "[[obstacles]]\ncenter = [3.0, 3.0, 0.0]\nradius = 0.5\n"
    )
    parent, sc = S.load("containment-obstacles"), S.load(str(f))
    assert len(parent.obstacles) == 2 and len(sc.obstacles) == 1
    assert sc.obstacles[0].center == (3.0, 3.0, 0.0)
    assert sc.path.waypoints == ((0.0, 0.0), (5.0, 5.0), (9.0, 0.0))
    assert sc.path.speed == parent.path.speed  # the table merged: only waypoints replaced
    assert sc.vehicles == parent.vehicles


@pytest.mark.parametrize(
    "assignment,field,says",
    [
        ("models.auv=bogus", "models.auv", "'bogus'"),
        ("vehicles.auv1.tau=nan", "vehicles[4] (auv1).tau", "nan"),
        ("clock.dt=1e-300", "clock.dt", "1e-300"),
        ("environment.density_scale=-1", "environment.density_scale", "-1"),
        ("supervision.max_restarts=-5", "supervision.max_restarts", "-5"),
        ("flocking.k=inf", "flocking.k", "inf"),
    ],
)
def test_an_error_from_set_names_the_override(tmp_path, assignment, field, says) -> None:
    f = tmp_path / "mine.toml"
    f.write_text('extends = "containment"\nname = "mine"\n')
    with pytest.raises(S.ScenarioError) as e:
        S.load(str(f), [assignment, "seed=3"])
    msg = str(e.value)
    assert msg.startswith(f"--set {assignment}: field {field!r}: "), msg
    assert says in msg and str(f) not in msg and "\n" not in msg


def test_a_file_error_still_names_the_file(tmp_path) -> None:
    f = tmp_path / "mine.toml"
    f.write_text('extends = "containment"\nname = "mine"\n[clock]\ndt = nan\n')
    with pytest.raises(S.ScenarioError) as e:
        S.load(str(f), ["seed=3", "clock.step_timeout=5"])
    assert str(e.value).startswith(f"{f}: field 'clock.dt'") and "nan" in str(e.value)


def test_every_table_is_covered() -> None:
    """The generated cases reach every table of the schema (guards the generator itself)."""
    tables = {t for t, _, _ in table_cases()}
    schema = {
        f.name
        for f in mi.type_info(S.Scenario).fields
        if isinstance(_unwrap(f.type), mi.StructType | mi.DictType)
    }
    assert tables == schema | {"swarm"}
    assert {
        "clock",
        "controller",
        "environment",
        "max_accel",
        "models",
        "flocking",
        "supervision",
        "graph",
        "metrics",
        "path",
        "qos",
    } <= tables
    assert math.isfinite(len(vehicle_table_cases())) and vehicle_table_cases()


def test_an_error_from_a_flag_names_the_flag() -> None:
    import argparse

    from zfleet.launch.cli import _scenario_sets

    args = argparse.Namespace(
        set=["seed=2"], duration=1e308, seed=None, mode=None, fleet=None, controller="l1"
    )
    with pytest.raises(S.ScenarioError) as e:
        S.load("formation", _scenario_sets(args))
    assert str(e.value).startswith("--duration 1e+308: field 'duration': ") and "1e+308" in str(
        e.value
    )
