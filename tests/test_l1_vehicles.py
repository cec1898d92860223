"""L1 vs the baseline on the paper's vehicles (true plant != nominal), closed loop with the
0.1 s actuator delay, RK4 at 2 ms inside a 10 ms tick: the comparison issue 4 asks for."""

import dataclasses

import numpy as np
import pytest

from zfleet.agents.control import Cascade, PDLaw, Reference
from zfleet.agents.l1 import L1Law, L1Params
from zfleet.agents.outer_loops import AuvAllocator, QuadrotorAllocator
from zfleet.middleware.fleet.messages import VehicleState
from zfleet.world.actuators import DelayLine
from zfleet.world.environment import OrnsteinUhlenbeck
from zfleet.world.mares import Mares, MaresParams
from zfleet.world.model import Environment, integrate
from zfleet.world.quadrotor import Quadrotor, QuadrotorParams

pytestmark = pytest.mark.unit

DT, T, SETTLE = 0.01, 15.0, 5.0


def _track(model, allocator, law, start, env_step):
    """Follow p_d = start + (0.5 t, 0, 0) with the agent's velocity-field reference."""
    x = model.initial_state(np.array([start]), np.zeros((1, 3)))
    env = Environment(1)
    ctrl = Cascade(law, allocator, delay_steps=10)
    delay = DelayLine([10], [model.hover_input(1)[0]])
    errors = []
    for k in range(int(T / DT)):
        t = k * DT
        pos, vel = model.position(x)[0], model.velocity(x)[0]
        st = VehicleState(
            k=k,
            t=t,
            id="v",
            kind=model.kind,
            position=tuple(pos),
            velocity=tuple(vel),
            euler=tuple(model.euler(x)[0]),
            omega=tuple(model.omega(x)[0]),
            x=tuple(x[0]),
        )
        p_d = np.asarray(start) + np.array([0.5 * t, 0.0, 0.0])
        v_ref = np.array([0.5, 0.0, 0.0]) + 1.0 * (p_d - pos)
        u = ctrl.command(st, Reference(position=pos, velocity=v_ref), DT)
        env_step(env)
        x = integrate(model, x, model.saturate(delay.push([u])[0][None]), env, DT, 0.002)
        errors.append(pos - p_d)
    e = np.array(errors)[int(SETTLE / DT) :]
    return np.sqrt(np.mean(e**2, axis=0))


def _mares(rho: float = 1.0, inertia: float = 1.0) -> Mares:
    p = MaresParams()  # the paper's "large variation in the water density" + inertia error
    return Mares(
        dataclasses.replace(
            p, rho=p.rho * rho, ixx=p.ixx * inertia, iyy=p.iyy * inertia, izz=p.izz * inertia
        )
    )


def _quad(inertia: float = 1.0) -> Quadrotor:
    p = QuadrotorParams()
    return Quadrotor(
        dataclasses.replace(p, ix=p.ix * inertia, iy=p.iy * inertia, iz=p.iz * inertia)
    )


def _current(env):
    env.current[:] = (0.25, 0.15, 0.0)


def _still(env):
    return None


def _gusty(seed):
    gusts = OrnsteinUhlenbeck(1, 0.8, 2.0, np.random.default_rng(seed))

    def step(env):
        env.wind[:] = np.array([1.5, -0.8, 0.0]) + gusts.step(DT)

    return step


@pytest.mark.parametrize("adaptation", ["projection", "piecewise"])
def test_l1_beats_baseline_on_mares_under_density_and_inertia_error(adaptation):
    """+15 % water density (the disturbed scenarios'), +50 % inertia, a side current."""
    pd = _track(_mares(1.15, 1.5), AuvAllocator(), PDLaw(1.0, 3.0), [0, 0, 5.0], _current)
    l1 = _track(
        _mares(1.15, 1.5),
        AuvAllocator(),
        L1Law(L1Params(kp=1.0, kd=3.0, adaptation=adaptation)),
        [0, 0, 5.0],
        _current,
    )
    # 15% extra buoyancy lifts the PD-controlled AUV; L1 estimates and cancels it
    # (measured: PD 0.214 m, L1 0.000 m projection / 0.002 m piecewise)
    assert pd[2] > 0.15
    assert l1[2] < 0.2 * pd[2], (pd, l1)
    assert np.linalg.norm(l1) <= 0.5 * np.linalg.norm(pd)


@pytest.mark.parametrize("adaptation", ["projection", "piecewise"])
def test_l1_beats_baseline_on_quadrotor_in_gusty_wind(adaptation):
    """+50 % inertia, 1.5 m/s wind with 0.8 m/s gusts (measured: PD 1.33 m, L1 0.29 / 0.28 m)."""
    pd = _track(_quad(1.5), QuadrotorAllocator(), PDLaw(1.0, 3.0), [0, 0, -10.0], _gusty(1))
    l1 = _track(
        _quad(1.5),
        QuadrotorAllocator(),
        L1Law(L1Params(kp=1.0, kd=3.0, adaptation=adaptation)),
        [0, 0, -10.0],
        _gusty(1),
    )
    assert np.linalg.norm(l1) <= 0.5 * np.linalg.norm(pd), (pd, l1)


def test_l1_costs_nothing_on_the_nominal_quadrotor():
    """Nominal plant, still air: L1 driven by the realised acceleration tracks as well as the
    baseline (measured 0.0012 m both); driven by the delayed command u(t - tau) it sees the
    attitude loop's lag as uncertainty and limit-cycles (measured 0.138 m, |u_ad| std 3.6)."""
    pd = _track(_quad(), QuadrotorAllocator(), PDLaw(1.0, 3.0), [0, 0, -10.0], _still)
    l1 = _track(
        _quad(), QuadrotorAllocator(), L1Law(L1Params(kp=1.0, kd=3.0)), [0, 0, -10.0], _still
    )
    naive = _track(
        _quad(),
        QuadrotorAllocator(),
        L1Law(L1Params(kp=1.0, kd=3.0, predictor_input="delayed")),
        [0, 0, -10.0],
        _still,
    )
    assert np.linalg.norm(l1) <= 1.5 * np.linalg.norm(pd) + 0.005, (pd, l1)
    assert np.linalg.norm(naive) > 10.0 * np.linalg.norm(l1), (naive, l1)
