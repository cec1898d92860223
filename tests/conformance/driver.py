"""The driver interface the conformance cases are written against, and its two implementations.

A case asks its driver for writer and reader processes with a QoS (:meth:`Driver.writer`,
:meth:`Driver.reader`), tells them ``go`` / ``stop`` and reads their results; it never knows
which middleware runs underneath. :class:`ZfleetDriver` runs ``tests.conformance.peer zfleet``
processes as clients of a ``zfleet router`` process (as a fleet is deployed);
:class:`DdsDriver` runs ``tests.conformance.peer dds`` processes on CycloneDDS (brokerless,
loopback, unicast discovery, a domain of its own per driver).
"""

from __future__ import annotations

import json
import os
import queue
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import IO, Any

import msgspec

from zfleet.middleware.dds.qos import QoSProfile
from zfleet.middleware.dds.session import free_port, tcp_endpoint

ROOT = Path(__file__).resolve().parents[2]
DDS_XML = (
    '<CycloneDDS><Domain id="any"><General><Interfaces>'
    '<NetworkInterface address="127.0.0.1"/></Interfaces>'
    "<AllowMulticast>false</AllowMulticast></General>"
    "<Discovery><ParticipantIndex>auto</ParticipantIndex>"
    "<MaxAutoParticipantIndex>32</MaxAutoParticipantIndex>"
    '<Peers><Peer address="localhost"/></Peers></Discovery></Domain></CycloneDDS>'
)


def dds_unavailable() -> str | None:
    """None if cyclonedds imports, else why not (the DDS column is then skipped)."""
    try:
        import cyclonedds.domain  # noqa: F401
    except Exception as exc:  # not installed, or its C library missing
        return f"cyclonedds cannot be imported: {exc!r}"
    return None


class Peer:
    """One peer process: JSON lines out, commands in; stopped and reaped by its driver."""

    def __init__(self, backend: str, cfg: dict[str, Any], env: dict[str, str]) -> None:
        self.role = cfg["role"]
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "tests.conformance.peer", backend, json.dumps(cfg)],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            cwd=ROOT,
            env=env,
            start_new_session=True,
        )
        self.is_ready = False
        self.lines: queue.Queue[dict[str, Any]] = queue.Queue()
        self.stderr: list[str] = []
        threading.Thread(target=self._read, args=(self.proc.stdout,), daemon=True).start()
        threading.Thread(target=self._err, args=(self.proc.stderr,), daemon=True).start()

    def _read(self, f: IO[str]) -> None:
        for line in f:
            try:
                self.lines.put(json.loads(line))
            except ValueError:
                self.stderr.append(line)

    def _err(self, f: IO[str]) -> None:
        for line in f:
            if len(self.stderr) < 200:
                self.stderr.append(line)

    def expect(self, field: str, timeout: float, whole: bool = False) -> Any:
        """The value of the next line that has ``field`` (others are skipped); ``whole``: the
        line itself."""
        end = time.monotonic() + timeout
        while True:
            left = end - time.monotonic()
            if left <= 0:
                raise TimeoutError(
                    f"{self.role}: no {field!r} within {timeout} s; stderr: "
                    + "".join(self.stderr[-20:])
                )
            try:
                line = self.lines.get(timeout=left)
            except queue.Empty:
                continue
            if field in line:
                return line if whole else line[field]

    def drain(self, total: int, timeout: float, idle: float = 5.0) -> int:
        """Wait until a reader has received or counted lost ``total`` samples, or has made no
        progress for ``idle`` seconds, or ``timeout`` passed; return received + lost."""
        end = time.monotonic() + timeout
        seen, last_change = -1, time.monotonic()
        while time.monotonic() < end:
            try:
                line = self.lines.get(timeout=0.5)
            except queue.Empty:
                line = {}
            if "progress" in line:
                done = line["progress"] + line["lost"]
                if done >= total:
                    return done
                if done != seen:
                    seen, last_change = done, time.monotonic()
            if time.monotonic() - last_change > idle:
                break
        return seen

    def send(self, command: str) -> None:
        try:
            assert self.proc.stdin is not None
            self.proc.stdin.write(command + "\n")
            self.proc.stdin.flush()
        except (BrokenPipeError, OSError):
            pass

    def result(self, timeout: float = 30.0) -> dict[str, Any]:
        self.send("stop")
        return self.expect("result", timeout)

    def freeze(self) -> None:
        os.kill(self.proc.pid, signal.SIGSTOP)

    def thaw(self) -> None:
        os.kill(self.proc.pid, signal.SIGCONT)

    def kill(self) -> None:
        if self.proc.poll() is None:
            try:
                os.kill(self.proc.pid, signal.SIGCONT)
                self.proc.kill()
            except ProcessLookupError:
                pass
        self.proc.wait(timeout=10)


class Driver:
    """What a case sees: make peers, settle, clean up. Subclasses choose the middleware."""

    name = "?"
    backend = "?"
    settle = 1.0  # seconds for discovery after every peer is ready

    def __init__(self) -> None:
        self.peers: list[Peer] = []
        self.topic = "Square"  # one per case: a previous case's peers never match this one's

    def env(self) -> dict[str, str]:
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(ROOT), env.get("PYTHONPATH")]))
        return env

    def config(self, cfg: dict[str, Any]) -> dict[str, Any]:
        return cfg

    def _peer(self, role: str, qos: QoSProfile, **cfg: Any) -> Peer:
        full = self.config(
            {"role": role, "qos": msgspec.to_builtins(qos), "topic": self.topic, **cfg}
        )
        p = Peer(self.backend, full, self.env())
        self.peers.append(p)
        return p

    def ready(self, settle: bool = True) -> None:
        """Wait until every peer started so far is ready (they start in parallel), then give
        discovery :attr:`settle` seconds."""
        for p in self.peers:
            if not p.is_ready:
                p.expect("ready", 60.0)
                p.is_ready = True
        if settle:
            time.sleep(self.settle)

    def writer(self, qos: QoSProfile, **cfg: Any) -> Peer:
        return self._peer("writer", qos, **cfg)

    def reader(self, qos: QoSProfile, **cfg: Any) -> Peer:
        return self._peer("reader", qos, **cfg)

    def restart_broker(self, down: float) -> bool:
        """Take the broker away for ``down`` seconds (False: there is none to take away)."""
        return False

    def reset(self, topic: str) -> None:
        """End the previous case's peers; the next case uses ``topic``."""
        for p in self.peers:
            p.kill()
        self.peers = []
        self.topic = topic

    def close(self) -> None:
        self.reset(self.topic)


class ZfleetDriver(Driver):
    name = "zfleet"
    backend = "zfleet"
    settle = 0.5  # tokens reach the other side within milliseconds through the router

    def __init__(self) -> None:
        super().__init__()
        self.endpoint = tcp_endpoint(free_port())
        self.router: subprocess.Popen[str] | None = None
        self._start_router()

    def _start_router(self) -> None:
        self.router = subprocess.Popen(
            [sys.executable, "-m", "zfleet.launch.cli", "router", "--listen", self.endpoint],
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            env=self.env(),
            start_new_session=True,
        )
        assert self.router.stdout is not None
        line = self.router.stdout.readline()  # "zfleet router listening on ..."
        if "listening" not in line:
            raise RuntimeError(f"zfleet router did not start: {line!r}")

    def _stop_router(self) -> None:
        if self.router is not None and self.router.poll() is None:
            self.router.kill()
            self.router.wait(timeout=10)
        self.router = None

    def config(self, cfg: dict[str, Any]) -> dict[str, Any]:
        return {"connect": [self.endpoint], **cfg}

    def restart_broker(self, down: float) -> bool:
        self._stop_router()
        time.sleep(down)
        self._start_router()
        return True

    def close(self) -> None:
        super().close()
        self._stop_router()


class DdsDriver(Driver):
    name = "CycloneDDS"
    backend = "dds"
    settle = 1.0
    _domain = 0

    def __init__(self) -> None:
        super().__init__()
        # A domain per driver and process (0..229: RTPS port ranges must not collide).
        DdsDriver._domain += 1
        self.domain = (os.getpid() * 7 + DdsDriver._domain) % 200 + 10

    def env(self) -> dict[str, str]:
        return dict(super().env(), CYCLONEDDS_URI=DDS_XML, ZFLEET_CONF_DOMAIN=str(self.domain))


DRIVERS: dict[str, type[Driver]] = {"zfleet": ZfleetDriver, "dds": DdsDriver}
