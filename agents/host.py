"""The multi-agent host: K agents in one process (``zfleet agents``), and what they share.

:class:`HostFeeds` subscribes once per host to the world-wide topics and hands them to each
agent in-process.
"""

from __future__ import annotations

import threading

from zfleet.middleware.keys import FleetKeys
from zfleet.middleware.messages import Obstacles, WorldStatus
from zfleet.middleware.pubsub import Node
from zfleet.middleware.qos import topic_profile

from .agent import Agent
from .spec import AgentSpec


class HostFeeds:
    """The world-wide topics, subscribed once for all the agents of a host process that share a
    Zenoh session (``zfleet agents --share-session``) and handed to each in-process.

    Obstacles and status are TRANSIENT_LOCAL: every subscription to them is an advanced
    subscriber with a history query and publisher detection. At N = 500, one per agent would be
    1,500 history queries to the world at start-up; with this, one per host and topic. The agents'
    liveliness is watched once per host too (``alive/agent/*``; each agent keeps its
    neighbours'), not once per agent and neighbour: 4,500 liveliness interests at N = 500.
    Agents added later get the latest value of each at once.
    """

    def __init__(self, node: Node, spec: AgentSpec) -> None:
        k = FleetKeys(spec.fleet)
        self._lock = threading.Lock()
        self._agents: list[Agent] = []
        # slot -> (the Agent method to call, its arguments): the latest value of each topic
        self._latest: dict[str, tuple[str, tuple[object, ...]]] = {}
        node.subscriber(k.obstacles, Obstacles, topic_profile(spec.qos, "obstacles"),
                        lambda m, key: self._fan("obstacles", "_on_obstacles", m, key))
        node.subscriber(k.status, WorldStatus, topic_profile(spec.qos, "status"),
                        lambda m, key: self._fan("status", "_on_status", m, key))
        # only this scenario's world token is replayed to agents added later: a foreign one
        # is passed on (each agent logs and ignores it) but not kept
        node.liveliness(k.alive("world", "*"),
                        lambda key, up: self._fan(key if key == k.world_alive else None,
                                                  "_on_world_alive", key, up))
        node.liveliness(k.alive("agent", "*"),
                        lambda key, up: self._fan(key, "_on_agent_alive", key, up))

    def add(self, agent: Agent) -> None:
        """Feed ``agent`` from now on, starting with the latest value of each topic."""
        with self._lock:
            self._agents.append(agent)
            latest = list(self._latest.values())
        for method, args in latest:
            getattr(agent, method)(*args)

    def _fan(self, slot: str | None, method: str, *args: object) -> None:
        with self._lock:
            if slot is not None:
                self._latest[slot] = (method, args)
            agents = list(self._agents)
        for a in agents:
            getattr(a, method)(*args)
