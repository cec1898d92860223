"""Runs tell the truth (issue 18): ``complete: true`` only when every tick had its agents and
router, else ``complete: false`` with a ``failure`` and a non-zero exit; an output error ends
the run within seconds with exit 1 and one line, marks the folder PARTIAL, and leaves no
process behind. Disk full and read-only folders are real tmpfs mounts the tests make."""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import threading
import time
from pathlib import Path

import pytest

from zfleet.world.outputs import PARTIAL_NAME

from .conftest import ZFLEET, assert_no_orphans, pid_alive, run_zfleet

pytestmark = pytest.mark.system

POINT = ["--set", "models.uav=point", "--set", "models.auv=point"]
needs_root = pytest.mark.skipif(os.geteuid() != 0, reason="mounting a tmpfs needs root")


@contextlib.contextmanager
def tmpfs(where: Path, size: str = "64k", readonly: bool = False):
    """A tmpfs of ``size`` mounted on ``where`` (read-only if asked); always unmounted."""
    where.mkdir(parents=True, exist_ok=True)
    opts = f"size={size}" + (",ro" if readonly else "")
    subprocess.run(["mount", "-t", "tmpfs", "-o", opts, "tmpfs", str(where)], check=True)
    try:
        yield where
    finally:
        subprocess.run(["umount", "-l", str(where)], check=False)


def _procs_mentioning(text: str) -> list[int]:
    """Pids of live processes whose command line mentions ``text`` (a run's unique path)."""
    out = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit() or int(d.name) == os.getpid():
            continue
        try:
            cmd = (d / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
        except OSError:
            continue
        if text in cmd and pid_alive(int(d.name)):
            out.append(int(d.name))
    return out


def _assert_nothing_left(text: str) -> None:
    left = _procs_mentioning(text)
    for pid in left:  # clean up before failing
        with contextlib.suppress(ProcessLookupError):
            os.kill(pid, signal.SIGKILL)
    assert not left, f"processes left behind: {left}"


def _one_line(stderr: str) -> str:
    lines = [x for x in stderr.splitlines() if x.strip()]
    assert "Traceback" not in stderr, stderr
    return lines[-1] if lines else ""


@pytest.mark.parametrize("kind", ["file", "under-a-file", "dev-null"])
def test_bad_out_is_one_line_and_exit_1(tmp_path, kind):
    f = tmp_path / "a-file"
    f.write_text("x")
    out = {"file": f, "under-a-file": f / "run", "dev-null": Path("/dev/null")}[kind]
    t0 = time.monotonic()
    r = run_zfleet(
        ["run", "formation", "--duration", "1", "--out", str(out), "--no-report", *POINT],
        timeout=60,
    )
    assert r.returncode == 1, r.stdout + r.stderr
    assert time.monotonic() - t0 < 30
    lines = [x for x in r.stderr.splitlines() if x.strip()]
    assert len(lines) == 1 and lines[0].startswith("zfleet run: cannot write"), r.stderr
    assert "Traceback" not in r.stderr and "router listening" not in r.stdout
    assert f.read_text() == "x"  # nothing written over the file


@needs_root
def test_read_only_out_is_one_line_and_exit_1(tmp_path):
    with tmpfs(tmp_path / "ro", readonly=True) as ro:
        r = run_zfleet(
            [
                "run",
                "formation",
                "--duration",
                "1",
                "--out",
                str(ro / "run"),
                "--no-report",
                *POINT,
            ],
            timeout=60,
        )
    assert r.returncode == 1, r.stdout + r.stderr
    lines = [x for x in r.stderr.splitlines() if x.strip()]
    assert len(lines) == 1 and "Read-only file system" in lines[0], r.stderr


@needs_root
def test_disk_full_during_the_run_fails_fast_and_marks_partial(tmp_path):
    """64 KB of disk: the world's first spooled chunk of samples does not fit. The run ends
    within seconds, exit 1, one error line from the world, PARTIAL, no process left."""
    with tmpfs(tmp_path / "small") as disk:
        out = disk / "run"
        t0 = time.monotonic()
        r = run_zfleet(
            ["run", "formation", "--duration", "60", "--out", str(out), "--no-report", *POINT],
            timeout=180,
        )
        wall = time.monotonic() - t0
        _assert_nothing_left(str(out))
        assert r.returncode == 1, r.stdout[-3000:] + r.stderr[-3000:]
        assert "Traceback" not in r.stdout + r.stderr
        errors = [x for x in r.stdout.splitlines() if "ERROR" in x and "[world" in x]
        assert any("No space left on device" in x for x in errors), r.stdout[-3000:]
        assert (out / PARTIAL_NAME).exists()
        assert (
            not (out / "metrics.json").exists()
            or not json.loads((out / "metrics.json").read_text())["complete"]
        )
        assert "zfleet: failed: world (exit 1)" in r.stderr
    assert wall < 60, wall  # 60 s of sim time would take longer: it stopped at the error


@needs_root
def test_disk_full_writing_pids_json_ends_the_run(tmp_path):
    """The disk fills up just before pids.json (the issue: `zfleet run` then hung for ever,
    deaf to SIGTERM, its router session never closed). Now: exit 1 within seconds, one line,
    every child stopped."""
    with tmpfs(tmp_path / "small") as disk:
        (disk / "filler").write_bytes(b"\0" * (15 * 4096))  # one 4 KB page left
        out = disk / "run"
        t0 = time.monotonic()
        r = run_zfleet(
            ["run", "formation", "--duration", "60", "--out", str(out), "--no-report", *POINT],
            timeout=120,
        )
        wall = time.monotonic() - t0
        _assert_nothing_left(str(out))
        assert (out / "scenario.toml").is_file()
        pids = out / "pids.json"
        assert not pids.exists() or pids.stat().st_size == 0  # it never fitted
        assert (out / PARTIAL_NAME).exists()
    assert r.returncode == 1, r.stdout[-3000:] + r.stderr[-3000:]
    last = _one_line(r.stderr)
    assert "pids.json: No space left on device" in last, r.stderr
    assert wall < 60, wall


def _start(args: list[str]) -> tuple[subprocess.Popen, list[str]]:
    p = subprocess.Popen(
        [*ZFLEET, *args], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True
    )
    lines: list[str] = []
    threading.Thread(target=lambda: lines.extend(iter(p.stdout.readline, "")), daemon=True).start()
    return p, lines


def _wait_running(p: subprocess.Popen, lines: list[str], timeout: float = 120) -> None:
    end = time.monotonic() + timeout
    while time.monotonic() < end and not any("rtf" in x for x in lines) and p.poll() is None:
        time.sleep(0.2)
    assert any("rtf" in x for x in lines), "".join(lines)[-3000:]


def test_killed_parent_router_gives_an_incomplete_run(tmp_path):
    """SIGKILL the `zfleet run` parent (it holds the router): the world notices the router
    is gone, stops, and writes complete: false with the reason; everyone exits."""
    out = tmp_path / "run"
    p, lines = _start(
        ["run", "formation", "--duration", "600", "--out", str(out), "--no-report", *POINT]
    )
    try:
        _wait_running(p, lines)
        pids = json.loads((out / "pids.json").read_text())
        p.kill()
        p.wait(timeout=10)
        end = time.monotonic() + 60
        while time.monotonic() < end and any(pid_alive(x) for x in pids.values()):
            time.sleep(0.2)
        still = {n: x for n, x in pids.items() if pid_alive(x)}
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
    assert_no_orphans(out)
    assert not still, still
    m = json.loads((out / "metrics.json").read_text())
    assert m["complete"] is False, m.get("failure")
    assert "router gone" in m["failure"], m["failure"]
    assert 0 < m["ticks"] < 60000


def test_a_fake_world_token_never_yields_a_complete_lie(tmp_path):
    """A second world token, declared and undeclared on the fleet's router. If the agents
    take it for their world and quit, the run says so (complete: false, failure, exit != 0);
    if they ignore it, the run completes (exit 0). It never reports complete: true over ticks
    that had no agents."""
    from zfleet.middleware.dds.session import open_session

    out = tmp_path / "run"
    p, lines = _start(
        ["run", "formation", "--duration", "12", "--out", str(out), "--no-report", *POINT]
    )
    try:
        _wait_running(p, lines)
        ep = next(x for x in lines if "router listening on" in x).split()[4]
        s = open_session("client", connect=[ep])
        try:
            tok = s.liveliness().declare_token("@zfleet/default/alive/world/fake")
            time.sleep(0.5)
            tok.undeclare()
            time.sleep(0.5)
        finally:
            s.close()
        code = p.wait(timeout=180)
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
    assert_no_orphans(out)
    text = "".join(lines)
    m = json.loads((out / "metrics.json").read_text())
    if "world went away" in text:
        assert m["complete"] is False and "agents lost" in m["failure"], m["failure"]
        assert code != 0
    else:
        assert m["complete"] is True and code == 0, text[-3000:]
