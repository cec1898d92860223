"""Closed loop: PDLaw + allocator + 0.1 s actuator delay + RK4 plant (dt 2 ms in a 10 ms tick)."""

from __future__ import annotations

from collections import deque
from dataclasses import replace

import msgspec
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from zfleet.agents.control import Cascade, PDLaw, Reference
from zfleet.agents.outer_loops import AuvAllocator, QuadrotorAllocator
from zfleet.middleware.fleet.messages import VehicleState
from zfleet.world.mares import Mares, MaresParams
from zfleet.world.model import Environment, integrate
from zfleet.world.quadrotor import Quadrotor, QuadrotorParams

pytestmark = pytest.mark.unit

DT = 0.01
DELAY = 0.1
MAX_DT = 0.002
STEP = 5.0


def simulate(model, cascade, start, target, duration, env=None):
    """The world's loop for one vehicle: measure, command, delay by DELAY, integrate."""
    env = env or Environment(1)
    x = model.initial_state(np.asarray([start], float), np.zeros((1, 3)))
    buf = deque([model.hover_input(1)[0]] * int(round(DELAY / DT)))
    ref = Reference(position=np.asarray(target, float))
    xs, us = [], []
    for k in range(int(round(duration / DT))):
        st = VehicleState(
            k=k,
            t=k * DT,
            id="v",
            kind=model.kind,
            position=tuple(model.position(x)[0]),
            velocity=tuple(model.velocity(x)[0]),
            euler=tuple(model.euler(x)[0]),
            omega=tuple(model.omega(x)[0]),
            x=tuple(x[0]),
        )
        buf.append(cascade.command(st, ref, DT))
        u = model.saturate(np.asarray(buf.popleft(), float)[None, :])
        x = integrate(model, x, u, env, DT, MAX_DT)
        assert np.all(np.isfinite(x))
        xs.append(np.concatenate([model.position(x)[0], model.euler(x)[0]]))
        us.append(u[0])
    return np.arange(1, len(xs) + 1) * DT, np.array(xs), np.array(us)


def step_metrics(t, xs, target, band=0.05):
    """Settling time into +-band*STEP around the x target, overshoot in % of the step."""
    err = xs[:, 0] - target[0]
    outside = np.nonzero(np.abs(err) > band * STEP)[0]
    settle = float(t[outside[-1]]) if len(outside) else 0.0
    overshoot = max(0.0, float(err.max())) / STEP * 100.0
    return settle, overshoot


def test_quadrotor_step_nominal():
    target = np.array([STEP, 0.0, -10.0])
    cas = Cascade(PDLaw(kp=1.0, kd=2.0), QuadrotorAllocator())
    t, xs, us = simulate(Quadrotor(), cas, [0.0, 0.0, -10.0], target, 6.0)
    settle, over = step_metrics(t, xs, target)
    print(f"quad nominal: settle {settle:.2f} s, overshoot {over:.1f} %")
    assert settle < 4.5
    assert over < 10.0
    assert np.abs(xs[-1, :3] - target).max() < 0.15
    assert np.abs(xs[:, 1:3] - target[1:3]).max() < 0.25  # altitude dips ~0.18 m on tilt-up
    assert np.abs(xs[:, 3:5]).max() < 0.55  # tilt limit 0.5 rad (+ transient)
    assert us.max() <= 300.0 and us.min() >= 0.0


def test_quadrotor_step_perturbed_with_wind():
    """True plant: mass +10 %, inertia +20 %; steady wind 0.3 m/s north and east."""
    p = QuadrotorParams()
    true = QuadrotorParams(m=p.m * 1.1, ix=p.ix * 1.2, iy=p.iy * 1.2, iz=p.iz * 1.2)
    env = Environment(1)
    env.wind[:] = [0.3, 0.3, 0.0]
    target = np.array([STEP, 0.0, -10.0])
    cas = Cascade(PDLaw(kp=1.0, kd=2.0), QuadrotorAllocator())
    t, xs, _ = simulate(Quadrotor(true), cas, [0.0, 0.0, -10.0], target, 6.0, env)
    settle, over = step_metrics(t, xs, target, band=0.15)
    print(f"quad perturbed: settle(15%) {settle:.2f} s, overshoot {over:.1f} %, end {xs[-1, :3]}")
    # PD has no integral: offsets kt*wind/(m kp) ~ 0.55 m (x, y) and ~ g*0.1/1.1/kp (z)
    assert settle < 5.0
    assert abs(xs[-1, 0] - target[0]) < 0.8
    assert np.abs(xs[-1, 1:3] - target[1:3]).max() < 1.2
    assert np.abs(xs[:, 3:5]).max() < 0.6


def test_auv_step_nominal():
    target = np.array([STEP, 0.0, 5.0])
    cas = Cascade(PDLaw(kp=1.0, kd=2.0), AuvAllocator())
    t, xs, us = simulate(Mares(), cas, [0.0, 0.0, 5.0], target, 7.0)
    settle, over = step_metrics(t, xs, target)
    print(f"auv nominal: settle {settle:.2f} s, overshoot {over:.1f} %")
    assert settle < 6.0
    assert over < 5.0
    assert np.abs(xs[:, 1:3] - target[1:3]).max() < 0.05
    assert np.abs(xs[:, 3:6]).max() < 0.05
    assert np.all(np.abs(us) <= np.asarray(MaresParams().tau_max) + 1e-9)


def test_auv_step_perturbed_with_current():
    """True plant: water density +10 % (31 N net buoyancy), inertias +20 %; current 0.2 m/s."""
    p = MaresParams()
    true = replace(p, rho=p.rho * 1.1, ixx=p.ixx * 1.2, iyy=p.iyy * 1.2, izz=p.izz * 1.2)
    env = Environment(1)
    env.current[:] = [0.2, 0.2, 0.0]
    target = np.array([STEP, 0.0, 5.0])
    cas = Cascade(PDLaw(kp=1.0, kd=2.0), AuvAllocator())
    t, xs, _ = simulate(Mares(true), cas, [0.0, 0.0, 5.0], target, 7.0, env)
    settle, over = step_metrics(t, xs, target)
    print(f"auv perturbed: settle {settle:.2f} s, overshoot {over:.1f} %, end {xs[-1, :3]}")
    assert settle < 6.5
    assert over < 5.0
    # net buoyancy 0.1 W = 31 N over (m + added) 73 kg, kp = 1: ~0.43 m depth offset (up)
    assert -0.6 < xs[-1, 2] - target[2] < -0.3
    assert abs(xs[-1, 1]) < 0.2
    assert np.abs(xs[:, 3:6]).max() < 0.3


@settings(max_examples=200, deadline=None)
@given(
    st.floats(-1.5, 1.5),
    st.floats(-1.4, 1.4),
    st.sampled_from([{}, {"rho": 1030.0}, {"r_g": (0.01, -0.02, 0.03), "r_b": (0.0, 0.01, -0.01)}]),
)
def test_agent_restoring_is_the_vehicle_librarys(phi, theta, kw):
    """The agent's float g(eta) and middleware.vehicles.restoring: one formula, two codings."""
    from zfleet.agents.outer_loops import AuvNominal
    from zfleet.middleware.models.vehicles import restoring

    nominal = AuvNominal(**kw)
    got = AuvAllocator(nominal).restoring(np.array([phi, theta, 0.3]))
    want = restoring(nominal, np.array([[phi, theta, 0.3]]))[0]
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12)


_vec3 = st.tuples(*[st.floats(-3.0, 3.0, allow_nan=False)] * 3)
_state = st.builds(
    lambda p, v, e, w: (p, v, e, w),
    _vec3,
    _vec3,
    st.tuples(st.floats(-0.6, 0.6), st.floats(-0.6, 0.6), st.floats(-3.2, 3.2)),
    _vec3,
)


@settings(max_examples=60, deadline=None)
@given(
    st.lists(_state, min_size=2, max_size=8),
    st.lists(st.tuples(*[st.floats(-50.0, 50.0)] * 6), min_size=1, max_size=8),
    st.booleans(),
)
def test_auv_allocator_memo_gives_the_bits_of_a_fresh_computation(states, inputs, twin):
    """A cascade's AuvAllocator computes the state-only terms once per state (``realised`` at
    the period's two ends and ``allocate`` ask for the same state): every call's output is
    the one an allocator with nothing kept gives, bit for bit, in the cascade's call order
    and with ``twin`` equal-valued but distinct states (the memo keys on identity)."""
    kept, fresh = AuvAllocator(), AuvAllocator()
    msgs = [
        VehicleState(k=k, t=k * DT, id="v", kind="auv", position=p, velocity=v, euler=e, omega=w)
        for k, (p, v, e, w) in enumerate(states)
    ]
    if twin:  # the same values again, as new objects
        msgs += [msgspec.structs.replace(m, k=m.k) for m in msgs]

    def both(call):
        fresh._memo.clear()
        got, want = call(kept), call(fresh)
        got, want = (got, want) if isinstance(got, tuple) else ((got,), (want,))
        assert [g.tobytes() for g in got] == [w.tobytes() for w in want]

    prev = None
    for n, s in enumerate(msgs):
        u = np.asarray(inputs[n % len(inputs)], float)
        if prev is not None:
            both(lambda al, s=s, u=u: al.realised(s, u))
            both(lambda al, p=prev, u=u: al.realised(p, u))
        both(lambda al, s=s, n=n: al.allocate(s, np.array([0.2 * n, -0.1, 0.3]), 0.1 * n, DT))
        prev = s


_big = st.floats(-1e6, 1e6, allow_nan=False)
_vec = st.tuples(_big, _big, _big)


@settings(max_examples=300, deadline=None)
@given(
    _vec,
    _vec,
    _vec,
    _vec,
    _vec,
    st.sampled_from([(1.0, 2.0), (1.0, 3.0), (0.7, 1.3), (2, 5)]),
    st.sampled_from(["array", "list", "int-array"]),
)
def test_pd_law_on_floats_is_the_array_expression(p, v, rp, rv, ra, gains, kind):
    """PDLaw.accel computes a_ref + kp (p_ref - p) + kd (v_ref - v) per component on floats:
    the bits of the numpy expression it replaced, for the references a tick builds (float
    arrays) and others (lists, integer arrays)."""
    kp, kd = gains

    def as_kind(x):
        if kind == "list":
            return list(x)
        if kind == "int-array":
            return np.asarray(np.round(x), dtype=np.int64)
        return np.asarray(x, float)

    ref = Reference(position=as_kind(rp), velocity=as_kind(rv), acceleration=as_kind(ra))
    state = VehicleState(k=0, t=0.0, id="v", kind="auv", position=p, velocity=v)
    want = np.asarray(ref.acceleration) + kp * (np.asarray(ref.position) - np.asarray(p))
    want = want + kd * (np.asarray(ref.velocity) - np.asarray(v))
    got = PDLaw(kp, kd).accel(state, ref, DT)
    assert got.dtype == np.float64
    assert got.tobytes() == np.asarray(want, float).tobytes()
