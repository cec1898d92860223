"""The fleet's NED frames as the frames a ROS 2 user expects (REP 103, REP 105).

zfleet's world frame is NED (x north, y east, z down) and its body frame FRD (x forward,
y right, z down), as the paper's eqs. (1) and (9). ROS uses ENU for the world (``map``:
x east, y north, z up) and FLU for the body (``base_link``: x forward, y left, z up). Both
changes of basis are proper rotations, so a pose maps to a pose:

    p_enu = M p_ned,            M = [[0, 1, 0], [1, 0, 0], [0, 0, -1]]
    R_enu_flu = M R_ned_frd B,  B = diag(1, -1, -1)   (B = B^T = B^-1)

with R_ned_frd = Rz(psi) Ry(theta) Rx(phi) from the state's Euler angles (eq. 1's ZYX order).
nav_msgs/Odometry carries the pose in ``header.frame_id`` (map, ENU) and the twist in
``child_frame_id`` (the body, FLU): v_flu = R_enu_flu^T M v_ned, omega_flu = B omega_frd.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

Vec = tuple[float, float, float]
Quat = tuple[float, float, float, float]  # (x, y, z, w), geometry_msgs/Quaternion's order
Mat = tuple[Vec, Vec, Vec]


def ned_to_enu(v: Sequence[float]) -> Vec:
    """A world-frame vector (position, velocity) from NED to ENU: (y, x, -z)."""
    return (float(v[1]), float(v[0]), -float(v[2]))


def frd_to_flu(v: Sequence[float]) -> Vec:
    """A body-frame vector (angular rate) from FRD to FLU: (x, -y, -z)."""
    return (float(v[0]), -float(v[1]), -float(v[2]))


def rotation_ned_frd(euler: Sequence[float]) -> Mat:
    """R_ned_frd = Rz(psi) Ry(theta) Rx(phi) (eq. 1), rows of the matrix."""
    phi, theta, psi = (float(a) for a in euler)
    cf, sf = math.cos(phi), math.sin(phi)
    ct, st = math.cos(theta), math.sin(theta)
    cp, sp = math.cos(psi), math.sin(psi)
    return (
        (cp * ct, cp * st * sf - sp * cf, cp * st * cf + sp * sf),
        (sp * ct, sp * st * sf + cp * cf, sp * st * cf - cp * sf),
        (-st, ct * sf, ct * cf),
    )


def rotation_enu_flu(euler: Sequence[float]) -> Mat:
    """R_enu_flu = M R_ned_frd B: rows of R swapped (x <-> y) and the third negated (M), then
    the second and third columns negated (B)."""
    r = rotation_ned_frd(euler)
    rows = (r[1], r[0], tuple(-x for x in r[2]))
    return tuple((row[0], -row[1], -row[2]) for row in rows)  # type: ignore[return-value]


def quaternion(r: Mat) -> Quat:
    """The unit quaternion (x, y, z, w), w >= 0, of a rotation matrix (Shepperd's method:
    the largest of the four squared components is taken first, for accuracy)."""
    (m00, m01, m02), (m10, m11, m12), (m20, m21, m22) = r
    tr = m00 + m11 + m22
    if tr > 0.0:
        s = 2.0 * math.sqrt(1.0 + tr)
        q = ((m21 - m12) / s, (m02 - m20) / s, (m10 - m01) / s, 0.25 * s)
    elif m00 >= m11 and m00 >= m22:
        s = 2.0 * math.sqrt(max(1.0 + m00 - m11 - m22, 0.0))
        q = (0.25 * s, (m01 + m10) / s, (m02 + m20) / s, (m21 - m12) / s)
    elif m11 >= m22:
        s = 2.0 * math.sqrt(max(1.0 + m11 - m00 - m22, 0.0))
        q = ((m01 + m10) / s, 0.25 * s, (m12 + m21) / s, (m02 - m20) / s)
    else:
        s = 2.0 * math.sqrt(max(1.0 + m22 - m00 - m11, 0.0))
        q = ((m02 + m20) / s, (m12 + m21) / s, 0.25 * s, (m10 - m01) / s)
    n = math.sqrt(sum(c * c for c in q))
    x, y, z, w = (c / n for c in q)
    return (-x, -y, -z, -w) if w < 0.0 else (x, y, z, w)


def body_velocity_flu(euler: Sequence[float], v_ned: Sequence[float]) -> Vec:
    """The world-frame NED velocity in the body's FLU frame: R_enu_flu^T M v_ned."""
    r = rotation_enu_flu(euler)
    v = ned_to_enu(v_ned)
    return tuple(sum(r[i][j] * v[i] for i in range(3)) for j in range(3))  # type: ignore[return-value]


def heading_velocity_to_ned(psi: float, v_flu: Sequence[float]) -> Vec:
    """A cmd_vel linear velocity (ROS: in the body frame, FLU) as a NED world velocity, taking
    only the vehicle's heading ``psi`` (roll and pitch are the vehicle's own business: a
    quadrotor tilts to move). forward = (cos psi, sin psi, 0), left = (sin psi, -cos psi, 0),
    up = (0, 0, -1) in NED."""
    vx, vy, vz = (float(c) for c in v_flu)
    c, s = math.cos(psi), math.sin(psi)
    return (vx * c + vy * s, vx * s - vy * c, -vz)


def enu_to_ned(v: Sequence[float]) -> Vec:
    """The inverse of :func:`ned_to_enu` (M is its own inverse)."""
    return ned_to_enu(v)


def stamp(t: float) -> tuple[int, int]:
    """Sim time ``t`` (s, >= 0) as builtin_interfaces/Time (sec, nanosec), nanosec < 1e9."""
    ns = max(0, round(float(t) * 1e9))
    return ns // 1_000_000_000, ns % 1_000_000_000
