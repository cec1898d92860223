"""Safety layer: a control-barrier-function (CBF) filter on the velocity reference that keeps
obstacles out and vehicles apart.

The paper's potential field (eq. 49) shapes the motion near obstacles but cannot keep a vehicle
out of one: the leaders' feed-forward (0.5 m/s) and the cohesion pull outweigh it near the
surface (docs/adr/0008-cbf-safety-filter.md). This filter takes the
velocity reference the agent formed (``v_d + velocity_scale * U_r``, the feed-forward
included) and returns the nearest velocity that keeps every obstacle's barrier

    h_o = d_o - margin_o,   margin_o = radius + lag * max(0, -v . n_o)

non-negative: the component towards each obstacle is bounded by a class-K function of h,

    n_o . v >= -gamma h_o                                                     (CBF condition)

(d_o the distance to the obstacle's surface and n_o the outward normal, middleware.obstacles,
the same geometry as the field and the metrics). ``radius`` is the vehicle's bounding radius;
``lag`` its measured velocity-tracking lag (the distance it falls behind a velocity step, per
m/s of step, through the 0.1 s actuator delay and its outer loop: :data:`LAG_S`), so
``lag * approach speed`` is how far it still travels towards the obstacle before a changed
reference takes hold. With a velocity reference that satisfies the condition the vehicle's h
decays at most exponentially (rate gamma) and never crosses zero; the margin covers what the
vehicle's dynamics add to that. docs/SAFETY.md has the derivation and the measured numbers.

The filter is the small QP  min |v - v_nom|^2  s.t.  n_o . v >= b_o  (b_o = -gamma h_o): closed
form for one active constraint, the exact active set for up to three (enumerated), Hildreth's
dual coordinate ascent beyond. With every h_o >= 0, v = 0 is feasible, so the QP always has a
solution and it is no faster than v_nom (a projection onto a convex set containing 0); only
obstacles with gamma h_o < |v_nom| can bind, the others are skipped.

Deadlock: an obstacle straight ahead cancels the approach component and leaves nothing, so
before the QP the blocked component is turned into the tangential direction the reference
already leans to (horizontal, around the obstacle: ``v_nom``). The QP still bounds the
result. Where the desired point itself is inside an obstacle's margin there is no safe way to
reach it: the vehicle holds off at the margin, and the agent counts it (``safety_held_ticks``)
and says so once.

Vehicle pairs: the same barrier on the distance between two vehicles' centres,

    h_ij = |p_i - p_j| - margin_ij,  margin_ij = r_i + r_j + lag * max(0, -n_ij . (v_i - v_j))

(n_ij = (p_i - p_j) / |p_i - p_j|, p_j and v_j from the neighbour's shared state, extrapolated
over its age), enforced on the relative velocity n_ij . (v_i - v_j) >= -gamma h_ij. Each agent
takes its half, as in decentralised CBFs (Wang, Ames and Egerstedt, "Safety barrier
certificates for collisions-free multirobot systems", IEEE T-RO 2017): i enforces
n_ij . v_i >= -gamma h_ij / 2 and j the mirror, so the sum is the pair's condition; neither
needs the other's reference. A neighbour that does not hear this agent (a follower's leader:
leaders listen to leaders only) does not yield, so the agent takes all of it,
n_ij . v_i >= n_ij . v_j - gamma h_ij. :class:`Peer` is one such row.

Pure Python on 3-vectors: a numpy call costs ~1 us, the filter with a few obstacles ~10 us.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from itertools import combinations
from typing import NamedTuple

from zfleet.middleware.models.obstacles import surface

Vec = Sequence[float]

# class-K gain (1/s) of alpha(h) = gamma h. The lag term of the margin predicts where the
# vehicle will be when a changed reference takes hold, so gamma need not be small against
# 1/lag; measured (bench.safety.approach, head-on and 0.3 / 1 m off the axis, 0.5 and 1.5 m/s):
# gamma 0.2-1.0 all keep MARES and the quadrotor outside their radius; 0.5 lets a vehicle pass
# ~1 m from a surface at cruise speed
GAMMA = 0.5
# bounding radius (m) of each model: MARES is 1.5 m long (half of it: the nose / tail swing),
# the quadrotor's arm is 0.205 m plus a rotor; a point is a point
RADIUS = {"mares": 0.75, "quadrotor": 0.35, "point": 0.0}
# velocity-tracking lag (s): integral of the velocity error after a step of max_speed (1.5
# m/s), divided by the step, with the 0.1 s delay, the agents' cascade (kp 1, kd 3) and the
# true plant (bench.safety.tracking_lag; tests/test_safety.py checks the table covers it).
# Measured, baseline / L1: MARES 0.87 / 0.87 s surging, 1.06 / 1.06 s swaying; quadrotor
# 0.60 / 0.60 s; the point model 1.17 / 0.89 s (its 1 m/s^2 limit for AUVs)
LAG_S = {"mares": 1.1, "quadrotor": 0.65, "point": 1.2}
_TOL = 1e-12


class Peer(NamedTuple):
    """A neighbour as the pairwise barrier sees it: its shared position and velocity (already
    extrapolated to this tick), its bounding radius, and whether it yields (runs the mirror
    half of the constraint: it hears this agent). A tuple: built per neighbour and tick, a
    frozen dataclass's ``__init__`` costs several times more."""

    position: tuple[float, float, float]
    velocity: tuple[float, float, float]
    radius: float
    yields: bool = True


def peer(position: Vec, velocity: Vec, age: float, radius: float, yields: bool = True) -> Peer:
    """A :class:`Peer` from a shared state ``age`` seconds old (position moved on by its
    velocity: lock-step shares tick k - 1, so a neighbour is always one tick behind)."""
    vx, vy, vz = float(velocity[0]), float(velocity[1]), float(velocity[2])
    a = age if age > 0.0 else 0.0
    return Peer(
        (float(position[0]) + a * vx, float(position[1]) + a * vy, float(position[2]) + a * vz),
        (vx, vy, vz),
        radius,
        yields,
    )


@dataclass
class Filtered:
    """What the filter did this tick."""

    velocity: tuple[float, float, float]
    active: bool = False  # the reference was changed
    held: bool = False  # the desired point is inside an obstacle's margin: holding off
    infeasible: bool = False  # no velocity met every constraint (inside several margins)
    held_obstacle: int = -1  # index of the obstacle that holds the vehicle off
    min_h: float = math.inf  # smallest barrier value (m) this tick
    pair_active: bool = False  # a vehicle-pair constraint was violated by the reference
    min_pair_h: float = math.inf  # smallest vehicle-pair barrier value (m) this tick


def margin_for(model: str) -> tuple[float, float]:
    """(radius, lag) of a vehicle model; unknown models get the largest of each."""
    radius = RADIUS.get(model, max(RADIUS.values()))
    lag = LAG_S.get(model, max(LAG_S.values()))
    return radius, lag


class SafetyFilter:
    """The CBF filter of one vehicle (module docstring)."""

    def __init__(self, radius: float, lag: float, gamma: float = GAMMA) -> None:
        self.radius = radius
        self.lag = lag
        self.gamma = gamma

    def barrier(self, p: Vec, v: Vec, row: Sequence[float]) -> tuple[float, float, float, float]:
        """(h, nx, ny, nz) of one obstacle row at position ``p``, velocity ``v``."""
        d, nx, ny, nz = surface(p, row)
        if nx * nx + ny * ny + nz * nz < 0.25:  # on the axis / at the centre: leave along +x
            nx, ny, nz = 1.0, 0.0, 0.0
        approach = -(v[0] * nx + v[1] * ny + v[2] * nz)
        margin = self.radius + self.lag * (approach if approach > 0.0 else 0.0)
        return d - margin, nx, ny, nz

    def pair_barrier(self, p: Vec, v: Vec, other: Peer) -> tuple[float, float, float, float]:
        """(h_ij, n_ij) of the pair (this vehicle at ``p``, ``v``; ``other``): module
        docstring. Coincident centres: n = +x (the pair's mirror sees -x only if it sorts the
        same way, so this is only a tie-break for a state that is already a collision)."""
        q = other.position
        dx, dy, dz = p[0] - q[0], p[1] - q[1], p[2] - q[2]
        d = math.sqrt(dx * dx + dy * dy + dz * dz)
        if d < 1e-9:
            nx, ny, nz = 1.0, 0.0, 0.0
        else:
            nx, ny, nz = dx / d, dy / d, dz / d
        w = other.velocity
        closing = -((v[0] - w[0]) * nx + (v[1] - w[1]) * ny + (v[2] - w[2]) * nz)
        margin = self.radius + other.radius + self.lag * (closing if closing > 0.0 else 0.0)
        return d - margin, nx, ny, nz

    def may_bind(
        self, p: Vec, v: Vec, q: Vec, w: Vec, age: float, other_radius: float, max_speed: float
    ) -> bool:
        """Whether the pair barrier with a neighbour at ``q`` moving at ``w`` (shared ``age``
        s ago) can bind for a reference no faster than ``max_speed`` (a cheap bound, so far
        neighbours of a large fleet cost no :class:`Peer`): it binds only where
        gamma h < 2 max_speed (yielding) or < max_speed + |w| (not), and h is at least
        d - r_i - r_j - lag (|v| + |w|) - age |w|."""
        dx, dy, dz = p[0] - q[0], p[1] - q[1], p[2] - q[2]
        sv = math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])
        sw = math.sqrt(w[0] * w[0] + w[1] * w[1] + w[2] * w[2])
        reach = (
            self.radius
            + other_radius
            + self.lag * (sv + sw)
            + max(age, 0.0) * sw
            + (2.0 * max_speed + sw) / self.gamma
        )
        d2 = dx * dx + dy * dy + dz * dz
        return not d2 > reach * reach  # (a NaN state: let the filter skip it, counted there)

    def filter(
        self,
        p: Vec,
        v: Vec,
        v_ref: Vec,
        p_d: Vec | None,
        obstacles: Sequence[Sequence[float]],
        max_speed: float,
        peers: Sequence[Peer] = (),
    ) -> Filtered:
        """The safe velocity nearest ``v_ref`` for a vehicle at ``p`` moving at ``v`` towards
        the desired point ``p_d`` (None: none), among ``obstacles`` and the neighbours
        ``peers``, and what it took."""
        vx, vy, vz = float(v_ref[0]), float(v_ref[1]), float(v_ref[2])
        speed = math.sqrt(vx * vx + vy * vy + vz * vz)
        gamma = self.gamma
        cons: list[tuple[float, float, float, float]] = []  # (nx, ny, nz, b): n . v >= b
        held, held_i, min_h = False, -1, math.inf
        tx = ty = tz = 0.0  # tangential redirection of blocked components
        pair_active, min_pair_h = False, math.inf
        for o in peers:
            h, nx, ny, nz = self.pair_barrier(p, v, o)
            if not math.isfinite(h):
                continue  # a non-finite shared state: the store / decoder counts it
            if h < min_pair_h:
                min_pair_h = h
            if o.yields:  # its half: n . v_i >= -gamma h / 2 (the neighbour does the other)
                b = -0.5 * gamma * h
            else:  # all of it: n . (v_i - v_j) >= -gamma h
                w = o.velocity
                b = nx * w[0] + ny * w[1] + nz * w[2] - gamma * h
            if -b >= speed:
                continue  # cannot bind (n . v_out >= -|v_out| >= -speed >= b)
            cons.append((nx, ny, nz, b))
            along = nx * vx + ny * vy + nz * vz
            if along >= b:
                continue
            pair_active = True
            deficit = min(b - along, -along)
            if deficit <= 0.0:
                continue
            if p_d is not None and math.dist(p_d, o.position) <= self.radius + o.radius:
                continue  # the neighbour is on the goal: wait for it (no orbiting)
            tx, ty = _tangent(tx, ty, nx, ny, deficit, vx, vy, p, p_d)
        for i, row in enumerate(obstacles):
            h, nx, ny, nz = self.barrier(p, v, row)
            if not math.isfinite(h):
                continue  # a non-finite obstacle row or state: the field's code counts it
            if h < min_h:
                min_h = h
            b = -gamma * h
            if h >= 0.0 and -b >= speed:
                continue  # cannot bind (|v| <= |v_ref| <= gamma h)
            cons.append((nx, ny, nz, b))
            along = nx * vx + ny * vy + nz * vz
            # the part of the reference's approach that the constraint removes
            deficit = min(b - along, -along)
            if deficit <= 0.0:
                continue
            if p_d is not None and surface(p_d, row)[0] - self.radius <= 0.0:
                held, held_i = True, i  # the goal is in the margin: hold off, no way round
                continue
            tx, ty = _tangent(tx, ty, nx, ny, deficit, vx, vy, p, p_d)
        if not cons:
            return Filtered((vx, vy, vz), min_h=min_h, min_pair_h=min_pair_h)
        nomx, nomy, nomz = vx + tx, vy + ty, vz + tz
        n = math.sqrt(nomx * nomx + nomy * nomy + nomz * nomz)
        if n > speed > 0.0:  # the redirection does not speed the vehicle up
            f = speed / n
            nomx, nomy, nomz = nomx * f, nomy * f, nomz * f
        out, ok = project((nomx, nomy, nomz), cons)
        if not ok:  # inside several margins that pull apart: leave along their normals
            out = _escape(cons, max_speed)
        active = (abs(out[0] - vx) + abs(out[1] - vy) + abs(out[2] - vz)) > 1e-12
        return Filtered(
            out,
            active=active,
            held=held and active,
            infeasible=not ok,
            held_obstacle=held_i if held and active else -1,
            min_h=min_h,
            pair_active=pair_active and active,
            min_pair_h=min_pair_h,
        )


def _tangent(
    tx: float,
    ty: float,
    nx: float,
    ny: float,
    deficit: float,
    vx: float,
    vy: float,
    p: Vec,
    p_d: Vec | None,
) -> tuple[float, float]:
    """(tx, ty) plus ``deficit`` along the horizontal tangent of normal n, on the side the
    reference (vx, vy), else the goal, leans to (else a fixed side): the blocked approach
    turned into going round. A horizontal face (a cap, a pole, a pair one above the other):
    nothing to go round, unchanged."""
    hx, hy = -ny, nx
    hn = math.sqrt(hx * hx + hy * hy)
    if hn < 1e-6:
        return tx, ty
    hx, hy = hx / hn, hy / hn
    side = hx * vx + hy * vy
    if abs(side) < 1e-9 and p_d is not None:
        side = hx * (p_d[0] - p[0]) + hy * (p_d[1] - p[1])
    s = -1.0 if side < 0.0 else 1.0
    return tx + s * deficit * hx, ty + s * deficit * hy


def _escape(
    cons: Sequence[tuple[float, float, float, float]], max_speed: float
) -> tuple[float, float, float]:
    """Where no velocity meets every constraint: the constraints' normals weighted by how
    fast each asks to leave, at most ``max_speed``."""
    x = y = z = 0.0
    for nx, ny, nz, b in cons:
        w = b if b > 0.0 else 0.0
        x, y, z = x + w * nx, y + w * ny, z + w * nz
    n = math.sqrt(x * x + y * y + z * z)
    f = max_speed / n if n > max_speed else 1.0
    return x * f, y * f, z * f


def project(
    v0: Vec, cons: Sequence[tuple[float, float, float, float]]
) -> tuple[tuple[float, float, float], bool]:
    """The QP  min |v - v0|^2  s.t.  n_i . v >= b_i  (rows (nx, ny, nz, b), unit n), and
    whether v meets every constraint (False: infeasible; the least-violating iterate).

    One constraint: closed form. Up to :data:`EXACT_MAX`: the active set that satisfies the
    KKT conditions, enumerated from the smallest (the optimum is unique). Beyond: Hildreth.
    """
    x, y, z = float(v0[0]), float(v0[1]), float(v0[2])
    viol = [c for c in cons if c[0] * x + c[1] * y + c[2] * z < c[3] - _TOL]
    if not viol:
        return (x, y, z), True
    if len(cons) == 1:
        nx, ny, nz, b = cons[0]
        lam = (b - (nx * x + ny * y + nz * z)) / (nx * nx + ny * ny + nz * nz)
        return (x + lam * nx, y + lam * ny, z + lam * nz), True
    # a repeated row only slows Hildreth (tuple() of a row is the same 4-tuple)
    cons = list(dict.fromkeys(tuple(c) for c in cons))  # type: ignore[misc]
    if len(cons) <= EXACT_MAX:
        best = _active_set(x, y, z, cons)
        if best is not None:
            return best, True
    v, ok = _hildreth(x, y, z, cons)
    if not ok and len(cons) > EXACT_MAX:  # Hildreth stalls on degenerate sets: be exact
        best = _active_set(x, y, z, cons)
        if best is not None:
            return best, True
    return v, ok


# enumerate active sets up to this many constraints (175 subsets at 10, a few ms at worst);
# Hildreth beyond: hypothesis found it stalling (repeated rows) and stopping feasible but
# short of the optimum (7 rows) well inside its iteration budget
EXACT_MAX = 10


def _feasible(v: tuple[float, float, float], cons: Sequence[tuple[float, ...]]) -> bool:
    tol = 1e-9
    return all(c[0] * v[0] + c[1] * v[1] + c[2] * v[2] >= c[3] - tol for c in cons)


def _active_set(
    x: float, y: float, z: float, cons: Sequence[tuple[float, float, float, float]]
) -> tuple[float, float, float] | None:
    """Exact QP by enumerating active sets of 1-3 constraints (3-D: at most 3 independent)."""
    for size in (1, 2, 3):
        for subset in combinations(cons, size):
            v = _equality_projection(x, y, z, subset)
            if v is not None and _feasible(v, cons):
                return v
    return None


def _equality_projection(
    x: float, y: float, z: float, subset: Sequence[tuple[float, float, float, float]]
) -> tuple[float, float, float] | None:
    """v = v0 + sum lam_j n_j with n_j . v = b_j on the subset, if every lam_j >= 0 (KKT)."""
    k = len(subset)
    g = [[a[0] * c[0] + a[1] * c[1] + a[2] * c[2] for c in subset] for a in subset]
    r = [c[3] - (c[0] * x + c[1] * y + c[2] * z) for c in subset]
    lam = _solve(g, r, k)
    if lam is None or any(m < -1e-12 for m in lam):
        return None
    for m, c in zip(lam, subset, strict=True):
        x, y, z = x + m * c[0], y + m * c[1], z + m * c[2]
    return x, y, z


def _solve(g: list[list[float]], r: list[float], k: int) -> list[float] | None:
    """Solve the k x k (k <= 3) system g lam = r by Cramer's rule; None if near-singular."""
    if k == 1:
        return [r[0] / g[0][0]] if g[0][0] > 1e-12 else None
    if k == 2:
        det = g[0][0] * g[1][1] - g[0][1] * g[1][0]
        if abs(det) < 1e-9:
            return None
        return [(r[0] * g[1][1] - g[0][1] * r[1]) / det, (g[0][0] * r[1] - r[0] * g[1][0]) / det]

    def det3(m: list[list[float]]) -> float:
        return (
            m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1])
            - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
            + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0])
        )

    det = det3(g)
    if abs(det) < 1e-9:
        return None
    out = []
    for j in range(3):
        m = [row[:] for row in g]
        for i in range(3):
            m[i][j] = r[i]
        out.append(det3(m) / det)
    return out


def _hildreth(
    x: float,
    y: float,
    z: float,
    cons: Sequence[tuple[float, float, float, float]],
    sweeps: int = 500,
) -> tuple[tuple[float, float, float], bool]:
    """Hildreth's dual coordinate ascent for the QP (unit normals)."""
    lam = [0.0] * len(cons)
    vx, vy, vz = x, y, z
    for _ in range(sweeps):
        moved = 0.0
        for i, (nx, ny, nz, b) in enumerate(cons):
            step = max(-lam[i], (b - (nx * vx + ny * vy + nz * vz)) / (nx * nx + ny * ny + nz * nz))
            if step != 0.0:
                lam[i] += step
                vx, vy, vz = vx + step * nx, vy + step * ny, vz + step * nz
                moved = max(moved, abs(step))
        if moved < 1e-12:
            break
    v = (vx, vy, vz)
    return v, _feasible(v, cons)
