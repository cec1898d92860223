"""RIHS01 type hashes (REP-2011) computed from the message definitions of msgdefs.py.

A type's hash is the sha256 of its *type description* as compact JSON: the type's fields (name
and a FieldType: type id, capacity, string capacity, nested type name) and the description of
every type it references, transitively, sorted by name, with default values left out; the
hash string is ``RIHS01_`` + the hex digest. It is what rosidl_generator_type_description
writes into every ROS 2 Kilted message package (``share/<pkg>/msg/<Type>.json``), and what
rmw_zenoh puts in every key expression and liveliness token, so a reader with another
definition of a type never matches (tests/test_rmw_zenoh.py compares with those files).
"""

from __future__ import annotations

import hashlib
import json
from functools import cache
from typing import Any

from .fields import BOUNDED, FIXED, SCALAR, SEQUENCE, Field, fields_of, referenced
from .msgdefs import full_name

# type_description_interfaces/msg/FieldType: the element type ids ...
_TYPE_IDS: dict[str, int] = {
    "int8": 2,
    "uint8": 3,
    "int16": 4,
    "uint16": 5,
    "int32": 6,
    "uint32": 7,
    "int64": 8,
    "uint64": 9,
    "float32": 10,
    "float64": 11,
    "char": 3,
    "bool": 15,
    "byte": 16,
    "string": 17,
    "wstring": 18,
}
NESTED_TYPE, BOUNDED_STRING, BOUNDED_WSTRING = 1, 21, 22
# ... and the offsets that make an array of them
_ARRAY_OFFSET = {SCALAR: 0, FIXED: 48, BOUNDED: 96, SEQUENCE: 144}


def field_type(f: Field) -> dict[str, Any]:
    """The FieldType of one field, keys in the message's order."""
    if f.nested:
        base = NESTED_TYPE
    elif f.string_capacity:
        base = BOUNDED_STRING if f.base == "string" else BOUNDED_WSTRING
    else:
        base = _TYPE_IDS[f.base]
    return {
        "type_id": base + _ARRAY_OFFSET[f.array],
        "capacity": f.capacity,
        "string_capacity": f.string_capacity,
        "nested_type_name": full_name(f.base) if f.nested else "",
    }


def individual_description(name: str) -> dict[str, Any]:
    """One type's TypeDescription entry: its name and fields (no default values)."""
    return {
        "type_name": full_name(name),
        "fields": [{"name": f.name, "type": field_type(f)} for f in fields_of(name)],
    }


def type_description(name: str) -> dict[str, Any]:
    """The hashed form of ``name``'s TypeDescription message (REP-2011)."""
    return {
        "type_description": individual_description(name),
        "referenced_type_descriptions": [individual_description(r) for r in referenced(name)],
    }


@cache
def type_hash(name: str) -> str:
    """``RIHS01_<sha256 hex>`` of ``pkg/Type`` or ``pkg/msg/Type``."""
    text = json.dumps(
        type_description(name),
        ensure_ascii=True,
        indent=None,
        separators=(", ", ": "),
        sort_keys=False,
    )
    return "RIHS01_" + hashlib.sha256(text.encode("utf-8")).hexdigest()
