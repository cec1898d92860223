"""`zfleet bridge dds` under ``--secure`` (issue 21.1): the fleet's ACL
(middleware/fleet/acl.py) lets
the bridge identity write ``ext/<id>`` only for leaders the scenario marks external. A bridge
asked to drive a leader without that grant is refused at the router, and it counts and logs
the refusal (it would otherwise drop every command silently).

A real TLS router with the fleet's ACL in this process, the bridge in its own process with its
own certificate, a CycloneDDS Twist writer per leader; loopback only.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import time
from pathlib import Path

import pytest

from tests.conftest import ZFLEET
from tests.test_interop import _dds_env, _stop, wait_bridge_ready
from zfleet.middleware.dds.discovery import token_key
from zfleet.middleware.dds.qos import LATCHED, SENSOR_DATA
from zfleet.middleware.fleet.acl import BRIDGE_CN, fleet_principals, may_declare_token, may_put
from zfleet.middleware.fleet.keys import FleetKeys
from zfleet.middleware.fleet.messages import ScenarioSummary

pytestmark = pytest.mark.skipif(shutil.which("openssl") is None, reason="openssl not installed")
FLEET = "secb"
KEYS = FleetKeys(FLEET)
LEADERS = ["uav1", "uav2"]


def test_the_bridge_may_write_ext_of_external_leaders_only() -> None:
    ps = {p.name: p for p in fleet_principals(KEYS, LEADERS, external=["uav1"])}
    bridge = ps[BRIDGE_CN]
    assert may_put(bridge, KEYS.external("uav1"))
    for key in (
        KEYS.external("uav2"),
        KEYS.cmd("uav1"),
        KEYS.state("uav1"),
        KEYS.clock,
        KEYS.chaos,
        KEYS.shared("uav1"),
    ):
        assert not may_put(bridge, key), key
    # its discovery tokens: a writer of ext/uav1 (a DDS teleop it announces), readers anywhere
    assert may_declare_token(
        bridge, KEYS, token_key("w", "z.dds-1", SENSOR_DATA, KEYS.external("uav1"))
    )
    assert not may_declare_token(
        bridge, KEYS, token_key("w", "z.dds-1", SENSOR_DATA, KEYS.external("uav2"))
    )
    assert may_declare_token(bridge, KEYS, token_key("r", "z.dds-2", LATCHED, KEYS.state("uav2")))
    # no other principal may drive a leader from outside
    assert [n for n, p in ps.items() if may_put(p, KEYS.external("uav1"))] == [BRIDGE_CN]
    no_grant = {p.name: p for p in fleet_principals(KEYS, LEADERS)}[BRIDGE_CN]
    assert not may_put(no_grant, KEYS.external("uav1"))


def _summary() -> ScenarioSummary:
    toml = "".join(
        f'[[vehicles]]\nid = "{v}"\nkind = "uav"\nrole = "leader"\nexternal = true\n'
        for v in LEADERS
    )
    return ScenarioSummary(
        name="secb",
        task="formation",
        vehicles=tuple((v, "uav", "leader") for v in LEADERS),
        toml=toml,
    )


def test_a_bridge_without_the_grant_is_refused_and_counts_it(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from cyclonedds.domain import DomainParticipant
    from cyclonedds.pub import DataWriter
    from cyclonedds.topic import Topic

    from zfleet.launch import ros_types
    from zfleet.launch.secure import SecureFleet
    from zfleet.middleware.dds.pubsub import Node
    from zfleet.middleware.dds.session import open_session

    env = _dds_env(tmp_path)
    monkeypatch.setenv("CYCLONEDDS_URI", env["CYCLONEDDS_URI"])
    # the scenario marks both leaders external; the fleet's ACL grants the bridge uav1 only
    # (as if the scenario had changed since the certificates were made)
    sf = SecureFleet.create(tmp_path / "secure", FLEET, LEADERS, external=["uav1"])
    router = open_session("router", listen=sf.listen, config_file=sf.router_config)
    world = Node(
        open_session("client", connect=sf.listen, config_file=sf.client_configs["world"]), "world"
    )
    agent = open_session("client", connect=sf.listen, config_file=sf.client_configs["agent-uav1"])
    got: list[str] = []
    agent.declare_subscriber(KEYS.external("*"), lambda s: got.append(str(s.key_expr)))
    world.publisher(KEYS.scenario, LATCHED).put(_summary())
    dp = DomainParticipant(int(env["ROS_DOMAIN_ID"]))
    writers = {
        v: DataWriter(dp, Topic(dp, f"rt/zfleet/{FLEET}/{v}/cmd_vel", ros_types.Twist))
        for v in LEADERS
    }
    bridge = subprocess.Popen(
        [
            *ZFLEET,
            "bridge",
            "dds",
            "--fleet",
            FLEET,
            "--connect",
            sf.listen[0],
            "--zenoh-config",
            str(sf.client_configs[BRIDGE_CN]),
        ],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        wait_bridge_ready(bridge)
        end = time.monotonic() + 12.0  # > GRANT_CHECK_S: the check is over half-way
        while time.monotonic() < end:
            for w in writers.values():
                w.write(ros_types.Twist(linear=ros_types.Vector3(x=0.3)))
            time.sleep(0.05)
        bridge.terminate()
        b_out, b_err = bridge.communicate(timeout=30)
    finally:
        _stop(bridge)
        world.close()
        agent.close()
        router.close()
    assert bridge.returncode == 0, b_err[-3000:]
    stats = json.loads(b_out.strip().splitlines()[-1])
    # the granted leader's commands arrive (the positive control), the other's never do
    assert got.count(KEYS.external("uav1")) >= 20, (len(got), b_err[-2000:])
    assert KEYS.external("uav2") not in got
    # the bridge knows: counted, and one log line naming the key and the leader
    assert stats["refused"] == ["uav2"], stats
    assert stats["dropped"]["refused"] >= 20 and stats["bridged"]["cmd_vel"] >= 20, stats
    assert f"refuses the bridge's writer on {KEYS.external('uav2')}" in b_err, b_err[-2000:]
    assert b_err.count("refuses the bridge's writer") == 1, b_err[-2000:]
