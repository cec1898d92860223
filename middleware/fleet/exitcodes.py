"""The exit codes of every zfleet process and verb (one definition; README "Exit codes")."""

from __future__ import annotations

import enum


class ExitCode(enum.IntEnum):
    """What a zfleet process's exit status means."""

    OK = 0
    FAILED = 1  # a process failed, or the run is not complete
    USAGE = 2  # bad input: a scenario, a flag, a key expression, a payload
    WORLD_LOST = 3  # an agent lost its world
    START_TIMEOUT = 4  # the world's agents never came up
    INTERRUPTED = 130  # SIGINT / SIGTERM (128 + SIGINT, the shell's convention)
