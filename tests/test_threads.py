"""Threads of the middleware (docs/ARCHITECTURE.md "Threads", issue 9): direct callbacks run on
Zenoh's receive thread, no thread per subscription, closing a node under load does not deadlock,
and ZFLEET_ZENOH_OVERRIDES reaches every session."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
import threading

import pytest

from zfleet.middleware.dds.pubsub import Node
from zfleet.middleware.dds.qos import LATCHED
from zfleet.middleware.dds.session import OVERRIDES_ENV, RUNTIME, make_config, open_session
from zfleet.middleware.fleet.messages import SharedState
from zfleet.middleware.fleet.topics import TABLE6

from .conftest import wait_until


def _st(k: int, who: str = "a") -> SharedState:
    return SharedState(k=k, t=k * 0.01, id=who, position=(0.0, 0.0, 0.0), velocity=(0.0, 0.0, 0.0))


@pytest.mark.system
def test_many_subscriptions_add_no_threads(fleet):
    client, _ = fleet
    node = client("many", callbacks="direct")
    before = threading.active_count()
    got: list[int] = []
    for i in range(40):
        node.subscriber(f"zfleet/t/thr/{i}", SharedState, TABLE6, lambda m, _k: got.append(m.k))
    pub = client("many-pub").publisher("zfleet/t/thr/7", TABLE6)
    assert wait_until(lambda: (pub.put(_st(1)), bool(got))[1], timeout=10.0)
    # zenoh-python's indirect callbacks would have started 40 Python threads
    assert threading.active_count() - before < 5


@pytest.mark.system
def test_direct_callback_runs_on_a_zenoh_thread(fleet):
    client, _ = fleet
    where: list[str] = []
    node = client("where", callbacks="direct")
    node.subscriber(
        "zfleet/t/thr/where",
        SharedState,
        TABLE6,
        lambda _m, _k: where.append(threading.current_thread().name),
    )
    pub = client("where-pub").publisher("zfleet/t/thr/where", TABLE6)
    assert wait_until(lambda: (pub.put(_st(1)), bool(where))[1], timeout=10.0)
    assert where[0] != threading.main_thread().name
    assert not where[0].startswith("zfleet")


_CLOSE_UNDER_LOAD = textwrap.dedent("""
    import sys, threading, time
    from zfleet.middleware.fleet.messages import SharedState
    from zfleet.middleware.dds.pubsub import Node
    from zfleet.middleware.dds.qos import LATCHED
    from zfleet.middleware.fleet.topics import TABLE6
    from zfleet.middleware.dds.session import open_router, open_session

    router, eps = open_router()
    flood_session = open_session("client", connect=eps)
    flood = Node(flood_session, "flood")
    pub = flood.publisher("zfleet/t/close/data", TABLE6)
    stop = threading.Event()
    def spam():
        k = 0
        while not stop.is_set():
            k += 1
            pub.put(SharedState(k=k, t=0.0, id="f", position=(0.0, 0.0, 0.0),
                                velocity=(0.0, 0.0, 0.0)))
            if k % 50 == 0:  # liveliness traffic too: tokens come and go
                flood.session.liveliness().declare_token(f"zfleet/t/close/tok/{k}").undeclare()
    spammer = threading.Thread(target=spam, daemon=True)
    for round_ in range(int(sys.argv[1])):
        node = Node(open_session("client", connect=eps), f"victim{round_}",
                    callbacks="direct")
        got = []
        node.subscriber("zfleet/t/close/data", SharedState, TABLE6, lambda m, _k: got.append(1))
        node.liveliness("zfleet/t/close/tok/*", lambda _k, _up: got.append(2))
        node.publisher("zfleet/t/close/latched", LATCHED).put(
            SharedState(k=1, t=0.0, id="v", position=(0.0, 0.0, 0.0), velocity=(0.0, 0.0, 0.0)))
        if round_ == 0:
            spammer.start()
        deadline = time.monotonic() + 10
        while not got and time.monotonic() < deadline:
            time.sleep(0.01)
        node.close()  # advanced publisher + direct callbacks in flight
    stop.set()
    spammer.join(5)
    flood.close()
    router.close()
    print("closed", flush=True)
""")


@pytest.mark.system
def test_close_under_load_does_not_deadlock(tmp_path):
    """An advanced publisher's undeclare holds the GIL while it waits on Zenoh's runtime; with
    all of Zenoh on one worker (the first attempt) this hung as soon as a direct callback was
    waiting for the GIL. Ten closes under a flood of samples and tokens must all finish.
    (Checked by hand: with that layout and the old close order this script hangs; either fix
    alone lets it finish.)"""
    script = tmp_path / "close_under_load.py"
    script.write_text(_CLOSE_UNDER_LOAD)
    env = {k: v for k, v in os.environ.items() if k != "ZENOH_RUNTIME"}
    try:
        out = subprocess.run(
            [sys.executable, str(script), "10"], capture_output=True, text=True, timeout=90, env=env
        )
    except subprocess.TimeoutExpired:
        pytest.fail("Node.close deadlocked under load (no exit within 90 s)")
    assert out.returncode == 0, out.stderr[-2000:]
    assert "closed" in out.stdout


@pytest.mark.system
def test_thread_callbacks_are_the_default_and_bad_modes_are_refused(fleet):
    client, eps = fleet
    where: list[str] = []
    node = client("default-mode")
    assert node.callbacks == "thread"
    node.subscriber(
        "zfleet/t/thr/mode",
        SharedState,
        TABLE6,
        lambda _m, _k: where.append(threading.current_thread().name),
    )
    pub = client("mode-pub").publisher("zfleet/t/thr/mode", TABLE6)
    assert wait_until(lambda: (pub.put(_st(1)), bool(where))[1], timeout=10.0)
    session = open_session("client", connect=eps)
    try:
        with pytest.raises(ValueError, match="callbacks='inline'"):
            Node(session, "bad-mode", callbacks="inline")  # type: ignore[arg-type]
    finally:
        session.close()


@pytest.mark.system
def test_runtime_layout_is_applied_to_children_and_overridable():
    code = (
        "import os; from zfleet.middleware.dds.session import open_session; "
        "s = open_session('peer'); print(os.environ['ZENOH_RUNTIME']); s.close()"
    )
    env = {k: v for k, v in os.environ.items() if k != "ZENOH_RUNTIME"}
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=60, env=env
    )
    assert out.stdout.strip() == RUNTIME
    env["ZENOH_RUNTIME"] = "(app: (worker_threads: 2))"
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=60, env=env
    )
    assert out.stdout.strip() == "(app: (worker_threads: 2))"


@pytest.mark.unit
def test_overrides_from_the_environment(monkeypatch):
    monkeypatch.setenv(OVERRIDES_ENV, '{"transport/link/tx/lease": 45000}')
    assert make_config().get_json("transport/link/tx/lease") == "45000"
    # explicit overrides still win
    cfg = make_config(overrides={"transport/link/tx/lease": 20000})
    assert cfg.get_json("transport/link/tx/lease") == "20000"


@pytest.mark.unit
@pytest.mark.parametrize("bad", ["[1, 2]", "{not json", '{"no/such/key": 1}'])
def test_bad_overrides_name_the_variable(monkeypatch, bad):
    monkeypatch.setenv(OVERRIDES_ENV, bad)
    with pytest.raises(ValueError) as err:
        make_config()
    text = str(err.value)
    assert OVERRIDES_ENV in text or "no/such/key" in text


@pytest.mark.system
def test_latched_reader_still_gets_history(fleet):
    """Advanced subscribers keep the indirect callback: late joiners still get the cache."""
    client, _ = fleet
    pub = client("latch-w").publisher("zfleet/t/thr/latched", LATCHED)
    pub.put(_st(5))
    got: list[int] = []
    client("latch-r").subscriber(
        "zfleet/t/thr/latched", SharedState, LATCHED, lambda m, _k: got.append(m.k)
    )
    assert wait_until(lambda: got == [5], timeout=10.0)
