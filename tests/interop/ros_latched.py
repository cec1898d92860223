"""A late-joining ROS 2 node (rclpy, Fast DDS), for tests/test_interop.py: no zfleet import.
Subscribes to a visualization_msgs/MarkerArray with RELIABLE + TRANSIENT_LOCAL, waits for one
sample (at most ``--seconds``) and prints it as one JSON line."""

from __future__ import annotations

import argparse
import json
import time


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--topic", required=True)
    ap.add_argument("--seconds", type=float, default=20.0)
    args = ap.parse_args()

    import rclpy
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from visualization_msgs.msg import MarkerArray

    rclpy.init()
    node = rclpy.create_node("zfleet_late_joiner")
    got: list[MarkerArray] = []
    node.create_subscription(
        MarkerArray,
        args.topic,
        got.append,
        QoSProfile(
            depth=1,
            reliability=ReliabilityPolicy.RELIABLE,
            durability=DurabilityPolicy.TRANSIENT_LOCAL,
        ),
    )
    joined = time.time()
    end = time.monotonic() + args.seconds
    while not got and time.monotonic() < end:
        rclpy.spin_once(node, timeout_sec=0.1)
    out = [
        {
            "type": m.type,
            "frame_id": m.header.frame_id,
            "ns": m.ns,
            "id": m.id,
            "p": [m.pose.position.x, m.pose.position.y, m.pose.position.z],
            "scale": [m.scale.x, m.scale.y, m.scale.z],
        }
        for m in (got[0].markers if got else [])
    ]
    print(json.dumps({"joined": joined, "received": bool(got), "markers": out}), flush=True)
    node.destroy_node()
    rclpy.shutdown()


if __name__ == "__main__":
    main()
