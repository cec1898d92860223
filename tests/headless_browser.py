"""A headless Chromium driven over the DevTools protocol on a pipe (no websocket library).

``--remote-debugging-pipe`` makes Chromium read CDP commands from fd 3 and write replies and
events to fd 4, each a JSON text ended by a NUL byte. That is enough to open a page, wait real
time for a WebAssembly app (rerun's viewer) to load and render, and take screenshots, which the
one-shot ``--screenshot`` flag cannot do: it shoots at the load event, before the wasm viewer
has drawn anything (measured: the rerun splash logo).
"""

from __future__ import annotations

import base64
import fcntl
import io
import json
import os
import shutil
import subprocess
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

# WebGL without a GPU: SwiftShader through ANGLE. Measured with Chromium 150 (Debian 12) here:
# rerun's viewer renders its 3D view with these flags and also without them (the browser falls
# back to SwiftShader itself; the viewer's top bar says "Software rasterizer"). They are kept
# because Chromium is retiring that automatic fallback: with them a build that no longer
# falls back still renders.
GL_FLAGS = ("--use-angle=swiftshader", "--enable-unsafe-swiftshader", "--ignore-gpu-blocklist")
# A headless page counts as hidden: without these Chromium throttles its timers and frames,
# and the viewer falls further behind the live stream.
PACE_FLAGS = (
    "--disable-background-timer-throttling",
    "--disable-renderer-backgrounding",
    "--disable-backgrounding-occluded-windows",
)
# Offline: every host name except loopback fails to resolve, so a page that reached for the
# internet would show it (a failed request, see ``Browser.offsite``) instead of hanging on it.
OFFLINE_FLAGS = (
    "--host-resolver-rules=MAP * ~NOTFOUND, EXCLUDE localhost, EXCLUDE 127.0.0.1",
    "--no-proxy-server",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
    "--disable-default-apps",
    "--metrics-recording-only",
)


def chromium_binary() -> str | None:
    """Debian's ``chromium`` (``make sysdeps`` installs it), or None."""
    for name in ("chromium", "chromium-browser", "google-chrome"):
        path = shutil.which(name)
        if path:
            return path
    return None


class Browser:
    """One headless Chromium with one page; every request's URL is kept in ``requests``."""

    def __init__(self, binary: str, width: int = 1280, height: int = 800) -> None:
        self._profile = tempfile.mkdtemp(prefix="zfleet-chromium-")
        cmd_r, cmd_w = os.pipe()  # we write commands -> chromium's fd 3
        evt_r, evt_w = os.pipe()  # chromium's fd 4 -> we read replies and events
        # move the child's ends above 10 first, so dup2 onto 3 and 4 cannot clobber one
        child_r = fcntl.fcntl(cmd_r, fcntl.F_DUPFD_CLOEXEC, 10)
        child_w = fcntl.fcntl(evt_w, fcntl.F_DUPFD_CLOEXEC, 10)
        os.close(cmd_r)
        os.close(evt_w)

        def fds_3_and_4() -> None:  # in the child, before exec: dup2 clears close-on-exec
            os.dup2(child_r, 3)
            os.dup2(child_w, 4)

        # close_fds=False: it would close 3 and 4 after the preexec; Python's own fds are
        # close-on-exec anyway (PEP 446), so nothing else leaks into chromium
        self.proc = subprocess.Popen(
            [
                binary,
                "--headless=new",
                "--no-sandbox",
                "--remote-debugging-pipe",
                f"--window-size={width},{height}",
                f"--user-data-dir={self._profile}",
                *GL_FLAGS,
                *PACE_FLAGS,
                *OFFLINE_FLAGS,
                "about:blank",
            ],
            stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
            close_fds=False,
            preexec_fn=fds_3_and_4,
        )
        os.close(child_r)
        os.close(child_w)
        self._w = os.fdopen(cmd_w, "wb", buffering=0)
        self._r = os.fdopen(evt_r, "rb", buffering=0)
        self._next_id = 0
        self._replies: dict[int, dict[str, Any]] = {}
        self._cv = threading.Condition()
        self.requests: list[str] = []
        self.failed: list[tuple[str, str]] = []
        self._urls: dict[str, str] = {}
        self._reader = threading.Thread(target=self._read, name="cdp-read", daemon=True)
        self._reader.start()
        self.session = self._attach(width, height)

    def _read(self) -> None:
        buf = b""
        while True:
            try:
                chunk = self._r.read(65536)
            except (OSError, ValueError):  # ValueError: closed by close() meanwhile
                chunk = b""
            if not chunk:
                with self._cv:
                    self._cv.notify_all()
                return
            buf += chunk
            while b"\0" in buf:
                raw, buf = buf.split(b"\0", 1)
                self._dispatch(json.loads(raw))

    def _dispatch(self, msg: dict[str, Any]) -> None:
        method = msg.get("method")
        if method == "Network.requestWillBeSent":
            p = msg["params"]
            self._urls[p["requestId"]] = p["request"]["url"]
            self.requests.append(p["request"]["url"])
        elif method == "Network.loadingFailed":
            p = msg["params"]
            self.failed.append((self._urls.get(p["requestId"], "?"), p.get("errorText", "")))
        if "id" in msg:
            with self._cv:
                self._replies[msg["id"]] = msg
                self._cv.notify_all()

    def call(
        self, method: str, timeout: float = 30.0, session: str | None = None, **params: Any
    ) -> dict[str, Any]:
        """Send one CDP command and wait for its reply; raises on a protocol error."""
        with self._cv:
            self._next_id += 1
            mid = self._next_id
        msg: dict[str, Any] = {"id": mid, "method": method, "params": params}
        if session or getattr(self, "session", None):
            msg["sessionId"] = session or self.session
        self._w.write(json.dumps(msg).encode() + b"\0")
        deadline = time.monotonic() + timeout
        with self._cv:
            while mid not in self._replies:
                left = deadline - time.monotonic()
                if left <= 0 or self.proc.poll() is not None:
                    raise TimeoutError(f"CDP {method}: no reply (chromium rc={self.proc.poll()})")
                self._cv.wait(min(left, 0.5))
            reply = self._replies.pop(mid)
        if "error" in reply:
            raise RuntimeError(f"CDP {method}: {reply['error']}")
        return reply.get("result", {})

    def _attach(self, width: int, height: int) -> str:
        self.session = ""
        targets = self.call("Target.getTargets")["targetInfos"]
        page = next(t["targetId"] for t in targets if t["type"] == "page")
        sid = self.call("Target.attachToTarget", targetId=page, flatten=True)["sessionId"]
        self.call("Network.enable", session=sid)
        self.call("Page.enable", session=sid)
        self.call(
            "Emulation.setDeviceMetricsOverride",
            session=sid,
            width=width,
            height=height,
            deviceScaleFactor=1,
            mobile=False,
        )
        return sid

    def open(self, url: str) -> None:
        self.call("Page.navigate", url=url)

    def screenshot(self, timeout: float = 30.0) -> tuple[bytes, np.ndarray]:
        """The page as PNG bytes and as an (h, w, 3) uint8 array."""
        from PIL import Image

        reply = self.call("Page.captureScreenshot", timeout=timeout, format="png")
        png = base64.b64decode(reply["data"])
        rgb = np.asarray(Image.open(io.BytesIO(png)).convert("RGB"))
        return png, rgb

    def offsite(self) -> list[str]:
        """Requests to anything but loopback, data: or blob: URLs."""
        local = (
            "http://127.0.0.1",
            "http://localhost",
            "ws://127.0.0.1",
            "ws://localhost",
            "data:",
            "blob:",
            "about:",
            "chrome",
            "devtools:",
        )
        return [u for u in self.requests if not u.startswith(local)]

    def close(self) -> None:
        """End chromium by its pid (TERM, then KILL), then close the pipes."""
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout=10)
        self._reader.join(timeout=5)  # chromium gone: the reader sees EOF
        for f in (self._w, self._r):
            try:
                f.close()
            except OSError:
                pass
        shutil.rmtree(self._profile, ignore_errors=True)


def save(png: bytes, path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(png)
