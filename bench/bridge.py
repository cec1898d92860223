"""`zfleet bridge dds` against a direct DDS path, side by side in one run (issue 21).

``python -m bench.bridge [--n 3000] [--rate 200] [--burst 20000] [--rounds 3]``: one DDS
reader (CycloneDDS, this process) of nav_msgs/Odometry on two topics:

- direct: a CycloneDDS writer in another process writes Odometry (the bridge's QoS);
- bridge: this process publishes VehicleState on Zenoh through a router (the world's
  `control` profile), `zfleet bridge dds` (another process) converts and writes Odometry.

Each sample is stamped with CLOCK_MONOTONIC at the source (shared by the processes of one
host); the one-way latency is receipt minus stamp. Prints p50 / p99 per path at ``--rate``
Hz (``--rounds`` rounds, the paths alternating), the bridge's added latency, then a burst of
``--burst`` samples as fast as each source can: received / s at the reader and the share
received. Everything on 127.0.0.1, a DDS domain of its own.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import threading
import time

import numpy as np

CYCLONE_LOOPBACK = (
    '<CycloneDDS><Domain id="any"><General><Interfaces>'
    '<NetworkInterface address="127.0.0.1"/></Interfaces>'
    "<AllowMulticast>false</AllowMulticast></General>"
    "<Discovery><ParticipantIndex>auto</ParticipantIndex>"
    "<MaxAutoParticipantIndex>32</MaxAutoParticipantIndex>"
    '<Peers><Peer address="localhost"/></Peers></Discovery></Domain></CycloneDDS>'
)
DIRECT_TOPIC = "rt/bench/direct/odom"
BRIDGE_TOPIC = "rt/zfleet/bench/v1/odom"

DIRECT_WRITER = r"""
import sys, time
from cyclonedds.domain import DomainParticipant
from cyclonedds.topic import Topic
from cyclonedds.pub import DataWriter
from zfleet.launch import ros_types as t
from zfleet.launch.bridge import latched_qos
from zfleet.middleware.ros2.frames import stamp
domain, n, rate = int(sys.argv[1]), int(sys.argv[2]), float(sys.argv[3])
dp = DomainParticipant(domain)
w = DataWriter(dp, Topic(dp, sys.argv[4], t.Odometry), latched_qos())
time.sleep(float(sys.argv[5]))  # discovery
period = 1.0 / rate if rate > 0 else 0.0
nxt = time.monotonic()
for i in range(n):
    if period:
        nxt += period
        while time.monotonic() < nxt:
            time.sleep(max(0.0, nxt - time.monotonic()))
    sec, ns = stamp(time.monotonic())
    o = t.Odometry(header=t.Header(stamp=t.Time(sec=sec, nanosec=ns), frame_id="map"))
    o.pose.pose.position.x = float(i)
    w.write(o)
time.sleep(1.0)
"""


class Sink:
    """Receipt times and source stamps of one topic."""

    def __init__(self) -> None:
        self.lat: list[float] = []
        self.recv: list[float] = []
        self.lock = threading.Lock()

    def take(self, reader: object) -> None:
        now = time.monotonic()
        for s in reader.take(256):  # type: ignore[attr-defined]
            if not hasattr(s, "header"):  # an InvalidSample: the writer went (dispose)
                continue
            st = s.header.stamp
            with self.lock:
                self.lat.append(now - (st.sec + st.nanosec * 1e-9))
                self.recv.append(now)

    def reset(self) -> None:
        with self.lock:
            self.lat.clear()
            self.recv.clear()


def _per_call(fn, n: int) -> float:  # noqa: ANN001
    t0 = time.perf_counter()
    for _ in range(n):
        fn()
    return (time.perf_counter() - t0) / n


def _wait(pred, timeout: float) -> bool:  # noqa: ANN001
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(0.05)
    return pred()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--n", type=int, default=3000, help="samples per path at --rate")
    ap.add_argument("--rate", type=float, default=200.0, help="Hz of the latency runs")
    ap.add_argument("--burst", type=int, default=20000, help="samples of the throughput runs")
    ap.add_argument(
        "--rounds", type=int, default=3, help="latency rounds, direct and bridge alternating"
    )
    args = ap.parse_args(argv)
    domain = 230
    os.environ["CYCLONEDDS_URI"] = CYCLONE_LOOPBACK
    env = dict(os.environ, CYCLONEDDS_URI=CYCLONE_LOOPBACK)

    from cyclonedds.core import Listener, Policy, Qos
    from cyclonedds.domain import DomainParticipant
    from cyclonedds.pub import DataWriter
    from cyclonedds.sub import DataReader
    from cyclonedds.topic import Topic
    from cyclonedds.util import duration

    from zfleet.launch.ros_types import Odometry
    from zfleet.middleware.dds.pubsub import Node
    from zfleet.middleware.dds.session import open_router, open_session
    from zfleet.middleware.fleet.keys import FleetKeys
    from zfleet.middleware.fleet.messages import VehicleState
    from zfleet.middleware.fleet.topics import topic_profile

    dp = DomainParticipant(domain)
    rq = Qos(Policy.Reliability.Reliable(duration(seconds=1)), Policy.History.KeepLast(1000))
    sinks = {"direct": Sink(), "bridge": Sink()}
    readers = [
        DataReader(
            dp, Topic(dp, topic, Odometry), rq, listener=Listener(on_data_available=sink.take)
        )
        for topic, sink in ((DIRECT_TOPIC, sinks["direct"]), (BRIDGE_TOPIC, sinks["bridge"]))
    ]
    router, eps = open_router()
    node = Node(open_session("client", connect=eps), "bench-bridge")
    pub = node.publisher(FleetKeys("bench").state("v1"), topic_profile({}, "state"))
    bridge = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "zfleet.launch.cli",
            "bridge",
            "dds",
            "--fleet",
            "bench",
            "--domain",
            str(domain),
            "--connect",
            eps[0],
        ],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )

    def zenoh_source(n: int, rate: float) -> None:
        period = 1.0 / rate if rate > 0 else 0.0
        nxt = time.monotonic()
        for i in range(n):
            if period:
                nxt += period
                while time.monotonic() < nxt:
                    time.sleep(max(0.0, nxt - time.monotonic()))
            pub.put(
                VehicleState(
                    k=i,
                    t=time.monotonic(),
                    id="v1",
                    kind="uav",
                    position=(float(i), 0.0, 0.0),
                    velocity=(0.0, 0.0, 0.0),
                )
            )

    def dds_source(n: int, rate: float) -> None:
        subprocess.run(
            [
                sys.executable,
                "-c",
                DIRECT_WRITER,
                str(domain),
                str(n),
                str(rate),
                DIRECT_TOPIC,
                "2.0",
            ],
            env=env,
            check=True,
            timeout=600,
        )

    try:
        # warm-up: the bridge declares its writer on the first state; wait for the match
        end = time.monotonic() + 30.0
        while not sinks["bridge"].lat and time.monotonic() < end:
            zenoh_source(5, 20.0)
        if not sinks["bridge"].lat:
            print("bench.bridge: no sample through the bridge in 30 s", file=sys.stderr)
            return 1
        results: dict[str, dict[str, float]] = {}
        # The latency runs alternate direct / bridge for --rounds rounds of n / rounds samples
        # each, so a change of the machine's load hits both paths alike; the percentiles are
        # over every sample of a path.
        plan = [("latency", max(1, args.n // args.rounds), args.rate)] * args.rounds
        plan.append(("burst", args.burst, 0.0))
        pooled: dict[str, list[float]] = {}
        for label, n, rate in plan:
            for path, source in (("direct", dds_source), ("bridge", zenoh_source)):
                sink = sinks[path]
                time.sleep(0.5)
                sink.reset()
                t0 = time.monotonic()
                source(n, rate)
                _wait(lambda s=sink, n=n: len(s.lat) >= n, 10.0)
                with sink.lock:
                    lat_round = [x * 1e6 for x in sink.lat]
                    recv = list(sink.recv)
                name = f"{label}/{path}"
                pooled.setdefault(name, []).extend(lat_round)
                lat = np.array(pooled[name])
                got = len(lat_round)
                span = (recv[-1] - recv[0]) if got > 1 else float("nan")
                prev = results.get(name, {"received": 0, "sent": 0})
                r = {
                    "received": prev["received"] + got,
                    "sent": prev["sent"] + n,
                    "p50_us": float(np.percentile(lat, 50)),
                    "p99_us": float(np.percentile(lat, 99)),
                    "rate_per_s": got / span if span > 0 else float("nan"),
                    "wall_s": time.monotonic() - t0,
                }
                results[name] = r
                print(
                    f"{label:8} {path:7} received {got}/{n}  one-way p50 {r['p50_us']:8.1f} us"
                    f"  p99 {r['p99_us']:8.1f} us  {r['rate_per_s']:9.0f} samples/s"
                    + ("  (pooled so far)" if label == "latency" else ""),
                    flush=True,
                )
        # the bridge's own work per sample, in this process: VehicleState -> Odometry -> write
        from zfleet.launch import ros_types
        from zfleet.launch.bridge import latched_qos, odometry

        w = DataWriter(dp, Topic(dp, "rt/bench/inproc/odom", Odometry), latched_qos())
        st = VehicleState(
            k=0,
            t=1.0,
            id="v1",
            kind="uav",
            position=(1.0, 2.0, 3.0),
            velocity=(0.1, 0.2, 0.3),
            euler=(0.01, 0.02, 0.3),
        )
        for what, fn in (
            ("convert", lambda: odometry(st, ros_types)),
            ("convert+write", lambda: w.write(odometry(st, ros_types))),
        ):
            best = min(_per_call(fn, 5000) for _ in range(5))
            print(
                f"in-process {what:14} {best * 1e6:7.1f} us/sample = {1 / best:8.0f} "
                "samples/s (best of 5 x 5000)",
                flush=True,
            )
        d, b = results["latency/direct"], results["latency/bridge"]
        burst = results["burst/bridge"]["rate_per_s"] / results["burst/direct"]["rate_per_s"]
        print(
            f"bridge adds {b['p50_us'] - d['p50_us']:.1f} us at p50, "
            f"{b['p99_us'] - d['p99_us']:.1f} us at p99 ({args.rate:g} Hz); burst throughput "
            f"bridge / direct = {burst:.2f}"
        )
    finally:
        bridge.terminate()
        try:
            out, _ = bridge.communicate(timeout=20)
            print("bridge counters:", json.dumps(json.loads(out.strip().splitlines()[-1])))
        except (subprocess.TimeoutExpired, IndexError, ValueError):
            bridge.kill()
            bridge.wait()
        node.close()
        router.close()
        del readers
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
