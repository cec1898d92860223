"""Obstacle safety on generated fleets: collisions (must be 0), min clearance, and the cost.

Every case is a containment scenario drawn by :func:`build_case`: 3-6 UAV leaders (quadrotor)
on a jittered convex polygon moving along a one- or two-segment path at 0.4-0.6 m/s, 3-12 AUV
followers (MARES) at convex weights, 1-4 obstacles on the followers' lanes, inside the hull and
on the leaders' path (water columns that UAVs fly over, and pillars through the surface that every
vehicle must go round), a current of up to 0.3 m/s. Each case runs lock-step through the real
processes (``zfleet run FILE``), once with the safety filter (``flocking.safety = "cbf"``, the
default) and, for the cost, once with the field alone (``--set flocking.safety=off``).

Printed: collisions with the filter (must be 0) and without, the distribution of the minimum
clearance, and the formation / containment error with the filter against without (same case,
same fixed window t >= ``metrics.window_start``). ``python -m bench.safety [--cases 200]
[--seed 0] [--controller l1] [--duration 14] [--no-off] [--keep DIR] [--resume]
[--reuse-off PREV]``; every case's row goes
to DIR/results.jsonl as it finishes, and ``--summarise DIR`` prints the table of a sweep that
was stopped early. tests/test_safety_fleet.py draws cases from the same :func:`build_case`
with hypothesis.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

Uniform = Callable[[float, float], float]  # draws a float in [a, b]
Integer = Callable[[int, int], int]  # draws an int in [a, b]

DURATION = 14.0
UAV_Z, AUV_Z = -10.0, 5.0
MIN_FOLLOWER_GAP = 2.5  # m between desired points (separation d0 is 2 m)
START_CLEAR = 1.5  # m from every start position to every obstacle's surface


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{k} = {_toml_value(x)}" for k, x in v.items()) + " }"
    return repr(float(v)) if isinstance(v, float) else str(v)


def to_toml(sc: dict[str, Any]) -> str:
    """A flat scenario dict (scalars, tables of scalars, arrays of tables) as TOML."""
    head, tables, arrays = [], [], []
    for key, value in sc.items():
        if isinstance(value, dict):
            tables.append(
                f"[{key}]\n" + "".join(f"{k} = {_toml_value(x)}\n" for k, x in value.items())
            )
        elif isinstance(value, list) and value and isinstance(value[0], dict):
            for item in value:
                arrays.append(
                    f"[[{key}]]\n" + "".join(f"{k} = {_toml_value(x)}\n" for k, x in item.items())
                )
        else:
            head.append(f"{key} = {_toml_value(value)}\n")
    return "".join(head) + "\n" + "\n".join(tables + arrays)


def build_case(u: Uniform, i: Integer, duration: float = DURATION) -> dict[str, Any]:
    """A containment scenario (a dict of the scenario schema) drawn with ``u`` / ``i``.

    Obstacles are placed where the fleet will be: at a time t_o of the run, on a follower's
    desired point (its lane, within 0.6 m of its centre line), on a leader's position (its
    path: a pillar), or at a random convex point of the hull (inside). Water columns span from
    ``z_min`` = 0.5-3 m depth to the sea floor (z_max = 60), so the UAVs fly over them; pillars
    are unbounded. Every start position keeps :data:`START_CLEAR` from every obstacle, so a
    collision is the controller's, not the draw's.
    """
    n_lead = i(3, 6)
    ring = u(7.0, 11.0)
    rot = u(0.0, 2 * math.pi)
    # a jittered regular polygon stays convex: jitter < half the angle step, radius +-10 %
    step = 2 * math.pi / n_lead
    verts = []
    for j in range(n_lead):
        a = rot + j * step + u(-0.2, 0.2) * step
        r = ring * u(0.9, 1.1)
        verts.append((r * math.cos(a), r * math.sin(a)))
    speed = u(0.4, 0.6)  # the fleet meets its obstacles in a short run
    heading = u(0.0, 2 * math.pi)
    length = speed * duration
    waypoints = [[0.0, 0.0]]
    if i(0, 1):  # a turn half way
        turn = heading + u(-1.2, 1.2)
        mid = (0.5 * length * math.cos(heading), 0.5 * length * math.sin(heading))
        waypoints += [
            [mid[0], mid[1]],
            [mid[0] + length * math.cos(turn), mid[1] + length * math.sin(turn)],
        ]
    else:
        waypoints.append([1.5 * length * math.cos(heading), 1.5 * length * math.sin(heading)])
    start_time = 1.0
    path = {"waypoints": waypoints, "speed": speed, "start_time": start_time}

    def centre(s: float) -> tuple[float, float]:
        """The path point (the leaders' polygon centre) after travelling s metres."""
        for (ax, ay), (bx, by) in zip(waypoints, waypoints[1:], strict=False):
            seg = math.hypot(bx - ax, by - ay)
            if s <= seg:
                return ax + (bx - ax) * s / seg, ay + (by - ay) * s / seg
            s -= seg
        return waypoints[-1][0], waypoints[-1][1]

    vehicles: list[dict[str, Any]] = []
    for j, (x, y) in enumerate(verts):
        vehicles.append(
            {
                "id": f"uav{j + 1}",
                "kind": "uav",
                "role": "leader",
                "offset": [x, y, 0.0],
                "start": [x, y, UAV_Z],
            }
        )
    n_fol = i(3, 12)
    followers: list[tuple[list[float], tuple[float, float]]] = []
    for _ in range(n_fol * 8):
        if len(followers) == n_fol:
            break
        raw = [u(0.05, 1.0) ** 2 for _ in range(n_lead)]
        w = [x / sum(raw) for x in raw]
        p = (
            sum(wj * v[0] for wj, v in zip(w, verts, strict=True)),
            sum(wj * v[1] for wj, v in zip(w, verts, strict=True)),
        )
        if all(math.dist(p, q) >= MIN_FOLLOWER_GAP for _, q in followers):
            followers.append((w, p))
    for j in range(n_lead * 2):  # too few drawn apart: fill from the spokes of the star
        if len(followers) >= max(3, n_fol):
            break
        lean = 0.55 if j < n_lead else 0.3
        w = [lean if k == j % n_lead else (1.0 - lean) / (n_lead - 1) for k in range(n_lead)]
        p = (
            sum(wj * v[0] for wj, v in zip(w, verts, strict=True)),
            sum(wj * v[1] for wj, v in zip(w, verts, strict=True)),
        )
        if all(math.dist(p, q) >= MIN_FOLLOWER_GAP for _, q in followers):
            followers.append((w, p))
    for j, (w, p) in enumerate(followers):
        vehicles.append(
            {
                "id": f"auv{j + 1}",
                "kind": "auv",
                "role": "follower",
                "start": [p[0], p[1], AUV_Z],
                "weights": {f"uav{k + 1}": round(wk, 6) for k, wk in enumerate(w)},
            }
        )
    # rounding the weights: renormalise on the last leader so they sum to 1 exactly
    for v in vehicles[n_lead:]:
        ws = v["weights"]
        last = f"uav{n_lead}"
        ws[last] = round(1.0 - sum(x for k, x in ws.items() if k != last), 9)
    starts = [(v["start"][0], v["start"][1]) for v in vehicles]

    travel = speed * (duration - start_time)  # how far the fleet gets in the run
    obstacles: list[dict[str, Any]] = []

    def clear(ox: float, oy: float, radius: float) -> bool:
        return all(math.dist((ox, oy), q) >= radius + START_CLEAR for q in starts)

    n_obs = i(1, 4)
    for _ in range(n_obs * 6):
        if len(obstacles) == n_obs:
            break
        radius = u(0.5, 1.5)
        # where the fleet's centre is when the obstacle is met: far enough from every start,
        # early enough that the fleet meets it within the run
        low = radius + START_CLEAR
        cx, cy = centre(u(low, max(low, 0.9 * travel)))
        where = i(0, 2)
        if where == 0:  # a follower's lane
            _, (fx, fy) = followers[i(0, len(followers) - 1)]
            ox, oy = cx + fx + u(-0.6, 0.6), cy + fy + u(-0.6, 0.6)
        elif where == 1:  # a leader's path
            lx, ly = verts[i(0, n_lead - 1)]
            ox, oy = cx + lx + u(-0.6, 0.6), cy + ly + u(-0.6, 0.6)
        else:  # inside the hull
            raw = [u(0.05, 1.0) for _ in range(n_lead)]
            w = [x / sum(raw) for x in raw]
            ox = cx + sum(wj * v[0] for wj, v in zip(w, verts, strict=True))
            oy = cy + sum(wj * v[1] for wj, v in zip(w, verts, strict=True))
        if not clear(ox, oy, radius):
            continue
        o: dict[str, Any] = {"shape": "cylinder", "center": [ox, oy, 0.0], "radius": radius}
        if where != 1 and i(0, 1):
            o["z_min"] = u(0.5, 3.0)  # a water column: the UAVs fly over it
            o["z_max"] = 60.0
        # else a pillar through the surface: leaders and followers go round
        obstacles.append(o)
    s_o = START_CLEAR + 0.8
    (ax, ay), (bx, by) = waypoints[0], waypoints[1]
    hx, hy = (bx - ax) / math.hypot(bx - ax, by - ay), (by - ay) / math.hypot(bx - ax, by - ay)
    while not obstacles:  # every draw hit a start: on the first follower's lane, further on
        _, (fx, fy) = followers[0]  # (along the first leg: clear of the starts in the end)
        ox, oy = s_o * hx + fx, s_o * hy + fy
        if clear(ox, oy, 0.8):
            obstacles.append({"shape": "cylinder", "center": [ox, oy, 0.0], "radius": 0.8})
        s_o += 0.5
    cur = u(0.0, 0.3)
    ang = u(0.0, 2 * math.pi)
    return {
        "name": "safety-case",
        "task": "containment",
        "duration": duration,
        "seed": i(0, 99),
        "uav_altitude": -UAV_Z,
        "auv_depth": AUV_Z,
        "clock": {"mode": "lockstep", "dt": 0.01, "physics_dt": 0.002},
        "path": path,
        "environment": {"current": [cur * math.cos(ang), cur * math.sin(ang), 0.0]},
        "vehicles": vehicles,
        "obstacles": obstacles,
    }


def cases(duration: float = DURATION) -> Any:
    """:func:`build_case` as a hypothesis strategy (imported only when asked for)."""
    from hypothesis import strategies as st

    @st.composite
    def case(draw: Any) -> dict[str, Any]:
        return build_case(
            lambda a, b: draw(st.floats(a, b)), lambda a, b: draw(st.integers(a, b)), duration
        )

    return case()


def random_case(rng: np.random.Generator, duration: float = DURATION) -> dict[str, Any]:
    """:func:`build_case` drawn from a numpy generator (the bench's cases)."""
    return build_case(
        lambda a, b: float(rng.uniform(a, b)), lambda a, b: int(rng.integers(a, b + 1)), duration
    )


def sweep_case(seed: int, c: int, duration: float = DURATION) -> dict[str, Any]:
    """Case ``c`` of the sweep ``python -m bench.safety --seed SEED`` (the same draws: the
    sweep's cases are drawn in order from one generator), for pinning one as a regression."""
    rng = np.random.default_rng(seed)
    for _ in range(c):
        random_case(rng, duration)
    return random_case(rng, duration)


def run_case(
    sc: dict[str, Any], out: Path, extra: tuple[str, ...] = (), timeout: float = 300.0
) -> dict[str, Any]:
    """Write ``sc`` as TOML, ``zfleet run`` it into ``out`` and return metrics.json;
    RuntimeError with the output on failure. Lock-step, real processes over real Zenoh (the
    router, the world, one process hosting every agent on one shared session: the cheapest
    launch, so many cases fit in the suite; each agent keeps its own entities and token)."""
    out.mkdir(parents=True, exist_ok=True)
    toml = out / "case.toml"
    toml.write_text(to_toml(sc))
    cmd = [
        sys.executable,
        "-m",
        "zfleet.launch.cli",
        "run",
        str(toml),
        "--out",
        str(out / "run"),
        "--no-report",
        "--agents-per-process",
        str(len(sc["vehicles"])),
        "--share-session",
        *extra,
    ]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        stdout, stderr = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        _stop(proc, out / "run" / "pids.json")
        raise
    metrics = out / "run" / "metrics.json"
    if proc.returncode != 0 or not metrics.exists():
        raise RuntimeError(
            f"{' '.join(cmd)} exited {proc.returncode}:\n{stdout[-3000:]}\n{stderr[-3000:]}"
        )
    return json.loads(metrics.read_text())


def _stop(proc: subprocess.Popen[str], pids: Path) -> None:
    """A launcher past its timeout: SIGTERM (it stops its children), then SIGKILL; then every
    child it recorded in pids.json that is still there, by pid."""
    proc.terminate()
    try:
        proc.communicate(timeout=30)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.communicate()
    try:
        children = json.loads(pids.read_text()).values()
    except (OSError, ValueError):
        children = []
    for pid in children:
        try:
            os.killpg(int(pid), signal.SIGKILL)  # each child leads its own process group
        except (ProcessLookupError, PermissionError, ValueError):
            pass


def safety_counts(m: dict[str, Any]) -> dict[str, int]:
    """The agents' safety_* counters summed over the fleet."""
    out: dict[str, int] = {}
    for row in m.get("per_agent", {}).values():
        for k, v in row.get("counters", {}).items():
            if k.startswith("safety_"):
                out[k] = out.get(k, 0) + int(v)
    return out


# ---- in-process closed loop: one vehicle, the true plant, the agent's cascade -------------
def _vehicle(model: str) -> tuple[Any, Any, float]:
    """(true plant, the agent's allocator, cruise z) of a model name."""
    from zfleet.agents.control import PointAllocator
    from zfleet.agents.outer_loops import AuvAllocator, QuadrotorAllocator
    from zfleet.world.mares import Mares
    from zfleet.world.model import DoubleIntegrator
    from zfleet.world.quadrotor import Quadrotor

    if model == "mares":
        return Mares(), AuvAllocator(), AUV_Z
    if model == "quadrotor":
        return Quadrotor(), QuadrotorAllocator(), UAV_Z
    return DoubleIntegrator("auv", max_accel=1.0), PointAllocator(max_accel=2.0), AUV_Z


def _law(law: str) -> Any:
    from zfleet.agents.control import PDLaw
    from zfleet.agents.l1 import L1Law, L1Params

    if law == "l1":
        return L1Law(L1Params(tau=0.1, control_period=0.01, kp=1.0, kd=3.0))
    return PDLaw(kp=1.0, kd=3.0)


def closed_loop(
    model: str,
    law: str,
    reference: Callable[[int, list[float], list[float]], tuple[float, ...]],
    seconds: float,
    start: tuple[float, float] = (0.0, 0.0),
) -> tuple[np.ndarray, np.ndarray]:
    """Positions and velocities (T, 3) of one vehicle tracking ``reference(k, p, v)`` (a
    velocity) through the agent's cascade, the 0.1 s delay line and the true plant (RK4 at 2 ms
    in 10 ms ticks): what an agent and the world do, without the network."""
    from zfleet.agents.control import Cascade, Reference
    from zfleet.middleware.fleet.messages import VehicleState
    from zfleet.world.actuators import DelayLine
    from zfleet.world.model import Environment, integrate

    plant, alloc, z = _vehicle(model)
    dt = 0.01
    x = plant.initial_state(np.array([[start[0], start[1], z]]), np.zeros((1, 3)))
    env = Environment(1)
    ctrl = Cascade(_law(law), alloc, delay_steps=10)
    delay = DelayLine([10], [plant.hover_input(1)[0]])
    ps, vs = [], []
    for k in range(int(round(seconds / dt))):
        p, v = plant.position(x)[0].tolist(), plant.velocity(x)[0].tolist()
        st = VehicleState(
            k=k,
            t=k * dt,
            id="v",
            kind=plant.kind,
            position=tuple(p),
            velocity=tuple(v),
            euler=tuple(plant.euler(x)[0]),
            omega=tuple(plant.omega(x)[0]),
            x=tuple(x[0]),
        )
        v_ref = reference(k, p, v)
        u = ctrl.command(st, Reference(position=np.array(p), velocity=np.array(v_ref)), dt)
        x = integrate(plant, x, plant.saturate(delay.push([u])[0][None]), env, dt, 0.002)
        ps.append(p)
        vs.append(v)
    return np.array(ps), np.array(vs)


def tracking_lag(
    model: str, law: str = "baseline", step: float = 1.5, axis: int = 1, seconds: float = 10.0
) -> float:
    """The velocity-tracking lag (s) of agents/safety.py's LAG_S: after a step of ``step``
    m/s along ``axis`` (1 = sideways: MARES sways slower than it surges), the integral of the
    velocity error divided by the step = how far the vehicle falls behind, per m/s."""
    z = _vehicle(model)[2]
    d = [0.0, 0.0, 0.0]
    d[axis] = step

    def ref(k: int, p: list[float], v: list[float]) -> tuple[float, ...]:
        return (d[0], d[1], 1.0 * (z - p[2]))  # hold depth / altitude

    _, vs = closed_loop(model, law, ref, seconds)
    return float(np.sum(step - vs[:, axis]) * 0.01 / step)


def approach(
    model: str,
    law: str = "baseline",
    offset: float = 0.0,
    safety: bool = True,
    seconds: float = 40.0,
    speed: float = 0.5,
    gamma: float | None = None,
) -> tuple[float, int, float]:
    """A desired point moving at ``speed`` straight through a 1 m cylinder at x = 10 (its axis
    ``offset`` m beside the lane), the agent's reference (eq. 49 field, then the filter when
    ``safety``, with ``gamma`` if given). Returns (min clearance to the surface, held ticks,
    final distance to the desired point). docs/SAFETY.md's gamma table::

        for g in (0.2, 0.3, 0.5, 1.0): approach("mares", offset=0.3, gamma=g)
    """
    from zfleet.agents import flocking
    from zfleet.agents.safety import SafetyFilter, margin_for
    from zfleet.agents.spec import FlockingGains

    g = FlockingGains()
    z = _vehicle(model)[2]
    row = [10.0, offset, 0.0, 1.0, 0.0, -math.inf, math.inf]
    filt = (
        SafetyFilter(*margin_for(model))
        if gamma is None
        else SafetyFilter(*margin_for(model), gamma=gamma)
    )
    held = 0
    goal: list[tuple[float, float, float]] = []

    def ref(k: int, p: list[float], v: list[float]) -> tuple[float, ...]:
        nonlocal held
        t = k * 0.01
        p_d = (speed * t, 0.0, z)
        goal.append(p_d)
        u_r = flocking.total_rows(g, p, v, p_d, [], [], [row])
        v_ref = flocking.velocity_reference_rows(g, (speed, 0.0, 0.0), u_r)
        if not safety:
            return v_ref
        res = filt.filter(p, v, v_ref, p_d, [row], g.max_speed)
        held += res.held
        return res.velocity

    ps, _ = closed_loop(model, law, ref, seconds)
    clearance = np.hypot(ps[:, 0] - 10.0, ps[:, 1] - offset) - 1.0
    return float(clearance.min()), held, float(np.linalg.norm(ps[-1] - np.array(goal[-1])))


def _q(values: list[float], q: float) -> float:
    return float(np.quantile(values, q)) if values else math.nan


COST_KEYS = (
    ("formation_rms_window_m", "formation RMS"),
    ("containment_error_max_window_m", "containment error max"),
)
ROW_KEYS = (
    "collisions",
    "min_clearance_m",
    "min_separation_m",
    "safety",
    *(k for k, _ in COST_KEYS),
)


def _row(m: dict[str, Any] | None) -> dict[str, Any] | None:
    """What the table needs of one run's metrics.json (kept per case in results.jsonl)."""
    if m is None:
        return None
    return {
        **{k: m.get(k) for k in ROW_KEYS},
        "law": m["per_agent"]["uav1"].get("law"),
        "window_start_s": m.get("window_start_s"),
        "safety_counts": safety_counts(m),
    }


def table(rows: list[dict[str, Any]], wall: float | None = None) -> list[str]:
    """The summary of ``rows`` (results.jsonl lines: case, vehicles, obstacles, on, off)."""
    done = [r for r in rows if r["on"] is not None]
    failed = [r["case"] for r in rows if r["on"] is None or r.get("error")]
    if not done:
        return ["no completed cases" + (f" (failed runs: cases {failed})" if failed else "")]
    on_coll = sum(r["on"]["collisions"] for r in done)
    clear = [r["on"]["min_clearance_m"] for r in done]
    head = f"{len(done)} cases" + (f", {wall:.0f} s wall" if wall is not None else "")
    out = [
        f"{head}, law {done[0]['on']['law']}, cost scored over t >= "
        f"{done[0]['on']['window_start_s']} s",
        f"runs that failed to complete: {len(failed)}" + (f" (cases {failed})" if failed else ""),
        f"collisions with the filter: {on_coll} in "
        f"{sum(r['on']['collisions'] > 0 for r in done)} case(s) (must be 0; obstacle "
        f"entries and vehicle pairs closer than collision_distance_m)",
        f"cases with an obstacle entry (min clearance < 0) with the filter: "
        f"{sum(c < 0 for c in clear)}",
        f"min clearance (m) with the filter: min {min(clear):.3f}  p5 {_q(clear, 0.05):.3f}"
        f"  p50 {_q(clear, 0.5):.3f}  p95 {_q(clear, 0.95):.3f}",
        *_separation_lines("with the filter", [r["on"] for r in done]),
        f"cases where a vehicle held off at a margin (goal inside it): "
        f"{sum(r['on']['safety_counts'].get('safety_held_ticks', 0) > 0 for r in done)}",
        f"cases with infeasible ticks: "
        f"{sum(r['on']['safety_counts'].get('safety_infeasible_ticks', 0) > 0 for r in done)}",
    ]
    pairs = [r for r in done if r["off"] is not None]
    if pairs:
        off_clear = [r["off"]["min_clearance_m"] for r in pairs]
        out.append(
            f"field alone ({len(pairs)} cases): collisions "
            f"{sum(r['off']['collisions'] for r in pairs)} in "
            f"{sum(r['off']['collisions'] > 0 for r in pairs)} case(s), an obstacle "
            f"entry in {sum(c < 0 for c in off_clear)}; min clearance "
            f"min {min(off_clear):.3f}  p5 {_q(off_clear, 0.05):.3f}  p50 "
            f"{_q(off_clear, 0.5):.3f}"
        )
        out += _separation_lines("field alone", [r["off"] for r in pairs])
        for key, name in COST_KEYS:
            a = [float(r["on"][key] or 0.0) for r in pairs]
            b = [float(r["off"][key] or 0.0) for r in pairs]
            d = [x - y for x, y in zip(a, b, strict=True)]
            out.append(
                f"{name} (m): filter p50 {_q(a, 0.5):.3f} p95 {_q(a, 0.95):.3f} | field "
                f"alone p50 {_q(b, 0.5):.3f} p95 {_q(b, 0.95):.3f} | cost (filter - "
                f"field) p50 {_q(d, 0.5):+.3f} p95 {_q(d, 0.95):+.3f} max {max(d):+.3f}"
            )
    return out


def _separation_lines(arm: str, runs: list[dict[str, Any]]) -> list[str]:
    """The vehicle-pair line of the table: min distance between two vehicles' centres (rows
    of sweeps from before it was kept have none: left out, and the count says so)."""
    sep = [float(r["min_separation_m"]) for r in runs if r.get("min_separation_m") is not None]
    if not sep:
        return []
    return [
        f"min vehicle-pair separation (m) {arm} ({len(sep)} of {len(runs)} cases): min "
        f"{min(sep):.3f}  p5 {_q(sep, 0.05):.3f}  p50 {_q(sep, 0.5):.3f}  p95 "
        f"{_q(sep, 0.95):.3f}"
    ]


def reused_off(prev: Path, c: int, sc: dict[str, Any]) -> dict[str, Any] | None:
    """The field-alone row of case ``c`` from an earlier ``--keep`` folder ``prev``, re-read
    from its metrics.json, if that run exists, completed, and is of the same draw (its
    case.toml equals this one's): the field alone does not depend on the filter, so a sweep of
    a changed filter need not rerun it. None otherwise (the caller runs it)."""
    case = prev / f"case{c:03d}" / "off"
    try:
        same = (case / "case.toml").read_text() == to_toml(sc)
        m = json.loads((case / "run" / "metrics.json").read_text())
    except (OSError, ValueError):
        return None
    if not same or not m.get("complete"):
        return None
    return _row(m)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        prog="python -m bench.safety", description=__doc__.splitlines()[0] if __doc__ else None
    )
    ap.add_argument("--cases", type=int, default=200)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--duration", type=float, default=DURATION)
    ap.add_argument("--controller", default=None, help="--controller of every run")
    ap.add_argument("--no-off", action="store_true", help="skip the field-alone runs (cost)")
    ap.add_argument("--keep", type=Path, default=None, help="keep the run folders here")
    ap.add_argument(
        "--resume",
        action="store_true",
        help="with --keep: run only the cases DIR/results.jsonl does not hold yet "
        "(the same draws: a stopped sweep goes on where it stopped)",
    )
    ap.add_argument(
        "--reuse-off",
        type=Path,
        default=None,
        metavar="DIR",
        help="take each case's field-alone run from an earlier --keep DIR where it "
        "holds the same draw (run it otherwise): only the filter arm reruns",
    )
    ap.add_argument(
        "--summarise",
        type=Path,
        default=None,
        metavar="DIR",
        help="run nothing: print the table of DIR/results.jsonl (an earlier --keep "
        "DIR, complete or interrupted)",
    )
    args = ap.parse_args(argv)
    if args.summarise:
        lines = (args.summarise / "results.jsonl").read_text().splitlines()
        rows = [json.loads(x) for x in lines if x.strip()]
        print("\n".join(table(rows)))
        return 0 if rows and all(r["on"] and r["on"]["collisions"] == 0 for r in rows) else 1
    extra = ("--controller", args.controller) if args.controller else ()
    rng = np.random.default_rng(args.seed)
    root = args.keep or Path(tempfile.mkdtemp(prefix="zfleet-safety-"))
    root.mkdir(parents=True, exist_ok=True)
    results = root / "results.jsonl"
    rows: list[dict[str, Any]] = []
    if args.resume and results.exists():
        rows = [json.loads(x) for x in results.read_text().splitlines() if x.strip()]
    else:
        results.write_text("")
    done = {r["case"] for r in rows}
    t0 = time.monotonic()
    for c in range(args.cases):
        sc = random_case(rng, args.duration)
        if c in done:
            continue
        row: dict[str, Any] = {
            "case": c,
            "vehicles": len(sc["vehicles"]),
            "obstacles": len(sc["obstacles"]),
            "on": None,
            "off": None,
        }
        try:  # a run that fails is counted and shown, the sweep goes on
            row["on"] = _row(run_case(sc, root / f"case{c:03d}" / "cbf", extra))
            if not args.no_off:
                reused = reused_off(args.reuse_off, c, sc) if args.reuse_off else None
                if reused is not None:
                    row["off_from"] = str(args.reuse_off / f"case{c:03d}" / "off")
                row["off"] = reused or _row(
                    run_case(
                        sc, root / f"case{c:03d}" / "off", (*extra, "--set", "flocking.safety=off")
                    )
                )
        except (RuntimeError, subprocess.TimeoutExpired) as exc:
            row["error"] = str(exc)[-2000:]
            print(f"case {c:3d}: run failed: {str(exc)[-600:]}", flush=True)
        rows.append(row)
        with results.open("a") as f:
            f.write(json.dumps(row) + "\n")
        on, off = row["on"], row["off"]
        if on is None:
            continue
        print(
            f"case {c:3d} [{time.monotonic() - t0:5.0f} s]: {row['vehicles']} vehicles, "
            f"{row['obstacles']} obstacles: collisions {on['collisions']}"
            + (f" (field alone {off['collisions']})" if off else "")
            + f", min clearance {on['min_clearance_m']:.3f} m"
            + (f" ({off['min_clearance_m']:.3f})" if off else "")
            + f", held ticks {on['safety_counts'].get('safety_held_ticks', 0)}",
            flush=True,
        )
    print()
    print("\n".join(table(rows, time.monotonic() - t0)))
    print(f"run folders and results.jsonl: {root}")
    ok = rows and all(r["on"] is not None and r["on"]["collisions"] == 0 for r in rows)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
