"""A snapshot of the fleet's graph for the tools: nodes, writers and readers with their QoS.

Built from two kinds of liveliness tokens, fetched with one liveliness query each: the QoS
discovery tokens of every publisher / subscriber (middleware/dds/discovery.py) and the node tokens
(middleware/dds/nodeinfo.py) that map a Zenoh session id to a process's name, host and pid. What
``zfleet topic list / info`` and ``zfleet node list`` print, and what ``topic echo`` adapts its
reader QoS to.
"""

from __future__ import annotations

from collections import defaultdict
from dataclasses import dataclass, field
from typing import Any

import zenoh

from zfleet.middleware.dds.discovery import DISCOVERY_ROOT, parse_token
from zfleet.middleware.dds.nodeinfo import WATCH_NODES, NodeInfo, name_of, parse_node_token
from zfleet.middleware.dds.qos import (
    Durability,
    History,
    Liveliness,
    Ownership,
    QoSProfile,
    Reliability,
)


@dataclass(frozen=True)
class Endpoint:
    """One publisher (``role == "w"``) or subscriber (``"r"``) seen in discovery."""

    role: str
    entity: str  # "<zid>.<eid>"
    key: str
    qos: QoSProfile
    node: str  # the node's name, or the entity id when its node token is unknown


@dataclass
class Graph:
    """Nodes by Zenoh id, endpoints by key."""

    nodes: dict[str, list[NodeInfo]] = field(default_factory=lambda: defaultdict(list))
    endpoints: list[Endpoint] = field(default_factory=list)

    def writers(self, key: str | None = None) -> list[Endpoint]:
        """Writers whose key intersects ``key`` (all if None)."""
        return [e for e in self.endpoints if e.role == "w" and (key is None or _meets(e.key, key))]

    def readers(self, key: str | None = None) -> list[Endpoint]:
        """Readers whose key expression intersects ``key`` (a ``cmd/*`` reader reads
        ``cmd/auv1``)."""
        return [e for e in self.endpoints if e.role == "r" and (key is None or _meets(e.key, key))]

    def keys(self) -> list[str]:
        """The concrete keys written, and the readers' expressions no writer matches."""
        written = {e.key for e in self.endpoints if e.role == "w"}
        unmatched = {
            e.key
            for e in self.endpoints
            if e.role == "r" and not any(_meets(e.key, k) for k in written)
        }
        return sorted(written | unmatched)

    def name(self, entity_id: str) -> str:
        return name_of(entity_id, self.nodes)


def _meets(a: str, b: str) -> bool:
    try:
        return bool(zenoh.KeyExpr(a).intersects(zenoh.KeyExpr(b)))
    except Exception:  # zenoh.ZError: not a valid key expression
        return a == b


def _token_keys(session: Any, expr: str, timeout: float) -> list[str]:
    out = []
    for reply in session.liveliness().get(expr, timeout=timeout):
        ok = getattr(reply, "ok", None)
        if ok is not None:
            out.append(str(ok.key_expr))
    return out


def snapshot(session: Any, key: str = "**", timeout: float = 1.0, attempts: int = 2) -> Graph:
    """The graph as the tokens tell it now (``key`` filters endpoints by key expression).

    One Zenoh liveliness get can come back partial (docs/ARCHITECTURE.md), so the query is
    repeated ``attempts`` times and the union kept."""
    graph = Graph()
    nodes: dict[str, NodeInfo] = {}
    disc: set[str] = set()
    # All tokens, filtered here: a reader's token holds its key expression (``cmd/*``), which a
    # query for ``cmd/auv1`` would not match.
    expr = f"{DISCOVERY_ROOT}/**"
    for _ in range(max(1, attempts)):
        for tok in _token_keys(session, WATCH_NODES, timeout):
            try:
                info = parse_node_token(tok)
            except ValueError:
                continue
            nodes[tok] = info
        disc.update(_token_keys(session, expr, timeout))
    for info in nodes.values():
        graph.nodes[info.zid].append(info)
    for tok in sorted(disc):
        try:
            role, entity, qos, ekey = parse_token(tok)
        except ValueError:
            continue
        if key == "**" or _meets(ekey, key):
            graph.endpoints.append(Endpoint(role, entity, ekey, qos, graph.name(entity)))
    return graph


def _secs(v: float | None) -> str:
    return "Infinite" if v is None else f"{v:g} s"


def qos_words(q: QoSProfile) -> list[tuple[str, str]]:
    """A profile in DDS / ``ros2 topic info -v`` words: (policy, value) pairs."""
    hist = "KEEP_ALL" if q.history is History.KEEP_ALL else f"KEEP_LAST ({q.depth})"
    own = q.ownership.value if isinstance(q.ownership, Ownership) else str(q.ownership)
    if q.ownership is Ownership.EXCLUSIVE:
        own += f" (strength {q.ownership_strength})"
    liv = q.liveliness.value if isinstance(q.liveliness, Liveliness) else str(q.liveliness)
    return [
        (
            "Reliability",
            q.reliability.value if isinstance(q.reliability, Reliability) else str(q.reliability),
        ),
        ("History (Depth)", hist),
        (
            "Durability",
            q.durability.value if isinstance(q.durability, Durability) else str(q.durability),
        ),
        ("Lifespan", _secs(q.lifespan)),
        ("Deadline", _secs(q.deadline)),
        ("Liveliness", liv),
        ("Liveliness lease duration", _secs(q.lease)),
        ("Ownership", own),
    ]


def qos_summary(q: QoSProfile) -> str:
    """One short line: ``RELIABLE, TRANSIENT_LOCAL, KEEP_LAST (1)`` plus what is not default."""
    words = dict(qos_words(q))
    parts = [words["Reliability"], words["Durability"], words["History (Depth)"]]
    if q.ownership is Ownership.EXCLUSIVE:
        parts.append(words["Ownership"])
    for name in ("Deadline", "Lifespan"):
        if words[name] != "Infinite":
            parts.append(f"{name.lower()} {words[name]}")
    return ", ".join(parts)


def adapted_reader_qos(writers: list[Endpoint], base: QoSProfile) -> QoSProfile:
    """The reader profile ``topic echo`` uses when the user gave none, as ``ros2 topic echo``
    adapts to its publishers: TRANSIENT_LOCAL (with the largest writer depth) when every writer
    is, RELIABLE when every writer is; otherwise ``base``. Never a profile that some writer
    would be incompatible with."""
    if not writers:
        return base
    q = base
    if all(w.qos.durability is Durability.TRANSIENT_LOCAL for w in writers):
        depth = max(w.qos.depth for w in writers)
        q = q.replace(
            durability=Durability.TRANSIENT_LOCAL, history=History.KEEP_LAST, depth=max(depth, 1)
        )
    if all(w.qos.reliability is Reliability.RELIABLE for w in writers):
        q = q.replace(reliability=Reliability.RELIABLE)
    if all(w.qos.ownership is Ownership.EXCLUSIVE for w in writers):
        q = q.replace(ownership=Ownership.EXCLUSIVE)
    return q
