"""RSS of the world and the agents over a long lock-step run (issue 18: the world grew ~0.9 KB
per tick, so a long run had to run out of memory).

``python -m bench.memory [--ticks 100000] [--dt 0.01]`` runs ``zfleet run formation`` with
point models in lock-step for ``ticks`` ticks, samples every child's resident set size
(``/proc/<pid>/status`` VmRSS, pids from the run's ``pids.json``) every ``--every`` wall
seconds, and prints RSS over time and the growth inside the world's tick loop (known from its
progress log): from the first sample after a quarter of the loop (start-up allocations are
done by then) to the last one before the loop ended (not the writing of the run), in KB and in
bytes per tick. The world's peak, the end included, is printed apart.
"""

from __future__ import annotations

import argparse
import json
import re
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

ZFLEET = [sys.executable, "-m", "zfleet.launch.cli"]
POINT = ["--set", "models.uav=point", "--set", "models.auv=point"]
PROGRESS = re.compile(r"zfleet\.world: t=([0-9.]+)/").search


def rss_kb(pid: int) -> int | None:
    """Resident set size of ``pid`` in KB, None if it is gone."""
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1])
    except (FileNotFoundError, ProcessLookupError):
        return None
    return None


@dataclass
class MemoryRun:
    ticks: int
    wall_s: float = 0.0
    code: int | None = None
    # (wall s since start, {process name: RSS KB})
    samples: list[tuple[float, dict[str, int]]] = field(default_factory=list)
    # the newest sim time of the world's progress log when each sample was taken
    sim_at: list[float | None] = field(default_factory=list)
    metrics: dict = field(default_factory=dict)

    def running(self) -> list[tuple[float, dict[str, int]]]:
        """The samples taken inside the world's tick loop: after its first progress line and
        before its last one (not start-up, not the writing of the run at the end)."""
        done = [t for t in self.sim_at if t is not None]
        if not done:
            return []
        last = max(done)
        return [
            s for s, t in zip(self.samples, self.sim_at, strict=True) if t is not None and t < last
        ]

    def growth_kb(self, name: str, skip: float = 0.25) -> tuple[int, int, float] | None:
        """(RSS KB after ``skip`` of the running samples, RSS KB at the last running sample,
        the share of the run between the two) of process ``name``: start-up allocations are
        done by then, and the end (writing the run) is not counted."""
        rows = [(t, r[name]) for t, r in self.running()]
        if len(rows) < 4:
            return None
        t0, t1 = rows[0][0], rows[-1][0]
        ta, first = next((t, kb) for t, kb in rows if t >= t0 + skip * (t1 - t0))
        return first, rows[-1][1], (t1 - ta) / max(t1 - t0, 1e-9)


def measure(
    ticks: int,
    dt: float = 0.01,
    every: float = 1.0,
    out: Path | None = None,
    timeout: float = 3600.0,
    extra: list[str] | None = None,
) -> MemoryRun:
    """Run the formation scenario for ``ticks`` lock-step ticks and sample the children's RSS.
    The processes are named as in pids.json (world, uav1, auv1, ...)."""
    own = out is None
    tmp = tempfile.TemporaryDirectory(prefix="zfleet-mem-") if own else None
    out = Path(tmp.name) / "run" if tmp is not None else out
    assert out is not None
    run = MemoryRun(ticks)
    cmd = [
        *ZFLEET,
        "run",
        "formation",
        "--mode",
        "lockstep",
        "--duration",
        f"{ticks * dt!r}",
        "--set",
        f"clock.dt={dt!r}",
        "--set",
        f"clock.physics_dt={dt!r}",
        "--out",
        str(out),
        "--no-report",
        *POINT,
        *(extra or []),
    ]
    t0 = time.monotonic()
    p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    sim: list[float] = []

    def read() -> None:  # the world's progress lines: "zfleet.world: t=12.0/200.0 s ..."
        assert p.stdout is not None
        for line in p.stdout:
            if (m := PROGRESS(line)) is not None:
                sim.append(float(m.group(1)))

    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    try:
        pids: dict[str, int] = {}
        while p.poll() is None and time.monotonic() - t0 < timeout:
            if not pids and (out / "pids.json").is_file():
                try:
                    pids = json.loads((out / "pids.json").read_text())
                except ValueError:
                    pids = {}
            row = {n: kb for n, pid in pids.items() if (kb := rss_kb(pid)) is not None}
            if row:
                run.samples.append((time.monotonic() - t0, row))
                run.sim_at.append(sim[-1] if sim else None)
            time.sleep(every)
    finally:
        if p.poll() is None:
            p.kill()
        run.code = p.wait()
        reader.join(timeout=5)
    run.wall_s = time.monotonic() - t0
    if (out / "metrics.json").is_file():
        run.metrics = json.loads((out / "metrics.json").read_text())
    if tmp is not None:
        tmp.cleanup()
    return run


def report(run: MemoryRun, rows: int = 12) -> str:
    names = sorted({n for _, r in run.samples for n in r}, key=lambda n: (n != "world", n))
    lines = [
        f"lock-step formation (point models), {run.ticks} ticks, exit {run.code}, "
        f"{run.wall_s:.0f} s wall, {run.metrics.get('ticks')} ticks recorded",
        "RSS (MB) over time:",
        "  wall s  " + "".join(f"{n:>9}" for n in names),
    ]
    step = max(1, len(run.samples) // rows)
    for t, r in run.samples[::step] + run.samples[-1:]:
        lines.append(f"  {t:6.0f}  " + "".join(f"{r.get(n, 0) / 1024:9.1f}" for n in names))
    lines.append(
        "growth in the tick loop, from a quarter of it to its last sample "
        "(B/tick: over the ticks in between, at a constant tick rate):"
    )
    for n in names:
        g = run.growth_kb(n)
        if g is not None:
            a, b, share = g
            per_tick = (b - a) * 1024 / max(1.0, share * run.ticks)
            lines.append(
                f"  {n:<8} {a / 1024:7.1f} -> {b / 1024:7.1f} MB  ({b - a:+d} KB, "
                f"{per_tick:+.1f} B/tick)"
            )
    peak = max((r.get("world", 0) for _, r in run.samples), default=0)
    lines.append(f"world peak (writing the run at the end included): {peak / 1024:.1f} MB")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--ticks", type=int, default=100_000)
    ap.add_argument("--dt", type=float, default=0.01)
    ap.add_argument("--every", type=float, default=2.0, help="wall seconds between samples")
    a = ap.parse_args(argv)
    run = measure(a.ticks, a.dt, a.every)
    print(report(run))
    return 0 if run.code == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
