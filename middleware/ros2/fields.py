"""The field lines of msgdefs.FIELDS parsed once: what the type hash and the CDR encoder walk.

A line is ``<type>[<array>] <name>``: ``<type>`` a primitive (``float64``, ``string``, ...) or
``pkg/Type``; ``[N]`` a fixed array, ``[]`` an unbounded sequence, ``[<=N]`` a bounded one;
``string<=N`` a bounded string (the grammar of the ROS 2 interface definition, the subset the
fleet's types use and a little more).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache

from .msgdefs import FIELDS, full_name, short_name

# primitive -> (struct format, size in bytes); strings are handled on their own
PRIMITIVES: dict[str, tuple[str, int]] = {
    "bool": ("?", 1),
    "byte": ("B", 1),
    "char": ("B", 1),
    "int8": ("b", 1),
    "uint8": ("B", 1),
    "int16": ("h", 2),
    "uint16": ("H", 2),
    "int32": ("i", 4),
    "uint32": ("I", 4),
    "int64": ("q", 8),
    "uint64": ("Q", 8),
    "float32": ("f", 4),
    "float64": ("d", 8),
}
SCALAR, FIXED, BOUNDED, SEQUENCE = "scalar", "fixed", "bounded", "sequence"


@dataclass(frozen=True)
class Field:
    """One field: ``base`` a primitive, ``string`` or a nested ``pkg/Type``; ``array`` one of
    SCALAR / FIXED / BOUNDED / SEQUENCE with its ``capacity`` (0 when unbounded)."""

    name: str
    base: str
    array: str = SCALAR
    capacity: int = 0
    string_capacity: int = 0

    @property
    def nested(self) -> bool:
        return "/" in self.base


def parse_line(line: str) -> Field:
    """One ``.msg`` field line (no comment, no default) as a Field; ValueError names it."""
    parts = line.split()
    if len(parts) < 2:
        raise ValueError(f"msgdefs: field line {line!r}: want '<type> <name>'")
    spec, name = parts[0], parts[1]
    array, capacity = SCALAR, 0
    if "[" in spec:
        spec, _, rest = spec.partition("[")
        inner = rest.rstrip("]")
        if inner == "":
            array = SEQUENCE
        elif inner.startswith("<="):
            array, capacity = BOUNDED, int(inner[2:])
        else:
            array, capacity = FIXED, int(inner)
    string_capacity = 0
    if spec.startswith(("string<=", "wstring<=")):
        spec, _, n = spec.partition("<=")
        string_capacity = int(n)
    if "/" not in spec and spec not in PRIMITIVES and spec not in ("string", "wstring"):
        raise ValueError(f"msgdefs: field line {line!r}: unknown type {spec!r}")
    return Field(
        name=name,
        base=short_name(spec),
        array=array,
        capacity=capacity,
        string_capacity=string_capacity,
    )


@cache
def fields_of(name: str) -> tuple[Field, ...]:
    """The fields of ``pkg/Type`` (or ``pkg/msg/Type``), in definition order."""
    key = short_name(name)
    if key not in FIELDS:
        raise KeyError(f"msgdefs: no definition of {full_name(key)}")
    return tuple(parse_line(line) for line in FIELDS[key].splitlines() if line.strip())


def referenced(name: str) -> list[str]:
    """Every type ``name`` uses, transitively, as ``pkg/Type``, sorted by name."""
    seen: set[str] = set()
    todo = [short_name(name)]
    while todo:
        for f in fields_of(todo.pop()):
            if f.nested and f.base not in seen:
                seen.add(f.base)
                todo.append(f.base)
    return sorted(seen, key=full_name)
