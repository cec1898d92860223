"""Plain CDR (XCDR1, little-endian) of ROS 2 messages, walked from msgdefs.py: no DDS install.

What rmw_zenoh puts on the wire is what a DDS ROS 2 node does: the 4-byte encapsulation
header ``00 01 00 00`` (CDR_LE, options 0) and the message's fields in order, each primitive
aligned to its size counted from the end of the header; a string is a uint32 length that
counts its NUL, the bytes and the NUL; a sequence a uint32 count and its elements; a fixed
array its elements only; a nested message its fields (final extensibility: no member header).
A value is any object with the fields as attributes (types.py's structs, cyclonedds' IDL
structs); :func:`decode` reads a payload back into types.py's structs (what comes in from ROS:
cmd_vel). tests/test_rmw_zenoh.py checks both against rosbags' independent CDR.
"""

from __future__ import annotations

import struct
from typing import Any

from .fields import FIXED, PRIMITIVES, SCALAR, fields_of
from .types import struct_of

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
                raise ValueError(f"{name}.{f.name}: {len(v)} elements, the type has {f.capacity}")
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
            for s in items if items is not None else (v,):
                _string(buf, s)
        else:
            fmt, size = PRIMITIVES[f.base]
            if items is None:
                _align(buf, size)
                buf += struct.pack("<" + fmt, v)
            elif len(items):
                _align(buf, size)
                buf += bytes(items) if fmt == "B" else struct.pack(f"<{len(items)}{fmt}", *items)


def encode(name: str, value: Any) -> bytes:
    """The CDR payload (header included) of ``value`` as the ROS type ``name``
    (``pkg/Type`` or ``pkg/msg/Type``). A fixed array of the wrong length raises ValueError."""
    buf = bytearray(ENCAPSULATION_CDR_LE)
    _write(buf, name, value)
    return bytes(buf)


class _Reader:
    def __init__(self, data: bytes) -> None:
        if data[:2] != ENCAPSULATION_CDR_LE[:2]:
            raise ValueError(f"CDR: encapsulation {data[:4].hex()}, expected 0001xxxx (CDR_LE)")
        self.data, self.pos = data, 4

    def take(self, fmt: str, size: int, n: int = 1) -> tuple[Any, ...]:
        self.pos += -(self.pos - 4) % size
        end = self.pos + size * n
        if end > len(self.data):
            raise ValueError(f"CDR: {len(self.data)} bytes, truncated at {self.pos}")
        out = struct.unpack_from(f"<{n}{fmt}", self.data, self.pos)
        self.pos = end
        return out

    def string(self) -> str:
        (n,) = self.take("I", 4)
        if n < 1 or self.pos + n > len(self.data):
            raise ValueError(f"CDR: string of {n} bytes at {self.pos}, past the end")
        raw = self.data[self.pos : self.pos + n - 1]
        self.pos += n
        return raw.decode("utf-8")


def _read(r: _Reader, name: str) -> Any:
    values: dict[str, Any] = {}
    for f in fields_of(name):
        if f.array == SCALAR:
            n = None
        elif f.array == FIXED:
            n = f.capacity
        else:
            (n,) = r.take("I", 4)
            if f.capacity and n > f.capacity:
                raise ValueError(f"{name}.{f.name}: {n} elements, bound {f.capacity}")
        if f.nested:
            v: Any = _read(r, f.base) if n is None else [_read(r, f.base) for _ in range(n)]
        elif f.base in ("string", "wstring"):
            v = r.string() if n is None else [r.string() for _ in range(n)]
        else:
            fmt, size = PRIMITIVES[f.base]
            v = r.take(fmt, size)[0] if n is None else list(r.take(fmt, size, n))
        values[f.name] = v
    return struct_of(name)(**values)


def decode(name: str, data: bytes) -> Any:
    """The message (types.py's struct) a CDR payload holds; ValueError on a payload that is
    not CDR_LE, is truncated or breaks a bound (struct.error is turned into it too)."""
    try:
        return _read(_Reader(bytes(data)), name)
    except (struct.error, UnicodeDecodeError) as exc:
        raise ValueError(f"CDR: {exc}") from exc
