"""Part 1b: lock-step ticks/s and real-time factor of the built-in scenarios."""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
GENERATED = ("swarm",)  # built-ins that are fleet generators, measured by bench/scale.py


@dataclass
class ScenarioResult:
    name: str
    vehicles: int
    ticks: int | None = None
    wall_s: float | None = None
    ticks_per_s: float | None = None
    realtime_factor: float | None = None
    late_commands: int | None = None
    launch_s: float | None = None  # whole `zfleet run`, process start-up included
    error: str | None = None


def zfleet_bin() -> list[str]:
    exe = Path(sys.executable).with_name("zfleet")
    return [str(exe)] if exe.exists() else [sys.executable, "-m", "zfleet.launch.cli"]


def builtin() -> list[tuple[str, int]]:
    """(name, vehicle count) of every built-in scenario, from ``zfleet scenarios``."""
    out = subprocess.run(
        [*zfleet_bin(), "scenarios"], capture_output=True, text=True, check=True, cwd=ROOT
    ).stdout
    rows = []
    for line in out.splitlines():
        parts = line.split()
        if len(parts) >= 3 and parts[2].isdigit():
            rows.append((parts[0], int(parts[2])))
    return rows


def run_one(name: str, vehicles: int, duration: float, root: Path) -> ScenarioResult:
    res = ScenarioResult(name, vehicles)
    out = root / name
    cmd = [
        *zfleet_bin(),
        "run",
        name,
        "--duration",
        str(duration),
        "--out",
        str(out),
        "--no-report",
    ]
    t0 = time.monotonic()
    proc = subprocess.run(
        cmd, capture_output=True, text=True, cwd=ROOT, timeout=max(120.0, 30 * duration)
    )
    res.launch_s = time.monotonic() - t0
    metrics = out / "metrics.json"
    if proc.returncode != 0 or not metrics.exists():
        tail = (proc.stdout + proc.stderr).strip().splitlines()[-3:]
        res.error = f"exit {proc.returncode}: {' | '.join(tail)}"
        return res
    m = json.loads(metrics.read_text())
    res.ticks, res.wall_s = m.get("ticks"), m.get("wall_time_s")
    res.ticks_per_s, res.realtime_factor = m.get("ticks_per_s"), m.get("realtime_factor")
    res.late_commands = m.get("late_commands")
    return res


def run(
    duration: float, only: list[str] | None = None, log: object = print
) -> list[ScenarioResult]:
    """Every built-in scenario (or ``only``) for ``duration`` sim seconds, one after another."""
    results = []
    with tempfile.TemporaryDirectory(prefix="zfleet-bench-") as tmp:
        for name, n in builtin():
            if (only and name not in only) or (not only and name in GENERATED):
                continue
            r = run_one(name, n, duration, Path(tmp))
            results.append(r)
            if callable(log):
                rtf = "-" if r.realtime_factor is None else f"{r.realtime_factor:.2f}x"
                log(
                    f"  {name:<24} {n} vehicles  rtf {rtf}  ({r.launch_s:.1f} s)"
                    + (f"  ERROR {r.error}" if r.error else "")
                )
    return results
