"""Part 4: where a lock-step run spends its time, from py-spy samples of its processes.

``py-spy record --pid P --idle --threads --nonblocking --format raw`` on the world and two agents
(a follower and a leader) of one ``zfleet run``; each sample is put in one category by its leaf
frame (waiting) or its deepest zfleet frame (what zfleet code was running), summed per process
kind. ``python -m bench.profile [SCENARIO] [--duration S] [--rate HZ] [--keep DIR]``.

``--threads world,auv2`` measures instead the CPU per tick of each thread kind of those
processes from the kernel's accounting (/proc task stats) between two moments of the running
loop: py-spy's "on-CPU" samples count a thread that is runnable but waiting for a core, which
on a loaded 2-core machine inflates every thread that wakes often.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

from zfleet.launch.scenario import load

from .scenarios import ROOT, zfleet_bin

FRAME = re.compile(r"^(?P<func>.+?) \((?P<file>[^:()]+)(?::(?P<line>\d+))?\)$")
WAIT_FUNCS = {
    "wait",
    "wait_for",
    "get",
    "sleep",
    "select",
    "poll",
    "_wait_for_tstate_lock",
    "acquire",
    "join",
    "readline",
    "_recv",
}
WAIT_FILES = ("threading.py", "queue.py", "selectors.py", "subprocess.py")
PLANT_FILES = (
    "world/plant.py",
    "world/model.py",
    "world/quadrotor.py",
    "world/mares.py",
    "world/actuators.py",
    "world/environment.py",
    "world/outputs.py",
)
CONTROL_FILES = (
    "agents/control.py",
    "agents/l1.py",
    "agents/pid.py",
    "agents/outer_loops.py",
    "agents/l1_condition.py",
)


@dataclass
class Profile:
    """Samples per category, per process kind ("world" / "agent")."""

    samples: dict[str, Counter[str]] = field(default_factory=dict)
    threads: dict[str, Counter[str]] = field(default_factory=dict)  # kind -> thread -> n
    processes: Counter[str] = field(default_factory=Counter)

    def share(self, kind: str, busy_only: bool = False) -> list[tuple[str, float]]:
        c = Counter(self.samples.get(kind, {}))
        if busy_only:
            for k in [k for k in c if k.startswith(("waiting", "start-up"))]:
                del c[k]
        for k in [k for k in c if k.startswith("idle")]:
            del c[k]
        total = sum(c.values()) or 1
        return [(k, 100.0 * v / total) for k, v in c.most_common()]


def _frames(stack: str) -> list[tuple[str, str]]:
    """(bare function name, file) per frame, root first."""
    out = []
    for part in stack.split(";"):
        m = FRAME.match(part)
        if m:
            out.append((m["func"].rsplit(".", 1)[-1], m["file"]))
    return out


def _is_wait(func: str, file: str) -> bool:
    return func in WAIT_FUNCS and (
        file.endswith(WAIT_FILES) or file.startswith("<") or "zenoh" in file
    )


def classify(kind: str, thread: str, frames: list[tuple[str, str]]) -> str:
    """The category of one sample of a ``kind`` process (frames root first)."""
    if not frames:  # interpreter start-up / finalisation, or a thread between calls
        return "start-up / shutdown (no Python frame)"
    files = [f for _, f in frames]
    if any("importlib" in f for f in files):
        return "start-up (imports)"
    func, file = frames[-1]
    if thread != "MainThread" and func == "run" and file == "threading.py":
        return "idle: zenoh thread"
    ours = [
        (fn, f) for fn, f in frames if f.startswith(("world/", "agents/", "middleware/", "launch/"))
    ]
    deepest = ours[-1] if ours else ("", "")
    if _is_wait(func, file):
        where = {
            "_wait_commands": "waiting: for agents' commands",
            "at_tick": "waiting: for neighbours' shared states",
            "run": "waiting: for the world's state" if kind == "agent" else "waiting",
            "_gather_final_diags": "waiting: end of run",
            "wait_for": "waiting: start-up / liveliness",
        }
        for fn, _ in reversed(ours):
            if fn in where:
                return where[fn]
        return "waiting: other" if thread == "MainThread" else "idle: background thread"
    dfunc, dfile = deepest
    if dfile in ("middleware/dds/session.py", "launch/cli.py", "launch/scenario.py") or dfunc in (
        "__init__",
        "_declare_discovery",
        "close",
        "undeclare",
    ):
        return "start-up (sessions, declarations, scenario) / shutdown"
    if dfile in ("middleware/dds/publisher.py", "middleware/dds/writer_history.py") and dfunc in (
        "put",
        "_send",
    ):
        return "publishing (msgspec encode + zenoh put)"
    if dfile == "middleware/dds/subscriber.py" and dfunc in ("_on_sample", "_decode_sample"):
        return "receiving (msgspec decode + zenoh sample)"
    if any(f == "middleware/dds/subscriber.py" and fn == "_on_sample" for fn, f in ours):
        return "callbacks (on zenoh threads)"
    if kind == "world":
        if dfile.startswith(PLANT_FILES):
            return "integration (plant, actuators, disturbances)"
        if dfile in ("world/recorder.py", "world/metrics.py"):
            return "recording + ground-truth metrics"
        if dfunc == "_publish_states":
            return "publishing: building VehicleState (numpy -> tuples)"
        if dfile == "world/server.py":
            return f"world loop: {dfunc}"
    else:
        if dfile == "agents/flocking.py":
            return "flocking"
        if dfile.startswith(CONTROL_FILES):
            return "controller"
        if dfile == "agents/guidance.py":
            return "guidance"
        if dfile == "agents/agent.py":
            return f"agent glue: {dfunc}"
    if dfile:
        return f"other zfleet: {dfile}"
    if "numpy" in file:
        return "numpy (outside zfleet frames)"
    return "other"


def parse(text: str, kind_hint: str | None = None, into: Profile | None = None) -> Profile:
    """Aggregate py-spy ``--format raw`` output (``stack count`` lines) of one or more
    processes; ``kind_hint`` names the kind when the stacks carry no process entry."""
    prof = into if into is not None else Profile()
    seen_pids: dict[str, str] = {}
    for line in text.splitlines():
        stack, _, count = line.rpartition(" ")
        if not count.isdigit():
            continue
        parts = stack.split(";")
        m = re.match(r'process (\d+):"(.*)"', parts[0]) if parts else None
        rest = parts[1:]
        cmd = m[2] if m else ""
        # with --subprocesses a child's stack starts with its parents' "process" entries
        while rest and rest[0].startswith("process "):
            m = re.match(r'process (\d+):"(.*)"', rest[0])
            cmd = m[2] if m else cmd
            rest = rest[1:]
        if not cmd and kind_hint:
            kind = kind_hint
        elif "cli world" in cmd:
            kind = "world"
        elif "cli agent" in cmd:
            kind = "agent"
        else:
            kind = "launcher"
        thread = "?"
        if rest and rest[0].startswith("thread "):
            thread = rest[0].split(":", 1)[-1].strip() or "?"
            rest = rest[1:]
        frames = _frames(";".join(rest))
        seen_pids.setdefault(cmd or kind, kind)
        cat = classify(kind, thread, frames)
        prof.samples.setdefault(kind, Counter())[cat] += int(count)
        prof.threads.setdefault(kind, Counter())[thread] += int(count)
    prof.processes.update(Counter(seen_pids.values()))
    return prof


def pyspy() -> str | None:
    exe = Path(sys.executable).with_name("py-spy")
    return str(exe) if exe.exists() else shutil.which("py-spy")


def record(
    scenario: str,
    duration: float,
    rate: int,
    out: Path,
    targets: tuple[str, ...] = ("world", "auv1", "uav1"),
) -> tuple[dict[str, Path], float | None]:
    """Run ``zfleet run`` and attach one py-spy to each of ``targets`` (world, agent ids).

    Attaching to a few processes instead of ``--subprocesses`` on all eleven keeps the
    sampler's own load low on a 2-core machine. Returns the raw files and the run's rtf.
    """
    spy = pyspy()
    if spy is None:
        raise RuntimeError("py-spy not installed (pip install py-spy, or .[bench])")
    run_dir = out / "run"
    cmd = [
        *zfleet_bin(),
        "run",
        scenario,
        "--duration",
        str(duration),
        "--out",
        str(run_dir),
        "--no-report",
    ]
    run = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    spies: list[subprocess.Popen[bytes]] = []
    raws: dict[str, Path] = {}
    try:
        pids_file = run_dir / "pids.json"
        end = time.monotonic() + 60
        while not pids_file.exists() and time.monotonic() < end and run.poll() is None:
            time.sleep(0.05)
        time.sleep(0.1)
        pids = json.loads(pids_file.read_text())
        for name in targets:
            if name not in pids:
                continue
            raws[name] = out / f"pyspy-{name}.txt"
            spies.append(
                subprocess.Popen(
                    [
                        spy,
                        "record",
                        "--pid",
                        str(pids[name]),
                        "--idle",
                        "--threads",
                        "--nonblocking",
                        "--format",
                        "raw",
                        "--rate",
                        str(rate),
                        "-o",
                        str(raws[name]),
                    ],
                    stdout=subprocess.DEVNULL,
                    stderr=subprocess.DEVNULL,
                )
            )
        run.wait(timeout=120 + 30 * duration)
    finally:
        if run.poll() is None:
            run.terminate()
            run.wait()
        for p in spies:
            try:
                p.wait(timeout=30)
            except subprocess.TimeoutExpired:
                p.terminate()
                p.wait()
    metrics = run_dir / "metrics.json"
    rtf = json.loads(metrics.read_text()).get("realtime_factor") if metrics.exists() else None
    raws = {k: v for k, v in raws.items() if v.exists()}
    if not raws:
        raise RuntimeError("py-spy wrote nothing (ptrace not permitted?)")
    return raws, rtf


def profile(
    scenario: str = "containment", duration: float = 10.0, rate: int = 50, keep: Path | None = None
) -> tuple[Profile, float | None]:
    """Profile the world and two agents (a follower and a leader) of one lock-step run."""
    prof = Profile()
    with tempfile.TemporaryDirectory(prefix="zfleet-prof-") as tmp:
        raws, rtf = record(scenario, duration, rate, Path(tmp))
        for name, raw in raws.items():
            text = raw.read_text()
            if keep is not None:
                keep.mkdir(parents=True, exist_ok=True)
                (keep / raw.name).write_text(text)
            parse(text, "world" if name == "world" else "agent", into=prof)
    return prof, rtf


def _thread_cpu(pid: int) -> dict[str, float]:
    """CPU seconds per thread kind of a live process (/proc task stats; Zenoh's threads are
    named ``rx-N``, ``app-N``, ...; Python's own threads all show as ``python``)."""
    hz = os.sysconf("SC_CLK_TCK")
    out: dict[str, float] = {}
    for tid in os.listdir(f"/proc/{pid}/task"):
        try:
            with open(f"/proc/{pid}/task/{tid}/comm") as f:
                comm = re.sub(r"\d+$", "N", f.read().strip())
            with open(f"/proc/{pid}/task/{tid}/stat") as f:
                fields = f.read().rsplit(")", 1)[1].split()
        except OSError:  # the thread ended
            continue
        out[comm] = out.get(comm, 0.0) + (int(fields[11]) + int(fields[12])) / hz
    return out


ROUTER = "launcher"  # zfleet's router runs in its launcher; the skeleton's in its world
HOST = "host"  # the one agent process of a one-host run (agents-0 in zfleet's pids.json)


def _skeleton_pids(parent: int, targets: tuple[str, ...]) -> dict[str, int]:
    """The skeleton's processes: its world is the bench process itself, each agent a child
    whose command line names its ids (``host``: the first agent child, the only one of a
    one-host run)."""
    out = {"world": parent} if "world" in targets else {}
    for pid in os.listdir("/proc"):
        if not pid.isdigit():
            continue
        try:
            with open(f"/proc/{pid}/cmdline") as f:
                args = f.read()
            with open(f"/proc/{pid}/stat") as f:
                ppid = int(f.read().rsplit(")", 1)[1].split()[1])
        except OSError:
            continue
        if ppid == parent and "--agents" in args:
            if HOST in targets:
                out.setdefault(HOST, int(pid))
            for name in targets:
                if f'"ids": ["{name}"]' in args:
                    out[name] = int(pid)
    return out


def _zfleet_pids(run_dir: Path, launcher: int) -> dict[str, int]:
    """pids.json of a ``zfleet run`` plus its launcher (which hosts the router) and ``host``
    (the first agent host, ``agents-0``, when the agents are batched)."""
    pids = {**json.loads((run_dir / "pids.json").read_text()), ROUTER: launcher}
    hosts = sorted(k for k in pids if k.startswith("agents-"))
    if hosts:
        pids[HOST] = pids[hosts[0]]
    return pids


def thread_cpu_per_tick(
    scenario: str,
    duration: float,
    targets: tuple[str, ...],
    skeleton: bool = False,
    skip: float = 1.0,
    host: bool = False,
) -> dict[str, dict[str, float]]:
    """CPU milliseconds per tick, per thread kind, of ``targets`` (world, agent ids,
    ``launcher``: zfleet's router process) of one lock-step run (``zfleet run``, or with
    ``skeleton`` the raw-zenoh skeleton of ``bench.skeleton``): the growth of each thread's
    CPU time between two moments of the running loop (from ``skip`` s of sim time to the last
    progress line before the end), over the ticks the world logged in between. Start-up and
    shutdown stay out, and unlike samples of "on-CPU" stacks, the kernel's accounting does not
    count time a thread waits for a core.

    ``host``: every agent in one batched process (``--agents-per-process 64 --share-session``,
    the skeleton's ``skeleton-host`` case), named ``host`` in ``targets``. The skeleton's
    router runs in its world process, so ``launcher`` is not a process of its own there: it is
    left out of a skeleton run's result (the world's ``tx``/``acc`` threads are its share).
    Raises RuntimeError naming what is missing when the run does not yield two snapshots."""
    if skeleton:
        targets = tuple(t for t in targets if t != ROUTER)
    tmp = Path(tempfile.mkdtemp(prefix="zfleet-threads-"))
    run_dir = tmp / "run"
    cmd = (
        [
            sys.executable,
            "-m",
            "bench.skeleton",
            "--case",
            "skeleton-host" if host else "skeleton",
            "--repeat",
            "1",
            "--scenario",
            scenario,
            "--duration",
            str(duration),
        ]
        if skeleton
        else [
            *zfleet_bin(),
            "run",
            scenario,
            "--duration",
            str(duration),
            "--out",
            str(run_dir),
            "--no-report",
            *(["--agents-per-process", "64", "--share-session"] if host else []),
        ]
    )
    proc = subprocess.Popen(
        cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True
    )
    sim = [0.0]
    progress = re.compile(r"\.world: t=([\d.]+)/")
    snaps: list[tuple[float, dict[str, dict[str, float]]]] = []
    pids: dict[str, int] = {}
    found = threading.Event()

    def read() -> None:
        """Snapshot every target's threads the moment the world logs its progress: the sim
        time of that line is the tick count of the snapshot (zfleet's world logs every 2 s
        of wall time, the skeleton's every 50 ticks)."""
        assert proc.stdout is not None
        for line in proc.stdout:
            m = progress.search(line)
            if not m:
                continue
            sim[0] = t = float(m[1])
            if found.is_set() and skip <= t < duration - 0.2:
                try:
                    snaps.append((t, {n: _thread_cpu(pids[n]) for n in targets}))
                except OSError:  # a process ended
                    pass

    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    try:
        end = time.monotonic() + 300
        # until every target is found, or the loop is past ``skip`` (a name that is not a
        # process of this run must not hold the measurement until the run is over)
        while (
            not set(targets) <= set(pids)
            and sim[0] < skip
            and time.monotonic() < end
            and proc.poll() is None
        ):
            time.sleep(0.1)
            if skeleton:
                pids.update(_skeleton_pids(proc.pid, targets))
            elif (run_dir / "pids.json").exists():
                time.sleep(0.1)
                pids.update(_zfleet_pids(run_dir, proc.pid))
        missing = [t for t in targets if t not in pids]
        if missing:
            raise RuntimeError(
                f"--threads {','.join(missing)}: no such process in this run (found "
                f"{', '.join(sorted(pids)) or 'none'})"
            )
        found.set()
        proc.wait(timeout=300 + 30 * duration)
        reader.join(timeout=10)
    finally:
        if proc.poll() is None:
            proc.terminate()
        proc.wait()
        shutil.rmtree(tmp, ignore_errors=True)
    if len(snaps) < 2 or snaps[-1][0] <= snaps[0][0]:
        raise RuntimeError(
            f"the run ended before two progress lines of its running loop after t={skip:g} s "
            f"(exit {proc.returncode}, {len(snaps)} snapshot(s), last progress t={sim[0]:g} s "
            f"of {duration:g}): run it longer (--duration), zfleet's world logs every 2 s"
        )
    (t0, a), (t1, b) = snaps[0], snaps[-1]
    ticks = (t1 - t0) / load(scenario).clock.dt
    return {n: {k: (v - a[n].get(k, 0.0)) / ticks * 1e3 for k, v in b[n].items()} for n in targets}


def render(prof: Profile, top: int = 8) -> list[str]:
    lines = []
    for kind in ("world", "agent"):
        if kind not in prof.samples:
            continue
        n = prof.processes.get(kind, 0)
        lines.append(
            f"{kind} ({n} process{'es' if n != 1 else ''}), share of all samples"
            " / of busy samples (no waiting, no start-up):"
        )
        busy = dict(prof.share(kind, busy_only=True))
        for cat, pct in prof.share(kind)[: top + 4]:
            b = busy.get(cat)
            lines.append(f"  {pct:5.1f}%  {'' if b is None else f'{b:5.1f}%'}  {cat}")
    return lines


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.profile")
    ap.add_argument("scenario", nargs="?", default="containment")
    ap.add_argument("--duration", type=float, default=10.0)
    ap.add_argument("--rate", type=int, default=50)
    ap.add_argument("--keep", type=Path, help="also write py-spy's raw stacks to this folder")
    ap.add_argument("--parse", type=Path, help="only aggregate an existing raw file")
    ap.add_argument(
        "--threads",
        metavar="NAMES",
        help="instead: CPU ms per tick per thread "
        "kind of these processes (comma-separated: world,auv2,...), from /proc",
    )
    ap.add_argument(
        "--skeleton",
        action="store_true",
        help="with --threads: of bench.skeleton's raw-zenoh run instead",
    )
    ap.add_argument(
        "--host",
        action="store_true",
        help="with --threads: every agent in one batched host process (name it 'host')",
    )
    a = ap.parse_args(argv)
    if a.threads:
        res = thread_cpu_per_tick(
            a.scenario,
            a.duration,
            tuple(a.threads.split(",")),
            skeleton=a.skeleton,
            host=a.host,
        )
        if a.skeleton and ROUTER in a.threads.split(","):
            print(f"{ROUTER}: the skeleton's router runs in its world process (its tx/acc threads)")
        for name, kinds in res.items():
            print(f"{name}: {sum(kinds.values()):.3f} ms CPU per tick")
            for kind, ms in sorted(kinds.items(), key=lambda kv: -kv[1]):
                print(f"  {ms:7.3f} ms  {kind}")
        return 0
    if a.parse:
        prof, rtf = parse(a.parse.read_text(), "world" if "world" in a.parse.name else None), None
    else:
        prof, rtf = profile(a.scenario, a.duration, a.rate, a.keep)
    print(f"realtime factor under py-spy: {rtf}")
    print("\n".join(render(prof, top=20)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
