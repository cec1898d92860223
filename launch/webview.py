"""The web viewer of ``zfleet observe --web``: rerun's own server, bound where the user says.

Why a child ``rerun --serve-web`` and not ``rr.serve_grpc`` + ``rr.serve_web_viewer`` in the
observer: rerun-sdk 0.46's Python functions bind both servers to 0.0.0.0 (every interface) and
do not return the web port they picked; the CLI binary of the same wheel takes ``--bind``,
``--port`` (gRPC) and ``--web-viewer-port``. The child is a gRPC proxy plus a static HTTP server
for the viewer's wasm / js (served from the wheel, so the page needs no internet); the observer
logs into it with ``RecordingStream.connect_grpc``, and the proxy buffers the recording
(``--server-memory-limit``, default 1 GiB, oldest dropped first) so a browser opened late gets
the run from its start.

The server never outlives the observer: it is started with ``PR_SET_PDEATHSIG = SIGTERM``
(Linux), and ``close`` ends it by pid (TERM, then KILL). It runs in its own session, so a
Ctrl-C in the terminal or the launcher's signal to the observer's group does not end it before
the observer has flushed the last samples into it.
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import signal
import socket
import subprocess
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from urllib.parse import quote

LOOPBACK = "127.0.0.1"
START_TIMEOUT_S = 15.0
_PR_SET_PDEATHSIG = 1


class WebViewerError(RuntimeError):
    """The web viewer could not be served (the message names the port or the binary)."""


def rerun_binary() -> Path:
    """The ``rerun`` executable inside the rerun-sdk wheel (``rerun_cli/rerun``).

    Not ``.venv/bin/rerun``: that is a Python wrapper whose child survives a signal to it.
    """
    override = os.environ.get("RERUN_CLI_PATH")
    if override:
        return Path(override)
    import importlib.util

    spec = importlib.util.find_spec("rerun_cli")  # located, not imported: it has no types
    if spec is None or spec.origin is None:
        raise WebViewerError("the rerun_cli package (part of rerun-sdk) is not installed")
    return Path(spec.origin).with_name("rerun")


def free_port(host: str) -> int:
    """A TCP port free on ``host`` now (the kernel's pick; closed again at once)."""
    with socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET) as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])


def _url_host(host: str) -> str:
    """The host name a browser should use for a server bound to ``host``."""
    if host in ("0.0.0.0", "::"):
        return socket.gethostname()  # every interface: the machine's name reaches one of them
    return f"[{host}]" if ":" in host else host


def _die_with_parent() -> None:  # in the child, before exec
    with contextlib.suppress(OSError, AttributeError):
        ctypes.CDLL(None, use_errno=True).prctl(_PR_SET_PDEATHSIG, signal.SIGTERM)


@dataclass
class WebViewer:
    """A running ``rerun --serve-web``: where the observer logs to and the URL a browser opens."""

    proc: subprocess.Popen[bytes]
    host: str
    web_port: int
    grpc_port: int
    log_path: Path

    @property
    def grpc_url(self) -> str:
        """Where the observer (on this machine) sends its recording."""
        local = LOOPBACK if self.host in ("0.0.0.0", "::") else _url_host(self.host)
        return f"rerun+http://{local}:{self.grpc_port}/proxy"

    @property
    def url(self) -> str:
        """The page to open: the viewer, told where its data is (``?url=``)."""
        h = _url_host(self.host)
        data = f"rerun+http://{h}:{self.grpc_port}/proxy"
        return f"http://{h}:{self.web_port}/?url={quote(data, safe='')}"

    def alive(self) -> bool:
        return self.proc.poll() is None

    def log_tail(self, n: int = 2000) -> str:
        try:
            return self.log_path.read_text(errors="replace")[-n:]
        except OSError:
            return ""

    def close(self) -> None:
        """End the server by its pid: TERM, then KILL after 5 s; reaped either way."""
        if self.proc.poll() is None:
            for sig, wait in ((signal.SIGTERM, 5.0), (signal.SIGKILL, 5.0)):
                with contextlib.suppress(ProcessLookupError):
                    os.kill(self.proc.pid, sig)
                try:
                    self.proc.wait(timeout=wait)
                    break
                except subprocess.TimeoutExpired:
                    continue
        with contextlib.suppress(OSError):
            self.log_path.unlink()


def listening_ports(pid: int) -> set[int] | None:
    """TCP ports process ``pid`` listens on (Linux /proc), or None where /proc cannot say.

    Readiness is "our child listens on both ports", not "something accepts there": a server
    that lost the race for a port exits, but another process would still answer on it.
    """
    try:
        inodes = {
            os.readlink(f"/proc/{pid}/fd/{fd}")[8:-1]
            for fd in os.listdir(f"/proc/{pid}/fd")
            if os.readlink(f"/proc/{pid}/fd/{fd}").startswith("socket:[")
        }
    except OSError:
        return None
    ports: set[int] = set()
    for table in ("tcp", "tcp6"):
        try:
            rows = Path(f"/proc/{pid}/net/{table}").read_text().splitlines()[1:]
        except OSError:
            continue
        for row in rows:
            f = row.split()
            if len(f) > 9 and f[3] == "0A" and f[9] in inodes:  # 0A = LISTEN
                ports.add(int(f[1].rsplit(":", 1)[1], 16))
    return ports


def _accepts(host: str, port: int) -> bool:
    target = LOOPBACK if host in ("0.0.0.0", "::") else host
    try:
        with socket.create_connection((target, port), timeout=0.5):
            return True
    except OSError:
        return False


def _ready(viewer: WebViewer) -> bool:
    ports = listening_ports(viewer.proc.pid)
    if ports is not None:
        return {viewer.web_port, viewer.grpc_port} <= ports
    return _accepts(viewer.host, viewer.web_port) and _accepts(viewer.host, viewer.grpc_port)


def serve(
    host: str = LOOPBACK,
    web_port: int = 0,
    grpc_port: int = 0,
    memory_limit: str = "1GiB",
    timeout: float = START_TIMEOUT_S,
) -> WebViewer:
    """Start the web viewer on ``host``; port 0 = a free one. Returns once both ports accept.

    Raises WebViewerError naming the port (or the binary) when it cannot start.
    """
    binary = rerun_binary()
    if not binary.is_file():
        raise WebViewerError(f"no rerun binary at {binary} (is rerun-sdk installed?)")
    try:
        web_port = web_port or free_port(host)
        grpc_port = grpc_port or free_port(host)
    except OSError as exc:
        raise WebViewerError(f"cannot bind --web-host {host}: {exc}") from None
    if web_port == grpc_port:
        raise WebViewerError(f"--web-port and --grpc-port are both {web_port}")
    cmd = [
        str(binary),
        "--serve-web",
        "--bind",
        host,
        "--port",
        str(grpc_port),
        "--web-viewer-port",
        str(web_port),
        "--server-memory-limit",
        memory_limit,
    ]
    if host != LOOPBACK and host != "localhost":
        # the proxy answers CORS for localhost and rerun.io only; a page opened by another
        # name (the host's) comes from http://<that name>:<web port>
        cmd += ["--cors-allow-origin", f"http://*:{web_port}"]
    fd, log_name = tempfile.mkstemp(prefix="zfleet-webviewer-", suffix=".log")
    env = dict(os.environ, RERUN_ANALYTICS=os.environ.get("RERUN_ANALYTICS", "0"), NO_COLOR="1")
    with os.fdopen(fd, "wb") as log_file:
        proc = subprocess.Popen(
            cmd,
            stdin=subprocess.DEVNULL,
            stdout=log_file,
            stderr=subprocess.STDOUT,
            env=env,
            start_new_session=True,
            preexec_fn=_die_with_parent,
        )
    viewer = WebViewer(proc, host, web_port, grpc_port, Path(log_name))
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            tail = viewer.log_tail()
            viewer.close()
            used = " (a port is in use)" if "in use" in tail else ""
            raise WebViewerError(
                f"rerun --serve-web on {host} web port {web_port}, gRPC port "
                f"{grpc_port} exited with {proc.returncode}{used}: "
                f"{tail.strip().splitlines()[-1] if tail.strip() else ''}"
            )
        if _ready(viewer):
            return viewer
        time.sleep(0.1)
    viewer.close()
    raise WebViewerError(
        f"rerun --serve-web on {host} did not accept on web port {web_port} "
        f"and gRPC port {grpc_port} within {timeout:g} s"
    )
