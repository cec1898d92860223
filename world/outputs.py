"""Run files written atomically (temp file in the same folder + rename), and what a run does
when it cannot write them: one :class:`OutputError` line, a ``PARTIAL`` marker."""

from __future__ import annotations

import io
import json
import os
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from .rundir import PARTIAL as PARTIAL_NAME  # the run-folder contract's marker file


class OutputError(Exception):
    """A run file could not be written (disk full, permissions, a bad ``--out``): one line
    naming the path and the reason, exit code 1."""


def output_error(path: Path, exc: OSError) -> OutputError:
    """The one-line error for ``exc`` raised while writing ``path``."""
    why = exc.strerror or type(exc).__name__
    where = exc.filename or path
    return OutputError(f"cannot write {where}: {why}")


def mark_partial(out_dir: Path, reason: str) -> bool:
    """Leave ``PARTIAL`` (with ``reason``) in ``out_dir``: whatever else is there is
    incomplete. Best effort on a full disk: the empty file alone still marks the folder.
    Returns whether the marker exists."""
    path = out_dir / PARTIAL_NAME
    try:
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
    except OSError:
        return False
    try:
        os.write(fd, (reason.replace("\n", " ") + "\n").encode())
    except OSError:
        pass
    finally:
        os.close(fd)
    return True


def atomic_write_bytes(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` so that readers see the old file or the whole new one; the
    file is world-readable (0644, not mkstemp's 0600: a report is read by other users and by
    the compose images' runtime user). The one atomic writer of zfleet's outputs."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def write_text(path: Path, text: str) -> None:
    """Write ``text`` (UTF-8) atomically, world-readable (:func:`atomic_write_bytes`)."""
    atomic_write_bytes(path, text.encode("utf-8"))


def _json_default(obj: Any) -> Any:
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")


def _finite_or_none(obj: Any) -> Any:
    if isinstance(obj, float) and not np.isfinite(obj):
        return None
    if isinstance(obj, dict):
        return {k: _finite_or_none(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_finite_or_none(v) for v in obj]
    return obj


def write_json(path: Path, data: dict[str, Any]) -> None:
    """JSON with non-finite floats as null (strict JSON has no NaN / Infinity)."""
    text = json.dumps(_finite_or_none(data), indent=2, default=_json_default, sort_keys=False)
    atomic_write_bytes(path, (text + "\n").encode())


def write_npz(path: Path, arrays: dict[str, np.ndarray]) -> None:
    buf = io.BytesIO()
    np.savez_compressed(buf, **arrays)  # type: ignore[arg-type]  # (numpy's stub: allow_pickle)
    atomic_write_bytes(path, buf.getvalue())
