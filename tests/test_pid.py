"""PIDLaw: zero steady error under a constant disturbance, anti-windup under saturation."""

from __future__ import annotations

import numpy as np
import pytest

from zfleet.agents.control import PDLaw, PointAllocator, Reference
from zfleet.agents.pid import PIDLaw
from zfleet.middleware.fleet.messages import VehicleState

pytestmark = pytest.mark.unit

DT = 0.01


def _state(p: np.ndarray, v: np.ndarray, k: int = 0) -> VehicleState:
    return VehicleState(k=k, t=k * DT, id="a", kind="auv", position=tuple(p), velocity=tuple(v))


def _run(law, max_accel: float, disturbance: float, target: float, seconds: float) -> np.ndarray:
    """1-D-ish double integrator (3 axes), semi-implicit Euler, allocator saturation."""
    alloc = PointAllocator(max_accel=max_accel)
    p = np.zeros(3)
    v = np.zeros(3)
    ref = Reference(position=np.array([target, 0.0, 0.0]))
    traj = []
    for k in range(int(seconds / DT)):
        a = law.accel(_state(p, v, k), ref, DT)
        u, achieved = alloc.allocate(_state(p, v, k), a, 0.0, DT)
        law.applied(achieved)
        v = v + DT * (u + np.array([disturbance, 0.0, 0.0]))
        p = p + DT * v
        traj.append(p[0])
    return np.array(traj)


def test_pid_removes_constant_disturbance():
    pid = _run(PIDLaw(), 10.0, -0.5, 1.0, 40.0)
    pd = _run(PDLaw(), 10.0, -0.5, 1.0, 40.0)
    assert abs(pd[-1] - 1.0) == pytest.approx(0.5, rel=0.02)
    assert abs(pid[-1] - 1.0) < 0.01


def test_pid_anti_windup_limits_overshoot():
    """3 m step at 0.5 m/s^2: without back-calculation the wound-up integral overshoots 6.5 m
    and limit-cycles; with it the overshoot is 1.7 m and the vehicle settles (~21 s)."""
    with_aw = _run(PIDLaw(ki=0.8, i_limit=5.0, k_aw=1.0), 0.5, 0.0, 3.0, 40.0)
    no_aw = _run(PIDLaw(ki=0.8, i_limit=5.0, k_aw=0.0), 0.5, 0.0, 3.0, 40.0)
    over_aw = float(np.max(with_aw) - 3.0)
    over_no = float(np.max(no_aw) - 3.0)
    assert over_aw < 0.5 * over_no
    assert np.max(np.abs(with_aw[-1000:] - 3.0)) < 0.15
    assert np.max(np.abs(no_aw[-1000:] - 3.0)) > 1.0


def test_pid_integral_clamped_and_reset():
    law = PIDLaw(ki=1.0, i_limit=0.3, k_aw=0.0)
    s = _state(np.zeros(3), np.zeros(3))
    for _ in range(1000):
        law.accel(s, Reference(position=np.array([100.0, 0.0, 0.0])), DT)
    assert law.diagnostics()["pid_integral_norm"] == pytest.approx(0.3)
    law.reset(s)
    assert law.diagnostics()["pid_integral_norm"] == 0.0
    with pytest.raises(ValueError):
        PIDLaw(ki=0.0)


def test_velocity_integrator_removes_a_constant_force_under_a_velocity_field():
    """Agents' references are velocity fields (position = measured): integrate e_v there."""
    from zfleet.agents.control import Reference
    from zfleet.middleware.fleet.messages import VehicleState

    def run(law):
        p, v, dt = 0.0, 0.0, 0.01
        for k in range(3000):
            s = VehicleState(
                k=k, t=k * dt, id="a", kind="uav", position=(p, 0.0, 0.0), velocity=(v, 0.0, 0.0)
            )
            v_ref = 1.0 * (2.0 - p)  # velocity field towards x = 2
            a = law.accel(
                s,
                Reference(position=np.array([p, 0.0, 0.0]), velocity=np.array([v_ref, 0.0, 0.0])),
                dt,
            )
            law.applied(a)
            v += dt * (a[0] - 0.3)  # constant disturbance
            p += dt * v
        return abs(p - 2.0)

    pd_like = run(PIDLaw(kp=1.0, kd=3.0, ki=0.1))  # e_p = 0: integrates nothing
    pi = run(PIDLaw(kp=1.0, kd=3.0, ki=0.5, integrate="velocity"))
    assert pd_like > 0.09  # 0.3 / 3 = 0.1 m of steady error
    assert pi < 0.2 * pd_like, (pd_like, pi)
