"""Agents follow the world of their scenario (issue 18): in a plain (non-secure) fleet, another
process declaring and undeclaring ``alive/world/*`` tokens must not make the agents quit.

Before the fix every agent took the undeclared token for its world going away, exited 3, and
the world ran on with uncontrolled vehicles.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import pytest

from tests.conftest import assert_no_orphans
from tests.live_run import LiveRun
from zfleet.middleware.dds.session import open_session
from zfleet.middleware.fleet.keys import FleetKeys

pytestmark = pytest.mark.system


def test_a_second_world_token_is_ignored(tmp_path: Path) -> None:
    keys = FleetKeys("default")
    with LiveRun(["formation", "--duration", "8"], tmp_path / "run") as run:
        ep = run.endpoint()
        s = open_session("client", connect=[ep])
        try:
            ticks: list[int] = []
            s.declare_subscriber(keys.clock, lambda _s: ticks.append(1))
            end = time.monotonic() + 40
            while len(ticks) < 50 and time.monotonic() < end:
                time.sleep(0.05)
            assert len(ticks) >= 50, run.text[-3000:]
            for name in ("impostor", "world-2"):  # a second world comes and goes
                tok = s.liveliness().declare_token(keys.alive("world", name))
                time.sleep(0.5)
                tok.undeclare()
            # a copy of the real world's own token: Zenoh keeps the key alive while one holder
            # is left, so its undeclaration is no event at all
            tok = s.liveliness().declare_token(keys.world_alive)
            time.sleep(0.5)
            tok.undeclare()
            rc = run.wait(timeout=90)
        finally:
            s.close()
    assert rc == 0, run.text[-3000:]
    assert_no_orphans(run.out)
    assert "world went away" not in run.text, run.text[-3000:]
    assert "ignoring world token" in run.text  # logged, not silent
    m = json.loads((run.out / "metrics.json").read_text())
    assert m["complete"] and m["ticks"] == 800, m
    for aid, a in m["per_agent"].items():
        assert a["commands"] == 800 and a["uncontrolled_ticks"] == 0, (aid, a)


def test_a_host_passes_a_foreign_world_token_on_but_does_not_keep_it(fleet) -> None:  # noqa: ANN001

    from tests.conftest import wait_until
    from tests.test_host_feeds import _Sink, host_feeds

    client, _ = fleet
    keys, feeds, _ = host_feeds(client, "feeds2")
    early, late = _Sink(), _Sink()
    feeds.add(early)  # type: ignore[arg-type]
    other = client("other")
    world = client("world")
    world.declare_token(keys.world_alive)
    tok = other.declare_token(keys.alive("world", "impostor"))
    foreign = keys.alive("world", "impostor")
    assert wait_until(
        lambda: (foreign, True) in early.world and (keys.world_alive, True) in early.world,
        timeout=10.0,
    )
    tok.undeclare()
    assert wait_until(lambda: (foreign, False) in early.world, timeout=10.0)
    feeds.add(late)  # type: ignore[arg-type]
    assert late.world == [(keys.world_alive, True)]  # only the scenario's world is replayed
