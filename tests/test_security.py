"""Access control + mutual TLS (``zfleet run --secure``), checked against zenoh 1.10 itself.

Separate zenoh sessions over TLS to a router with the generated ACL, each with its own
certificate (CN world / agent-<id> / observer), then a real ``zfleet run --secure``.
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

import msgspec
import pytest

from tests.conftest import ZFLEET, assert_no_orphans
from zfleet.middleware.fleet.acl import access_control, agent_cn, fleet_principals, may_put
from zfleet.middleware.fleet.faults import Fault
from zfleet.middleware.fleet.keys import FleetKeys
from zfleet.middleware.fleet.messages import ChaosRequest, Command, WorldStatus

pytestmark = [
    pytest.mark.skipif(shutil.which("openssl") is None, reason="openssl not installed"),
    pytest.mark.xdist_group("secure-fleet"),
]  # its module-scoped router
FLEET = "sec"
KEYS = FleetKeys(FLEET)
IDS = ["uav1", "auv1", "auv2"]


@pytest.mark.unit
def test_acl_model() -> None:
    ps = {p.name: p for p in fleet_principals(KEYS, IDS)}
    assert set(ps) == {"world", "observer", "operator", "bridge", *(agent_cn(i) for i in IDS)}
    # only the operator (zfleet chaos) may inject faults, and it may do nothing else
    assert [n for n, p in ps.items() if may_put(p, KEYS.chaos)] == ["operator"]
    assert not any(
        may_put(ps["operator"], k)
        for k in (KEYS.cmd("auv1"), KEYS.clock, KEYS.status, KEYS.state("auv1"))
    )
    auv1 = ps["agent-auv1"]
    assert may_put(auv1, KEYS.cmd("auv1")) and may_put(auv1, KEYS.shared("auv1"))
    assert may_put(auv1, KEYS.diag("auv1"))
    assert may_put(auv1, KEYS.cmd("auv1") + "/@adv/pub/abc/1/_/_")  # its advanced publisher
    for key in (KEYS.cmd("auv2"), KEYS.state("auv1"), KEYS.clock, KEYS.metrics, KEYS.status):
        assert not may_put(auv1, key), key
    world = ps["world"]
    for key in (KEYS.state("auv1"), KEYS.clock, KEYS.obstacles, KEYS.status, KEYS.metrics):
        assert may_put(world, key), key
    assert not may_put(world, KEYS.cmd("auv1"))
    assert not any(may_put(ps["observer"], k) for k in (KEYS.cmd("auv1"), KEYS.clock))
    acl = access_control(KEYS, list(ps.values()))
    assert acl["enabled"] and acl["default_permission"] == "deny"
    assert {s["cert_common_names"][0] for s in acl["subjects"]} == set(ps)
    with pytest.raises(ValueError, match="duplicate"):
        access_control(KEYS, [ps["world"], ps["world"]])


@pytest.fixture(scope="module")
def fleet(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[Any, Any]]:
    """Certificates + an in-process router with TLS and the fleet's ACL."""
    from zfleet.launch.secure import SecureFleet
    from zfleet.middleware.dds.session import open_session

    sf = SecureFleet.create(tmp_path_factory.mktemp("secure"), FLEET, IDS)
    router = open_session("router", listen=sf.listen, config_file=sf.router_config)
    try:
        yield sf, router
    finally:
        router.close()


def _client(sf: Any, cn: str) -> Any:
    from zfleet.middleware.dds.session import open_session

    return open_session("client", connect=sf.listen, config_file=sf.client_configs[cn])


def _collect(session: Any, key: str) -> list[bytes]:
    got: list[bytes] = []
    session.declare_subscriber(key, lambda s: got.append(bytes(s.payload.to_bytes())))
    return got


def _wait(pred: Any, timeout: float = 3.0) -> bool:
    end = time.monotonic() + timeout
    while not pred() and time.monotonic() < end:
        time.sleep(0.05)
    return bool(pred())


@pytest.mark.system
def test_observer_put_on_cmd_is_denied(fleet: tuple[Any, Any]) -> None:
    sf, _ = fleet
    world, auv1, obs = _client(sf, "world"), _client(sf, "agent-auv1"), _client(sf, "observer")
    try:
        got = _collect(world, KEYS.cmd("*"))
        seen_by_observer = _collect(obs, KEYS.cmd("*"))
        time.sleep(0.3)
        cmd = msgspec.msgpack.encode(Command(k=1, t=0.0, id="auv1", u=(1e6,) * 6))
        for _ in range(20):
            obs.put(KEYS.cmd("auv1"), cmd)
            obs.put(KEYS.status, msgspec.msgpack.encode(WorldStatus(state="done")))
        own = msgspec.msgpack.encode(Command(k=1, t=0.0, id="auv1", u=(0.0,) * 6))
        for _ in range(5):  # positive control: the owner's puts do arrive
            auv1.put(KEYS.cmd("auv1"), own)
        assert _wait(lambda: len(got) >= 5)
        time.sleep(0.3)
        assert got == [own] * 5, "the world saw an observer's command"
        # observers may read (their own puts loop back inside their session, never leave it)
        assert seen_by_observer.count(own) == 5
    finally:
        for s in (world, auv1, obs):
            s.close()


@pytest.mark.system
def test_any_reader_may_report_losses_to_a_writer(fleet: tuple[Any, Any]) -> None:
    """Loss reports (middleware/dds/lossreport.py) pass the router's ACL from a reader-only
    principal to the writer's session; a put beside them (the discovery root) does not."""
    from zfleet.middleware.dds.lossreport import loss_key

    sf, _ = fleet
    world, obs = _client(sf, "world"), _client(sf, "observer")
    try:
        key = loss_key(f"{world.info.zid()}.7")
        got = _collect(world, key)
        forged = _collect(world, "@zfqos/**")
        time.sleep(0.3)
        for i in range(5):
            obs.put(key, bytes([i]))
            obs.put(f"@zfqos/{KEYS.root}/cmd/auv1/w/x/y", b"forged")
        assert _wait(lambda: len(got) >= 5), f"loss reports from an observer: {len(got)} of 5"
        time.sleep(0.3)
        assert got == [bytes([i]) for i in range(5)]
        assert forged == [], "an observer's put on the discovery root passed the ACL"
    finally:
        for s in (world, obs):
            s.close()


@pytest.mark.system
def test_only_the_operator_may_put_a_chaos_request(fleet: tuple[Any, Any]) -> None:
    sf, _ = fleet
    world, obs, auv1, op = (_client(sf, n) for n in ("world", "observer", "agent-auv1", "operator"))
    try:
        got = _collect(world, KEYS.chaos)
        time.sleep(0.3)
        req = ChaosRequest(fault=Fault(kind="drop", links=("*->*",)), origin="chaos")
        for _ in range(10):
            obs.put(KEYS.chaos, msgspec.msgpack.encode(req))
            auv1.put(KEYS.chaos, msgspec.msgpack.encode(req))
        own = msgspec.msgpack.encode(msgspec.structs.replace(req, origin="operator"))
        op.put(KEYS.chaos, own)
        assert _wait(lambda: len(got) >= 1)
        time.sleep(0.3)
        assert got == [own], "a chaos request from someone other than the operator arrived"
    finally:
        for s in (world, obs, auv1, op):
            s.close()


@pytest.mark.system
def test_agent_cannot_publish_another_agents_command(fleet: tuple[Any, Any]) -> None:
    sf, _ = fleet
    world, auv1, auv2 = (_client(sf, n) for n in ("world", "agent-auv1", "agent-auv2"))
    try:
        got: list[tuple[str, bytes]] = []
        world.declare_subscriber(
            f"{KEYS.root}/**", lambda s: got.append((str(s.key_expr), s.payload.to_bytes()))
        )
        alive = world.liveliness().declare_subscriber(
            KEYS.alive("agent", "*"), lambda s: got.append((str(s.key_expr), b"token"))
        )
        time.sleep(0.3)
        for _ in range(20):
            auv2.put(KEYS.cmd("auv1"), b"forged")
            auv2.put(KEYS.shared("auv1"), b"forged")
            auv2.put(KEYS.state("auv2"), b"forged")  # only the world publishes states
            auv2.put(KEYS.clock, b"forged")
        token = auv2.liveliness().declare_token(KEYS.alive("agent", "auv1"))
        auv2.put(KEYS.cmd("auv2"), b"own")
        auv1.put(KEYS.cmd("auv1"), b"own1")
        assert _wait(lambda: len(got) >= 2)
        time.sleep(0.3)
        assert sorted(got) == [(KEYS.cmd("auv1"), b"own1"), (KEYS.cmd("auv2"), b"own")], got
        token.undeclare()
        alive.undeclare()
    finally:
        for s in (world, auv1, auv2):
            s.close()


def _refused(**kwargs: Any) -> bool:
    from zfleet.middleware.dds.session import open_session

    try:
        s = open_session("client", **kwargs)
    except Exception:  # zenoh.ZError: no transport could be opened
        return True
    s.close()
    return False


def _no_valid_cert_cannot_join(sf: Any, listen: list[str], tmp: Path) -> None:
    from zfleet.launch.secure import issue, make_ca

    ca = sf.folder / "ca.pem"
    base = {"connect/timeout_ms": 1500}
    # 1. TLS with the right CA but no client certificate
    assert _refused(
        connect=listen, overrides={**base, "transport/link/tls/root_ca_certificate": str(ca)}
    )
    # 2. a certificate that says CN=world, signed by another CA
    rogue = make_ca(tmp / "rogue", "rogue CA")
    cert, key = issue(tmp / "rogue", "world", "world", rogue)
    assert _refused(
        connect=listen,
        overrides={
            **base,
            "transport/link/tls/root_ca_certificate": str(ca),
            "transport/link/tls/connect_certificate": str(cert),
            "transport/link/tls/connect_private_key": str(key),
            "transport/link/tls/enable_mtls": True,
        },
    )
    # 3. plain TCP to the TLS port
    assert _refused(connect=[listen[0].replace("tls/", "tcp/")], overrides=base)


@pytest.mark.system
def test_process_without_valid_certificate_cannot_join(
    fleet: tuple[Any, Any], tmp_path: Path
) -> None:
    sf, _ = fleet
    _no_valid_cert_cannot_join(sf, sf.listen, tmp_path)


def _hostile_puts(*sessions: Any) -> int:
    """Puts that the fleet would act on without --secure; returns how many were sent."""
    wild = Command(k=2**40, t=0.0, id="auv1", u=(1e8,) * 6)  # would be accepted
    wrong = Command(k=0, t=0.0, id="auv1", u=(0.0,) * 13)  # would be `rejected`
    done = WorldStatus(state="done")  # would stop agents
    sent = 0
    for _ in range(200):
        for s in sessions:
            s.put("zfleet/default/cmd/auv1", msgspec.msgpack.encode(wild))
            s.put("zfleet/default/cmd/auv1", msgspec.msgpack.encode(wrong))
            s.put("zfleet/default/world/status", msgspec.msgpack.encode(done))
            s.put("zfleet/default/diag/auv1", b"garbage")  # would be a decode error
            sent += 4
        time.sleep(0.005)
    return sent


@pytest.mark.system
def test_secure_run_denies_hostile_puts(tmp_path: Path) -> None:
    """A real ``zfleet run --secure``: hostile observer / agent puts never reach the world, and
    only ``zfleet chaos`` with the operator's identity injects a fault."""
    from zfleet.launch.secure import SecureFleet
    from zfleet.middleware.dds.session import open_session

    out = tmp_path / "run"
    proc = subprocess.Popen(
        [
            *ZFLEET,
            "run",
            "formation",
            "--secure",
            "--duration",
            "30",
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
    sessions: list[Any] = []
    sent = 0
    try:
        assert _wait(lambda: bool(ep), 30), "".join(lines)
        folder = out / "secure"
        configs = {p.stem.removeprefix("zenoh-"): p for p in folder.glob("zenoh-*.json5")}
        assert {"router", "world", "observer", "operator", "agent-auv1"} <= set(configs)
        sf = SecureFleet(folder, ep, configs["router"], configs)
        obs = open_session("client", connect=ep, config_file=configs["observer"])
        auv2 = open_session("client", connect=ep, config_file=configs["agent-auv2"])
        sessions += [obs, auv2]
        ticks: list[int] = []
        obs.declare_subscriber("zfleet/default/world/clock", lambda s: ticks.append(1))
        assert _wait(lambda: len(ticks) > 50, 40), "the secure fleet never ticked"
        # the operator's identity lets `zfleet chaos` in; an observer's `zfleet chaos` is sent
        # but denied at the router, so only the first fault (on auv2's links) takes effect
        chaos = [
            [
                *ZFLEET,
                "chaos",
                "drop",
                f"uav1->{dst}",
                "--for",
                "2",
                "--connect",
                ep[0],
                "--zenoh-config",
                str(configs[cfg]),
            ]
            for dst, cfg in (("auv2", "operator"), ("auv3", "observer"))
        ]
        injectors = [
            subprocess.Popen(c, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
            for c in chaos
        ]
        sent += _hostile_puts(obs, auv2)
        # the world answers the operator's request; the observer's never reaches it, so its
        # `zfleet chaos` gets no reply: exit 1 (launch/chaos.py)
        for inj, code in zip(injectors, (0, 1), strict=True):
            out_text = inj.communicate(timeout=60)[0]
            assert inj.returncode == code, out_text
        _no_valid_cert_cannot_join(sf, ep, tmp_path)
        rc = proc.wait(timeout=90)
    finally:
        for s in sessions:
            s.close()
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        reader.join(timeout=5)
    text = "".join(lines)
    assert rc == 0, text[-3000:]
    assert_no_orphans(out)
    m = json.loads((out / "metrics.json").read_text())
    evidence = {
        "hostile_puts": sent,
        "rejected": m["rejected"],
        "decode_errors": m["decode_errors"],
        "ticks": m["ticks"],
        "auv1_commands": m["per_agent"]["auv1"].get("commands"),
        "formation_rms_m": m["formation_rms_m"],
        "collisions": m["collisions"],
    }
    (tmp_path / "evidence.json").write_text(json.dumps(evidence, indent=1))
    assert m["complete"] and m["ticks"] == 3000, evidence
    assert m["rejected"] == 0 and m["decode_errors"] == 0, evidence  # never reached the world
    dropped = {a: m["per_agent"][a]["counters"].get("fault_dropped", 0) for a in ("auv2", "auv3")}
    assert dropped["auv2"] > 0 and dropped["auv3"] == 0, dropped  # the operator's fault only
    assert m["late_commands"] == 0, evidence
    assert m["formation_rms_m"] < 0.3 and m["collisions"] == 0, evidence
