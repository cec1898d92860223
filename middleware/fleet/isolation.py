"""Readers outside the fleet never slow the fleet down: the router gives them a DROP path
(docs/adr/0001-reader-isolation.md).

Lock-step traffic is RELIABLE + KEEP_ALL, so it is sent with congestion BLOCK, and a Zenoh
router forwards a BLOCK message to *every* matching subscriber with BLOCK: one reader that stops
reading (``zfleet topic echo`` stopped with SIGSTOP, or writing into a pipe nobody reads) fills
its queue, and the router's forwarding of the world's or an agent's messages then waits for it,
up to ``wait_before_close`` (5 s) per message, for the whole fleet.

The router therefore rewrites, per link, the QoS of what it sends (Zenoh's ``qos/network``
overwrite, applied on egress): to the fleet's own sessions, known by the Zenoh ids the launcher
gives them, nothing changes; to every other session, BLOCK becomes DROP at a lower priority, and
a full queue drops that reader's samples instead of stopping the router. Zenoh can select links
by id but not "all links but these", so the rule is two overwrites applied in order:

1. every link: ``block`` + ``data`` -> ``drop`` + ``data_low``;
2. the fleet's links: ``drop`` + ``data_low`` -> ``block`` + ``data`` (exactly what 1 changed:
   the fleet's publishers never use ``data_low``, zfleet sets no priority at all).

Queries get the same two rules on ingress, because a reply travels with its query's QoS
(zenoh >= 1.8): a query from outside the fleet (an observer's late-joining history, a
miss-recovery query) is answered with DROP, so a reader that froze with a query in flight cannot
block the world's replies either.

The fleet's Zenoh ids are derived from a random per-run seed (``ZFLEET_FLEET_SEED``, set by the
launcher for its children) and the session's name (``world``, a vehicle id, ``host-<id>`` for a
shared host session), so the router knows them before any child starts, and a restarted agent
comes back with the same id.
"""

from __future__ import annotations

import hashlib
import os
import secrets
from collections.abc import Iterable
from typing import Any

SEED_ENV = "ZFLEET_FLEET_SEED"
_PRIO_FLEET, _PRIO_OUTSIDE = "data", "data_low"


def new_seed() -> str:
    """A fresh per-run seed (hex): the fleet's Zenoh ids cannot be guessed from outside."""
    return secrets.token_hex(16)


def fleet_zid(seed: str, name: str) -> str:
    """The Zenoh id of the fleet session ``name`` under ``seed``: 32 hex digits (16 bytes)."""
    digest = hashlib.sha256(f"{seed}/{name}".encode()).hexdigest()[:32]
    # Zenoh refuses leading zeros (and so an all-zero id)
    return digest if digest[0] != "0" else "1" + digest[1:]


def host_session_name(first_id: str) -> str:
    """The name of the one session a ``zfleet agents --share-session`` host opens."""
    return f"host-{first_id}"


def session_names(vehicle_ids: Iterable[str]) -> list[str]:
    """Every name a fleet session of a run can have: the world, one per vehicle (an agent on
    its own session) and one per vehicle as the first of a shared host session."""
    ids = list(vehicle_ids)
    return ["world", *ids, *(host_session_name(i) for i in ids)]


def session_overrides(name: str) -> dict[str, Any]:
    """Zenoh config overrides of fleet session ``name``: its id, when the launcher set a seed
    (without one, e.g. a process started by hand, Zenoh picks a random id)."""
    seed = os.environ.get(SEED_ENV)
    return {"id": fleet_zid(seed, name)} if seed else {}


def _item(
    rid: str,
    messages: list[str],
    flow: str,
    match: tuple[str, str],
    into: tuple[str, str],
    zids: list[str] | None = None,
) -> dict[str, Any]:
    item: dict[str, Any] = {
        "id": rid,
        "messages": messages,
        "flows": [flow],
        "qos": {"congestion_control": match[0], "priority": match[1]},
        "overwrite": {"congestion_control": into[0], "priority": into[1]},
    }
    if zids is not None:
        item["zids"] = zids
    return item


def reader_isolation(fleet_zids: Iterable[str]) -> list[dict[str, Any]]:
    """The router's ``qos/network`` section: DROP towards every session but the fleet's."""
    zids = sorted(set(fleet_zids))
    if not zids:
        raise ValueError("reader isolation needs the fleet's zenoh ids")
    fleet, outside = ("block", _PRIO_FLEET), ("drop", _PRIO_OUTSIDE)
    return [
        _item("outside-readers-drop", ["put", "delete"], "egress", fleet, outside),
        _item("fleet-readers-block", ["put", "delete"], "egress", outside, fleet, zids),
        _item("outside-queries-drop", ["query"], "ingress", fleet, outside),
        _item("fleet-queries-block", ["query"], "ingress", outside, fleet, zids),
    ]


def router_overrides(seed: str, vehicle_ids: Iterable[str]) -> dict[str, Any]:
    """Zenoh config overrides of a run's router: :func:`reader_isolation` for its fleet."""
    return {"qos/network": reader_isolation(fleet_zid(seed, n) for n in session_names(vehicle_ids))}
