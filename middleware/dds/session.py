"""Zenoh session factory: embedded router, peer or client; loopback and no multicast by default.

Precedence of settings: zfleet defaults < a Zenoh config file (``config_file``) <
``ZFLEET_ZENOH_OVERRIDES`` (environment) < explicit arguments (mode, connect, listen,
overrides).
"""

from __future__ import annotations

import json
import os
import socket
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, Literal

import zenoh

Mode = Literal["router", "peer", "client"]
# Zenoh config overrides for every session of this process and of the processes it starts, as
# a JSON object of key paths (e.g. {"transport/link/tx/lease": 60000}): how `zfleet run` hands
# a setting to all its children at once.
OVERRIDES_ENV = "ZFLEET_ZENOH_OVERRIDES"
DEFAULT_HOST = "127.0.0.1"
# Zenoh's async runtimes (rx, tx, acc, net, app) on two threads per process: one receives
# (and runs the direct callbacks, middleware/pubsub.direct), one does everything else. The
# default gives each runtime its own pool; on a small machine every message then wakes two or
# three threads of the receiving process, and each wake costs more than the work. Receiving
# stays apart from the rest: a callback waiting for the GIL must never stall the task an
# undeclare waits for (docs/adr/0004-threads.md). Set ZENOH_RUNTIME yourself to override (it is
# read when the first session of the process opens).
RUNTIME = (
    "(rx: (worker_threads: 1), acc: (handover: app), tx: (handover: app), "
    "net: (handover: app), app: (worker_threads: 1))"
)


# Transport settings that RELIABLE + KEEP_ALL (congestion control BLOCK: the `control` and
# `table6` profiles) needs to keep its promise through a router (docs/QOS.md "No silent loss"):
# - `wait_before_close`: how long a BLOCK message may wait for room in a link's queue before
#   Zenoh *closes that link* and drops everything queued on it. Zenoh's 5 s default cut a
#   reader that was slow but alive (0.5 ms per sample) and lost the tail of a burst. 60 s: a
#   reader making no progress for a minute is cut (its loss is then counted, by heartbeats);
#   a frozen or dead one is cut earlier by the transport lease (10 s) anyway.
# - TCP socket buffers: Linux grows a loopback receive buffer to 32 MB (tcp_rmem), so a burst
#   vanished into kernel buffers and the writer was never paced; the backlog then took longer
#   to drain than any wait_before_close. 256 kB per socket bounds the backlog to ~2,000 samples
#   of 130 bytes per hop, so a slow reader paces its writers (blocked puts, counted), as a
#   DDS writer is paced by its reader's acknowledgements.
FLOW_CONTROL: dict[str, Any] = {
    "transport/link/tx/queue/congestion_control/block/wait_before_close": 60_000_000,  # us
    "transport/link/tcp/so_rcvbuf": 262_144,
    "transport/link/tcp/so_sndbuf": 262_144,
}


def use_compact_runtime() -> None:
    """Make :data:`RUNTIME` Zenoh's runtime layout unless ZENOH_RUNTIME is already set."""
    os.environ.setdefault("ZENOH_RUNTIME", RUNTIME)


def free_port(host: str = DEFAULT_HOST) -> int:
    """A TCP port that is free on ``host`` right now."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])


def tcp_endpoint(port: int, host: str = DEFAULT_HOST) -> str:
    return f"tcp/{host}:{port}"


def env_overrides() -> dict[str, Any]:
    """The Zenoh settings of ``ZFLEET_ZENOH_OVERRIDES`` ({} if unset); ValueError naming the
    variable if it is not a JSON object."""
    env = os.environ.get(OVERRIDES_ENV)
    if not env:
        return {}
    try:
        extra = json.loads(env)
        if not isinstance(extra, dict):
            raise ValueError("not a JSON object")
    except ValueError as exc:
        raise ValueError(f"{OVERRIDES_ENV}={env!r}: {exc}") from None
    return extra


def make_config(
    mode: Mode = "client",
    *,
    connect: Sequence[str] = (),
    listen: Sequence[str] = (),
    multicast_scouting: bool = False,
    config_file: str | Path | None = None,
    overrides: Mapping[str, Any] | None = None,
) -> zenoh.Config:
    """Build a ``zenoh.Config``.

    Peers get a loopback listen endpoint when none is given (two listen-less peers behind one
    router exchange nothing); timestamping is on, which TRANSIENT_LOCAL caches need. Without a
    config file, :data:`FLOW_CONTROL` applies (a config file is taken as it is: set those keys
    in it to keep RELIABLE's guarantee).
    """
    if config_file is not None:
        path = Path(config_file)
        if not path.is_file():
            raise FileNotFoundError(f"zenoh config file {str(path)!r} does not exist")
        try:
            cfg = zenoh.Config.from_file(str(path))
        except Exception as exc:  # zenoh.ZError: not JSON5, or not a zenoh config
            raise ValueError(f"zenoh config file {str(path)!r}: {exc}") from None
    else:
        cfg = zenoh.Config()
    settings: dict[str, Any] = {} if config_file is not None else dict(FLOW_CONTROL)
    settings |= {
        "mode": mode,
        "scouting/multicast/enabled": multicast_scouting,
        "timestamping/enabled": True,
    }
    if connect:
        settings["connect/endpoints"] = list(connect)
    if listen:
        settings["listen/endpoints"] = list(listen)
    elif mode == "peer":
        settings["listen/endpoints"] = [tcp_endpoint(0)]
    if mode == "client":
        # A client with no router to reach fails at once instead of retrying forever.
        settings.setdefault("connect/timeout_ms", 10_000)
    settings.update(env_overrides())
    settings.update(overrides or {})
    for key, value in settings.items():
        try:
            cfg.insert_json5(key, json.dumps(value))
        except Exception as exc:  # zenoh raises ZError for unknown keys / bad values
            raise ValueError(f"zenoh config {key!r} = {value!r}: {exc}") from exc
    return cfg


def open_session(
    mode: Mode = "client",
    *,
    connect: Sequence[str] = (),
    listen: Sequence[str] = (),
    multicast_scouting: bool = False,
    config_file: str | Path | None = None,
    overrides: Mapping[str, Any] | None = None,
) -> zenoh.Session:
    """Open a Zenoh session (see :func:`make_config`). Close it explicitly when done.

    Clients and peers get the two-thread runtime (:data:`RUNTIME`); a router keeps Zenoh's
    default pools, since it forwards for every session of the fleet."""
    if mode != "router":
        use_compact_runtime()
    elif os.environ.get("ZENOH_RUNTIME") == RUNTIME:
        # inherited from a parent that opened a client (a test, a script): a router on one rx
        # worker stops routing for everyone while that worker closes a frozen peer's link
        # (Zenoh's TCP SO_LINGER of 10 s blocks in close(); docs/adr/0001-reader-isolation.md)
        del os.environ["ZENOH_RUNTIME"]
    return zenoh.open(
        make_config(
            mode,
            connect=connect,
            listen=listen,
            multicast_scouting=multicast_scouting,
            config_file=config_file,
            overrides=overrides,
        )
    )


def open_router(listen: Sequence[str] = (), **kwargs: Any) -> tuple[zenoh.Session, list[str]]:
    """Open an in-process Zenoh router; returns the session and the endpoints it listens on."""
    endpoints = list(listen) or [tcp_endpoint(free_port())]
    return open_session("router", listen=endpoints, **kwargs), endpoints
