"""Compiling a scenario into the typed specs the world and the agents run from.

The world and the agents must not import ``launch``: :func:`world_spec` gives the world server
its :class:`~zfleet.world.spec.WorldSpec`, :func:`agent_spec` each agent its
:class:`~zfleet.agents.spec.AgentSpec`, including its neighbours in the formation /
containment graph (:func:`neighbours_of`, ``[graph]``).
"""

from __future__ import annotations

import numpy as np

from zfleet.agents.spec import AgentSpec
from zfleet.world.spec import WorldSpec, WorldVehicle

from .scenario_errors import ScenarioError
from .scenario_schema import Scenario, Vehicle, model_of, to_toml


def _leader_weights(sc: Scenario, v: Vehicle) -> tuple[tuple[str, ...], tuple[float, ...]]:
    if v.role != "follower":
        return (), ()
    if sc.task == "formation":
        return (v.leader or "",), (1.0,)
    leaders = tuple(x.id for x in sc.vehicles if x.role == "leader")
    if v.weights:
        names = tuple(v.weights)
        return names, tuple(v.weights[n] for n in names)
    return leaders, (1.0 / len(leaders),) * len(leaders)


def _cruise_z(sc: Scenario, v: Vehicle) -> float:
    return -sc.uav_altitude if v.kind == "uav" else sc.auv_depth


def world_spec(sc: Scenario) -> WorldSpec:
    """What the world server needs."""
    vehicles = []
    for v in sc.vehicles:
        leaders, weights = _leader_weights(sc, v)
        vehicles.append(
            WorldVehicle(
                id=v.id,
                kind=v.kind,
                role=v.role,
                model=model_of(sc, v),
                start=v.start,
                tau=v.tau,
                leaders=leaders,
                weights=weights,
                offset=v.offset,
                cruise_z=_cruise_z(sc, v) + v.offset[2],
            )
        )
    return WorldSpec(
        name=sc.name,
        task=sc.task,
        fleet=sc.fleet,
        mode=sc.clock.mode,
        dt=sc.clock.dt,
        physics_dt=sc.clock.physics_dt,
        duration=sc.duration,
        step_timeout=sc.clock.step_timeout,
        start_timeout=sc.clock.start_timeout,
        seed=sc.seed,
        overlap=sc.clock.overlap,
        vehicles=tuple(vehicles),
        obstacles=sc.obstacles,
        environment=sc.environment,
        metrics=sc.metrics,
        # (a VehicleKind is a str, but dict is invariant)
        max_accel=sc.max_accel,  # type: ignore[arg-type]
        scenario_toml=to_toml(sc),
        faults=sc.faults,
        uncontrolled=sc.supervision.uncontrolled,
        qos=sc.qos,
    )


def neighbours_of(sc: Scenario, vid: str) -> tuple[str, ...]:
    """The agent's neighbours in the formation / containment graph.

    Leaders see the other leaders; followers see their leader(s) and the followers that
    ``[graph] follower_neighbours`` gives them (default: all the other followers).
    """
    me = next(v for v in sc.vehicles if v.id == vid)
    if me.role == "leader":
        return tuple(v.id for v in sc.vehicles if v.role == "leader" and v.id != vid)
    leaders, _ = _leader_weights(sc, me)
    return leaders + follower_graph(sc)[vid]


_GRAPH_CACHE: list[tuple[Scenario, dict[str, tuple[str, ...]]]] = []


def follower_graph(sc: Scenario) -> dict[str, tuple[str, ...]]:
    """Follower id -> the followers it listens to, in declaration order (see :class:`Graph`).

    Computed once per scenario object (a host process asks for each of its agents).
    """
    for cached, graph in _GRAPH_CACHE:
        if cached is sc:
            return graph
    ids = [v.id for v in sc.vehicles if v.role == "follower"]
    n, mode = len(ids), sc.graph.follower_neighbours
    if mode == "all":
        sets = [set(range(n)) - {i} for i in range(n)]
    elif mode == "ring":
        sets = [{(i - 1) % n, (i + 1) % n} - {i} for i in range(n)]
    else:
        pos = np.array([v.start for v in sc.vehicles if v.role == "follower"], float)
        pos = pos.reshape(-1, 3)
        k = max(0, min(sc.graph.k, n - 1))
        sets = [set() for _ in range(n)]
        if k:
            d2 = ((pos[:, None, :] - pos[None, :, :]) ** 2).sum(axis=-1)
            np.fill_diagonal(d2, np.inf)
            near = np.argsort(d2, axis=1, kind="stable")[:, :k]  # ties: declaration order
            for i in range(n):
                for j in near[i]:
                    sets[i].add(int(j))
                    sets[int(j)].add(i)  # symmetric: separation acts on both sides
    graph = {ids[i]: tuple(ids[j] for j in sorted(sets[i])) for i in range(n)}
    _GRAPH_CACHE[:] = [(sc, graph)]
    return graph


def graph_edges(sc: Scenario) -> int:
    """Directed shared-state subscriptions of the whole fleet (sum of neighbour counts)."""
    return sum(len(neighbours_of(sc, v.id)) for v in sc.vehicles)


def agent_spec(sc: Scenario, vid: str) -> AgentSpec:
    """What the agent ``vid`` needs; ScenarioError if there is no such vehicle."""
    ids = [v.id for v in sc.vehicles]
    if vid not in ids:
        raise ScenarioError(f"{sc.name}: no vehicle with id {vid!r} (ids: {', '.join(ids)})")
    v = next(x for x in sc.vehicles if x.id == vid)
    leaders, weights = _leader_weights(sc, v)
    cruise = _cruise_z(sc, v)
    nbrs = neighbours_of(sc, vid)
    models = {x.id: x for x in sc.vehicles}
    return AgentSpec(
        id=v.id,
        kind=v.kind,
        role=v.role,
        model=model_of(sc, v),
        fleet=sc.fleet,
        mode=sc.clock.mode,
        dt=sc.clock.dt,
        tau=v.tau,
        cruise_z=cruise,
        neighbours=nbrs,
        neighbour_models=tuple(model_of(sc, models[n]) for n in nbrs),
        leaders=leaders,
        weights=weights,
        offset=v.offset,
        path=sc.path if v.role == "leader" else None,
        flocking=sc.flocking,
        controller=v.controller or sc.controller,
        neighbour_timeout=sc.neighbour_timeout,
        backup_leader=v.backup_leader,
        seed=sc.seed,
        faults=sc.faults,
        qos=sc.qos,
        external=v.external,
    )
