"""The world's ROS 2 face on rmw_zenoh: the fleet's state, clock and obstacles as ROS topics.

``zfleet world --ros2`` (and ``zfleet run --ros2``) make the world server also publish, on its
own Zenoh session, what a ROS 2 node on rmw_zenoh subscribes to with no bridge: one ROS node
``/zfleet/<fleet>/world`` with a publisher per topic (docs/INTEROP.md's table):

- ``/zfleet/<fleet>/<id>/odom``, nav_msgs/msg/Odometry, RELIABLE, TRANSIENT_LOCAL, KEEP_LAST
  ``depth``: a late joiner gets the last ``depth`` states;
- ``/clock``, rosgraph_msgs/msg/Clock, RELIABLE, VOLATILE, KEEP_LAST ``depth``;
- ``/zfleet/<fleet>/obstacles``, visualization_msgs/msg/MarkerArray, RELIABLE,
  TRANSIENT_LOCAL, KEEP_LAST 1;
- in: ``/zfleet/<fleet>/<id>/cmd_vel``, geometry_msgs/msg/Twist, a subscription (BEST_EFFORT,
  KEEP_LAST 1) for each leader the scenario marks external: the linear velocity in the
  vehicle's heading frame, turned into NED with its latest yaw (frames.py, as the DDS bridge
  does) and handed to the caller's ``on_command`` (the CLI puts it on the fleet's
  ``ext/<id>`` key as a VelocityCommand).

Each is what rmw_zenoh declares for that QoS (rmw.py has the format): an advanced publisher,
with a cache of ``depth`` samples, publisher detection and sporadic-heartbeat miss detection
when TRANSIENT_LOCAL; congestion DROP (KEEP_LAST), so a slow ROS reader never holds up the
world; the node's and each publisher's liveliness token; every sample CDR with the 33-byte
attachment. This module is the second seam to Zenoh beside pubsub.py: the wire here is ROS's
(CDR, rmw_zenoh keys and tokens), not the fleet's msgpack protocol, so it does not go through
Node. A sample that cannot be encoded is counted (``errors``) and logged, rate-limited.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable, Sequence
from typing import Any

import zenoh
import zenoh.ext

from zfleet.middleware.dds.ratelimit import RateLimitedLog
from zfleet.middleware.fleet.messages import Obstacle, Obstacles, VehicleState

from . import cdr, convert, frames, rmw
from . import types as ros_types
from .typehash import type_hash

log = logging.getLogger("zfleet.ros2")
DEFAULT_DEPTH = 10
ODOMETRY, CLOCK, MARKERS = (
    "nav_msgs/msg/Odometry",
    "rosgraph_msgs/msg/Clock",
    "visualization_msgs/msg/MarkerArray",
)
TWIST = "geometry_msgs/msg/Twist"
# (vehicle id, NED velocity m/s): what a cmd_vel sample becomes
CommandCallback = Callable[[str, tuple[float, float, float]], None]
NODE_ID = 0
# rmw_zenoh's SAMPLE_MISS_DETECTION_HEARTBEAT_PERIOD for RELIABLE + TRANSIENT_LOCAL (s)
HEARTBEAT_S = 1.0


class _Topic:
    """One ROS publisher: its liveliness token, Zenoh publisher, GID and sequence number."""

    def __init__(
        self,
        session: zenoh.Session,
        domain: int,
        zid: str,
        entity_id: int,
        namespace: str,
        node: str,
        name: str,
        type_name: str,
        qos: rmw.RmwQos,
    ) -> None:
        self.name, self.type_name = name, type_name
        dds, th = rmw.dds_type_name(type_name), type_hash(type_name)
        self.key = rmw.topic_key(domain, name, dds, th)
        self.token_key = rmw.endpoint_token(
            domain, zid, NODE_ID, entity_id, rmw.PUBLISHER, namespace, node, name, dds, th, qos
        )
        self.gid = rmw.entity_gid(self.token_key)
        self.seq = 0
        latched = qos.durability == rmw.TRANSIENT_LOCAL
        self.pub = zenoh.ext.declare_advanced_publisher(
            session,
            self.key,
            congestion_control=zenoh.CongestionControl.DROP,
            reliability=zenoh.Reliability.RELIABLE,
            cache=zenoh.ext.CacheConfig(max_samples=qos.depth) if latched else None,
            publisher_detection=latched or None,
            sample_miss_detection=(
                zenoh.ext.MissDetectionConfig(heartbeat=None, sporadic_heartbeat=HEARTBEAT_S)
                if latched and qos.reliability == rmw.RELIABLE
                else None
            ),
        )
        self.token = session.liveliness().declare_token(self.token_key)

    def put(self, payload: bytes) -> None:
        self.seq += 1  # rmw_zenoh numbers a publisher's samples from 1
        self.pub.put(payload, attachment=rmw.attachment(self.seq, time.time_ns(), self.gid))

    def close(self) -> None:
        try:
            self.token.undeclare()
            self.pub.undeclare()
        except zenoh.ZError:  # the session closed under it
            pass


class _CmdVel:
    """One ROS subscription: a Zenoh subscriber on the Twist key and its MS token."""

    def __init__(
        self,
        session: zenoh.Session,
        domain: int,
        zid: str,
        entity_id: int,
        namespace: str,
        node: str,
        name: str,
        on_sample: Callable[[bytes], None],
    ) -> None:
        dds, th = rmw.dds_type_name(TWIST), type_hash(TWIST)
        qos = rmw.RmwQos(reliability=rmw.BEST_EFFORT, depth=1)  # every publisher matches
        self.key = rmw.topic_key(domain, name, dds, th)
        self.token_key = rmw.endpoint_token(
            domain, zid, NODE_ID, entity_id, rmw.SUBSCRIPTION, namespace, node, name, dds, th, qos
        )
        self.sub = session.declare_subscriber(self.key, lambda s: on_sample(s.payload.to_bytes()))
        self.token = session.liveliness().declare_token(self.token_key)

    def close(self) -> None:
        try:
            self.token.undeclare()
            self.sub.undeclare()
        except zenoh.ZError:
            pass


class RmwZenohPublisher:
    """The world's ROS 2 topics on ``session`` for fleet ``fleet``, ROS domain ``domain``:
    call :meth:`state` and :meth:`clock` each tick, :meth:`obstacles` once. ``on_command``
    gets the velocity commands of the ``external`` leaders (NED, m/s)."""

    def __init__(
        self,
        session: zenoh.Session,
        fleet: str,
        domain: int,
        vehicle_ids: Sequence[str],
        depth: int = DEFAULT_DEPTH,
        external: Sequence[str] = (),
        on_command: CommandCallback | None = None,
    ) -> None:
        self.domain = domain
        self.errors = 0
        self.sent = 0
        self.commands = 0
        self.rejected = 0
        self._yaw: dict[str, float] = {}
        self._on_command = on_command
        self._ratelog = RateLimitedLog(log)
        zid = str(session.info.zid())
        self.namespace, self.node = f"/zfleet/{convert.ros_token(fleet)}", "world"
        self.node_key = rmw.node_token(domain, zid, NODE_ID, self.namespace, self.node)
        self._node_token = session.liveliness().declare_token(self.node_key)
        latched = rmw.RmwQos(durability=rmw.TRANSIENT_LOCAL, depth=depth)
        self.topics: list[_Topic] = []

        def topic(name: str, type_name: str, qos: rmw.RmwQos) -> _Topic:
            t = _Topic(
                session,
                domain,
                zid,
                len(self.topics) + 1,
                self.namespace,
                self.node,
                name,
                type_name,
                qos,
            )
            self.topics.append(t)
            return t

        self._odom = {
            vid: topic(convert.odom_topic(fleet, vid), ODOMETRY, latched) for vid in vehicle_ids
        }
        self._clock = topic("/clock", CLOCK, rmw.RmwQos(depth=depth))
        self._markers = topic(
            f"/zfleet/{convert.ros_token(fleet)}/obstacles",
            MARKERS,
            rmw.RmwQos(durability=rmw.TRANSIENT_LOCAL, depth=1),
        )
        self.cmd_vel = [
            _CmdVel(
                session,
                domain,
                zid,
                len(self.topics) + 1 + i,
                self.namespace,
                self.node,
                convert.cmd_vel_topic(fleet, vid),
                self._twist_handler(vid),
            )
            for i, vid in enumerate(external if on_command is not None else ())
        ]

    def _twist_handler(self, vid: str) -> Callable[[bytes], None]:
        return lambda raw: self._on_twist(vid, raw)

    def _on_twist(self, vid: str, raw: bytes) -> None:
        """A Twist from ROS (on Zenoh's thread): decoded, checked, turned into NED."""
        try:
            lin = cdr.decode(TWIST, raw).linear
            v = frames.heading_velocity_to_ned(self._yaw.get(vid, 0.0), (lin.x, lin.y, lin.z))
            if not all(math.isfinite(c) for c in v):
                raise ValueError(f"linear = ({lin.x}, {lin.y}, {lin.z}): not finite")
        except ValueError as exc:
            self.rejected += 1
            self._ratelog.warning(f"cmd_vel/{vid}", "ros2: cmd_vel of %s refused: %s", vid, exc)
            return
        self.commands += 1
        assert self._on_command is not None
        try:
            self._on_command(vid, v)
        except Exception as exc:  # never raise into Zenoh's thread
            self.rejected += 1
            self._ratelog.warning(f"cmd/{vid}", "ros2: command of %s not forwarded: %s", vid, exc)

    def _send(self, topic: _Topic, msg: Any) -> None:
        try:
            payload = cdr.encode(topic.type_name, msg)
        except (ValueError, TypeError, OverflowError, UnicodeError) as exc:
            self.errors += 1
            self._ratelog.warning(topic.name, "ros2: %s not sent: %s", topic.name, exc)
            return
        topic.put(payload)
        self.sent += 1

    def state(self, s: VehicleState) -> None:
        """One vehicle's state as nav_msgs/Odometry on its odom topic."""
        t = self._odom.get(s.id)
        self._yaw[s.id] = float(s.euler[2])  # cmd_vel is in the heading frame
        if t is None:
            self.errors += 1
            self._ratelog.warning("id", "ros2: state of unknown vehicle %r not sent", s.id)
            return
        self._send(t, convert.odometry(s, ros_types))

    def clock(self, t: float) -> None:
        """Sim time ``t`` on /clock."""
        self._send(self._clock, convert.clock(t, ros_types))

    def obstacles(self, obstacles: Sequence[Obstacle]) -> None:
        """The world's obstacles as a latched MarkerArray."""
        self._send(self._markers, convert.markers(Obstacles(obstacles=tuple(obstacles)), ros_types))

    def stats(self) -> dict[str, int]:
        return {
            "sent": self.sent,
            "errors": self.errors,
            "commands": self.commands,
            "rejected": self.rejected,
        }

    def close(self) -> None:
        for c in self.cmd_vel:  # first: no command arrives for a closing session
            c.close()
        for t in self.topics:
            t.close()
        try:
            self._node_token.undeclare()
        except zenoh.ZError:
            pass
