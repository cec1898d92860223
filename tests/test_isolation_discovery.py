"""Discovery is access-controlled like data (issue 18, item 2): under ``--secure`` a principal
may declare QoS discovery tokens as a writer only for keys it may write.

The attack: an observer reads the real writers' discovery tokens (everyone may) and declares
copies claiming that the ``cmd/auv1`` and ``state/auv1`` writers are BEST_EFFORT. The world and
auv1 then drop the real writers' samples as incompatible and the fleet stalls (3 ticks in 25 s
before the fix). Router-level checks against the generated ACL, then a real ``zfleet run``.
"""

from __future__ import annotations

import json
import re
import shutil
import subprocess
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from tests.conftest import ZFLEET, assert_no_orphans
from zfleet.middleware.dds.discovery import DISCOVERY_ROOT, parse_token, token_key
from zfleet.middleware.dds.qos import QoSProfile, Reliability
from zfleet.middleware.fleet.acl import agent_cn, fleet_principals, may_declare_token
from zfleet.middleware.fleet.keys import FleetKeys

pytestmark = [
    pytest.mark.skipif(shutil.which("openssl") is None, reason="openssl not installed"),
    pytest.mark.xdist_group("secure-router"),
]  # its module-scoped router
FLEET = "disc"
KEYS = FleetKeys(FLEET)
IDS = ["uav1", "auv1"]
BEST_EFFORT = QoSProfile(reliability=Reliability.BEST_EFFORT)


@pytest.mark.unit
def test_token_permissions_follow_write_permissions() -> None:
    ps = {p.name: p for p in fleet_principals(KEYS, IDS)}
    obs, auv1, world = ps["observer"], ps[agent_cn("auv1")], ps["world"]
    w = lambda key: token_key("w", "e1", BEST_EFFORT, key)  # noqa: E731
    r = lambda key: token_key("r", "e1", BEST_EFFORT, key)  # noqa: E731
    assert not may_declare_token(obs, KEYS, w(KEYS.cmd("auv1")))
    assert not may_declare_token(obs, KEYS, w(KEYS.state("auv1")))
    assert may_declare_token(auv1, KEYS, w(KEYS.cmd("auv1")))
    assert not may_declare_token(auv1, KEYS, w(KEYS.cmd("uav1")))
    assert not may_declare_token(auv1, KEYS, w(KEYS.state("auv1")))
    assert may_declare_token(world, KEYS, w(KEYS.state("auv1")))
    assert may_declare_token(world, KEYS, w(KEYS.clock))
    assert not may_declare_token(world, KEYS, w(KEYS.cmd("auv1")))
    for p in ps.values():  # everyone may read, so everyone may say so
        assert may_declare_token(p, KEYS, r(KEYS.cmd("auv1")))
        assert may_declare_token(p, KEYS, r(f"{KEYS.root}/**"))
        assert not may_declare_token(p, KEYS, r("zfleet/other/cmd/auv1"))
    # a reader token is one whose role chunk is r: nothing that parses as a writer passes
    q = BEST_EFFORT.to_token()
    sneaky = f"{DISCOVERY_ROOT}/{KEYS.cmd('auv1')}/w/{q}/e1/r/{q}/e2"
    assert may_declare_token(obs, KEYS, sneaky) and parse_token(sneaky)[0] == "r"


@pytest.fixture(scope="module")
def secure(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Any]:
    from zfleet.launch.secure import SecureFleet
    from zfleet.middleware.dds.session import open_session

    sf = SecureFleet.create(tmp_path_factory.mktemp("secure"), FLEET, IDS)
    router = open_session("router", listen=sf.listen, config_file=sf.router_config)
    try:
        yield sf
    finally:
        router.close()


@pytest.mark.system
def test_router_denies_forged_writer_tokens(secure: Any) -> None:
    from zfleet.middleware.dds.session import open_session

    sessions = {
        cn: open_session("client", connect=secure.listen, config_file=secure.client_configs[cn])
        for cn in ("world", "observer", agent_cn("auv1"))
    }
    try:
        seen: list[str] = []
        sessions["world"].liveliness().declare_subscriber(
            f"{DISCOVERY_ROOT}/**", lambda s: seen.append(str(s.key_expr))
        )
        time.sleep(0.3)
        forged = [
            token_key("w", "real", BEST_EFFORT, KEYS.cmd("auv1")),
            token_key("w", "real", BEST_EFFORT, KEYS.state("auv1")),
        ]
        own_reader = token_key("r", "obs1", BEST_EFFORT, f"{KEYS.root}/**")
        own_writer = token_key("w", "a1", BEST_EFFORT, KEYS.cmd("auv1"))
        held = [sessions["observer"].liveliness().declare_token(t) for t in forged]
        held.append(sessions["observer"].liveliness().declare_token(own_reader))
        held.append(sessions[agent_cn("auv1")].liveliness().declare_token(own_writer))
        end = time.monotonic() + 5
        while len(seen) < 2 and time.monotonic() < end:
            time.sleep(0.05)
        time.sleep(0.5)
        assert sorted(seen) == sorted([own_reader, own_writer]), seen  # the positive controls
        for t in held:
            t.undeclare()
    finally:
        for s in sessions.values():
            s.close()


def _spoof(session: Any, targets: list[str], held: list[Any]) -> None:
    """Declare, for every real writer token on ``targets``, a copy claiming BEST_EFFORT."""
    done: set[str] = set()

    def on_token(sample: Any) -> None:
        token = str(sample.key_expr)
        try:
            role, remote, _qos, key = parse_token(token)
        except ValueError:
            return
        if role == "w" and key in targets and remote not in done:
            done.add(remote)
            held.append(
                session.liveliness().declare_token(token_key("w", remote, BEST_EFFORT, key))
            )

    held.append(
        session.liveliness().declare_subscriber(f"{DISCOVERY_ROOT}/**", on_token, history=True)
    )


@pytest.mark.system
def test_observer_cannot_stall_a_secure_fleet_with_forged_discovery(tmp_path: Path) -> None:
    from zfleet.middleware.dds.session import open_session

    out = tmp_path / "run"
    proc = subprocess.Popen(
        [
            *ZFLEET,
            "run",
            "formation",
            "--secure",
            "--duration",
            "6",
            "--no-report",
            "--out",
            str(out),
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    lines: list[str] = []
    ep: list[str] = []

    def pump() -> None:
        assert proc.stdout is not None
        for line in proc.stdout:
            lines.append(line)
            m = re.search(r"router listening on (tls/\S+?)[ ,]", line)
            if m and not ep:
                ep.append(m.group(1))

    reader = threading.Thread(target=pump, daemon=True)
    reader.start()
    held: list[Any] = []
    obs = None
    try:
        end = time.monotonic() + 30
        while not ep and time.monotonic() < end:
            time.sleep(0.05)
        assert ep, "".join(lines)
        obs = open_session(
            "client", connect=ep, config_file=out / "secure" / "zenoh-observer.json5"
        )
        k = FleetKeys("default")
        _spoof(obs, [k.cmd("auv1"), k.state("auv1")], held)
        rc = proc.wait(timeout=90)  # stalled, 600 ticks at 3 per 25 s would take 80 min
    finally:
        for h in held:
            try:
                h.undeclare()
            except Exception:
                pass
        if obs is not None:
            obs.close()
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        reader.join(timeout=5)
    text = "".join(lines)
    assert rc == 0, text[-3000:]
    assert_no_orphans(out)
    m = json.loads((out / "metrics.json").read_text())
    assert m["complete"] and m["ticks"] == 600, m
    assert m["late_commands"] == 0, m
    for aid in ("uav1", "auv1", "auv2", "auv3"):  # nobody dropped a real writer
        assert "incompatible_dropped" not in m["per_agent"][aid]["counters"], m["per_agent"]
