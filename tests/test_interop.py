"""`zfleet bridge dds` against software no one here wrote (issue 21): a real ROS 2 node (rclpy
on Fast DDS, the ``ros`` extra) reads a running fleet through the bridge (CycloneDDS).

Everything stays on 127.0.0.1: CycloneDDS with unicast peers and no multicast, Fast DDS with
a UDPv4 transport allowed on 127.0.0.1 only and 127.0.0.1 as its initial peer
(tests/interop/fastdds_loopback.xml), both on a DDS domain of the test's own (210..229; the
conformance suite uses 10..209). Frame maths is tested on its own (hypothesis).
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from bench.bridge import CYCLONE_LOOPBACK  # loopback only, unicast discovery: one definition
from tests.conftest import ZFLEET, assert_no_orphans
from tests.live_run import LiveRun
from zfleet.launch.bridge import cyclone_uri, dds_topic, odom_topic, ros_token
from zfleet.middleware.ros2 import frames as rosframes

HERE = Path(__file__).parent / "interop"

angles = st.floats(-math.pi, math.pi, allow_nan=False)
coords = st.floats(-1e4, 1e4, allow_nan=False)


# ---- frames (units) ----------------------------------------------------------------------------
def _matvec(r, v):
    return [sum(r[i][j] * v[j] for j in range(3)) for i in range(3)]


def _rot_of_quat(q):
    x, y, z, w = q
    return [
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ]


@settings(max_examples=300, deadline=None)
@given(
    st.tuples(st.floats(-3.1, 3.1), st.floats(-1.5, 1.5), angles), st.tuples(coords, coords, coords)
)
def test_a_body_vector_lands_where_ned_puts_it(euler, v_body_frd) -> None:
    """The ENU/FLU pose is the NED/FRD pose seen in other axes: a body vector rotated by the
    ROS quaternion is the NED-rotated vector re-expressed in ENU (REP 103)."""
    ned = _matvec(rosframes.rotation_ned_frd(euler), v_body_frd)
    q = rosframes.quaternion(rosframes.rotation_enu_flu(euler))
    assert abs(math.sqrt(sum(c * c for c in q)) - 1.0) < 1e-12 and q[3] >= 0.0
    enu = _matvec(_rot_of_quat(q), rosframes.frd_to_flu(v_body_frd))
    scale = 1.0 + max(abs(c) for c in v_body_frd)
    for a, b in zip(enu, rosframes.ned_to_enu(ned), strict=True):
        assert abs(a - b) <= 1e-9 * scale, (euler, v_body_frd, enu, ned)


@settings(max_examples=200, deadline=None)
@given(
    st.tuples(st.floats(-3.1, 3.1), st.floats(-1.5, 1.5), angles), st.tuples(coords, coords, coords)
)
def test_body_velocity_has_the_world_velocitys_length_and_maps_back(euler, v_ned) -> None:
    v_flu = rosframes.body_velocity_flu(euler, v_ned)
    back = rosframes.enu_to_ned(_matvec(rosframes.rotation_enu_flu(euler), v_flu))
    scale = 1.0 + max(abs(c) for c in v_ned)
    assert all(abs(a - b) <= 1e-9 * scale for a, b in zip(back, v_ned, strict=True))


def test_heading_north_is_ros_yaw_ninety_degrees() -> None:
    """psi = 0 faces north: in ENU that is +90 deg about z (REP 103's counter-clockwise yaw)."""
    q = rosframes.quaternion(rosframes.rotation_enu_flu((0.0, 0.0, 0.0)))
    assert q == pytest.approx((0.0, 0.0, math.sqrt(0.5), math.sqrt(0.5)), abs=1e-15)
    q = rosframes.quaternion(rosframes.rotation_enu_flu((0.0, 0.0, math.pi / 2)))  # east
    assert q == pytest.approx((0.0, 0.0, 0.0, 1.0), abs=1e-15)
    assert rosframes.ned_to_enu((1.0, 2.0, 3.0)) == (2.0, 1.0, -3.0)


@given(st.floats(0.0, 1e7, allow_nan=False))
def test_stamp_splits_seconds(t) -> None:
    sec, nsec = rosframes.stamp(t)
    assert 0 <= nsec < 1_000_000_000 and abs(sec + nsec * 1e-9 - t) <= 1e-9 * (1.0 + t)


@given(st.from_regex(r"[A-Za-z0-9_\-]{1,20}", fullmatch=True))
def test_ros_names_are_valid_tokens(name) -> None:
    tok = ros_token(name)
    assert all(c.isalnum() or c == "_" for c in tok) and not tok[0].isdigit()
    assert dds_topic(odom_topic("f-1", name)) == f"rt/zfleet/f_1/{tok}/odom"


def test_the_users_cyclone_config_comes_after_the_bridges_default() -> None:
    assert cyclone_uri(None).count("IgnoreTypeInformation>1.15<") == 1
    assert cyclone_uri("file:///x.xml").endswith(",file:///x.xml")


# ---- a real ROS 2 node reads a running fleet through the bridge ---------------------------------
def _dds_env(tmp: Path) -> dict[str, str]:
    domain = 210 + os.getpid() % 20
    return dict(
        os.environ,
        CYCLONEDDS_URI=CYCLONE_LOOPBACK,
        ROS_DOMAIN_ID=str(domain),
        ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
        FASTDDS_DEFAULT_PROFILES_FILE=str(HERE / "fastdds_loopback.xml"),
        ROS_LOG_DIR=str(tmp / "roslog"),
        ZFLEET_RUNTIME_DIR=str(tmp / "registry"),
    )


def wait_bridge_ready(proc: subprocess.Popen, timeout: float = 90.0) -> None:
    """Block until ``zfleet bridge dds`` says it is up (its first stderr line names the DDS
    domain): on a loaded machine its start takes seconds, and a fixed sleep is a flaky test."""
    import threading

    ready = threading.Event()

    def read() -> None:
        for line in proc.stderr:  # type: ignore[union-attr]
            if "on DDS domain" in line:
                ready.set()
                return

    threading.Thread(target=read, daemon=True).start()
    if not ready.wait(timeout):
        raise AssertionError(f"zfleet bridge dds not up after {timeout} s")


def _stop(proc: subprocess.Popen, timeout: float = 15.0) -> None:
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def test_an_rclpy_node_gets_the_fleets_states_as_odometry(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    try:  # a failure, not a skip: `make test` installs the ros extra
        import rclpy  # noqa: F401
    except ImportError as exc:
        pytest.fail(f"rclpy missing ({exc}): pip install -e '.[test,ros]' (make test does)")
    env = _dds_env(tmp_path)
    for k in ("ZFLEET_RUNTIME_DIR",):
        monkeypatch.setenv(k, env[k])
    out = tmp_path / "probe.json"
    probe = subprocess.Popen(
        [
            sys.executable,
            str(HERE / "ros_probe.py"),
            "--topic",
            "/zfleet/default/uav1/odom",
            "--out",
            str(out),
            "--seconds",
            "90",
            "--strict-topic",
            "/zfleet/default/auv1/odom",
        ],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    bridge = None
    try:
        with LiveRun(
            [
                "formation-obstacles",
                "--duration",
                "6",
                "--mode",
                "realtime",
                "--set",
                "path.start_time=0.5",
            ],
            tmp_path / "run",
        ) as run:
            ep = run.endpoint()
            bridge = subprocess.Popen(
                [*ZFLEET, "bridge", "dds", "--connect", ep, "--exit-on-done", "--linger", "15"],
                env=env,
                stdout=subprocess.PIPE,
                stderr=subprocess.PIPE,
                text=True,
            )
            assert run.wait(timeout=120) == 0, run.text[-3000:]
            # a node that joins after the run ended (the bridge lingers) still gets the
            # obstacles the world published before tick 0: TRANSIENT_LOCAL end to end
            late = subprocess.run(
                [
                    sys.executable,
                    str(HERE / "ros_latched.py"),
                    "--topic",
                    "/zfleet/default/obstacles",
                    "--seconds",
                    "12",
                ],
                env=env,
                capture_output=True,
                text=True,
                timeout=60,
            )
            b_out, b_err = bridge.communicate(timeout=60)
        assert bridge.returncode == 0, b_err[-3000:]
        stats = json.loads(b_out.strip().splitlines()[-1])
        probe.terminate()  # the probe writes what it got on SIGTERM
        p_out, _ = probe.communicate(timeout=30)
    finally:
        _stop(probe)
        if bridge is not None:
            _stop(bridge)
    assert_no_orphans(run.out)
    assert stats["vehicles"] == ["auv1", "auv2", "auv3", "uav1"], stats
    # 600 ticks of 4 states and a clock tick. The bridge is a reader outside the fleet: the
    # router drops what it cannot take (DROP path, docs/adr/0001), and the bridge counts every
    # gap: what it did not bridge is in `dropped`, never missing silently. (It may join after
    # tick 0, so the sum is at most, not exactly, 3000.)
    seen = (
        stats["bridged"]["odom"]
        + stats["bridged"]["clock"]
        + stats["dropped"].get("zenoh_lost_odom", 0)
        + stats["dropped"].get("zenoh_lost_clock", 0)
    )
    assert 2000 <= seen <= 5 * 600, stats
    assert all(k.startswith("zenoh_lost_") for k in stats["dropped"]), stats
    # the shared states, metrics and status went to DDS too (docs/INTEROP.md's table)
    assert stats["bridged"]["shared"] >= 1000 and stats["bridged"]["status"] >= 2, stats
    assert stats["bridged"]["metrics"] >= 30, stats  # 10 Hz (world/server.py), 6 s
    # the probe's second reader asks a 1 ms deadline of auv1's odometry, which the bridge does
    # not offer: no data, an event on both sides, and the bridge's log names the topic
    assert stats["incompatible"] >= 1, stats
    assert "rt/zfleet/default/auv1/odom" in b_err and "cannot offer" in b_err, b_err[-2000:]
    got = json.loads(out.read_text())
    odom = got["odom"]
    # a DDS reader on a loaded 2-core machine: the rclpy probe's KEEP_LAST executor drops
    # some of the 600 (297 of 600 in one CI run); what is asserted is that it got states
    # for most of the run, in order, each equal to the world's record at its tick
    assert len(odom) >= 150, (len(odom), p_out[-2000:], b_err[-2000:])
    clock = got["clock"]
    assert len(clock) >= 150 and clock == sorted(clock) and clock[-1] - clock[0] > 4.0, clock[:3]
    assert got["strict"]["samples"] == 0 and got["strict"]["incompatible"] >= 1, got["strict"]
    latched = json.loads(late.stdout.strip().splitlines()[-1])
    assert latched["received"] and stats["bridged"]["obstacles"] == 1, (latched, late.stderr)
    # formation-obstacles: cylinders at NED (10, 4.5) and (22.5, 10), r = 1, unbounded in z
    assert [(m["type"], m["frame_id"]) for m in latched["markers"]] == [(3, "map")] * 2
    assert [m["p"][:2] for m in latched["markers"]] == [[4.5, 10.0], [10.0, 22.5]]
    assert all(m["scale"] == [2.0, 2.0, 100.0] for m in latched["markers"]), latched

    traj = np.load(run.out / "trajectories.npz")
    t, pos = traj["t"], traj["position"]
    ids = [str(x) for x in traj["ids"]]
    i = ids.index("uav1")
    dt = float(t[1] - t[0])
    for s in odom:
        assert s["frame_id"] == "map" and s["child_frame_id"] == "uav1/base_link"
        k = round(s["t"] / dt)
        assert abs(t[k] - s["t"]) < 1e-6, (k, t[k], s["t"])
        want = rosframes.ned_to_enu(pos[k, i])
        assert s["p"] == pytest.approx(want, abs=1e-9), (s["t"], s["p"], want)
    # the states came in order, and the leader moved (a constant would also "match")
    ts = [s["t"] for s in odom]
    assert ts == sorted(ts) and ts[-1] - ts[0] > 4.0, ts[:3]
    moved = np.linalg.norm(np.subtract(odom[-1]["p"], odom[0]["p"]))
    assert moved > 0.5, moved


@settings(max_examples=200, deadline=None)
@given(angles, st.tuples(coords, coords, coords))
def test_cmd_vel_is_the_heading_frame_velocity(psi, v_flu) -> None:
    """cmd_vel (FLU) -> NED through the heading alone: R_ned_frd(0, 0, psi) B v_flu."""
    want = _matvec(rosframes.rotation_ned_frd((0.0, 0.0, psi)), rosframes.frd_to_flu(v_flu))
    got = rosframes.heading_velocity_to_ned(psi, v_flu)
    scale = 1.0 + max(abs(c) for c in v_flu)
    assert all(abs(a - b) <= 1e-9 * scale for a, b in zip(got, want, strict=True))


def test_external_reference_follows_the_latest_command_and_holds_when_silent() -> None:
    from zfleet.agents.guidance import ExternalReference

    ref = ExternalReference(max_speed=1.0, timeout=0.5)
    assert ref.at_xy(0.0, (3.0, 4.0, 9.0), now=0.0) == (3.0, 4.0, 0.0, 0.0)  # no command yet
    ref.command(3.0, 4.0, received=1.0)  # 5 m/s: scaled to max_speed
    x, y, vx, vy = ref.at_xy(2.0, (0.0, 0.0, 0.0), now=1.2)
    assert (vx, vy) == pytest.approx((0.6, 0.8)) and (x, y) == pytest.approx((4.2, 5.6))
    assert ref.at_xy(3.0, (0.0, 0.0, 0.0), now=1.8) == pytest.approx((4.2, 5.6, 0.0, 0.0))


def test_only_a_leader_can_be_external() -> None:
    from zfleet.launch.scenario import ScenarioError, agent_spec, load

    assert agent_spec(load("formation", ["vehicles.uav1.external=true"]), "uav1").external
    with pytest.raises(ScenarioError, match=r"vehicles\[1\] \(auv1\)\.external"):
        load("formation", ["vehicles.auv1.external=true"])


def test_an_rclpy_twist_drives_an_external_leader_and_the_followers_keep_formation(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    env = _dds_env(tmp_path)
    monkeypatch.setenv("ZFLEET_RUNTIME_DIR", env["ZFLEET_RUNTIME_DIR"])
    # forward at 0.4 m/s: the quadrotor leader faces north (psi = 0), so it goes north
    teleop = subprocess.Popen(
        [
            sys.executable,
            str(HERE / "ros_teleop.py"),
            "--topic",
            "/zfleet/default/uav1/cmd_vel",
            "--vx",
            "0.4",
            "--seconds",
            "90",
        ],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    bridge = None
    try:
        with LiveRun(
            [
                "formation",
                "--duration",
                "12",
                "--mode",
                "realtime",
                "--set",
                "vehicles.uav1.external=true",
            ],
            tmp_path / "run",
        ) as run:
            ep = run.endpoint()
            bridge = subprocess.Popen(
                [*ZFLEET, "bridge", "dds", "--connect", ep, "--exit-on-done", "--linger", "0.5"],
                env=env,
                stdout=subprocess.PIPE,
                stderr=subprocess.PIPE,
                text=True,
            )
            assert run.wait(timeout=120) == 0, run.text[-3000:]
            b_out, b_err = bridge.communicate(timeout=60)
        assert bridge.returncode == 0, b_err[-3000:]
        stats = json.loads(b_out.strip().splitlines()[-1])
    finally:
        _stop(teleop)
        if bridge is not None:
            _stop(bridge)
    assert_no_orphans(run.out)
    assert stats["bridged"]["cmd_vel"] > 50, (stats, b_err[-2000:])
    m = json.loads((run.out / "metrics.json").read_text())
    assert m["per_agent"]["uav1"]["counters"]["external_commands"] > 50, m["per_agent"]["uav1"]
    traj = np.load(run.out / "trajectories.npz")
    ids = [str(x) for x in traj["ids"]]
    pos, t = traj["position"], traj["t"]
    lead = pos[:, ids.index("uav1")]
    north, east = lead[-1, 0] - lead[0, 0], lead[-1, 1] - lead[0, 1]
    # the scenario's path would take it nowhere before t = 5 and then east-north-east at 0.5
    # m/s; commanded, it goes north at up to 0.4 m/s once the bridge and teleop are matched
    assert 1.0 < north < 0.4 * t[-1] + 0.3 and abs(east) < 0.3, (north, east)
    # the followers keep their triangle round the moving leader: each ends within 1.0 m of
    # its offset from the leader (they start 5 m off), and formation error fell
    offsets = {"auv1": (4.0, 0.0), "auv2": (-2.0, 3.4641), "auv3": (-2.0, -3.4641)}
    for aid, (dx, dy) in offsets.items():
        end = pos[-1, ids.index(aid)]
        err = math.hypot(end[0] - lead[-1, 0] - dx, end[1] - lead[-1, 1] - dy)
        assert err < 1.0, (aid, err)
    fe = traj["formation_error"]
    assert fe[-1] < 0.5 * fe[0], (fe[0], fe[-1])


def test_odometry_of_a_state_and_the_external_leaders_of_a_summary() -> None:
    from zfleet.launch import ros_types
    from zfleet.launch.bridge import external_leaders, odometry
    from zfleet.launch.scenario import load, to_toml
    from zfleet.middleware.fleet.messages import ScenarioSummary, VehicleState

    st = VehicleState(
        k=3,
        t=1.25,
        id="auv-2",
        kind="auv",
        position=(1.0, 2.0, 5.0),
        velocity=(0.5, 0.0, 0.0),
        euler=(0.0, 0.0, 0.0),
        omega=(0.1, 0.2, 0.3),
    )
    o = odometry(st, ros_types)
    assert (o.header.stamp.sec, o.header.stamp.nanosec) == (1, 250_000_000)
    assert o.header.frame_id == "map" and o.child_frame_id == "auv_2/base_link"
    p = o.pose.pose.position
    assert (p.x, p.y, p.z) == (2.0, 1.0, -5.0)
    v, w = o.twist.twist.linear, o.twist.twist.angular
    assert (v.x, v.y, v.z) == pytest.approx((0.5, 0.0, 0.0))  # heading north: all forward
    assert (w.x, w.y, w.z) == (0.1, -0.2, -0.3)
    assert len(o.pose.covariance) == 36 and len(o.twist.covariance) == 36

    sc = load("containment", ["vehicles.uav2.external=true"])
    toml = to_toml(sc)  # what the world publishes
    summary = ScenarioSummary(
        name=sc.name,
        task=sc.task,
        vehicles=tuple((v.id, v.kind, v.role) for v in sc.vehicles),
        toml=toml,
    )
    assert external_leaders(summary) == ["uav2"]
    assert (
        external_leaders(ScenarioSummary(name="x", task="formation", vehicles=(), toml="not [toml"))
        == []
    )


# ---- the IDL structs against ROS 2's own serialisation (rclpy's typesupport) ---------------
@settings(max_examples=50, deadline=None)
@given(
    st.tuples(coords, coords, coords),
    st.tuples(st.floats(-3.1, 3.1), st.floats(-1.5, 1.5), angles),
    st.floats(0.0, 1e6),
    st.from_regex(r"[a-z][a-z0-9_]{0,12}", fullmatch=True),
)
def test_our_cdr_is_ros_2s_cdr(pos, euler, t, vid) -> None:
    """Bytes written from launch/ros_types.py decode in rclpy to the same values, and rclpy's
    bytes decode in CycloneDDS (padding bytes aside, which rclpy leaves uninitialised)."""
    from geometry_msgs.msg import Twist as RosTwist
    from nav_msgs.msg import Odometry as RosOdometry
    from rclpy.serialization import deserialize_message, serialize_message
    from visualization_msgs.msg import MarkerArray as RosMarkerArray

    from zfleet.launch import ros_types
    from zfleet.launch.bridge import markers, odometry
    from zfleet.middleware.fleet.messages import Obstacle, Obstacles, VehicleState

    o = odometry(
        VehicleState(
            k=1, t=t, id=vid, kind="uav", position=pos, velocity=pos[::-1], euler=euler, omega=euler
        ),
        ros_types,
    )
    r = deserialize_message(o.serialize(), RosOdometry)
    assert (r.header.stamp.sec, r.header.stamp.nanosec) == (
        o.header.stamp.sec,
        o.header.stamp.nanosec,
    )
    assert (r.header.frame_id, r.child_frame_id) == ("map", f"{vid}/base_link")
    rp, op = r.pose.pose, o.pose.pose
    assert (rp.position.x, rp.position.y, rp.position.z) == (
        op.position.x,
        op.position.y,
        op.position.z,
    )
    assert (rp.orientation.x, rp.orientation.w) == (op.orientation.x, op.orientation.w)
    tw = r.twist.twist
    assert (tw.linear.z, tw.angular.y) == (o.twist.twist.linear.z, o.twist.twist.angular.y)
    back = ros_types.Odometry.deserialize(serialize_message(r))
    assert back == o

    ros_tw = RosTwist()
    ros_tw.linear.x, ros_tw.angular.z = pos[0], pos[1]
    tw2 = ros_types.Twist.deserialize(serialize_message(ros_tw))
    assert (tw2.linear.x, tw2.angular.z) == (pos[0], pos[1])

    m = markers(
        Obstacles(
            obstacles=(
                Obstacle(center=pos, radius=1.5),
                Obstacle(shape="sphere", center=pos, radius=0.5),
            )
        ),
        ros_types,
    )
    rm = deserialize_message(m.serialize(), RosMarkerArray)
    assert [(x.type, x.id, x.ns) for x in rm.markers] == [
        (3, 0, "zfleet/obstacles"),
        (2, 1, "zfleet/obstacles"),
    ]
    assert rm.markers[1].scale.x == 1.0 and rm.markers[0].scale.z == 100.0
    # (compared after one round trip of ours: the colours are float32 on the wire)
    assert ros_types.MarkerArray.deserialize(
        serialize_message(rm)
    ) == ros_types.MarkerArray.deserialize(m.serialize())


def test_a_plain_cyclonedds_participant_reads_the_clock_and_an_incompatible_one_gets_nothing(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """No ROS, no zfleet import on the DDS side (tests/interop/cyclone_plain.py declares
    rosgraph_msgs/Clock by hand): its RELIABLE + VOLATILE reader gets the fleet's sim clock in
    order (the positive control: the type matches); its TRANSIENT_LOCAL reader asks more than the
    bridge's VOLATILE clock writer offers and gets no sample, with the incompatibility on both
    sides (DDS status, the bridge's counter and log)."""
    env = _dds_env(tmp_path)
    monkeypatch.setenv("ZFLEET_RUNTIME_DIR", env["ZFLEET_RUNTIME_DIR"])
    probe = subprocess.Popen(
        [
            sys.executable,
            str(HERE / "cyclone_plain.py"),
            "--domain",
            env["ROS_DOMAIN_ID"],
            "--seconds",
            "30",
        ],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    bridge = None
    try:
        with LiveRun(
            ["formation", "--duration", "5", "--mode", "realtime", "--controller", "baseline"],
            tmp_path / "run",
        ) as run:
            ep = run.endpoint()
            bridge = subprocess.Popen(
                [*ZFLEET, "bridge", "dds", "--connect", ep, "--exit-on-done", "--linger", "2"],
                env=env,
                stdout=subprocess.PIPE,
                stderr=subprocess.PIPE,
                text=True,
            )
            assert run.wait(timeout=120) == 0, run.text[-3000:]
            b_out, b_err = bridge.communicate(timeout=60)
        p_out, p_err = probe.communicate(timeout=90)
    finally:
        _stop(probe)
        if bridge is not None:
            _stop(bridge)
    assert bridge.returncode == 0, b_err[-3000:]
    stats = json.loads(b_out.strip().splitlines()[-1])
    assert p_out.strip(), p_err[-3000:]
    got = json.loads(p_out.strip().splitlines()[-1])
    clock = got["ok"]
    assert len(clock) >= 100, (got, stats, p_err[-2000:], b_err[-2000:])
    assert clock == sorted(clock) and clock[-1] - clock[0] > 2.0, clock[:5]
    assert got["strict_samples"] == 0 and got["strict_incompatible"] >= 1, got
    assert stats["incompatible"] >= 1, stats
    assert "rt/clock" in b_err and "cannot offer" in b_err, b_err[-2000:]


@settings(max_examples=50, deadline=None)
@given(
    st.tuples(coords, coords, coords),
    st.tuples(coords, coords, coords),
    st.floats(0.0, 1e6),
    st.sampled_from(["waiting", "running", "done", "failed"]),
    st.floats(allow_nan=True, allow_infinity=True),
)
def test_shared_states_metrics_and_status_are_ros_2s_cdr(pos, vel, t, state, err) -> None:
    """The shared state (Odometry in map, no attitude) and the metrics / status
    (DiagnosticArray) from launch/bridge_msgs.py decode in rclpy's typesupport to the values
    the fleet sent, in ENU; a NaN metric survives as text."""
    from diagnostic_msgs.msg import DiagnosticArray as RosDiagnosticArray
    from nav_msgs.msg import Odometry as RosOdometry
    from rclpy.serialization import deserialize_message, serialize_message

    from zfleet.launch import ros_types, ros_types_extra
    from zfleet.launch.bridge_msgs import (
        UNKNOWN_VARIANCE,
        metrics_diagnostics,
        shared_odometry,
        status_diagnostics,
    )
    from zfleet.middleware.fleet.messages import MetricsSample, SharedState, WorldStatus

    o = shared_odometry(SharedState(k=1, t=t, id="auv1", position=pos, velocity=vel), ros_types)
    r = deserialize_message(o.serialize(), RosOdometry)
    p, v = r.pose.pose.position, r.twist.twist.linear
    assert (p.x, p.y, p.z) == rosframes.ned_to_enu(pos)
    assert (v.x, v.y, v.z) == rosframes.ned_to_enu(vel)
    assert r.child_frame_id == "map" and r.pose.pose.orientation.w == 1.0
    assert [r.pose.covariance[i * 7] for i in range(6)] == [0.0] * 3 + [UNKNOWN_VARIANCE] * 3
    assert ros_types.Odometry.deserialize(serialize_message(r)) == o

    m = metrics_diagnostics(
        "f",
        MetricsSample(
            k=7,
            t=t,
            formation_error_m=err,
            containment_error_m=1.5,
            min_separation_m=2.0,
            min_clearance_m=float("inf"),
        ),
        ros_types_extra,
        ros_types,
    )
    rm = deserialize_message(m.serialize(), RosDiagnosticArray)
    (status,) = rm.status
    kv = {x.key: x.value for x in status.values}
    assert status.name == "zfleet/f/metrics" and status.level == b"\x00"
    assert kv["k"] == "7" and kv["min_clearance_m"] == "inf"
    assert (math.isnan(err) and kv["formation_error_m"] == "nan") or float(
        kv["formation_error_m"]
    ) == err
    s = status_diagnostics(
        "f", WorldStatus(state=state, k=3, t=t, detail="x"), ros_types_extra, ros_types
    )
    rs = deserialize_message(s.serialize(), RosDiagnosticArray).status[0]
    assert rs.message == state and rs.level == (b"\x02" if state == "failed" else b"\x00")
    assert (
        ros_types_extra.DiagnosticArray.deserialize(
            serialize_message(deserialize_message(s.serialize(), RosDiagnosticArray))
        )
        == s
    )
