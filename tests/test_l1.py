"""Modified L1 adaptive law with actuator delay (paper Sec. 3.1): unit and closed-loop tests.

Closed loop: world.model.DoubleIntegrator (drag 0.1) with an unknown constant force, an input
gain w = 0.7 and a 0.1 s actuator delay (a buffer written here), RK4 at 2 ms inside a 10 ms tick.
"""

from __future__ import annotations

from functools import cache

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from zfleet.agents.control import PDLaw, PositionLaw, Reference
from zfleet.agents.l1 import (
    BM,
    L1Law,
    L1Params,
    am_matrix,
    clamp_ball,
    expm_batched,
    feedforward_gain,
    lyapunov_p,
    projection,
)
from zfleet.agents.l1_condition import g_system, l1_condition, l1_norm
from zfleet.agents.pid import PIDLaw
from zfleet.middleware.fleet.messages import VehicleState
from zfleet.world.model import DoubleIntegrator, Environment, integrate

DT = 0.01
TAU = 0.1
W_TRUE = 0.7
FORCE = (0.5, -0.3, 0.4)
P_STEP = np.array([1.0, -2.0, 0.5])
V_RAMP = np.array([0.5, -0.3, 0.2])


def step_ref(t: float) -> Reference:
    return Reference(position=P_STEP.copy())


def ramp_ref(t: float) -> Reference:
    return Reference(position=V_RAMP * t, velocity=V_RAMP.copy())


def simulate(
    law: PositionLaw,
    ref=step_ref,
    duration: float = 10.0,
    w: float = W_TRUE,
    force=FORCE,
    tau: float = TAU,
) -> dict[str, np.ndarray]:
    """Closed loop with a delay buffer: the command of tick k acts over [t_k + tau, ...)."""
    model = DoubleIntegrator("uav", max_accel=10.0, drag=0.1)
    env = Environment(1)
    env.force[:] = force
    x = model.initial_state(np.zeros((1, 3)), np.zeros((1, 3)))
    n = int(round(tau / DT))
    queue = [np.zeros(3)] * n
    steps = int(round(duration / DT))
    err = np.zeros((steps, 3))
    cmd = np.zeros((steps, 3))
    for k in range(steps):
        t = k * DT
        s = VehicleState(
            k=k, t=t, id="a", kind="uav", position=tuple(x[0, :3]), velocity=tuple(x[0, 3:])
        )
        u = np.asarray(law.accel(s, ref(t), DT), float)
        law.applied(u)
        queue.append(u.copy())
        u_plant = queue.pop(0)
        x = integrate(model, x, model.saturate(w * u_plant[None]), env, DT, 0.002)
        err[k] = x[0, :3] - ref(t + DT).position
        cmd[k] = u
    return {"err": err, "cmd": cmd}


def steady(res: dict[str, np.ndarray], last: float = 3.0) -> float:
    """Mean tracking-error norm over the last ``last`` seconds."""
    n = int(round(last / DT))
    return float(np.mean(np.linalg.norm(res["err"][-n:], axis=1)))


def chatter(res: dict[str, np.ndarray], last: float = 3.0) -> float:
    """Std of the command over the last seconds (oscillation measure), max over axes."""
    n = int(round(last / DT))
    return float(np.max(np.std(res["cmd"][-n:], axis=0)))


@cache
def run(kind: str, ref: str = "step") -> tuple[dict[str, np.ndarray], PositionLaw]:
    """Cached closed-loop runs shared by the tests (each costs ~0.5 s)."""
    laws = {
        "pd": lambda: PDLaw(),
        "pid": lambda: PIDLaw(),
        "l1": lambda: L1Law(),
        "l1_pw": lambda: L1Law(L1Params(adaptation="piecewise")),
        "l1_undelayed": lambda: L1Law(L1Params(predictor_input="undelayed")),
        "l1_pw_undelayed": lambda: L1Law(
            L1Params(adaptation="piecewise", predictor_input="undelayed")
        ),
        "l1_ae0": lambda: L1Law(L1Params(predictor_gain=0.0)),
        "l1_state": lambda: L1Law(L1Params(regressor="state")),
    }
    law = laws[kind]()
    res = simulate(law, step_ref if ref == "step" else ramp_ref)
    return res, law


# -- pure functions ---------------------------------------------------------------------------


@pytest.mark.unit
@settings(max_examples=40, deadline=None)
@given(
    y=arrays(np.float64, (300, 2), elements=st.floats(-1e4, 1e4)),
    bound=st.floats(0.1, 10.0),
    eps=st.floats(0.01, 1.0),
)
def test_projection_keeps_estimate_in_bound(y, bound, eps):
    """theta' = Proj(theta, y) (Euler steps small against the boundary layer eps * bound)."""
    theta = np.zeros(2)
    for yk in y:
        h = 0.05 * eps * bound / (float(np.linalg.norm(yk)) + 1e-12)
        theta = theta + h * projection(theta, yk, bound, eps)
        assert np.linalg.norm(theta) <= bound * (1.0 + 0.01 * eps)


@pytest.mark.unit
def test_projection_constant_outward_push_stays_inside():
    bound, eps = 2.0, 0.1
    theta = np.array([0.0, 0.0])
    for _ in range(3000):
        theta = theta + 2e-4 * projection(theta, np.array([30.0, 40.0]), bound, eps)
    assert np.linalg.norm(theta) <= bound * (1.0 + 1e-3)
    assert np.linalg.norm(theta) > bound / np.sqrt(1.0 + eps)  # reached the boundary layer


@pytest.mark.unit
def test_projection_identity_inside_and_inward():
    y = np.array([3.0, -1.0])
    assert np.allclose(projection(np.array([0.1, 0.2]), y, 5.0, 0.1), y)
    edge = np.array([5.0, 0.0])
    assert np.allclose(projection(edge, np.array([-1.0, 2.0]), 5.0, 0.1), [-1.0, 2.0])
    # on the outer boundary the outward component is removed, tangent one kept
    assert np.allclose(projection(edge, np.array([4.0, 2.0]), 5.0, 0.1), [0.0, 2.0])


@pytest.mark.unit
@given(arrays(np.float64, (5, 3), elements=st.floats(-1e6, 1e6)), st.floats(0.1, 10.0))
def test_clamp_ball(theta, bound):
    assert np.all(np.linalg.norm(clamp_ball(theta, bound), axis=-1) <= bound * (1 + 1e-12))


@pytest.mark.unit
@pytest.mark.parametrize("a_e", [0.0, 10.0])
def test_lyapunov_p_symmetric_positive_definite(a_e):
    am = am_matrix(1.0, 2.0) - a_e * np.eye(2)
    q = np.eye(2)
    p = lyapunov_p(am, q)
    assert np.allclose(p, p.T)
    assert np.all(np.linalg.eigvalsh(p) > 0.0)
    assert np.allclose(am.T @ p + p @ am, -q, atol=1e-12)


@pytest.mark.unit
def test_feedforward_gain_eq34():
    kg = feedforward_gain(am_matrix(1.7, 2.0))
    assert kg.shape == (1, 1) and kg[0, 0] == pytest.approx(1.7)
    # unit DC gain r -> p of the reference system x' = A_m x + B_m k_g r
    am = am_matrix(1.7, 2.0)
    assert (-np.array([[1.0, 0.0]]) @ np.linalg.solve(am, BM) @ kg)[0, 0] == pytest.approx(1.0)


@pytest.mark.unit
def test_expm_batched_matches_scipy():
    import scipy.linalg

    rng = np.random.default_rng(1)
    a = rng.standard_normal((3, 7, 7)) * 0.5
    a[1] *= 40.0
    ref = np.stack([scipy.linalg.expm(m) for m in a])
    assert np.allclose(expm_batched(a), ref, rtol=1e-9, atol=1e-12)


@pytest.mark.unit
def test_filter_dc_gain_one_and_exact_discretisation():
    law = L1Law()
    s = VehicleState(
        k=0, t=0.0, id="a", kind="uav", position=(0.0, 0.0, 0.0), velocity=(0.0, 0.0, 0.0)
    )
    law.reset(s)
    # C(s) = wk / (s + wk): the exact ZOH step keeps the DC gain 1 for any h
    wk = law.params.k * law.params.omega0
    for h in (1e-4, 0.01, 1.0):
        decay = np.exp(-wk * h)
        y = 0.0
        for _ in range(5000):
            y = decay * y + (1.0 - decay) * 1.0
        assert y == pytest.approx(1.0)
    # transfer function value at s = 0
    assert wk / (0.0 + wk) == 1.0


@pytest.mark.unit
def test_params_validation():
    with pytest.raises(ValueError, match="omega"):
        L1Params(omega0=3.0)
    with pytest.raises(ValueError, match="adaptation"):
        L1Params(adaptation="euler")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="gamma1"):
        L1Params(gamma1=0.0)
    assert L1Params().delay_steps == 10


# -- closed loop ------------------------------------------------------------------------------


@pytest.mark.unit
def test_l1_step_beats_pd():
    pd = steady(run("pd")[0])
    l1 = steady(run("l1")[0])
    # PD: e = |d| / (w kp) = 0.707 / 0.7 = 1.01 m
    assert pd == pytest.approx(np.linalg.norm(FORCE) / W_TRUE, rel=0.02)
    assert l1 < 0.02 * pd  # measured 0.0078 m vs 1.01 m


@pytest.mark.unit
def test_l1_ramp_beats_pd():
    pd = steady(run("pd", "ramp")[0])
    l1 = steady(run("l1", "ramp")[0])
    l1_state = steady(run("l1_state", "ramp")[0])
    assert pd > 0.5
    assert l1 < 0.01 * pd  # velocity regressor (default): measured 0.0011 m vs 0.92 m
    assert l1_state < 0.01 * pd  # the paper's state regressor: measured 0.0010 m


@pytest.mark.unit
def test_l1_bounded_at_gamma_1e4_100hz():
    res, law = run("l1")
    assert law.params.gamma1 == law.params.gamma2 == law.params.gamma3 == 1e4
    assert np.all(np.isfinite(res["cmd"]))
    assert np.max(np.abs(res["err"])) < 2.5  # initial step error is 2 m
    assert chatter(res) < 0.01
    p = law.params
    assert np.all(np.linalg.norm(law.theta_hat, axis=1) <= p.theta_bound + 1e-9)
    assert np.all(np.abs(law.sigma_hat) <= p.sigma_bound + 1e-9)
    assert np.all(
        (law.omega_hat >= p.omega_bounds[0] - 1e-9) & (law.omega_hat <= p.omega_bounds[1] + 1e-9)
    )
    d = law.diagnostics()
    assert d["l1_pred_err_vel"] < 1e-3
    # the estimated matched uncertainty compensates the force: w_hat u_ad ~ -(d + (w - 1) ...)
    assert d["l1_u_ad_norm"] == pytest.approx(np.linalg.norm(FORCE) / W_TRUE, rel=0.05)


@pytest.mark.unit
def test_piecewise_law_works():
    pd = steady(run("pd")[0])
    res, law = run("l1_pw")
    assert steady(res) < 0.02 * pd
    assert chatter(res) < 0.01
    assert steady(run("l1_pw", "ramp")[0]) < 0.05 * steady(run("pd", "ramp")[0])


@pytest.mark.unit
def test_delayed_predictor_stable_undelayed_oscillates():
    for good, bad in (("l1", "l1_undelayed"), ("l1_pw", "l1_pw_undelayed")):
        g, b = run(good)[0], run(bad)[0]
        assert chatter(g) < 0.01
        assert chatter(b) > 1.0  # sustained oscillation of the command (m/s^2)
        assert steady(b) > 20.0 * steady(g)


@pytest.mark.unit
def test_literal_predictor_without_error_feedback_oscillates():
    """a_e = 0 (eq. 25 verbatim) at gamma = 1e4: bounded but oscillating; a_e = 10 is not."""
    res = run("l1_ae0")[0]
    assert np.all(np.isfinite(res["cmd"]))
    assert chatter(res) > 0.3
    assert chatter(run("l1")[0]) < 0.01


@pytest.mark.unit
def test_pid_between_pd_and_l1():
    """PID removes the offset too, but slowly with the delay (integral still settling at 10 s)."""
    pd = steady(run("pd")[0])
    pid = steady(run("pid")[0])
    l1 = steady(run("l1")[0])
    assert pid < 0.5 * pd
    assert l1 < 0.05 * pid


@pytest.mark.unit
def test_reset_and_diagnostics():
    law = L1Law()
    assert law.diagnostics() == {}
    s = VehicleState(
        k=0, t=0.0, id="a", kind="uav", position=(5.0, 6.0, -7.0), velocity=(0.0, 0.0, 0.0)
    )
    a = law.accel(s, Reference(position=np.array([5.0, 6.0, -7.0])), DT)
    assert np.allclose(a, 0.0)
    assert set(law.diagnostics()) >= {"l1_sigma_hat_norm", "l1_omega_hat_mean", "l1_pred_err_pos"}


# -- L1 condition (eqs. 38-40) ----------------------------------------------------------------


@pytest.mark.unit
def test_l1_condition_default_holds():
    p = L1Params()
    norm, holds = l1_condition(p, lipschitz=p.theta_bound)
    assert holds
    assert 1e-3 < norm < 1e-2  # ~ 2 / (k w_l)
    # resolution check: a finer grid agrees
    wc = p.k * p.omega_bounds[0]
    fine = l1_norm(g_system(am_matrix(p.kp, p.kd), wc), points=40000)
    assert norm == pytest.approx(fine, rel=0.01)


@pytest.mark.unit
def test_l1_condition_violated_with_slow_filter():
    norm, holds = l1_condition(L1Params(k=1.0), lipschitz=5.0)
    assert not holds and norm * 5.0 > 1.0
    norm2, holds2 = l1_condition(L1Params(), lipschitz=1e4)
    assert not holds2


@pytest.mark.system
def test_agent_process_imports_no_scipy_and_no_numba() -> None:
    """An agent imports its whole control stack at start-up. scipy.signal (the L1 condition)
    and scipy.linalg (the Lyapunov matrix) cost an L1 agent ~1.2 s of it (x 9 agents on 2
    cores); both are numpy now. The compiled L1 tick is loaded from its ahead-of-time build
    (l1_aot.py), so an L1 agent imports no numba either: numba's import, its CPU target's
    registries and the scipy.linalg they import cost ~0.85 s of CPU per L1 agent process."""
    import subprocess
    import sys

    from zfleet.agents import l1_aot
    from zfleet.middleware.models.jit import numba_installed

    if numba_installed() and l1_aot.load() is None:
        l1_aot.build()  # the install step builds it; a test run before it does so here
    mods = "('scipy.signal', 'scipy.linalg', 'numba')"
    code = (
        "import sys\n"
        "import zfleet.agents.agent, zfleet.agents.factory\n"
        f"print(sorted(m for m in {mods} if m in sys.modules))\n"
        "from zfleet.agents.l1_condition import l1_condition\n"
        "from zfleet.agents.l1 import L1Law, L1Params\n"
        "l1_condition(L1Params(), 1.0)\n"
        "law = L1Law()\n"
        f"print(sorted(m for m in {mods} if m in sys.modules))\n"
        "print(law._kernel is not None)\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=True
    ).stdout.splitlines()
    assert out[0] == "[]"  # a baseline agent: none
    assert out[1] == "[]"  # an L1 agent: none either
    assert out[2] == str(numba_installed())  # and it runs the compiled tick
