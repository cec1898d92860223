"""`zfleet observe --web`: rerun's web viewer fed live from a real fleet, seen by a real browser.

A realtime fleet runs; `zfleet observe --web` attaches and prints the viewer's URL; a headless
Chromium (Debian's, `make sysdeps` installs it) opens the URL with every non-loopback host name
made unresolvable, and the test takes screenshots until the 3D view shows the vehicles in their
colours (the UAV orange, the AUVs blue), while the fleet is still running. Run with ``-s`` for
the numbers; the last screenshot is left in the test's tmp folder (web_viewer.png).
"""

from __future__ import annotations

import contextlib
import os
import re
import signal
import subprocess
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from zfleet.launch import webview
from zfleet.launch.observe import AUV_COLOR, UAV_COLOR
from zfleet.middleware.dds.session import open_router

from .conftest import ZFLEET, assert_no_orphans, pid_alive
from .headless_browser import Browser, chromium_binary, save
from .test_observe import ENV, Fleet

BROWSER = chromium_binary()
needs_chromium = pytest.mark.skipif(
    BROWSER is None,
    reason="no chromium on PATH: `make sysdeps` installs Debian's chromium "
    "(as root); without it the web viewer cannot be seen in a browser",
)
WIDTH, HEIGHT = 1280, 800
MIN_PIXELS = 40  # per vehicle colour in the 3D view: a vehicle a few px across, not noise


def hue_pixels(rgb: np.ndarray, color: tuple[int, int, int], tol_deg: float = 12.0) -> int:
    """Pixels of ``color``'s hue, saturated and bright enough not to be grey UI or grid.

    Hue survives the viewer's shading (a lit ellipsoid is darker or lighter, not another hue);
    an exact-RGB match would not.
    """
    from PIL import Image

    hsv = np.asarray(Image.fromarray(rgb).convert("HSV")).astype(np.int16)
    ref = np.asarray(Image.new("RGB", (1, 1), color).convert("HSV")).astype(np.int16)[0, 0]
    tol = round(tol_deg / 360 * 255)
    dh = np.abs(hsv[..., 0] - ref[0])
    dh = np.minimum(dh, 255 - dh)
    return int(np.count_nonzero((dh <= tol) & (hsv[..., 1] > 120) & (hsv[..., 2] > 90)))


def fleet_view(rgb: np.ndarray) -> np.ndarray:
    """The 3D "fleet" view of ``observe.web_blueprint`` (left 3/4, between top and time bar).

    The margins keep the viewer's own chrome out: its top bar (the orange "software
    rasterizer" note), the view's title strip and the collapsed time panel.
    """
    h, w, _ = rgb.shape
    return rgb[70 : h - 70, 10 : int(w * 0.74) - 10]


def _children(pid: int) -> list[int]:
    out: list[int] = []
    with contextlib.suppress(OSError):
        for task in os.listdir(f"/proc/{pid}/task"):
            with open(f"/proc/{pid}/task/{task}/children") as f:
                out += [int(c) for c in f.read().split()]
    return out


class Observer:
    """`zfleet observe --web` in the background, its output drained, the URL parsed."""

    def __init__(self, endpoint: str, fleet: str, extra: list[str]) -> None:
        self.lines: list[str] = []
        self.url = ""
        self._url = threading.Event()
        self.proc = subprocess.Popen(
            [*ZFLEET, "observe", "--connect", endpoint, "--fleet", fleet, "--web", *extra],
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            env=ENV,
        )
        threading.Thread(target=self._drain, daemon=True).start()

    def _drain(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self.lines.append(line)
            m = re.search(r"web viewer: (http://\S+)", line)
            if m:
                self.url = m.group(1)
                self._url.set()

    def wait_url(self, timeout: float = 60.0) -> str:
        assert self._url.wait(timeout), self.output()
        return self.url

    def output(self) -> str:
        return "".join(self.lines)


def _screenshot(browser: Browser) -> tuple[bytes, np.ndarray] | None:
    try:
        return browser.screenshot(timeout=60.0)
    except TimeoutError:
        return None


def _stop(proc: subprocess.Popen, sig: int = signal.SIGTERM, wait: float = 30.0) -> None:
    if proc.poll() is None:
        with contextlib.suppress(ProcessLookupError):
            os.kill(proc.pid, sig)
        try:
            proc.wait(timeout=wait)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=10)


@needs_chromium
@pytest.mark.timeout(360)
def test_browser_shows_the_live_fleet(tmp_path: Path) -> None:
    fleet = Fleet(tmp_path / "run", "web", 300.0, ["--controller", "baseline"])  # SIGINT ends it
    observer: Observer | None = None
    browser: Browser | None = None
    server_pids: list[int] = []
    shots: list[tuple[float, int, int]] = []
    try:
        observer = Observer(fleet.wait_endpoint(), "web", [])
        url = observer.wait_url()
        assert url.startswith("http://127.0.0.1:") and "url=rerun%2Bhttp%3A%2F%2F127.0.0.1" in url
        server_pids = _children(observer.proc.pid)
        assert server_pids, "the observer runs no web viewer server"
        assert BROWSER is not None
        browser = Browser(BROWSER, WIDTH, HEIGHT)
        t0 = time.monotonic()
        browser.open(url)
        png, rgb = b"", np.zeros((HEIGHT, WIDTH, 3), np.uint8)
        deadline = t0 + 150.0
        while time.monotonic() < deadline:
            time.sleep(2.0)
            shot = _screenshot(browser)
            if shot is None:  # a starved browser missed one; the deadline bounds the retries
                continue
            png, rgb = shot
            view = fleet_view(rgb)
            orange, blue = hue_pixels(view, UAV_COLOR), hue_pixels(view, AUV_COLOR)
            shots.append((round(time.monotonic() - t0, 1), orange, blue))
            save(png, tmp_path / f"shot{len(shots):02d}.png")
            if orange >= MIN_PIXELS and blue >= MIN_PIXELS:
                break
        running = fleet.proc.poll() is None  # the screenshot was taken during the run
        save(png, tmp_path / "web_viewer.png")
        # live: the 3D view keeps changing while the fleet moves (poses, trails, links). A
        # starved software-WebGL viewer renders slowly (docs/TOOLS.md), hence the long window.
        first, changed = fleet_view(rgb).astype(np.int16), 0
        live_end = time.monotonic() + 90.0
        while changed < MIN_PIXELS and time.monotonic() < live_end and fleet.proc.poll() is None:
            time.sleep(2.0)
            shot = _screenshot(browser)
            if shot is not None:
                later = fleet_view(shot[1]).astype(np.int16)
                changed = int(np.count_nonzero(np.abs(later - first).max(axis=2) > 30))
                save(shot[0], tmp_path / "web_viewer_later.png")
        offsite, failed = browser.offsite(), {u for u, _ in browser.failed}
        print(
            f"web viewer: {url}\nscreenshots (s after open, orange px, blue px): {shots}\n"
            f"3D view pixels changed after: {changed}\n"
            f"off-site requests (all refused): {offsite}\nscreenshot: "
            f"{tmp_path / 'web_viewer.png'}"
        )
        assert shots and shots[-1][1] >= MIN_PIXELS and shots[-1][2] >= MIN_PIXELS, (
            shots,
            observer.output()[-2000:],
        )
        assert running, fleet.output()[-3000:]
        assert changed >= MIN_PIXELS, f"the 3D view did not change: {changed} px"
        # offline: the page fetched its viewer from the local server; whatever it asked of the
        # internet (fonts, the examples list) was refused by the resolver rule and it rendered
        assert any(
            u.startswith(url.split("/?")[0]) and u.endswith(".wasm") for u in browser.requests
        ), browser.requests
        assert set(offsite) <= failed, (offsite, browser.failed)
    finally:
        if browser is not None:
            browser.close()
        if observer is not None:
            _stop(observer.proc)
        _stop(fleet.proc, signal.SIGINT, wait=60.0)
    assert observer is not None and observer.proc.returncode == 0, observer.output()[-2000:]
    assert not [p for p in server_pids if pid_alive(p)], "the web viewer server outlived it"
    assert_no_orphans(fleet.out)


@pytest.mark.timeout(60)
def test_web_viewer_binds_loopback_and_names_a_taken_port() -> None:
    """The servers listen on 127.0.0.1 only, on the ports they say; a taken port is an error
    naming it; close() leaves no process."""
    a = webview.serve()
    try:
        assert webview.listening_ports(a.proc.pid) >= {a.web_port, a.grpc_port}
        local = set()
        for table in ("tcp", "tcp6"):
            for row in Path(f"/proc/{a.proc.pid}/net/{table}").read_text().splitlines()[1:]:
                f = row.split()
                if f[3] == "0A" and int(f[1].rsplit(":", 1)[1], 16) in (a.web_port, a.grpc_port):
                    local.add(f[1].rsplit(":", 1)[0])
        assert local == {"0100007F"}, local  # 127.0.0.1, little-endian hex; no 0.0.0.0, no ::
        assert a.url == (
            f"http://127.0.0.1:{a.web_port}/?url=rerun%2Bhttp%3A%2F%2F127.0.0.1"
            f"%3A{a.grpc_port}%2Fproxy"
        )
        with pytest.raises(webview.WebViewerError, match=f"web port {a.web_port}.*in use"):
            webview.serve(web_port=a.web_port)
        r = subprocess.run(
            [*ZFLEET, "observe", "--web", "--web-port", "70000"],
            capture_output=True,
            text=True,
            timeout=30,
            env=ENV,
        )
        assert r.returncode == 2 and "--web-port" in r.stderr and "70000" in r.stderr, r.stderr
    finally:
        a.close()
    assert not pid_alive(a.proc.pid)


@pytest.mark.timeout(90)
def test_web_viewer_server_dies_with_a_killed_observer() -> None:
    """SIGKILL leaves the observer no time to clean up; PR_SET_PDEATHSIG still ends the
    server (its own session, so no group signal reaches it otherwise)."""
    router, endpoints = open_router()
    observer = None
    try:
        observer = Observer(endpoints[0], "nobody", ["--duration", "60"])
        url = observer.wait_url()
        servers = _children(observer.proc.pid)
        assert len(servers) == 1 and pid_alive(servers[0]), servers
        port = int(url.split("/?")[0].rsplit(":", 1)[1])
        assert webview.listening_ports(servers[0]) >= {port}
        os.kill(observer.proc.pid, signal.SIGKILL)
        observer.proc.wait(timeout=10)
        end = time.monotonic() + 10
        while time.monotonic() < end and pid_alive(servers[0]):
            time.sleep(0.05)
        alive = pid_alive(servers[0])
        if alive:
            os.kill(servers[0], signal.SIGKILL)
        assert not alive, "the web viewer server outlived its SIGKILLed observer"
    finally:
        if observer is not None:
            _stop(observer.proc)
        router.close()


def test_observe_web_flags_and_the_run_child() -> None:
    """`--web` (and the old `--serve-web`) select the web sink, bound to loopback on free ports
    by default; `zfleet run --observe web` starts its observer child with `--web`."""
    import argparse

    from zfleet.launch.cli import _observers, build_parser

    parser = build_parser()
    for flag in ("--web", "--serve-web"):
        a = parser.parse_args(["observe", flag])
        assert a.web and a.web_host == "127.0.0.1" and a.web_port is None and a.grpc_port is None
    a = parser.parse_args(
        ["observe", "--web", "--web-host", "0.0.0.0", "--web-port", "9090", "--grpc-port", "9876"]
    )
    assert (a.web_host, a.web_port, a.grpc_port) == ("0.0.0.0", 9090, 9876)
    children = _observers(
        argparse.Namespace(observe="web", record=False),
        argparse.Namespace(fleet="f1"),
        Path("/nonexistent"),
    )
    assert children == [("observer", ["observe", "--fleet", "f1", "--web"])]
