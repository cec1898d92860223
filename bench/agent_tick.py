"""Agent per-tick CPU: ``python -m bench.agent_tick``.

CPU microseconds per call of the live ``zfleet.agents`` code (the thread's CPU time, so time
spent preempted on a loaded machine does not count), the best of alternating windows. Cases:

* ``flocking.total_rows`` (the agent's per-tick path) with 4 and 20 neighbours and 0 / 5
  obstacles (both shapes);
* ``Cascade.command`` for (PD, quadrotor), (PD, mares), (L1, quadrotor), (L1, mares),
  (PD, point), with the delay line full (L1: the realised-input path runs every tick);
* ``L1Law.accel`` alone (no allocator);
* a containment leader (uav1: quadrotor, path, 3 neighbours) and follower (auv2: MARES, 4
  leaders + 4 followers), the scenario's law (L1), each timed twice in alternating windows:
  ``tick`` is the pure step (``zfleet.agents.tick.tick``: guidance, flocking, safety filter,
  cascade), ``Agent.step`` the node around it on a fake node (no Zenoh: publishers are no-ops;
  the neighbours' shared states of tick k - 1 are put into the store first, as the subscriber
  threads do, so nothing waits). Their difference is the node's own work per tick (the
  neighbour store, building the messages). At a checkout without ``agents/tick.py`` only the
  ``Agent.step`` rows are timed.

Then the issue-23 targets: ``Cascade.command`` with L1 <= 60 us on either vehicle, and (unless
``--no-rtf`` or ``-k``) the L1 / baseline real-time factor of lock-step containment >= 0.85
(:mod:`bench.l1_rtf`). ``make bench`` (``python -m bench``) runs both as its parts.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import msgspec
import numpy as np

from zfleet.agents import agent as agent_mod
from zfleet.agents import flocking
from zfleet.agents import outer_loops as ol
from zfleet.agents.control import Cascade, PDLaw, PointAllocator, Reference
from zfleet.agents.factory import build_controller
from zfleet.agents.l1 import L1Law, L1Params
from zfleet.agents.spec import FlockingGains
from zfleet.launch.scenario import agent_spec, load
from zfleet.middleware.fleet.messages import SharedState, VehicleState

from . import l1_rtf

try:
    from zfleet.agents import tick as pure
except ImportError:  # a checkout before the pure tick (the baseline of docs/BENCHMARKS.md)
    pure = None  # type: ignore[assignment]
if pure is not None and Path(pure.__file__).parent != Path(agent_mod.__file__).parent:
    pure = None  # type: ignore[assignment]  # an older tree on sys.path, this one installed

DT = 0.01


# --------------------------------------------------------------------------------------------
# inputs


def flocking_inputs(n: int, n_obs: int, seed: int = 0) -> tuple[Any, ...]:
    """(gains, p_s, v_s, p_d, p_j, v_j, obstacles): about half the neighbours within d0 and
    half the obstacles within r0 of their surface, cylinders and spheres alternating."""
    rng = np.random.default_rng(seed)
    g = FlockingGains()
    p_s = rng.normal(size=3) * 5.0
    v_s = rng.normal(size=3)
    p_d = p_s + rng.normal(size=3)
    direction = rng.normal(size=(n, 3))
    direction /= np.linalg.norm(direction, axis=1)[:, None]
    p_j = p_s + direction * rng.uniform(0.2, 2.0 * g.d0, size=(n, 1))
    v_j = rng.normal(size=(n, 3))
    obs = np.zeros((n_obs, 5))
    for i in range(n_obs):
        r = rng.uniform(0.5, 2.0)
        d = rng.normal(size=3)
        obs[i, :3] = p_s + d / np.linalg.norm(d) * (r + rng.uniform(0.1, 2.0 * g.r0))
        obs[i, 3] = r
        obs[i, 4] = float(i % 2)
    return g, p_s, v_s, p_d, p_j, v_j, obs


def vehicle_state(kind: str, seed: int = 0, k: int = 100) -> VehicleState:
    rng = np.random.default_rng(seed)
    return VehicleState(
        k=k,
        t=k * DT,
        id="v",
        kind=kind,  # type: ignore[arg-type]
        position=tuple((rng.normal(size=3) * 3.0).tolist()),
        velocity=tuple((rng.normal(size=3) * 0.5).tolist()),
        euler=tuple((rng.normal(size=3) * 0.1).tolist()),
        omega=tuple((rng.normal(size=3) * 0.2).tolist()),
    )


L1_TARGET_US = 60.0  # issue 23: Cascade.command with L1, either vehicle


def l1_params() -> L1Params:
    return L1Params(tau=0.1, control_period=DT, kp=1.0, kd=3.0)


def cascade(law: str, model: str) -> tuple[Cascade, str]:
    """(the live cascade, vehicle kind) of ``law`` around ``model``'s allocator."""
    made = PDLaw(kp=1.0, kd=3.0) if law == "pd" else L1Law(l1_params())
    delay = 10 if law == "l1" else 0
    if model == "point":
        return Cascade(made, PointAllocator(), delay), "auv"
    if model == "quadrotor":
        return Cascade(made, ol.QuadrotorAllocator(), delay), "uav"
    return Cascade(made, ol.AuvAllocator(), delay), "auv"


def l1_law_case() -> Callable[[], object]:
    """``L1Law.accel`` on a cycle of states (no allocator)."""
    law = L1Law(l1_params())
    rng = np.random.default_rng(2)
    states = [vehicle_state("uav", seed=i) for i in range(50)]
    refs = [
        Reference(position=np.asarray(s.position) + rng.normal(size=3), velocity=rng.normal(size=3))
        for s in states
    ]
    law.reset(states[0])
    i = 0

    def tick() -> None:
        nonlocal i
        i = (i + 1) % len(states)
        law.realised(np.array([0.1, -0.2, 0.3]))
        law.applied(law.accel(states[i], refs[i], DT))

    return tick


class _Nop:
    def put(self, *_a: object, **_k: object) -> None:
        return None

    def add(self, *_a: object, **_k: object) -> None:
        return None

    def warning(self, *_a: object, **_k: object) -> None:
        return None

    def snapshot(self) -> dict[str, int]:
        return {}


class FakeNode:
    """Just enough of zfleet.middleware.dds.pubsub.Node for Agent.__init__ and Agent.step."""

    def __init__(self) -> None:
        self.counters = _Nop()
        self.ratelog = _Nop()

    def publisher(self, *_a: object, **_k: object) -> _Nop:
        return _Nop()

    def subscriber(self, *_a: object, **_k: object) -> None:
        return None

    def liveliness(self, *_a: object, **_k: object) -> None:
        return None

    def declare_token(self, *_a: object, **_k: object) -> None:
        return None


def _containment_ticks(
    vid: str, ticks: int
) -> tuple[Any, list[tuple[list[SharedState], VehicleState]]]:
    """The containment spec of ``vid`` and ``ticks`` ticks of inputs: the neighbours' shared
    states of tick k - 1 and the own state of tick k, drifting along x as the run does."""
    sc = load("containment")
    spec = agent_spec(sc, vid)
    rng = np.random.default_rng(1)
    starts = {v.id: np.asarray(v.start, float) for v in sc.vehicles}
    me = starts[vid]
    out = []
    for k in range(ticks):
        shared = [
            SharedState(
                k=k,
                t=k * DT,
                id=nid,
                position=tuple(
                    map(float, starts[nid] + [0.005 * k, 0.0, 0.0] + 0.01 * rng.normal(size=3))
                ),
                velocity=(0.5, 0.0, 0.0),
            )
            for nid in spec.neighbours
        ]
        state = VehicleState(
            k=k + 1,
            t=(k + 1) * DT,
            id=vid,
            kind=spec.kind,
            position=tuple(map(float, me + [0.005 * k, 0.0, 0.0] + 0.01 * rng.normal(size=3))),
            velocity=tuple(map(float, 0.1 * rng.normal(size=3))),
            euler=tuple(map(float, 0.05 * rng.normal(size=3))),
            omega=tuple(map(float, 0.05 * rng.normal(size=3))),
        )
        out.append((shared, state))
    return spec, out


def agent_case(vid: str, ticks: int = 2000) -> Callable[[], None]:
    """A containment agent (built from the scenario, on a FakeNode) and a closure serving one
    tick: the neighbours' shared states of the tick before go into the store (what the
    subscriber threads do, in the same process), then ``Agent.step``. Nothing ever waits."""
    spec, ticks_data = _containment_ticks(vid, ticks)
    agent = agent_mod.Agent(FakeNode(), spec, build_controller(spec))  # type: ignore[arg-type]
    store = agent.neighbours
    offset = 0  # tick numbers keep growing over repeats (the store drops old ones)
    i = 0

    def step() -> None:
        nonlocal i, offset
        if i == ticks:
            i, offset = 0, offset + ticks
        shared, state = ticks_data[i]
        i += 1
        k = state.k + offset
        for m in shared:
            store.put(m.id, k - 1, m)
        agent.step(state if not offset else msgspec.structs.replace(state, k=k))

    return step


def tick_case(vid: str, ticks: int = 2000) -> Callable[[], None]:
    """The pure tick of the same agent on the same inputs (the neighbours' mapping built as
    ``Agent.gather`` builds it)."""
    assert pure is not None
    spec, ticks_data = _containment_ticks(vid, ticks)
    params = pure.TickParams.from_spec(spec)
    state = pure.TickState.initial(params, build_controller(spec))
    inputs = [pure.TickInputs(st, {m.id: m for m in shared}) for shared, st in ticks_data]
    i = 0

    def step() -> None:
        nonlocal i
        if i == ticks:
            i = 0
        pure.tick(state, inputs[i], params)
        i += 1

    return step


# --------------------------------------------------------------------------------------------
# timing


def _window(fn: Callable[[], object], min_time: float) -> float:
    """CPU microseconds per call of fn (this thread's CPU time, ``time.thread_time``: time the
    thread spends preempted by a loaded machine's other processes does not count) over one
    window of at least min_time seconds of it."""
    clock = time.thread_time
    n, t0 = 0, clock()
    while True:
        for _ in range(50):
            fn()
        n += 50
        dt = clock() - t0
        if dt >= min_time:
            return dt / n * 1e6


def best(fns: list[Callable[[], object]], rounds: int = 5, min_time: float = 0.1) -> list[float]:
    """Microseconds per call of each of ``fns``: best of ``rounds`` alternating windows."""
    for fn in fns:
        fn()
    out = [float("inf")] * len(fns)
    for _ in range(rounds):
        for j, fn in enumerate(fns):
            out[j] = min(out[j], _window(fn, min_time))
    return out


def cases() -> list[tuple[str, list[Callable[[], object]]]]:
    """(name, [fn] or [tick, node]) per case."""
    out: list[tuple[str, list[Callable[[], object]]]] = []
    for n, n_obs in ((4, 0), (4, 5), (20, 0), (20, 5)):
        g, p_s, v_s, p_d, p_j, v_j, obs = flocking_inputs(n, n_obs)
        pt, vt, dt = (tuple(x.tolist()) for x in (p_s, v_s, p_d))
        pj, vj = [tuple(r) for r in p_j.tolist()], [tuple(r) for r in v_j.tolist()]
        rows = obs.tolist()
        out.append(
            (
                f"flocking.total_rows n={n} obstacles={n_obs}",
                [lambda g=g, a=(pt, vt, dt, pj, vj, rows): flocking.total_rows(g, *a)],
            )
        )
    for law, model in (
        ("pd", "quadrotor"),
        ("pd", "mares"),
        ("l1", "quadrotor"),
        ("l1", "mares"),
        ("pd", "point"),
    ):
        c, kind = cascade(law, model)
        st = vehicle_state(kind)
        ref = Reference(
            position=np.asarray(st.position) + 1.0, velocity=np.array([0.3, -0.2, 0.1]), yaw=0.3
        )
        c.reset(st)
        for _ in range(20):  # fill the delay line (L1: the realised-input path runs)
            c.command(st, ref, DT)
        out.append(
            (
                f"Cascade.command {law.upper()}+{model}",
                [lambda c=c, s=st, r=ref: c.command(s, r, DT)],
            )
        )
    out.append(("L1Law.accel (projection, no allocator)", [l1_law_case()]))
    for vid, what in (("uav1", "leader, quadrotor"), ("auv2", "follower, mares")):
        fns: list[Callable[[], object]] = [agent_case(vid)]
        if pure is not None:
            fns.insert(0, tick_case(vid))
        out.append((f"containment {vid} ({what})", fns))
    return out


def measure(
    k: str = "", rounds: int = 5, window: float = 0.1, log: Callable[[str], None] | None = print
) -> dict[str, list[float]]:
    """CPU us per call of every case whose name contains ``k``: ``[us]``, or for the
    containment agents ``[tick us, Agent.step us]`` (``[Agent.step us]`` without agents/tick.py);
    ``log`` gets one line per case."""
    if log is not None:
        log(f"{'case':<44} {'us':>8} {'Agent.step us':>14} {'node us':>8}")
    out: dict[str, list[float]] = {}
    for name, fns in cases():
        if k not in name:
            continue
        us = best(fns, rounds, window)
        out[name] = us
        if log is None:
            continue
        if name.startswith("containment"):
            tick_us = f"{us[0]:>8.1f}" if len(us) == 2 else f"{'-':>8}"
            glue = f"{us[-1] - us[0]:>8.1f}" if len(us) == 2 else f"{'-':>8}"
            log(f"{'tick / ' + name:<44} {tick_us} {us[-1]:>14.1f} {glue}")
        else:
            log(f"{name:<44} {us[0]:>8.1f}")
    return out


def l1_step_us(measured: dict[str, list[float]]) -> dict[str, float]:
    """``Cascade.command`` with L1 per vehicle model (quadrotor, mares) among ``measured``."""
    return {
        m: measured[f"Cascade.command L1+{m}"][0]
        for m in ("quadrotor", "mares")
        if f"Cascade.command L1+{m}" in measured
    }


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=5, help="alternating windows per case")
    ap.add_argument("--window", type=float, default=0.1, help="seconds per window")
    ap.add_argument("-k", default="", help="only cases whose name contains this")
    ap.add_argument(
        "--no-rtf",
        action="store_true",
        help="skip the L1 / baseline containment runs (bench.l1_rtf)",
    )
    ap.add_argument("--rtf-duration", type=float, default=20.0, help="sim seconds per run")
    ap.add_argument("--rtf-rounds", type=int, default=3, help="runs per law")
    args = ap.parse_args(argv)
    after = measure(args.k, args.rounds, args.window, log=lambda line: print(line, flush=True))
    l1_rows = l1_step_us(after)
    if len(l1_rows) == 2:
        worst = max(l1_rows.values())
        pd = {m: after.get(f"Cascade.command PD+{m}", [None])[0] for m in ("quadrotor", "mares")}
        detail = ", ".join(
            f"{m} {v:.1f} us (PD {pd[m]:.1f})" if pd[m] else f"{m} {v:.1f} us"
            for m, v in l1_rows.items()
        )
        ok = "PASS" if worst <= L1_TARGET_US else "MISS"
        print(
            f"{ok:<4}  L1 step: Cascade.command with L1 {worst:.1f} us "
            f"(target <= {L1_TARGET_US:g} us): {detail}",
            flush=True,
        )
    if not args.no_rtf and not args.k:
        rtfs = l1_rtf.measure(args.rtf_duration, args.rtf_rounds)
        print(l1_rtf.verdict_line(rtfs, args.rtf_duration), flush=True)


if __name__ == "__main__":
    main()
