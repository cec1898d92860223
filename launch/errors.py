"""Errors the CLI turns into exit codes (kept apart from cli.py, which also runs as __main__)."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from typing import Any

# A tool verb's wait for its router: a dead endpoint must fail at once, not after Zenoh's 10 s.
TOOL_CONNECT_TIMEOUT_S = 2.0


class UsageError(Exception):
    """Bad input a person must fix; printed without a traceback, exit code 2."""


class SessionError(Exception):
    """No Zenoh session could be opened (e.g. no router reachable): one line, exit code 1."""


def resolve_connect(
    mode: str,
    connect: Sequence[str],
    config_file: object = None,
    fleet: str | None = None,
    quiet: bool = False,
) -> list[str]:
    """``--connect`` as given, or (a client with neither --connect nor a config file) the
    endpoint of the newest running ``zfleet run`` / ``zfleet router`` (launch/endpoints.py);
    SessionError naming where it looked when there is none."""
    if connect or mode != "client" or config_file is not None:
        return list(connect)
    from .endpoints import describe, find_endpoint, registry_dir

    found = find_endpoint(fleet)
    if found is None:
        raise SessionError(
            f"no running fleet found (no live router registered in "
            f"{registry_dir()}): start `zfleet run` or pass --connect EP"
        )
    endpoint, entry = found
    if not quiet:
        print(f"zfleet: connecting to {endpoint} of {describe(entry)}", file=sys.stderr)
    return [endpoint]


def open_cli_session(  # noqa: ANN201 - zenoh.Session, imported lazily
    mode: str,
    connect: Sequence[str] = (),
    *,
    connect_timeout_s: float | None = TOOL_CONNECT_TIMEOUT_S,
    fleet: str | None = None,
    **kwargs: Any,
):
    """``middleware.session.open_session`` for a CLI verb: a bad config (missing file, not
    JSON5, unknown key) raises UsageError, a session that cannot open SessionError (one line
    naming the endpoint). A client with no ``connect`` finds a running fleet
    (:func:`resolve_connect`); it gives up on its router after ``connect_timeout_s``."""
    from zfleet.middleware.dds.session import env_overrides, open_session

    endpoints = resolve_connect(mode, connect, kwargs.get("config_file"), fleet)
    overrides = dict(kwargs.pop("overrides", None) or {})
    try:  # the user's setting beats a tool default
        env_timeout = env_overrides().get("connect/timeout_ms")
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    if mode == "client" and connect_timeout_s and env_timeout is None:
        overrides.setdefault("connect/timeout_ms", int(connect_timeout_s * 1000))
    try:
        return open_session(
            mode,  # type: ignore[arg-type]
            connect=endpoints,
            overrides=overrides,
            **kwargs,
        )
    except (FileNotFoundError, ValueError) as exc:
        raise UsageError(str(exc)) from None
    except Exception as exc:  # zenoh.ZError: its text holds a Rust source location
        where = ", ".join(endpoints) or "the configured endpoints"
        if mode == "client":
            ms = (
                env_timeout
                if env_timeout is not None
                else overrides.get("connect/timeout_ms", 10_000)
            )
            secs = float(ms) / 1000
            raise SessionError(
                f"cannot reach a zenoh router at {where} within {secs:g} s"
            ) from None
        first = str(exc).split(" at ")[0].strip()
        raise SessionError(f"cannot open a zenoh {mode} session on {where}: {first}") from None


def session_from_args(  # noqa: ANN201 - zenoh.Session
    args: argparse.Namespace,
    connect_timeout_s: float | None = None,
    fleet_name: str | None = None,
):
    """The process's Zenoh session. ``connect_timeout_s`` (a client's wait for its router):
    tool verbs give up after 2 s (launch/errors.py), the world after 10 s, agents after the
    scenario's ``clock.start_timeout``: hundreds of sessions opening at once on a loaded
    machine take longer than 10 s to be accepted. With no ``--connect``, a client dials the
    newest running fleet (launch/endpoints.py). ``fleet_name``: a fleet session (world, agent,
    host), which takes the Zenoh id the launcher's router knows (middleware/fleet/isolation.py:
    readers outside the fleet get a DROP path)."""
    from zfleet.middleware.fleet.isolation import session_overrides

    timeout = connect_timeout_s if connect_timeout_s else TOOL_CONNECT_TIMEOUT_S
    overrides = session_overrides(fleet_name) if fleet_name is not None else None
    return open_cli_session(
        args.zmode,
        connect=args.connect or (),
        listen=args.listen or (),
        config_file=args.zenoh_config,
        connect_timeout_s=timeout,
        fleet=getattr(args, "fleet", None),
        overrides=overrides,
    )


def add_zenoh_flags(p: argparse.ArgumentParser, default_mode: str = "client") -> None:
    g = p.add_argument_group("zenoh")
    g.add_argument(
        "--connect",
        action="append",
        metavar="EP",
        help="endpoint to connect to, e.g. tcp/127.0.0.1:7447 (repeatable)",
    )
    g.add_argument("--listen", action="append", metavar="EP", help="endpoint to listen on")
    g.add_argument(
        "--zmode",
        choices=["client", "peer", "router"],
        default=default_mode,
        help=f"zenoh session mode (default {default_mode})",
    )
    g.add_argument("--zenoh-config", metavar="FILE", help="zenoh JSON5 config file to start from")
