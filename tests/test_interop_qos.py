"""`zfleet bridge dds` QoS both ways (issue 21.1): one DDS writer per fleet writer, so EXCLUSIVE
ownership and strengths survive the bridge; liveliness, deadline and lifespan mirrored; DDS
readers' QoS reflected into zfleet's discovery, with RxO incompatibilities on both sides.

The DDS side is a plain CycloneDDS participant (tests/interop/cyclone_ownership.py: no zfleet
import, no ROS); the fleet side is two zfleet writers on one key through a real router; the
bridge is its own process. Loopback only, a DDS domain of the test's own (tests/test_interop.py).
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tests.conftest import ZFLEET
from tests.test_interop import HERE, _dds_env, _stop, wait_bridge_ready
from zfleet.middleware.dds.pubsub import Node
from zfleet.middleware.dds.qos import (
    Durability,
    History,
    Liveliness,
    Ownership,
    QoSProfile,
    Reliability,
)
from zfleet.middleware.dds.session import open_router, open_session
from zfleet.middleware.fleet.keys import FleetKeys
from zfleet.middleware.fleet.messages import VehicleState
from zfleet.middleware.fleet.topics import LEADER

FLEET = "own"
RATE_HZ = 50.0
PHASE2_T = 100.0  # sim-time stamp offset of the samples after the strong writer left
DEADLINE_S = 1.5  # the fleet writers' deadline (mirrored onto their DDS writers)


def _profile(strength: int) -> QoSProfile:
    # deadline and lease with room for a starved test process (load 25 on 2 cores): a DDS
    # reader may rightly hand an instance over when its owner misses either
    return LEADER.replace(
        ownership_strength=strength,
        lifespan=5.0,
        deadline=DEADLINE_S,
        liveliness=Liveliness.MANUAL_BY_TOPIC,
        lease=2.0,
    )


def _publish(pubs: list, seconds: float, t0: float, marks: list[float]) -> None:
    period = 1.0 / RATE_HZ
    n = int(seconds * RATE_HZ)
    nxt = time.monotonic()
    for i in range(n):
        for pub, mark in zip(pubs, marks, strict=True):
            # ENU y of the odometry is NED x: which writer a DDS sample came from
            pub.put(
                VehicleState(
                    k=i,
                    t=t0 + i * period,
                    id="v1",
                    kind="uav",
                    position=(mark, 0.0, -10.0),
                    velocity=(0.0, 0.0, 0.0),
                )
            )
        nxt += period
        time.sleep(max(0.0, nxt - time.monotonic()))


@pytest.mark.serial  # timing: a starved writer hands its instance over (DDS, rightly)
def test_ownership_strength_survives_the_bridge_and_dds_readers_show_in_zfleet(
    tmp_path: Path,
) -> None:
    env = _dds_env(tmp_path)
    router, eps = open_router()
    keys = FleetKeys(FLEET)
    events: dict[str, list] = {"strong": [], "weak": []}
    nodes = [Node(open_session("client", connect=eps), name) for name in ("lead-a", "lead-b")]
    probe = bridge = info = None
    try:
        strong = nodes[0].publisher(
            keys.state("v1"), _profile(20), on_event=events["strong"].append
        )
        weak = nodes[1].publisher(keys.state("v1"), _profile(10), on_event=events["weak"].append)
        probe = subprocess.Popen(
            [
                sys.executable,
                str(HERE / "cyclone_ownership.py"),
                "--domain",
                env["ROS_DOMAIN_ID"],
                "--topic",
                f"rt/zfleet/{FLEET}/v1/odom",
                "--seconds",
                "120",
            ],
            env=env,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        bridge = subprocess.Popen(
            [*ZFLEET, "bridge", "dds", "--fleet", FLEET, "--connect", eps[0]],
            env=env,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        wait_bridge_ready(bridge)
        time.sleep(2.0)  # its DDS writers match the probe's readers
        # (asked while the writers publish: a pause would be a lost lease, and DDS readers
        # rightly hand the instance to whichever writer speaks first after it)
        info = subprocess.Popen(
            [
                *ZFLEET,
                "topic",
                "info",
                keys.state("v1"),
                "-v",
                "--connect",
                eps[0],
                "--duration",
                "2",
            ],
            env=env,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        _publish([strong, weak], 8.0, 0.0, [2.0, 1.0])
        out, info_err = info.communicate(timeout=60)
        strong.undeclare()  # its DDS writer goes: DDS readers hand ownership to the weaker one
        _publish([weak], 4.0, PHASE2_T, [1.0])
        time.sleep(0.5)
        bridge.terminate()
        b_out, b_err = bridge.communicate(timeout=30)
        probe.terminate()  # it prints what it got on SIGTERM
        p_out, p_err = probe.communicate(timeout=60)
    finally:
        for proc in (probe, bridge, info):
            if proc is not None:
                _stop(proc)
        for node in nodes:
            node.close()
        router.close()
    stats = json.loads(b_out.strip().splitlines()[-1])
    got = json.loads(p_out.strip().splitlines()[-1])
    ex = got["exclusive"]
    # two fleet writers -> two DDS writers, each with its strength
    assert ex["matched"] == 2, (got, b_err[-3000:])
    phase1 = [(y, r) for t, y, r in ex["samples"] if t < PHASE2_T]
    phase2 = [y for t, y, _ in ex["samples"] if t >= PHASE2_T]
    ys = [y for y, _ in phase1]
    assert 2.0 in ys, (ys[:20], b_err[-2000:])
    # once the stronger writer's samples arrive, the weaker's arrive only where DDS hands the
    # instance over: the owner missed its deadline (no sample of it for DEADLINE_S at the
    # reader, less the reader's 20 ms polling and a starved process's slack)
    first = ys.index(2.0)
    assert ys[first:].count(2.0) >= 200, ys[first:][:40]
    strong_at = [r for y, r in phase1[first:] if y == 2.0]
    handed = []
    for y, r in phase1[first:]:
        if y == 1.0:
            last = max((s for s in strong_at if s <= r), default=-1e9)
            handed.append(r - last)
    assert all(gap >= DEADLINE_S - 0.3 for gap in handed), (
        f"weak samples while the strong writer spoke {min(handed):.3f} s before",
        handed[:20],
    )
    # and when it leaves, the weaker owns the instance
    assert len(phase2) >= 100 and set(phase2) == {1.0}, phase2[:20]
    # SHARED is not what an EXCLUSIVE writer offers; a 0.5 s MANUAL_BY_TOPIC lease is more than
    # a 1 s lease offers: no sample, an incompatibility on the DDS side ...
    for name in ("shared", "manual"):
        assert got[name]["samples"] == [] and got[name]["incompatible"] >= 1, (name, got[name])
    assert stats["incompatible"] >= 2, stats
    # ... and on the fleet side: the bridge announced those DDS readers, and each fleet writer
    # found them incompatible, naming the policy
    for side in ("strong", "weak"):
        dds = {
            e.policy
            for e in events[side]
            if getattr(e, "remote", "").split(".", 1)[-1].startswith("dds-")
        }
        assert {"ownership", "liveliness"} <= dds, (side, events[side])
    # zfleet topic info -v lists the DDS readers with their QoS, as bridge-dds endpoints
    assert info.returncode == 0, info_err
    blocks = out.split("\nNode name: ")[1:]
    dds = [b for b in blocks if ".dds-" in b]
    assert len(dds) == 3 and all(b.startswith("bridge-dds") for b in dds), out
    assert all("SUBSCRIPTION" in b for b in dds), out
    assert any("Ownership: EXCLUSIVE" in b and "Deadline: 2 s" in b for b in dds), out
    assert any("Ownership: SHARED" in b for b in dds), out
    assert any("Liveliness: MANUAL_BY_TOPIC" in b and "lease duration: 0.5 s" in b for b in dds), (
        out
    )
    assert out.count("Endpoint type: PUBLISHER") == 2, out


# ---- the QoS mapping itself --------------------------------------------------------------------
durations = st.one_of(st.none(), st.floats(1e-3, 1e5))


@settings(max_examples=200, deadline=None)
@given(
    st.sampled_from(list(Reliability)),
    st.sampled_from(list(Durability)),
    st.sampled_from(list(History)),
    st.integers(1, 1000),
    st.sampled_from(list(Ownership)),
    st.integers(-1000, 1000),
    durations,
    durations,
    st.sampled_from(list(Liveliness)),
    durations,
)
def test_a_profile_maps_to_dds_and_back(
    rel, dur, hist, depth, own, strength, deadline, lifespan, liv, lease
) -> None:
    """What a DDS reader of the mirror sees (from_dds of to_dds) is the fleet writer's
    profile, but for the history, which the bridge bounds (KEEP_ALL -> KEEP_LAST depth)."""
    from zfleet.launch.bridge_qos import from_dds, to_dds

    q = QoSProfile(
        reliability=rel,
        durability=dur,
        history=hist,
        depth=depth,
        ownership=own,
        ownership_strength=strength if own is Ownership.EXCLUSIVE else 0,
        deadline=deadline,
        lifespan=lifespan,
        liveliness=liv,
        lease=lease,
    )
    back = from_dds(to_dds(q, depth=7), "w")
    assert back.reliability is rel and back.durability is dur and back.ownership is own
    assert back.ownership_strength == q.ownership_strength
    assert back.history is History.KEEP_LAST
    assert back.depth == (depth if hist is History.KEEP_LAST else 7)
    for name in ("deadline", "lifespan", "lease"):
        a, b = getattr(q, name), getattr(back, name)
        assert (a is None and b is None) or b == pytest.approx(a, rel=1e-9, abs=1e-9), name
    assert back.liveliness is liv
    latched = from_dds(to_dds(q, depth=7, latched=True), "w")
    assert latched.durability is Durability.TRANSIENT_LOCAL and latched.depth == 7


def test_manual_by_participant_is_read_strictly_for_readers_and_leniently_for_writers() -> None:
    from cyclonedds.core import Policy, Qos
    from cyclonedds.util import duration

    from zfleet.launch.bridge_qos import from_dds

    q = Qos(Policy.Liveliness.ManualByParticipant(duration(seconds=2)))
    assert from_dds(q, "r").liveliness is Liveliness.MANUAL_BY_TOPIC
    assert from_dds(q, "w").liveliness is Liveliness.AUTOMATIC
    assert from_dds(q, "r").lease == pytest.approx(2.0)
    # DDS defaults when a policy is absent: readers BEST_EFFORT, writers RELIABLE
    assert from_dds(Qos(), "r").reliability is Reliability.BEST_EFFORT
    assert from_dds(Qos(), "w").reliability is Reliability.RELIABLE
