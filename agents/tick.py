"""One agent's control tick as a pure step: guidance, flocking, safety filter, cascade.

``tick(state, inputs, params) -> (u, diagnostics)`` is everything an agent computes between
receiving the world's :class:`VehicleState` of tick k and publishing its command for k:

1. the desired point and its velocity (:func:`desired`): the leader's path (or an external
   velocity command), a formation follower's offset from its leader, a containment follower's
   convex combination of its leaders (eqs. 41-43), with the degraded targets when leaders are
   lost;
2. the flocking law around it (eqs. 44-49) as a velocity reference, capped at ``max_speed``;
3. the CBF safety filter on that reference (``agents/safety.py``) when there are obstacles;
4. the control cascade (position law + vehicle allocator, ``agents/control.py``): the input
   ``u`` of the vehicle's model, zeroed if it is not finite.

No Node, no Zenoh, no clock: what the agent heard is in :class:`TickInputs` (the state, the
neighbours' shared states chosen by the lock-step protocol, the obstacles, and the wall-clock
time an external leader's command timeout is measured against), what it keeps from tick to tick
in :class:`TickState` (the cascade's internals, the containment shape, which leaders were
heard / lost, the tracking error), what never changes in :class:`TickParams`. What the node
must count or log (safety activity, a non-finite command, leaders lost) comes back in
:class:`TickDiagnostics`; the node (``agents/agent.py``) does the counting, logging and
publishing.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from zfleet.middleware.fleet.messages import TRACKING_MAX_S, SharedState, VehicleState
from zfleet.middleware.models.obstacles import COLUMNS

from . import flocking
from .control import Cascade, Reference
from .guidance import ExternalReference, Path, convex_combination_rows, project_into_hull
from .safety import Filtered, Peer, SafetyFilter, margin_for, peer
from .spec import AgentSpec, FlockingGains

Vec = Sequence[float]
_ZERO3 = (0.0, 0.0, 0.0)
_UNKNOWN_PEER = (margin_for("")[0], True)  # a neighbour of unknown model: the largest radius


@dataclass(frozen=True, slots=True)
class ObstacleTable:
    """The obstacles an agent knows, as the (n, COLUMNS) array and as rows of floats (the
    per-tick path: float loops beat numpy up to ``flocking.ROWS_MAX`` rows). Built once per
    ``Obstacles`` message, not per tick."""

    array: np.ndarray
    rows: list[list[float]]

    @classmethod
    def of(cls, array: np.ndarray) -> ObstacleTable:
        a = np.asarray(array, float).reshape(-1, COLUMNS)
        return cls(a, a.tolist())


NO_OBSTACLES = ObstacleTable.of(np.zeros((0, COLUMNS)))


@dataclass(frozen=True, slots=True)
class ExternalCommand:
    """An external leader's latest velocity command (NED m/s) and when it arrived
    (``time.monotonic()``)."""

    vx: float
    vy: float
    received: float


class TickInputs(NamedTuple):
    """What the agent heard for one tick (a tuple: built every tick, ~3x cheaper than a
    frozen dataclass)."""

    state: VehicleState
    # the neighbours' shared states to use at this tick (lock-step: those of tick k - 1)
    neighbours: Mapping[str, SharedState]
    obstacles: ObstacleTable = NO_OBSTACLES
    # wall clock (time.monotonic()); only an external leader's command timeout reads it
    now: float = 0.0
    external: ExternalCommand | None = None


@dataclass(frozen=True, slots=True)
class TickParams:
    """What never changes during a run: built once from the agent's spec."""

    id: str
    dt: float
    cruise_z: float
    offset: tuple[float, float, float]
    leaders: tuple[str, ...]
    weights: tuple[float, ...]  # the leaders' (default: equal)
    backup_leader: str | None
    gains: FlockingGains
    path: Path | None
    external: bool  # a leader driven by VelocityCommands instead of its path
    safety: SafetyFilter | None
    # per neighbour: (radius, yields) for the pair barrier; a follower's leaders do not hear
    # it (they listen to leaders only), so it does not yield to them
    peers: Mapping[str, tuple[float, bool]] = field(default_factory=dict)

    @classmethod
    def from_spec(cls, spec: AgentSpec) -> TickParams:
        leaders = tuple(spec.leaders)
        weights = tuple(
            float(x)
            for x in (spec.weights or ((1.0 / len(leaders),) * len(leaders) if leaders else ()))
        )
        return cls(
            id=spec.id,
            dt=spec.dt,
            cruise_z=spec.cruise_z,
            offset=(float(spec.offset[0]), float(spec.offset[1]), float(spec.offset[2])),
            leaders=leaders,
            weights=weights,
            backup_leader=spec.backup_leader,
            gains=spec.flocking,
            path=Path(spec.path) if spec.path is not None else None,
            external=bool(spec.external and spec.role == "leader"),
            safety=(
                SafetyFilter(*margin_for(spec.model)) if spec.flocking.safety == "cbf" else None
            ),
            peers=_peer_table(spec),
        )


def _peer_table(spec: AgentSpec) -> dict[str, tuple[float, bool]]:
    models = dict(zip(spec.neighbours, spec.neighbour_models, strict=False))
    return {
        n: (margin_for(models.get(n, ""))[0], not (spec.role == "follower" and n in spec.leaders))
        for n in spec.neighbours
    }


@dataclass(slots=True)
class TickState:
    """What an agent keeps from one tick to the next (only controller state)."""

    cascade: Cascade
    external: ExternalReference | None = None
    initialised: bool = False
    here: Vec = _ZERO3  # own position at the latest tick
    p_d: Vec | None = None  # this tick's desired point (None: holding station)
    # containment: desired point minus the leaders' centroid, kept for leader loss
    shape: Vec = _ZERO3
    heard: set[str] = field(default_factory=set)  # leaders whose shared state came in once
    lost: set[str] = field(default_factory=set)  # leaders currently lost (reported once)
    track_sq: list[float] = field(default_factory=list)  # per whole second: sum |p - p_d|^2
    track_n: list[int] = field(default_factory=list)

    @classmethod
    def initial(cls, params: TickParams, cascade: Cascade) -> TickState:
        ext = ExternalReference(params.gains.max_speed) if params.external else None
        return cls(cascade=cascade, external=ext)

    def tracking_ms(self) -> tuple[float, ...]:
        """Mean squared distance to the own desired point per whole second of sim time."""
        return tuple(s / n if n else 0.0 for s, n in zip(self.track_sq, self.track_n, strict=True))


@dataclass(slots=True)
class TickDiagnostics:
    """What one tick did that the node counts or logs."""

    reference: Reference
    desired: Vec | None  # the desired point (None: no leader data, holding station)
    safety: Filtered | None = None  # the filter's result (None: not run)
    nonfinite: bool = False  # the cascade's output was not finite: zeros were sent
    raw: object = None  # the cascade's output as it came
    # leaders newly lost this tick, each with whether it had been heard from before
    leaders_lost: tuple[tuple[str, bool], ...] = ()


def desired(
    st: TickState, params: TickParams, t: float, nbrs: Mapping[str, SharedState], now: float = 0.0
) -> tuple[Vec, Vec, tuple[tuple[str, bool], ...]]:
    """(p_d, v_d, leaders newly lost): the desired point and its velocity (NED) from the path,
    the external command or the leaders' shared states; p_d is NaN when there is nothing to
    follow (hold station).

    Degradation when leaders are lost: formation -> the backup leader, else hold station;
    containment -> keep the star's offset from the leaders' centroid, translated with the
    remaining leaders' centroid and projected into their hull (renormalising the weights
    instead would collapse several followers onto one point). Float sequences on the per-tick
    path; numpy only once leaders are lost.
    """
    off = params.offset
    if st.external is not None:
        x, y, vx, vy = st.external.at_xy(t, st.here, now)
        return (x, y, params.cruise_z + off[2]), (vx, vy, 0.0), ()
    if params.path is not None:
        x, y, vx, vy = params.path.at_xy(t)
        return (x + off[0], y + off[1], params.cruise_z + off[2]), (vx, vy, 0.0), ()
    w = params.weights
    leaders = params.leaders
    live = [i for i, lid in enumerate(leaders) if lid in nbrs]
    events: tuple[tuple[str, bool], ...] = ()
    if len(live) == len(leaders) and len(st.heard) < len(leaders):
        st.heard = set(leaders)
    if len(live) < len(leaders) or st.lost:
        present = {leaders[i] for i in live}
        st.heard |= present
        lost = set(leaders) - present
        events = tuple((lid, lid in st.heard) for lid in sorted(lost - st.lost))
        st.lost = lost
    if not live:
        backup = params.backup_leader
        if backup and backup in nbrs:
            m = nbrs[backup]
            p = m.position
            return (
                (p[0] + off[0], p[1] + off[1], params.cruise_z + off[2]),
                (m.velocity[0], m.velocity[1], 0.0),
                events,
            )
        return (math.nan,) * 3, _ZERO3, events  # hold station
    if len(live) == len(leaders):
        lp = [nbrs[lid].position for lid in leaders]
        lv = [nbrs[lid].velocity for lid in leaders]
        cx, cy, cz = convex_combination_rows(lp, w)
        vx, vy, _ = convex_combination_rows(lv, w)
        p_d = (cx + off[0], cy + off[1], cz + off[2])
        n = len(lp)
        mx = my = mz = 0.0
        for px, py, pz in lp:
            mx += px
            my += py
            mz += pz
        # the star's offset from the centroid
        st.shape = (p_d[0] - mx / n, p_d[1] - my / n, p_d[2] - mz / n)
        return (p_d[0], p_d[1], params.cruise_z + off[2]), (vx, vy, 0.0), events
    lpa = np.array([nbrs[leaders[i]].position for i in live], float)
    lva = np.array([nbrs[leaders[i]].velocity for i in live], float)
    p_da = lpa.mean(axis=0) + np.asarray(st.shape, float)
    p_da[:2] = project_into_hull(p_da[:2], lpa[:, :2], margin=0.5)
    v_da = lva.mean(axis=0)
    p_da[2] = params.cruise_z + off[2]
    v_da[2] = 0.0
    return p_da.tolist(), v_da.tolist(), events


def reference(
    st: TickState, params: TickParams, inputs: TickInputs
) -> tuple[Reference, TickDiagnostics]:
    """The flocking law (eq. 49) as a velocity reference around the desired point, through
    the safety filter: the cascade's :class:`Reference` and what it took."""
    state = inputs.state
    p = floats(state.position)
    v = floats(state.velocity)
    st.here = p
    if inputs.external is not None and st.external is not None:
        c = inputs.external
        st.external.command(c.vx, c.vy, c.received)
    p_d, v_d, lost = desired(st, params, state.t, inputs.neighbours, inputs.now)
    if not finite(p_d):  # no leader data yet: hold station
        st.p_d = None
        p_d, v_d = p, _ZERO3
    else:
        st.p_d = p_d
    rows = inputs.obstacles.rows
    others = inputs.neighbours.values()
    p_j = [m.position for m in others]
    v_j = [m.velocity for m in others]
    g = params.gains
    if len(p_j) <= flocking.ROWS_MAX and len(rows) <= flocking.ROWS_MAX:
        u_r = flocking.total_rows(g, p, v, p_d, p_j, v_j, rows)
    else:  # many rows: the vectorised law
        u_r = flocking.total(
            g,
            np.asarray(p, float),
            np.asarray(v, float),
            np.asarray(p_d, float),
            np.array(p_j, float).reshape(-1, 3),
            np.array(v_j, float).reshape(-1, 3),
            inputs.obstacles.array,
        ).tolist()
    v_ref: Vec = flocking.velocity_reference_rows(g, v_d, u_r)
    safe: Filtered | None = None
    if params.safety is not None and (rows or inputs.neighbours):
        # the barrier filter on the whole velocity reference (feed-forward included)
        peers = _peers(params, params.safety, state.t, p, v, inputs.neighbours)
        safe = params.safety.filter(p, v, v_ref, st.p_d, rows, g.max_speed, peers)
        v_ref = safe.velocity
    ref = Reference(position=np.array(p, float), velocity=np.array(v_ref, float))
    return ref, TickDiagnostics(reference=ref, desired=st.p_d, safety=safe, leaders_lost=lost)


def _peers(
    params: TickParams,
    safety: SafetyFilter,
    t: float,
    p: Vec,
    v: Vec,
    nbrs: Mapping[str, SharedState],
) -> list[Peer]:
    """The neighbours near enough for the pair barrier to bind (agents/safety.py)."""
    max_speed = params.gains.max_speed
    table = params.peers
    out = []
    for nid, m in nbrs.items():
        # (the default only for a neighbour missing from the table: margin_for's max() is
        # not evaluated per neighbour and tick)
        radius, yields = table.get(nid) or _UNKNOWN_PEER
        age = t - m.t
        if safety.may_bind(p, v, m.position, m.velocity, age, radius, max_speed):
            out.append(peer(m.position, m.velocity, age, radius, yields))
    return out


def _track(st: TickState, t: float, p: Vec) -> None:
    """Adds |p - p_d|^2 to the tick's whole second (the tracking error AgentDiag reports)."""
    p_d = st.p_d
    if p_d is None or not finite(p_d):
        return
    sec = int(t)
    if sec >= TRACKING_MAX_S:
        return
    while len(st.track_sq) <= sec:
        st.track_sq.append(0.0)
        st.track_n.append(0)
    dx, dy, dz = p[0] - p_d[0], p[1] - p_d[1], p[2] - p_d[2]
    st.track_sq[sec] += dx * dx + dy * dy + dz * dz
    st.track_n[sec] += 1


def tick(
    st: TickState, inputs: TickInputs, params: TickParams
) -> tuple[tuple[float, ...], TickDiagnostics]:
    """One control tick: (the model's input u, what the tick did). ``st`` is updated."""
    state = inputs.state
    if not st.initialised:
        st.cascade.reset(state)
        st.initialised = True
    ref, diag = reference(st, params, inputs)
    _track(st, state.t, floats(state.position))
    u = st.cascade.command(state, ref, params.dt)
    values = floats(u)
    if not finite(values):
        diag.nonfinite, diag.raw = True, u
        values = [0.0] * len(values)
    return tuple(values), diag


def floats(v: object) -> Vec:
    """A vector (tuple from a message, array from a controller) as a sequence of floats."""
    if type(v) is tuple and v and type(v[0]) is float:  # a message's vector
        return v
    if type(v) is np.ndarray:
        out: list[float] = v.astype(float, copy=False).tolist()
        return out
    return [float(x) for x in v]  # type: ignore[attr-defined]


def finite(v: Vec) -> bool:
    return all(map(math.isfinite, v))
