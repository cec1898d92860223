"""Runtime ChaosRequests pass the scenario's gate: a live world refuses a bad one (NaN delay)
with a reply naming field and value, keeps running, and `zfleet chaos` exits 2 on one line."""

from __future__ import annotations

import json
import math
import subprocess
import time

import msgspec
import pytest

from zfleet.launch.chaos import ReplyWaiter, gate
from zfleet.launch.errors import UsageError
from zfleet.middleware.dds.pubsub import Node
from zfleet.middleware.dds.session import open_session
from zfleet.middleware.fleet.faults import Fault
from zfleet.middleware.fleet.keys import FleetKeys
from zfleet.middleware.fleet.messages import ChaosEnvelope, ChaosRequest, gate_chaos

from .conftest import ZFLEET, assert_no_orphans
from .live_run import LiveRun

FAST = [
    "--controller",
    "baseline",
    "--set",
    "models.uav=point",
    "--set",
    "models.auv=point",
    "--set",
    "clock.dt=0.02",
    "--set",
    "clock.physics_dt=0.01",
]


@pytest.mark.unit
@pytest.mark.parametrize(
    "fault,field,value",
    [
        ({"kind": "delay", "links": ["a->b"], "delay": math.nan}, "fault.delay", "nan"),
        ({"kind": "delay", "links": ["a->b"], "delay": math.inf}, "fault.delay", "inf"),
        ({"kind": "drop", "links": ["a->b"], "jitter": -1.0}, "fault.jitter", "-1.0"),
        ({"kind": "freeze", "agents": ["auv1"], "duration": 1e308}, "fault.duration", "1e+308"),
        ({"kind": "crash", "agents": ["a" * 10_000]}, "fault.agents[0]", "10000 characters"),
        ({"kind": "drop", "links": ["a->b"], "start": math.nan}, "fault.start", "nan"),
        ({"kind": "drop"}, "fault.links", "src->dst"),
    ],
)
def test_gate_names_field_and_value(fault, field, value) -> None:
    env = ChaosEnvelope(fault=msgspec.Raw(msgspec.msgpack.encode(fault)))
    req, problem = gate_chaos(env)
    assert req is None and problem.startswith(field) and value in problem, problem
    assert "\n" not in problem
    # every other process decodes the same request strictly and refuses it too
    whole = msgspec.msgpack.encode({"fault": fault, "origin": "t"})
    with pytest.raises(msgspec.ValidationError):
        msgspec.msgpack.decode(whole, type=ChaosRequest)


@pytest.mark.unit
def test_gate_accepts_what_decodes() -> None:
    req = gate(Fault(kind="drop", links=("auv1->auv2",), rate=0.5, start=3.0, duration=2.0))
    assert req.fault.rate == 0.5
    with pytest.raises(UsageError, match="delay.*nan"):
        gate(Fault(kind="delay", links=("a->b",), delay=math.nan))


def _one_line(stderr: str) -> str:
    lines = [x for x in stderr.splitlines() if x.strip()]
    assert len(lines) == 1 and "Traceback" not in stderr, stderr
    return lines[0]


@pytest.mark.system
def test_live_world_refuses_a_nan_delay_and_runs_on(tmp_path) -> None:
    out = tmp_path / "run"
    with LiveRun(["formation", "--mode", "realtime", "--duration", "12", *FAST], out) as run:
        node = None
        try:
            ep = run.running(timeout=90)
            # a hand-made request that skips the CLI's own check, straight onto the chaos key
            node = Node(open_session("client", connect=[ep]), "hostile")
            keys = FleetKeys("default")
            replies = ReplyWaiter(node, keys, "nan1")
            time.sleep(0.5)
            bad = {
                "v": 1,
                "origin": "hostile",
                "request_id": "nan1",
                "fault": {"kind": "delay", "links": ["auv1->auv2"], "delay": math.nan},
            }
            node.session.put(keys.chaos, msgspec.msgpack.encode(bad))
            reply = replies.wait(10.0)
            assert reply is not None, run.text[-2000:]
            assert not reply.accepted and reply.problem.startswith("fault.delay"), reply
            assert "nan" in reply.problem, reply
            # the CLI: a NaN delay and a 1e308 s freeze are refused on one line, exit 2
            for args, says in (
                (["delay", "auv1->auv2", "--delay", "nan"], "nan"),
                (["freeze", "auv3", "--for", "1e308"], "1e+308"),
            ):
                r = subprocess.run(
                    [*ZFLEET, "chaos", *args, "--connect", ep],
                    capture_output=True,
                    text=True,
                    timeout=60,
                )
                assert r.returncode == 2, r.stdout + r.stderr
                line = _one_line(r.stderr)
                assert says in line and ("delay" in line or "duration" in line), line
            # a good one is accepted by the same world, which is still running
            r = subprocess.run(
                [
                    *ZFLEET,
                    "chaos",
                    "drop",
                    "auv1->auv2",
                    "--rate",
                    "0.5",
                    "--for",
                    "2",
                    "--connect",
                    ep,
                ],
                capture_output=True,
                text=True,
                timeout=60,
            )
            assert r.returncode == 0 and "accepted by the world" in r.stdout, r.stdout + r.stderr
            code = run.wait(timeout=120)
        finally:
            if node is not None:
                node.close()
    assert code == 0, run.text[-3000:]
    m = json.loads((out / "metrics.json").read_text())
    assert m["complete"] is True and math.isfinite(m["formation_rms_m"]), m
    assert [f["kind"] for f in m["faults"]["injected"]] == ["drop"], m["faults"]
    # counted, not lost: the world and each of the 4 agents refused the NaN request
    assert m["decode_errors"] >= 5, m["decode_errors"]
    assert_no_orphans(out)
