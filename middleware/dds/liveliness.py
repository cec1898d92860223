"""Liveliness watching: which tokens under a key expression are alive (graph discovery)."""

from __future__ import annotations

import threading
from collections.abc import Callable
from typing import TYPE_CHECKING

import zenoh

from .entity import direct

if TYPE_CHECKING:
    from .node import Node


class Liveliness:
    """Watches liveliness tokens under a key expression; tracks which are alive."""

    def __init__(
        self,
        node: Node,
        key: str,
        on_change: Callable[[str, bool], None] | None = None,
    ) -> None:
        self.alive: set[str] = set()
        self._on_change = on_change
        self._node = node
        self._cond = threading.Condition()
        self._key = key
        self._sub = node.session.liveliness().declare_subscriber(
            key, direct(self._on_sample), history=True
        )

    def _on_sample(self, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        up = sample.kind == zenoh.SampleKind.PUT
        with self._cond:
            (self.alive.add if up else self.alive.discard)(key)
            self._cond.notify_all()
        if self._on_change is not None:
            try:
                self._on_change(key, up)
            except Exception as exc:
                self._node.ratelog.warning("liveliness", "liveliness callback failed: %r", exc)

    def query(self, timeout: float = 5.0) -> set[str]:
        """Ask the network for the tokens alive now (a liveliness get) and add them: the
        subscription's history can come back partial when hundreds of sessions start at once.
        Returns the keys that were new; ``on_change`` is called for each. One get can come
        back partial too (4 of 15 raw Zenoh gets of 400 tokens did): call again until what
        is wanted is in, as the world does every 2 s."""
        # Replies go to a callback, not to zenoh-python's default FIFO channel: the replies a
        # session knows locally are pushed into the channel inside get(), with the session's
        # lock held; past the channel's 256 slots get() waited for a reader that was itself,
        # and the whole session froze (no keep-alives: its router dropped it). That was the
        # "world went away" of N = 500 (issue 9; tests/test_pubsub_fast.py).
        replies: set[str] = set()
        done = threading.Event()
        lock = threading.Lock()  # a reply can still come after a timed-out wait below

        def on_reply(reply: zenoh.Reply) -> None:
            if reply.ok is not None:
                key = str(reply.ok.key_expr)
                with lock:
                    replies.add(key)

        try:
            self._node.session.liveliness().get(
                self._key,
                zenoh.handlers.Callback(on_reply, drop=done.set, indirect=False),
                timeout=timeout,
            )
        except Exception as exc:  # a failed query is simply retried by the caller
            self._node.ratelog.warning("liveliness-query", "liveliness query failed: %r", exc)
            return set()
        if not done.wait(timeout + 1.0):
            self._node.ratelog.warning(
                "liveliness-query",
                "liveliness query on %s did not finish in %.1f s",
                self._key,
                timeout + 1.0,
            )
        with lock:
            found = set(replies)
        with self._cond:
            new = found - self.alive
            self.alive |= new
            self._cond.notify_all()
        for key in sorted(new):
            if self._on_change is not None:
                try:
                    self._on_change(key, True)
                except Exception as exc:
                    self._node.ratelog.warning("liveliness", "liveliness callback failed: %r", exc)
        return new

    def wait_for(self, keys: set[str], timeout: float) -> set[str]:
        """Block until every key in ``keys`` is alive or ``timeout`` passes; return the missing."""
        with self._cond:
            self._cond.wait_for(lambda: keys <= self.alive, timeout)
            return keys - self.alive

    def undeclare(self) -> None:
        self._sub.undeclare()
