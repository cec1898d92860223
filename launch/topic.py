"""``zfleet topic list | info | echo | hz | pub``: look at and poke the fleet's topics from a shell.

Fleet payloads are msgpack-encoded msgspec Structs; ``echo`` decodes them by key pattern
(``state/*`` -> VehicleState, ``shared/*`` -> SharedState, ...) or by ``--type``, and prints one
JSON object per line: ``{"kind": "sample", "key", "writer", "data"}`` for a sample (the writer
named by its node) and, with ``--events``, ``{"kind": "event", "event", "policy", ...}`` for a
QoS event. ``pub`` validates its JSON against
the type the same way and exits 2 naming the bad field.
"""

from __future__ import annotations

import argparse
import json
import sys
import threading
import time
from typing import Any

import msgspec

from zfleet.middleware.dds.qos import (
    Durability,
    History,
    Liveliness,
    Ownership,
    QoSProfile,
    Reliability,
)
from zfleet.middleware.fleet import messages as m
from zfleet.middleware.fleet.exitcodes import ExitCode
from zfleet.middleware.fleet.topics import PROFILES

from .errors import add_zenoh_flags, session_from_args

TYPES: dict[str, type[msgspec.Struct]] = {
    t.__name__: t
    for t in (
        m.VehicleState,
        m.SharedState,
        m.Command,
        m.Obstacles,
        m.ClockTick,
        m.WorldStatus,
        m.MetricsSample,
        m.ScenarioSummary,
        m.AgentDiag,
        m.States,
        m.Commands,
        m.SharedStates,
    )
}
# (key fragment, type): the first fragment found in a key decides.
KEY_TYPES: tuple[tuple[str, type[msgspec.Struct]], ...] = (
    ("/batch/states/", m.States),
    ("/batch/cmds/", m.Commands),
    ("/batch/shares/", m.SharedStates),  # a host's batches (agents/host.py)
    ("/state/", m.VehicleState),
    ("/shared/", m.SharedState),
    ("/cmd/", m.Command),
    ("/world/obstacles", m.Obstacles),
    ("/world/clock", m.ClockTick),
    ("/world/status", m.WorldStatus),
    ("/world/scenario", m.ScenarioSummary),
    ("/metrics", m.MetricsSample),
    ("/diag/", m.AgentDiag),
)


def type_for_key(key: str) -> type[msgspec.Struct] | None:
    """The fleet message type published on ``key``, by key pattern (None if unknown)."""
    for fragment, tp in KEY_TYPES:
        if fragment in key:
            return tp
    return None


def _type_arg(name: str | None) -> type[msgspec.Struct] | None:
    if name is None:
        return None
    try:
        return TYPES[name]
    except KeyError:
        known = ", ".join(TYPES)
        raise ValueError(f"--type {name!r} is not a fleet type; known: {known}") from None


def qos_from_args(args: argparse.Namespace, base: QoSProfile) -> QoSProfile:
    """A QoSProfile from ``--qos`` (a named base profile) and the per-policy flags."""
    q = PROFILES[args.qos] if args.qos else base
    ch: dict[str, Any] = {}
    if args.durability:
        ch["durability"] = Durability(args.durability.upper())
    if args.reliability:
        ch["reliability"] = Reliability(args.reliability.upper())
    if args.history:
        kind, _, n = args.history.partition(":")
        if kind == "keep_all":
            ch["history"] = History.KEEP_ALL
        elif kind == "keep_last":
            ch["history"], ch["depth"] = History.KEEP_LAST, int(n or 1)
        else:
            raise ValueError(f"--history {args.history!r}: expected keep_last:N or keep_all")
    if args.ownership:
        ch["ownership"] = Ownership(args.ownership.upper())
    if args.strength is not None:
        ch["ownership_strength"] = args.strength
    for name in ("deadline", "lifespan", "lease"):
        if getattr(args, name) is not None:
            ch[name] = getattr(args, name)
    if args.lease is not None:
        ch["liveliness"] = Liveliness.MANUAL_BY_TOPIC
    return q.replace(**ch) if ch else q


def _qos_flags(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("qos (DDS policies; given none, echo adapts to the writers)")
    g.add_argument("--qos", choices=sorted(PROFILES), help="named base profile (docs/QOS.md)")
    g.add_argument(
        "--durability",
        choices=["volatile", "transient_local"],
        help="transient_local: a late joiner gets the writer's history",
    )
    g.add_argument(
        "--reliability",
        choices=["best_effort", "reliable"],
        help="reliable: gaps are reported as sample_lost",
    )
    g.add_argument("--history", metavar="keep_last:N|keep_all", help="history and depth")
    g.add_argument(
        "--ownership",
        choices=["shared", "exclusive"],
        help="exclusive: only the strongest writer of a key is heard",
    )
    g.add_argument(
        "--strength",
        type=int,
        metavar="N",
        help="ownership strength (pub: SIGUSR1 / SIGUSR2 add / take 1 while running)",
    )
    g.add_argument(
        "--deadline", type=float, metavar="S", help="longest gap between two samples of a key"
    )
    g.add_argument(
        "--lifespan", type=float, metavar="S", help="samples older than this are not delivered"
    )
    g.add_argument("--lease", type=float, metavar="S", help="MANUAL_BY_TOPIC liveliness lease")


def _node(args: argparse.Namespace, name: str):  # noqa: ANN202 - Node
    from zfleet.middleware.dds.pubsub import Node

    return Node(session_from_args(args), name)


def _print(obj: dict[str, Any], lock: threading.Lock) -> None:
    line = json.dumps(obj, default=str)
    with lock:
        sys.stdout.write(line + "\n")
        sys.stdout.flush()


def _round(value: Any, digits: int) -> Any:
    """Floats rounded for a human (``--raw`` keeps them as they came)."""
    if isinstance(value, float):
        return round(value, digits)
    if isinstance(value, list | tuple):
        return [_round(v, digits) for v in value]
    if isinstance(value, dict):
        return {k: _round(v, digits) for k, v in value.items()}
    return value


def field_of(data: Any, path: str) -> Any:
    """``data`` at a dotted ``path`` (``position.0``, ``ids.2``); KeyError naming the part."""
    node = data
    for part in (p for p in path.split(".") if p):
        if isinstance(node, dict) and part in node:
            node = node[part]
        elif (
            isinstance(node, list | tuple)
            and part.lstrip("-").isdigit()
            and -len(node) <= int(part) < len(node)
        ):
            node = node[int(part)]
        else:
            raise KeyError(f"--field {path!r}: no {part!r} in this sample")
    return node


def decode_sample(raw: Any, key: str, forced: type[msgspec.Struct] | None) -> Any:
    """A received payload as builtins, decoded as its fleet type where the key says which."""
    tp = forced or type_for_key(key)
    if tp is None:
        return msgspec.to_builtins(raw, enc_hook=repr)
    try:
        return msgspec.to_builtins(msgspec.convert(raw, tp))
    except msgspec.ValidationError as exc:
        return {"undecodable": str(exc), "raw": msgspec.to_builtins(raw, enc_hook=repr)}


def _user_qos(args: argparse.Namespace) -> bool:
    return any(
        getattr(args, n, None) is not None
        for n in (
            "qos",
            "durability",
            "reliability",
            "history",
            "ownership",
            "strength",
            "deadline",
            "lifespan",
            "lease",
        )
    )


def cmd_echo(args: argparse.Namespace) -> int:
    """Print samples and QoS events on KEY as JSON lines (exactly ``--count`` samples)."""
    from .introspect import adapted_reader_qos, qos_summary, snapshot

    if args.once:
        args.count = 1
    if args.count < 0:
        print(f"zfleet topic echo: --count {args.count}: must be >= 0", file=sys.stderr)
        return ExitCode.USAGE
    try:
        forced = _type_arg(args.type)
        qos = qos_from_args(args, QoSProfile(reliability=Reliability.BEST_EFFORT))
    except ValueError as exc:
        print(f"zfleet topic echo: {exc}", file=sys.stderr)
        return ExitCode.USAGE
    lock = threading.Lock()
    done = threading.Event()
    count = [0]
    graph: list[Any] = []

    def on_sample(raw: Any, info: Any) -> None:
        data = decode_sample(raw, info.key, forced)
        if args.field:
            try:
                data = field_of(data, args.field)
            except KeyError as exc:
                data = {"missing": str(exc.args[0])}
        if not args.raw:
            data = _round(data, args.digits)
        with lock:  # callbacks of several keys may race: never print past --count
            if args.count and count[0] >= args.count:
                return
            count[0] += 1
            last = bool(args.count) and count[0] >= args.count
            if args.field:
                line = json.dumps(data, default=str) if not isinstance(data, str) else data
            else:
                writer = graph[0].name(info.writer) if graph and info.writer else info.writer
                line = json.dumps(
                    {"kind": "sample", "key": info.key, "writer": writer, "data": data}, default=str
                )
            sys.stdout.write(line + "\n")
            sys.stdout.flush()
        if last:
            done.set()

    def on_event(ev: Any) -> None:
        body = msgspec.to_builtins(ev)
        if graph and isinstance(body.get("remote"), str):
            body["remote"] = graph[0].name(body["remote"])
        if args.events:
            _print({"kind": "event", **body}, lock)

    node = _node(args, "topic-echo")
    try:
        if not _user_qos(args):  # adapt to the writers, as ros2 topic echo does
            graph.append(snapshot(node.session, args.key, timeout=0.5, attempts=1))
            writers = graph[0].writers() if graph else []
            qos = adapted_reader_qos(writers, qos)
            if writers and args.verbose_qos:
                print(f"zfleet topic echo: reader QoS {qos_summary(qos)}", file=sys.stderr)
        node.subscriber(args.key, Any, qos, on_event=on_event, info_callback=on_sample)
        try:
            done.wait(args.timeout)
        except KeyboardInterrupt:
            return 130
    finally:
        node.close()
    if args.count and count[0] < args.count:
        print(
            f"zfleet topic echo: {count[0]}/{args.count} samples in {args.timeout} s",
            file=sys.stderr,
        )
        return ExitCode.FAILED
    return ExitCode.OK


def cmd_pub(args: argparse.Namespace) -> int:
    """Publish a JSON value (validated against the key's fleet type) msgpack-encoded."""
    text = args.data if args.data is not None else args.json
    if text is None:
        print("zfleet topic pub: give the value as JSON (positional or --data)", file=sys.stderr)
        return ExitCode.USAGE
    try:
        tp = _type_arg(args.type) or type_for_key(args.key)
        value: Any = msgspec.json.decode(text, type=tp) if tp else msgspec.json.decode(text)
        qos = qos_from_args(args, QoSProfile())
    except (msgspec.ValidationError, msgspec.DecodeError, ValueError) as exc:
        what = tp.__name__ if tp else "JSON"
        print(f"zfleet topic pub: bad {what} for {args.key}: {exc}", file=sys.stderr)
        return ExitCode.USAGE
    node = _node(args, "topic-pub")
    try:
        pub = node.publisher(args.key, qos)
        _strength_signals(pub)
        time.sleep(args.wait)  # let subscribers' declarations reach us
        n = 0
        period = 1.0 / args.rate if args.rate else 0.0
        next_t = time.monotonic()
        while not args.count or n < args.count:
            pub.put(value)
            n += 1
            if not period:
                if args.count and n < args.count:
                    continue
                break
            next_t += period
            time.sleep(max(0.0, next_t - time.monotonic()))
        time.sleep(0.1)  # let the last sample leave before closing
    except KeyboardInterrupt:
        return 130
    finally:
        node.close()
    return ExitCode.OK


def _strength_signals(pub: Any) -> None:
    """SIGUSR1 / SIGUSR2 raise / lower the writer's ownership strength by 1 while it runs
    (DDS allows OWNERSHIP_STRENGTH to change on a live writer); each change is printed on
    stderr. Readers re-arbitrate on the writer's next sample."""
    import signal

    def change(delta: int) -> Any:
        def handler(_sig: int, _frame: Any) -> None:
            strength = pub.qos.ownership_strength + delta
            pub.set_ownership_strength(strength)
            print(f"zfleet topic pub: ownership strength {strength}", file=sys.stderr, flush=True)

        return handler

    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGUSR1, change(+1))
        signal.signal(signal.SIGUSR2, change(-1))


def cmd_list(args: argparse.Namespace) -> int:
    """List the fleet's keys with their type and writer / reader counts (``-v``: QoS too)."""
    from .introspect import qos_summary, snapshot

    node = _node(args, "topic-list")
    try:
        graph = snapshot(node.session, args.key, timeout=args.duration)
    except KeyboardInterrupt:
        return 130
    finally:
        node.close()
    for key in graph.keys():
        tp = type_for_key(key)
        ws, rs = graph.writers(key), graph.readers(key)
        line = f"{key} [{tp.__name__ if tp else '?'}] {len(ws)} writer(s), {len(rs)} reader(s)"
        if args.detail:
            qos = sorted({qos_summary(w.qos) for w in ws})
            line += f"  {'; '.join(qos) or '-'}"
        print(line)
    return ExitCode.OK


def cmd_info(args: argparse.Namespace) -> int:
    """``ros2 topic info [-v]``: a key's type, writers and readers (``-v``: node and QoS)."""
    from .introspect import qos_words, snapshot

    node = _node(args, "topic-info")
    try:
        graph = snapshot(node.session, args.key, timeout=args.duration)
    finally:
        node.close()
    keys = graph.keys()
    if not keys:
        print(f"zfleet topic info: no writer or reader on {args.key!r}", file=sys.stderr)
        return ExitCode.FAILED
    for i, key in enumerate(keys):
        if i:
            print()
        tp = type_for_key(key)
        print(f"Key: {key}\nType: {tp.__name__ if tp else 'unknown'}")
        ws, rs = graph.writers(key), graph.readers(key)
        print(f"Publisher count: {len(ws)}\nSubscription count: {len(rs)}")
        if not args.detail:
            continue
        for ep in (*ws, *rs):
            print(f"\nNode name: {ep.node}")
            print(f"Endpoint type: {'PUBLISHER' if ep.role == 'w' else 'SUBSCRIPTION'}")
            print(f"GID: {ep.entity}\nQoS profile:")
            for policy, value in qos_words(ep.qos):
                print(f"  {policy}: {value}")
    return ExitCode.OK


def period_stats(stamps: list[float]) -> tuple[float, float, float, float] | None:
    """(rate Hz, min, max, std of the period s) of arrival times, or None below two."""
    if len(stamps) < 2:
        return None
    periods = [b - a for a, b in zip(stamps, stamps[1:], strict=False)]
    mean = sum(periods) / len(periods)
    var = sum((p - mean) ** 2 for p in periods) / len(periods)
    rate = 1.0 / mean if mean > 0 else float("inf")
    return rate, min(periods), max(periods), var**0.5


def cmd_hz(args: argparse.Namespace) -> int:
    """``ros2 topic hz``: rate and period statistics of KEY over a sliding window."""
    from collections import deque

    stamps: dict[str, deque[float]] = {}
    lock = threading.Lock()

    def on_sample(_raw: Any, info: Any) -> None:
        now = time.monotonic()
        with lock:
            stamps.setdefault(info.key, deque(maxlen=args.window)).append(now)

    node = _node(args, "topic-hz")
    reports = 0
    try:
        node.subscriber(
            args.key,
            msgspec.Raw,
            QoSProfile(reliability=Reliability.BEST_EFFORT),
            info_callback=on_sample,
        )
        end = time.monotonic() + args.duration if args.duration else None
        while end is None or time.monotonic() < end:
            time.sleep(args.period)
            with lock:
                snap = {k: list(v) for k, v in stamps.items()}
            if not snap:
                print("no new messages", flush=True)
            for key, ts in sorted(snap.items()):
                st = period_stats(ts)
                if st is None:
                    continue
                rate, lo, hi, sd = st
                label = f"{key}: " if len(snap) > 1 or args.key != key else ""
                print(
                    f"{label}average rate: {rate:.3f}\n\tmin: {lo:.6f}s max: {hi:.6f}s "
                    f"std dev: {sd:.6f}s window: {len(ts)}",
                    flush=True,
                )
                reports += 1
    except KeyboardInterrupt:
        pass
    finally:
        node.close()
    return ExitCode.OK if reports else ExitCode.FAILED


def add_parser(subparsers: Any) -> None:
    """Add ``zfleet topic {list,info,echo,hz,pub}``."""
    p = subparsers.add_parser("topic", help="list / info / echo / hz / pub topics")
    sub = p.add_subparsers(dest="topic_verb", required=True)

    e = sub.add_parser(
        "echo",
        help="print samples and QoS events on KEY as JSON lines",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
        description="Print what is published on KEY. With no QoS flag the reader "
        "adapts to the writers it discovers (latched topics are echoed at once).",
    )
    e.add_argument("key", metavar="KEY", help="key expression, e.g. zfleet/default/state/*")
    e.add_argument(
        "--type",
        metavar="NAME",
        help=f"decode as this type ({', '.join(TYPES)}); by default the key decides",
    )
    e.add_argument(
        "--count",
        type=int,
        default=0,
        metavar="N",
        help="print exactly N samples, then exit (0: until interrupted)",
    )
    e.add_argument("--once", action="store_true", help="print one sample and exit (--count 1)")
    e.add_argument("--field", metavar="PATH", help="print only this field, e.g. position.2")
    e.add_argument("--raw", action="store_true", help="do not round numbers")
    e.add_argument(
        "--digits", type=int, default=4, metavar="N", help="decimals numbers are rounded to"
    )
    e.add_argument(
        "--timeout",
        type=float,
        default=None,
        metavar="S",
        help="give up after S seconds (exit 1 if --count was not reached)",
    )
    e.add_argument(
        "--events",
        action="store_true",
        help="also print QoS events (deadline missed, sample lost, ...) as JSON lines "
        "with kind 'event'; they never count towards --count",
    )
    e.add_argument(
        "--verbose-qos", action="store_true", help="print the reader QoS adapted to the writers"
    )
    _qos_flags(e)
    add_zenoh_flags(e)
    e.set_defaults(func=cmd_echo)

    q = sub.add_parser(
        "pub",
        help="publish a JSON value (validated) msgpack-encoded",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    q.add_argument("key", metavar="KEY", help="key to publish on (its fleet type validates)")
    q.add_argument("json", nargs="?", metavar="JSON", help="the value (or --data)")
    q.add_argument("--data", metavar="JSON", help="the value as JSON")
    q.add_argument("--type", metavar="NAME", help="validate as this type (default: by key)")
    q.add_argument(
        "--rate",
        type=float,
        default=0.0,
        metavar="HZ",
        help="publish repeatedly at this rate (0: --count samples back to back)",
    )
    q.add_argument("--count", type=int, default=1, metavar="N", help="0 = until interrupted")
    q.add_argument(
        "--wait", type=float, default=0.5, metavar="S", help="wait before the first put (discovery)"
    )
    _qos_flags(q)
    add_zenoh_flags(q)
    q.set_defaults(func=cmd_pub)

    ls = sub.add_parser(
        "list",
        help="keys with their type and writer / reader counts",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    ls.add_argument(
        "key", nargs="?", default="zfleet/**", metavar="KEY", help="key expression to list"
    )
    ls.add_argument(
        "-v", "--verbose", dest="detail", action="store_true", help="add the writers' QoS"
    )
    ls.add_argument(
        "--duration",
        type=float,
        default=1.0,
        metavar="S",
        help="how long to wait for the discovery replies",
    )
    add_zenoh_flags(ls)
    ls.set_defaults(func=cmd_list)

    i = sub.add_parser(
        "info",
        help="a key's type, writers and readers (-v: node and QoS)",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    i.add_argument("key", metavar="KEY", help="key (or key expression)")
    i.add_argument(
        "-v",
        "--verbose",
        dest="detail",
        action="store_true",
        help="each writer and reader with its node and QoS in DDS words",
    )
    i.add_argument(
        "--duration",
        type=float,
        default=1.0,
        metavar="S",
        help="how long to wait for the discovery replies",
    )
    add_zenoh_flags(i)
    i.set_defaults(func=cmd_info)

    h = sub.add_parser(
        "hz",
        help="rate and period statistics of KEY",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    h.add_argument("key", metavar="KEY", help="key expression (one line per key)")
    h.add_argument(
        "--window",
        type=int,
        default=10000,
        metavar="N",
        help="samples the statistics are computed over",
    )
    h.add_argument("--period", type=float, default=1.0, metavar="S", help="print every S s")
    h.add_argument(
        "--duration",
        type=float,
        default=0.0,
        metavar="S",
        help="stop after S s (0: until interrupted)",
    )
    add_zenoh_flags(h)
    h.set_defaults(func=cmd_hz)
