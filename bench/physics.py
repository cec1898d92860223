"""Physics and controller cost (issues 3, 4 and 9): ``python -m bench.physics``.

* physics vehicle-steps per second (one world tick of ``dt`` = 10 ms, i.e. 5 RK4 sub-steps of
  ``physics_dt``, per call) for N = 1, 10, 100, 1000 vehicles of each kind: numpy batched (one
  model call for all N), numpy one by one (N calls of one vehicle), and the compiled numba
  kernels (world/kernels.py, the whole tick in one call), with their ratios;
* the cost of one world tick (Plant.step) for the paper's 9 vehicles (4 + 5), numpy vs numba;
* a world's start-up cost of the kernels (import + cached compile), measured in a fresh process;
* the controller cost per agent per tick (position law + vehicle allocator), in microseconds.

Ratios are measured in the same run; absolute numbers move with the machine's load.
``python -m bench`` (``make bench``) runs it as its part ``physics`` into docs/BENCHMARKS.md.
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
from collections.abc import Callable

import numpy as np

from zfleet.agents.control import Cascade, PDLaw, Reference
from zfleet.agents.l1 import L1Law, L1Params
from zfleet.agents.outer_loops import AuvAllocator, QuadrotorAllocator
from zfleet.agents.pid import PIDLaw
from zfleet.launch.scenario import load, world_spec
from zfleet.middleware.fleet.messages import VehicleState
from zfleet.world import fast
from zfleet.world.mares import Mares
from zfleet.world.model import Environment, VehicleModel, integrate
from zfleet.world.plant import Plant
from zfleet.world.quadrotor import Quadrotor

H = 0.002
DT = 0.01
SUB = int(round(DT / H))  # RK4 sub-steps per tick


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


def _tick_rate(model: VehicleModel, x: np.ndarray, u: np.ndarray, env: Environment) -> float:
    """Vehicle-steps per second of integrate() over one tick for the batch x."""
    integrate(model, x, u, env, DT, H)  # warm (kernels load/compile outside the timing)
    return _rate(lambda: integrate(model, x, u, env, DT, H)) * SUB * x.shape[0]


def physics_rows(sizes: tuple[int, ...] = (1, 10, 100, 1000)) -> list[list[str]]:
    rows = []
    jit = fast.jit_available()
    for make in (Quadrotor, Mares):
        model = make(jit=False)
        fast_model = make(jit=True) if jit else None
        for n in sizes:
            x = model.initial_state(np.zeros((n, 3)), np.zeros((n, 3)))
            u = model.hover_input(n)
            env = Environment(n)
            batched = _tick_rate(model, x, u, env)
            one_env = Environment(1)
            xs, us = x[:1], u[:1]
            k = min(n, 100)  # time k single-vehicle calls, scale to n

            def single(
                m: VehicleModel = model,
                xs: np.ndarray = xs,
                us: np.ndarray = us,
                k: int = k,
                one_env: Environment = one_env,
            ) -> None:
                for _ in range(k):
                    integrate(m, xs, us, one_env, DT, H)

            one = _rate(single) * k * SUB
            jitted = _tick_rate(fast_model, x, u, env) if fast_model is not None else None
            rows.append(
                [
                    model.kind,
                    str(n),
                    f"{one:,.0f}",
                    f"{batched:,.0f}",
                    f"{batched / one:.1f}x",
                    f"{jitted:,.0f}" if jitted else "n/a",
                    f"{jitted / batched:.1f}x" if jitted else "n/a",
                ]
            )
    return rows


def _plant_tick_us(no_jit: bool) -> tuple[float, bool]:
    """us per Plant.step of the containment fleet with the numpy path or the kernels."""
    old = os.environ.get("ZFLEET_NO_JIT")
    os.environ["ZFLEET_NO_JIT"] = "1" if no_jit else "0"
    try:
        spec = world_spec(load("containment"))
        plant = Plant(spec)
    finally:
        if old is None:
            del os.environ["ZFLEET_NO_JIT"]
        else:
            os.environ["ZFLEET_NO_JIT"] = old
    used = all(getattr(g.model, "jit", False) for g in plant.groups)
    u = plant.hover_inputs()
    w, c = np.zeros((plant.n, 3)), np.zeros((plant.n, 3))
    k = [0]

    def tick() -> None:
        plant.step(u, w, c, spec.dt, k[0])
        k[0] += 1

    return 1e6 / _rate(tick, 1.0), used


def world_tick_rows() -> list[list[str]]:
    numpy_us, _ = _plant_tick_us(no_jit=True)
    rows = [["numpy", f"{numpy_us:,.0f}", f"{DT * 1e6 / numpy_us:.2f}x", "1.0x"]]
    if fast.jit_available():
        jit_us, used = _plant_tick_us(no_jit=False)
        name = "numba kernels" if used else "numba requested, numpy used"
        rows.append(
            [name, f"{jit_us:,.0f}", f"{DT * 1e6 / jit_us:.2f}x", f"{numpy_us / jit_us:.1f}x"]
        )
    return rows


STARTUP = """
import time
t0 = time.perf_counter()
import numpy as np
from zfleet.launch.scenario import load, world_spec
from zfleet.world.plant import Plant
t1 = time.perf_counter()
Plant(world_spec(load("containment")))  # warms the kernels up
print(t1 - t0, time.perf_counter() - t1)
"""


def startup_rows() -> list[list[str]]:
    """Import and Plant() (kernel load) time in a fresh process, numpy vs numba (warm cache:
    run once first so the on-disk cache is filled)."""
    rows = []
    modes = [("numpy", "1")] + ([("numba kernels", "0")] if fast.jit_available() else [])
    for name, no_jit in modes:
        env = {**os.environ, "ZFLEET_NO_JIT": no_jit}
        best = (float("inf"), float("inf"))
        for _ in range(2):
            r = subprocess.run(
                [sys.executable, "-c", STARTUP],
                capture_output=True,
                text=True,
                env=env,
                check=True,
                timeout=300,
            )
            imp, plant = (float(v) for v in r.stdout.split())
            best = min(best, (imp, plant), key=sum)
        rows.append([name, f"{best[0] * 1e3:,.0f}", f"{best[1] * 1e3:,.0f}"])
    return rows


def _state(kind: str, k: int) -> VehicleState:
    z = -10.0 if kind == "uav" else 5.0
    return VehicleState(
        k=k,
        t=k * 0.01,
        id="v",
        kind=kind,
        position=(0.1, 0.2, z),
        velocity=(0.3, 0.0, 0.0),
        euler=(0.01, 0.02, 0.0),
        omega=(0.0, 0.0, 0.0),
        x=tuple([0.0] * 12),
    )


def controller_rows() -> list[list[str]]:
    rows = []
    laws = {
        "baseline": lambda: PDLaw(1.0, 3.0),
        "pid": lambda: PIDLaw(1.0, 3.0),
        "l1 (projection)": lambda: L1Law(L1Params(kp=1.0, kd=3.0)),
        "l1 (piecewise)": lambda: L1Law(L1Params(kp=1.0, kd=3.0, adaptation="piecewise")),
    }
    allocs = {"uav": QuadrotorAllocator, "auv": AuvAllocator}
    for kind, alloc in allocs.items():
        base = None
        for name, make in laws.items():
            ctrl = Cascade(make(), alloc())
            ref = Reference(
                position=np.array([1.0, 0.0, -10.0 if kind == "uav" else 5.0]),
                velocity=np.array([0.5, 0.0, 0.0]),
            )
            tick = [0]

            def step(
                ctrl: Cascade = ctrl, ref: Reference = ref, kind: str = kind, tick: list[int] = tick
            ) -> None:
                ctrl.command(_state(kind, tick[0]), ref, 0.01)
                tick[0] += 1

            us = 1e6 / _rate(step)
            base = base or us
            rows.append([kind, name, f"{us:,.0f}", f"{us / base:.1f}x"])
    return rows


def table(head: list[str], rows: list[list[str]]) -> list[str]:
    return [
        "| " + " | ".join(head) + " |",
        "|" + "|".join(["---"] + ["---:"] * (len(head) - 1)) + "|",
        *("| " + " | ".join(r) + " |" for r in rows),
        "",
    ]


def main() -> list[str]:
    out = [
        "## Physics (issues 3, 9): vehicle-steps per second over one 10 ms tick "
        f"({SUB} RK4 sub-steps of {H * 1e3:g} ms)",
        "",
    ]
    out += table(
        [
            "kind",
            "vehicles",
            "numpy one by one",
            "numpy batched",
            "batched / one",
            "numba batched",
            "numba / numpy",
        ],
        physics_rows(),
    )
    out += [
        "## One world tick of the paper's containment fleet (Plant.step, 9 vehicles: "
        "4 quadrotors + 5 MARES, 10 ms / 2 ms)",
        "",
    ]
    out += table(
        ["physics", "us per tick", "physics-only real-time factor", "speed-up"], world_tick_rows()
    )
    out += ["## World start-up (fresh process, warm numba cache)", ""]
    out += table(["physics", "imports ms", "Plant() incl. kernel load ms"], startup_rows())
    out += ["## Controller cost per agent per tick (position law + outer loop)", ""]
    out += table(["kind", "law", "us per tick", "vs baseline"], controller_rows())
    return out


if __name__ == "__main__":
    # `make bench` (python -m bench) puts these tables in docs/BENCHMARKS.md; alone: print them
    print("\n".join(main()))
