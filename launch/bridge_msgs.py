"""The fleet's messages as ROS 2 messages, and the ROS 2 names they go under (docs/INTEROP.md).

Frames: NED / FRD -> ENU ``map`` / FLU ``<id>/base_link`` (launch/rosframes.py, REP 103/105).
``types``: launch/ros_types.py (and ros_types_extra.py for diagnostic_msgs), passed in so this
module imports without cyclonedds.
"""

from __future__ import annotations

from typing import Any

from zfleet.middleware.messages import (
    MetricsSample,
    Obstacles,
    SharedState,
    VehicleState,
    WorldStatus,
)

from . import rosframes

# How far an obstacle without a vertical limit is drawn above / below the surface (m): a marker
# has a finite height. The fleet's geometry (middleware/obstacles.py) is unbounded there.
UNBOUNDED_DRAW_M = 50.0
OBSTACLE_RGBA = (0.85, 0.35, 0.1, 0.8)


def ros_token(name: str) -> str:
    """A fleet name chunk (``[A-Za-z0-9_-]+``) as a ROS 2 name token (``[A-Za-z0-9_]``, not
    starting with a digit): ``-`` becomes ``_``, a leading digit gets a ``_`` in front."""
    out = name.replace("-", "_")
    return f"_{out}" if out[:1].isdigit() else out


def vehicle_topic(fleet: str, vid: str, leaf: str) -> str:
    """``/zfleet/<fleet>/<id>/<leaf>`` in ROS 2 name tokens."""
    return f"/zfleet/{ros_token(fleet)}/{ros_token(vid)}/{leaf}"


def fleet_topic(fleet: str, leaf: str) -> str:
    """``/zfleet/<fleet>/<leaf>`` in ROS 2 name tokens."""
    return f"/zfleet/{ros_token(fleet)}/{leaf}"


def odom_topic(fleet: str, vid: str) -> str:
    """The ROS 2 name of a vehicle's odometry, ``/zfleet/<fleet>/<id>/odom``."""
    return vehicle_topic(fleet, vid, "odom")


def cmd_vel_topic(fleet: str, vid: str) -> str:
    """The ROS 2 name an external leader's velocity commands come in on."""
    return vehicle_topic(fleet, vid, "cmd_vel")


def dds_topic(ros_name: str) -> str:
    """ROS 2's DDS topic name of a ROS name: ``rt`` + the name (``/clock`` -> ``rt/clock``)."""
    return "rt" + ros_name


def markers(obs: Obstacles, types: Any) -> Any:
    """The world's obstacles as visualization_msgs/MarkerArray in ``map`` (ENU): a sphere, or a
    cylinder from its NED ``z_min`` (top) to ``z_max`` (bottom), a missing limit drawn
    UNBOUNDED_DRAW_M from the surface."""
    t = types
    out = []
    for i, o in enumerate(obs.obstacles):
        cx, cy, cz = rosframes.ned_to_enu(o.center)
        d = 2.0 * o.radius
        if o.shape == "sphere":
            kind, scale = t.SPHERE, t.Vector3(x=d, y=d, z=d)
        else:
            top = o.z_min if o.z_min is not None else -UNBOUNDED_DRAW_M  # NED
            bottom = o.z_max if o.z_max is not None else UNBOUNDED_DRAW_M
            kind, scale = t.CYLINDER, t.Vector3(x=d, y=d, z=bottom - top)
            cz = -(top + bottom) / 2.0
        r, g, b, a = OBSTACLE_RGBA
        out.append(t.Marker(header=t.Header(frame_id="map"), ns="zfleet/obstacles", id=i,
                            type=kind, action=t.ADD,
                            pose=t.Pose(position=t.Point(x=cx, y=cy, z=cz)), scale=scale,
                            color=t.ColorRGBA(r=r, g=g, b=b, a=a)))
    return t.MarkerArray(markers=out)


def odometry(state: VehicleState, types: Any) -> Any:
    """A VehicleState (NED, FRD) as nav_msgs/Odometry (map ENU, body FLU); covariances zero
    (the world's state is exact: ground truth in simulation)."""
    sec, nsec = rosframes.stamp(state.t)
    px, py, pz = rosframes.ned_to_enu(state.position)
    qx, qy, qz, qw = rosframes.quaternion(rosframes.rotation_enu_flu(state.euler))
    vx, vy, vz = rosframes.body_velocity_flu(state.euler, state.velocity)
    wx, wy, wz = rosframes.frd_to_flu(state.omega)
    t = types
    return t.Odometry(
        header=t.Header(stamp=t.Time(sec=sec, nanosec=nsec), frame_id="map"),
        child_frame_id=f"{ros_token(state.id)}/base_link",
        pose=t.PoseWithCovariance(pose=t.Pose(position=t.Point(x=px, y=py, z=pz),
                                              orientation=t.Quaternion(x=qx, y=qy, z=qz, w=qw))),
        twist=t.TwistWithCovariance(twist=t.Twist(linear=t.Vector3(x=vx, y=vy, z=vz),
                                                  angular=t.Vector3(x=wx, y=wy, z=wz))))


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
        pose=t.PoseWithCovariance(pose=t.Pose(position=t.Point(x=px, y=py, z=pz)),
                                  covariance=cov),
        twist=t.TwistWithCovariance(twist=t.Twist(linear=t.Vector3(x=vx, y=vy, z=vz))))


def metrics_diagnostics(fleet: str, m: MetricsSample, extra: Any, types: Any) -> Any:
    """The world's live metrics as diagnostic_msgs/DiagnosticArray: one status
    ``zfleet/<fleet>/metrics``, level OK, a key / value per metric (``repr`` of the float:
    exact, and ``nan`` / ``inf`` survive)."""
    sec, nsec = rosframes.stamp(m.t)
    values = [extra.KeyValue(key="k", value=str(m.k))]
    for name in ("formation_error_m", "containment_error_m", "min_separation_m",
                 "min_clearance_m"):
        values.append(extra.KeyValue(key=name, value=repr(float(getattr(m, name)))))
    return extra.DiagnosticArray(
        header=types.Header(stamp=types.Time(sec=sec, nanosec=nsec), frame_id="map"),
        status=[extra.DiagnosticStatus(level=extra.OK, name=f"zfleet/{fleet}/metrics",
                                       message="metrics", hardware_id="world", values=values)])


def status_diagnostics(fleet: str, s: WorldStatus, extra: Any, types: Any) -> Any:
    """The world's status as diagnostic_msgs/DiagnosticArray: ``zfleet/<fleet>/world``, level
    ERROR when failed, else OK; message the state, values k, t and the detail."""
    sec, nsec = rosframes.stamp(s.t)
    level = extra.ERROR if s.state == "failed" else extra.OK
    values = [extra.KeyValue(key="state", value=s.state), extra.KeyValue(key="k", value=str(s.k)),
              extra.KeyValue(key="t", value=repr(float(s.t))),
              extra.KeyValue(key="detail", value=s.detail)]
    return extra.DiagnosticArray(
        header=types.Header(stamp=types.Time(sec=sec, nanosec=nsec), frame_id="map"),
        status=[extra.DiagnosticStatus(level=level, name=f"zfleet/{fleet}/world",
                                       message=s.state, hardware_id="world", values=values)])
