"""Zenoh access control for a fleet: who may put on which key (the router enforces it).

Model (default deny, explicit allow; see docs/SECURITY.md):

* every principal may *read*: declare (liveliness) subscribers, send queries and liveliness
  queries (ingress), and receive puts, deletes, replies, tokens and queries (egress) on the
  fleet's keys;
* a principal may *write* (put, delete, declare a queryable, reply, declare a liveliness token)
  only on the keys it owns, plus the ``<key>/@adv/**`` sub-keys the advanced publisher of each
  such key uses for its cache and heartbeats;
* the world owns ``world/**``, ``state/*`` and ``metrics`` and its token ``alive/world/world``;
  agent ``<id>`` owns ``cmd/<id>``, ``shared/<id>``, ``diag/<id>``, ``sync/<id>`` and
  ``alive/agent/<id>``;
  an observer owns nothing; the operator (``zfleet chaos``) owns ``control/chaos`` only;
  the DDS bridge (``zfleet bridge dds``) owns ``ext/<id>`` of the leaders the scenario marks
  ``external = true``, and nothing else;
* every principal may put readers' loss reports (``@zflost/<writer zid>/<eid>``,
  middleware/dds/lossreport.py) and receive those addressed to its writers: a RELIABLE reader
  (an observer included) tells a writer which sequence numbers a cut link lost. A forged
  report can only raise the writer's ``samples_lost_on_link_cut`` count, never drop data;
* discovery is access-controlled like data: a principal may declare QoS discovery tokens
  (``@zfqos/<key>/<w|r>/<qos>/<entity>``, middleware/dds/discovery.py) as a *writer* (``w``) only
  for the keys it may write, and as a *reader* (``r``) for the fleet's keys, which everyone may
  read. A forged writer token (an observer claiming that ``cmd/auv1``'s writer is BEST_EFFORT)
  made the world drop the real writer as incompatible; the router now denies it.

Principals are matched by the common name of their client certificate (mutual TLS), and, when
given, also by their zenoh username (``transport/auth/usrpwd``): both must match.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any

from ..dds.discovery import DISCOVERY_ROOT
from ..dds.lossreport import LOSS_ROOT
from ..dds.nodeinfo import NODE_ROOT
from .keys import FleetKeys, check_name

READ_INGRESS = ("declare_subscriber", "declare_liveliness_subscriber", "liveliness_query", "query")
READ_EGRESS = (
    "put",
    "delete",
    "reply",
    "query",
    "liveliness_token",
    "declare_subscriber",
    "declare_queryable",
    "declare_liveliness_subscriber",
    "liveliness_query",
)
WRITE_INGRESS = ("put", "delete", "declare_queryable", "reply")
TOKEN_INGRESS = ("liveliness_token",)

WORLD_CN = "world"
OBSERVER_CN = "observer"
OPERATOR_CN = "operator"  # `zfleet chaos --zenoh-config <run>/secure/zenoh-operator.json5`
# `zfleet bridge dds --zenoh-config <run>/secure/zenoh-bridge.json5`: writes ext/<id> of the
# leaders the scenario marks external, nothing else
BRIDGE_CN = "bridge"
BRIDGE_NODES = ("bridge-dds",)


def agent_cn(agent_id: str) -> str:
    """Certificate common name (and username) of agent ``agent_id``: ``agent-<id>``."""
    return f"agent-{check_name(agent_id, 'agent id')}"


@dataclass(frozen=True)
class Principal:
    """One identity of the fleet and the keys it may write.

    ``name`` is the certificate common name; ``username`` (optional) must match as well.
    ``writes`` are data key expressions (their ``/@adv/**`` sub-keys are added);
    ``tokens`` are liveliness token key expressions.
    """

    name: str
    writes: tuple[str, ...] = ()
    tokens: tuple[str, ...] = ()
    username: str | None = None
    role: str = field(default="", compare=False)
    # names the principal's nodes go by in their @zfnode tokens (middleware/dds/nodeinfo.py)
    nodes: tuple[str, ...] = ()


# Node names of the read-only tools an observer identity runs (``zfleet observe``, ``topic``,
# ``node list``, ``record``): their node tokens name them, never a fleet member.
TOOL_NODES = (
    "observer",
    "topic-echo",
    "topic-list",
    "topic-info",
    "topic-hz",
    "node-list",
    "record",
)


def fleet_principals(
    keys: FleetKeys,
    agent_ids: Iterable[str],
    observers: Sequence[str] = (OBSERVER_CN,),
    usernames: bool = False,
    external: Iterable[str] = (),
) -> list[Principal]:
    """The world, one principal per agent, the operator who may inject faults
    (``control/chaos``), the DDS bridge (``ext/<id>`` of the ``external`` leaders only) and
    read-only observers, for fleet ``keys``."""
    world = Principal(
        WORLD_CN,
        writes=(f"{keys.root}/world/**", keys.state("*"), keys.metrics),
        tokens=(keys.world_alive,),
        nodes=("world",),
        username=WORLD_CN if usernames else None,
        role="world",
    )
    out = [world]
    for aid in agent_ids:
        cn = agent_cn(aid)
        out.append(
            Principal(
                cn,
                writes=(keys.cmd(aid), keys.shared(aid), keys.diag(aid), keys.roster_ack(aid)),
                tokens=(keys.alive("agent", aid),),
                nodes=(aid,),
                username=cn if usernames else None,
                role="agent",
            )
        )
    out.append(
        Principal(
            OPERATOR_CN,
            writes=(keys.chaos,),
            nodes=("chaos", "topic-pub"),
            username=OPERATOR_CN if usernames else None,
            role="operator",
        )
    )
    out.append(
        Principal(
            BRIDGE_CN,
            writes=tuple(keys.external(check_name(i, "leader id")) for i in external),
            nodes=BRIDGE_NODES,
            username=BRIDGE_CN if usernames else None,
            role="bridge",
        )
    )
    for name in observers:
        out.append(
            Principal(
                check_name(name, "observer name"),
                nodes=TOOL_NODES,
                username=name if usernames else None,
                role="observer",
            )
        )
    return out


def _with_adv(keyexprs: Iterable[str]) -> list[str]:
    """Each key expression and its advanced-publisher sub-keys (``<ke>/@adv/**``)."""
    out: list[str] = []
    for ke in keyexprs:
        base = ke[: -len("/**")] if ke.endswith("/**") else ke
        out += [ke, f"{base}/**/@adv/**" if ke.endswith("/**") else f"{ke}/@adv/**"]
    return out


def writer_tokens(keyexprs: Iterable[str]) -> list[str]:
    """The discovery-token key expressions of writers on ``keyexprs`` (:func:`~zfleet.middleware.
    discovery.token_key`: the key's chunks, then role ``w``, the QoS chunk and the entity id).
    The wildcards of an ACL key expression stay wildcards: a ``*`` also matches the ``~`` a
    wildcard writer's own token carries, which is still a key the principal may write."""
    return [f"{DISCOVERY_ROOT}/{ke}/w/*/*" for ke in keyexprs]


def reader_tokens(keys: FleetKeys) -> list[str]:
    """The discovery-token key expressions of readers of the fleet's keys (everyone may read
    them; ``**`` also matches a wildcard reader's ``~~`` chunk, e.g. ``topic echo 'zfleet/f/**'``).
    A token is a reader's only if its third chunk from the end is ``r``, the chunk
    :func:`~zfleet.middleware.dds.discovery.parse_token` reads the role from."""
    return [f"{DISCOVERY_ROOT}/{keys.root}/**/r/*/*"]


def node_tokens(names: Iterable[str]) -> list[str]:
    """The node-token key expressions of nodes named ``names`` (``@zfnode/<name>/<host>/<pid>/
    <zid>``): a principal names its own processes, never another's."""
    return [f"{NODE_ROOT}/{n}/*/*/*" for n in names]


def _rule(
    rid: str, messages: Sequence[str], flows: Sequence[str], key_exprs: Sequence[str]
) -> dict[str, Any]:
    return {
        "id": rid,
        "permission": "allow",
        "flows": list(flows),
        "messages": list(messages),
        "key_exprs": list(key_exprs),
    }


def access_control(keys: FleetKeys, principals: Sequence[Principal]) -> dict[str, Any]:
    """The ``access_control`` section of the router's zenoh config (JSON-serialisable)."""
    read_keys = [
        f"{keys.root}/**",
        f"{keys.root}/**/@adv/**",
        f"@{keys.root}/**",
        f"{DISCOVERY_ROOT}/**",
        f"{NODE_ROOT}/**",
        f"{LOSS_ROOT}/**",
    ]
    rules = [
        _rule("read-ingress", READ_INGRESS, ["ingress"], read_keys),
        _rule("read-egress", READ_EGRESS, ["egress"], read_keys),
        _rule("reader-tokens", TOKEN_INGRESS, ["ingress"], reader_tokens(keys)),
        _rule("loss-reports", ("put",), ["ingress"], [f"{LOSS_ROOT}/**"]),
    ]
    subjects: list[dict[str, Any]] = []
    policies: list[dict[str, Any]] = []
    names = [p.name for p in principals]
    if len(set(names)) != len(names):
        raise ValueError(f"duplicate principal names in {names}")
    for p in principals:
        sid = f"subject-{p.name}"
        subject: dict[str, Any] = {"id": sid, "cert_common_names": [p.name]}
        if p.username is not None:
            subject["usernames"] = [p.username]
        subjects.append(subject)
        own: list[str] = ["read-ingress", "read-egress", "reader-tokens", "loss-reports"]
        if p.writes:
            rules.append(_rule(f"write-{p.name}", WRITE_INGRESS, ["ingress"], _with_adv(p.writes)))
            own.append(f"write-{p.name}")
        tokens = [*p.tokens, *writer_tokens(p.writes), *node_tokens(p.nodes)]
        if tokens:
            rules.append(_rule(f"tokens-{p.name}", TOKEN_INGRESS, ["ingress"], tokens))
            own.append(f"tokens-{p.name}")
        policies.append({"id": f"policy-{p.name}", "rules": own, "subjects": [sid]})
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    }


def may_declare_token(principal: Principal, keys: FleetKeys, token: str) -> bool:
    """Whether the ACL lets ``principal`` declare the liveliness token ``token`` (a concrete
    key): its own process tokens, writer discovery tokens of its keys, reader ones of the
    fleet's."""
    import zenoh

    k = zenoh.KeyExpr(token)
    allowed = [*principal.tokens, *writer_tokens(principal.writes), *reader_tokens(keys)]
    return any(zenoh.KeyExpr(ke).includes(k) for ke in allowed)


def may_put(principal: Principal, key: str) -> bool:
    """Whether ``principal`` owns ``key`` (a concrete key), by zenoh key-expression rules."""
    import zenoh

    k = zenoh.KeyExpr(key)
    return any(zenoh.KeyExpr(ke).includes(k) for ke in _with_adv(principal.writes))
