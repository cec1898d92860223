"""The bridge's own conversions (shared states, metrics, status) and ROS 2 names, beside the
ones both ROS paths share (middleware/ros2/convert.py: states, obstacles, clock; docs/INTEROP.md).

Frames: NED / FRD -> ENU ``map`` (middleware/ros2/frames.py, REP 103/105). ``types``:
launch/ros_types.py (and ros_types_extra.py for diagnostic_msgs), passed in so this module
imports without cyclonedds.
"""

from __future__ import annotations

from typing import Any

from zfleet.middleware.fleet.messages import MetricsSample, SharedState, WorldStatus
from zfleet.middleware.ros2 import frames as rosframes
from zfleet.middleware.ros2.convert import (
    clock,
    cmd_vel_topic,
    markers,
    odom_topic,
    odometry,
    ros_token,
)

# the shared conversions, re-exported: the bridge's modules import the ROS names from here
__all__ = [
    "clock",
    "cmd_vel_topic",
    "dds_topic",
    "fleet_topic",
    "markers",
    "metrics_diagnostics",
    "odom_topic",
    "odometry",
    "ros_token",
    "shared_odometry",
    "status_diagnostics",
    "vehicle_topic",
]


def vehicle_topic(fleet: str, vid: str, leaf: str) -> str:
    """``/zfleet/<fleet>/<id>/<leaf>`` in ROS 2 name tokens."""
    return f"/zfleet/{ros_token(fleet)}/{ros_token(vid)}/{leaf}"


def fleet_topic(fleet: str, leaf: str) -> str:
    """``/zfleet/<fleet>/<leaf>`` in ROS 2 name tokens."""
    return f"/zfleet/{ros_token(fleet)}/{leaf}"


def dds_topic(ros_name: str) -> str:
    """ROS 2's DDS topic name of a ROS name: ``rt`` + the name (``/clock`` -> ``rt/clock``)."""
    return "rt" + ros_name


# Odometry covariance of a quantity the message does not carry: a shared state has no
# attitude, so its orientation's variances (rows 3-5 of the 6x6 pose covariance) are this.
UNKNOWN_VARIANCE = 1e9


def shared_odometry(shared: SharedState, types: Any) -> Any:
    """What an agent shares (the paper's position + velocity, eq. 44's neighbour data, NED) as
    nav_msgs/Odometry: ``child_frame_id = "map"`` so the twist is the ENU world velocity; no
    attitude is shared, so the orientation is the identity with variance UNKNOWN_VARIANCE."""
    sec, nsec = rosframes.stamp(shared.t)
    px, py, pz = rosframes.ned_to_enu(shared.position)
    vx, vy, vz = rosframes.ned_to_enu(shared.velocity)
    t = types
    cov = [0.0] * 36
    for i in (3, 4, 5):
        cov[i * 6 + i] = UNKNOWN_VARIANCE
    return t.Odometry(
        header=t.Header(stamp=t.Time(sec=sec, nanosec=nsec), frame_id="map"),
        child_frame_id="map",
        pose=t.PoseWithCovariance(pose=t.Pose(position=t.Point(x=px, y=py, z=pz)), covariance=cov),
        twist=t.TwistWithCovariance(twist=t.Twist(linear=t.Vector3(x=vx, y=vy, z=vz))),
    )


def metrics_diagnostics(fleet: str, m: MetricsSample, extra: Any, types: Any) -> Any:
    """The world's live metrics as diagnostic_msgs/DiagnosticArray: one status
    ``zfleet/<fleet>/metrics``, level OK, a key / value per metric (``repr`` of the float:
    exact, and ``nan`` / ``inf`` survive)."""
    sec, nsec = rosframes.stamp(m.t)
    values = [extra.KeyValue(key="k", value=str(m.k))]
    for name in ("formation_error_m", "containment_error_m", "min_separation_m", "min_clearance_m"):
        values.append(extra.KeyValue(key=name, value=repr(float(getattr(m, name)))))
    return extra.DiagnosticArray(
        header=types.Header(stamp=types.Time(sec=sec, nanosec=nsec), frame_id="map"),
        status=[
            extra.DiagnosticStatus(
                level=extra.OK,
                name=f"zfleet/{fleet}/metrics",
                message="metrics",
                hardware_id="world",
                values=values,
            )
        ],
    )


def status_diagnostics(fleet: str, s: WorldStatus, extra: Any, types: Any) -> Any:
    """The world's status as diagnostic_msgs/DiagnosticArray: ``zfleet/<fleet>/world``, level
    ERROR when failed, else OK; message the state, values k, t and the detail."""
    sec, nsec = rosframes.stamp(s.t)
    level = extra.ERROR if s.state == "failed" else extra.OK
    values = [
        extra.KeyValue(key="state", value=s.state),
        extra.KeyValue(key="k", value=str(s.k)),
        extra.KeyValue(key="t", value=repr(float(s.t))),
        extra.KeyValue(key="detail", value=s.detail),
    ]
    return extra.DiagnosticArray(
        header=types.Header(stamp=types.Time(sec=sec, nanosec=nsec), frame_id="map"),
        status=[
            extra.DiagnosticStatus(
                level=level,
                name=f"zfleet/{fleet}/world",
                message=s.state,
                hardware_id="world",
                values=values,
            )
        ],
    )
