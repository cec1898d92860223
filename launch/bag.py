"""``zfleet record`` / ``zfleet play``: the bus to an MCAP file and back.

``record`` subscribes to key expressions (default the whole fleet, ``zfleet/<fleet>/**``) and
writes every sample to an MCAP file (the ``mcap`` library): one channel per key, the sample's
bytes as they travelled (``message_encoding = "msgpack"``, so a replay is byte-exact) or, with
``--encoding json``, as JSON (what Foxglove Studio and ``mcap cat --json`` read), the fleet
type's JSON schema as the channel's schema (``jsonschema``), and in the channel metadata the
writers' QoS as discovered (``qos``: the discovery token form; ``qos_words``: DDS names) and the
zfleet type. Log and publish times are the receive time in ns since the epoch.

``play`` republishes a file: one publisher per channel with the recorded QoS, the recorded
gaps between samples divided by ``--rate`` (0: as fast as possible), so ``topic echo``, an
observer or a bridge driven by the replay sees what it saw live.

``--ros2`` adds, for every vehicle's state, a ROS 2 channel ``/zfleet/<fleet>/<id>/odom``:
``nav_msgs/msg/Odometry`` in CDR (``message_encoding = "cdr"``, a ``ros2msg`` schema), the same
message ``zfleet bridge dds`` publishes (map ENU, body FLU: docs/INTEROP.md), so ``ros2 bag``
and Foxglove users open the file with ROS tools. It needs cyclonedds (the ``ros`` or ``test``
extra) for the CDR structs; the fleet's own channels are written either way, and ``play``
republishes only those (a ROS channel has no fleet key).
"""

from __future__ import annotations

import argparse
import json
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import msgspec

from zfleet.middleware.fleet.exitcodes import ExitCode

from .errors import UsageError, add_zenoh_flags, open_cli_session

PROFILE = "zfleet"


def _schema_of(key: str) -> tuple[str, bytes]:
    from .topic import type_for_key

    tp = type_for_key(key)
    if tp is None:
        return "", b""
    return tp.__name__, json.dumps(msgspec.json.schema(tp)).encode()


class Recorder:
    """Writes samples to an MCAP file, a channel per key (thread-safe)."""

    def __init__(
        self,
        path: Path,
        encoding: str,
        qos_of: dict[str, tuple[str, str]],
        refresh: Callable[[], dict[str, tuple[str, str]]] | None = None,
        ros2: bool = False,
    ) -> None:
        """``qos_of``: key -> writer QoS known at the start; ``refresh`` re-reads discovery
        for a key first seen later (a writer declared after the recorder started), at most
        once a second. ``ros2``: also an Odometry channel per vehicle state (module doc)."""
        from mcap.writer import Writer

        self.path = path
        self.encoding = encoding
        self._file = open(path, "wb")  # noqa: SIM115 - closed in close()
        self._writer = Writer(self._file)
        self._writer.start(profile=PROFILE, library="zfleet")
        self._channels: dict[str, int] = {}
        self._schemas: dict[str, int] = {}
        self._seq: dict[str, int] = {}
        self._qos_of = qos_of
        self._refresh = refresh
        self._refreshed = 0.0
        self._lock = threading.Lock()
        self.count = 0
        self.errors = 0
        self._ros: Any = None  # launch.ros_types, when --ros2
        self._ros_channels: dict[str, int] = {}
        self._ros_schema = 0
        self.ros_count = 0
        if ros2:
            from zfleet.middleware.ros2.msgdefs import ros2msg

            from . import ros_types

            self._ros = ros_types
            self._ros_schema = self._writer.register_schema(
                name="nav_msgs/msg/Odometry",
                encoding="ros2msg",
                data=ros2msg("nav_msgs/msg/Odometry").encode(),
            )

    def _channel(self, key: str) -> int:
        cid = self._channels.get(key)
        if cid is not None:
            return cid
        name, schema = _schema_of(key)
        sid = 0
        if name:
            sid = self._schemas.get(name, 0)
            if not sid:
                sid = self._schemas[name] = self._writer.register_schema(
                    name=name, encoding="jsonschema", data=schema
                )
        if (
            key not in self._qos_of
            and self._refresh is not None
            and time.monotonic() - self._refreshed > 1.0
        ):
            self._refreshed = time.monotonic()
            self._qos_of.update(self._refresh())
        token, words = self._qos_of.get(key, ("", ""))
        meta = {"type": name or "unknown", "qos": token, "qos_words": words}
        cid = self._channels[key] = self._writer.register_channel(
            topic=key, message_encoding=self.encoding, schema_id=sid, metadata=meta
        )
        return cid

    def write(self, key: str, payload: bytes) -> None:
        now = time.time_ns()
        data = payload
        if self.encoding == "json":
            try:
                data = msgspec.json.encode(msgspec.msgpack.decode(payload))
            except (msgspec.DecodeError, TypeError, RecursionError):
                self.errors += 1
                return
        with self._lock:
            cid = self._channel(key)
            seq = self._seq[key] = self._seq.get(key, 0) + 1
            self._writer.add_message(
                channel_id=cid, log_time=now, data=data, publish_time=now, sequence=seq
            )
            self.count += 1
            if self._ros is not None and "/state/" in key:
                self._write_odometry(key, payload, now)

    def _write_odometry(self, key: str, payload: bytes, now: int) -> None:
        """The state as nav_msgs/Odometry (CDR) on its ROS 2 channel; an undecodable sample
        is counted in ``errors`` (its fleet channel already has the bytes)."""
        from zfleet.middleware.fleet.messages import VehicleState

        from .bridge import odom_topic

        try:
            state = msgspec.msgpack.decode(payload, type=VehicleState)
        except (msgspec.DecodeError, msgspec.ValidationError, RecursionError):
            self.errors += 1
            return
        fleet = key.split("/")[1]
        topic = odom_topic(fleet, state.id)
        cid = self._ros_channels.get(topic)
        if cid is None:
            cid = self._ros_channels[topic] = self._writer.register_channel(
                topic=topic,
                message_encoding="cdr",
                schema_id=self._ros_schema,
                metadata={"zfleet_key": key, "frame": "map ENU, child FLU (docs/INTEROP.md)"},
            )
        from .bridge import odometry

        data = odometry(state, self._ros).serialize()
        self._writer.add_message(
            channel_id=cid, log_time=now, data=data, publish_time=now, sequence=self._seq[key]
        )
        self.ros_count += 1

    def close(self) -> None:
        with self._lock:
            self._writer.finish()
            self._file.close()


def _writer_qos(session: Any, keys: str, timeout: float = 0.5) -> dict[str, tuple[str, str]]:
    """Key -> (QoS token, QoS in words) of the writers discovered now (the first of a key)."""
    from .introspect import qos_summary, snapshot

    graph = snapshot(session, keys, timeout=timeout, attempts=1)
    out: dict[str, tuple[str, str]] = {}
    for w in graph.writers():
        out.setdefault(w.key, (w.qos.to_token(), qos_summary(w.qos)))
    return out


def cmd_record(args: argparse.Namespace) -> int:
    """Record KEYS (default ``zfleet/<fleet>/**``) to an MCAP file until Ctrl-C / --duration."""
    from zfleet.middleware.dds.pubsub import Node
    from zfleet.middleware.dds.qos import QoSProfile, Reliability
    from zfleet.middleware.fleet.keys import FleetKeys

    keys = list(args.keys) or [f"{FleetKeys(args.fleet).root}/**"]
    out = Path(args.output or time.strftime("zfleet-%Y%m%d-%H%M%S.mcap"))
    if out.is_dir() or not out.parent.is_dir():
        raise UsageError(f"zfleet record: -o {str(out)!r}: not a file in an existing folder")
    session = open_cli_session(
        args.zmode, connect=args.connect or (), config_file=args.zenoh_config, fleet=args.fleet
    )
    node = Node(session, "record")
    try:
        qos_of: dict[str, tuple[str, str]] = {}
        for k in keys:
            qos_of.update(_writer_qos(session, k))
        try:
            rec = Recorder(
                out,
                args.encoding,
                qos_of,
                refresh=lambda: {
                    k2: v for k in keys for k2, v in _writer_qos(session, k, 0.3).items()
                },
                ros2=args.ros2,
            )
        except OSError as exc:
            raise UsageError(f"zfleet record: cannot write {str(out)!r}: {exc.strerror}") from None
        except ImportError as exc:
            raise UsageError(
                f"zfleet record --ros2 needs cyclonedds (pip install 'zfleet[ros]'): {exc}"
            ) from None
        stop = threading.Event()

        def on_sample(raw: msgspec.Raw, info: Any) -> None:
            rec.write(info.key, bytes(raw))
            if args.count and rec.count >= args.count:
                stop.set()

        qos = QoSProfile(reliability=Reliability.RELIABLE)
        for k in keys:
            node.subscriber(k, msgspec.Raw, qos, info_callback=on_sample)  # type: ignore[type-var]
        print(f"zfleet record: {', '.join(keys)} -> {out}", file=sys.stderr, flush=True)
        try:
            stop.wait(args.duration or None)
        except KeyboardInterrupt:
            pass
    finally:
        node.close()
    rec.close()
    lost = node.counters.get("sample_lost")
    ros = (
        f", {rec.ros_count} as nav_msgs/Odometry on {len(rec._ros_channels)} ROS 2 channels"
        if rec.ros_count
        else ""
    )
    print(
        f"zfleet record: {rec.count} samples on {len(rec._channels)} keys{ros} in {out}"
        + (f" ({rec.errors} not encodable)" if rec.errors else "")
        + (f" ({lost} lost)" if lost else ""),
        file=sys.stderr,
    )
    return ExitCode.OK if rec.count else ExitCode.FAILED


def read_bag(path: Path) -> tuple[dict[int, Any], list[tuple[int, int, bytes]]]:
    """(channels by id, [(channel id, log time ns, data)] in log-time order)."""
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        channels = dict(summary.channels) if summary is not None else {}
        msgs = [
            (c.id, m.log_time, m.data) for _s, c, m in reader.iter_messages(log_time_order=True)
        ]
    return channels, msgs


def cmd_play(args: argparse.Namespace) -> int:
    """Republish an MCAP file with the recorded QoS and timing (``--rate`` scales it)."""
    from zfleet.middleware.dds.pubsub import Node
    from zfleet.middleware.dds.qos import QoSProfile

    path = Path(args.file)
    if not path.is_file():
        raise UsageError(f"zfleet play: {str(path)!r} is not a file")
    try:
        channels, msgs = read_bag(path)
    except Exception as exc:  # mcap raises its own errors for a file that is not MCAP
        raise UsageError(f"zfleet play: {str(path)!r} is not an MCAP file: {exc}") from None
    ros = {cid for cid, ch in channels.items() if ch.message_encoding not in ("msgpack", "json")}
    channels = {cid: ch for cid, ch in channels.items() if cid not in ros}  # --ros2 copies
    msgs = [m for m in msgs if m[0] not in ros]
    if args.rate < 0:
        raise UsageError(f"zfleet play: --rate {args.rate}: must be >= 0")
    session = open_cli_session(
        args.zmode, connect=args.connect or (), config_file=args.zenoh_config
    )
    node = Node(session, "play")
    sent = 0
    try:
        pubs: dict[int, Any] = {}
        for cid, ch in channels.items():
            token = ch.metadata.get("qos", "")
            try:
                qos = QoSProfile.from_token(token) if token else QoSProfile()
            except ValueError:
                qos = QoSProfile()
            pubs[cid] = (node.publisher(ch.topic, qos), ch.message_encoding)
        time.sleep(args.wait)  # let readers' declarations reach us
        t0_log = msgs[0][1] if msgs else 0
        t0 = time.monotonic()
        for cid, log_time, data in msgs:
            if args.rate:
                due = t0 + (log_time - t0_log) / 1e9 / args.rate
                delay = due - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
            pub, enc = pubs[cid]
            payload = (
                data if enc == "msgpack" else msgspec.msgpack.encode(msgspec.json.decode(data))
            )
            pub.put(msgspec.Raw(payload))  # the recorded bytes, verbatim
            sent += 1
        time.sleep(0.2)  # let the last samples leave before closing
    except KeyboardInterrupt:
        pass
    finally:
        node.close()
    print(f"zfleet play: {sent} of {len(msgs)} samples on {len(channels)} keys", file=sys.stderr)
    return ExitCode.OK


def add_parser(subparsers: Any) -> None:
    """Add ``zfleet record`` and ``zfleet play``."""
    p = subparsers.add_parser(
        "record",
        help="record the bus to an MCAP file",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    p.add_argument(
        "keys",
        nargs="*",
        metavar="KEY",
        help="key expressions to record (default: zfleet/<fleet>/**)",
    )
    p.add_argument(
        "-o", "--output", metavar="FILE.mcap", help="output file (default: zfleet-<timestamp>.mcap)"
    )
    p.add_argument("--fleet", default="default", help="fleet whose keys are recorded")
    p.add_argument(
        "--encoding",
        choices=["msgpack", "json"],
        default="msgpack",
        help="msgpack: the bytes as sent (exact replay); json: readable by Foxglove",
    )
    p.add_argument(
        "--duration",
        type=float,
        default=0.0,
        metavar="S",
        help="stop after S seconds (0: until Ctrl-C)",
    )
    p.add_argument(
        "--ros2",
        action="store_true",
        help="also each vehicle's state as nav_msgs/Odometry (CDR) on "
        "/zfleet/<fleet>/<id>/odom, for ros2 bag / Foxglove (needs cyclonedds)",
    )
    p.add_argument(
        "--count", type=int, default=0, metavar="N", help="stop after N samples (0: no limit)"
    )
    add_zenoh_flags(p)
    p.set_defaults(func=cmd_record)

    q = subparsers.add_parser(
        "play",
        help="republish an MCAP recording",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    q.add_argument("file", metavar="FILE.mcap", help="a file written by zfleet record")
    q.add_argument(
        "--rate",
        type=float,
        default=1.0,
        metavar="R",
        help="speed factor of the recorded timing (0: as fast as possible)",
    )
    q.add_argument(
        "--wait",
        type=float,
        default=0.5,
        metavar="S",
        help="wait before the first sample (discovery)",
    )
    add_zenoh_flags(q)
    q.set_defaults(func=cmd_play)
