"""``zfleet bridge dds``: the fleet's topics as ROS 2 standard messages on a DDS domain.

One process joins the fleet's Zenoh (as the other tool verbs: ``--connect``, else the newest
running fleet, launch/endpoints.py) and a DDS domain through CycloneDDS, and writes on ROS 2's
DDS conventions (topic ``rt/<ros name>``, type ``pkg::msg::dds_::Type_``, XCDR1), so a ROS 2
node on any RMW that speaks DDS (Fast DDS, Cyclone) reads the fleet with no zfleet code:

    zfleet/<fleet>/state/<id>  VehicleState -> rt/zfleet/<fleet>/<id>/odom  nav_msgs/Odometry
    zfleet/<fleet>/world/clock ClockTick    -> rt/clock                     rosgraph_msgs/Clock
    zfleet/<fleet>/world/obstacles Obstacles -> rt/zfleet/<fleet>/obstacles visualization_msgs/
                                                MarkerArray (latched)
    zfleet/<fleet>/ext/<id>  VelocityCommand <- rt/zfleet/<fleet>/<id>/cmd_vel geometry_msgs/Twist
                                                (leaders the scenario marks external = true)

Frames: NED / FRD -> ENU ``map`` / FLU ``<id>/base_link`` (middleware/ros2/frames.py, REP 103/105).
The table, QoS and what is not mapped: docs/INTEROP.md.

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
import json
import logging
import os
import sys
import threading
from typing import Any

from zfleet.middleware.keys import FleetKeys
from zfleet.middleware.messages import (
    ClockTick,
    Obstacles,
    ScenarioSummary,
    VehicleState,
    VelocityCommand,
    WorldStatus,
)
from zfleet.middleware.qos import LATCHED, topic_profile
from zfleet.middleware.ratelimit import RateLimitedLog
from zfleet.middleware.ros2 import frames as rosframes
from zfleet.middleware.ros2.convert import (
    cmd_vel_topic,
    markers,
    odom_topic,
    odometry,
    ros_token,
)

log = logging.getLogger("zfleet.bridge")
EXIT_OK, EXIT_FAILED, EXIT_USAGE = 0, 1, 2
# Fast DDS's vendor id (RTPS 2.5, sec. 8.3.3.1.3). Cyclone's XTypes type lookup never resolves
# the minimal TypeObjects Fast DDS 3 sends for ROS types, so the reader and writer stay
# unmatched; ignoring the type information of that vendor falls back to matching by type
# name, which is how ROS 2 types have always matched (measured: no sample either way without
# it, every sample with it; Cyclone's //Compatibility/IgnoreTypeInformation).
FASTDDS_VENDOR = "1.15"
CYCLONE_DEFAULTS = ("<CycloneDDS><Domain id=\"any\"><Compatibility><IgnoreTypeInformation>"
                    f"{FASTDDS_VENDOR}</IgnoreTypeInformation></Compatibility></Domain>"
                    "</CycloneDDS>")
DEFAULT_DEPTH = 10


def external_leaders(summary: ScenarioSummary) -> list[str]:
    """The leaders of a running scenario that are driven from outside (``external = true`` in
    the scenario TOML the world publishes)."""
    import tomllib

    try:
        vehicles = tomllib.loads(summary.toml).get("vehicles", [])
    except tomllib.TOMLDecodeError:
        return []
    return [str(v["id"]) for v in vehicles if isinstance(v, dict) and v.get("external") is True
            and v.get("role") == "leader" and "id" in v]


def dds_topic(ros_name: str) -> str:
    """ROS 2's DDS topic name of a ROS name: ``rt`` + the name (``/clock`` -> ``rt/clock``)."""
    return "rt" + ros_name


def cyclone_uri(user: str | None) -> str:
    """CYCLONEDDS_URI for the bridge: the Fast DDS compatibility default first, then the
    user's own configuration (later sources override earlier ones)."""
    return f"{CYCLONE_DEFAULTS},{user}" if user else CYCLONE_DEFAULTS


def latched_qos(depth: int = DEFAULT_DEPTH) -> Any:
    """The Odometry writers' QoS: RELIABLE, TRANSIENT_LOCAL, KEEP_LAST ``depth``, XCDR1.
    Cyclone replays durability_service.history to late joiners (not History): sized like the
    history, else a late reader gets one sample."""
    from cyclonedds.core import Policy, Qos
    from cyclonedds.util import duration

    history = Policy.History.KeepLast(depth)
    return Qos(Policy.Reliability.Reliable(duration(seconds=1)), Policy.Durability.TransientLocal,
               history, Policy.DataRepresentation(use_cdrv0_representation=True),
               Policy.DurabilityService(cleanup_delay=0, history=history, max_samples=-1,
                                        max_instances=-1, max_samples_per_instance=-1))


class DdsBridge:
    """Fleet -> DDS for one fleet on one DDS domain (see the module docstring).

    ``session``: an open Zenoh session (closed by :meth:`close`); ``domain``: the DDS domain
    id; ``depth``: KEEP_LAST depth of every DDS writer (TRANSIENT_LOCAL odometry keeps that
    many states per vehicle for late joiners).
    """

    def __init__(self, session: Any, fleet: str, domain: int, depth: int = DEFAULT_DEPTH,
                 on_done: Any = None) -> None:
        os.environ["CYCLONEDDS_URI"] = cyclone_uri(os.environ.get("CYCLONEDDS_URI"))
        from cyclonedds.core import Listener, Policy, Qos
        from cyclonedds.domain import DomainParticipant
        from cyclonedds.util import duration

        from zfleet.middleware.pubsub import Node

        from . import ros_types

        self.types = ros_types
        self.fleet = fleet
        self.keys = FleetKeys(fleet)
        self.depth = depth
        # _lock guards the counters and is never held across a DDS call: Cyclone runs a
        # listener (incompatible QoS) inside DataWriter() on the creating thread, and a delete
        # waits for running listeners. _make_lock serialises creating entities.
        self._lock = threading.Lock()
        self._make_lock = threading.RLock()
        self._writers: dict[str, Any] = {}  # vehicle id -> its Odometry DataWriter
        self._topics: dict[str, str] = {}  # ROS topic name -> vehicle id (collisions)
        self.bridged: dict[str, int] = {"odom": 0, "clock": 0, "cmd_vel": 0, "obstacles": 0}
        self._yaw: dict[str, float] = {}  # vehicle id -> psi of its latest state (cmd_vel)
        self._cmd_readers: dict[str, Any] = {}  # external leader id -> its Twist DataReader
        self._cmd_pubs: dict[str, Any] = {}
        self.dropped: dict[str, int] = {}
        self.incompatible = 0
        self._ratelog = RateLimitedLog(log)
        self._on_done = on_done
        self._Policy, self._Qos = Policy, Qos
        self._Listener = Listener
        self.participant = DomainParticipant(domain)
        reliable = Policy.Reliability.Reliable(duration(seconds=1))
        xcdr1 = Policy.DataRepresentation(use_cdrv0_representation=True)
        history = Policy.History.KeepLast(depth)
        self.latched_qos = latched_qos(depth)
        self.volatile_qos = Qos(reliable, Policy.Durability.Volatile, history, xcdr1)
        # cmd_vel: the latest command wins; BEST_EFFORT is compatible with every writer (a
        # teleop on sensor-data QoS as well as rclpy's RELIABLE default)
        self.command_qos = Qos(Policy.Reliability.BestEffort, Policy.Durability.Volatile,
                               Policy.History.KeepLast(1), Policy.IgnoreLocal.Participant)
        self._clock = self._writer("/clock", ros_types.Clock, self.volatile_qos)
        self._obstacles = self._writer(f"/zfleet/{ros_token(fleet)}/obstacles",
                                       ros_types.MarkerArray, latched_qos(1))
        self.node = Node(session, "bridge-dds")
        self._state_sub = self.node.subscriber(self.keys.state("*"), VehicleState,
                                               topic_profile({}, "state"), self._on_state)
        self._clock_sub = self.node.subscriber(self.keys.clock, ClockTick,
                                               topic_profile({}, "clock"), self._on_clock)
        self.node.subscriber(self.keys.status, WorldStatus, LATCHED, self._on_status)
        self.node.subscriber(self.keys.obstacles, Obstacles, LATCHED, self._on_obstacles)
        self.node.subscriber(self.keys.scenario, ScenarioSummary, LATCHED, self._on_scenario)

    # ---- DDS side ----------------------------------------------------------------------------
    def _writer(self, ros_name: str, tp: type, qos: Any) -> Any:
        from cyclonedds.pub import DataWriter
        from cyclonedds.topic import Topic

        name = dds_topic(ros_name)
        topic: Any = Topic(self.participant, name, tp)
        # the name is bound here: during DataWriter() the entity is not registered yet, and
        # the listener may already run (a reader that was there first)
        listener = self._Listener(on_offered_incompatible_qos=lambda _w, status, n=name:
                                  self._on_incompatible(n, status))
        return DataWriter(self.participant, topic, qos, listener=listener)

    def _on_incompatible(self, topic: str, status: Any) -> None:
        with self._lock:
            self.incompatible += 1
        self._ratelog.warning("incompatible", "a DDS reader of %s requests QoS this writer "
                              "cannot offer (policy id %s)", topic,
                              getattr(status, "last_policy_id", "?"))

    def _drop(self, what: str, exc: BaseException) -> None:
        with self._lock:
            self.dropped[what] = self.dropped.get(what, 0) + 1
        self._ratelog.warning(f"drop-{what}", "%s not bridged: %s", what, exc)

    # ---- fleet side --------------------------------------------------------------------------
    def _odom_writer(self, vid: str) -> Any:
        w = self._writers.get(vid)
        if w is not None:
            return w
        with self._make_lock:
            w = self._writers.get(vid)
            if w is None:
                name = odom_topic(self.fleet, vid)
                other = self._topics.setdefault(name, vid)
                if other != vid:
                    raise ValueError(f"vehicle ids {other!r} and {vid!r} are both {name} in "
                                     "ROS 2 names")
                w = self._writer(name, self.types.Odometry, self.latched_qos)
                self._writers[vid] = w
                log.info("bridging %s -> %s (nav_msgs/Odometry)", self.keys.state(vid), name)
        return w

    def _on_scenario(self, summary: ScenarioSummary, _key: str) -> None:
        from cyclonedds.core import Listener
        from cyclonedds.sub import DataReader
        from cyclonedds.topic import Topic

        for vid, _kind, _role in summary.vehicles:  # ROS sees the topics before tick 0
            try:
                self._odom_writer(vid)
            except Exception as exc:
                self._drop("odom", exc)
        for vid in external_leaders(summary):
            with self._make_lock:
                if vid in self._cmd_readers:
                    continue
                name = cmd_vel_topic(self.fleet, vid)
                self._cmd_pubs[vid] = self.node.publisher(self.keys.external(vid),
                                                          topic_profile({}, "external"))
                topic = Topic(self.participant, dds_topic(name), self.types.Twist)
                self._cmd_readers[vid] = DataReader(
                    self.participant, topic, self.command_qos,
                    listener=Listener(on_data_available=lambda r, v=vid: self._on_twist(v, r)))
            log.info("bridging %s (geometry_msgs/Twist) -> %s", name, self.keys.external(vid))

    def _on_twist(self, vid: str, reader: Any) -> None:
        import time

        try:
            samples = reader.take(16)
        except Exception as exc:
            self._drop("cmd_vel", exc)
            return
        for tw in samples[-1:]:  # the latest command wins (older ones in this batch: dropped)
            try:
                lin = tw.linear
                v = rosframes.heading_velocity_to_ned(self._yaw.get(vid, 0.0),
                                                      (lin.x, lin.y, lin.z))
                self._cmd_pubs[vid].put(VelocityCommand(t=time.time(), id=vid, velocity=v))
            except Exception as exc:  # a NaN from outside fails the message's bounds
                self._drop("cmd_vel", exc)
                continue
            with self._lock:
                self.bridged["cmd_vel"] += 1
        if len(samples) > 1:
            with self._lock:
                self.dropped["cmd_vel_superseded"] = (self.dropped.get("cmd_vel_superseded", 0)
                                                      + len(samples) - 1)

    def _on_state(self, state: VehicleState, _key: str) -> None:
        self._yaw[state.id] = state.euler[2]
        try:
            self._odom_writer(state.id).write(odometry(state, self.types))
        except Exception as exc:  # a DDS write error must not reach Zenoh's thread
            self._drop("odom", exc)
            return
        with self._lock:
            self.bridged["odom"] += 1

    def _on_clock(self, tick: ClockTick, _key: str) -> None:
        sec, nsec = rosframes.stamp(tick.t)
        try:
            self._clock.write(self.types.Clock(clock=self.types.Time(sec=sec, nanosec=nsec)))
        except Exception as exc:
            self._drop("clock", exc)
            return
        with self._lock:
            self.bridged["clock"] += 1

    def _on_obstacles(self, obs: Obstacles, _key: str) -> None:
        try:
            self._obstacles.write(markers(obs, self.types))
        except Exception as exc:
            self._drop("obstacles", exc)
            return
        with self._lock:
            self.bridged["obstacles"] += 1

    def _on_status(self, status: WorldStatus, _key: str) -> None:
        if status.state in ("done", "failed") and self._on_done is not None:
            self._on_done()

    # ---- counters and shutdown ---------------------------------------------------------------
    def stats(self) -> dict[str, Any]:
        """Counters: bridged and dropped per topic, Zenoh-side losses, incompatible readers."""
        with self._lock:
            dropped = dict(self.dropped)
            out: dict[str, Any] = {"bridged": dict(self.bridged), "incompatible":
                                   self.incompatible, "vehicles": sorted(self._writers)}
        lost = self._state_sub.samples_lost + self._clock_sub.samples_lost
        decode = self.node.counters.get("decode_errors")
        if lost:
            dropped["zenoh_lost"] = lost
        if decode:
            dropped["decode_errors"] = decode
        out["dropped"] = dropped
        return out

    def close(self) -> None:
        """Stop the DDS readers (no more commands in), then the fleet side, then the DDS
        writers (idempotent). Cyclone deletes an entity with its last reference, and a delete
        waits for that entity's listener: never under ``_lock``, which listeners take."""
        with self._make_lock:
            readers, self._cmd_readers = list(self._cmd_readers.values()), {}
        readers.clear()
        self.node.close()
        with self._make_lock:
            writers, self._writers = list(self._writers.values()), {}
        writers.clear()
        self._clock = self._obstacles = None
        self.participant = None  # type: ignore[assignment]  # closed: DDS entities released


def cmd_bridge_dds(args: argparse.Namespace) -> int:
    import signal

    from .cli import _session

    stop, done = threading.Event(), threading.Event()
    for s in (signal.SIGINT, signal.SIGTERM):
        signal.signal(s, lambda *_: stop.set())
    domain = args.domain if args.domain is not None else int(os.environ.get("ROS_DOMAIN_ID",
                                                                            "0") or 0)
    if not 0 <= domain <= 232:
        print(f"zfleet bridge dds: --domain {domain}: expected 0..232 (RTPS port mapping)",
              file=sys.stderr)
        return EXIT_USAGE
    if not 1 <= args.depth <= 100_000:
        print(f"zfleet bridge dds: --depth {args.depth}: expected 1..100000", file=sys.stderr)
        return EXIT_USAGE
    try:
        import cyclonedds.domain  # noqa: F401
    except ImportError as exc:
        print(f"zfleet bridge dds: needs cyclonedds ({exc}): pip install 'zfleet[ros]'",
              file=sys.stderr)
        return EXIT_FAILED
    session = _session(args)
    bridge = DdsBridge(session, args.fleet, domain, args.depth,
                       on_done=done.set if args.exit_on_done else None)
    print(f"zfleet bridge dds: fleet {args.fleet!r} on DDS domain {domain}", file=sys.stderr,
          flush=True)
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
    d = sub.add_parser("dds", help="the fleet's states and clock as ROS 2 messages on DDS "
                       "(docs/INTEROP.md)", formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    d.add_argument("--fleet", default="default", help="fleet name")
    d.add_argument("--domain", type=int, default=None,
                   help="DDS domain id (default: $ROS_DOMAIN_ID, else 0)")
    d.add_argument("--depth", type=int, default=DEFAULT_DEPTH,
                   help="KEEP_LAST depth of the DDS writers (latched odometry per vehicle)")
    d.add_argument("--exit-on-done", action="store_true",
                   help="stop when the world reports done / failed (after --linger)")
    d.add_argument("--linger", type=float, default=1.0, metavar="S",
                   help="with --exit-on-done: seconds to stay for late DDS readers")
    _zenoh_flags(d)
    d.set_defaults(func=cmd_bridge_dds)
