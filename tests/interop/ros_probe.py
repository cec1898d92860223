"""A real ROS 2 node (rclpy, Fast DDS) in its own process, for tests/test_interop.py: no zfleet
import. ``odom`` mode subscribes to one vehicle's nav_msgs/Odometry (RELIABLE, TRANSIENT_LOCAL,
KEEP_LAST) and to /clock, and writes what it got as JSON when it stops (after ``--seconds``, or
``--count`` odometry samples, or SIGTERM)."""

from __future__ import annotations

import argparse
import json
import signal
import time


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--topic", required=True)
    ap.add_argument("--out", required=True)
    ap.add_argument("--seconds", type=float, default=30.0)
    ap.add_argument("--count", type=int, default=0)
    ap.add_argument("--depth", type=int, default=10)
    ap.add_argument(
        "--strict-topic",
        default="",
        help="also subscribe here asking a 1 ms deadline (no writer offers one)",
    )
    args = ap.parse_args()

    import rclpy
    from nav_msgs.msg import Odometry
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
    from rclpy.signals import SignalHandlerOptions
    from rosgraph_msgs.msg import Clock

    stop: list[int] = []
    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)  # SIGTERM: write, then exit
    signal.signal(signal.SIGTERM, lambda *_: stop.append(1))
    node = rclpy.create_node("zfleet_probe")
    odom: list[dict] = []
    clock: list[float] = []
    qos = QoSProfile(
        depth=args.depth,
        reliability=ReliabilityPolicy.RELIABLE,
        durability=DurabilityPolicy.TRANSIENT_LOCAL,
        history=HistoryPolicy.KEEP_LAST,
    )

    def on_odom(m: Odometry) -> None:
        p, q, v = m.pose.pose.position, m.pose.pose.orientation, m.twist.twist.linear
        odom.append(
            {
                "t": m.header.stamp.sec + m.header.stamp.nanosec * 1e-9,
                "frame_id": m.header.frame_id,
                "child_frame_id": m.child_frame_id,
                "p": [p.x, p.y, p.z],
                "q": [q.x, q.y, q.z, q.w],
                "v": [v.x, v.y, v.z],
                "recv": time.time(),
            }
        )

    node.create_subscription(Odometry, args.topic, on_odom, qos)
    strict: dict[str, int] = {"samples": 0, "incompatible": 0}
    if args.strict_topic:
        from rclpy.duration import Duration
        from rclpy.event_handler import SubscriptionEventCallbacks

        def on_incompatible(_ev: object) -> None:
            strict["incompatible"] += 1

        node.create_subscription(
            Odometry,
            args.strict_topic,
            lambda _m: strict.__setitem__("samples", strict["samples"] + 1),
            QoSProfile(
                depth=10, reliability=ReliabilityPolicy.RELIABLE, deadline=Duration(seconds=0.001)
            ),
            event_callbacks=SubscriptionEventCallbacks(incompatible_qos=on_incompatible),
        )
    node.create_subscription(
        Clock,
        "/clock",
        lambda m: clock.append(m.clock.sec + m.clock.nanosec * 1e-9),
        QoSProfile(depth=10),
    )
    print("probe ready", flush=True)
    end = time.monotonic() + args.seconds
    while not stop and time.monotonic() < end and not (args.count and len(odom) >= args.count):
        rclpy.spin_once(node, timeout_sec=0.1)
    info = [
        {
            "node": i.node_name,
            "reliability": str(i.qos_profile.reliability),
            "durability": str(i.qos_profile.durability),
        }
        for i in node.get_publishers_info_by_topic(args.topic)
    ]
    with open(args.out, "w") as f:
        json.dump({"odom": odom, "clock": clock, "publishers": info, "strict": strict}, f)
    node.destroy_node()
    rclpy.shutdown()


if __name__ == "__main__":
    main()
