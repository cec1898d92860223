"""The fast L1 step against the law it replaces: the exact solution of the held 7-state system.

``L1Law`` integrates predictor eq. (25) and adaptation eq. (29) over each tick exactly, as one
linear time-invariant system. The production step (``l1.reduced_step``, numpy, and
``l1_kernel.projection_tick``, numba) solves a 3-state reduction of it with a balanced 4x4
matrix exponential. The reference here is the previous implementation written from the
equations: the full 7x7 matrix ``M`` of ``z = [xhat, w_hat, theta_hat, sigma_hat, 1]`` and
``z(h) = expm(M h) z(0)``, with the exponential summed as a Taylor series in extended precision
(numpy longdouble), slow and obviously correct. Results agree to 1e-12 relative
(``|a - b| <= 1e-12 (1 + |b|)``) over hypothesis-generated gains, tick lengths, states and
inputs, one tick and a whole closed-loop run.
"""

from __future__ import annotations

import functools
from types import ModuleType

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from zfleet.agents import l1
from zfleet.agents.control import Reference
from zfleet.agents.l1 import L1Law, L1Params, reduced_step, step_constants
from zfleet.middleware.fleet.messages import VehicleState

try:
    import test_l1 as closed_loop  # the closed-loop harness of tests/test_l1.py
except ImportError:  # run as a package
    from tests import test_l1 as closed_loop

needs_jit = pytest.mark.skipif(l1.jit_kernel() is None, reason="numba L1 kernel not available")
RTOL = 1e-12
# One float64 step against the extended-precision held system: the worst rounding over 3000
# generated steps (max_examples=3000 of the two step tests) was 2.3e-12 for the numpy path and
# 2.6e-12 for the numba kernel (its 4x4 exponential rounds in another order); 1e-11 keeps a
# 4x margin and is far below any control-relevant error.
STEP_RTOL = 1e-11


# -- the reference ----------------------------------------------------------------------------


def expm_extended(a: np.ndarray) -> np.ndarray:
    """``expm(a)`` in numpy longdouble: Taylor series (30 terms) of ``a / 2^s`` with 1-norm
    <= 1/20, squared s times."""
    a = np.asarray(a, np.longdouble)
    norm = float(np.max(np.sum(np.abs(a), axis=0)))
    s = max(0, int(np.ceil(np.log2(norm * 20.0)))) if norm > 0.05 else 0
    x = a / np.longdouble(2.0) ** s
    term = np.eye(a.shape[0], dtype=np.longdouble)
    e = term.copy()
    for j in range(1, 30):
        term = term @ x / j
        e = e + term
    for _ in range(s):
        e = e @ e
    return e


def held_system_step(xhat, est, x, phi, known, am, pb, gammas, h, a_e):
    """Exact solution over ``h`` of eqs. (25) + (29) with the measurement held, per axis::

        xhat' = (A_m - a_e I) xhat + B_m (phi^T est + known) + a_e x
        est'  = Gamma phi (x - xhat)^T P B_m

    ``z = [xhat, est, 1]``, ``z(h) = expm(M h) z(0)`` with the full 7x7 ``M``."""
    xs, es = [], []
    ld = np.longdouble
    for i in range(xhat.shape[0]):
        m = np.zeros((7, 7), ld)
        m[0:2, 0:2] = am - a_e * np.eye(2)
        m[1, 2:6] = phi[i]
        m[1, 6] = known[i]
        m[0:2, 6] += ld(a_e) * x[i].astype(ld)
        gphi = gammas.astype(ld) * phi[i].astype(ld)
        m[2:6, 0:2] = -np.outer(gphi, pb.astype(ld))
        m[2:6, 6] = gphi * (x[i].astype(ld) @ pb.astype(ld))
        z0 = np.concatenate([xhat[i], est[i], [1.0]]).astype(ld)
        z = expm_extended(m * ld(h)) @ z0
        xs.append(z[:2])
        es.append(z[2:6])
    return np.array(xs, np.float64), np.array(es, np.float64)


class ReferenceL1(L1Law):
    """L1Law with the reference step: what ``_adapt_projection`` computed before the speed-up
    (the same projection of increments; only the held-system solution differs)."""

    def __init__(self, params: L1Params | None = None) -> None:
        super().__init__(params, jit=False)

    def _adapt_projection(self, x, u_d, h):
        p = self.params
        shift = np.stack([self._p0, np.zeros(3)], axis=1)
        xm = x - shift
        phi = np.column_stack([u_d, self._regressor_x(x), np.ones(3)])
        known = -(xm @ self.km)
        est0 = np.column_stack([self.omega_hat, self.theta_hat, self.sigma_hat])
        xhat_r, est = held_system_step(
            self.xhat - shift,
            est0,
            xm,
            phi,
            known,
            self.am,
            self.pb,
            self.gammas,
            h,
            p.predictor_gain,
        )
        self.xhat[:] = xhat_r + shift
        w_old = (self.omega_hat - self._w_mid)[:, None]
        w_new = (est[:, 0] - self._w_mid)[:, None]
        self.omega_hat[:] = (
            self._w_mid + l1._projected_update(w_old, w_new, self._w_half, p.epsilon)[:, 0]
        )
        self.theta_hat[:] = l1._projected_update(
            self.theta_hat, est[:, 1:3], p.theta_bound, p.epsilon
        )
        self.sigma_hat[:] = l1._projected_update(
            self.sigma_hat[:, None], est[:, 3:4], p.sigma_bound, p.epsilon
        )[:, 0]
        self.pred_err[:] = x - self.xhat


def close(a, b, rtol: float = RTOL) -> bool:
    """``|a - b| <= rtol (1 + |b|)`` elementwise (b the reference)."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    return bool(np.all(np.abs(a - b) <= rtol * (1.0 + np.abs(b))))


def worst(a, b) -> float:
    a, b = np.asarray(a, float), np.asarray(b, float)
    return float(np.max(np.abs(a - b) / (1.0 + np.abs(b))))


@pytest.mark.unit
def test_extended_expm_matches_scipy():
    """The reference exponential itself, against scipy's (Higham's scaling and squaring)."""
    import scipy.linalg

    assert np.finfo(np.longdouble).eps < 1e-18, "the reference needs extended precision"
    rng = np.random.default_rng(3)
    for scale in (0.01, 1.0, 30.0):
        a = rng.standard_normal((7, 7)) * scale
        a -= np.eye(7) * np.max(np.abs(np.linalg.eigvals(a)))  # stable, as the held system
        assert close(expm_extended(a).astype(float), scipy.linalg.expm(a), 1e-13)


# -- one exact step ---------------------------------------------------------------------------

# The envelope of the tests: gains around the paper's (gamma 1e4, a_e 10, kp 1, kd 2-3) and well
# beyond, ticks of 1-50 ms, a vehicle within 20 m of where its law was reset, |v| <= 5 m/s,
# |u_d| <= 15 m/s^2, estimates anywhere in their projection sets.
gains = st.fixed_dictionaries(
    {
        "kp": st.floats(0.2, 5.0),
        "kd": st.floats(0.5, 6.0),
        "predictor_gain": st.floats(0.5, 30.0),
        "gamma1": st.floats(1.0, 4.5).map(lambda e: 10.0**e),
        "gamma2": st.floats(1.0, 4.5).map(lambda e: 10.0**e),
        "gamma3": st.floats(1.0, 4.5).map(lambda e: 10.0**e),
        "q": st.tuples(st.floats(0.2, 5.0), st.floats(0.2, 5.0)),
    }
)
ticks = st.floats(1e-3, 0.05)
unit = st.floats(-1.0, 1.0)


@st.composite
def step_inputs(draw, state_regressor=None):
    """(xhat, est, x, phi, known) for three axes, positions relative to p0."""
    u = np.array(draw(st.lists(unit, min_size=24, max_size=24))).reshape(3, 8)
    x = np.column_stack([20.0 * u[:, 0], 5.0 * u[:, 1]])
    xhat = x + u[:, 2:4]
    w = 0.95 + 0.3 * u[:, 4]
    theta = 3.5 * np.column_stack([u[:, 5], u[:, 6]])
    sigma = 20.0 * u[:, 7]
    est = np.column_stack([w, theta, sigma])
    use_pos = draw(st.booleans()) if state_regressor is None else state_regressor
    v = np.array(draw(st.lists(unit, min_size=3, max_size=3)))
    phi = np.column_stack([15.0 * v, x[:, 0] if use_pos else np.zeros(3), x[:, 1], np.ones(3)])
    return xhat, est, x, phi


def _reference(prm, h, xhat, est, x, phi):
    c = step_constants(prm)
    known = -(x @ c.km)
    ref = held_system_step(
        xhat,
        est,
        x,
        phi,
        known,
        l1.am_matrix(prm.kp, prm.kd),
        c.pb,
        c.gammas,
        h,
        prm.predictor_gain,
    )
    return c, known, ref


@pytest.mark.unit
@settings(max_examples=150, deadline=None)
@given(g=gains, h=ticks, inp=step_inputs())
def test_reduced_step_equals_held_system(g, h, inp):
    """numpy path: the 3-state reduction, balanced 4x4 expm, = the 7x7 held system."""
    prm = L1Params(**g)
    xhat, est, x, phi = inp
    c, known, (ref_x, ref_e) = _reference(prm, h, xhat, est, x, phi)
    new_x, new_e = reduced_step(xhat, est, x, phi, known, c, h)
    assert close(new_x, ref_x, STEP_RTOL), worst(new_x, ref_x)
    assert close(new_e, ref_e, STEP_RTOL), worst(new_e, ref_e)


@pytest.mark.unit
@needs_jit
@settings(max_examples=150, deadline=None)
@given(g=gains, h=ticks, inp=step_inputs())
def test_kernel_step_equals_held_system(g, h, inp):
    """numba path, axis by axis: the same (the ahead-of-time build runs the same code: see
    test_aot_tick_is_the_jit_tick_bit_for_bit)."""
    k = l1.jit_kernel()
    prm = L1Params(**g)
    xhat, est, x, phi = inp
    c, known, (ref_x, ref_e) = _reference(prm, h, xhat, est, x, phi)
    for i in range(3):
        a0, a1, r = k.exact_step_axis(
            c.vector,
            h,
            xhat[i, 0],
            xhat[i, 1],
            est[i].copy(),
            x[i, 0],
            x[i, 1],
            phi[i].copy(),
            known[i],
        )
        assert close([a0, a1], ref_x[i], STEP_RTOL), worst([a0, a1], ref_x[i])
        new_e = est[i] + c.gammas * phi[i] * r
        assert close(new_e, ref_e[i], STEP_RTOL), worst(new_e, ref_e[i])


@pytest.mark.unit
@settings(max_examples=60, deadline=None)
@given(g=gains, h=ticks, inp=step_inputs())
def test_literal_predictor_step(g, h, inp):
    """a_e = 0 (eq. (25) verbatim): the held system is lightly damped and ill-conditioned (its
    modes ~sqrt(gamma P22) are damped by kd only); any float64 solution is off the exact one by
    up to ~1e-11 there (the previous 7x7 step by up to 4e-9, measured), so 1e-10 here."""
    prm = L1Params(**{**g, "predictor_gain": 0.0})
    xhat, est, x, phi = inp
    c, known, (ref_x, ref_e) = _reference(prm, h, xhat, est, x, phi)
    new_x, new_e = reduced_step(xhat, est, x, phi, known, c, h)
    assert close(new_x, ref_x, 1e-10) and close(new_e, ref_e, 1e-10)


# -- one tick of the law ----------------------------------------------------------------------


@st.composite
def tick_case(draw):
    """Law parameters, the estimates it has, and one tick's state, reference and input."""
    g = draw(gains)
    prm = L1Params(
        **g,
        regressor=draw(st.sampled_from(["velocity", "state"])),
        bandwidth=draw(st.one_of(st.none(), st.floats(1.0, 2000.0))),
        u_ad_max=draw(st.floats(0.5, 10.0)),
        max_accel=draw(st.floats(1.0, 20.0)),
        theta_bound=draw(st.floats(0.5, 10.0)),
        sigma_bound=draw(st.floats(1.0, 30.0)),
        epsilon=draw(st.floats(0.01, 1.0)),
    )
    u = np.array(draw(st.lists(unit, min_size=33, max_size=33)))
    p0 = 100.0 * u[0:3]
    pos = p0 + 20.0 * u[3:6]
    vel = 5.0 * u[6:9]
    xhat = np.column_stack([pos + u[9:12], vel + u[12:15]])
    lo, hi = prm.omega_bounds
    omega = lo + (hi - lo) * (0.5 + 0.5 * u[15:18])
    # radii up to the bound itself: the projection's boundary layer and clamp are exercised
    theta = prm.theta_bound * np.column_stack([u[18:21], u[21:24]]) / np.sqrt(2.0)
    sigma = prm.sigma_bound * u[24:27]
    u_ad = prm.u_ad_max * u[27:30] / np.sqrt(3.0)
    u_d = 15.0 * u[30:33]
    r = np.array(draw(st.lists(unit, min_size=9, max_size=9)))
    ref = Reference(position=pos + 10.0 * r[0:3], velocity=3.0 * r[3:6], acceleration=2.0 * r[6:9])
    return (
        prm,
        dict(
            p0=p0,
            pos=pos,
            vel=vel,
            xhat=xhat,
            omega=omega,
            theta=theta,
            sigma=sigma,
            u_ad=u_ad,
            u_d=u_d,
        ),
        ref,
        draw(ticks),
    )


def _one_tick(law: L1Law, s: dict, ref: Reference, h: float) -> dict[str, np.ndarray]:
    law.reset(
        VehicleState(
            k=0, t=0.0, id="a", kind="uav", position=tuple(s["p0"]), velocity=(0.0, 0.0, 0.0)
        )
    )
    law.xhat[:] = s["xhat"]
    law.omega_hat[:] = s["omega"]
    law.theta_hat[:] = s["theta"]
    law.sigma_hat[:] = s["sigma"]
    law.u_ad[:] = s["u_ad"]
    law.realised(s["u_d"])
    u = law.accel(
        VehicleState(
            k=1, t=h, id="a", kind="uav", position=tuple(s["pos"]), velocity=tuple(s["vel"])
        ),
        ref,
        h,
    )
    return {
        "u": u,
        "xhat": law.xhat,
        "omega": law.omega_hat,
        "theta": law.theta_hat,
        "sigma": law.sigma_hat,
        "u_ad": law.u_ad,
        "pred_err": law.pred_err,
    }


def _assert_ticks_equal(new: dict, ref: dict) -> None:
    for name in ref:
        if name == "pred_err":  # x - xhat: a difference, so its error scales with x, not itself
            scale = 1.0 + float(np.max(np.abs(ref["xhat"])))
            assert np.allclose(new[name], ref[name], rtol=0, atol=RTOL * scale), (
                name,
                worst(new[name], ref[name]),
            )
            continue
        assert close(new[name], ref[name]), (name, worst(new[name], ref[name]))


@pytest.mark.unit
@settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(case=tick_case())
def test_tick_equals_reference_law(case):
    """``L1Law.accel``, numpy path and compiled tick, = the law with the reference step: the
    command and every estimate after one tick (projection, clamps and filter included)."""
    prm, s, ref, h = case
    want = _one_tick(ReferenceL1(prm), s, ref, h)
    _assert_ticks_equal(_one_tick(L1Law(prm, jit=False), s, ref, h), want)
    if l1.kernel() is not None:
        _assert_ticks_equal(_one_tick(L1Law(prm, jit=True), s, ref, h), want)


@functools.lru_cache(maxsize=1)
def _aot() -> ModuleType:
    """The ahead-of-time build of the tick (built by the install step; here if it is not)."""
    from zfleet.agents import l1_aot

    mod = l1_aot.load()
    if mod is None:
        l1_aot.build()
        mod = l1_aot.load()
    assert mod is not None
    return mod


@pytest.mark.unit
@needs_jit
@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(case=tick_case())
def test_aot_tick_is_the_jit_tick_bit_for_bit(case):
    """The ahead-of-time build of ``projection_tick`` (what L1 agents load, l1_aot.py) = the
    numba JIT kernel, every output bit for bit: same function, same compiler, so the golden
    runs do not move."""
    prm, s, ref, h = case
    got, want = [], []
    for mod, into in ((_aot(), got), (l1.jit_kernel(), want)):
        law = L1Law(prm, jit=False)
        law._kernel = mod
        into.append(_one_tick(law, s, ref, h))
        into.append(_one_tick(law, s, ref, h))  # not the first tick: the adaptation runs
    for g, w in zip(got, want, strict=True):
        for name in w:
            assert np.array_equal(g[name], w[name]), (name, g[name], w[name])


@pytest.mark.unit
@needs_jit
def test_kernel_prefers_the_aot_build(monkeypatch):
    """An L1 law gets the ahead-of-time build when it is built (no numba import)."""
    _aot()
    monkeypatch.setattr(l1, "_kernel", None)  # as in a new process: nothing loaded yet
    assert L1Law(jit=True)._kernel is l1.kernel() is _aot()


# -- a whole closed-loop run ------------------------------------------------------------------


@pytest.mark.unit
@pytest.mark.parametrize(
    "prm, ref",
    [
        (L1Params(), "step"),
        (L1Params(), "ramp"),
        (L1Params(kp=3.0, kd=2.0), "step"),
        (L1Params(regressor="state"), "step"),
    ],
)
def test_closed_loop_equals_reference_law(prm, ref):
    """tests/test_l1.py's closed loop (double integrator, unknown force, input gain 0.7, 0.1 s
    delay), 10 s: every command of the run equal to the reference law's (measured ~2e-14; the
    previous 7x7 step was off the reference by ~1e-12). Not with the state regressor on a ramp:
    there the loop amplifies any rounding difference ~10x per 0.5 s after ~7 s (the compiled
    and the numpy step differ from each other by as much as from the reference), see docs/L1.md.
    """
    fn = closed_loop.step_ref if ref == "step" else closed_loop.ramp_ref
    want = closed_loop.simulate(ReferenceL1(prm), fn)["cmd"]
    laws = [L1Law(prm, jit=False)] + ([L1Law(prm, jit=True)] if l1.kernel() else [])
    for law in laws:
        got = closed_loop.simulate(law, fn)["cmd"]
        assert close(got, want), (law._kernel is not None, worst(got, want))


# -- plumbing ---------------------------------------------------------------------------------


@pytest.mark.unit
def test_constants_cached_per_gains_and_read_only():
    a, b = step_constants(L1Params()), step_constants(L1Params())
    assert a is b
    assert step_constants(L1Params(kp=2.0)) is not a
    assert L1Law().consts is a
    with pytest.raises(ValueError):
        a.vector[0] = 1.0
    # P solves eq. (30) for A_m - a_e I
    p = L1Params()
    assert np.allclose(a.ae.T @ a.p + a.p @ a.ae, -np.diag(p.q), atol=1e-12)


@pytest.mark.system
def test_numpy_path_without_numba():
    """ZFLEET_NO_JIT=1: no numba imported, the numpy step runs, jit=True refuses."""
    import os
    import subprocess
    import sys

    code = (
        "import sys\n"
        "import numpy as np\n"
        "from zfleet.agents.l1 import L1Law, kernel\n"
        "from zfleet.agents.control import Reference\n"
        "from zfleet.middleware.fleet.messages import VehicleState\n"
        "law = L1Law()\n"
        "s = VehicleState(k=0, t=0.0, id='a', kind='uav', position=(1.0, 2.0, 3.0),\n"
        "                 velocity=(0.1, 0.0, 0.0))\n"
        "for _ in range(3):\n"
        "    u = law.accel(s, Reference(position=np.zeros(3)), 0.01)\n"
        "print(kernel() is None, law._kernel is None, 'numba' in sys.modules,\n"
        "      bool(np.all(np.isfinite(u))))\n"
        "try:\n"
        "    L1Law(jit=True)\n"
        "except RuntimeError as e:\n"
        "    print('ZFLEET_NO_JIT' in str(e))\n"
    )
    env = {**os.environ, "ZFLEET_NO_JIT": "1"}
    out = subprocess.run(
        [sys.executable, "-c", code],
        capture_output=True,
        text=True,
        timeout=120,
        check=True,
        env=env,
    ).stdout.split()
    assert out == ["True", "True", "False", "True", "True"]


@needs_jit
@pytest.mark.parametrize("tiny", [5e-324, 1e-310, 1e-300])
def test_step_with_a_subnormal_constant_column_is_finite_on_both_paths(tiny):
    """A vehicle all but exactly at its reset point: the constant column's norm is subnormal,
    rest / colc overflows to inf, and the balancing power of two must stay finite (the numba
    kernel raised OverflowError on a generated fleet; both paths clamp the exponent)."""
    prm = L1Params()
    xhat = np.zeros((3, 2))
    est = np.array([[1.0, 0.0, 0.0, 0.0]] * 3)
    x = np.array([[tiny, 0.0], [0.0, tiny], [0.0, 0.0]])
    phi = np.column_stack([np.zeros(3), x[:, 0], x[:, 1], np.ones(3)])
    c = step_constants(prm)
    known = -(x @ c.km)
    new_x, new_e = reduced_step(xhat, est, x, phi, known, c, 0.01)
    assert np.all(np.isfinite(new_x)) and np.all(np.isfinite(new_e))
    k = l1.jit_kernel()
    for i in range(3):
        a0, a1, r = k.exact_step_axis(
            c.vector,
            0.01,
            xhat[i, 0],
            xhat[i, 1],
            est[i].copy(),
            x[i, 0],
            x[i, 1],
            phi[i].copy(),
            known[i],
        )
        assert close([a0, a1], new_x[i], STEP_RTOL)
        assert close(est[i] + c.gammas * phi[i] * r, new_e[i], STEP_RTOL)


@pytest.mark.unit
def test_aot_build_is_named_after_the_kernel_it_compiles(tmp_path, monkeypatch):
    """An edited kernel source is never run from the build of the old one: the module name
    (its digest) changes, and :func:`l1_aot.load` finds nothing to load (the JIT serves)."""
    from zfleet.agents import l1_aot

    name = l1_aot.module_name()
    src = (l1_aot._HERE / "l1_kernel.py").read_text()
    (tmp_path / "l1_kernel.py").write_text(src + "\n# edited\n")
    monkeypatch.setattr(l1_aot, "_HERE", tmp_path)
    monkeypatch.delenv("NUMBA_CACHE_DIR", raising=False)
    assert l1_aot.module_name() != name
    assert l1_aot.build_dir() == tmp_path / "__pycache__"
    assert l1_aot.load() is None


@pytest.mark.unit
@needs_jit
def test_a_broken_aot_build_falls_back_to_the_jit(tmp_path, monkeypatch, caplog):
    """A build that does not load (truncated, another platform's) is logged, and the law runs
    numba's kernel instead: the agent starts."""
    from zfleet.agents import l1_aot

    (tmp_path / "l1_kernel.py").write_bytes((l1_aot._HERE / "l1_kernel.py").read_bytes())
    monkeypatch.setattr(l1_aot, "_HERE", tmp_path)
    monkeypatch.delenv("NUMBA_CACHE_DIR", raising=False)
    bad = l1_aot._path(l1_aot.module_name())
    bad.parent.mkdir(exist_ok=True)
    bad.write_bytes(b"not an ELF file")
    monkeypatch.setattr(l1, "_kernel", None)
    with caplog.at_level("WARNING", logger="zfleet.agent"):
        k = l1.kernel()
    assert k is l1.jit_kernel() and k is not None
    assert "built ahead of time unavailable" in caplog.text
