"""``zfleet run``: router + world + one process per agent, supervised, then the report.

Every child runs ``python -m zfleet.launch.cli world|agent ...`` in its own process group; its
output is prefixed with its name. On Ctrl-C / SIGTERM, or when the world finishes, children get
SIGTERM, then SIGKILL after a grace period; every pid is reaped before the launcher returns.
"""

from __future__ import annotations

import json
import logging
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path
from typing import IO

from zfleet.middleware.session import open_router

from .scenario import Scenario, to_toml

log = logging.getLogger("zfleet.launch")
EXIT_OK, EXIT_FAILED, EXIT_INTERRUPTED = 0, 1, 130


@dataclass
class Child:
    name: str
    proc: subprocess.Popen[bytes]
    pump: threading.Thread | None = None
    code: int | None = None
    optional: bool = False  # an observer: its exit code never fails the run


@dataclass
class RunResult:
    out_dir: Path
    codes: dict[str, int | None] = field(default_factory=dict)
    interrupted: bool = False
    optional_codes: dict[str, int | None] = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        return not self.interrupted and all(c == 0 for c in self.codes.values())


def _pump(name: str, stream: IO[bytes], width: int) -> None:
    prefix = f"[{name:<{width}}] "
    for line in iter(stream.readline, b""):
        sys.stdout.write(prefix + line.decode(errors="replace"))
        sys.stdout.flush()
    stream.close()


def default_out_dir(sc: Scenario, root: Path = Path("runs")) -> Path:
    stamp = datetime.now().strftime("%Y%m%d-%H%M%S")
    out = root / f"{sc.name}-{stamp}"
    n = 1
    while out.exists():
        n += 1
        out = root / f"{sc.name}-{stamp}-{n}"
    return out


class Launcher:
    """Starts and supervises the processes of one run."""

    def __init__(self, sc: Scenario, out_dir: Path, listen: Sequence[str] = (),
                 grace: float = 20.0, observers: Sequence[tuple[str, list[str]]] = ()) -> None:
        self.sc = sc
        # (name, zfleet argv without --connect): read-only observers, supervised but optional
        self.observers = list(observers)
        self.out_dir = out_dir
        self.listen = list(listen)
        self.grace = grace
        self.children: list[Child] = []
        self._interrupted = threading.Event()
        self._force = threading.Event()

    def _spawn(self, name: str, args: list[str], width: int) -> Child:
        cmd = [sys.executable, "-m", "zfleet.launch.cli", *args]
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                stdin=subprocess.DEVNULL, env=env, start_new_session=True)
        child = Child(name, proc)
        assert proc.stdout is not None
        child.pump = threading.Thread(target=_pump, args=(name, proc.stdout, width), daemon=True)
        child.pump.start()
        self.children.append(child)
        return child

    def _on_signal(self, signum: int, _frame: object) -> None:
        if self._interrupted.is_set():
            log.warning("second %s: killing the fleet now", signal.Signals(signum).name)
            self._force.set()
            return
        log.warning("received %s: stopping the fleet (again to kill at once)",
                    signal.Signals(signum).name)
        self._interrupted.set()

    def run(self) -> RunResult:
        self.out_dir.mkdir(parents=True, exist_ok=True)
        scenario_file = self.out_dir / "scenario.toml"
        scenario_file.write_text(to_toml(self.sc))
        router, endpoints = open_router(self.listen)
        result = RunResult(self.out_dir)
        old = {s: signal.signal(s, self._on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
        try:
            print(f"zfleet: router listening on {', '.join(endpoints)} (fleet {self.sc.fleet!r})",
                  flush=True)
            print(f"zfleet: run folder {self.out_dir}", flush=True)
            connect = ["--connect", endpoints[0]]
            width = max([5] + [len(v.id) for v in self.sc.vehicles]
                        + [len(n) for n, _ in self.observers])
            for name, args in self.observers:  # first, so they see the run from its start
                self._spawn(name, [*args, *connect], width).optional = True
            world = self._spawn("world", ["world", "--scenario", str(scenario_file),
                                          "--out", str(self.out_dir), *connect], width)
            for v in self.sc.vehicles:
                self._spawn(v.id, ["agent", "--id", v.id, "--scenario", str(scenario_file),
                                   *connect], width)
            (self.out_dir / "pids.json").write_text(
                json.dumps({c.name: c.proc.pid for c in self.children}, indent=1))
            self._supervise(world)
        finally:
            self._stop_all()
            for s, h in old.items():
                signal.signal(s, h)
            router.close()
        result.codes = {c.name: c.code for c in self.children if not c.optional}
        result.optional_codes = {c.name: c.code for c in self.children if c.optional}
        result.interrupted = self._interrupted.is_set()
        return result

    def _supervise(self, world: Child) -> None:
        """Wait for the world to finish; an agent dying early is reported but not fatal."""
        reported: set[str] = set()
        while not self._interrupted.is_set():
            if world.proc.poll() is not None:
                return
            for c in self.children:
                if c is not world and c.name not in reported and c.proc.poll() not in (None, 0):
                    reported.add(c.name)
                    log.warning("%s exited early with code %s", c.name, c.proc.returncode)
            time.sleep(0.05)

    def _stop_all(self) -> None:
        """Let agents finish on their own (the world said done), then TERM, then KILL."""
        deadline = time.monotonic() + (0.0 if self._interrupted.is_set() else self.grace)
        while time.monotonic() < deadline and any(c.proc.poll() is None for c in self.children):
            time.sleep(0.05)
        for sig, wait in ((signal.SIGTERM, self.grace), (signal.SIGKILL, 5.0)):
            alive = [c for c in self.children if c.proc.poll() is None]
            for c in alive:
                try:
                    os.killpg(c.proc.pid, sig)
                except ProcessLookupError:
                    pass
            end = time.monotonic() + wait
            while (time.monotonic() < end and not (self._force.is_set() and sig != signal.SIGKILL)
                   and any(c.proc.poll() is None for c in alive)):
                time.sleep(0.05)
        for c in self.children:
            c.code = c.proc.wait()
            if c.pump is not None:
                c.pump.join(timeout=2.0)
