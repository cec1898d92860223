"""Slow and frozen readers cost the fleet nothing (issue 18, item 3; middleware/fleet/isolation.py).

Lock-step traffic is sent with congestion BLOCK; without isolation the router forwarded it to a
reader that stopped reading with BLOCK too, and waited for it (a 20 s SIGSTOP froze the tick
counter for 9-10 s). The launcher's router now rewrites what it sends to sessions outside the
fleet to DROP. Checked at the router (a fleet publisher and subscriber, a frozen outsider), and
in a real lock-step run with a frozen ``zfleet/default/**`` subscriber and a ``zfleet topic
echo`` writing into a pipe nobody reads: the per-second tick trace stays flat and the
trajectories are bit-identical to an unobserved run.
"""

from __future__ import annotations

import os
import signal
import statistics
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import msgspec
import numpy as np
import pytest

from tests.conftest import ZFLEET, assert_no_orphans
from tests.live_run import LiveRun
from zfleet.middleware.dds.session import open_router, open_session
from zfleet.middleware.fleet.isolation import (
    fleet_zid,
    new_seed,
    reader_isolation,
    router_overrides,
    session_names,
)
from zfleet.middleware.fleet.keys import FleetKeys
from zfleet.middleware.fleet.messages import ClockTick

# a stall: STALL_S seconds in a row with fewer ticks than STALL_FRACTION of the median's
STALL_S, STALL_FRACTION = 3, 0.15
_READER = """
import sys, time
from zfleet.middleware.dds.session import open_session
s = open_session("client", connect=[sys.argv[1]])
s.declare_subscriber(sys.argv[2], lambda sample: None)
print("ready", flush=True)
time.sleep(600)
"""


@contextmanager
def frozen_reader(endpoint: str, key: str) -> Iterator[subprocess.Popen[str]]:
    """A process subscribed to ``key`` (outside the fleet), stopped with SIGSTOP; yields it
    frozen, then thaws and kills it (by pid)."""
    p = subprocess.Popen(
        [sys.executable, "-c", _READER, endpoint, key], stdout=subprocess.PIPE, text=True
    )
    try:
        assert p.stdout is not None and p.stdout.readline().strip() == "ready"
        time.sleep(0.3)  # its subscription has reached the router
        os.kill(p.pid, signal.SIGSTOP)
        print(f"{time.monotonic():.3f} SIGSTOP reader {p.pid}")
        yield p
    finally:
        os.kill(p.pid, signal.SIGCONT)
        print(f"{time.monotonic():.3f} SIGCONT reader {p.pid}")
        p.kill()
        p.wait(timeout=10)


@pytest.mark.unit
def test_isolation_config_names_the_fleet() -> None:
    seed = new_seed()
    names = session_names(["uav1", "auv1"])
    assert names == ["world", "uav1", "auv1", "host-uav1", "host-auv1"]
    zids = [fleet_zid(seed, n) for n in names]
    assert len(set(zids)) == len(zids) and all(len(z) == 32 and z[0] != "0" for z in zids)
    assert fleet_zid(new_seed(), "world") != zids[0]  # a new run, new ids
    items = reader_isolation(zids)
    # the outsiders' rule first, the fleet's restore second: Zenoh applies them in order
    assert [i["id"] for i in items[:2]] == ["outside-readers-drop", "fleet-readers-block"]
    assert items[0]["overwrite"] == items[1]["qos"] and items[1]["overwrite"] == items[0]["qos"]
    assert "zids" not in items[0] and items[1]["zids"] == sorted(zids)
    with pytest.raises(ValueError):
        reader_isolation([])


@pytest.mark.system
def test_fleet_sessions_take_the_ids_the_router_knows(monkeypatch: pytest.MonkeyPatch) -> None:
    import argparse

    from zfleet.launch.cli import _session
    from zfleet.middleware.fleet.isolation import SEED_ENV

    seed = new_seed()
    router, eps = open_router()
    args = argparse.Namespace(zmode="client", connect=eps, listen=None, zenoh_config=None)
    try:
        monkeypatch.setenv(SEED_ENV, seed)
        for name in ("world", "auv1", "host-auv1"):
            s = _session(args, 10.0, fleet_name=name)
            assert str(s.info.zid()) == fleet_zid(seed, name)
            s.close()
        outside = _session(args)  # a reader (no fleet name) never takes a fleet id
        assert str(outside.info.zid()) not in {fleet_zid(seed, n) for n in session_names(["auv1"])}
        outside.close()
        monkeypatch.delenv(SEED_ENV)  # started by hand: Zenoh's random id
        s = _session(args, 10.0, fleet_name="world")
        assert str(s.info.zid()) != fleet_zid(seed, "world")
        s.close()
    finally:
        router.close()


def _blocked_puts(isolated: bool, n: int = 20_000) -> tuple[float, int]:
    """A fleet publisher's BLOCK puts while an outside reader is frozen: (the longest put in
    s, samples the fleet's own subscriber got)."""
    seed = new_seed()
    router, eps = open_router(
        overrides=router_overrides(seed, ["pub", "sub"]) if isolated else None
    )
    pub = open_session("client", connect=eps, overrides={"id": fleet_zid(seed, "pub")})
    sub = open_session("client", connect=eps, overrides={"id": fleet_zid(seed, "sub")})
    try:
        got: list[int] = []
        sub.declare_subscriber("zfleet/t/**", lambda _s: got.append(1))
        import zenoh

        p = pub.declare_publisher("zfleet/t/x", congestion_control=zenoh.CongestionControl.BLOCK)
        data = b"x" * 1000
        worst = 0.0
        with frozen_reader(eps[0], "zfleet/t/**"):
            for _ in range(n):
                t0 = time.monotonic()
                p.put(data)
                worst = max(worst, time.monotonic() - t0)
            end = time.monotonic() + 10
            while len(got) < n and time.monotonic() < end:
                time.sleep(0.05)
        return worst, len(got)
    finally:
        for s in (pub, sub, router):
            s.close()


@pytest.mark.system
def test_router_gives_readers_outside_the_fleet_a_drop_path() -> None:
    worst, got = _blocked_puts(isolated=True)
    assert got == 20_000  # the fleet's own BLOCK path still loses nothing
    # the negative control: the same router without the rules blocks the publisher (for
    # wait_before_close, 5 s, until it gives up on the frozen reader)
    worst_plain, _ = _blocked_puts(isolated=False)
    assert worst_plain > 1.0, worst_plain
    assert worst < 0.5 < worst_plain, (worst, worst_plain)


def _tick_trace(session: object, keys: FleetKeys, trace: list[tuple[float, int]]) -> None:
    """(arrival time, tick) of every clock sample this session gets. The session is a reader
    outside the fleet itself, so it may miss samples: progress is read from the ticks' k."""
    decode = msgspec.msgpack.Decoder(ClockTick).decode

    def on_clock(sample: Any) -> None:
        payload = sample.payload.to_bytes()
        if payload:  # an empty sample is the writer's heartbeat (docs/QOS.md, No silent loss)
            trace.append((time.monotonic(), decode(payload).k))

    session.declare_subscriber(keys.clock, on_clock)  # type: ignore[attr-defined]


def _per_second(trace: list[tuple[float, int]], start: float, seconds: int) -> list[int]:
    """Ticks the world made in each wall second after ``start``: the advance of the newest k
    seen (robust to samples the tracing reader itself misses)."""
    out: list[int] = []
    last = max((k for t, k in trace if t < start), default=0)
    for i in range(seconds):
        newest = max((k for t, k in trace if t < start + i + 1), default=last)
        out.append(newest - last)
        last = newest
    return out


def _run(out: Path, observed: bool, freeze_s: float = 20.0) -> tuple[list[int], int]:
    """A long lock-step formation run, stopped (SIGTERM) 3 s after a ``freeze_s`` window that
    starts at tick 200: (ticks per wall second over the window, ticks recorded)."""
    keys = FleetKeys("default")
    trace: list[tuple[float, int]] = []
    with LiveRun(["formation", "--duration", "600", "--mode", "lockstep"], out) as run:
        ep = run.endpoint()
        s = open_session("client", connect=[ep])
        echo = None
        try:
            _tick_trace(s, keys, trace)
            end = time.monotonic() + 60
            while len(trace) < 200 and time.monotonic() < end:
                time.sleep(0.02)
            assert len(trace) >= 200, run.text[-3000:]
            start = time.monotonic()
            print(f"{start:.3f} window of {'observed' if observed else 'plain'} {out}")
            if observed:  # echo into a pipe that is never read: it blocks once the pipe fills
                echo = subprocess.Popen(
                    [*ZFLEET, "topic", "echo", f"{keys.root}/**", "--connect", ep],
                    stdout=subprocess.PIPE,
                    stderr=subprocess.DEVNULL,
                )
                with frozen_reader(ep, f"{keys.root}/**"):
                    time.sleep(freeze_s)
            else:
                time.sleep(freeze_s)
            time.sleep(3.0)
            stop = time.monotonic()
            run.proc.send_signal(signal.SIGTERM)
            run.wait(timeout=60)
        finally:
            if echo is not None:
                echo.kill()
                echo.wait(timeout=10)
            s.close()
    assert_no_orphans(out)
    per_second = _per_second(trace, start, int(stop - start))
    ks = {k for t, k in trace if start <= t < stop}
    missed = max(ks) - min(ks) + 1 - len(ks) if ks else 0
    print(f"{'observed' if observed else 'plain'}: the tracing reader missed {missed} ticks")
    n = int(np.load(out / "trajectories.npz")["t"].shape[0])
    return per_second, n


@pytest.mark.system
def test_frozen_and_slow_readers_leave_the_lockstep_run_unchanged(tmp_path: Path) -> None:
    # both runs at once: they share the machine's load, and the test takes one run's time
    results: dict[bool, tuple[list[int], int]] = {}
    errors: list[BaseException] = []

    def one(observed: bool) -> None:
        try:
            results[observed] = _run(tmp_path / ("observed" if observed else "plain"), observed)
        except BaseException as exc:  # re-raised below, in the test's thread
            errors.append(exc)

    threads = [threading.Thread(target=one, args=(o,)) for o in (True, False)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=300)
    if errors:
        raise errors[0]
    (observed, n_obs), (plain, n_plain) = results[True], results[False]
    print(f"ticks per wall second, frozen reader: {observed}; unobserved: {plain}")
    # A stall is seconds in a row without ticks (before the fix: 5-10 at 0). The bar,
    # no second below 80 % of the median, needs an idle machine: with ~8 test sessions on 2
    # cores single seconds of the *unobserved* run dip to 10 % of its median
    # (docs/adr/0001-reader-isolation.md has the traces), so the test looks at 3 s windows.
    med = statistics.median(observed)
    worst = min(sum(observed[i : i + STALL_S]) for i in range(len(observed) - STALL_S + 1))
    assert worst >= STALL_FRACTION * STALL_S * med, (
        f"a stall with a frozen reader: {observed} (unobserved: {plain})"
    )
    a = np.load(tmp_path / "observed" / "trajectories.npz")
    b = np.load(tmp_path / "plain" / "trajectories.npz")
    k = min(n_obs, n_plain) - 20  # the last ticks of an interrupted run are cut short
    assert k > 1000, (n_obs, n_plain)
    for field in ("position", "velocity", "euler"):
        assert np.array_equal(a[field][:k], b[field][:k]), field
