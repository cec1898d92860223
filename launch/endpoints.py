"""Where the tools find a running fleet: a per-user registry of router endpoints.

``zfleet run`` and ``zfleet router`` write one JSON file per process into the registry folder
(:func:`registry_dir`) while they run and remove it when they stop; a tool verb (``topic``,
``node``, ``observe``, ``chaos``) given no ``--connect`` reads the live entries and dials the
newest one's endpoint. An entry whose process is gone (killed, crashed) is ignored and removed
by the next reader. ``--connect`` always wins.

Why a file and not Zenoh scouting: the fleet runs with multicast scouting off (a laptop on a
shared network must not join a stranger's fleet), and a file names the fleet and the run
folder too.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Sequence
from pathlib import Path

import msgspec

REGISTRY_ENV = "ZFLEET_RUNTIME_DIR"


class Entry(msgspec.Struct, frozen=True, kw_only=True):
    """One running router: who opened it and where it listens."""

    pid: int
    kind: str  # "run" (zfleet run's embedded router) or "router" (zfleet router)
    endpoints: tuple[str, ...]
    fleet: str | None = None
    run_dir: str | None = None
    started: float = 0.0  # time.time() at registration


def registry_dir() -> Path:
    """``$ZFLEET_RUNTIME_DIR``, else ``$XDG_RUNTIME_DIR/zfleet``, else ``/tmp/zfleet-<uid>``."""
    if os.environ.get(REGISTRY_ENV):
        return Path(os.environ[REGISTRY_ENV])
    if os.environ.get("XDG_RUNTIME_DIR"):
        return Path(os.environ["XDG_RUNTIME_DIR"]) / "zfleet"
    return Path(f"/tmp/zfleet-{os.getuid()}")


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # someone else's process with that pid: not ours
        return False
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split()[2] != "Z"
    except OSError:
        return True


def register(
    kind: str, endpoints: Sequence[str], fleet: str | None = None, run_dir: str | Path | None = None
) -> Callable[[], None]:
    """Register this process's router; returns the function that unregisters it. A folder
    that cannot be written is not an error: tools are then told to pass --connect."""
    folder = registry_dir()
    entry = Entry(
        pid=os.getpid(),
        kind=kind,
        endpoints=tuple(endpoints),
        fleet=fleet,
        run_dir=str(run_dir) if run_dir is not None else None,
        started=time.time(),
    )
    path = folder / f"{os.getpid()}.json"
    try:
        folder.mkdir(parents=True, exist_ok=True, mode=0o700)
        tmp = folder / f".{os.getpid()}.tmp"
        tmp.write_bytes(msgspec.json.encode(entry))
        tmp.replace(path)
    except OSError:
        return lambda: None

    def unregister() -> None:
        try:
            path.unlink(missing_ok=True)
        except OSError:
            pass

    return unregister


def live_entries(fleet: str | None = None) -> list[Entry]:
    """The registered routers whose process still runs, newest first (``fleet`` filters)."""
    folder = registry_dir()
    out: list[Entry] = []
    try:
        files = list(folder.glob("*.json"))
    except OSError:
        return out
    for f in files:
        try:
            entry = msgspec.json.decode(f.read_bytes(), type=Entry)
        except (OSError, msgspec.DecodeError, msgspec.ValidationError):
            continue
        if not _alive(entry.pid):
            f.unlink(missing_ok=True)
            continue
        if fleet is None or entry.fleet in (None, fleet):
            out.append(entry)
    return sorted(out, key=lambda e: e.started, reverse=True)


def find_endpoint(fleet: str | None = None) -> tuple[str, Entry] | None:
    """The endpoint a tool should dial with no ``--connect``: the newest live entry's first."""
    entries = live_entries(fleet)
    if not entries or not entries[0].endpoints:
        return None
    return entries[0].endpoints[0], entries[0]


def describe(entry: Entry) -> str:
    what = "zfleet run" if entry.kind == "run" else "zfleet router"
    fleet = f", fleet {entry.fleet!r}" if entry.fleet else ""
    return f"{what} (pid {entry.pid}{fleet})"
