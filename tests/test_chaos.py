"""Chaos end to end: scheduled faults are reproducible, crashes are survived and restarted,
leaders lost are re-targeted, and `zfleet chaos` reaches a running fleet."""

import json
import subprocess

import numpy as np
import pytest

from .conftest import ZFLEET, assert_no_orphans, run_zfleet
from .live_run import LiveRun

pytestmark = pytest.mark.system

POINT = ["--set", "models.uav=point", "--set", "models.auv=point"]


def _scenario(tmp_path, base, body):
    f = tmp_path / "s.toml"
    f.write_text(f'extends = "{base}"\nname = "chaos-test"\n' + body)
    return str(f)


def test_lockstep_with_drops_and_delays_is_reproducible(tmp_path):
    sc = _scenario(
        tmp_path,
        "formation",
        """
[[faults]]
kind = "drop"
links = ["uav1->auv*", "auv1->*"]
rate = 0.4
start = 1.0
duration = 2.0

[[faults]]
kind = "delay"
links = ["auv2->world"]
delay = 0.05
jitter = 0.03
start = 0.5
duration = 2.0
""",
    )
    runs = []
    for i in range(2):
        out = tmp_path / f"r{i}"
        r = run_zfleet(
            ["run", sc, "--duration", "4", "--out", str(out), "--no-report", *POINT], timeout=240
        )
        assert r.returncode == 0, r.stdout[-3000:]
        runs.append(
            (np.load(out / "trajectories.npz"), json.loads((out / "metrics.json").read_text()))
        )
    (a, ma), (b, mb) = runs
    assert np.array_equal(a["position"], b["position"])
    assert ma["faults"]["dropped_messages"] > 50
    assert ma["faults"]["dropped_messages"] == mb["faults"]["dropped_messages"]
    assert ma["faults"]["held_commands"] > 0  # the delayed auv2 -> world link
    assert [f["kind"] for f in ma["faults"]["injected"]] == ["drop", "delay"]
    assert ma["late_commands"] == 0 and ma["collisions"] == 0


def test_crashed_agent_is_restarted_and_recovers(tmp_path):
    sc = _scenario(
        tmp_path,
        "formation",
        """
[supervision]
restart = "on-failure"
max_restarts = 2
backoff = 0.5
uncontrolled = "zero"

[[faults]]
kind = "crash"
agents = ["auv2"]
start = 3.0
""",
    )
    out = tmp_path / "run"
    # realtime: the fleet goes on at wall-clock pace while auv2 restarts (a few seconds)
    r = run_zfleet(
        [
            "run",
            sc,
            "--duration",
            "30",
            "--mode",
            "realtime",
            "--set",
            "clock.dt=0.02",
            "--out",
            str(out),
            "--no-report",
            *POINT,
        ],
        timeout=300,
    )
    assert r.returncode == 0, r.stdout[-4000:]
    assert "fault: crash auv2" in r.stderr and "restart 1/2" in r.stderr
    assert_no_orphans(out)
    m = json.loads((out / "metrics.json").read_text())
    assert m["faults"]["restarts"] == {"auv2": 1}
    assert m["faults"]["downtime_s"]["auv2"] > 0.4
    assert m["per_agent"]["auv2"]["uncontrolled_ticks"] > 0
    assert m["collisions"] == 0
    row = m["per_agent"]["auv2"]
    assert row["commands"] > 3.0 / 0.02 + 100  # commands again after its restart
    assert r.stdout.count("auv2: auv follower") == 2  # started twice
    tr = np.load(out / "trajectories.npz")
    err = tr["follower_error"][:, 1]  # auv2's error: it drifted while down, then closes in
    worst = int(np.argmax(err))
    assert err[-1] < 0.5 * err[worst] and worst < len(err) - 100


def test_lost_leader_is_retargeted_without_collision(tmp_path):
    sc = _scenario(
        tmp_path,
        "containment",
        """
[supervision]
uncontrolled = "hover"

[[faults]]
kind = "crash"
agents = ["uav1"]
start = 4.0
""",
    )
    out = tmp_path / "run"
    r = run_zfleet(
        ["run", sc, "--duration", "15", "--out", str(out), "--no-report", *POINT], timeout=300
    )
    assert r.returncode == 1  # a crash nobody restarted is a failure ...
    assert "uav1 (exit -9)" in r.stderr
    assert "leader uav1 unavailable: re-targeting" in r.stdout
    m = json.loads((out / "metrics.json").read_text())
    assert m["complete"] is True and m["collisions"] == 0  # ... that the fleet survived
    assert_no_orphans(out)


def test_chaos_cli_against_a_running_fleet(tmp_path):
    out = tmp_path / "run"
    args = ["formation", "--mode", "realtime", "--duration", "15", "--set", "clock.dt=0.02"]
    with LiveRun([*args, *POINT], out) as run:
        ep = run.running()
        r = subprocess.run(
            [
                *ZFLEET,
                "chaos",
                "drop",
                "auv1->auv2",
                "--rate",
                "0.5",
                "--for",
                "3",
                "--connect",
                ep,
            ],
            capture_output=True,
            text=True,
            timeout=60,
        )
        assert r.returncode == 0, r.stdout + r.stderr
        assert "drop auv1->auv2" in r.stdout
        r = subprocess.run(
            [*ZFLEET, "chaos", "freeze", "auv3", "--for", "1", "--connect", ep],
            capture_output=True,
            text=True,
            timeout=60,
        )
        assert r.returncode == 0, r.stdout + r.stderr
        code = run.wait(timeout=180)
        assert code == 0, run.text[-3000:]
    m = json.loads((out / "metrics.json").read_text())
    assert any(f["kind"] == "drop" for f in m["faults"]["injected"])
    assert m["per_agent"]["auv2"]["counters"].get("fault_dropped", 0) > 0
    assert [f["target"] for f in m["faults"]["process_faults"]] == ["auv3"]
    assert_no_orphans(out)
    bad = subprocess.run(
        [*ZFLEET, "chaos", "drop", "nolink"], capture_output=True, text=True, timeout=60
    )
    assert bad.returncode == 2 and "links" in bad.stderr


def test_chaos_cli_errors_are_one_line_with_meaningful_exit_codes(tmp_path) -> None:
    """No router there: exit 1 and one line; a config file that is not JSON5: exit 2 naming
    the file. Neither prints a traceback."""
    import os

    from zfleet.middleware.dds.session import free_port

    env = dict(os.environ, ZFLEET_ZENOH_OVERRIDES='{"connect/timeout_ms": 1000}')
    ep = f"tcp/127.0.0.1:{free_port()}"
    bad = tmp_path / "bad.json5"
    bad.write_text("{ not json5")
    for extra, code, says in (
        ([], 1, f"cannot reach a zenoh router at {ep}"),
        (["--zenoh-config", str(bad)], 2, str(bad)),
    ):
        ran = subprocess.run(
            [*ZFLEET, "chaos", "drop", "a->b", "--connect", ep, *extra],
            capture_output=True,
            text=True,
            timeout=60,
            env=env,
        )
        assert ran.returncode == code, ran.stderr
        assert says in ran.stderr and "Traceback" not in ran.stderr, ran.stderr


# metrics of the wall clock, not of the run: the only ones two identical runs may differ in
WALL_CLOCK = {"wall_time_s", "realtime_factor", "ticks_per_s"}


def _same(a, b, path=""):
    """Every value of metrics.json equal (NaN == NaN), wall-clock keys and the liveliness
    event counters of the processes' diagnostics aside; returns the paths that differ."""
    if isinstance(a, dict) and isinstance(b, dict):
        out = []
        for k in sorted(set(a) | set(b)):
            if k in WALL_CLOCK or k == "liveliness_changed":
                continue
            out += _same(a.get(k), b.get(k), f"{path}.{k}")
        return out
    if isinstance(a, list) and isinstance(b, list) and len(a) == len(b):
        pairs = enumerate(zip(a, b, strict=True))
        return [d for i, (x, y) in pairs for d in _same(x, y, f"{path}[{i}]")]
    if isinstance(a, float) and isinstance(b, float):
        return [] if np.array_equal(a, b, equal_nan=True) else [path]
    return [] if a == b else [path]


def test_lockstep_crash_restart_and_freeze_are_bit_reproducible(tmp_path):
    """Process faults land on their tick in every run: a crash at t = 1 s (tick 100), its
    restart after the 0.5 s backoff (tick 150), a freeze at 2 s for 0.3 s (ticks 200-230).
    Two runs are identical array by array and metric by metric (NaN == NaN), and downtime is
    uncontrolled sim time: exactly the ticks without a process, times dt. Timeouts far beyond
    any load: only the protocol's waits, never a timeout, decide what a tick uses."""
    sc = _scenario(
        tmp_path,
        "formation",
        """
neighbour_timeout = 30.0

[clock]
step_timeout = 60.0

[supervision]
restart = "on-failure"
max_restarts = 2
backoff = 0.5
uncontrolled = "zero"

[[faults]]
kind = "crash"
agents = ["auv2"]
start = 1.0

[[faults]]
kind = "freeze"
agents = ["auv3"]
start = 2.0
duration = 0.3
""",
    )
    runs = []
    for i in range(2):
        out = tmp_path / f"r{i}"
        r = run_zfleet(
            ["run", sc, "--duration", "4", "--out", str(out), "--no-report", *POINT], timeout=300
        )
        assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
        assert r.stdout.count("auv2: auv follower") == 2  # started twice
        assert_no_orphans(out)
        runs.append(
            (np.load(out / "trajectories.npz"), json.loads((out / "metrics.json").read_text()))
        )
    (a, ma), (b, mb) = runs
    assert a.files == b.files and len(a.files) > 10
    for name in a.files:
        assert np.array_equal(a[name], b[name], equal_nan=a[name].dtype.kind == "f"), name
    assert ma["complete"] is True and ma["failure"] is None
    assert ma["late_commands"] == 0 and mb["late_commands"] == 0
    for m in (ma, mb):
        assert not any(
            row.get("counters", {}).get("neighbour_timeouts") for row in m["per_agent"].values()
        ), m["per_agent"]
    assert _same(ma, mb) == []
    f = ma["faults"]
    assert f["holds"] == [100, 150, 200, 230]
    assert [(p["kind"], p["target"], p["tick"]) for p in f["process_faults"]] == [
        ("crash", "auv2", 100),
        ("freeze", "auv3", 200),
    ]
    assert f["restarts"] == {"auv2": 1}
    dt = ma["dt"]
    for aid, row in ma["per_agent"].items():
        assert row["downtime_s"] == row["uncontrolled_ticks"] * dt, aid
        assert f["downtime_s"].get(aid, 0.0) == row["downtime_s"], aid
    assert ma["per_agent"]["auv2"]["uncontrolled_ticks"] == 50  # ticks 100..149
    assert ma["per_agent"]["auv3"]["uncontrolled_ticks"] == 30  # ticks 200..229
    assert ma["per_agent"]["auv1"]["uncontrolled_ticks"] == 0
    # auv2 was really uncontrolled: with a zero input (after the 10-tick actuator delay) only
    # the plant's damping changes its velocity, until its restarted agent's commands land
    dv = np.linalg.norm(np.diff(a["velocity"][:, 2], axis=0), axis=1)
    assert dv[112:148].mean() < 0.3 * dv[90:99].mean()
    assert dv[162:170].mean() > 3 * dv[112:148].mean()


def test_lockstep_crash_of_a_host_takes_its_agents_and_restarts_them(tmp_path):
    """K = 2 agents per process: a crash of auv2 at 1 s kills its host (auv2 and auv3), which
    is restarted at the hold 0.5 s later; both vehicles were uncontrolled for exactly those
    50 ticks, and the run is complete."""
    sc = _scenario(
        tmp_path,
        "formation",
        """
[supervision]
restart = "on-failure"
backoff = 0.5

[[faults]]
kind = "crash"
agents = ["auv2"]
start = 1.0
""",
    )
    out = tmp_path / "run"
    r = run_zfleet(
        [
            "run",
            sc,
            "--duration",
            "3",
            "--out",
            str(out),
            "--no-report",
            "--agents-per-process",
            "2",
            *POINT,
        ],
        timeout=300,
    )
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    assert "hits its whole process agents-1" in r.stderr
    assert_no_orphans(out)
    m = json.loads((out / "metrics.json").read_text())
    assert m["complete"] is True and m["faults"]["holds"] == [100, 150]
    assert m["faults"]["restarts"] == {"agents-1": 1}
    ticks = {aid: row["uncontrolled_ticks"] for aid, row in m["per_agent"].items()}
    assert ticks == {"uav1": 0, "auv1": 0, "auv2": 50, "auv3": 50}
    assert m["faults"]["downtime_s"] == {"auv2": 0.5, "auv3": 0.5}
