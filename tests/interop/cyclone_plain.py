"""A plain CycloneDDS participant (no zfleet import, no ROS), for tests/test_interop.py.

Declares ROS 2's rosgraph_msgs/Clock on its DDS conventions by hand and reads ``rt/clock`` with
two readers: RELIABLE + VOLATILE (what the bridge offers: must get data) and RELIABLE +
TRANSIENT_LOCAL (asks more durability than a VOLATILE writer offers: must get none, and see a
requested-incompatible-QoS status). Prints one JSON line after ``--seconds``.
"""

import argparse
import json
import time
from dataclasses import dataclass

from cyclonedds.core import Policy, Qos
from cyclonedds.domain import DomainParticipant
from cyclonedds.idl import IdlStruct
from cyclonedds.idl.types import int32, uint32
from cyclonedds.sub import DataReader
from cyclonedds.topic import Topic
from cyclonedds.util import duration


@dataclass
class Time(IdlStruct, typename="builtin_interfaces::msg::dds_::Time_"):
    sec: int32 = 0
    nanosec: uint32 = 0


@dataclass
class Clock(IdlStruct, typename="rosgraph_msgs::msg::dds_::Clock_"):
    clock: Time = None  # type: ignore[assignment]


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--domain", type=int, required=True)
    ap.add_argument("--seconds", type=float, default=20.0)
    args = ap.parse_args()
    dp = DomainParticipant(args.domain)
    topic = Topic(dp, "rt/clock", Clock)
    reliable = Policy.Reliability.Reliable(duration(milliseconds=100))
    ok = DataReader(
        dp, topic, qos=Qos(reliable, Policy.Durability.Volatile, Policy.History.KeepLast(100))
    )
    strict = DataReader(
        dp, topic, qos=Qos(reliable, Policy.Durability.TransientLocal, Policy.History.KeepLast(100))
    )
    got = {"ok": [], "strict": 0}
    end = time.monotonic() + args.seconds
    while time.monotonic() < end:
        # take() also hands over InvalidSample entries (the writer's instance state going
        # away when the bridge stops): only data samples count
        for s in ok.take(N=100):
            if isinstance(s, Clock):
                got["ok"].append(s.clock.sec + s.clock.nanosec * 1e-9)
        got["strict"] += sum(isinstance(s, Clock) for s in strict.take(N=100))
        time.sleep(0.02)
    status = strict.get_requested_incompatible_qos_status()
    print(
        json.dumps(
            {
                "ok": got["ok"],
                "strict_samples": got["strict"],
                "strict_incompatible": status.total_count,
                "matched_ok": len(ok.get_matched_publications()),
            }
        ),
        flush=True,
    )


if __name__ == "__main__":
    main()
