"""Physics and controller cost (issues 3 and 4): ``python -m bench.physics``.

* physics steps per second (one RK4 step of ``physics_dt``) for N = 1, 10, 100, 1000 vehicles
  of each kind, batched (one model call for all N) vs one by one (N calls of one vehicle);
* the cost of one world tick (10 ms: 5 RK4 sub-steps) for the paper's 9 vehicles (4 + 5);
* the controller cost per agent per tick (position law + vehicle allocator), in microseconds.

Ratios are measured in the same run; absolute numbers move with the machine's load.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from zfleet.agents.control import Cascade, PDLaw, Reference
from zfleet.agents.l1 import L1Law, L1Params
from zfleet.agents.outer_loops import AuvAllocator, QuadrotorAllocator
from zfleet.agents.pid import PIDLaw
from zfleet.launch.scenario import load, world_spec
from zfleet.middleware.messages import VehicleState
from zfleet.world.mares import Mares
from zfleet.world.model import Environment, VehicleModel, rk4_step
from zfleet.world.plant import Plant
from zfleet.world.quadrotor import Quadrotor

ROOT = Path(__file__).resolve().parent.parent
H = 0.002


def _rate(fn: Callable[[], None], min_time: float = 0.3) -> float:
    """Calls per second of fn (best of 3 windows)."""
    best = 0.0
    for _ in range(3):
        n, t0 = 0, time.perf_counter()
        while (dt := time.perf_counter() - t0) < min_time:
            fn()
            n += 1
        best = max(best, n / dt)
    return best


def physics_rows(sizes: tuple[int, ...] = (1, 10, 100, 1000)) -> list[list[str]]:
    rows = []
    for model in (Quadrotor(), Mares()):
        for n in sizes:
            x = model.initial_state(np.zeros((n, 3)), np.zeros((n, 3)))
            u = model.hover_input(n)
            env = Environment(n)
            batched = _rate(lambda m=model, x=x, u=u, e=env: rk4_step(m, x, u, e, H)) * n
            one_env = Environment(1)
            xs, us = x[:1], u[:1]
            k = min(n, 100)  # time k single-vehicle calls, scale to n

            def single(m: VehicleModel = model, xs: np.ndarray = xs, us: np.ndarray = us,
                       k: int = k, one_env: Environment = one_env) -> None:
                for _ in range(k):
                    rk4_step(m, xs, us, one_env, H)
            one = _rate(single) * k
            rows.append([model.kind, str(n), f"{batched:,.0f}", f"{one:,.0f}",
                         f"{batched / one:.1f}x"])
    return rows


def world_tick_row() -> list[str]:
    spec = world_spec(load("containment"))
    plant = Plant(spec)
    u = plant.hover_inputs()
    w, c = np.zeros((plant.n, 3)), np.zeros((plant.n, 3))
    k = [0]

    def tick() -> None:
        plant.step(u, w, c, spec.dt, k[0])
        k[0] += 1
    rate = _rate(tick, 1.0)
    return [f"{plant.n} (4 quadrotors + 5 MARES)", f"{spec.dt * 1e3:g} ms / {H * 1e3:g} ms",
            f"{1e6 / rate:,.0f}", f"{rate * spec.dt:.2f}x"]


def _state(kind: str, k: int) -> VehicleState:
    z = -10.0 if kind == "uav" else 5.0
    return VehicleState(k=k, t=k * 0.01, id="v", kind=kind, position=(0.1, 0.2, z),
                        velocity=(0.3, 0.0, 0.0), euler=(0.01, 0.02, 0.0),
                        omega=(0.0, 0.0, 0.0), x=tuple([0.0] * 12))


def controller_rows() -> list[list[str]]:
    rows = []
    laws = {"baseline": lambda: PDLaw(1.0, 3.0), "pid": lambda: PIDLaw(1.0, 3.0),
            "l1 (projection)": lambda: L1Law(L1Params(kp=1.0, kd=3.0)),
            "l1 (piecewise)": lambda: L1Law(L1Params(kp=1.0, kd=3.0, adaptation="piecewise"))}
    allocs = {"uav": QuadrotorAllocator, "auv": AuvAllocator}
    for kind, alloc in allocs.items():
        base = None
        for name, make in laws.items():
            ctrl = Cascade(make(), alloc())
            ref = Reference(position=np.array([1.0, 0.0, -10.0 if kind == "uav" else 5.0]),
                            velocity=np.array([0.5, 0.0, 0.0]))
            tick = [0]

            def step(ctrl: Cascade = ctrl, ref: Reference = ref, kind: str = kind,
                     tick: list[int] = tick) -> None:
                ctrl.command(_state(kind, tick[0]), ref, 0.01)
                tick[0] += 1
            us = 1e6 / _rate(step)
            base = base or us
            rows.append([kind, name, f"{us:,.0f}", f"{us / base:.1f}x"])
    return rows


def table(head: list[str], rows: list[list[str]]) -> list[str]:
    return ["| " + " | ".join(head) + " |", "|" + "|".join(["---"] + ["---:"] * (len(head) - 1))
            + "|", *("| " + " | ".join(r) + " |" for r in rows), ""]


def main() -> list[str]:
    out = ["## Physics (issue 3): RK4 steps per second, batched vs one by one", ""]
    out += table(["kind", "vehicles", "vehicle-steps/s batched", "vehicle-steps/s one by one",
                  "batched / one"], physics_rows())
    out += ["## One world tick of the paper's containment fleet (Plant.step)", ""]
    out += table(["vehicles", "tick / sub-step", "us per tick", "physics-only real-time factor"],
                 [world_tick_row()])
    out += ["## Controller cost per agent per tick (position law + outer loop)", ""]
    out += table(["kind", "law", "us per tick", "vs baseline"], controller_rows())
    return out


if __name__ == "__main__":
    lines = main()
    print("\n".join(lines))
    path = ROOT / "docs" / "BENCH_PHYSICS.md"
    path.write_text("# Physics and controller benchmarks\n\nCommand: `.venv/bin/python -m "
                    "bench.physics` (also part of `make bench`).\n\n" + "\n".join(lines))
    print(f"wrote {path}")
