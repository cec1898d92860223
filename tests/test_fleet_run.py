"""End to end: `zfleet run` with real processes over a real Zenoh router."""

import json
import signal
import subprocess
import threading
import time

import numpy as np
import pytest

from .conftest import ZFLEET, assert_no_orphans, run_zfleet

pytestmark = pytest.mark.system


def test_formation_converges_and_leaves_no_process(tmp_path):
    out = tmp_path / "run"
    r = run_zfleet(
        ["run", "formation", "--duration", "15", "--out", str(out), "--no-report"], timeout=240
    )
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    assert "router listening on tcp/127.0.0.1:" in r.stdout
    assert "[auv1" in r.stdout and "[world" in r.stdout  # prefixed process output
    assert_no_orphans(out)
    m = json.loads((out / "metrics.json").read_text())
    for key in (
        "formation_rms_m",
        "containment_error_max_m",
        "min_separation_m",
        "min_clearance_m",
        "settling_time_s",
        "collisions",
        "ticks",
        "sim_time_s",
        "wall_time_s",
        "realtime_factor",
        "late_commands",
        "decode_errors",
        "per_agent",
    ):
        assert key in m, key
    assert m["ticks"] == 1500 and m["late_commands"] == 0 and m["decode_errors"] == 0
    assert m["formation_rms_m"] < 0.3, m
    assert m["settling_time_s"] is not None and m["settling_time_s"] < 12.0
    assert m["collisions"] == 0
    assert set(m["per_agent"]) == {"uav1", "auv1", "auv2", "auv3"}
    # every agent reports its law and its RMS distance to its own desired point (issue 4)
    for aid, row in m["per_agent"].items():
        assert row["law"].startswith("l1"), (aid, row)  # the paper's L1 is the default
        assert 0.0 <= row["tracking_rms_m"] < 1.0, (aid, row)
        assert "tracking_ms" not in row
    assert 0.0 < m["tracking_rms_m"] < 1.0
    tr = np.load(out / "trajectories.npz")
    assert tr["position"].shape == (1501, 4, 3)
    # the followers end near leader + offset
    assert np.all(tr["follower_error"][-1] < 0.5)
    assert (out / "scenario.toml").is_file()


def test_lockstep_is_bit_reproducible(tmp_path):
    runs = []
    for i in range(2):
        out = tmp_path / f"r{i}"
        r = run_zfleet(
            [
                "run",
                "formation-disturbed",
                "--duration",
                "4",
                "--seed",
                "7",
                "--out",
                str(out),
                "--no-report",
            ],
            timeout=240,
        )
        assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
        runs.append(np.load(out / "trajectories.npz"))
    a, b = runs
    assert a["position"].shape == b["position"].shape
    assert np.array_equal(a["position"], b["position"])
    assert np.array_equal(a["velocity"], b["velocity"])
    # a different seed changes the disturbed trajectories
    out = tmp_path / "r2"
    r = run_zfleet(
        [
            "run",
            "formation-disturbed",
            "--duration",
            "4",
            "--seed",
            "8",
            "--out",
            str(out),
            "--no-report",
        ],
        timeout=240,
    )
    assert r.returncode == 0
    assert not np.array_equal(np.load(out / "trajectories.npz")["position"], a["position"])


@pytest.mark.serial  # under load the agents can exit before the world sees the SIGINT
def test_sigint_stops_everything(tmp_path):
    out = tmp_path / "run"
    p = subprocess.Popen(
        [*ZFLEET, "run", "containment", "--duration", "600", "--out", str(out), "--no-report"],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    lines: list[str] = []
    reader = threading.Thread(target=lambda: lines.extend(iter(p.stdout.readline, "")), daemon=True)
    reader.start()
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and not any("rtf" in line for line in lines):
            time.sleep(0.2)
        assert any("rtf" in line for line in lines), "".join(lines)[-3000:]
        p.send_signal(signal.SIGINT)
        code = p.wait(timeout=60)
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
    assert code == 130
    assert_no_orphans(out)
    m = json.loads((out / "metrics.json").read_text())
    assert m["complete"] is False and m["ticks"] < 60000
    assert m["failure"] == "interrupted"


def test_overlapped_physics_gives_the_same_trajectories(tmp_path):
    """World physics integrated while agents compute (clock.overlap) changes nothing."""
    runs = []
    for overlap in ("true", "false"):
        out = tmp_path / overlap
        r = run_zfleet(
            [
                "run",
                "formation-disturbed",
                "--duration",
                "3",
                "--out",
                str(out),
                "--no-report",
                "--set",
                f"clock.overlap={overlap}",
            ],
            timeout=240,
        )
        assert r.returncode == 0, r.stdout[-3000:]
        runs.append(np.load(out / "trajectories.npz")["position"])
    assert np.array_equal(runs[0], runs[1])


def test_world_and_agent_memory_is_flat_over_a_long_run():
    """1e4 lock-step ticks (point models): from a quarter of the run to its end, neither the
    world nor an agent grows by 3 MB. The world's per-tick recording used to grow ~0.9 KB a
    tick (6.7 MB over the measured 7,500 ticks); `python -m bench.memory` runs 1e5."""
    from bench.memory import measure

    run = measure(10_000, dt=0.01, every=0.5, timeout=900)
    assert run.code == 0 and run.metrics.get("ticks") == 10_000, run.metrics
    assert run.metrics["complete"] is True
    names = {n for _, r in run.samples for n in r}
    assert {"world", "uav1", "auv1", "auv2", "auv3"} <= names
    assert len(run.running()) >= 20, "too few RSS samples while running"
    for name in names:
        first, last, share = run.growth_kb(name)
        assert share > 0.5
        assert last - first < 3 * 1024, f"{name}: RSS {first} -> {last} KB"
