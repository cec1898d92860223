"""Loading a scenario: built-in or file, ``extends``, ``--set`` overrides, decode, check.

Tables deep-merge: an ``extends`` file over its built-in parent, the schema's defaults under
both (``models = {auv = "point"}`` keeps the UAV's model), a vehicle's ``controller`` table
over the scenario's, and ``--set dotted.path=value`` over the result; arrays and values
replace. List items of ``vehicles`` can be addressed by index or by id
(``vehicles.auv1.tau``). A bad file raises :class:`ScenarioError` whose one-line message names
the file (or the ``--set`` override at fault), the field path, the problem and the value.
"""

from __future__ import annotations

import functools
import re
import tomllib
from collections.abc import Callable, Sequence
from importlib import resources
from pathlib import Path
from typing import Any

import msgspec

from zfleet.middleware.dds import gate

from .scenario_checks import check
from .scenario_errors import Bad, Overrides, ScenarioError, short, source_of
from .scenario_schema import MAX_DEPTH, Scenario
from .scenario_swarm import expand_swarm

Override = str | tuple[str, str]  # "path=value", or ("path=value", label naming its origin)


def builtin_names() -> list[str]:
    """Names of the built-in scenarios (the paper's six cases)."""
    files = resources.files("zfleet.launch.scenarios").iterdir()
    return sorted(f.name[:-5] for f in files if f.name.endswith(".toml"))


def _builtin_text(name: str) -> str:
    return resources.files("zfleet.launch.scenarios").joinpath(f"{name}.toml").read_text()


def deep_merge(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    """``over`` on top of ``base``: tables merge key by key, arrays and values replace."""
    out = dict(base)
    for key, value in over.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = deep_merge(out[key], value)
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
        raise ScenarioError(f"--set {short(text)}: value nested too deep") from None


def apply_set(raw: dict[str, Any], assignment: str, label: str | None = None) -> gate.Path:
    """Apply one ``dotted.path=value`` override to a raw scenario dict, in place.

    Only the addressed value changes: a missing table on the way is created, an existing one
    is descended into (the schema's defaults fill the rest at decode). Returns the field path
    it set, list items resolved to indices (``("vehicles", 2, "tau")``), so an error at that
    field can name the override: ``label`` (default ``--set ASSIGNMENT``; a CLI flag such as
    ``--duration 5`` passes its own).
    """
    label = label or f"--set {short(assignment)}"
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
            raise ScenarioError(
                f"{label}: field 'extends': {gate.show(base)} is not a "
                f"built-in scenario ({', '.join(builtin_names())})"
            )
        parent, _ = load_raw(base)
        raw = deep_merge(parent, raw)
    return raw, label


def _field_path(path: gate.Path, raw: dict[str, Any]) -> str:
    """``("vehicles", 2, "start")`` -> ``vehicles[2] (auv2).start``."""
    text = gate.format_path(path)
    if len(path) >= 2 and path[0] == "vehicles" and isinstance(path[1], int):
        items = raw.get("vehicles", [])
        i = path[1]
        if (
            0 <= i < len(items)
            and isinstance(items[i], dict)
            and isinstance(items[i].get("id"), str)
            and len(items[i]["id"]) <= 64
        ):
            head = f"vehicles[{i}]"
            text = f"{head} ({items[i]['id']}){text[len(head) :]}"
    return text


@functools.cache
def _dict_defaults() -> tuple[tuple[str, Callable[[], Any]], ...]:
    return tuple(
        (f.name, f.default_factory)
        for f in msgspec.structs.fields(Scenario)
        if f.default_factory is not msgspec.NODEFAULT and isinstance(f.default_factory(), dict)
    )


def _schema_defaults() -> dict[str, Any]:
    """The Scenario's table-valued (dict) defaults, raw (fresh copies): merged under every
    scenario so that giving one key of ``models`` / ``max_accel`` keeps the others."""
    return {name: factory() for name, factory in _dict_defaults()}


def resolve_tables(raw: dict[str, Any]) -> dict[str, Any]:
    """The raw scenario with the schema's table defaults under it and each vehicle's
    ``controller`` table merged over the scenario's (a new dict; ``raw`` is not changed)."""
    out = deep_merge(_schema_defaults(), raw)
    vehicles = out.get("vehicles")
    scenario_ctl = out.get("controller", {})
    if isinstance(vehicles, list) and isinstance(scenario_ctl, dict):
        merged = []
        for v in vehicles:
            if isinstance(v, dict) and isinstance(v.get("controller"), dict):
                v = {**v, "controller": deep_merge(scenario_ctl, v["controller"])}
            merged.append(v)
        out["vehicles"] = merged
    return out


def decode(raw: dict[str, Any], label: str, overrides: Overrides = ()) -> Scenario:
    """Typed, validated scenario from a raw dict; ScenarioError names the field at fault and
    its value, and the source: ``label`` (the file), or the ``--set`` override (of
    ``overrides``: (field path, assignment) pairs) that set that field."""
    full = resolve_tables(raw)
    try:
        deep = gate.too_deep(full, MAX_DEPTH)
        if deep is not None:
            raise Bad(
                deep[:-1],
                f"nested more than {MAX_DEPTH} levels deep, got "
                f"{gate.show(gate.lookup(full, deep[:-1]))}",
            )
        try:
            sc = msgspec.convert(full, Scenario, strict=False)
        except msgspec.ValidationError as exc:
            raise Bad(*gate.explain(exc, full, Scenario)) from None
        except RecursionError:
            raise Bad((), "nested too deep to decode") from None
        check(sc)
    except Bad as bad:
        source = source_of(bad.path, overrides) or label
        where = f"field {_field_path(bad.path, full)!r}: " if bad.path else ""
        raise ScenarioError(f"{source}: {where}{bad.problem}") from None
    return sc


def load(source: str, sets: Sequence[Override] = ()) -> Scenario:
    """Load a built-in name or a TOML file, apply ``--set`` overrides, decode and validate.

    An override is ``"dotted.path=value"`` (an error at that field names ``--set
    dotted.path=value``) or ``(assignment, label)`` (it names ``label``, e.g. ``--duration 5``).
    A ``[swarm]`` table is expanded into vehicles after the ``swarm.*`` overrides and before
    the others (which may then address the generated vehicles) and before validation.
    """
    raw, label = load_raw(source)
    items = [(s, f"--set {short(s)}") if isinstance(s, str) else s for s in sets]
    first = [s for s in items if s[0].strip().startswith("swarm.")]
    overrides: list[tuple[gate.Path, str]] = []
    for assignment, where in first:
        overrides.append((apply_set(raw, assignment, where), where))
    expand_swarm(raw, label, overrides)
    for assignment, where in items:
        if (assignment, where) not in first:
            overrides.append((apply_set(raw, assignment, where), where))
    return decode(raw, label, overrides)
