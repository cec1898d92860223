"""The ceiling of zfleet's lock-step layout: the same protocol and compute over raw zenoh.

``python -m bench.skeleton`` runs one scenario (containment by default) lock-step three ways,
interleaved, and prints each real-time factor and the ratios (issue 23.3: "keep the skeleton in
bench/ as the ceiling, as ``decode@p2p`` is for throughput"):

- ``zfleet``: ``zfleet run NAME --no-report`` (one process per agent, clients of the
  launcher's router), its ``realtime_factor`` from metrics.json.
- ``skeleton``: the same processes and message pattern with zfleet's pub/sub layer taken out.
  Agents are zfleet's own :class:`~zfleet.agents.agent.Agent` (guidance, flocking, safety
  filter, L1 / PD cascade, the neighbour store and its k - 1 wait: the same compute and the
  same protocol logic) on a :class:`RawNode` that puts msgspec bytes with
  ``session.put``-style publishers (RELIABLE, congestion BLOCK, as zfleet's lock-step keys) and
  decodes with one ``msgspec.msgpack.Decoder`` per subscription; no QoS pipeline, no
  liveliness, no discovery tokens, no counters. The world is a loop over zfleet's own
  ``Plant``, ``DelayLine`` and ``Disturbances`` (the same physics, overlapped with the agents'
  compute as the world server does), publishing ``ClockTick`` and each ``VehicleState`` and
  waiting for every command of the tick. Same router layout (an in-process router in the
  parent), same session configuration (``zfleet.middleware.dds.session.open_session``).
- ``skeleton-zero``: the skeleton with no compute (agents answer a state with a zero command
  at once, the world does not integrate): the ceiling of the layout itself.

Recording, metrics samples and diagnostics are left out of the skeleton: they are part of
what zfleet costs, which is the point of the comparison.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import msgspec

ROOT = Path(__file__).resolve().parent.parent
READY = "bench/skeleton/ready"
PROGRESS = False  # the world's progress lines: on when run as ``python -m bench.skeleton``


class _Nop:
    def __getattr__(self, _name: str) -> Callable[..., None]:
        return lambda *_a, **_k: None

    def snapshot(self) -> dict[str, int]:
        return {}


class RawPublisher:
    """``put(msg)``: msgpack-encode and put on a raw zenoh publisher."""

    def __init__(self, session: Any, key: str) -> None:
        import zenoh

        self._pub = session.declare_publisher(
            key,
            congestion_control=zenoh.CongestionControl.BLOCK,
            reliability=zenoh.Reliability.RELIABLE,
        )
        self._enc = msgspec.msgpack.Encoder().encode

    def put(self, msg: Any) -> bool:
        self._pub.put(self._enc(msg))
        return True


class RawNode:
    """Just enough of zfleet's ``Node`` for an ``Agent``, on raw zenoh: typed decode per
    subscription, callbacks on zenoh's thread; liveliness and tokens are no-ops (the world
    counts one ``ready`` put per agent instead)."""

    def __init__(self, session: Any, name: str) -> None:
        self.session = session
        self.name = name
        self.counters = _Nop()
        self.ratelog = _Nop()
        self._subs: list[Any] = []

    def publisher(self, key: str, _qos: object = None) -> RawPublisher:
        return RawPublisher(self.session, key)

    def subscriber(
        self, key: str, typ: type, _qos: object, callback: Callable[[Any, str], None]
    ) -> None:
        dec = msgspec.msgpack.Decoder(typ).decode

        def on_sample(sample: Any) -> None:
            callback(dec(sample.payload.to_bytes()), str(sample.key_expr))

        self._subs.append(self.session.declare_subscriber(key, on_sample))

    def liveliness(self, *_a: object, **_k: object) -> None:
        return None

    def declare_token(self, _key: str) -> None:
        self.session.put(READY, self.name.encode())


# ---- processes --------------------------------------------------------------------------
def _scenario(name: str, duration: float) -> Any:
    from zfleet.launch.scenario import load

    return load(name, sets=[f"duration={duration}"])


def run_agents(cfg: dict[str, Any]) -> int:
    """One process hosting ``cfg['ids']`` (one agent each by default)."""
    from zfleet.agents.agent import Agent
    from zfleet.agents.factory import build_controller
    from zfleet.agents.host import BatchedNode, Batcher, host_name
    from zfleet.launch.scenario import agent_spec
    from zfleet.middleware.dds.session import open_session
    from zfleet.middleware.fleet.keys import FleetKeys
    from zfleet.middleware.fleet.messages import Command, VehicleState

    sc = _scenario(cfg["scenario"], cfg["duration"])
    session = open_session(cfg.get("zmode", "client"), connect=cfg["connect"])
    threads, agents = [], []
    batcher: Batcher | None = None
    if cfg.get("batch"):  # zfleet's own batcher (agents/host.py) on a RawNode
        fleet_ids = [v.id for v in sc.vehicles]
        batcher = Batcher(
            RawNode(session, f"host-{cfg['ids'][0]}"),  # type: ignore[arg-type]
            host_name(fleet_ids, cfg["ids"], cfg["batch"]),
            [agent_spec(sc, v) for v in cfg["ids"]],
            fleet_ids,
            cfg["batch"],
        )
    for vid in cfg["ids"]:
        spec = agent_spec(sc, vid)
        node: Any = RawNode(session, vid)
        if batcher is not None:
            node = BatchedNode(node, batcher, vid)
        if cfg["zero"]:  # no compute: a zero command per state, at once
            keys = FleetKeys(spec.fleet)
            pub, dims = RawPublisher(session, keys.cmd(vid)), cfg["dims"][vid]

            def answer(
                msg: VehicleState,
                _key: str,
                pub: RawPublisher = pub,
                vid: str = vid,
                dims: int = dims,
            ) -> None:
                pub.put(Command(k=msg.k, t=msg.t, id=vid, u=(0.0,) * dims))

            node.subscriber(keys.state(vid), VehicleState, None, answer)
            node.declare_token(vid)
            continue
        agent = Agent(node, spec, build_controller(spec))
        agents.append(agent)
        t = threading.Thread(target=agent.run, daemon=True)
        t.start()
        threads.append(t)
    sys.stdout.write(json.dumps({"ready": True}) + "\n")
    sys.stdout.flush()
    sys.stdin.readline()  # the parent says when the run is over
    for a in agents:
        a.stop()
    for t in threads:
        t.join(timeout=5)
    session.close()
    return 0


def run_world(cfg: dict[str, Any], spawn: Callable[[], None]) -> dict[str, Any]:
    """The lock-step loop, in the parent process on its own session; ``spawn()`` starts the
    agents once the world's subscriptions exist (their ``ready`` puts are not stored)."""
    import numpy as np

    from zfleet.launch.scenario import world_spec
    from zfleet.middleware.dds.session import open_session
    from zfleet.middleware.fleet.keys import FleetKeys, host_groups
    from zfleet.middleware.fleet.messages import (
        ClockTick,
        Command,
        Commands,
        Obstacles,
        States,
        VehicleState,
        WorldStatus,
    )
    from zfleet.world.actuators import DelayLine
    from zfleet.world.environment import Disturbances
    from zfleet.world.plant import Plant

    spec = world_spec(_scenario(cfg["scenario"], cfg["duration"]))
    keys = FleetKeys(spec.fleet)
    session = open_session(
        cfg.get("zmode", "client"), connect=cfg["connect"], listen=cfg.get("listen", ())
    )
    plant = Plant(spec)
    ids = plant.ids
    hover = plant.hover_inputs()
    delay = DelayLine(DelayLine.ticks([v.tau for v in spec.vehicles], spec.dt), hover)
    dist = Disturbances(spec.environment, plant.n, spec.seed)
    held = [h.copy() for h in hover]
    ready: set[str] = set()
    cmds: dict[str, Command] = {}
    lock, all_in, all_ready = threading.Lock(), threading.Event(), threading.Event()
    want = {"k": -1}
    dec = msgspec.msgpack.Decoder(Command).decode

    def on_ready(sample: Any) -> None:
        with lock:
            ready.add(sample.payload.to_bytes().decode())
            if len(ready) == len(ids):
                all_ready.set()

    def take(c: Command) -> None:
        if c.k == want["k"]:
            cmds[c.id] = c
            if len(cmds) == len(ids):
                all_in.set()

    def on_cmd(sample: Any) -> None:
        c = dec(sample.payload.to_bytes())
        with lock:
            take(c)

    batch = int(cfg.get("batch") or 0)
    dec_batch = msgspec.msgpack.Decoder(Commands).decode

    def on_cmds(sample: Any) -> None:
        b = dec_batch(sample.payload.to_bytes())
        with lock:
            for c in b.commands:
                take(c)

    subs = [
        session.declare_subscriber(READY, on_ready),
        session.declare_subscriber(
            keys.host_cmds("*") if batch else keys.cmd("*"), on_cmds if batch else on_cmd
        ),
    ]
    hosts = host_groups(ids, batch) if batch else {}
    host_of = {v: h for h, m in hosts.items() for v in m}
    host_pubs = {h: RawPublisher(session, keys.host_states(h)) for h in hosts}
    status = RawPublisher(session, keys.status)
    clock = RawPublisher(session, keys.clock)
    state_pubs = [RawPublisher(session, keys.state(v)) for v in ids]
    time.sleep(0.2)  # the subscriptions reach the router
    spawn()
    if not all_ready.wait(120):
        return {"error": f"agents ready: {sorted(ready)} of {len(ids)}"}
    time.sleep(0.5)  # subscriptions reach the router
    RawPublisher(session, keys.obstacles).put(Obstacles(obstacles=spec.obstacles))
    ticks = int(round(spec.duration / spec.dt))
    index = {v: i for i, v in enumerate(ids)}
    late = 0
    t0 = time.perf_counter()
    for k in range(ticks):
        t = k * spec.dt
        if PROGRESS and k % 50 == 0:  # as zfleet's world logs it (bench.profile --threads)
            print(f"skeleton.world: t={t:.1f}/{spec.duration:g} s", flush=True)
        with lock:
            want["k"], cmds = k, {}
            all_in.clear()
        pos, vel = plant.positions().tolist(), plant.velocities().tolist()
        eul, om, xs = plant.eulers().tolist(), plant.omegas().tolist(), plant.full_states()
        clock.put(ClockTick(k=k, t=t, dt=spec.dt))
        batches: dict[str, list[VehicleState]] = {h: [] for h in hosts}
        for i, v in enumerate(spec.vehicles):
            msg = VehicleState(
                k=k,
                t=t,
                id=v.id,
                kind=v.kind,
                position=tuple(pos[i]),
                velocity=tuple(vel[i]),
                euler=tuple(eul[i]),
                omega=tuple(om[i]),
                x=tuple(xs[i]),
            )
            if batch:
                batches[host_of[v.id]].append(msg)
            else:
                state_pubs[i].put(msg)
        for h, states in batches.items():
            host_pubs[h].put(States(k=k, t=t, host=h, states=tuple(states)))
        if not cfg["zero"]:  # physics of inputs issued at k - 1, overlapped as the world does
            wind, current = dist.step(spec.dt)
            plant.step(delay.peek(), wind, current, spec.dt, k)
        if not all_in.wait(spec.step_timeout):
            late += len(ids) - len(cmds)
        with lock:
            for vid, c in cmds.items():
                held[index[vid]] = np.asarray(c.u, float)
        delay.store(held)
    wall = time.perf_counter() - t0
    status.put(WorldStatus(state="done", k=ticks, t=ticks * spec.dt))
    time.sleep(0.2)
    for s in subs:
        s.undeclare()
    session.close()
    return {
        "ticks": ticks,
        "wall_s": wall,
        "realtime_factor": ticks * spec.dt / wall,
        "late_commands": late,
    }


def skeleton(
    scenario: str,
    duration: float,
    zero: bool,
    per_process: int = 1,
    batch: bool = False,
    p2p: bool = False,
) -> dict[str, Any]:
    """One skeleton run: router here, agents as child processes, the world loop here.
    ``per_process`` agents per child; ``batch``: the per-host batches of agents/host.py (its
    Batcher on a RawNode); ``p2p``: world and agents are peers, the world listening on its own
    loopback port (zfleet's ``--data-path p2p``)."""
    from zfleet.launch.scenario import world_spec
    from zfleet.middleware.dds.session import free_port, open_router, tcp_endpoint
    from zfleet.world.plant import Plant

    spec = world_spec(_scenario(scenario, duration))
    if not (spec.overlap and min(v.tau for v in spec.vehicles) >= spec.dt):
        return {"error": "the skeleton overlaps physics and control: needs every tau >= dt"}
    plant = Plant(spec)
    dims = dict(zip(plant.ids, (int(d) for d in plant.input_dims()), strict=True))
    router, eps = open_router()
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(ROOT), env.get("PYTHONPATH")]))
    ids = list(plant.ids)
    groups = [ids[i : i + per_process] for i in range(0, len(ids), per_process)]
    kids: list[subprocess.Popen[str]] = []
    world_ep = tcp_endpoint(free_port())
    net: dict[str, Any] = (
        {"zmode": "peer", "connect": [*eps, world_ep]} if p2p else {"connect": eps}
    )
    k_batch = per_process if batch else 0

    def spawn() -> None:
        for g in groups:
            cfg = {
                "scenario": scenario,
                "duration": duration,
                "ids": g,
                "zero": zero,
                "dims": dims,
                "batch": k_batch,
                **net,
            }
            kids.append(
                subprocess.Popen(
                    [sys.executable, "-m", "bench.skeleton", "--agents", json.dumps(cfg)],
                    cwd=ROOT,
                    env=env,
                    stdin=subprocess.PIPE,
                    stdout=subprocess.PIPE,
                    text=True,
                )
            )

    try:
        world: dict[str, Any] = {
            "scenario": scenario,
            "duration": duration,
            "connect": eps,
            "zero": zero,
            "batch": k_batch,
        }
        if p2p:
            world |= {"zmode": "peer", "listen": [world_ep]}
        return run_world(world, spawn)
    finally:
        for p in kids:
            try:
                assert p.stdin is not None
                p.stdin.write("quit\n")
                p.stdin.flush()
                p.wait(timeout=10)
            except (OSError, subprocess.TimeoutExpired):
                p.kill()
                p.wait()
        router.close()


def zfleet_run(scenario: str, duration: float, extra: list[str]) -> dict[str, Any]:
    from .scenarios import zfleet_bin

    with tempfile.TemporaryDirectory(prefix="zfleet-skel-") as tmp:
        out = Path(tmp) / "run"
        proc = subprocess.run(
            [
                *zfleet_bin(),
                "run",
                scenario,
                "--duration",
                str(duration),
                "--out",
                str(out),
                "--no-report",
                *extra,
            ],
            capture_output=True,
            text=True,
            cwd=ROOT,
            timeout=600,
        )
        m = out / "metrics.json"
        if proc.returncode != 0 or not m.exists():
            return {"error": f"exit {proc.returncode}: {proc.stderr.strip()[-300:]}"}
        d = json.loads(m.read_text())
        return {k: d.get(k) for k in ("ticks", "wall_time_s", "realtime_factor", "late_commands")}


# 1e: one process per agent (the paper scenarios' default) against its skeleton; zfleet-p2p is
# the same with --data-path p2p (the router off the lock-step path)
CASES = ("zfleet", "zfleet-p2p", "skeleton", "skeleton-zero")
# 1f: one host of every agent, batched (agents/host.py), through the router and peer to peer
HOST_CASES = ("zfleet-host", "zfleet-host-p2p", "skeleton-host", "skeleton-host-p2p")
ONE_HOST = 64  # agents per process for the one-host cases: all of them


def _children_cpu() -> float:
    ru = resource.getrusage(resource.RUSAGE_CHILDREN)
    return ru.ru_utime + ru.ru_stime


def run_case_cpu(case: str, scenario: str, duration: float) -> tuple[float, float]:
    """(CPU seconds of every process, real-time factor) of one run of ``case`` in a fresh
    process tree (router, world, agents, start-up included)."""
    if case == "zfleet":
        with tempfile.TemporaryDirectory(prefix="zfleet-skel-") as tmp:
            from .scenarios import zfleet_bin

            out = Path(tmp) / "run"
            cpu0 = _children_cpu()
            subprocess.run(
                [
                    *zfleet_bin(),
                    "run",
                    scenario,
                    "--duration",
                    str(duration),
                    "--out",
                    str(out),
                    "--no-report",
                ],
                cwd=ROOT,
                capture_output=True,
                timeout=600,
                check=True,
            )
            cpu = _children_cpu() - cpu0
            rtf = json.loads((out / "metrics.json").read_text())["realtime_factor"]
        return cpu, float(rtf)
    cpu0 = _children_cpu()
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "bench.skeleton",
            "--case",
            case,
            "--scenario",
            scenario,
            "--duration",
            str(duration),
            "--repeat",
            "1",
        ],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=600,
        check=True,
    )
    cpu = _children_cpu() - cpu0
    rtf = float(proc.stdout.split(f"median {case}")[1].split("x")[0])
    return cpu, rtf


def cpu_per_tick(
    scenario: str,
    short: float,
    long: float,
    dt: float,
    cases: tuple[str, ...] = ("zfleet", "skeleton"),
    log: Callable[[str], None] = print,
) -> dict[str, float]:
    """Milliseconds of CPU per tick of each case, all processes together: the CPU of a
    ``long`` run less that of a ``short`` one, over the ticks between (start-up and shutdown
    cancel out). Unlike the real-time factor it hardly moves with a shared machine's load."""
    out = {}
    for case in cases:
        (c1, r1), (c2, r2) = (
            run_case_cpu(case, scenario, short),
            run_case_cpu(case, scenario, long),
        )
        out[case] = (c2 - c1) / ((long - short) / dt) * 1e3
        log(
            f"  {case:<14} CPU {c1:.1f} s ({short:g} s sim, rtf {r1:.2f}x), {c2:.1f} s "
            f"({long:g} s, rtf {r2:.2f}x): {out[case]:.2f} ms per tick"
        )
    return out


def run_case(case: str, scenario: str, duration: float) -> dict[str, Any]:
    """One run of ``case`` (:data:`CASES`, :data:`HOST_CASES`)."""
    p2p = case.endswith("-p2p")
    host = "-host" in case
    if case.startswith("zfleet"):
        extra = ["--agents-per-process", str(ONE_HOST), "--share-session"] if host else []
        return zfleet_run(scenario, duration, [*extra, *(["--data-path", "p2p"] if p2p else [])])
    return skeleton(
        scenario,
        duration,
        zero=case == "skeleton-zero",
        per_process=ONE_HOST if host else 1,
        batch=host,
        p2p=p2p,
    )


def run(
    scenario: str,
    duration: float,
    repeat: int,
    log: Callable[[str], None] = print,
    cases: tuple[str, ...] = CASES,
    errors: dict[str, str] | None = None,
) -> dict[str, list[float]]:
    """``repeat`` interleaved rounds of every case; real-time factors per case (a failed run
    adds none; its error goes to ``errors[case]``, the last one kept)."""
    rtf: dict[str, list[float]] = {c: [] for c in cases}
    for r in range(repeat):
        for case in cases:
            res = run_case(case, scenario, duration)
            if res.get("error"):
                log(f"  round {r + 1} {case:<18} ERROR {res['error']}")
                if errors is not None:
                    errors[case] = str(res["error"])
                continue
            rtf[case].append(float(res["realtime_factor"]))
            log(
                f"  round {r + 1} {case:<18} rtf {res['realtime_factor']:.2f}x  "
                f"late {res.get('late_commands')}"
            )
    return rtf


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        prog="python -m bench.skeleton",
        description="zfleet lock-step against a raw-zenoh skeleton of the same protocol and "
        "compute (and the skeleton with no compute): real-time factors, ratios.",
    )
    ap.add_argument("--scenario", default="containment")
    ap.add_argument("--duration", type=float, default=8.0, help="sim seconds per run")
    ap.add_argument("--repeat", type=int, default=3, help="interleaved rounds")
    ap.add_argument(
        "--case",
        choices=CASES + HOST_CASES,
        action="append",
        help="only this case (repeatable; default: all)",
    )
    ap.add_argument(
        "--cpu",
        metavar="SHORT,LONG",
        help="instead: CPU ms per tick of zfleet and the skeleton, all processes, "
        "from runs of SHORT and LONG sim seconds",
    )
    ap.add_argument(
        "--hosts",
        action="store_true",
        help="also the one-host batched cases (1f: " + ", ".join(HOST_CASES) + ")",
    )
    ap.add_argument("--only-hosts", action="store_true", help="only the one-host cases")
    ap.add_argument("--agents", help=argparse.SUPPRESS)  # child process mode
    a = ap.parse_args(argv)
    if a.agents:
        return run_agents(json.loads(a.agents))
    global PROGRESS
    PROGRESS = True
    cases = HOST_CASES if a.only_hosts else CASES + HOST_CASES if a.hosts else CASES
    print(
        f"bench.skeleton: {a.scenario}, {a.duration:g} s sim, {a.repeat} round(s), "
        f"loadavg {' '.join(f'{x:.2f}' for x in os.getloadavg())}",
        flush=True,
    )
    if a.cpu:
        short, long = (float(x) for x in a.cpu.split(","))
        dt = _scenario(a.scenario, short).clock.dt
        ms = cpu_per_tick(a.scenario, short, long, dt, tuple(a.case or ("zfleet", "skeleton")))
        if "zfleet" in ms and "skeleton" in ms:
            print(
                f"  zfleet - skeleton           {ms['zfleet'] - ms['skeleton']:.2f} ms per "
                f"tick ({ms['zfleet'] / ms['skeleton']:.2f}x the CPU)"
            )
        return 0
    rtf = run(a.scenario, a.duration, a.repeat, cases=tuple(a.case) if a.case else cases)
    med = {c: statistics.median(v) for c, v in rtf.items() if v}
    for c, v in med.items():
        print(f"  median {c:<18} {v:.2f}x real time ({len(rtf[c])} runs)")
    for a_, b_ in (
        ("zfleet", "skeleton"),
        ("zfleet-p2p", "zfleet"),
        ("skeleton", "skeleton-zero"),
        ("zfleet-host", "skeleton-host"),
        ("zfleet-host-p2p", "skeleton-host-p2p"),
        ("zfleet-host-p2p", "zfleet-host"),
    ):
        if a_ in med and b_ in med:
            print(f"  {a_ + ' / ' + b_:<38} {med[a_] / med[b_]:.2f}x")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
