"""``zfleet chaos``: inject faults into a running fleet through its control key.

Link faults (drop, delay, partition) are applied by every process of the fleet from a common
sim time (the fleet's current time plus a short lead, so all of them switch on the same tick);
kill and freeze are executed by the launcher, which holds the pids.

The request passes the gate of every process (``messages.gate_chaos``: the Fault's value types
and ``check_fault``) here first, and the world answers it (``ChaosReply`` on
``world/chaos``): accepted, or refused with the field and value at fault, printed on one line.
Exit codes: 0 accepted by the world, 1 no fleet answered (no router reachable, no clock seen,
or no reply from the world), 2 bad arguments or refused by the world.
"""

from __future__ import annotations

import argparse
import secrets
import threading
import time

import msgspec

from zfleet.middleware.dds.pubsub import Node
from zfleet.middleware.dds.qos import CONTROL, SENSOR_DATA
from zfleet.middleware.fleet.exitcodes import ExitCode
from zfleet.middleware.fleet.faults import Fault
from zfleet.middleware.fleet.keys import FleetKeys, check_name
from zfleet.middleware.fleet.messages import (
    ChaosEnvelope,
    ChaosReply,
    ChaosRequest,
    ClockTick,
    gate_chaos,
)

from .errors import UsageError, open_cli_session

LEAD_S = 0.5
REPLY_WAIT_S = 5.0  # how long to wait for the world's ChaosReply


def gate(fault: Fault, origin: str = "chaos", request_id: str = "0") -> ChaosRequest:
    """The request for ``fault`` if it passes the gate the world and every agent apply (a
    Fault built in Python skips its decoder's bounds: encode it and decode it as they do),
    else UsageError with the problem (field and value)."""
    env = ChaosEnvelope(
        fault=msgspec.Raw(msgspec.msgpack.encode(fault)), origin=origin, request_id=request_id
    )
    req, problem = gate_chaos(env)
    if req is None:
        raise UsageError(problem)
    return req


class ReplyWaiter:
    """Collects the world's ChaosReply to one request id (subscribe before sending)."""

    def __init__(self, node: Node, keys: FleetKeys, request_id: str) -> None:
        self.request_id = request_id
        self._got = threading.Event()
        self.reply: ChaosReply | None = None
        node.subscriber(keys.chaos_reply, ChaosReply, CONTROL, self._on_reply)

    def _on_reply(self, msg: ChaosReply, _key: str) -> None:
        if msg.request_id == self.request_id and self.reply is None:
            self.reply = msg
            self._got.set()

    def wait(self, timeout: float) -> ChaosReply | None:
        self._got.wait(timeout)
        return self.reply


def _fault(args: argparse.Namespace, start: float) -> Fault:
    span = float("inf") if args.for_ is None else args.for_
    if args.action == "drop":
        return Fault(
            kind="drop", links=tuple(args.targets), rate=args.rate, start=start, duration=span
        )
    if args.action == "delay":
        return Fault(
            kind="delay",
            links=tuple(args.targets),
            delay=args.delay,
            jitter=args.jitter,
            start=start,
            duration=span,
        )
    if args.action == "partition":
        return Fault(kind="partition", agents=tuple(args.targets), start=start, duration=span)
    if args.action == "kill":
        return Fault(kind="crash", agents=tuple(args.targets), start=start)
    return Fault(
        kind="freeze",
        agents=tuple(args.targets),
        start=start,
        duration=5.0 if args.for_ is None else args.for_,
    )


def cmd_chaos(args: argparse.Namespace) -> int:
    try:
        check_name(args.fleet, "fleet")
        gate(_fault(args, 0.0))
    except (UsageError, ValueError) as exc:
        raise UsageError(f"chaos {args.action}: {exc}") from None
    keys = FleetKeys(args.fleet)
    request_id = secrets.token_hex(8)
    session = open_cli_session(
        "client", connect=args.connect or (), config_file=args.zenoh_config, fleet=args.fleet
    )
    node = Node(session, "chaos")
    try:
        seen = threading.Event()
        now: list[float] = [0.0]

        def on_clock(msg: ClockTick, _key: str) -> None:
            now[0] = msg.t
            seen.set()

        node.subscriber(keys.clock, ClockTick, SENSOR_DATA, on_clock)
        replies = ReplyWaiter(node, keys, request_id)
        pub = node.publisher(keys.chaos, CONTROL)
        if not seen.wait(args.wait):
            print(
                f"zfleet chaos: no clock on {keys.clock} within {args.wait:g} s: "
                "is a fleet running there?"
            )
            return ExitCode.FAILED
        time.sleep(0.2)  # let the publisher's declaration reach every subscriber
        try:
            req = gate(_fault(args, now[0] + LEAD_S), request_id=request_id)
        except UsageError as exc:  # e.g. the fleet's clock is past the last start allowed
            raise UsageError(f"chaos {args.action}: {exc}") from None
        pub.put(req)
        fault = req.fault
        reply = replies.wait(args.reply_wait)
        if reply is None:
            print(
                f"zfleet chaos: sent, but no reply from the world on {keys.chaos_reply} "
                f"within {args.reply_wait:g} s"
            )
            return ExitCode.FAILED
        if not reply.accepted:
            raise UsageError(f"chaos {args.action}: refused by the world: {reply.problem}")
        span = "" if fault.duration == float("inf") else f" for {fault.duration:g} s"
        print(
            f"zfleet chaos: {fault.kind} {', '.join(fault.links or fault.agents)} from "
            f"t={fault.start:.2f} s{span}: accepted by the world"
        )
        return ExitCode.OK
    finally:
        node.close()


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "chaos",
        help="inject a fault into a running fleet (drop, delay, partition, kill, freeze)",
        description="Examples: zfleet chaos drop 'auv1->auv2' --rate 0.5 --for 5 ; "
        "zfleet chaos partition uav1 --for 3 ; zfleet chaos kill auv3 ; "
        "zfleet chaos freeze auv2 --for 4",
    )
    p.add_argument(
        "action",
        choices=["drop", "delay", "partition", "kill", "freeze"],
        help="the fault to inject",
    )
    p.add_argument(
        "targets",
        nargs="+",
        metavar="TARGET",
        help="'src->dst' link patterns (drop, delay) or node names",
    )
    p.add_argument("--rate", type=float, default=1.0, help="drop probability")
    p.add_argument("--delay", type=float, default=0.1, help="delay in s")
    p.add_argument("--jitter", type=float, default=0.0, help="extra uniform delay in s")
    p.add_argument(
        "--for",
        dest="for_",
        type=float,
        metavar="S",
        help="sim seconds the fault lasts (freeze: wall seconds; default: forever, freeze 5)",
    )
    p.add_argument(
        "--connect",
        action="append",
        metavar="EP",
        help="the fleet's router endpoint (printed by zfleet run; default: the "
        "newest running zfleet run)",
    )
    p.add_argument(
        "--zenoh-config",
        metavar="FILE",
        help="zenoh JSON5 config to start from; against `zfleet run --secure`: "
        "<run>/secure/zenoh-operator.json5 (the only identity allowed to put "
        "on control/chaos)",
    )
    p.add_argument(
        "--fleet",
        default="default",
        help="fleet name (the scenario's `fleet`, the key-expression prefix)",
    )
    p.add_argument(
        "--wait",
        type=float,
        default=10.0,
        metavar="S",
        help="seconds to wait for the fleet's clock before giving up (exit 1)",
    )
    p.add_argument(
        "--reply-wait",
        type=float,
        default=REPLY_WAIT_S,
        metavar="S",
        help="seconds to wait for the world's answer",
    )
    p.set_defaults(func=cmd_chaos)
