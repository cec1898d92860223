"""Shared helpers for multi-process tests: free ports, bounded waits, pid checks; the
``unit`` / ``system`` markers (an unmarked test is ``system``; a ``unit`` test that opens a
Zenoh session or starts a process fails, naming what it did)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest
import zenoh

from zfleet.middleware.dds.pubsub import Node
from zfleet.middleware.dds.session import open_router, open_session

ZFLEET = [sys.executable, "-m", "zfleet.launch.cli"]


@pytest.hookimpl(tryfirst=True)  # before -m selects on the markers
def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    for item in items:
        unit, system = item.get_closest_marker("unit"), item.get_closest_marker("system")
        if unit and system:
            raise pytest.UsageError(f"{item.nodeid}: marked both unit and system")
        if not unit and not system:
            item.add_marker(pytest.mark.system)


class _NotUnit(AssertionError):
    pass


def _refuse(what: str) -> object:
    def refused(*args: object, **kwargs: object) -> object:
        raise _NotUnit(f"a unit test {what}: mark it system (pytest.mark.system)")

    return refused


@pytest.hookimpl(wrapper=True)
def pytest_runtest_call(item: pytest.Item) -> object:
    """A ``unit`` test runs with Zenoh sessions and child processes refused."""
    if item.get_closest_marker("unit") is None:
        return (yield)
    saved = zenoh.open, subprocess.Popen.__init__, os.fork
    zenoh.open = _refuse("opened a Zenoh session")
    subprocess.Popen.__init__ = _refuse("started a process")
    os.fork = _refuse("forked")
    try:
        return (yield)
    finally:
        zenoh.open, subprocess.Popen.__init__, os.fork = saved


def pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    # a zombie is dead for our purposes
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split()[2] != "Z"
    except FileNotFoundError:
        return False


def run_zfleet(args: list[str], timeout: float, **kw: object) -> subprocess.CompletedProcess:
    return subprocess.run([*ZFLEET, *args], capture_output=True, text=True, timeout=timeout, **kw)  # type: ignore[arg-type]


def assert_no_orphans(run_dir: Path) -> None:
    pids = json.loads((run_dir / "pids.json").read_text())
    alive = {name: pid for name, pid in pids.items() if pid_alive(pid)}
    for pid in alive.values():  # clean up before failing
        os.kill(pid, 9)
    assert not alive, f"processes left behind: {alive}"


@pytest.fixture
def fleet():
    """An in-process router and a factory of client Nodes connected to it: (client, endpoints)."""
    router, eps = open_router()
    nodes = []

    def client(name, **kw):
        n = Node(open_session("client", connect=eps), name, **kw)
        nodes.append(n)
        return n

    yield client, eps
    for n in nodes:
        n.close()
    router.close()


def wait_until(pred, timeout=5.0):
    """Poll pred() every 10 ms for up to ``timeout`` s; its last value."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(0.01)
    return pred()
