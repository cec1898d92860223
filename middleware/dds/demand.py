"""On-demand publishing: whether any reader matches a writer's key right now.

With per-host batches on the lock-step path (issue 23.1), the fleet itself no longer reads the
per-vehicle keys (``state/<id>``, ``cmd/<id>``, ``shared/<id>``); observers, tools and the
bridges still do. A writer of those keys stays declared (its QoS discovery token keeps
``zfleet topic list`` / ``info`` unchanged) and puts only while Zenoh reports a matching
subscriber, so an echo, a recorder or a bridge sees every tick from the moment it attaches and
an unwatched fleet pays nothing for them.
"""

from __future__ import annotations

from typing import Any

from .entity import direct
from .pubsub import Publisher


class Demand:
    """``wanted``: whether a subscriber anywhere matches ``pub``'s key (Zenoh matching status,
    kept by a listener: reading it costs an attribute load, not a call into Zenoh). A writer
    with no matching status (an advanced publisher: TRANSIENT_LOCAL or KEEP_LAST topics) is
    always wanted."""

    def __init__(self, pub: Publisher[Any]) -> None:
        self.wanted = True
        self._listener: Any = None
        raw = getattr(pub, "_pub", None)  # the Zenoh publisher behind zfleet's Publisher
        declare = getattr(raw, "declare_matching_listener", None)
        if declare is None:
            return
        # direct: a bare callable would be one Python thread per listener (~1,500 at N = 500)
        self._listener = declare(direct(self._on_status))
        self.wanted = bool(raw.matching_status.matching)  # type: ignore[union-attr]

    def _on_status(self, status: Any) -> None:
        self.wanted = bool(status.matching)

    def close(self) -> None:
        if self._listener is not None:
            try:
                self._listener.undeclare()
            except Exception:  # the session is already closed  # noqa: BLE001,S110
                pass
            self._listener = None
