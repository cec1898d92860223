"""The layers' import rules (docs/ARCHITECTURE.md "Layers"), read from the source with ast.

A module may import only from its own layer and the layers below it:
``middleware.dds`` (generic DDS-on-Zenoh) <- ``middleware.fleet`` (the fleet protocol) <-
``middleware.models`` (vehicle models, geometry) <- ``world`` / ``agents`` <- ``launch``;
``middleware.ros2`` (ROS 2 types and rmw_zenoh's wire format) sits beside ``models``, for the
world and the tools.
``world`` and ``agents`` never import each other.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

pytestmark = pytest.mark.unit

ROOT = Path(__file__).resolve().parents[1]
# layer -> the layers it may import (itself included)
ALLOWED: dict[str, set[str]] = {
    "middleware.dds": {"middleware.dds"},
    "middleware.fleet": {"middleware.dds", "middleware.fleet"},
    "middleware.models": {"middleware.fleet", "middleware.models"},
    "middleware.ros2": {
        "middleware.dds",
        "middleware.fleet",
        "middleware.models",
        "middleware.ros2",
    },
    "world": {
        "middleware.dds",
        "middleware.fleet",
        "middleware.models",
        "middleware.ros2",
        "world",
    },
    "agents": {"middleware.dds", "middleware.fleet", "middleware.models", "agents"},
    "launch": {
        "middleware.dds",
        "middleware.fleet",
        "middleware.models",
        "middleware.ros2",
        "world",
        "agents",
        "launch",
    },
}


def layer_of(dotted: str) -> str | None:
    """``zfleet.middleware.dds.pubsub`` -> ``middleware.dds``; None outside zfleet."""
    parts = dotted.split(".")
    if parts[0] != "zfleet" or len(parts) < 2:
        return None
    if parts[1] == "middleware":
        return "middleware." + parts[2] if len(parts) > 2 else "middleware"
    return parts[1]


def module_name(path: Path) -> str:
    rel = path.relative_to(ROOT).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return "zfleet." + ".".join(parts)


def imports(path: Path) -> list[tuple[int, str]]:
    """Every zfleet module ``path`` imports (absolute and relative), with its line."""
    me = module_name(path)
    package = me if path.name == "__init__.py" else me.rsplit(".", 1)[0]
    out = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[: len(base) - node.level + 1]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            out.append((node.lineno, mod))
            # `from pkg import module`: the module is what is imported
            out += [
                (node.lineno, f"{mod}.{a.name}")
                for a in node.names
                if (ROOT / Path(*mod.split(".")[1:]) / a.name).is_dir()
                or (ROOT / Path(*mod.split(".")[1:]) / f"{a.name}.py").is_file()
            ]
    return [(n, m) for n, m in out if m.startswith("zfleet.")]


def sources() -> list[Path]:
    found = []
    for top in ("middleware", "world", "agents", "launch"):
        found += sorted((ROOT / top).rglob("*.py"))
    return found


def test_every_module_sits_in_a_layer() -> None:
    loose = [
        p.relative_to(ROOT).as_posix()
        for p in sorted((ROOT / "middleware").glob("*.py"))
        if p.name != "__init__.py"
    ]
    assert loose == [], f"middleware modules outside a layer package: {loose}"


@pytest.mark.parametrize("path", sources(), ids=lambda p: p.relative_to(ROOT).as_posix())
def test_imports_only_from_its_own_and_lower_layers(path: Path) -> None:
    mine = layer_of(module_name(path))
    if mine == "middleware":  # middleware/__init__.py: the package docstring only
        assert imports(path) == []
        return
    assert mine in ALLOWED, mine
    bad = [
        f"{path.relative_to(ROOT)}:{n} imports {m}"
        for n, m in imports(path)
        if layer_of(m) not in ALLOWED[mine]
    ]
    assert bad == [], "\n".join(bad)


def test_the_generic_layer_knows_nothing_of_robots() -> None:
    """middleware.dds is usable by another project: no vehicle, fleet or agent vocabulary."""
    words = ("vehicle", "VehicleState", "leader", "follower", "uav", "auv", "FleetKeys")
    hits = []
    for p in sorted((ROOT / "middleware" / "dds").rglob("*.py")):
        code = "\n".join(line.split("#")[0] for line in p.read_text().splitlines())
        tree = ast.parse(code)
        names = {n.id for n in ast.walk(tree) if isinstance(n, ast.Name)}
        names |= {n.attr for n in ast.walk(tree) if isinstance(n, ast.Attribute)}
        names |= {n.name for n in ast.walk(tree) if isinstance(n, (ast.FunctionDef, ast.ClassDef))}
        hits += [
            f"{p.relative_to(ROOT)}: {w}"
            for w in words
            if any(w.lower() in n.lower() for n in names)
        ]
    assert hits == [], hits
