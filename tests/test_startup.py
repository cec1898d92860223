"""What a fleet process pays for before its first tick (issue 23: 500 agents' start-up).

`zfleet run` starts the world and one process per agent host; each parses its command line
first. The tool verbs (observe, topic, bag, bridge, ...) are not imported by the parser of a
fleet process (launch/cli.py PROCESS_VERBS), and ``--version`` reads package metadata only when
asked for.
"""

from __future__ import annotations

import subprocess
import sys

import pytest

from zfleet.launch.cli import EXTRA_VERBS, PROCESS_VERBS, build_parser


def _loaded_after(code: str) -> list[str]:
    probe = (
        "import sys\n"
        f"{code}\n"
        f"print(sorted(m for m in {EXTRA_VERBS!r} + ('importlib.metadata',) if m in sys.modules))"
    )
    out = subprocess.run(
        [sys.executable, "-c", probe], capture_output=True, text=True, timeout=60, check=True
    )
    return eval(out.stdout.strip())  # noqa: S307 - our own probe's list of names


@pytest.mark.system
@pytest.mark.parametrize("verb", sorted(PROCESS_VERBS))
def test_a_fleet_process_parser_imports_no_tool_verb(verb: str) -> None:
    assert (
        _loaded_after(f"from zfleet.launch.cli import build_parser; build_parser({verb!r})") == []
    )


@pytest.mark.system
def test_the_full_parser_still_has_every_verb() -> None:
    loaded = _loaded_after("from zfleet.launch.cli import build_parser; build_parser()")
    assert set(EXTRA_VERBS) <= set(loaded)
    verbs = next(a for a in build_parser()._actions if a.dest == "verb").choices
    assert {"observe", "topic", "chaos", "node", "record", "bridge", *PROCESS_VERBS} <= set(verbs)


@pytest.mark.unit
def test_a_process_verb_parses_its_own_flags() -> None:
    args = build_parser("agents").parse_args(
        ["agents", "--ids", "a,b", "--batch", "2", "--scenario", "swarm", "--share-session"]
    )
    assert (args.ids, args.batch, args.share_session) == ("a,b", 2, True)


@pytest.mark.unit
def test_start_up_objects_are_out_of_the_collectors_way():
    """What exists when a fleet process's run begins is frozen: no later collection scans it
    (gc.get_objects lists what the collector still tracks), and a new object is tracked."""
    import gc

    from zfleet.middleware.fleet.startup import freeze_start_up_objects

    made = [[i] for i in range(10_000)]
    try:
        freeze_start_up_objects()
        assert gc.get_freeze_count() >= len(made)
        later = [0]
        tracked = {id(o) for o in gc.get_objects()}
        assert not any(id(x) in tracked for x in made)
        assert id(later) in tracked
    finally:
        gc.unfreeze()
