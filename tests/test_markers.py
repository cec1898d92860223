"""The unit / system markers of tests/conftest.py: the default and the guard of a unit test."""

from __future__ import annotations

import os
import subprocess

import pytest
import zenoh

from . import conftest

pytestmark = pytest.mark.unit


class _Item:
    def __init__(self, *marks: str) -> None:
        self.nodeid = "tests/x.py::test_" + "_".join(marks)
        self.marks = [getattr(pytest.mark, m) for m in marks]

    def get_closest_marker(self, name: str) -> object:
        return next((m for m in self.marks if m.name == name), None)

    def add_marker(self, mark: pytest.MarkDecorator) -> None:
        self.marks.append(mark)


def test_an_unmarked_test_is_system_and_a_marked_one_keeps_its_mark() -> None:
    items = [_Item(), _Item("unit"), _Item("system"), _Item("serial")]
    conftest.pytest_collection_modifyitems(None, items)  # type: ignore[arg-type]
    assert [sorted(m.name for m in i.marks) for i in items] == [
        ["system"],
        ["unit"],
        ["system"],
        ["serial", "system"],
    ]


def test_unit_and_system_together_is_refused() -> None:
    with pytest.raises(pytest.UsageError, match="both unit and system"):
        conftest.pytest_collection_modifyitems(None, [_Item("unit", "system")])  # type: ignore[arg-type]


@pytest.mark.parametrize(
    "act, what",
    [
        (lambda: zenoh.open(zenoh.Config()), "opened a Zenoh session"),
        (lambda: subprocess.run(["true"], check=False), "started a process"),
        (lambda: os.fork(), "forked"),
    ],
)
def test_a_unit_test_may_not_open_sessions_or_start_processes(act: object, what: str) -> None:
    before = zenoh.open, subprocess.Popen.__init__, os.fork
    call = conftest.pytest_runtest_call(_Item("unit"))  # type: ignore[arg-type]
    next(call)
    # (this module is unit too: the refusals seen here must be the inner call's own)
    assert zenoh.open is not before[0] and os.fork is not before[2]
    with pytest.raises(AssertionError, match=what):
        act()  # type: ignore[operator]
    with pytest.raises(StopIteration):
        call.send(None)
    assert (zenoh.open, subprocess.Popen.__init__, os.fork) == before  # put back


def test_a_system_test_is_left_alone() -> None:
    before = zenoh.open, subprocess.Popen.__init__, os.fork
    call = conftest.pytest_runtest_call(_Item("system"))  # type: ignore[arg-type]
    next(call)
    assert (zenoh.open, subprocess.Popen.__init__, os.fork) == before
    with pytest.raises(StopIteration):
        call.send(None)
