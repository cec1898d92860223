"""Scenario errors: one line naming the source (file or ``--set`` override), field and value.

A check raises :class:`Bad` (a field path and the problem); the loader turns it into a
:class:`ScenarioError` naming whichever source set that field: the most specific override on
the path (:func:`source_of`), else the file.
"""

from __future__ import annotations

from zfleet.middleware.dds import gate

# (field path an override set, its label: "--set vehicles.auv1.tau=0.2" or "--duration 5")
Overrides = list[tuple[gate.Path, str]] | tuple[()]


class ScenarioError(ValueError):
    """A scenario problem, already phrased as 'FILE: field PATH: problem'."""


class Bad(Exception):
    """A problem at a field path (turned into a ScenarioError with the right label)."""

    def __init__(self, path: gate.Path, problem: str) -> None:
        super().__init__(problem)
        self.path, self.problem = path, problem


def short(text: str) -> str:
    """``text`` cut to a readable length for an error line."""
    return text if len(text) <= 80 else f"{text[:60]}... ({len(text)} characters)"


def source_of(path: gate.Path, overrides: Overrides) -> str | None:
    """The label of the most specific override on ``path`` (or under it)."""
    best: tuple[int, str] | None = None
    for set_path, assignment in overrides:
        n = min(len(set_path), len(path))
        if n and set_path[:n] == path[:n] and (best is None or len(set_path) >= best[0]):
            best = (len(set_path), assignment)
    return best[1] if best else None
