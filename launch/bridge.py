"""``zfleet bridge dds``: the fleet's topics as ROS 2 standard messages on a DDS domain.

One process joins the fleet's Zenoh (as the other tool verbs: ``--connect``, else the newest
running fleet, launch/endpoints.py) and a DDS domain through CycloneDDS, and writes on ROS 2's
DDS conventions (topic ``rt/<ros name>``, type ``pkg::msg::dds_::Type_``, XCDR1), so a ROS 2
node on any RMW that speaks DDS (Fast DDS, Cyclone) reads the fleet with no zfleet code.
The table of topics, types and QoS (:data:`ROUTES` here, conversions in launch/bridge_msgs.py,
QoS in launch/bridge_qos.py): docs/INTEROP.md. In short:

    state/<id> -> /zfleet/<f>/<id>/odom, shared/<id> -> /zfleet/<f>/<id>/shared (Odometry),
    world/clock -> /clock, world/obstacles -> /zfleet/<f>/obstacles (MarkerArray, latched),
    metrics, world/status -> /zfleet/<f>/metrics, /zfleet/<f>/status (DiagnosticArray),
    ext/<id> <- /zfleet/<f>/<id>/cmd_vel (Twist; leaders the scenario marks external = true).

One DDS writer per fleet writer (and key): its QoS mirrors that writer's profile (ownership and
strength, deadline, lifespan, liveliness, reliability), so DDS readers arbitrate EXCLUSIVE
ownership among the fleet's writers themselves. DDS readers and writers of the mapped topics
appear in zfleet's discovery with their QoS (bridge_qos.DdsReflection).

Each Zenoh sample is written to DDS on the Zenoh callback's own thread: there is no queue
between the two sides, so nothing can grow without bound; a DDS writer whose readers are slow
keeps its KEEP_LAST history (older samples are replaced, as DDS defines). The bridge only
writes the fleet's topics above and reads only cmd_vel (which it never writes, and its DDS
readers ignore the bridge's own participant), so no sample it wrote returns (no loops).
Counters (``bridged``, ``dropped``, ``incompatible``) are printed as one JSON line when it
stops (SIGINT / SIGTERM, or the world's ``done`` with ``--exit-on-done``).
"""

from __future__ import annotations

import argparse
import functools
import json
import logging
import os
import sys
import threading
import time
from collections.abc import Callable
from typing import Any

from zfleet.middleware.dds.qos import LATCHED, Ownership, QoSProfile
from zfleet.middleware.dds.ratelimit import RateLimitedLog
from zfleet.middleware.fleet.keys import FleetKeys
from zfleet.middleware.fleet.messages import (
    ScenarioSummary,
    VelocityCommand,
    WorldStatus,
)
from zfleet.middleware.fleet.topics import topic_profile
from zfleet.middleware.ros2 import frames as rosframes

from .bridge_msgs import cmd_vel_topic, dds_topic, markers, odom_topic, odometry, ros_token
from .bridge_qos import DdsReflection, RelaySubscriber, latched_qos, to_dds
from .bridge_routes import Mirror, Route, Undiscovered, external_leaders, routes

__all__ = [
    "DdsBridge",
    "cmd_vel_topic",
    "cyclone_uri",
    "dds_topic",
    "external_leaders",
    "latched_qos",
    "markers",
    "odom_topic",
    "odometry",
    "ros_token",
]

log = logging.getLogger("zfleet.bridge")
EXIT_OK, EXIT_FAILED, EXIT_USAGE = 0, 1, 2
# Fast DDS's vendor id (RTPS 2.5, sec. 8.3.3.1.3). Cyclone's XTypes type lookup never resolves
# the minimal TypeObjects Fast DDS 3 sends for ROS types, so the reader and writer stay
# unmatched; ignoring the type information of that vendor falls back to matching by type
# name, which is how ROS 2 types have always matched (measured: no sample either way without
# it, every sample with it; Cyclone's //Compatibility/IgnoreTypeInformation).
FASTDDS_VENDOR = "1.15"
CYCLONE_DEFAULTS = (
    '<CycloneDDS><Domain id="any"><Compatibility><IgnoreTypeInformation>'
    f"{FASTDDS_VENDOR}</IgnoreTypeInformation></Compatibility></Domain>"
    "</CycloneDDS>"
)
DEFAULT_DEPTH = 10
# DDS writers the bridge keeps at most (one per fleet writer and key): a bound against a
# Zenoh side full of writers; a sample of a writer over it is dropped (counted, logged).
MAX_DDS_WRITERS = 1024
# How long the bridge's start-up discovery query waits for the fleet's writer tokens (s).
JOIN_QUERY_S = 1.0
# How long the router has to show the bridge's ext/<id> writers before they count as refused.
GRANT_CHECK_S = 5.0


def cyclone_uri(user: str | None) -> str:
    """CYCLONEDDS_URI for the bridge: the Fast DDS compatibility default first, then the
    user's own configuration (later sources override earlier ones)."""
    return f"{CYCLONE_DEFAULTS},{user}" if user else CYCLONE_DEFAULTS


class DdsBridge:
    """Fleet <-> DDS for one fleet on one DDS domain (see the module docstring).

    ``session``: an open Zenoh session (closed by :meth:`close`); ``domain``: the DDS domain
    id; ``depth``: KEEP_LAST depth of the DDS writers (latched odometry keeps that many states
    per vehicle for late joiners; a KEEP_ALL fleet writer is mirrored as KEEP_LAST ``depth``).
    """

    def __init__(
        self,
        session: Any,
        fleet: str,
        domain: int,
        depth: int = DEFAULT_DEPTH,
        on_done: Any = None,
        probe_session: Callable[[], Any] | None = None,
    ) -> None:
        os.environ["CYCLONEDDS_URI"] = cyclone_uri(os.environ.get("CYCLONEDDS_URI"))
        from cyclonedds.core import Listener, Policy, Qos
        from cyclonedds.domain import DomainParticipant

        from zfleet.middleware.dds.pubsub import Node

        from . import ros_types, ros_types_extra

        self.types = ros_types
        self.fleet = fleet
        self.keys = FleetKeys(fleet)
        self.depth = depth
        # _lock guards the counters and maps and is never held across a DDS call: Cyclone runs
        # a listener (incompatible QoS) inside DataWriter() on the creating thread, and a delete
        # waits for running listeners. _make_lock serialises creating / deleting entities.
        self._lock = threading.Lock()
        self._make_lock = threading.RLock()
        self._mirrors: dict[tuple[str, str], Mirror] = {}  # (fleet key, writer id) -> mirror
        self._ros_names: dict[str, str] = {}  # ROS name -> the fleet key it stands for
        self._dds_topics: dict[str, Any] = {}  # DDS topic name -> Topic
        self._key_of_reader: dict[str, str] = {}  # DDS topic the bridge writes -> fleet key
        self._key_of_writer: dict[str, str] = {}  # DDS topic the bridge reads -> fleet key
        self.bridged: dict[str, int] = {
            "odom": 0,
            "shared": 0,
            "clock": 0,
            "obstacles": 0,
            "metrics": 0,
            "status": 0,
            "cmd_vel": 0,
        }
        self._yaw: dict[str, float] = {}  # vehicle id -> psi of its latest state (cmd_vel)
        self._cmd_readers: dict[str, Any] = {}  # external leader id -> its Twist DataReader
        self._cmd_pubs: dict[str, Any] = {}
        self.dropped: dict[str, int] = {}
        self.incompatible = 0
        self.strength_changes = 0
        # a second session with the bridge's identity, asked whether the router accepted the
        # bridge's ext/<id> writers (under --secure the ACL may refuse them: check_grants)
        self._probe_session = probe_session
        self.refused: set[str] = set()  # external leaders the router refuses the bridge
        self._ratelog = RateLimitedLog(log)
        self._on_done = on_done
        self._Listener = Listener
        self.participant = DomainParticipant(domain)
        # cmd_vel: the latest command wins; BEST_EFFORT is compatible with every writer (a
        # teleop on sensor-data QoS as well as rclpy's RELIABLE default)
        self.command_qos = Qos(
            Policy.Reliability.BestEffort,
            Policy.Durability.Volatile,
            Policy.History.KeepLast(1),
            Policy.IgnoreLocal.Participant,
        )
        self.node = Node(session, "bridge-dds")
        self.reflection = DdsReflection(
            self.participant, self.node, self._fleet_key_of, str(session.info.zid()), self._ratelog
        )
        self.routes = routes(fleet, self.keys, ros_types, ros_types_extra)
        for r in self.routes:
            if "*" not in r.pattern:  # one key: its DDS topic is known before any writer
                self._map_topic(r, r.pattern)
        self._adopt_writers(session)
        self._relays = [
            RelaySubscriber(
                self.node,
                r.pattern,
                r.msg_type,
                r.profile,
                on_writer=functools.partial(self._on_fleet_writer, r),
                info_callback=functools.partial(self._relay, r),
            )
            for r in self.routes
        ]
        self.node.subscriber(self.keys.status, WorldStatus, LATCHED, self._on_status)
        self.node.subscriber(self.keys.scenario, ScenarioSummary, LATCHED, self._on_scenario)

    # ---- DDS side ----------------------------------------------------------------------------
    def _topic(self, name: str, tp: Any) -> Any:
        from cyclonedds.topic import Topic

        topic = self._dds_topics.get(name)
        if topic is None:
            topic = self._dds_topics[name] = Topic(self.participant, name, tp)
        return topic

    def _writer(self, ros_name: str, tp: Any, qos: Any) -> Any:
        from cyclonedds.pub import DataWriter

        name = dds_topic(ros_name)
        # the name is bound here: during DataWriter() the entity is not registered yet, and
        # the listener may already run (a reader that was there first)
        listener = self._Listener(
            on_offered_incompatible_qos=lambda _w, status, n=name: self._on_incompatible(n, status)
        )
        return DataWriter(self.participant, self._topic(name, tp), qos, listener=listener)

    def _on_incompatible(self, topic: str, status: Any) -> None:
        with self._lock:
            self.incompatible += 1
        self._ratelog.warning(
            "incompatible",
            "a DDS reader of %s requests QoS this writer cannot offer (policy id %s)",
            topic,
            getattr(status, "last_policy_id", "?"),
        )

    def _drop(self, what: str, exc: BaseException) -> None:
        with self._lock:
            self.dropped[what] = self.dropped.get(what, 0) + 1
        self._ratelog.warning(f"drop-{what}", "%s not bridged: %s", what, exc)

    def _fleet_key_of(self, role: str, topic: str) -> str | None:
        with self._lock:
            return (self._key_of_reader if role == "r" else self._key_of_writer).get(topic)

    # ---- fleet -> DDS ------------------------------------------------------------------------
    def _map_topic(self, route: Route, key: str) -> str:
        """The ROS name of fleet ``key``; ValueError if another key already has it (two ids
        that become one ROS name are refused, not merged)."""
        name = route.ros_name(key)
        with self._lock:
            other = self._ros_names.setdefault(name, key)
            fresh = dds_topic(name) not in self._key_of_reader
            self._key_of_reader.setdefault(dds_topic(name), key)
        if other != key:
            raise ValueError(f"fleet keys {other!r} and {key!r} are both {name} in ROS 2 names")
        if fresh:
            self.reflection.refresh()
        return name

    def _mirror(self, route: Route, key: str, writer: str, profile: QoSProfile | None) -> Mirror:
        """The DDS writer of fleet ``writer`` on ``key``, made (or remade, when the profile the
        writer announced differs from the one assumed) with that writer's QoS."""
        m = self._mirrors.get((key, writer))
        if m is not None and (profile is None or (profile == m.profile and not m.provisional)):
            return m
        with self._make_lock:
            m = self._mirrors.get((key, writer))
            if m is not None and (profile is None or profile == m.profile):
                if profile is not None:
                    m.provisional = False
                return m
            if m is None and profile is None and writer:
                # a zfleet writer whose token has not come yet: its QoS (ownership above all)
                # is unknown, and DDS too delivers nothing of a writer before discovering it
                raise Undiscovered(f"{key}: writer {writer} not discovered yet")
            if m is None and len(self._mirrors) >= MAX_DDS_WRITERS:
                raise ValueError(f"{MAX_DDS_WRITERS} DDS writers already: {key} of {writer}")
            name = self._map_topic(route, key)
            q = profile if profile is not None else route.profile
            depth = route.depth if route.depth is not None else self.depth
            w = self._writer(name, route.ros_type, to_dds(q, depth, latched=route.latched))
            old, fresh = m, Mirror(route, w, q, provisional=profile is None)
            with self._lock:
                self._mirrors[(key, writer)] = fresh
            log.info(
                "bridging %s (writer %s, %s) -> %s", key, writer or "anonymous", q.to_token(), name
            )
        del old  # the DDS writer it replaces goes with its last reference
        return fresh

    def _adopt_writers(self, session: Any) -> None:
        """Mirror the fleet writers there already are, from one discovery query, before the
        readers are declared: their samples then never race their tokens."""
        from .introspect import snapshot

        try:
            graph = snapshot(session, f"{self.keys.root}/**", timeout=JOIN_QUERY_S, attempts=1)
        except Exception as exc:
            self._ratelog.warning("adopt", "discovery query failed: %r", exc)
            return
        for r in self.routes:
            for w in graph.writers(r.pattern):
                self._on_fleet_writer(r, w.entity, w.key, w.qos, True)

    def _on_fleet_writer(
        self, route: Route, writer: str, key: str, profile: QoSProfile, up: bool
    ) -> None:
        """A fleet writer's discovery token came (make its DDS writer now, so DDS readers see
        the topic before the first sample) or went. An EXCLUSIVE writer's DDS writer goes with
        it (DDS readers hand ownership over); a SHARED one stays, keeping its latched history
        for late joiners."""
        try:
            if up:
                self._mirror(route, key, writer, profile)
                return
            with self._make_lock:
                with self._lock:
                    m = self._mirrors.get((key, writer))
                    if m is None or m.profile.ownership is not Ownership.EXCLUSIVE:
                        return
                    del self._mirrors[(key, writer)]
                del m  # the DDS writer goes with its last reference, outside _lock
        except Exception as exc:
            self._drop(route.what, exc)

    def _relay(self, route: Route, msg: Any, info: Any) -> None:
        if route.what == "odom":
            self._yaw[msg.id] = msg.euler[2]
        try:
            m = self._mirror(route, info.key, info.writer, None)
            if m.profile.ownership is Ownership.EXCLUSIVE and info.strength != m.strength:
                self._set_strength(m, info.strength)
            m.writer.write(route.convert(msg))
        except Undiscovered as exc:
            self._drop("undiscovered", exc)
            return
        except Exception as exc:  # a DDS write error must not reach Zenoh's thread
            self._drop(route.what, exc)
            return
        with self._lock:
            self.bridged[route.what] += 1

    def _set_strength(self, m: Mirror, strength: int) -> None:
        """The fleet writer changed its strength at run time (its samples say so): so does its
        DDS writer (OWNERSHIP_STRENGTH is changeable in DDS)."""
        from cyclonedds.core import Policy, Qos

        m.writer.set_qos(Qos(Policy.OwnershipStrength(strength)))
        m.strength = strength
        with self._lock:
            self.strength_changes += 1

    # ---- DDS -> fleet ------------------------------------------------------------------------
    def _on_scenario(self, summary: ScenarioSummary, _key: str) -> None:
        from cyclonedds.sub import DataReader

        for vid in external_leaders(summary):
            with self._make_lock:
                if vid in self._cmd_readers:
                    continue
                name = cmd_vel_topic(self.fleet, vid)
                self._cmd_pubs[vid] = self.node.publisher(
                    self.keys.external(vid), topic_profile({}, "external")
                )
                topic = self._topic(dds_topic(name), self.types.Twist)
                self._cmd_readers[vid] = DataReader(
                    self.participant,
                    topic,
                    self.command_qos,
                    listener=self._Listener(
                        on_data_available=lambda r, v=vid: self._on_twist(v, r)
                    ),
                )
                with self._lock:
                    self._key_of_writer[dds_topic(name)] = self.keys.external(vid)
            self.reflection.refresh()
            log.info("bridging %s (geometry_msgs/Twist) -> %s", name, self.keys.external(vid))
        if self._cmd_pubs and self._probe_session is not None:
            threading.Thread(target=self.check_grants, name="bridge-grants", daemon=True).start()

    def check_grants(self, timeout: float = GRANT_CHECK_S) -> set[str]:
        """The external leaders whose ``ext/<id>`` writer the router does not show to the fleet
        after ``timeout`` s: under ``--secure`` a bridge identity without that grant (acl.py)
        is refused at the router, which drops its puts without telling it. Asked from a second
        session (the first one sees its own tokens whatever the router did); each refusal is
        logged once and counted, and each command for a refused leader is counted in
        ``dropped.refused``."""
        from .introspect import snapshot

        factory = self._probe_session
        with self._make_lock:
            pubs = dict(self._cmd_pubs)
        if factory is None or not pubs:
            return set()
        try:
            probe = factory()
        except Exception as exc:
            self._ratelog.warning("grant", "cannot open a session to check the grants: %r", exc)
            return set()
        try:
            missing = set(pubs)
            end = time.monotonic() + timeout
            while missing and time.monotonic() < end:
                graph = snapshot(probe, self.keys.external("*"), timeout=0.5, attempts=1)
                seen = {e.entity for e in graph.writers(self.keys.external("*"))}
                missing = {v for v in missing if pubs[v].id not in seen}
        finally:
            probe.close()
        for vid in sorted(missing - self.refused):
            log.warning(
                "the router refuses the bridge's writer on %s: its identity has no grant "
                "for leader %s (mark it external = true in the scenario; "
                "docs/SECURITY.md); its cmd_vel is counted in dropped.refused",
                self.keys.external(vid),
                vid,
            )
        with self._lock:
            self.refused |= missing
        return missing

    def _on_twist(self, vid: str, reader: Any) -> None:
        try:
            samples = reader.take(16)
        except Exception as exc:
            self._drop("cmd_vel", exc)
            return
        samples = [s for s in samples if hasattr(s, "linear")]  # not an InvalidSample
        for tw in samples[-1:]:  # the latest command wins (older ones in this batch: dropped)
            try:
                lin = tw.linear
                v = rosframes.heading_velocity_to_ned(
                    self._yaw.get(vid, 0.0), (lin.x, lin.y, lin.z)
                )
                self._cmd_pubs[vid].put(VelocityCommand(t=time.time(), id=vid, velocity=v))
            except Exception as exc:  # a NaN from outside fails the message's bounds
                self._drop("cmd_vel", exc)
                continue
            with self._lock:
                if vid in self.refused:  # sent, and dropped by the router
                    self.dropped["refused"] = self.dropped.get("refused", 0) + 1
                else:
                    self.bridged["cmd_vel"] += 1
        if len(samples) > 1:
            with self._lock:
                self.dropped["cmd_vel_superseded"] = (
                    self.dropped.get("cmd_vel_superseded", 0) + len(samples) - 1
                )

    def _on_status(self, status: WorldStatus, _key: str) -> None:
        if status.state in ("done", "failed") and self._on_done is not None:
            self._on_done()

    # ---- counters and shutdown ---------------------------------------------------------------
    def stats(self) -> dict[str, Any]:
        """Counters: bridged and dropped per topic (``zenoh_lost_<what>``: sequence gaps the
        bridge's Zenoh readers saw), incompatible DDS readers, the fleet-side QoS events of the
        bridge's readers, DDS writers, the DDS endpoints shown in zfleet's discovery."""
        with self._lock:
            dropped = dict(self.dropped)
            vehicles = sorted(
                {
                    FleetKeys.last_chunk(k)
                    for k, _w in self._mirrors
                    if self._mirrors[(k, _w)].route.what == "odom"
                }
            )
            out: dict[str, Any] = {
                "bridged": dict(self.bridged),
                "incompatible": self.incompatible,
                "vehicles": vehicles,
                "dds_writers": len(self._mirrors),
                "strength_changes": self.strength_changes,
                "refused": sorted(self.refused),
            }
        for r, sub in zip(self.routes, self._relays, strict=True):
            if sub.samples_lost:
                dropped[f"zenoh_lost_{r.what}"] = sub.samples_lost
        for name in ("decode_errors", "incompatible_qos"):
            n = self.node.counters.get(name)
            if n:
                dropped[name] = n
        out["dropped"] = dropped
        out["dds_endpoints"] = len(self.reflection.announced)
        return out

    def close(self) -> None:
        """Stop DDS discovery and the DDS readers (no more commands in), then the fleet side,
        then the DDS writers (idempotent). Cyclone deletes an entity with its last reference,
        and a delete waits for that entity's listener: never under ``_lock``, which listeners
        take."""
        self.reflection.close()
        with self._make_lock:
            readers, self._cmd_readers = list(self._cmd_readers.values()), {}
        readers.clear()
        self.node.close()
        with self._make_lock:
            with self._lock:
                mirrors, self._mirrors = list(self._mirrors.values()), {}
        mirrors.clear()
        self._dds_topics = {}
        self.participant = None  # type: ignore[assignment]  # closed: DDS entities released


def cmd_bridge_dds(args: argparse.Namespace) -> int:
    import signal

    from .cli import _session

    stop, done = threading.Event(), threading.Event()
    for s in (signal.SIGINT, signal.SIGTERM):
        signal.signal(s, lambda *_: stop.set())
    domain = (
        args.domain if args.domain is not None else int(os.environ.get("ROS_DOMAIN_ID", "0") or 0)
    )
    if not 0 <= domain <= 232:
        print(
            f"zfleet bridge dds: --domain {domain}: expected 0..232 (RTPS port mapping)",
            file=sys.stderr,
        )
        return EXIT_USAGE
    if not 1 <= args.depth <= 100_000:
        print(f"zfleet bridge dds: --depth {args.depth}: expected 1..100000", file=sys.stderr)
        return EXIT_USAGE
    try:
        import cyclonedds.domain  # noqa: F401
    except ImportError as exc:
        print(
            f"zfleet bridge dds: needs cyclonedds ({exc}): pip install 'zfleet[ros]'",
            file=sys.stderr,
        )
        return EXIT_FAILED
    session = _session(args)
    bridge = DdsBridge(
        session,
        args.fleet,
        domain,
        args.depth,
        on_done=done.set if args.exit_on_done else None,
        probe_session=lambda: _session(args),
    )
    print(
        f"zfleet bridge dds: fleet {args.fleet!r} on DDS domain {domain}",
        file=sys.stderr,
        flush=True,
    )
    try:
        while not stop.wait(0.2) and not done.is_set():
            pass
        if done.is_set():
            stop.wait(args.linger)  # late DDS readers still get the latched topics
    finally:
        stats = bridge.stats()
        bridge.close()
        print(json.dumps(stats), flush=True)
    return EXIT_OK


def add_parser(subparsers: Any) -> None:
    """Add ``zfleet bridge dds``."""
    from .cli import _zenoh_flags

    p = subparsers.add_parser("bridge", help="the fleet on other middleware (bridge dds)")
    sub = p.add_subparsers(dest="bridge_verb", required=True)
    d = sub.add_parser(
        "dds",
        help="the fleet's states and clock as ROS 2 messages on DDS (docs/INTEROP.md)",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    d.add_argument("--fleet", default="default", help="fleet name")
    d.add_argument(
        "--domain", type=int, default=None, help="DDS domain id (default: $ROS_DOMAIN_ID, else 0)"
    )
    d.add_argument(
        "--depth",
        type=int,
        default=DEFAULT_DEPTH,
        help="KEEP_LAST depth of the DDS writers (latched odometry per vehicle)",
    )
    d.add_argument(
        "--exit-on-done",
        action="store_true",
        help="stop when the world reports done / failed (after --linger)",
    )
    d.add_argument(
        "--linger",
        type=float,
        default=1.0,
        metavar="S",
        help="with --exit-on-done: seconds to stay for late DDS readers",
    )
    _zenoh_flags(d)
    d.set_defaults(func=cmd_bridge_dds)
