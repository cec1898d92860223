"""``zfleet node list``: the fleet's processes, as ``ros2 node list`` shows nodes.

One line per node token (middleware/dds/nodeinfo.py): name, role, host, pid, and whether it is
alive (a token is withdrawn when its process ends or its session's lease expires, so a listed
node is live now; ``--watch`` prints the changes as they happen).
"""

from __future__ import annotations

import argparse
import sys
import threading
import time
from typing import Any

from zfleet.middleware.fleet.exitcodes import ExitCode

from .errors import add_zenoh_flags, open_cli_session


def format_node(info: Any, alive: bool = True) -> str:
    state = "alive" if alive else "gone"
    where = f"{info.host}:{info.pid}"
    return f"{info.name:<16} {info.role:<11} {where:<24} {state}"


def cmd_node_list(args: argparse.Namespace) -> int:
    """Print the fleet's nodes (name, role, host:pid, liveliness)."""
    from zfleet.middleware.dds.nodeinfo import WATCH_NODES, parse_node_token

    from .introspect import snapshot

    session = open_cli_session(
        args.zmode, connect=args.connect or (), config_file=args.zenoh_config
    )
    try:
        graph = snapshot(session, timeout=args.duration)
        infos = sorted(
            (i for group in graph.nodes.values() for i in group), key=lambda i: (i.role, i.name)
        )
        infos = [i for i in infos if args.all or i.role not in ("tool",)]
        print(f"{'NAME':<16} {'ROLE':<11} {'HOST:PID':<24} STATE")
        for info in infos:
            print(format_node(info))
        sys.stdout.flush()
        if not args.watch:
            return ExitCode.OK if infos else ExitCode.FAILED
        lock = threading.Lock()

        def on_token(sample: Any) -> None:
            try:
                info = parse_node_token(str(sample.key_expr))
            except ValueError:
                return
            with lock:
                print(format_node(info, str(sample.kind).endswith("PUT")), flush=True)

        sub = session.liveliness().declare_subscriber(WATCH_NODES, on_token)
        try:
            end = time.monotonic() + args.watch
            while time.monotonic() < end:
                time.sleep(0.2)
        except KeyboardInterrupt:
            pass
        finally:
            sub.undeclare()
        return ExitCode.OK
    finally:
        session.close()


def add_parser(subparsers: Any) -> None:
    """Add ``zfleet node list``."""
    p = subparsers.add_parser("node", help="the fleet's processes (node list)")
    sub = p.add_subparsers(dest="node_verb", required=True)
    ls = sub.add_parser(
        "list",
        help="name, role, host:pid and liveliness of every node",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    ls.add_argument(
        "--duration", type=float, default=1.0, metavar="S", help="how long to wait for the replies"
    )
    ls.add_argument("--all", action="store_true", help="include tools (topic echo, chaos, ...)")
    ls.add_argument(
        "--watch",
        type=float,
        default=0.0,
        metavar="S",
        help="then print nodes coming and going for S seconds",
    )
    add_zenoh_flags(ls)
    ls.set_defaults(func=cmd_node_list)
