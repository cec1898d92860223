"""The rmw_zenoh path (issue 21.2): ``zfleet run --ros2`` read by software no one here wrote.

- type hashes against the ones the ROS 2 Kilted message packages ship (``share/<pkg>/msg/
  <Type>.json``, written by rosidl) for every type the fleet publishes;
- payloads against rosbags' CDR (an independent implementation, with its own Kilted types);
- key expressions, liveliness tokens, QoS strings and the attachment against the strings of
  rmw_zenoh's design document (docs/design.md of ros2/rmw_zenoh), written here from the
  document, not from the code;
- a real fleet (``zfleet run --ros2``, real processes on 127.0.0.1, scouting off) read by
  zenoh-ros2-sdk, an independent rmw_zenoh implementation in Python, in its own process:
  the states it gets are the recorded truth converted (REP 103 / 105), the graph it lists is
  the fleet's; and a Zenoh advanced subscriber (what rmw_zenoh's TRANSIENT_LOCAL
  subscriptions are) that joins late gets the latched obstacles from the publisher's cache.
  (zenoh-ros2-sdk 0.1.8's own late-joiner query looks for the topic name unmangled in the
  publisher's token, so it finds no publisher of a namespaced topic: not used for that.)
"""

from __future__ import annotations

import functools
import json
import math
import os
import re
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tests.conftest import assert_no_orphans
from tests.live_run import LiveRun
from zfleet.middleware.fleet.messages import Obstacle, Obstacles, VehicleState
from zfleet.middleware.ros2 import cdr, convert, frames, rmw
from zfleet.middleware.ros2 import types as ros_types
from zfleet.middleware.ros2.typehash import type_description, type_hash

SHARE = Path(sys.prefix) / "share"  # where the ros-kilted-* wheels put their interface files
PUBLISHED = [
    "nav_msgs/msg/Odometry",
    "rosgraph_msgs/msg/Clock",
    "visualization_msgs/msg/MarkerArray",
    "geometry_msgs/msg/Twist",
]

# from rmw_zenoh's docs/design.md ("Topic and Service name mapping", "Graph Cache")
DOC_STRING_HASH = "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18"
DOC_STRING_TYPE = "std_msgs::msg::dds_::String_"


def _shipped(type_name: str) -> dict:
    pkg, _, name = type_name.split("/")
    path = SHARE / pkg / "msg" / f"{name}.json"
    assert path.is_file(), f"{path}: missing (`make test` installs the ros extra)"
    return json.loads(path.read_text())


# ---- type hashes (units) ---------------------------------------------------------------------
@pytest.mark.unit
@pytest.mark.parametrize("type_name", PUBLISHED)
def test_type_hashes_are_the_ones_the_kilted_packages_ship(type_name: str) -> None:
    """Every type the fleet publishes, and every type it references: RIHS01 computed from
    middleware/ros2/msgdefs.py equals the hash rosidl wrote into the package."""
    shipped = _shipped(type_name)
    hashes = {h["type_name"]: h["hash_string"] for h in shipped["type_hashes"]}
    assert len(hashes) >= 2
    for name, want in hashes.items():
        assert type_hash(name) == want, name
    # and the description itself, field by field (default values are not hashed)
    msg = shipped["type_description_msg"]
    for td in [msg["type_description"], *msg["referenced_type_descriptions"]]:
        for f in td["fields"]:
            del f["default_value"]
    assert type_description(type_name) == msg


# ---- CDR (units) ------------------------------------------------------------------------------
finite = st.floats(-1e6, 1e6, allow_nan=False)
vec3 = st.tuples(finite, finite, finite)
angles = st.tuples(st.floats(-3.1, 3.1), st.floats(-1.5, 1.5), st.floats(-3.14, 3.14))
ids = st.from_regex(r"[a-z][a-z0-9_-]{0,15}", fullmatch=True)


@functools.cache
def _typestore():
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_KILTED)


@pytest.mark.unit
@settings(max_examples=100, deadline=None)
@given(ids, st.floats(0.0, 1e6, allow_nan=False), vec3, vec3, angles, vec3)
def test_odometry_cdr_is_what_rosbags_reads_and_writes(vid, t, p, v, euler, omega) -> None:
    """A state as Odometry: rosbags decodes the payload to the converted state, and encodes
    its decoding back to the same bytes."""
    s = VehicleState(
        k=0, t=t, id=vid, kind="uav", position=p, velocity=v, euler=euler, omega=omega, x=()
    )
    raw = cdr.encode("nav_msgs/msg/Odometry", convert.odometry(s, ros_types))
    assert raw[:4] == b"\x00\x01\x00\x00"  # CDR little-endian, no options
    ts = _typestore()
    m = ts.deserialize_cdr(raw, "nav_msgs/msg/Odometry")
    assert (m.header.stamp.sec, m.header.stamp.nanosec) == frames.stamp(t)
    assert m.header.frame_id == "map" and m.child_frame_id == f"{convert.ros_token(vid)}/base_link"
    pos = m.pose.pose.position
    assert (pos.x, pos.y, pos.z) == frames.ned_to_enu(p)
    q = m.pose.pose.orientation
    assert (q.x, q.y, q.z, q.w) == frames.quaternion(frames.rotation_enu_flu(euler))
    lin, ang = m.twist.twist.linear, m.twist.twist.angular
    assert (lin.x, lin.y, lin.z) == frames.body_velocity_flu(euler, v)
    assert (ang.x, ang.y, ang.z) == frames.frd_to_flu(omega)
    assert list(m.pose.covariance) == [0.0] * 36
    assert ts.serialize_cdr(m, "nav_msgs/msg/Odometry") == raw


obstacles = st.lists(
    st.builds(
        Obstacle,
        shape=st.sampled_from(["cylinder", "sphere"]),
        center=vec3,
        radius=st.floats(0.01, 100.0),
        z_min=st.none() | st.floats(-100.0, -1.0),
        z_max=st.none() | st.floats(1.0, 100.0),
    ),
    max_size=6,
)


@pytest.mark.unit
@settings(max_examples=50, deadline=None)
@given(obstacles, st.floats(0.0, 1e6, allow_nan=False))
def test_markers_and_clock_cdr_are_what_rosbags_reads(obs, t) -> None:
    """MarkerArray (sequences, strings, nested structs, float32, bools) and Clock."""
    ts = _typestore()
    raw = cdr.encode(
        "visualization_msgs/msg/MarkerArray",
        convert.markers(Obstacles(obstacles=tuple(obs)), ros_types),
    )
    m = ts.deserialize_cdr(raw, "visualization_msgs/msg/MarkerArray")
    assert len(m.markers) == len(obs)
    for i, (mk, o) in enumerate(zip(m.markers, obs, strict=True)):
        assert (mk.id, mk.ns, mk.header.frame_id) == (i, "zfleet/obstacles", "map")
        assert mk.type == (2 if o.shape == "sphere" else 3) and mk.action == 0
        assert (mk.pose.position.x, mk.pose.position.y) == frames.ned_to_enu(o.center)[:2]
        assert mk.pose.orientation.w == 1.0 and mk.scale.x == 2.0 * o.radius
        assert mk.color.a == pytest.approx(0.8) and not mk.frame_locked
    assert ts.serialize_cdr(m, "visualization_msgs/msg/MarkerArray") == raw
    raw = cdr.encode("rosgraph_msgs/msg/Clock", convert.clock(t, ros_types))
    c = ts.deserialize_cdr(raw, "rosgraph_msgs/msg/Clock").clock
    assert (c.sec, c.nanosec) == frames.stamp(t)


@pytest.mark.unit
@settings(max_examples=100, deadline=None)
@given(vec3, vec3, st.integers(0, 40))
def test_a_twist_rosbags_writes_decodes_and_a_broken_one_is_refused(lin, ang, cut) -> None:
    """cmd_vel in: rosbags' Twist bytes decode to its values; a truncated payload or another
    encapsulation is a ValueError (counted and logged by the publisher, never raised)."""
    ts = _typestore()
    tw = ts.types["geometry_msgs/msg/Twist"]
    v3 = ts.types["geometry_msgs/msg/Vector3"]
    raw = bytes(ts.serialize_cdr(tw(linear=v3(*lin), angular=v3(*ang)), "geometry_msgs/msg/Twist"))
    m = cdr.decode("geometry_msgs/msg/Twist", raw)
    assert (m.linear.x, m.linear.y, m.linear.z, m.angular.x, m.angular.y, m.angular.z) == (
        *lin,
        *ang,
    )
    with pytest.raises(ValueError, match="CDR"):
        cdr.decode("geometry_msgs/msg/Twist", raw[: 4 + cut])
    with pytest.raises(ValueError, match="encapsulation"):
        cdr.decode("geometry_msgs/msg/Twist", b"\x00\x00" + raw[2:])  # CDR_BE


@pytest.mark.unit
def test_a_fixed_array_of_the_wrong_length_is_refused_by_name() -> None:
    odom = convert.odometry(
        VehicleState(
            k=0,
            t=0.0,
            id="a",
            kind="uav",
            position=(0, 0, 0),
            velocity=(0, 0, 0),
            euler=(0, 0, 0),
            omega=(0, 0, 0),
            x=(),
        ),
        ros_types,
    )
    odom.pose.covariance = [0.0] * 35
    with pytest.raises(ValueError, match=r"PoseWithCovariance\.covariance: 35 elements"):
        cdr.encode("nav_msgs/msg/Odometry", odom)


@pytest.mark.unit
def test_ros2_without_the_extra_fails_at_once_naming_it(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    """No xxhash (the base install): `zfleet run --ros2` refuses before it starts a process."""
    from zfleet.launch.cli import main

    monkeypatch.setitem(sys.modules, "xxhash", None)
    assert main(["run", "formation", "--ros2", "--out", str(tmp_path / "run")]) == 2
    assert "'ros' extra (pip install 'zfleet[ros]'): xxhash" in capsys.readouterr().err
    assert not (tmp_path / "run").exists()


# ---- the wire format against the design document (units) ---------------------------------------
@pytest.mark.unit
def test_keys_as_the_design_document_writes_them() -> None:
    """'<domain_id>/<fully_qualified_name>/<type_name>/<type_hash>', the document's three
    examples (the type name DDS's, the name without its leading slash)."""
    assert rmw.dds_type_name("std_msgs/msg/String") == DOC_STRING_TYPE
    assert rmw.topic_key(0, "/chatter", DOC_STRING_TYPE, DOC_STRING_HASH) == (
        "0/chatter/std_msgs::msg::dds_::String_/RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288"
        "021743503259e948f6b1a18"
    )
    assert rmw.topic_key(0, "/robot1/chatter", DOC_STRING_TYPE, DOC_STRING_HASH) == (
        "0/robot1/chatter/std_msgs::msg::dds_::String_/RIHS01_df668c740482bbd48fb39d76a70dfd4bd5"
        "9db1288021743503259e948f6b1a18"
    )


@pytest.mark.unit
def test_tokens_and_qos_strings_as_the_design_document_writes_them() -> None:
    """The document's listener node, listener subscription (depth 10) and talker publisher
    (depth 7), character for character; the QoS string leaves rmw_zenoh's defaults empty."""
    zid_l, zid_t = "aac3178e146ba6f1fc6e6a4085e77f21", "8b20917502ee955ac4476e0266340d5c"
    assert rmw.node_token(2, zid_l, 0, "/", "listener") == (
        "@ros2_lv/2/aac3178e146ba6f1fc6e6a4085e77f21/0/0/NN/%/%/listener"
    )
    assert rmw.endpoint_token(
        2,
        zid_l,
        0,
        10,
        rmw.SUBSCRIPTION,
        "/",
        "listener",
        "/chatter",
        DOC_STRING_TYPE,
        DOC_STRING_HASH,
        rmw.RmwQos(depth=10),
    ) == (
        "@ros2_lv/2/aac3178e146ba6f1fc6e6a4085e77f21/0/10/MS/%/%/listener/%chatter/std_msgs::msg"
        "::dds_::String_/RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18"
        "/::,10:,:,:,,"
    )
    assert rmw.endpoint_token(
        2,
        zid_t,
        0,
        10,
        rmw.PUBLISHER,
        "/",
        "talker",
        "/chatter",
        DOC_STRING_TYPE,
        DOC_STRING_HASH,
        rmw.RmwQos(depth=7),
    ) == (
        "@ros2_lv/2/8b20917502ee955ac4476e0266340d5c/0/10/MP/%/%/talker/%chatter/std_msgs::msg::"
        "dds_::String_/RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18/"
        "::,7:,:,:,,"
    )
    # rmw/types.h: RELIABLE 1, BEST_EFFORT 2; TRANSIENT_LOCAL 1, VOLATILE 2; KEEP_ALL 2
    assert rmw.qos_keyexpr(rmw.RmwQos()) == "::,:,:,:,,"
    assert (
        rmw.qos_keyexpr(
            rmw.RmwQos(
                reliability=2,
                durability=1,
                history=2,
                depth=1,
                deadline=(5, 0),
                lifespan=(60, 3000),
            )
        )
        == "2:1:2,1:5,0:60,3000:,,"
    )


@pytest.mark.system  # importing zenoh_ros2_sdk runs `git --version` (GitPython): a process
def test_the_qos_string_reads_back_in_an_independent_parser() -> None:
    """zenoh-ros2-sdk's decoder of the same format reads what the fleet's tokens carry."""
    from zenoh_ros2_sdk.qos import QosDurability, QosProfile, QosReliability

    q = QosProfile.decode(rmw.qos_keyexpr(rmw.RmwQos(durability=rmw.TRANSIENT_LOCAL, depth=10)))
    assert q.durability == QosDurability.TRANSIENT_LOCAL
    assert q.reliability == QosReliability.RELIABLE and q.history_depth == 10


@pytest.mark.system  # zenoh_ros2_sdk's import starts a process (above)
@settings(max_examples=50, deadline=None)
@given(st.integers(0, 2**63 - 1), st.integers(0, 2**63 - 1), st.binary(min_size=16, max_size=16))
def test_the_attachment_is_the_documents_33_bytes(seq, stamp, gid) -> None:
    """'8 bytes for the sequence number (int64_t), little-endian; 8 bytes for the timestamp
    (int64_t ns), little-endian; 1 byte for the length of the publisher GID (16); 16 bytes for
    the GID'; and zenoh-ros2-sdk's parser reads the same three fields."""
    from zenoh_ros2_sdk.attachment import Attachment

    a = rmw.attachment(seq, stamp, gid)
    assert len(a) == 33
    assert int.from_bytes(a[0:8], "little", signed=True) == seq
    assert int.from_bytes(a[8:16], "little", signed=True) == stamp
    assert a[16] == 16 and a[17:33] == gid
    parsed = Attachment.from_bytes(a)
    assert (parsed.sequence_id, parsed.timestamp_ns, parsed.gid) == (seq, stamp, gid)


# ---- a real fleet read by zenoh-ros2-sdk (system) ---------------------------------------------
DOMAIN = 7
SDK_ECHO = r"""
import json, os, signal, sys, threading, time
from zenoh_ros2_sdk import ROS2Subscriber, get_registry
from zenoh_ros2_sdk.discovery import get_topic_info, get_topic_names_and_types
from zenoh_ros2_sdk.qos import QosDurability, QosProfile

port, domain, msgs, topic = int(sys.argv[1]), int(sys.argv[2]), sys.argv[3], sys.argv[4]
get_registry(msgs)  # the Kilted .msg files, local: the SDK must not fetch them
got, stop = [], threading.Event()
signal.signal(signal.SIGTERM, lambda *_: stop.set())

def odom(m):
    p, q, v = m.pose.pose.position, m.pose.pose.orientation, m.twist.twist.linear
    got.append({"sec": m.header.stamp.sec, "nanosec": m.header.stamp.nanosec,
                "frame_id": m.header.frame_id, "child_frame_id": m.child_frame_id,
                "p": [p.x, p.y, p.z], "q": [q.x, q.y, q.z, q.w], "v": [v.x, v.y, v.z]})

latched = QosProfile(durability=QosDurability.TRANSIENT_LOCAL, history_depth=10)
sub = ROS2Subscriber(topic=topic, msg_type="nav_msgs/msg/Odometry", callback=odom,
                     router_port=port, domain_id=domain, qos=latched)
print("READY", flush=True)
info, names, end = None, [], time.monotonic() + 30
while (info is None or not info.publisher_count or len(names) < 6) and time.monotonic() < end:
    info = get_topic_info(topic, domain_id=domain, router_port=port, verbose=True)
    names = get_topic_names_and_types(domain_id=domain, router_port=port)
stop.wait(float(sys.argv[5]))
pub = info.publishers[0] if info and info.publishers else None
print(json.dumps({"odom": list(got), "names": names,
                  "publishers": info.publisher_count if info else 0,
                  "publisher": None if pub is None else
                  {"node": pub.node_name, "ns": pub.node_namespace, "type": pub.topic_type,
                   "hash": pub.type_hash, "qos": pub.qos}}), flush=True)
os._exit(0)
"""


def _messages_dir(root: Path) -> Path:
    """The Kilted .msg files of the wheels, laid out as zenoh-ros2-sdk reads them."""
    for pkg in (
        "nav_msgs",
        "std_msgs",
        "geometry_msgs",
        "builtin_interfaces",
        "rosgraph_msgs",
        "visualization_msgs",
        "sensor_msgs",
    ):
        src = SHARE / pkg / "msg"
        assert src.is_dir(), f"{src}: missing (`make test` installs the ros extra)"
        (root / pkg / "msg").mkdir(parents=True)
        for f in src.glob("*.msg"):
            (root / pkg / "msg" / f.name).write_text(f.read_text())
    return root


class _Capture:
    """A plain Zenoh client on the fleet's router: every sample of one ROS key (key,
    attachment, payload) and the @ros2_lv tokens, as they are on the wire."""

    def __init__(self, endpoint: str, key: str) -> None:
        from zfleet.middleware.dds.session import open_session

        self.session = open_session("client", connect=[endpoint])
        self.samples: list[tuple[str, bytes, bytes]] = []
        self._lock = threading.Lock()
        self.sub = self.session.declare_subscriber(key, self._on)

    def _on(self, s) -> None:
        with self._lock:
            self.samples.append(
                (
                    str(s.key_expr),
                    s.attachment.to_bytes() if s.attachment else b"",
                    s.payload.to_bytes(),
                )
            )

    def latched(self, key: str, timeout: float) -> list[bytes]:
        """What a late TRANSIENT_LOCAL subscriber gets: Zenoh's advanced subscriber (what
        rmw_zenoh's subscriptions are) querying the publishers' caches."""
        import zenoh.ext

        got: list[bytes] = []
        sub = zenoh.ext.declare_advanced_subscriber(
            self.session,
            key,
            lambda s: got.append(s.payload.to_bytes()),
            history=zenoh.ext.HistoryConfig(detect_late_publishers=True, max_samples=1),
        )
        end = time.monotonic() + timeout
        while not got and time.monotonic() < end:
            time.sleep(0.05)
        sub.undeclare()
        return got

    def tokens(self, domain: int) -> list[str]:
        return sorted(
            str(r.ok.key_expr)
            for r in self.session.liveliness().get(f"@ros2_lv/{domain}/**", timeout=5.0)
            if r.ok is not None
        )

    def close(self) -> None:
        self.sub.undeclare()
        self.session.close()


def test_zenoh_ros2_sdk_reads_a_fleet_run_with_ros2(tmp_path: Path) -> None:
    """zfleet run --ros2 (lock-step, ROS domain 7): an independent rmw_zenoh implementation
    lists the fleet's topics and gets uav1's odometry equal to the recorded truth converted;
    a late advanced subscriber gets the latched obstacles; the wire carries the document's
    key, attachment and tokens."""
    odom_hash = _shipped("nav_msgs/msg/Odometry")["type_hashes"][0]["hash_string"]
    odom_key = f"{DOMAIN}/zfleet/default/uav1/odom/nav_msgs::msg::dds_::Odometry_/{odom_hash}"
    markers_hash = _shipped("visualization_msgs/msg/MarkerArray")["type_hashes"][0]["hash_string"]
    markers_key = (
        f"{DOMAIN}/zfleet/default/obstacles/visualization_msgs::msg::dds_::"
        f"MarkerArray_/{markers_hash}"
    )
    msgs = _messages_dir(tmp_path / "msgs")
    t0_ns = time.time_ns()
    sdk = None
    with LiveRun(
        [
            "formation-obstacles",
            "--duration",
            "6",
            "--mode",
            "lockstep",
            "--set",
            "path.start_time=0.5",
            "--ros2",
            "--ros-domain",
            str(DOMAIN),
        ],
        tmp_path / "run",
    ) as run:
        endpoint = run.endpoint()
        port = int(endpoint.rsplit(":", 1)[1])
        cap = _Capture(endpoint, odom_key)
        try:
            sdk = subprocess.Popen(
                [
                    sys.executable,
                    "-c",
                    SDK_ECHO,
                    str(port),
                    str(DOMAIN),
                    str(msgs),
                    "/zfleet/default/uav1/odom",
                    "600",
                ],
                stdout=subprocess.PIPE,
                stderr=subprocess.PIPE,
                text=True,
                env={**os.environ, "ROS_DOMAIN_ID": str(DOMAIN)},
            )
            tokens: list[str] = []
            end = time.monotonic() + 60
            while len(tokens) < 7 and time.monotonic() < end and run.proc.poll() is None:
                tokens = [t for t in cap.tokens(DOMAIN) if "/%zfleet%default/world" in t]
            end = time.monotonic() + 60
            while not cap.samples and time.monotonic() < end and run.proc.poll() is None:
                time.sleep(0.05)
            # ticks run, the obstacles went out before tick 0: a late joiner, from the cache
            latched = cap.latched(markers_key, timeout=10.0)
            assert run.wait(timeout=180) == 0, run.text[-3000:]
            sdk.terminate()  # it prints what it got
            out, err = sdk.communicate(timeout=60)
        finally:
            cap.close()
            if sdk is not None and sdk.poll() is None:
                sdk.kill()
                sdk.wait()
    assert_no_orphans(run.out)
    assert sdk.returncode == 0, err[-3000:]
    got = json.loads(out.strip().splitlines()[-1])

    # the graph, as the SDK's `ros2 topic list / info -v` sees it
    names = dict((n, t) for n, t in got["names"])
    assert names["/zfleet/default/uav1/odom"] == ["nav_msgs/msg/Odometry"], names
    assert names["/clock"] == ["rosgraph_msgs/msg/Clock"]
    assert names["/zfleet/default/obstacles"] == ["visualization_msgs/msg/MarkerArray"]
    assert got["publishers"] == 1 and got["publisher"] == {
        "node": "world",
        "ns": "/zfleet/default",
        "type": "nav_msgs/msg/Odometry",
        "hash": odom_hash,
        "qos": ":1:,10:,:,:,,",
    }, got["publisher"]

    # the tokens on the wire: the node and its 6 publishers (4 odometry, clock, obstacles)
    nodes = [
        m
        for t in tokens
        if (m := re.fullmatch(r"@ros2_lv/7/([0-9a-f]+)/0/0/NN/%/%zfleet%default/world", t))
    ]
    odom_tok = [t for t in tokens if "%uav1%odom" in t]
    assert len(nodes) == 1 and len(tokens) == 7 and len(odom_tok) == 1, tokens
    zid = nodes[0].group(1)
    assert re.fullmatch(
        rf"@ros2_lv/7/{zid}/0/[1-9]/MP/%/%zfleet%default/world/"
        rf"%zfleet%default%uav1%odom/nav_msgs::msg::dds_::Odometry_/{odom_hash}/:1:,10:,:,:,,",
        odom_tok[0],
    ), odom_tok

    # the samples on the wire: the key, the 33-byte attachment field by field, CDR payloads
    import xxhash

    ts = _typestore()
    assert len(cap.samples) >= 300, len(cap.samples)
    assert {k for k, _, _ in cap.samples} == {odom_key}
    seqs = [int.from_bytes(a[0:8], "little", signed=True) for _, a, _ in cap.samples]
    # one more per sample: in order, and a gap only where the router dropped for this reader
    # (a session outside the fleet: the DROP path), which loopback makes rare
    steps = np.diff(seqs)
    assert (steps >= 1).all() and (steps == 1).mean() > 0.95, steps[steps != 1]
    stamps = [int.from_bytes(a[8:16], "little", signed=True) for _, a, _ in cap.samples]
    assert t0_ns <= stamps[0] and stamps == sorted(stamps) and stamps[-1] <= time.time_ns()
    # the GID: XXH3-128 of the publisher's token, low 64 bits then high (liveliness_utils.cpp)
    gid = xxhash.xxh3_128_intdigest(odom_tok[0].encode()).to_bytes(16, "little")
    assert all(len(a) == 33 and a[16] == 16 and a[17:] == gid for _, a, _ in cap.samples)
    wire = [ts.deserialize_cdr(p, "nav_msgs/msg/Odometry") for _, _, p in cap.samples]

    # the states: the recorded truth converted, in order, and the leader moved
    traj = np.load(run.out / "trajectories.npz")
    t, pos, vel, eul = traj["t"], traj["position"], traj["velocity"], traj["euler"]
    i = [str(x) for x in traj["ids"]].index("uav1")
    dt = float(t[1] - t[0])
    odom = got["odom"]
    assert len(odom) >= 300, (len(odom), err[-2000:])
    for s in odom:
        assert (s["frame_id"], s["child_frame_id"]) == ("map", "uav1/base_link")
        k = round((s["sec"] + s["nanosec"] * 1e-9) / dt)
        assert (s["sec"], s["nanosec"]) == frames.stamp(t[k])
        assert s["p"] == list(frames.ned_to_enu(pos[k, i])), (k, s["p"])
        assert s["q"] == pytest.approx(
            frames.quaternion(frames.rotation_enu_flu(eul[k, i])), abs=1e-12
        )
        assert s["v"] == pytest.approx(frames.body_velocity_flu(eul[k, i], vel[k, i]), abs=1e-12)
    ks = [round((s["sec"] + s["nanosec"] * 1e-9) / dt) for s in odom]
    assert ks == sorted(set(ks)) and ks[-1] == len(t) - 2, (ks[:3], ks[-3:], len(t))
    assert math.dist(odom[0]["p"], odom[-1]["p"]) > 0.5
    wire_ks = [round((m.header.stamp.sec + m.header.stamp.nanosec * 1e-9) / dt) for m in wire]
    for m, k in zip(wire, wire_ks, strict=True):
        p = m.pose.pose.position
        assert (p.x, p.y, p.z) == frames.ned_to_enu(pos[k, i])

    # the late joiner's latched obstacles: formation-obstacles' two cylinders, NED (10, 4.5)
    # and (22.5, 10) -> ENU (4.5, 10) and (10, 22.5)
    assert len(latched) == 1, latched
    m = ts.deserialize_cdr(latched[0], "visualization_msgs/msg/MarkerArray")
    assert [(k.type, k.pose.position.x, k.pose.position.y) for k in m.markers] == [
        (3, 4.5, 10.0),
        (3, 10.0, 22.5),
    ]


SDK_TELEOP = r"""
import os, signal, sys, threading
from zenoh_ros2_sdk import ROS2Publisher, get_message_class, get_registry

port, domain, msgs, topic, vx = int(sys.argv[1]), int(sys.argv[2]), sys.argv[3], sys.argv[4], \
    float(sys.argv[5])
get_registry(msgs)
stop = threading.Event()
signal.signal(signal.SIGTERM, lambda *_: stop.set())
pub = ROS2Publisher(topic=topic, msg_type="geometry_msgs/msg/Twist", router_port=port,
                    domain_id=domain)
V = get_message_class("geometry_msgs/msg/Vector3")
n = 0
while not stop.wait(0.05):  # 20 Hz, forward
    pub.publish(linear=V(x=vx, y=0.0, z=0.0), angular=V(x=0.0, y=0.0, z=0.0))
    n += 1
print(n, flush=True)
os._exit(0)
"""


def test_a_zenoh_ros2_sdk_twist_drives_an_external_leader(tmp_path: Path) -> None:
    """zfleet run --ros2 with uav1 external: a Twist publisher of zenoh-ros2-sdk on
    /zfleet/default/uav1/cmd_vel (no bridge) drives the leader north (it faces north: psi = 0)
    instead of along its path, and the followers keep their triangle round it."""
    msgs = _messages_dir(tmp_path / "msgs")
    teleop = None
    with LiveRun(
        [
            "formation",
            "--duration",
            "12",
            "--mode",
            "realtime",
            "--ros2",
            "--ros-domain",
            str(DOMAIN),
            "--set",
            "vehicles.uav1.external=true",
        ],
        tmp_path / "run",
    ) as run:
        port = int(run.endpoint().rsplit(":", 1)[1])
        try:
            teleop = subprocess.Popen(
                [
                    sys.executable,
                    "-c",
                    SDK_TELEOP,
                    str(port),
                    str(DOMAIN),
                    str(msgs),
                    "/zfleet/default/uav1/cmd_vel",
                    "0.4",
                ],
                stdout=subprocess.PIPE,
                stderr=subprocess.PIPE,
                text=True,
            )
            assert run.wait(timeout=180) == 0, run.text[-3000:]
            teleop.terminate()
            out, err = teleop.communicate(timeout=30)
        finally:
            if teleop is not None and teleop.poll() is None:
                teleop.kill()
                teleop.wait()
    assert_no_orphans(run.out)
    assert int(out.strip()) > 100, err[-2000:]
    stats = re.findall(r"ros2: (\{.*\})", run.text)
    assert stats, run.text[-3000:]
    ros2 = json.loads(stats[-1].replace("'", '"'))
    assert ros2["commands"] > 50 and ros2["rejected"] == 0, ros2
    m = json.loads((run.out / "metrics.json").read_text())
    assert m["per_agent"]["uav1"]["counters"]["external_commands"] > 50, m["per_agent"]["uav1"]
    traj = np.load(run.out / "trajectories.npz")
    ids = [str(x) for x in traj["ids"]]
    pos, t = traj["position"], traj["t"]
    lead = pos[:, ids.index("uav1")]
    north, east = lead[-1, 0] - lead[0, 0], lead[-1, 1] - lead[0, 1]
    # its path would take it nowhere before t = 5, then east-north-east: commanded, north
    assert 1.0 < north < 0.4 * t[-1] + 0.3 and abs(east) < 0.3, (north, east)
    offsets = {"auv1": (4.0, 0.0), "auv2": (-2.0, 3.4641), "auv3": (-2.0, -3.4641)}
    for aid, (dx, dy) in offsets.items():
        end = pos[-1, ids.index(aid)]
        assert math.hypot(end[0] - lead[-1, 0] - dx, end[1] - lead[-1, 1] - dy) < 1.0, aid
