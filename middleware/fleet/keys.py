"""The key-expression scheme of a fleet, in one place.

Every key lives under ``zfleet/<fleet>/``; liveliness tokens live under ``@zfleet/<fleet>/`` so
that a ``zfleet/**`` subscription never matches them (keys starting with ``@`` are hermetic).
"""

from __future__ import annotations

import re
from dataclasses import dataclass

# The characters of a name (fleet, vehicle id, observer): one key-expression chunk, safe in
# file names and logs. Message ids (middleware/fleet/messages.py) use the same set, 1-64 long.
NAME_CHARS = r"A-Za-z0-9_\-"
_NAME = re.compile(f"[{NAME_CHARS}]+").fullmatch  # fullmatch: "$" would allow a final "\n"


def check_name(name: str, what: str = "name") -> str:
    """Return ``name`` if it is a valid single key chunk, else raise ValueError naming it."""
    if not _NAME(name):
        raise ValueError(f"{what} {name!r} must match [A-Za-z0-9_-]+ (one key-expression chunk)")
    return name


@dataclass(frozen=True)
class FleetKeys:
    """Key expressions for one fleet."""

    fleet: str = "default"

    def __post_init__(self) -> None:
        check_name(self.fleet, "fleet")

    @property
    def root(self) -> str:
        return f"zfleet/{self.fleet}"

    @property
    def clock(self) -> str:
        return f"{self.root}/world/clock"

    @property
    def obstacles(self) -> str:
        return f"{self.root}/world/obstacles"

    @property
    def scenario(self) -> str:
        return f"{self.root}/world/scenario"

    @property
    def status(self) -> str:
        return f"{self.root}/world/status"

    @property
    def metrics(self) -> str:
        return f"{self.root}/metrics"

    def state(self, agent: str = "*") -> str:
        return f"{self.root}/state/{agent}"

    def cmd(self, agent: str = "*") -> str:
        return f"{self.root}/cmd/{agent}"

    def shared(self, agent: str = "*") -> str:
        return f"{self.root}/shared/{agent}"

    # A host process's batches (issue 23.1): the world's States for its agents, their
    # Commands, their SharedStates; the last chunk is the host's name (:func:`host_groups`).
    def host_states(self, host: str = "*") -> str:
        return f"{self.root}/batch/states/{host}"

    def host_cmds(self, host: str = "*") -> str:
        return f"{self.root}/batch/cmds/{host}"

    def host_shares(self, host: str = "*") -> str:
        return f"{self.root}/batch/shares/{host}"

    @property
    def chaos(self) -> str:
        """Control key for runtime faults: only the launcher and `zfleet chaos` publish here."""
        return f"{self.root}/control/chaos"

    @property
    def chaos_reply(self) -> str:
        """The world's answer to each runtime fault request (accepted / refused, and why)."""
        return f"{self.root}/world/chaos"

    @property
    def hold(self) -> str:
        """The world's lock-step fault hold (FaultHold) and roster (Roster) go under world/."""
        return f"{self.root}/world/hold"

    @property
    def roster(self) -> str:
        return f"{self.root}/world/roster"

    @property
    def fault_done(self) -> str:
        """The launcher's answer to a hold (FaultDone)."""
        return f"{self.root}/control/fault"

    def roster_ack(self, agent: str = "*") -> str:
        return f"{self.root}/sync/{agent}"

    def external(self, agent: str = "*") -> str:
        """Velocity commands for a leader driven from outside the fleet (VelocityCommand)."""
        return f"{self.root}/ext/{agent}"

    def diag(self, agent: str = "*") -> str:
        return f"{self.root}/diag/{agent}"

    def alive(self, role: str = "*", name: str = "*") -> str:
        """Liveliness token of a process: ``@zfleet/<fleet>/alive/<role>/<name>``."""
        return f"@{self.root}/alive/{role}/{name}"

    @property
    def world_alive(self) -> str:
        """The world's liveliness token. Agents follow this one world: another token under
        ``alive/world/`` (a second world, a test, an attacker) is logged and ignored, never a
        reason to stop."""
        return self.alive("world", "world")

    @staticmethod
    def last_chunk(key: str) -> str:
        """The agent id at the end of ``.../state/<id>``-style keys."""
        return str(key).rsplit("/", 1)[-1]


def host_groups(ids: list[str] | tuple[str, ...], per: int) -> dict[str, list[str]]:
    """Host process name -> the vehicle ids it hosts, ``per`` consecutive ids each, named
    ``agents-0``, ``agents-1``, ...: the one grouping the launcher starts and a batching world
    and host address (``--batch K``)."""
    if per < 1:
        raise ValueError(f"agents per process {per}: must be >= 1")
    return {f"agents-{n}": list(ids[j : j + per]) for n, j in enumerate(range(0, len(ids), per))}
