"""Fuzz a live fleet: >= 10,000 malformed / invalid payloads at every fleet key during a run.

A raw zenoh client (no zfleet Node: a hostile process does not use our library) joins the
router of ``zfleet run formation`` and, while the world is ticking, throws garbage bytes,
truncated msgpack, wrong field types, NaN / inf, huge and oversized arrays, bad ids, ticks out
of range and well-formed commands that name the wrong vehicle at state/*, cmd/*, shared/*,
world/*, diag/*, metrics and control/chaos. Only *invalid* payloads are sent: a well-formed,
correctly addressed message (e.g. a Command for auv1 from auv1's key) can legitimately move a
vehicle, and keeping it out is the router ACL's job (tests/test_security.py, docs/SECURITY.md).

Accounting (docs/SECURITY.md): every invalid payload is counted once per subscriber whose
counters reach metrics.json (the world's own, plus each agent's via its final AgentDiag):
``state/<id>`` 1 (agent <id>), ``cmd/*`` and ``diag/*`` 1 (world), ``shared/<id>`` one per agent
that has <id> as neighbour, ``world/obstacles`` and ``world/status`` one per agent,
``control/chaos`` world + every agent. Keys nobody in the run subscribes to (world/clock is
read only by the launcher, world/scenario and metrics only by observers, ids not in the
scenario on state/ and shared/) are ignored by design, as is one valid-but-harmless case
(a well-formed diag naming another agent: the world drops it uncounted): they count 0. Shared
states and commands whose id is not the key's are counted as ``rejected`` (by every listening
agent, by the world).
The assertion: decode_errors + rejected in metrics.json == the expected count.
"""

from __future__ import annotations

import json
import random
import re
import subprocess
import sys
import threading
import time
from collections import Counter
from collections.abc import Callable
from pathlib import Path
from typing import Any

import msgspec
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from tests.conftest import ZFLEET, assert_no_orphans
from zfleet.middleware.dds.limits import MAX_PAYLOAD_BYTES
from zfleet.middleware.fleet.messages import (
    TRACKING_MAX_S,
    AgentDiag,
    ClockTick,
    Command,
    MetricsSample,
    Obstacles,
    ScenarioSummary,
    SharedState,
    VehicleState,
    WorldStatus,
)

FLEET = "default"
ROOT = f"zfleet/{FLEET}"
N_PAYLOADS = 12_000
ENC = msgspec.msgpack.Encoder()

# ---- in-process property: decoders raise only what the subscriber catches ------------------
TYPES = [
    ClockTick,
    VehicleState,
    SharedState,
    Command,
    Obstacles,
    WorldStatus,
    ScenarioSummary,
    MetricsSample,
    AgentDiag,
]
CAUGHT = (msgspec.DecodeError, msgspec.ValidationError, ValueError, TypeError)


@pytest.mark.unit
@settings(max_examples=300, deadline=None)
@given(
    data=st.one_of(
        st.binary(max_size=256),
        st.recursive(
            st.none()
            | st.booleans()
            | st.floats()
            | st.integers(-(2**63), 2**64 - 1)
            | st.text(max_size=8),
            lambda c: st.lists(c, max_size=4) | st.dictionaries(st.text(max_size=4), c, max_size=4),
            max_leaves=12,
        ).map(ENC.encode),
    ),
    typ=st.sampled_from(TYPES),
)
def test_decoders_only_raise_caught_errors(data: bytes, typ: type) -> None:
    try:
        msgspec.msgpack.decode(data, type=typ)
    except CAUGHT:
        pass


# ---- payload plan ----------------------------------------------------------------------------
def _templates(ids: list[str]) -> dict[str, Any]:
    """A valid message (as builtins) for each key family."""
    v3 = (1.0, 2.0, 3.0)
    return {
        "state": msgspec.to_builtins(
            VehicleState(k=5, t=0.5, id=ids[0], kind="auv", position=v3, velocity=v3, x=(0.0,) * 12)
        ),
        "cmd": msgspec.to_builtins(Command(k=5, t=0.5, id=ids[0], u=(0.0,) * 6)),
        "shared": msgspec.to_builtins(SharedState(k=5, t=0.5, id=ids[0], position=v3, velocity=v3)),
        "diag": msgspec.to_builtins(AgentDiag(k=5, t=0.5, id=ids[0], counters={"x": 1})),
        "clock": msgspec.to_builtins(ClockTick(k=5, t=0.5, dt=0.01)),
        "obstacles": msgspec.to_builtins(Obstacles(obstacles=()))
        | {"obstacles": [{"shape": "cylinder", "center": list(v3), "radius": 1.0}]},
        "status": msgspec.to_builtins(WorldStatus(state="running")),
        "scenario": msgspec.to_builtins(
            ScenarioSummary(name="x", task="formation", vehicles=(("a", "auv", "follower"),))
        ),
        "metrics": msgspec.to_builtins(
            MetricsSample(
                k=1,
                t=0.1,
                formation_error_m=0.0,
                containment_error_m=0.0,
                min_separation_m=1.0,
                min_clearance_m=1.0,
            )
        ),
        "chaos": {"fault": {"kind": "drop"}, "origin": "chaos"},
    }


# fields whose bounds make NaN / inf / 1e300 invalid (plain floats of MetricsSample /
# WorldStatus accept NaN: nobody in a run subscribes to metrics, and status gets other cases)
FINITE_PATHS = {
    "state": ["t", ("position", 0), ("velocity", 2), ("x", 3)],
    "cmd": ["t", ("u", 0)],
    "shared": ["t", ("position", 1)],
    "diag": ["t"],
    "clock": ["t", "dt"],
}
HAS_ID = {"state", "cmd", "shared", "diag"}
HAS_TICK = {"state", "cmd", "shared", "diag", "clock"}
BAD_IDS = ["", "a" * 65, "../etc", "auv1/x", "auv 1", "é", 7, None]


def _wrong_type(value: Any) -> Any:
    return 5 if isinstance(value, str) else "not-a-" + type(value).__name__


def _set(doc: dict[str, Any], path: str | tuple[str, int], value: Any) -> None:
    if isinstance(path, tuple):
        seq = list(doc[path[0]])
        seq[path[1]] = value
        doc[path[0]] = seq
    else:
        doc[path] = value


def _invalid(rng: random.Random, family: str, tpl: dict[str, Any]) -> tuple[str, bytes]:
    """One malformed / invalid payload for a key family: (case name, bytes)."""
    cases: list[str] = ["garbage", "truncated", "wrong_type", "not_a_map", "huge_array"]
    if family in FINITE_PATHS:
        cases.append("nonfinite")
    if family in HAS_ID:
        cases.append("bad_id")
    if family in HAS_TICK:
        cases.append("tick_out_of_range")
    case = rng.choice(cases)
    doc = json.loads(json.dumps(tpl))  # deep copy
    if case == "garbage":
        return case, rng.randbytes(rng.randint(0, 300))
    if case == "truncated":
        full = ENC.encode(doc)
        return case, full[: rng.randint(0, len(full) - 1)]
    if case == "wrong_type":
        field = rng.choice(sorted(doc))
        doc[field] = _wrong_type(doc[field])
        return case, ENC.encode(doc)
    if case == "not_a_map":
        return case, ENC.encode(rng.choice([[1, 2, 3], "text", 3.5, None, True, b"\x00" * 9]))
    if case == "huge_array":
        size = rng.choice([2_000, 20_000])  # every cap but tracking_ms's is <= 1024
        if family == "cmd":
            doc["u"] = [0.0] * size
        elif family == "state":
            doc["x"] = [0.0] * size
        elif family == "obstacles":
            doc["obstacles"] = doc["obstacles"] * size
        else:
            field = rng.choice(sorted(doc))
            # AgentDiag.tracking_ms (one float per second of the run) is capped at a day
            doc[field] = [0] * (TRACKING_MAX_S + 1 if field == "tracking_ms" else size)
        return case, ENC.encode(doc)
    if case == "nonfinite":
        _set(
            doc,
            rng.choice(FINITE_PATHS[family]),
            rng.choice([float("nan"), float("inf"), -float("inf"), 1e300]),
        )
        return case, ENC.encode(doc)
    if case == "bad_id":
        doc["id"] = rng.choice(BAD_IDS)
        return case, ENC.encode(doc)
    doc["k"] = rng.choice([-2, -(10**6), 2**53 + 1, 2**62])  # tick_out_of_range
    return case, ENC.encode(doc)


def plan(
    rng: random.Random, ids: list[str], neighbours: dict[str, tuple[str, ...]], n: int
) -> list[tuple[str, bytes, int, str]]:
    """``n`` payloads as (key, payload, expected count in metrics.json, case)."""
    tpl = _templates(ids)
    n_agents = len(ids)
    listeners = {i: sum(i in nb for nb in neighbours.values()) for i in ids}
    targets: list[tuple[str, str, int]] = []  # (key, family, subscribers that count)
    for i in [*ids, "ghost"]:
        targets += [
            (f"{ROOT}/state/{i}", "state", 1 if i in ids else 0),
            (f"{ROOT}/cmd/{i}", "cmd", 1),
            (f"{ROOT}/shared/{i}", "shared", listeners.get(i, 0)),
            (f"{ROOT}/diag/{i}", "diag", 1),
        ]
    targets += [
        (f"{ROOT}/world/clock", "clock", 0),
        (f"{ROOT}/world/obstacles", "obstacles", n_agents),
        (f"{ROOT}/world/status", "status", n_agents),
        (f"{ROOT}/world/scenario", "scenario", 0),
        (f"{ROOT}/metrics", "metrics", 0),
        (f"{ROOT}/control/chaos", "chaos", 1 + n_agents),
    ]
    out: list[tuple[str, bytes, int, str]] = []
    for j in range(n):
        key, family, subs = rng.choice(targets)
        r = rng.random()
        if family == "cmd" and r < 0.15:  # well-formed, but names the wrong vehicle: rejected
            vid = key.rsplit("/", 1)[-1]
            other = rng.choice([x for x in [*ids, "ghost"] if x != vid])
            u = (0.0,) * rng.choice([4, 6, 13])
            out.append(
                (
                    key,
                    ENC.encode(Command(k=rng.randint(0, 10**9), t=0.0, id=other, u=u)),
                    1,
                    "mismatched_id",
                )
            )
        elif family == "cmd" and r < 0.2 and key.rsplit("/", 1)[-1] in ids:
            vid = key.rsplit("/", 1)[-1]  # right id, wrong input length: rejected
            out.append(
                (key, ENC.encode(Command(k=0, t=0.0, id=vid, u=(0.0,) * 13)), 1, "wrong_dims")
            )
        elif family == "diag" and r < 0.05:  # ignored by design: diag naming another agent
            out.append((key, ENC.encode(AgentDiag(k=0, t=0.0, id="ghost2")), 0, "ignored"))
        elif family == "shared" and r < 0.1:  # id not the key's: every listener rejects it
            other = rng.choice([x for x in [*ids, "ghost2"] if x != key.rsplit("/", 1)[-1]])
            out.append(
                (
                    key,
                    ENC.encode(
                        SharedState(k=0, t=0.0, id=other, position=(0.0,) * 3, velocity=(0.0,) * 3)
                    ),
                    subs,
                    "mismatched_id",
                )
            )
        elif j % 1000 == 0:  # over the size cap: dropped undecoded, counted as a decode error
            out.append((key, b"\x91" + rng.randbytes(MAX_PAYLOAD_BYTES + 16), subs, "oversize"))
        else:
            case, payload = _invalid(rng, family, tpl[family])
            out.append((key, payload, subs, case))
    return out


@pytest.mark.unit
def test_plan_is_all_invalid() -> None:
    """Every planned payload with a non-zero count fails to decode or is a rejected command."""
    decoders = {
        "state": VehicleState,
        "cmd": Command,
        "shared": SharedState,
        "diag": AgentDiag,
        "clock": ClockTick,
        "obstacles": Obstacles,
        "status": WorldStatus,
    }
    payloads = plan(random.Random(7), ["uav1", "auv1"], {"uav1": (), "auv1": ("uav1",)}, 3000)
    for key, data, expected, case in payloads:
        family = key.split("/")[2] if "/world/" not in key else key.rsplit("/", 1)[-1]
        typ = decoders.get(family)
        if typ is None or case in ("mismatched_id", "wrong_dims", "ignored"):
            continue
        if len(data) > MAX_PAYLOAD_BYTES:
            continue
        with pytest.raises(CAUGHT):
            msgspec.msgpack.decode(data, type=typ)
        assert expected >= 0


# ---- the live run ----------------------------------------------------------------------------
def _reader(proc: subprocess.Popen[str], lines: list[str], found: Callable[[str], None]) -> None:
    assert proc.stdout is not None
    for line in proc.stdout:
        lines.append(line)
        found(line)


@pytest.mark.system
@pytest.mark.timeout(120)
def test_fuzz_live_fleet(tmp_path: Path) -> None:
    import zenoh

    from zfleet.launch.scenario import agent_spec, load
    from zfleet.middleware.dds.session import open_session

    sc = load("formation", ["duration=10"])
    ids = [v.id for v in sc.vehicles]
    neighbours = {i: tuple(agent_spec(sc, i).neighbours) for i in ids}
    payloads = plan(random.Random(20240610), ids, neighbours, N_PAYLOADS)
    out = tmp_path / "run"
    # about hostile payloads, not the law: the PD baseline (far cheaper per step than L1)
    proc = subprocess.Popen(
        [
            *ZFLEET,
            "run",
            "formation",
            "--duration",
            "10",
            "--no-report",
            "--controller",
            "baseline",
            "--out",
            str(out),
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    lines: list[str] = []
    endpoint: list[str] = []
    got_ep = threading.Event()

    def found(line: str) -> None:
        m = re.search(r"router listening on (tcp/\S+?)[ ,]", line)
        if m and not endpoint:
            endpoint.append(m.group(1))
            got_ep.set()

    pump = threading.Thread(target=_reader, args=(proc, lines, found), daemon=True)
    pump.start()
    session = None
    sent = Counter()
    expected = 0
    try:
        assert got_ep.wait(30), "".join(lines[-20:])
        session = open_session("client", connect=endpoint)
        tick = [-1]

        def on_clock(sample: Any) -> None:  # our own garbage arrives here too
            try:
                tick[0] = max(
                    tick[0], msgspec.msgpack.decode(sample.payload.to_bytes(), type=ClockTick).k
                )
            except CAUGHT:
                pass

        clock_sub = session.declare_subscriber(f"{ROOT}/world/clock", on_clock)
        deadline = time.monotonic() + 60
        while tick[0] < 0 and time.monotonic() < deadline:
            time.sleep(0.02)
        assert tick[0] >= 0, "the world never started ticking"
        t0 = time.monotonic()
        batch = 150
        for j in range(0, len(payloads), batch):
            if tick[0] >= 900:  # leave the last second alone: final diags must count all
                break
            for key, data, exp, case in payloads[j : j + batch]:
                att = random.randbytes(8) if len(data) % 10 == 0 else None
                session.put(
                    key, data, attachment=att, congestion_control=zenoh.CongestionControl.BLOCK
                )
                sent[case] += 1
                expected += exp
            # spread the payloads over ticks 0..850 whatever the world's speed (lock-step runs
            # 1-4x real time depending on the machine): never ahead of the world
            want = (j + batch) * 850 // len(payloads)
            while tick[0] < want and time.monotonic() < t0 + 60:
                time.sleep(0.002)
        fuzz_ticks = tick[0]
        clock_sub.undeclare()
        rc = proc.wait(timeout=90)
    finally:
        if session is not None:
            session.close()
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        pump.join(timeout=5)
    text = "".join(lines)
    total = sum(sent.values())
    assert rc == 0, text[-3000:]
    assert "Traceback" not in text, text[-3000:]
    assert_no_orphans(out)
    m = json.loads((out / "metrics.json").read_text())
    counted = m["decode_errors"] + m["rejected"]
    summary = {
        "sent": total,
        "by_case": dict(sent),
        "expected_counted": expected,
        "decode_errors": m["decode_errors"],
        "rejected": m["rejected"],
        "formation_rms_m": m["formation_rms_m"],
        "collisions": m["collisions"],
        "ticks": m["ticks"],
        "fuzzing_until_tick": fuzz_ticks,
        "per_agent": {a: r.get("counters", {}) for a, r in m["per_agent"].items()},
    }
    print(json.dumps(summary, indent=1))
    (tmp_path / "fuzz-summary.json").write_text(json.dumps(summary, indent=1))
    sys.stdout.flush()
    assert total >= 10_000, summary
    assert m["complete"] is True and m["ticks"] == 1000, summary
    assert counted == expected, summary
    assert m["formation_rms_m"] < 0.3, summary
    assert m["collisions"] == 0, summary
