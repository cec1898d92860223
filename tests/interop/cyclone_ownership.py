"""A plain CycloneDDS participant (no zfleet import, no ROS) reading one vehicle's odometry
through ``zfleet bridge dds``, for tests/test_interop.py (ownership, liveliness, discovery).

Declares nav_msgs/Odometry on ROS 2's DDS conventions by hand and reads ``--topic`` with three
readers:

- ``exclusive``: RELIABLE, EXCLUSIVE, a 2 s deadline: gets the strongest alive writer's samples;
- ``shared``: SHARED ownership, which an EXCLUSIVE writer does not offer: must get nothing;
- ``manual``: MANUAL_BY_TOPIC liveliness with a 0.5 s lease: asks more than a 2 s lease.

Prints one JSON line after ``--seconds`` (or on SIGTERM): the header stamps and ENU y of every
sample each reader got, its requested-incompatible count, and how many writers it matched.
"""

import argparse
import json
import signal
import time
from dataclasses import dataclass, field

from cyclonedds.core import Policy, Qos
from cyclonedds.domain import DomainParticipant
from cyclonedds.idl import IdlStruct
from cyclonedds.idl.types import array, float64, int32, uint32
from cyclonedds.sub import DataReader
from cyclonedds.topic import Topic
from cyclonedds.util import duration


@dataclass
class Time(IdlStruct, typename="builtin_interfaces::msg::dds_::Time_"):
    sec: int32 = 0
    nanosec: uint32 = 0


@dataclass
class Header(IdlStruct, typename="std_msgs::msg::dds_::Header_"):
    stamp: Time = field(default_factory=Time)
    frame_id: str = ""


@dataclass
class Point(IdlStruct, typename="geometry_msgs::msg::dds_::Point_"):
    x: float64 = 0.0
    y: float64 = 0.0
    z: float64 = 0.0


@dataclass
class Quaternion(IdlStruct, typename="geometry_msgs::msg::dds_::Quaternion_"):
    x: float64 = 0.0
    y: float64 = 0.0
    z: float64 = 0.0
    w: float64 = 1.0


@dataclass
class Pose(IdlStruct, typename="geometry_msgs::msg::dds_::Pose_"):
    position: Point = field(default_factory=Point)
    orientation: Quaternion = field(default_factory=Quaternion)


@dataclass
class PoseWithCovariance(IdlStruct, typename="geometry_msgs::msg::dds_::PoseWithCovariance_"):
    pose: Pose = field(default_factory=Pose)
    covariance: array[float64, 36] = field(default_factory=lambda: [0.0] * 36)


@dataclass
class Vector3(IdlStruct, typename="geometry_msgs::msg::dds_::Vector3_"):
    x: float64 = 0.0
    y: float64 = 0.0
    z: float64 = 0.0


@dataclass
class Twist(IdlStruct, typename="geometry_msgs::msg::dds_::Twist_"):
    linear: Vector3 = field(default_factory=Vector3)
    angular: Vector3 = field(default_factory=Vector3)


@dataclass
class TwistWithCovariance(IdlStruct, typename="geometry_msgs::msg::dds_::TwistWithCovariance_"):
    twist: Twist = field(default_factory=Twist)
    covariance: array[float64, 36] = field(default_factory=lambda: [0.0] * 36)


@dataclass
class Odometry(IdlStruct, typename="nav_msgs::msg::dds_::Odometry_"):
    header: Header = field(default_factory=Header)
    child_frame_id: str = ""
    pose: PoseWithCovariance = field(default_factory=PoseWithCovariance)
    twist: TwistWithCovariance = field(default_factory=TwistWithCovariance)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--domain", type=int, required=True)
    ap.add_argument("--topic", required=True)
    ap.add_argument("--seconds", type=float, default=20.0)
    args = ap.parse_args()
    dp = DomainParticipant(args.domain)
    topic = Topic(dp, args.topic, Odometry)
    reliable = Policy.Reliability.Reliable(duration(milliseconds=100))
    keep = Policy.History.KeepLast(1000)
    readers = {
        "exclusive": DataReader(
            dp,
            topic,
            qos=Qos(
                reliable, keep, Policy.Ownership.Exclusive, Policy.Deadline(duration(seconds=2))
            ),
        ),
        "shared": DataReader(dp, topic, qos=Qos(reliable, keep, Policy.Ownership.Shared)),
        "manual": DataReader(
            dp,
            topic,
            qos=Qos(
                reliable,
                keep,
                Policy.Ownership.Exclusive,
                Policy.Liveliness.ManualByTopic(duration(milliseconds=500)),
            ),
        ),
    }
    got = {name: [] for name in readers}
    matched = {name: 0 for name in readers}
    stop = []
    signal.signal(signal.SIGTERM, lambda *_: stop.append(1))
    end = time.monotonic() + args.seconds
    while time.monotonic() < end and not stop:
        for name, r in readers.items():
            for s in r.take(N=500):
                if isinstance(s, Odometry):  # not an InvalidSample (a writer going)
                    st = s.header.stamp
                    got[name].append(
                        (st.sec + st.nanosec * 1e-9, s.pose.pose.position.y, time.monotonic())
                    )
            matched[name] = max(matched[name], len(r.get_matched_publications()))
        time.sleep(0.02)
    print(
        json.dumps(
            {
                name: {
                    "samples": got[name],
                    "matched": matched[name],
                    "incompatible": r.get_requested_incompatible_qos_status().total_count,
                }
                for name, r in readers.items()
            }
        ),
        flush=True,
    )


if __name__ == "__main__":
    main()
