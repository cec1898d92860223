"""The compiled physics kernels (world/kernels.py) against the numpy reference (issue 9)."""

from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from zfleet.launch.scenario import load, world_spec
from zfleet.world import fast
from zfleet.world.mares import Mares, MaresParams
from zfleet.world.model import DoubleIntegrator, Environment, integrate, rk4_step
from zfleet.world.plant import Plant
from zfleet.world.quadrotor import Quadrotor, QuadrotorParams

needs_jit = pytest.mark.skipif(not fast.jit_available(), reason="numba kernels not available")
N = 64


def _env(rng: np.random.Generator, n: int) -> Environment:
    env = Environment(n)
    env.wind = rng.normal(0.0, 3.0, (n, 3))
    env.current = rng.normal(0.0, 0.5, (n, 3))
    env.force = rng.normal(0.0, 2.0, (n, 3))
    return env


def _state(rng: np.random.Generator, n: int, euler_at: int, nu_scale: float) -> np.ndarray:
    """Random (n, 12) states with roll/pitch away from the Euler singularity."""
    x = np.empty((n, 12))
    x[:] = rng.normal(0.0, nu_scale, (n, 12))
    x[:, :3] = rng.uniform(-100.0, 100.0, (n, 3))
    x[:, euler_at : euler_at + 2] = rng.uniform(-1.2, 1.2, (n, 2))
    x[:, euler_at + 2] = rng.uniform(-np.pi, np.pi, n)
    return x


def _quad_case(seed: int) -> tuple[np.ndarray, np.ndarray, Environment]:
    rng = np.random.default_rng(seed)
    return _state(rng, N, 6, 2.0), rng.uniform(0.0, 300.0, (N, 4)), _env(rng, N)


def _mares_case(seed: int) -> tuple[np.ndarray, np.ndarray, Environment]:
    rng = np.random.default_rng(seed)
    tau_max = np.array(MaresParams().tau_max)
    return _state(rng, N, 3, 1.0), rng.uniform(-1.0, 1.0, (N, 6)) * tau_max, _env(rng, N)


# off-nominal parameters so every term of the equations is exercised (r_b, d_lin, W != B)
QUAD_PARAMS = [QuadrotorParams(), QuadrotorParams(ix=0.009, iy=0.0081, iz=0.02, kt=1.3)]
MARES_PARAMS = [
    MaresParams(),
    MaresParams(
        rho=1040.0,
        r_g=(0.01, -0.005, 0.02),
        r_b=(0.003, 0.002, -0.01),
        d_lin=(5.0, 7.0, 9.0, 0.1, 2.0, 3.0),
        d_quad=(1.2, 0.8, 1.0, 1.0, 1.5, 0.9),
    ),
]


@pytest.fixture
def no_numpy_fallback(monkeypatch):
    """Make the numpy reference raise inside jit models, so a silent fallback cannot pass."""

    def forbid(cls):
        ref = cls.derivative_numpy

        def guarded(self, x, u, env):
            if self.jit:
                raise AssertionError("jit model fell back to the numpy derivative")
            return ref(self, x, u, env)

        monkeypatch.setattr(cls, "derivative_numpy", guarded)

    forbid(Quadrotor)
    forbid(Mares)


@pytest.mark.unit
@needs_jit
@pytest.mark.parametrize("params", QUAD_PARAMS)
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_quadrotor_kernel_derivative_matches_numpy(params, seed, no_numpy_fallback):
    x, u, env = _quad_case(seed)
    ref = Quadrotor(params, jit=False).derivative(x, u, env)
    got = Quadrotor(params, jit=True).derivative(x, u, env)
    assert np.all(np.abs(ref[:, 3:]) > 0.0)  # the states are not trivial
    np.testing.assert_allclose(got, ref, rtol=1e-12, atol=1e-12)


@pytest.mark.unit
@needs_jit
@pytest.mark.parametrize("params", MARES_PARAMS)
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_mares_kernel_derivative_matches_numpy(params, seed, no_numpy_fallback):
    x, u, env = _mares_case(seed)
    ref = Mares(params, jit=False).derivative(x, u, env)
    got = Mares(params, jit=True).derivative(x, u, env)
    assert np.all(np.abs(ref) > 0.0)
    np.testing.assert_allclose(got, ref, rtol=1e-12, atol=1e-12)


@pytest.mark.unit
@needs_jit
def test_environment_terms_reach_the_kernels(no_numpy_fallback):
    """Wind, current and force each change the kernels' derivative like the reference's."""
    for model, (x, u, env), flow in (
        (Quadrotor, _quad_case(3), "wind"),
        (Mares, _mares_case(3), "current"),
    ):
        for name in (flow, "force"):
            calm = Environment(N)
            setattr(calm, name, getattr(env, name))
            ref = model(jit=False).derivative(x, u, calm)
            got = model(jit=True).derivative(x, u, calm)
            still = model(jit=True).derivative(x, u, Environment(N))
            assert np.max(np.abs(got - still)) > 1e-3, (model.kind, name)
            np.testing.assert_allclose(got, ref, rtol=1e-12, atol=1e-12)


@pytest.mark.unit
@needs_jit
@pytest.mark.parametrize("kind", ["uav", "auv"])
def test_fused_integrate_matches_numpy_rk4(kind, no_numpy_fallback):
    """One world tick (10 ms, 5 RK4 sub-steps of 2 ms) in one compiled call."""
    if kind == "uav":
        x, u, env = _quad_case(4)
        fast_m, ref_m = Quadrotor(QUAD_PARAMS[1], jit=True), Quadrotor(QUAD_PARAMS[1], jit=False)
    else:
        x, u, env = _mares_case(4)
        fast_m, ref_m = Mares(MARES_PARAMS[1], jit=True), Mares(MARES_PARAMS[1], jit=False)
    x0 = x.copy()
    assert fast_m.integrate_steps(x, u, env, 5, 0.002) is not None  # the fused path is taken
    got = integrate(fast_m, x, u, env, 0.01, 0.002)
    ref = integrate(ref_m, x, u, env, 0.01, 0.002)
    assert np.array_equal(x, x0)  # the input state is not modified in place
    assert np.max(np.abs(ref - x0)) > 1e-3
    np.testing.assert_allclose(got, ref, rtol=1e-10, atol=1e-10)
    # a longer run (1 s) stays on the reference trajectory too
    got = integrate(fast_m, x, u, env, 1.0, 0.002)
    ref = integrate(ref_m, x, u, env, 1.0, 0.002)
    np.testing.assert_allclose(got, ref, rtol=1e-8, atol=1e-8)


@pytest.mark.unit
@needs_jit
def test_kernels_accept_strided_and_broadcast_inputs(no_numpy_fallback):
    x, u, env = _quad_case(5)
    xs, us = x[::2], u[::2]  # non-contiguous rows
    e = Environment(1)
    e.wind = np.array([[1.0, -2.0, 0.5]])  # one row for every vehicle
    q_fast, q_ref = Quadrotor(jit=True), Quadrotor(jit=False)
    np.testing.assert_allclose(
        q_fast.derivative(xs, us, e), q_ref.derivative(xs, us, e), rtol=1e-12, atol=1e-12
    )


@pytest.mark.unit
def test_plant_tick_jit_equals_numpy(monkeypatch):
    """Plant.step of the containment fleet: kernels (if available) vs the numpy path."""
    spec = world_spec(load("containment"))
    rng = np.random.default_rng(6)
    plants, jit = [], fast.jit_available()
    for no_jit in ("0", "1"):
        monkeypatch.setenv("ZFLEET_NO_JIT", no_jit)
        plants.append(Plant(spec))
    fast_p, ref_p = plants
    assert all(not g.model.jit for g in ref_p.groups)
    assert all(g.model.jit for g in fast_p.groups) == jit
    hover = fast_p.hover_inputs()
    for k in range(3):
        inputs = [
            h * (1.0 + 0.05 * rng.normal(size=h.shape)) + 0.1 * rng.normal(size=h.shape)
            for h in hover
        ]
        wind, current = rng.normal(0, 2, (fast_p.n, 3)), rng.normal(0, 0.3, (fast_p.n, 3))
        for p in plants:
            p.step(inputs, wind, current, spec.dt, k)
    for gf, gr in zip(fast_p.groups, ref_p.groups, strict=True):
        np.testing.assert_allclose(gf.x, gr.x, rtol=1e-10, atol=1e-10)


@pytest.mark.unit
def test_full_states_are_each_vehicles_full_state():
    """The world's batched per-tick read: two model groups, vehicle order kept."""
    plant = Plant(world_spec(load("containment")))
    rows = plant.full_states()
    assert len(rows) == plant.n == 9
    for i, row in enumerate(rows):
        assert row == plant.full_state(i).tolist()
    assert {len(r) for r in rows} == {len(g.x[0]) for g in plant.groups}  # UAV and AUV layouts


@pytest.mark.unit
def test_no_jit_env_forces_the_numpy_path(monkeypatch):
    monkeypatch.setenv("ZFLEET_NO_JIT", "1")
    assert not fast.jit_available()
    q, m = Quadrotor(), Mares()
    assert not q.jit and not m.jit
    assert q.integrate_steps(np.zeros((1, 12)), q.hover_input(1), Environment(1), 5, 0.002) is None
    with pytest.raises(RuntimeError, match="ZFLEET_NO_JIT"):
        Quadrotor(jit=True)


@pytest.mark.system
def test_no_jit_world_does_not_import_numba(tmp_path):
    """With ZFLEET_NO_JIT=1 a plant steps on numpy alone (the fallback without numba)."""
    code = (
        "import sys, numpy as np\n"
        "from zfleet.launch.scenario import load, world_spec\n"
        "from zfleet.world.plant import Plant\n"
        "spec = world_spec(load('containment'))\n"
        "p = Plant(spec)\n"
        "p.step(p.hover_inputs(), np.zeros((p.n, 3)), np.zeros((p.n, 3)), spec.dt, 0)\n"
        "assert 'numba' not in sys.modules, 'numba imported'\n"
        "print('ok')\n"
    )
    env = {**os.environ, "ZFLEET_NO_JIT": "1"}
    r = subprocess.run(
        [sys.executable, "-c", code],
        capture_output=True,
        text=True,
        timeout=120,
        env=env,
        cwd=tmp_path,
    )
    assert r.returncode == 0 and r.stdout.strip() == "ok", r.stderr[-2000:]


@pytest.mark.unit
def test_plant_readouts_are_computed_once_per_state_and_follow_every_step():
    """positions / velocities / eulers / omegas: cached per state (the world reads them several
    times a tick), read-only, and after each step equal to the models' own readouts."""
    plant = Plant(world_spec(load("containment")))
    rng = np.random.default_rng(3)
    hover = plant.hover_inputs()
    names = ("position", "velocity", "euler", "omega")
    for k in range(3):
        got = [plant.positions(), plant.velocities(), plant.eulers(), plant.omegas()]
        assert plant.positions() is got[0]  # the same array until the state changes
        for name, arr in zip(names, got, strict=True):
            assert not arr.flags.writeable
            for g in plant.groups:
                assert np.array_equal(arr[g.index], getattr(g.model, name)(g.x)), name
        inputs = [h * (1.0 + 0.05 * rng.normal(size=h.shape)) for h in hover]
        wind, current = rng.normal(0, 2, (plant.n, 3)), rng.normal(0, 0.3, (plant.n, 3))
        plant.step(inputs, wind, current, 0.01, k)
        assert plant.positions() is not got[0]


@pytest.mark.unit
@settings(max_examples=200, deadline=None)
@given(
    n=st.integers(1, 30),
    kind=st.sampled_from(["uav", "auv"]),
    steps=st.integers(1, 5),
    h=st.floats(1e-4, 0.05),
    drag=st.floats(0.0, 1.0),
    gain=st.floats(0.5, 2.0),
    force=st.booleans(),
    seed=st.integers(0, 2**31),
)
def test_point_model_fused_steps_are_the_rk4_steps_to_the_bit(
    n, kind, steps, h, drag, gain, force, seed
):
    """DoubleIntegrator.integrate_steps (the swarm's point models) gives the same bytes as
    rk4_step over derivative() (the recorded trajectories may not move by one bit)."""
    rng = np.random.default_rng(seed)
    m = DoubleIntegrator(kind, drag=drag, mass=1.5, input_gain=gain)
    x, u = rng.normal(size=(n, 6)) * 10, rng.normal(size=(n, 3))
    env = Environment(n)
    env.wind, env.current = rng.normal(size=(n, 3)), rng.normal(size=(n, 3))
    if force:
        env.force = rng.normal(size=(n, 3))
    ref = x
    for _ in range(steps):
        ref = rk4_step(m, ref, u, env, h)
    assert m.integrate_steps(x, u, env, steps, h).tobytes() == ref.tobytes()
    # and integrate() takes that path (one sub-step of exactly h)
    assert integrate(m, x, u, env, h, h).tobytes() == rk4_step(m, x, u, env, h).tobytes()
