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

* batched hosts (``host:`` rows, :func:`host_case`): every host of the swarm at N = 100 (13
  agents per host, PD, point models) and of containment (its 9 agents in one host, L1) in this
  process on an in-process bus, no Zenoh: CPU per agent-tick of what a host's receive thread
  runs for the world's States (Batcher, each agent's tick, the shared states to the neighbours
  on the host and to the other hosts' Batchers), the best of alternating windows; and
  containment again with the CPU caches overwritten before each tick, as a real host's are
  by the world and router running between its ticks (:func:`host_case`, ``evict``).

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


class _BusPub:
    """A host's batch writer on the in-process bus: SharedStates reach the other hosts'
    subscriptions at once; everything else is dropped (counted)."""

    def __init__(self, bus: dict[str, list[Callable[[Any, str], None]]], key: str) -> None:
        self.bus, self.key, self.sent = bus, key, 0

    def put(self, msg: object, *_a: object, **_k: object) -> bool:
        self.sent += 1
        for cb in self.bus.get(self.key, ()):
            cb(msg, self.key)
        return True


class _BusNode(FakeNode):
    """FakeNode whose subscriptions and writers meet on one in-process bus (key -> callbacks)."""

    def __init__(self, bus: dict[str, list[Callable[[Any, str], None]]]) -> None:
        super().__init__()
        self.bus = bus

    def publisher(self, key: str, *_a: object, **_k: object) -> _BusPub:  # type: ignore[override]
        return _BusPub(self.bus, key)

    def subscriber(self, key: str, _t: object, _q: object, cb: Any = None, *_a: object) -> None:
        self.bus.setdefault(key, []).append(cb)


def host_case(
    scenario: str, sets: list[str], batch: int, ticks: int = 1200, evict: bool = False
) -> tuple[int, Callable[[int], float]]:
    """Every batched host of ``scenario`` (``batch`` agents each, agents/host.py: Batcher,
    BatchedNode, the agents) in this process, the hosts' SharedStates between them on an
    in-process bus, no Zenoh: (N, ``serve(n)``), which feeds the next n ticks' States to every
    host (each agent serves inline, as on a host's receive thread) and returns this thread's
    CPU seconds for them. Nobody watches the per-vehicle keys (their writers put nothing), as
    in a run without observers. States drift along x with noise, as in the containment case.

    ``evict``: before each tick (untimed), :data:`EVICT_BYTES` of memory are written, so the
    tick starts with the CPU caches holding someone else's data, as a real host's does: on a
    shared core the world, the router and the other hosts run between two of its ticks. Back
    to back, the same code finds its objects and bytecode still cached."""
    from zfleet.agents.host import BatchedNode, Batcher
    from zfleet.middleware.fleet.keys import FleetKeys, host_groups
    from zfleet.middleware.fleet.messages import States

    sc = load(scenario, sets)
    ids = [v.id for v in sc.vehicles]
    specs = {v.id: agent_spec(sc, v.id) for v in sc.vehicles}
    dt = specs[ids[0]].dt
    keys = FleetKeys(specs[ids[0]].fleet)
    bus: dict[str, list[Callable[[Any, str], None]]] = {}
    hosts = []
    for name, members in host_groups(ids, batch).items():
        b = Batcher(_BusNode(bus), name, [specs[i] for i in members], ids, batch)  # type: ignore[arg-type]
        for vid in members:
            node = BatchedNode(_BusNode(bus), b, vid)  # type: ignore[arg-type]
            agent_mod.Agent(node, specs[vid], build_controller(specs[vid]))  # type: ignore[arg-type]
            for slot in node.slots:
                slot.demand.wanted = False
        if b.shared_demand is not None:
            b.shared_demand.wanted = False
        hosts.append((name, members, b))
    rng = np.random.default_rng(1)
    starts = {v.id: np.asarray(v.start, float) for v in sc.vehicles}

    def states(k: int) -> dict[str, VehicleState]:
        return {
            vid: VehicleState(
                k=k,
                t=k * dt,
                id=vid,
                kind=specs[vid].kind,
                position=tuple(
                    map(float, starts[vid] + [0.005 * k, 0.0, 0.0] + 0.01 * rng.normal(size=3))
                ),
                velocity=tuple(map(float, [0.5, 0.0, 0.0] + 0.1 * rng.normal(size=3))),
                euler=tuple(map(float, 0.05 * rng.normal(size=3))),
                omega=tuple(map(float, 0.05 * rng.normal(size=3))),
            )
            for vid in ids
        }

    # tick 0's shared states, as if every agent had served it: tick 1 on needs nothing else
    for _name, members, b in hosts:
        s0 = states(0)
        for vid in members:
            s = s0[vid]
            b.add_shared(SharedState(k=0, t=0.0, id=vid, position=s.position, velocity=s.velocity))
    batches = []
    for k in range(1, ticks + 1):
        sk = states(k)
        batches.append(
            [
                (
                    b,
                    States(k=k, t=k * dt, host=name, states=tuple(sk[i] for i in members)),
                    keys.host_states(name),
                )
                for name, members, b in hosts
            ]
        )
    at = 0

    def serve(n: int) -> float:
        nonlocal at
        if at + n > len(batches):
            raise RuntimeError(f"host case: {len(batches)} ticks prepared, {at + n} asked for")
        todo = batches[at : at + n]
        at += n
        if not evict:
            t0 = time.thread_time()
            for row in todo:
                for b, msg, key in row:
                    b._on_states(msg, key)
            return time.thread_time() - t0
        spent = 0.0
        for row in todo:
            junk[::64] += 1  # a write to every cache line (untimed)
            t0 = time.thread_time()
            for b, msg, key in row:
                b._on_states(msg, key)
            spent += time.thread_time() - t0
        return spent

    junk = np.zeros(EVICT_BYTES, np.uint8) if evict else np.zeros(0, np.uint8)
    return len(ids), serve


# 4x the L1 + L2 caches of the development machine's 2 cores (4 MiB of L2; its L3 is a
# shared 480 MiB one, which a real run does not flush either)
EVICT_BYTES = 16 * 1024 * 1024
# (row name, scenario, overrides, agents per host, caches evicted before each tick)
HOST_CASES: tuple[tuple[str, str, list[str], int, bool], ...] = (
    (
        "host: swarm 100, 13/host, per agent-tick",
        "swarm",
        ["swarm.followers=96", "clock.dt=0.02"],
        13,
        False,
    ),
    ("host: containment 9, 1 host, per agent-tick", "containment", [], 9, False),
    ("host: containment 9, caches evicted per tick", "containment", [], 9, True),
)


def host_best(serve: Callable[[int], float], n_agents: int, windows: int, per: int) -> float:
    """CPU us per agent-tick: the best of ``windows`` windows of ``per`` ticks (one warm-up)."""
    serve(1)
    return min(serve(per) / (per * n_agents) for _ in range(windows)) * 1e6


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


def _next(counter: list[int], n: int) -> int:
    """counter[0], then counter[0] + 1 modulo n (a cycling index for a closure)."""
    i = counter[0]
    counter[0] = (i + 1) % n
    return i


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
        # a new state object every tick, as in a run (the AUV allocator keeps the terms of
        # the last two states it saw: one state over and over would hide their cost)
        states = [vehicle_state(kind, seed=i) for i in range(50)]
        st = states[0]
        ref = Reference(
            position=np.asarray(st.position) + 1.0, velocity=np.array([0.3, -0.2, 0.1]), yaw=0.3
        )
        c.reset(st)
        for s in states[:20]:  # fill the delay line (L1: the realised-input path runs)
            c.command(s, ref, DT)
        out.append(
            (
                f"Cascade.command {law.upper()}+{model}",
                [lambda c=c, ss=states, r=ref, n=[0]: c.command(ss[_next(n, len(ss))], r, DT)],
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
    for name, scenario, sets, batch, evict in HOST_CASES:
        if k not in name:
            continue
        windows, per = 2 * rounds, 20
        n_agents, serve = host_case(scenario, sets, batch, ticks=windows * per + 1, evict=evict)
        host_us = host_best(serve, n_agents, windows, per)
        out[name] = [host_us]
        if log is not None:
            log(f"{name:<44} {host_us:>8.1f}")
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
