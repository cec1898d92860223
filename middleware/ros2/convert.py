"""VehicleState / Obstacles / the clock as ROS 2 messages, and the ROS names of fleet topics.

One conversion for both ROS paths: ``zfleet bridge dds`` builds launch/ros_types.py's
CycloneDDS structs with these functions, the world's rmw_zenoh publisher (rmw.py) types.py's
msgspec structs; ``types`` is either module. Frames: frames.py (REP 103 / 105), as
docs/INTEROP.md's table.
"""

from __future__ import annotations

from typing import Any

from zfleet.middleware.fleet.messages import Obstacles, VehicleState

from . import frames as rosframes

# How far an obstacle without a vertical limit is drawn above / below the surface (m): a marker
# has a finite height. The fleet's geometry (middleware/models/obstacles.py) is unbounded there.
UNBOUNDED_DRAW_M = 50.0
OBSTACLE_RGBA = (0.85, 0.35, 0.1, 0.8)


def ros_token(name: str) -> str:
    """A fleet name chunk (``[A-Za-z0-9_-]+``) as a ROS 2 name token (``[A-Za-z0-9_]``, not
    starting with a digit): ``-`` becomes ``_``, a leading digit gets a ``_`` in front."""
    out = name.replace("-", "_")
    return f"_{out}" if out[:1].isdigit() else out


def odom_topic(fleet: str, vid: str) -> str:
    """The ROS 2 name of a vehicle's odometry, ``/zfleet/<fleet>/<id>/odom``."""
    return f"/zfleet/{ros_token(fleet)}/{ros_token(vid)}/odom"


def cmd_vel_topic(fleet: str, vid: str) -> str:
    """The ROS 2 name an external leader's velocity commands come in on."""
    return f"/zfleet/{ros_token(fleet)}/{ros_token(vid)}/cmd_vel"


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
        out.append(
            t.Marker(
                header=t.Header(frame_id="map"),
                ns="zfleet/obstacles",
                id=i,
                type=kind,
                action=t.ADD,
                pose=t.Pose(position=t.Point(x=cx, y=cy, z=cz)),
                scale=scale,
                color=t.ColorRGBA(r=r, g=g, b=b, a=a),
            )
        )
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
        pose=t.PoseWithCovariance(
            pose=t.Pose(
                position=t.Point(x=px, y=py, z=pz), orientation=t.Quaternion(x=qx, y=qy, z=qz, w=qw)
            )
        ),
        twist=t.TwistWithCovariance(
            twist=t.Twist(linear=t.Vector3(x=vx, y=vy, z=vz), angular=t.Vector3(x=wx, y=wy, z=wz))
        ),
    )


def clock(t: float, types: Any) -> Any:
    """Sim time ``t`` as rosgraph_msgs/Clock (``use_sim_time`` nodes run on the fleet's time)."""
    sec, nsec = rosframes.stamp(t)
    return types.Clock(clock=types.Time(sec=sec, nanosec=nsec))
