"""The tools against a real running fleet: found without --connect, ``topic list / info / echo
/ hz``, ``node list``, ``logs``, ``--version``, and one-line errors within 2 s.

One realtime fleet (point models, 50 Hz) runs for the module; every tool is a real
``zfleet`` process that finds it through the endpoint registry of a temporary folder.
"""

from __future__ import annotations

import json
import os
import subprocess
import time
from collections.abc import Iterator
from pathlib import Path

import msgspec
import pytest

from zfleet.launch.cli import build_parser
from zfleet.launch.endpoints import find_endpoint, live_entries, register
from zfleet.launch.topic import field_of, period_stats
from zfleet.middleware.dds.session import free_port

from .conftest import ZFLEET
from .live_run import registered_fleet

pytestmark = pytest.mark.serial  # a realtime fleet; hz measures its tick rate

POINT = ["--set", "models.uav=point", "--set", "models.auv=point"]


def _zfleet(
    args: list[str], env: dict[str, str], timeout: float = 60
) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [*ZFLEET, *args], capture_output=True, text=True, timeout=timeout, env=env
    )


@pytest.fixture(scope="module")
def running(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[dict[str, str], Path]]:
    """A realtime formation fleet registered in a private registry: (env, run folder)."""
    with registered_fleet(tmp_path_factory.mktemp("tools")) as fleet:
        yield fleet


@pytest.mark.system
def test_the_fleet_is_found_without_connect(running):
    env, out = running
    os.environ["ZFLEET_RUNTIME_DIR"] = env["ZFLEET_RUNTIME_DIR"]
    try:
        found = find_endpoint("default")
        assert found is not None and found[1].kind == "run"
        assert found[1].run_dir == str(out)
    finally:
        del os.environ["ZFLEET_RUNTIME_DIR"]
    r = _zfleet(["topic", "list", "-v"], env)
    assert r.returncode == 0, r.stderr
    assert "connecting to tcp/127.0.0.1:" in r.stderr
    assert "zfleet/default/state/auv1 [VehicleState] 1 writer(s)" in r.stdout, r.stdout
    assert "zfleet/default/world/obstacles [Obstacles]" in r.stdout
    assert "TRANSIENT_LOCAL" in r.stdout


@pytest.mark.system
@pytest.mark.parametrize("n", [1, 5, 12])
def test_echo_count_prints_exactly_n(running, n):
    env, _ = running
    r = _zfleet(["topic", "echo", "zfleet/default/state/*", "--count", str(n)], env)
    assert r.returncode == 0, r.stderr
    samples = [json.loads(x) for x in r.stdout.splitlines()]
    assert len(samples) == n
    assert all(s["kind"] == "sample" and s["data"]["id"] for s in samples)
    assert {s["writer"] for s in samples} == {"world"}  # named, not a Zenoh id


@pytest.mark.system
def test_echo_once_on_a_latched_key_adapts_its_qos(running):
    """No --qos latched: the reader adapts to the TRANSIENT_LOCAL writer and gets the one
    sample published at start-up."""
    env, _ = running
    r = _zfleet(
        [
            "topic",
            "echo",
            "zfleet/default/world/scenario",
            "--once",
            "--timeout",
            "10",
            "--verbose-qos",
        ],
        env,
    )
    assert r.returncode == 0, r.stderr
    assert "TRANSIENT_LOCAL" in r.stderr
    (line,) = r.stdout.splitlines()
    assert json.loads(line)["data"]["name"] == "formation"


@pytest.mark.system
def test_echo_field_and_rounding(running):
    env, _ = running
    r = _zfleet(
        ["topic", "echo", "zfleet/default/state/uav1", "--count", "3", "--field", "position.2"], env
    )
    assert r.returncode == 0, r.stderr
    values = [float(x) for x in r.stdout.split()]
    assert len(values) == 3 and all(-12 < v < -8 for v in values)  # ~10 m altitude, NED
    assert all(len(x.split(".")[-1]) <= 4 for x in r.stdout.split())
    raw = _zfleet(["topic", "echo", "zfleet/default/state/uav1", "--count", "1", "--raw"], env)
    assert raw.returncode == 0


@pytest.mark.system
def test_hz_measures_the_tick_rate(running):
    env, _ = running
    r = _zfleet(["topic", "hz", "zfleet/default/world/clock", "--duration", "3.2"], env)
    assert r.returncode == 0, r.stderr
    rates = [float(x.split(":")[-1]) for x in r.stdout.splitlines() if "average rate" in x]
    assert rates and 40 < rates[-1] < 60, r.stdout  # 50 Hz realtime (dt 0.02)
    assert "std dev" in r.stdout and "window" in r.stdout


@pytest.mark.system
def test_info_verbose_lists_writers_and_readers_with_qos_in_words(running):
    env, _ = running
    r = _zfleet(["topic", "info", "zfleet/default/cmd/auv1", "-v"], env)
    assert r.returncode == 0, r.stderr
    assert "Type: Command" in r.stdout
    assert "Publisher count: 1" in r.stdout
    assert "Node name: auv1" in r.stdout and "Node name: world" in r.stdout
    assert "Reliability: RELIABLE" in r.stdout and "History (Depth): KEEP_ALL" in r.stdout
    assert "Endpoint type: SUBSCRIPTION" in r.stdout


@pytest.mark.system
def test_node_list_names_every_process(running):
    env, _ = running
    r = _zfleet(["node", "list"], env)
    assert r.returncode == 0, r.stderr
    rows = {line.split()[0]: line.split() for line in r.stdout.splitlines()[1:]}
    for name in ("world", "uav1", "auv1", "launcher"):
        assert name in rows, r.stdout
    assert rows["world"][1] == "world" and rows["auv1"][1] == "agent"
    pid = int(rows["auv1"][2].rsplit(":", 1)[1])
    assert pid > 0 and rows["auv1"][-1] == "alive"
    assert "topic-echo" not in rows  # tools are hidden unless --all


@pytest.mark.system
def test_logs_lists_and_prints_per_process_logs(running):
    env, out = running
    r = _zfleet(["logs", str(out)], env)
    assert r.returncode == 0, r.stderr
    names = {line.split()[0] for line in r.stdout.splitlines()}
    assert {"world", "uav1", "auv1"} <= names
    world = _zfleet(["logs", str(out), "world"], env)
    assert world.returncode == 0 and world.stdout.strip()
    assert "[world" not in world.stdout  # the file holds the child's own lines, unprefixed
    bad = _zfleet(["logs", str(out), "nobody"], env)
    assert bad.returncode == 2 and "nobody" in bad.stderr


@pytest.mark.system
def test_no_fleet_and_dead_endpoint_fail_in_one_line_within_2_s(tmp_path):
    env = dict(os.environ, ZFLEET_RUNTIME_DIR=str(tmp_path / "empty"))
    env.pop("ZFLEET_ZENOH_OVERRIDES", None)
    t0 = time.monotonic()
    r = _zfleet(["topic", "list"], env)
    startup = time.monotonic() - t0  # the same imports, no Zenoh wait: the baseline
    assert r.returncode == 1
    assert "no running fleet found" in r.stderr and "--connect" in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1
    ep = f"tcp/127.0.0.1:{free_port()}"
    for verb in (
        ["topic", "echo", "zfleet/**", "--once"],
        ["node", "list"],
        ["chaos", "kill", "auv1"],
    ):
        t0 = time.monotonic()
        r = _zfleet([*verb, "--connect", ep], env)
        took = time.monotonic() - t0
        assert r.returncode == 1, (verb, r.stderr)
        assert (
            r.stderr.strip() == f"zfleet {verb[0]}: cannot reach a zenoh router at {ep} within 2 s"
        ), r.stderr
        assert took - startup < 2.0 + 2.5, (took, startup)  # Zenoh's 2 s + load noise


@pytest.mark.unit
def test_registry_ignores_and_removes_dead_entries(tmp_path, monkeypatch):
    monkeypatch.setenv("ZFLEET_RUNTIME_DIR", str(tmp_path))
    unregister = register("router", ["tcp/127.0.0.1:1"], fleet="f")
    (tmp_path / "999999999.json").write_text(
        json.dumps(
            {"pid": 999999999, "kind": "run", "endpoints": ["tcp/127.0.0.1:2"], "started": 1e12}
        )
    )
    (tmp_path / "junk.json").write_text("{not json")
    entries = live_entries()
    assert [e.endpoints for e in entries] == [("tcp/127.0.0.1:1",)]
    assert not (tmp_path / "999999999.json").exists()
    assert live_entries("other") == []
    unregister()
    assert live_entries() == []


@pytest.mark.system
def test_every_option_has_help_and_version_prints():
    parser = build_parser()
    from zfleet.launch.cli import _subparsers

    missing = []
    for p in [parser, *_subparsers(parser)]:
        for action in p._actions:
            if (
                action.help is None
                and action.dest != "help"
                and not action.__class__.__name__.startswith("_SubParsers")
            ):
                missing.append(f"{p.prog} {'/'.join(action.option_strings) or action.dest}")
    assert not missing, missing
    r = subprocess.run([*ZFLEET, "--version"], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0 and r.stdout.startswith("zfleet ") and "eclipse-zenoh" in r.stdout
    h = subprocess.run(
        [*ZFLEET, "topic", "echo", "--help"], capture_output=True, text=True, timeout=60
    )
    assert "(default: 4)" in h.stdout  # --digits states its default


@pytest.mark.unit
def test_field_of_and_period_stats():
    data = {"a": {"b": [1, 2, {"c": 3}]}}
    assert field_of(data, "a.b.2.c") == 3 and field_of(data, "a.b.-1") == {"c": 3}
    with pytest.raises(KeyError, match="'x'"):
        field_of(data, "a.x")
    rate, lo, hi, sd = period_stats([0.0, 0.1, 0.2, 0.4])  # type: ignore[misc]
    assert abs(rate - 7.5) < 1e-9 and lo == pytest.approx(0.1) and hi == pytest.approx(0.2)
    mean = 0.4 / 3
    assert sd == pytest.approx((((0.1 - mean) ** 2 * 2 + (0.2 - mean) ** 2) / 3) ** 0.5)
    assert period_stats([1.0]) is None


def _spawn(args: list[str], env: dict[str, str]) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [*ZFLEET, *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env
    )


def _stop(p: subprocess.Popen[str], timeout: float = 60) -> tuple[str, str]:
    try:
        return p.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        p.kill()
        return p.communicate()


@pytest.mark.system
def test_record_then_play_drives_echo_as_the_live_run_did(tmp_path):
    """A realtime run recorded to MCAP; an echo of one key live and one of its replay (through
    another router) receive the same samples, byte for byte once decoded."""
    from mcap.reader import make_reader

    env = dict(os.environ, ZFLEET_RUNTIME_DIR=str(tmp_path / "reg"))
    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    bag, key = tmp_path / "run.mcap", "zfleet/default/state/auv1"
    run = _spawn(
        [
            "run",
            "formation",
            "--duration",
            "8",
            # realtime: the recorder and the echo join within the run's first seconds however
            # loaded the machine (a lock-step run can end before a slow recorder subscribes)
            "--mode",
            "realtime",
            "--controller",
            "baseline",
            "--listen",
            ep,
            "--out",
            str(tmp_path / "run"),
            "--no-report",
            *POINT,
        ],
        env,
    )
    # tools retry until the router is up (a few hundred ms after the launcher starts)
    rec = live = None
    deadline = time.monotonic() + 60
    try:
        while time.monotonic() < deadline and rec is None:
            probe = _zfleet(["node", "list", "--all", "--connect", ep], env)
            if probe.returncode == 0:
                rec = _spawn(
                    ["record", "-o", str(bag), "--duration", "40", "--ros2", "--connect", ep], env
                )
                live = _spawn(
                    [
                        "topic",
                        "echo",
                        key,
                        "--raw",
                        "--reliability",
                        "reliable",
                        "--timeout",
                        "40",
                        "--connect",
                        ep,
                    ],
                    env,
                )
            else:
                time.sleep(0.3)
        assert rec is not None and live is not None
        assert run.wait(timeout=240) == 0
    finally:
        for p in (run, rec, live):
            if p is not None and p.poll() is None:
                p.send_signal(2)
    _, rec_err = _stop(rec)  # type: ignore[arg-type]
    live_out, _ = _stop(live)  # type: ignore[arg-type]
    assert "samples on" in rec_err, rec_err
    live_samples = {s["data"]["k"]: s["data"] for s in map(json.loads, live_out.splitlines())}
    with open(bag, "rb") as f:
        reader = make_reader(f)
        chans = reader.get_summary().channels  # type: ignore[union-attr]
        by_key = {c.topic: c for c in chans.values()}
        assert by_key[key].metadata["type"] == "VehicleState"
        assert by_key[key].message_encoding == "msgpack"
        # the writer's QoS when discovery had it by the key's first sample (a race with the
        # world's writer tokens remains: an empty field, never a wrong one)
        words = by_key[key].metadata["qos_words"]
        assert words == "" or "RELIABLE" in words, words
        recorded = sum(1 for _ in reader.iter_messages(topics=[key]))
        # --ros2: the same states as nav_msgs/Odometry (CDR), decoded by rosbags (another
        # implementation of ROS 2 CDR and of the ros2msg schema)
        ros_topic = "/zfleet/default/auv1/odom"
        assert by_key[ros_topic].message_encoding == "cdr"
        f.seek(0)
        reader = make_reader(f)
        states = {
            m.sequence: msgspec.msgpack.decode(m.data)
            for _s, _c, m in reader.iter_messages(topics=[key])
        }
        f.seek(0)
        reader = make_reader(f)
        odoms = [(schema, m) for schema, _c, m in reader.iter_messages(topics=[ros_topic])]
    assert recorded > 100 and len(live_samples) > 100
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_KILTED)
    want_def, _ = store.generate_msgdef("nav_msgs/msg/Odometry", ros_version=2)
    assert len(odoms) == recorded
    for schema, m in odoms:
        assert schema.name == "nav_msgs/msg/Odometry" and schema.encoding == "ros2msg"
        assert schema.data.decode().strip() == want_def.strip()
        odom = store.deserialize_cdr(m.data, "nav_msgs/msg/Odometry")
        st = states[m.sequence]  # the fleet sample of the same receive
        n, e, d = st["position"]
        p = odom.pose.pose.position
        assert (p.x, p.y, p.z) == (e, n, -d)  # NED -> ENU, exact
        assert odom.header.frame_id == "map" and odom.child_frame_id == "auv1/base_link"
        assert odom.header.stamp.sec + odom.header.stamp.nanosec * 1e-9 == pytest.approx(
            st["t"], abs=1e-9
        )

    from zfleet.middleware.dds.session import open_router

    router, eps = open_router()
    try:
        echo = _spawn(
            [
                "topic",
                "echo",
                key,
                "--raw",
                "--reliability",
                "reliable",
                "--count",
                str(recorded),
                "--timeout",
                "60",
                "--connect",
                eps[0],
            ],
            env,
        )
        time.sleep(2.0)  # the echo is subscribed before play starts
        play = _zfleet(["play", str(bag), "--rate", "0", "--connect", eps[0]], env, timeout=120)
        assert play.returncode == 0, play.stderr
        replay_out, replay_err = _stop(echo, timeout=90)
    finally:
        router.close()
    replayed = {s["data"]["k"]: s["data"] for s in map(json.loads, replay_out.splitlines())}
    assert len(replayed) == recorded, replay_err
    common = set(replayed) & set(live_samples)
    assert len(common) > 100
    assert all(replayed[k] == live_samples[k] for k in common)


def test_ros2msg_schema_is_the_one_ros_tools_compose():
    """middleware/ros2/msgdefs.py's Odometry schema, character for character, against rosbags'
    generator (built from its own copy of the Kilted .msg files)."""
    from rosbags.typesys import Stores, get_typestore

    from zfleet.middleware.ros2.msgdefs import ros2msg

    want, _ = get_typestore(Stores.ROS2_KILTED).generate_msgdef(
        "nav_msgs/msg/Odometry", ros_version=2
    )
    assert ros2msg("nav_msgs/msg/Odometry").strip() == want.strip()
