"""Scenarios: TOML decoded by msgspec into typed Structs, validated at the edge, compiled into
the world's and the agents' specs (docs/SCENARIOS.md).

The parts, one concern each; this module re-exports their public names, so
``from zfleet.launch.scenario import load, world_spec`` is the one import callers need:

* :mod:`~zfleet.launch.scenario_schema`   the Structs (``Scenario``, ``Vehicle``, ...), bounds,
  ``model_of``, ``to_toml``;
* :mod:`~zfleet.launch.scenario_errors`   ``ScenarioError``: 'FILE: field PATH: problem';
* :mod:`~zfleet.launch.scenario_load`     built-ins, files, ``extends``, ``--set``, decode;
* :mod:`~zfleet.launch.scenario_checks`   the rules between fields, one function per concern;
* :mod:`~zfleet.launch.scenario_swarm`    the ``[swarm]`` generator;
* :mod:`~zfleet.launch.scenario_compile`  ``world_spec``, ``agent_spec``, the neighbour graph.
"""

from __future__ import annotations

from .scenario_compile import agent_spec, follower_graph, graph_edges, neighbours_of, world_spec
from .scenario_errors import ScenarioError
from .scenario_load import (
    Override,
    apply_set,
    builtin_names,
    decode,
    deep_merge,
    load,
    load_raw,
    resolve_tables,
)
from .scenario_schema import (
    MAX_DEPTH,
    MAX_FAULTS,
    MAX_TICKS,
    SWARM_MAX,
    Clock,
    Graph,
    RunName,
    Scenario,
    Supervision,
    Swarm,
    Vehicle,
    model_of,
    to_toml,
)
from .scenario_swarm import expand_swarm, swarm_vehicles

__all__ = [
    "MAX_DEPTH",
    "MAX_FAULTS",
    "MAX_TICKS",
    "SWARM_MAX",
    "Clock",
    "Graph",
    "Override",
    "RunName",
    "Scenario",
    "ScenarioError",
    "Supervision",
    "Swarm",
    "Vehicle",
    "agent_spec",
    "apply_set",
    "builtin_names",
    "decode",
    "deep_merge",
    "expand_swarm",
    "follower_graph",
    "graph_edges",
    "load",
    "load_raw",
    "model_of",
    "neighbours_of",
    "resolve_tables",
    "swarm_vehicles",
    "to_toml",
    "world_spec",
]
