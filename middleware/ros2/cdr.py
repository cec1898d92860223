"""Plain CDR (XCDR1, little-endian) of ROS 2 messages, walked from msgdefs.py: no DDS install.

What rmw_zenoh puts on the wire is what a DDS ROS 2 node does: the 4-byte encapsulation
header ``00 01 00 00`` (CDR_LE, options 0) and the message's fields in order, each primitive
aligned to its size counted from the end of the header; a string is a uint32 length that
counts its NUL, the bytes and the NUL; a sequence a uint32 count and its elements; a fixed
array its elements only; a nested message its fields (final extensibility: no member header).
A value is any object with the fields as attributes (types.py's structs, cyclonedds' IDL
structs). tests/test_rmw_zenoh.py decodes what this writes with rosbags' independent CDR.
"""

from __future__ import annotations

import struct
from typing import Any

from .fields import FIXED, PRIMITIVES, SCALAR, fields_of

ENCAPSULATION_CDR_LE = b"\x00\x01\x00\x00"
_U32 = struct.Struct("<I")


def _align(buf: bytearray, n: int) -> None:
    pad = -(len(buf) - 4) % n  # counted from the end of the encapsulation header
    if pad:
        buf += b"\x00" * pad


def _string(buf: bytearray, s: str) -> None:
    raw = s.encode("utf-8")
    _align(buf, 4)
    buf += _U32.pack(len(raw) + 1)
    buf += raw
    buf += b"\x00"


def _write(buf: bytearray, name: str, value: Any) -> None:
    for f in fields_of(name):
        v = getattr(value, f.name)
        if f.array == FIXED:
            if len(v) != f.capacity:
                raise ValueError(f"{name}.{f.name}: {len(v)} elements, the type has "
                                 f"{f.capacity}")
        elif f.array != SCALAR:  # a sequence: its count first
            _align(buf, 4)
            buf += _U32.pack(len(v))
        items = v if f.array != SCALAR else None
        if f.nested:
            if items is None:
                _write(buf, f.base, v)
            else:
                for item in items:
                    _write(buf, f.base, item)
        elif f.base in ("string", "wstring"):
            for s in (items if items is not None else (v,)):
                _string(buf, s)
        else:
            fmt, size = PRIMITIVES[f.base]
            if items is None:
                _align(buf, size)
                buf += struct.pack("<" + fmt, v)
            elif len(items):
                _align(buf, size)
                buf += bytes(items) if fmt == "B" else struct.pack(f"<{len(items)}{fmt}",
                                                                   *items)


def encode(name: str, value: Any) -> bytes:
    """The CDR payload (header included) of ``value`` as the ROS type ``name``
    (``pkg/Type`` or ``pkg/msg/Type``). A fixed array of the wrong length raises ValueError."""
    buf = bytearray(ENCAPSULATION_CDR_LE)
    _write(buf, name, value)
    return bytes(buf)
