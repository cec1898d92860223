"""ROS 2 messages as msgspec Structs, generated from msgdefs.FIELDS (no DDS install needed).

One struct per type, named like the type (``Odometry``, ``Header``, ``Time``, ...), with the
fields and keyword constructor of launch/ros_types.py's CycloneDDS structs, so convert.py's
functions build either kind; zeros (and msgdefs.DEFAULTS) as defaults. cdr.py encodes them.
"""

from __future__ import annotations

from typing import Any

import msgspec

from .fields import SCALAR, Field, fields_of
from .msgdefs import ADD, CYLINDER, DEFAULTS, FIELDS, SPHERE

__all__ = ["ADD", "CYLINDER", "SPHERE", "struct_of"]

_ZERO: dict[str, Any] = {"bool": False, "string": "", "wstring": "", "float32": 0.0, "float64": 0.0}
_STRUCTS: dict[str, type[msgspec.Struct]] = {}


def _default(name: str, f: Field) -> Any:
    if f.array != SCALAR:
        n = f.capacity if f.array == "fixed" else 0
        zero = 0.0 if f.base.startswith("float") else 0
        if f.nested:
            return msgspec.field(default_factory=lambda: [struct_of(f.base)() for _ in range(n)])
        return msgspec.field(default_factory=lambda: [zero] * n)
    if f.nested:
        return msgspec.field(default_factory=lambda: struct_of(f.base)())
    return DEFAULTS.get(name, {}).get(f.name, _ZERO.get(f.base, 0))


def struct_of(name: str) -> type[msgspec.Struct]:
    """The struct of ``pkg/Type`` (made on first use)."""
    st = _STRUCTS.get(name)
    if st is None:
        fields = [(f.name, Any, _default(name, f)) for f in fields_of(name)]
        st = _STRUCTS[name] = msgspec.defstruct(name.split("/")[-1], fields, kw_only=True)
    return st


for _name in FIELDS:  # Odometry, Header, ... as module attributes, like launch/ros_types.py
    globals()[_name.split("/")[-1]] = struct_of(_name)
