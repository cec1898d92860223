"""Phrasing a refused value: the field path and the value, on one line.

msgspec's ValidationError says what was expected and where (``Expected `float` >= 0.0 - at
`$.fault.delay```) but not the value it got; a person fixing a file needs all three. These
helpers turn the error and the object that was decoded into ``(path, "problem, got VALUE")``,
used by the scenario loader and by the world when it refuses a runtime ChaosRequest.
"""

from __future__ import annotations

import math
import re
import types
import typing
from typing import Any

import msgspec

Path = tuple[str | int, ...]
_MISSING = object()
_AT = re.compile(r" - at `\$([^`]*)`$")
_AT_KEY = re.compile(r" - at `key` in `\$([^`]*)`$")
_PART = re.compile(r"\.([^.\[]+)|\[(\d+)\]|\['([^']*)'\]")
_PLAIN_KEY = re.compile(r"[A-Za-z0-9_-]+").fullmatch
PATH_MAX = 160  # characters of a field path in a message (a 5,000-deep path is not a line)
VALUE_MAX = 60  # characters of a value's repr in a message


def parse_path(text: str) -> Path:
    """msgspec's ``$.vehicles[2].start`` (without the ``$``) -> ``("vehicles", 2, "start")``."""
    return tuple(
        m.group(1)
        if m.group(1) is not None
        else int(m.group(2))
        if m.group(2) is not None
        else m.group(3)
        for m in _PART.finditer(text)
    )


def format_path(path: Path) -> str:
    """``("vehicles", 2, "start")`` -> ``vehicles[2].start`` (shortened past PATH_MAX)."""
    out = ""
    for p in path:
        if isinstance(p, int):
            out += f"[{p}]"
        elif not _PLAIN_KEY(p):  # a key with a newline, quote or dot stays one readable line
            out += f"[{show(p)}]"
        else:
            out += f".{p}" if out else p
        if len(out) > PATH_MAX:
            break
    return out if len(out) <= PATH_MAX else f"{out[:PATH_MAX]}... ({len(path)} levels)"


def lookup(obj: Any, path: Path) -> Any:
    """The value at ``path`` in nested dicts / lists, or ``MISSING``."""
    for p in path:
        try:
            obj = obj[p]
        except (KeyError, IndexError, TypeError):
            return _MISSING
    return obj


MISSING = _MISSING


def too_deep(obj: Any, limit: int) -> Path | None:
    """The path of the first container nested more than ``limit`` levels deep in ``obj``, or
    None; iterative, so a 5,000-deep value cannot exhaust the stack while being checked."""
    stack: list[tuple[Any, Path]] = [(obj, ())]
    while stack:
        node, path = stack.pop()
        if len(path) > limit:
            return path[: limit + 1]
        if isinstance(node, dict):
            stack.extend((v, (*path, k)) for k, v in node.items())
        elif isinstance(node, list | tuple):
            stack.extend((v, (*path, i)) for i, v in enumerate(node))
    return None


def show(value: Any) -> str:
    """A short one-line repr: ``nan``, ``1e+308``, ``'aaaa...' (10000 characters)``,
    ``a list of 1025 items``."""
    if isinstance(value, float):
        return repr(value) if math.isfinite(value) else str(value)
    if isinstance(value, str):
        if len(value) > VALUE_MAX:
            return f"{value[:20]!r}... ({len(value)} characters)"
        return repr(value)
    if isinstance(value, list | tuple | dict):
        items = value.values() if isinstance(value, dict) else value
        what = (
            f"a table of {len(value)} keys"
            if isinstance(value, dict)
            else f"a list of {len(value)} items"
        )
        # repr only flat, short containers (a deep one would exhaust the stack in repr)
        if len(value) > 8 or any(isinstance(x, list | tuple | dict) for x in items):
            return what
        text = repr(value)
        return text if len(text) <= VALUE_MAX else what
    text = repr(value)
    return text if len(text) <= VALUE_MAX else f"{text[:VALUE_MAX]}..."


def _strip(tp: Any) -> Any:
    """The type under ``Annotated[...]`` and ``X | None``."""
    while True:
        origin = typing.get_origin(tp)
        if origin is typing.Annotated:
            tp = typing.get_args(tp)[0]
        elif origin in (typing.Union, types.UnionType):
            rest = [a for a in typing.get_args(tp) if a is not type(None)]
            if len(rest) != 1:
                return tp
            tp = rest[0]
        else:
            return tp


def _type_at(tp: Any, path: Path) -> Any:
    """The Python type found at ``path`` inside type ``tp`` (None if it cannot say)."""
    for part in path:
        tp = _strip(tp)
        if isinstance(tp, type) and issubclass(tp, msgspec.Struct):
            fields = {f.name: f.type for f in msgspec.structs.fields(tp)}
            if part not in fields:
                return None
            tp = fields[part]
            continue
        origin, args = typing.get_origin(tp), typing.get_args(tp)
        if origin is tuple and len(args) == 2 and args[1] is Ellipsis:
            tp = args[0]
        elif origin is tuple and isinstance(part, int) and part < len(args):
            tp = args[part]
        elif origin is dict:
            tp = args[1]
        else:
            return None
    return tp


def _bad_entry(table: Any, tp: Any, key_failed: bool) -> str | None:
    """The first key of dict ``table`` whose key (or value) type ``tp``'s dict rejects."""
    args = typing.get_args(_strip(tp))
    if not isinstance(table, dict) or len(args) != 2:
        return None
    want = args[0] if key_failed else args[1]
    for k, v in table.items():
        try:
            msgspec.convert(k if key_failed else v, want, strict=False)
        except (msgspec.ValidationError, RecursionError):
            return str(k)
    return None


def explain(exc: msgspec.ValidationError, obj: Any, typ: Any = None) -> tuple[Path, str]:
    """``(path, problem)`` of a ValidationError raised decoding ``obj`` (its builtins form)
    as ``typ``.

    The problem ends with ``got VALUE`` when the value at the path exists. An error raised by a
    ``__post_init__`` as ``"field: problem"`` is put at that field. msgspec does not name the
    key of a dict entry (``$.weights[...]``, ``at `key` in `$.weights```); with ``typ`` the
    entry is found by checking each one.
    """
    msg = str(exc)
    key_failed = False
    m = _AT_KEY.search(msg)
    if m:
        key_failed = True
    else:
        m = _AT.search(msg)
    text = m.group(1) if m else ""
    problem = msg[: m.start()] if m else msg
    if "[...]" in text or key_failed:
        head = text.split("[...]", 1)[0] if not key_failed else text
        path = parse_path(head)
        key = _bad_entry(lookup(obj, path), _type_at(typ, path), key_failed) if typ else None
        if key is None:
            return path, problem
        if key_failed:
            return path, f"{problem} (a key), got {show(key)}"
        path = (*path, key)
        rest = text.split("[...]", 1)[1]
        path = path + parse_path(rest.replace("[...]", "[0]")) if rest else path
    else:
        path = parse_path(text)
    head, sep, rest = problem.partition(": ")
    if sep and re.fullmatch(r"[A-Za-z_][\w.]*", head):  # a __post_init__ "field: problem"
        path = path + parse_path("." + head)
        return path, rest
    if problem.startswith(("Object missing required field", "Object contains unknown field")):
        return path, problem
    value = lookup(obj, path)
    if value is not _MISSING and "got " not in problem:
        problem = f"{problem}, got {show(value)}"
    return path, problem
