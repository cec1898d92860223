"""QoS discovery: who writes and who reads which key, with which profile.

Every publisher / subscriber of :mod:`zfleet.middleware.dds.pubsub` declares a liveliness token
``@zfqos/<key>/<w|r>/<QoSProfile.to_token()>/<entity id>`` (:func:`token_key`). A
:class:`Discovery` watches those tokens for the entities of one or more nodes, remembers the
live ones, and hands each change to the local entities whose key it intersects (each then checks
the DDS request-vs-offered rules, ownership, liveliness).

Two ways to watch:

- ``watch_all=False`` (a node with its own session): per entity, only the tokens of its own key
  and of its key's wildcard (:func:`discovery_patterns`), so start-up discovery grows with the
  graph's edges, not N^2.
- ``watch_all=True`` (one :class:`Discovery` shared by every node on a shared session, ``zfleet
  agents --share-session``): one liveliness subscription on ``@zfqos/**`` for the whole session.
  At N = 500 per-entity patterns would be about 13,000 liveliness interests with history for
  the router to answer at once (docs/adr/0005-large-fleets.md).

Tokens are indexed by key and entities by key, so a change costs a dict lookup plus a check of
the wildcard ones, not a pass over every entity of the host.

The key comes first in the token, the entity id last: Zenoh's cost of declaring a resource grows
with the number of its siblings (``python -m bench.tokens 8000``: 8,000 tokens ``flat/<i>`` in
one session 2.22 s, spread over 50-way levels 0.107 s), and with the id first, every entity of
the fleet was a sibling of every other under ``@zfqos/<w|r>``.
"""

from __future__ import annotations

import threading
from collections import defaultdict
from typing import Any, Protocol

import zenoh

from .qos import QoSProfile
from .ratelimit import RateLimitedLog

DISCOVERY_ROOT = "@zfqos"
WATCH_ALL = f"{DISCOVERY_ROOT}/**"
Remote = tuple[str, str, QoSProfile, str]  # role, entity id, profile, key


class Discoverer(Protocol):
    """What a :class:`Discovery` needs of an entity."""

    id: str
    key: str

    def _on_discovery(
        self, role: str, remote: str, qos: QoSProfile, key: str, up: bool
    ) -> None: ...


def encode_key(key: str) -> str:
    """A key expression as discovery-token chunks: wildcards are not allowed in tokens."""
    return key.replace("$*", "!").replace("*", "~")


def decode_key(text: str) -> str:
    return text.replace("~", "*").replace("!", "$*")


def token_key(role: str, entity_id: str, qos: QoSProfile, key: str) -> str:
    """The discovery token of an entity: root, key, role, QoS, id (no chunk of the last three
    holds a ``/``: :func:`parse_token` splits from the right)."""
    return f"{DISCOVERY_ROOT}/{encode_key(key)}/{role}/{qos.to_token()}/{entity_id}"


def parse_token(token: str) -> Remote:
    """(role, entity id, profile, key) of a discovery token; ValueError if malformed."""
    head, role, qtext, remote = token.rsplit("/", 3)
    root, _, ekey = head.partition("/")
    if root != DISCOVERY_ROOT or not ekey or role not in ("w", "r"):
        raise ValueError(f"not a discovery token: {token!r}")
    return role, remote, QoSProfile.from_token(qtext), decode_key(ekey)


def discovery_patterns(key: str) -> tuple[str, ...]:
    """The discovery-token key expressions an entity on ``key`` must watch.

    An exact key watches the tokens of that key and of its last chunk as a wildcard (the
    world's ``cmd/*`` reader is what an agent's ``cmd/<id>`` writer must see); a key with
    wildcards watches every token. So a node learns of the entities on its own keys only,
    and start-up discovery grows with the graph's edges, not N^2.
    """
    if "*" in key:
        return (WATCH_ALL,)
    head, _, _last = key.rpartition("/")
    exact = f"{DISCOVERY_ROOT}/{encode_key(key)}/*/*/*"
    if not head:
        return (exact,)
    return exact, f"{DISCOVERY_ROOT}/{encode_key(head)}/~/*/*/*"


class Discovery:
    """The discovery tokens seen on one session, and the local entities they concern."""

    def __init__(
        self, session: zenoh.Session, ratelog: RateLimitedLog, watch_all: bool = False
    ) -> None:
        self._session = session
        self._ratelog = ratelog
        self.watch_all = watch_all
        self._lock = threading.Lock()
        self._subs: dict[str, Any] = {}  # pattern -> liveliness subscriber (None: claimed)
        self.known: dict[str, Remote] = {}  # token key -> parsed
        self._known_exact: dict[str, set[str]] = defaultdict(set)  # exact key -> tokens
        self._known_wild: set[str] = set()  # tokens of wildcard keys
        self._exact: dict[str, list[Discoverer]] = defaultdict(list)  # entities by exact key
        self._wild: list[Discoverer] = []  # entities on wildcard keys
        self._closed = False
        if watch_all:
            self._watch((WATCH_ALL,))

    def add(self, entity: Discoverer) -> None:
        """Watch for ``entity`` from now on, and tell it of the matching tokens already known."""
        key = entity.key
        with self._lock:
            if "*" in key:
                self._wild.append(entity)
                known = list(self.known.values())
            else:
                self._exact[key].append(entity)
                tokens = self._known_exact.get(key, set()) | self._known_wild
                known = [self.known[t] for t in tokens]
        if not self.watch_all:
            self._watch(discovery_patterns(key))
        for role, remote, qos, rkey in known:
            if remote != entity.id:
                entity._on_discovery(role, remote, qos, rkey, True)

    def remove(self, entity: Discoverer) -> None:
        with self._lock:
            if "*" in entity.key:
                if entity in self._wild:
                    self._wild.remove(entity)
                return
            group = self._exact.get(entity.key)
            if group is not None and entity in group:
                group.remove(entity)
                if not group:
                    del self._exact[entity.key]

    def _watch(self, patterns: tuple[str, ...]) -> None:
        with self._lock:
            if self._closed:
                return
            if WATCH_ALL in self._subs:
                return
            fresh = [p for p in patterns if p not in self._subs]
            for pattern in fresh:
                self._subs[pattern] = None  # claimed: declared below, once
        # Declared outside the lock: a direct callback delivers the local part of the history
        # on this very thread, into _on_sample, which takes the lock.
        for pattern in fresh:
            sub = self._session.liveliness().declare_subscriber(
                pattern, zenoh.handlers.Callback(self._on_sample, indirect=False), history=True
            )
            with self._lock:
                self._subs[pattern] = sub

    def _on_sample(self, sample: zenoh.Sample) -> None:
        token = str(sample.key_expr)
        up = sample.kind == zenoh.SampleKind.PUT
        try:
            role, remote, qos, key = parse_token(token)
        except ValueError as exc:
            self._ratelog.warning("discovery", "malformed discovery token %s: %s", token, exc)
            return
        wild = "*" in key
        with self._lock:
            # several patterns can deliver one token: dispatch each change once
            if up:
                if token in self.known:
                    return
                self.known[token] = (role, remote, qos, key)
                if wild:
                    self._known_wild.add(token)
                else:
                    self._known_exact[key].add(token)
            else:
                if self.known.pop(token, None) is None:
                    return
                if wild:
                    self._known_wild.discard(token)
                else:
                    tokens = self._known_exact.get(key)
                    if tokens is not None:
                        tokens.discard(token)
                        if not tokens:
                            del self._known_exact[key]
            # each entity checks that the keys intersect (its _on_discovery): here only the
            # exact-key index narrows the candidates
            if wild:
                entities = [e for group in self._exact.values() for e in group]
            else:
                entities = list(self._exact.get(key, ()))
            entities += self._wild
        for e in entities:
            if e.id == remote:
                continue
            try:
                e._on_discovery(role, remote, qos, key, up)
            except Exception as exc:
                self._ratelog.warning("discovery-cb", "discovery handling failed: %r", exc)

    def close(self) -> None:
        """Undeclare the liveliness subscriptions (idempotent)."""
        with self._lock:
            self._closed = True
            subs = [s for s in self._subs.values() if s is not None]
            self._subs = {}
        for sub in subs:
            try:
                sub.undeclare()
            except Exception:  # already gone with the session
                pass
