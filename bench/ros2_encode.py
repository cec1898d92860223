"""What `--ros2` costs the world per state: VehicleState -> Odometry -> CDR (issue 21.2).

``python -m bench.ros2_encode [--n 5000] [--repeat 5]``: in-process, best of ``--repeat`` runs
of ``--n`` calls each, against the fleet's own encoding of the same state (msgpack) measured
in the same run: the conversion alone (middleware/ros2/convert.py), the conversion and CDR
(middleware/ros2/cdr.py), and the CDR decode of a Twist (cmd_vel in). Prints one line each
and the ratio to the baseline.
"""

from __future__ import annotations

import argparse
import timeit
from collections.abc import Callable

import msgspec

from zfleet.middleware.fleet.messages import VehicleState
from zfleet.middleware.ros2 import cdr, convert
from zfleet.middleware.ros2 import types as ros_types


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=5000)
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args()
    s = VehicleState(
        k=3,
        t=1.25,
        id="uav1",
        kind="uav",
        position=(1.0, 2.0, -3.0),
        velocity=(0.1, 0.2, 0.3),
        euler=(0.01, 0.02, 0.3),
        omega=(0.1, 0.2, 0.3),
        x=tuple([0.0] * 12),
    )
    enc = msgspec.msgpack.Encoder()
    twist = cdr.encode("geometry_msgs/msg/Twist", ros_types.Twist(linear=ros_types.Vector3(x=0.4)))

    def best(fn: Callable[[], object]) -> float:
        return min(timeit.repeat(fn, number=args.n, repeat=args.repeat)) / args.n * 1e6

    base = best(lambda: enc.encode(s))
    rows = [
        ("msgpack VehicleState (baseline)", base),
        ("VehicleState -> Odometry", best(lambda: convert.odometry(s, ros_types))),
        (
            "VehicleState -> Odometry -> CDR",
            best(lambda: cdr.encode("nav_msgs/msg/Odometry", convert.odometry(s, ros_types))),
        ),
        (
            "CDR Twist -> struct (cmd_vel in)",
            best(lambda: cdr.decode("geometry_msgs/msg/Twist", twist)),
        ),
    ]
    for name, us in rows:
        print(f"{name:34s} {us:8.2f} us  {us / base:6.1f}x")


if __name__ == "__main__":
    main()
