"""Node tokens: which process a Zenoh id belongs to, for the tools (``zfleet node list``).

Every :class:`~zfleet.middleware.dds.pubsub.Node` declares a liveliness token
``@zfnode/<name>/<host>/<pid>/<zid>``: its name, the host and pid of its process, and the Zenoh
id of its session, which starts every entity id in QoS events and discovery tokens. A tool that
watches ``@zfnode/**`` can then name "auv1 on host h, pid 1234" where Zenoh would say
``5f0c...``. The token goes away with the process (liveliness), so the list is also a liveness
view. It is metadata only: no payload, nothing the fleet waits for.
"""

from __future__ import annotations

import os
import re
import socket

import msgspec

NODE_ROOT = "@zfnode"
WATCH_NODES = f"{NODE_ROOT}/**"
_UNSAFE = re.compile(r"[^A-Za-z0-9._-]")


class NodeInfo(msgspec.Struct, frozen=True):
    """What a node token says of its process."""

    name: str
    host: str
    pid: int
    zid: str

    @property
    def role(self) -> str:
        """The node's role, from its name (the fleet's naming: docs/ARCHITECTURE.md)."""
        return role_of(self.name)


def role_of(name: str) -> str:
    if name == "world":
        return "world"
    if name == "launcher":
        return "router"
    if name.startswith(("topic-", "chaos", "node-", "record", "play")):
        return "tool"
    if name.startswith("observe"):
        return "observer"
    if name.startswith("agents-"):
        return "agent host"
    if name.startswith("bridge"):
        return "bridge"
    return "agent"


def _chunk(text: str) -> str:
    return _UNSAFE.sub("_", text) or "_"


def node_token(name: str, zid: str, host: str | None = None, pid: int | None = None) -> str:
    """The token key of a node of this process (``host``/``pid`` default to this process)."""
    host = host if host is not None else socket.gethostname()
    pid = pid if pid is not None else os.getpid()
    return f"{NODE_ROOT}/{_chunk(name)}/{_chunk(host)}/{pid}/{_chunk(zid)}"


def parse_node_token(key: str) -> NodeInfo:
    """The :class:`NodeInfo` of a node token; ValueError if ``key`` is not one."""
    parts = key.split("/")
    if len(parts) != 5 or parts[0] != NODE_ROOT or not parts[3].isdigit():
        raise ValueError(f"not a node token: {key!r}")
    return NodeInfo(name=parts[1], host=parts[2], pid=int(parts[3]), zid=parts[4])


def name_of(entity_id: str, nodes: dict[str, list[NodeInfo]]) -> str:
    """``auv1`` for the entity id ``<zid>.<eid>`` of one of auv1's entities (``nodes``: zid ->
    the nodes on that session); the entity id itself if its session is unknown."""
    zid = entity_id.split(".", 1)[0]
    infos = nodes.get(zid)
    if not infos:
        return entity_id
    return ",".join(sorted(i.name for i in infos))
