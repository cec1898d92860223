"""Modified L1 adaptive position law with actuator time delay (paper Sec. 3.1, eqs. (19)-(40)).

The law augments the PD baseline of :class:`zfleet.agents.control.PDLaw` on the translational
dynamics, axis by axis (the three NED axes are decoupled, every array below has a leading axis of
length 3). Per axis the state is ``x = [p, v]`` and the controller's model of the plant is eq. (24)

    x' = A_m x + B_m (w u(t - tau) - K_m x + theta^T x + sigma),

with ``A_m = [[0, 1], [-kp, -kd]]`` the closed loop of the nominal PD (``A_m = A + B_m K_m``,
``K_m = [-kp, -kd]``, the ``- K_m x`` term is known and cancels the state feedback that ``A_m``
already contains), ``B_m = [0, 1]``, ``u`` the *total* acceleration command (baseline + adaptive)
issued ``tau`` seconds earlier, ``w`` the unknown input gain, ``theta``/``sigma`` the unknown
state-dependent and constant parts of the matched uncertainty. The regressor uses the position
relative to the position at :meth:`L1Law.reset` (``theta^T (x - x0) + sigma`` is the same model
class as ``theta^T x + sigma``, with ``sigma`` shifted), which keeps the stiff adaptation well
scaled far from the origin.

Two adaptation laws are offered (``L1Params.adaptation``):

* ``"projection"``: predictor eq. (25) driven by the delayed input ``u(t - tau)`` (plus an
  error feedback ``a_e (x - x_hat)``, ``L1Params.predictor_gain``) and the gradient laws
  eq. (29) with the Hovakimyan & Cao projection operator (:func:`projection`). With
  ``gamma = 1e4`` the continuous law is stiff (time constants well below the 10 ms control
  period), so predictor + adaptation are integrated together *exactly* over each control period:
  with the measurement held (zero-order hold on the sample), they form a linear time-invariant
  system whose solution is one matrix exponential per axis and tick (:func:`_exact_step`). The
  projection operator is then applied to the increment of every estimate, followed by a radial
  clamp onto its bound (the discrete counterpart of the continuous operator).
* ``"piecewise"``: the piecewise-constant adaptation law of L1 theory (as in L1Quad): predictor
  ``x_hat' = A x + B_m w0 u(t - tau) + sigma_hat + A_s (x_hat - x)`` with Hurwitz
  ``A_s = -a_s I`` and ``sigma_hat(iTs) = -Phi^-1 e^{A_s Ts} x_tilde(iTs)``,
  ``Phi = A_s^-1 (e^{A_s Ts} - I)``; the matched component (the velocity row) is compensated.

The control law is eq. (37) applied to the adaptive part: ``u_ad' = -k (w_hat u_ad + eta_hat)``
with ``eta_hat = theta_hat^T x + sigma_hat + (w_hat - 1) u_bl`` (the baseline ``u_bl`` plays the
role of ``k_g r``: it contains ``k_g r`` with ``k_g = -(c A_m^-1 B_m)^-1`` of eq. (34)), i.e. the
filter ``C(s) = w k / (s + w k)`` of eq. (36) applied to ``-eta_hat / w_hat``, discretised exactly
(zero-order hold) at the control rate.
"""

from __future__ import annotations

import logging
from collections import deque
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from types import ModuleType
from typing import Literal

import numpy as np

from zfleet.agents.control import Reference, clip_norm
from zfleet.middleware.fleet.messages import VehicleState
from zfleet.middleware.models.jit import ensure_cache_dir, jit_requested, numba_installed

log = logging.getLogger("zfleet.agent")

AdaptationKind = Literal["projection", "piecewise"]
PredictorInput = Literal["delayed", "undelayed", "realised"]


@dataclass(frozen=True)
class L1Params:
    """Parameters of the modified L1 law (defaults: the paper's Sec. 4.1 values).

    gamma1, gamma2, gamma3: adaptation rates of theta, sigma, w (eq. 29), paper 1e4.
    k: filter gain of eq. (37), ``C(s) = w k / (s + w k)`` (eq. 36), paper 1e3.
    omega0: initial (and, for the piecewise law, nominal) input gain estimate.
    omega_bounds: the known interval ``[w_l, w_u]`` containing the input gain w.
    theta_bound, sigma_bound: radii of the projection sets of theta (per axis, 2-vector) and sigma.
    epsilon: projection tolerance (the boundary layer is ``||t||^2 in [b^2/(1+eps), b^2]``).
    tau: actuator time delay (s), paper 0.1. control_period: the tick (s); the input buffer holds
        ``round(tau / control_period)`` past commands.
    adaptation: ``"projection"`` (eq. 29, integrated exactly) or ``"piecewise"`` (L1Quad law).
    predictor_input: ``"delayed"`` drives the predictor with ``u(t - tau)`` (the modified law);
        ``"undelayed"`` with ``u(t)`` (the unmodified law, kept to show why it fails);
        ``"realised"`` with the acceleration the actuators produce over the last period, which
        the vehicle's allocator computes from the measured attitude and the input issued tau
        earlier (:meth:`L1Law.realised`; falls back to ``u(t - tau)`` when none is given). For a
        quadrotor the commanded acceleration reaches the plant through the attitude loop as
        well as the delay: a predictor driven by ``u(t - tau)`` sees that lag as uncertainty,
        and at ``k = 1e3`` the compensation of it limit-cycles (docs/L1.md, "Realised input").
    q: the diagonal of Q in ``A_m^T P + P A_m = -Q`` (eq. 30).
    kp, kd: baseline PD gains; ``A_m = [[0, 1], [-kp, -kd]]``.
    a_s: ``A_s = -a_s I`` of the piecewise law (Hurwitz).
    u_ad_max: norm limit on the adaptive acceleration; max_accel: limit on the total (m/s^2).
    bandwidth: if set, a fixed pole (rad/s) for C(s) instead of ``k * w_hat``.
    predictor_gain: ``a_e >= 0``, error feedback ``a_e (x - x_hat)`` added to predictor eq. (25),
        P then solves eq. (30) for ``A_m - a_e I``. ``0`` is the literal eq. (25); at
        ``gamma = 1e4`` its estimator modes (~sqrt(gamma P22) ~ 70 rad/s, damped by kd only)
        resonate with the delay loop and the closed loop oscillates (docs/L1.md); 10 damps them.
    """

    gamma1: float = 1e4
    gamma2: float = 1e4
    gamma3: float = 1e4
    k: float = 1e3
    omega0: float = 1.0
    omega_bounds: tuple[float, float] = (0.65, 1.25)
    theta_bound: float = 5.0
    sigma_bound: float = 20.0
    epsilon: float = 0.1
    tau: float = 0.1
    control_period: float = 0.01
    adaptation: AdaptationKind = "projection"
    predictor_input: PredictorInput = "realised"
    q: tuple[float, float] = (1.0, 1.0)
    kp: float = 1.0
    kd: float = 2.0
    a_s: float = 1.0
    u_ad_max: float = 5.0
    max_accel: float = 10.0
    bandwidth: float | None = None
    predictor_gain: float = 10.0
    # theta^T x with x = [p - p0, v] ("state", the paper's literal eq. 24) or x = [0, v]
    # ("velocity"): a vehicle's unknown forces depend on its velocity (drag, added mass), not
    # on where it is; the position regressor grows with distance travelled and drives theta_hat
    # to spurious values (measured: MARES depth error 1.24 m vs 0.002 m, see docs/L1.md).
    regressor: Literal["state", "velocity"] = "velocity"

    def __post_init__(self) -> None:
        lo, hi = self.omega_bounds
        if not 0.0 < lo <= self.omega0 <= hi:
            raise ValueError(f"omega_bounds/omega0: need 0 < {lo} <= {self.omega0} <= {hi}")
        for name in (
            "gamma1",
            "gamma2",
            "gamma3",
            "k",
            "theta_bound",
            "sigma_bound",
            "epsilon",
            "control_period",
            "kp",
            "kd",
            "a_s",
            "u_ad_max",
            "max_accel",
        ):
            if not getattr(self, name) > 0.0:
                raise ValueError(f"L1Params.{name} must be > 0, got {getattr(self, name)}")
        if self.predictor_gain < 0.0 or (self.bandwidth is not None and self.bandwidth <= 0.0):
            raise ValueError("L1Params.predictor_gain must be >= 0 and bandwidth > 0")
        if self.tau < 0.0:
            raise ValueError(f"L1Params.tau must be >= 0, got {self.tau}")
        if min(self.q) <= 0.0:
            raise ValueError(f"L1Params.q must be positive, got {self.q}")
        if self.adaptation not in ("projection", "piecewise"):
            raise ValueError(
                f"L1Params.adaptation: 'projection' or 'piecewise', got {self.adaptation!r}"
            )
        if self.predictor_input not in ("delayed", "undelayed", "realised"):
            raise ValueError(
                f"L1Params.predictor_input: 'delayed', 'undelayed' or 'realised', "
                f"got {self.predictor_input!r}"
            )

    @property
    def delay_steps(self) -> int:
        """Number of control periods in the actuator delay."""
        return int(round(self.tau / self.control_period))


def am_matrix(kp: float, kd: float) -> np.ndarray:
    """A_m of eq. (24): the nominal PD closed loop of one axis, ``[[0, 1], [-kp, -kd]]``."""
    return np.array([[0.0, 1.0], [-kp, -kd]])


BM = np.array([[0.0], [1.0]])
"""B_m of eq. (24) for one axis: the acceleration enters the velocity row."""

C_OUT = np.array([[1.0, 0.0]])
# balancing factors are powers of two up to 2^+-1000: finite, and exact to scale by
POW2_MAX_EXP = 1000
"""The output matrix c of eq. (24): the position is tracked."""


def lyapunov_p(am: np.ndarray, q: np.ndarray) -> np.ndarray:
    """P = P^T > 0 solving ``A_m^T P + P A_m = -Q`` (eq. 30).

    As the linear system ``(I kron A_m^T + A_m^T kron I) vec(P) = -vec(Q)`` (n^2 unknowns, 4
    for one axis): no scipy, whose import cost an L1 agent ~0.6 s of start-up.
    """
    n = am.shape[0]
    eye = np.eye(n)
    lhs = np.kron(eye, am.T) + np.kron(am.T, eye)
    p = np.linalg.solve(lhs, -np.asarray(q, float).reshape(-1, order="F")).reshape(
        (n, n), order="F"
    )
    return 0.5 * (p + p.T)


def feedforward_gain(am: np.ndarray, bm: np.ndarray = BM, c: np.ndarray = C_OUT) -> np.ndarray:
    """k_g = -(c A_m^-1 B_m)^-1 of eq. (34): unit DC gain from r to the output."""
    return -np.linalg.inv(c @ np.linalg.solve(am, bm))


def projection(theta: np.ndarray, y: np.ndarray, bound: float, eps: float) -> np.ndarray:
    """Hovakimyan & Cao projection operator ``Proj(theta, y)`` used in eq. (29).

    With the convex function ``f(t) = ((1 + eps) ||t||^2 - bound^2) / (eps bound^2)`` (``f <= 0``
    inside radius ``bound / sqrt(1 + eps)``, ``f = 1`` on radius ``bound``)::

        Proj(t, y) = y - (grad f grad f^T / ||grad f||^2) y f(t)   if f(t) > 0 and y^T grad f > 0
                   = y                                             otherwise

    so ``theta' = Proj(theta, y)`` keeps ``||theta|| <= bound`` when it starts inside. Works on
    the last axis (vectorised over leading axes); a 1-D estimate is an interval ``[-b, b]``.
    """
    t = np.asarray(theta, float)
    yv = np.asarray(y, float)
    f = ((1.0 + eps) * np.sum(t * t, axis=-1, keepdims=True) - bound**2) / (eps * bound**2)
    grad = 2.0 * (1.0 + eps) * t / (eps * bound**2)
    gy = np.sum(grad * yv, axis=-1, keepdims=True)
    gg = np.sum(grad * grad, axis=-1, keepdims=True)
    active = (f > 0.0) & (gy > 0.0)
    corr = np.where(active, grad * gy * f / np.where(gg > 0.0, gg, 1.0), 0.0)
    return yv - corr


def clamp_ball(theta: np.ndarray, bound: float) -> np.ndarray:
    """Radial (Euclidean) projection of the last axis onto the ball of radius ``bound``."""
    t = np.asarray(theta, float)
    n = np.linalg.norm(t, axis=-1, keepdims=True)
    clamped: np.ndarray = t * np.minimum(1.0, bound / np.maximum(n, 1e-300))
    return clamped


def _projected_update(old: np.ndarray, new: np.ndarray, bound: float, eps: float) -> np.ndarray:
    """Apply :func:`projection` to the increment ``new - old``, then clamp onto the bound."""
    return clamp_ball(old + projection(old, new - old, bound, eps), bound)


_PADE6 = (1.0, 1.0 / 2.0, 5.0 / 44.0, 1.0 / 66.0, 1.0 / 792.0, 1.0 / 15840.0, 1.0 / 665280.0)
"""Coefficients of the (6, 6) Pade approximant of exp (numerator; the denominator alternates)."""


def expm_batched(a: np.ndarray) -> np.ndarray:
    """Matrix exponential of a stack ``(..., n, n)``: scaling and squaring with Pade (6, 6).

    Each matrix is scaled to 1-norm <= 0.5 by its own power of two and squared back as often
    (one shared count would over-square the smaller ones and lose accuracy). Pure numpy
    (batched matmul/solve): :func:`scipy.linalg.expm` is ~10x slower here on a shared 2-core
    machine (its BLAS threads) and its import costs an agent ~0.6 s.
    """
    if a.size == 0:
        return a.copy()
    norm = np.max(np.sum(np.abs(a), axis=-2), axis=-1)  # (...,)
    s = np.where(norm > 0.5, np.ceil(np.log2(np.maximum(norm, 0.5) / 0.5)), 0.0).astype(int)
    x = a / np.ldexp(1.0, s)[..., None, None]
    eye = np.broadcast_to(np.eye(a.shape[-1]), a.shape)
    num = eye * _PADE6[0]
    den = eye * _PADE6[0]
    pw = eye
    for j in range(1, 7):
        pw = pw @ x
        num = num + _PADE6[j] * pw
        den = den + ((-1.0) ** j * _PADE6[j]) * pw
    e = np.linalg.solve(den, num)
    for i in range(int(np.max(s))):
        e = np.where((s > i)[..., None, None], e @ e, e)
    return e


# layout of StepConstants.vector, the kernel's constants (zfleet.agents.l1_kernel)
(
    C_AE00,
    C_AE01,
    C_AE10,
    C_AE11,
    C_PB0,
    C_PB1,
    C_G_W,
    C_G_TH,
    C_G_SG,
    C_AE,
    C_KG,
    C_KP,
    C_KD,
    C_W_MID,
    C_W_HALF,
    C_TH_B,
    C_SG_B,
    C_EPS,
    C_K,
    C_BW,
    C_UAD_MAX,
    C_MAX_ACC,
    C_STATE_REG,
    C_SIZE,
) = range(24)


@dataclass(frozen=True, eq=False)
class StepConstants:
    """What the exact step depends on that is fixed by the gains alone: computed once per
    ``L1Params`` (:func:`step_constants`, cached), shared by every law with those gains.

    ae: ``A_m - a_e I`` (the predictor's state matrix, eq. 25 with error feedback);
    p: P of eq. (30) for it; pb: ``P B_m``; kg: eq. (34); km: ``K_m = [-kp, -kd]``;
    gammas: ``[gamma3, gamma1, gamma1, gamma2]`` (the rates of ``[w, theta (2), sigma]``);
    vector: all of it (and the projection and filter constants) in the kernel's layout ``C_*``.
    """

    ae: np.ndarray
    p: np.ndarray
    pb: np.ndarray
    kg: float
    km: np.ndarray
    gammas: np.ndarray
    vector: np.ndarray


@lru_cache(maxsize=16)
def step_constants(params: L1Params) -> StepConstants:
    """The :class:`StepConstants` of ``params`` (one Lyapunov solve per distinct gains)."""
    am = am_matrix(params.kp, params.kd)
    ae = am - params.predictor_gain * np.eye(2)
    p = lyapunov_p(ae, np.diag(np.asarray(params.q, float)))
    pb = (p @ BM)[:, 0]
    kg = float(feedforward_gain(am)[0, 0])
    gammas = np.array([params.gamma3, params.gamma1, params.gamma1, params.gamma2])
    lo, hi = params.omega_bounds
    vec = np.zeros(C_SIZE)
    vec[[C_AE00, C_AE01, C_AE10, C_AE11]] = ae.reshape(-1)
    vec[[C_PB0, C_PB1]] = pb
    vec[[C_G_W, C_G_TH, C_G_SG]] = params.gamma3, params.gamma1, params.gamma2
    vec[[C_AE, C_KG, C_KP, C_KD]] = params.predictor_gain, kg, params.kp, params.kd
    vec[[C_W_MID, C_W_HALF]] = 0.5 * (lo + hi), 0.5 * (hi - lo)
    vec[[C_TH_B, C_SG_B, C_EPS, C_K]] = (
        params.theta_bound,
        params.sigma_bound,
        params.epsilon,
        params.k,
    )
    vec[C_BW] = -1.0 if params.bandwidth is None else params.bandwidth
    vec[[C_UAD_MAX, C_MAX_ACC]] = params.u_ad_max, params.max_accel
    vec[C_STATE_REG] = 1.0 if params.regressor == "state" else 0.0
    for a in (ae, p, pb, gammas, vec):
        a.flags.writeable = False  # shared between laws
    return StepConstants(
        ae=ae, p=p, pb=pb, kg=kg, km=np.array([-params.kp, -params.kd]), gammas=gammas, vector=vec
    )


def _pow2(v: np.ndarray) -> np.ndarray:
    """The powers of two nearest to ``v`` > 0 (scaling by them is exact), exponents clamped to
    +-POW2_MAX_EXP (rest / colc is inf when colc is subnormal: the kernel raised OverflowError
    on a generated fleet), 1.0 where ``v`` <= 0 or NaN."""
    v = np.asarray(v, float)
    ok = v > 0.0
    with np.errstate(divide="ignore", invalid="ignore"):
        e = np.clip(np.round(np.log2(np.where(ok, v, 1.0))), -POW2_MAX_EXP, POW2_MAX_EXP)
    powers: np.ndarray = np.where(ok, np.ldexp(1.0, e.astype(int)), 1.0)
    return powers


def reduced_step(
    xhat: np.ndarray,
    est: np.ndarray,
    x: np.ndarray,
    phi: np.ndarray,
    known: np.ndarray,
    consts: StepConstants,
    h: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Exact solution over ``h`` of predictor eq. (25) coupled with the adaptation laws eq. (29).

    Per axis (leading axis of every argument), with the measurement ``x`` (2,), regressor
    ``phi = [u_d, p - p0, v, 1]`` (4,) and the known input ``known`` held over the step::

        xhat' = (A_m - a_e I) xhat + B_m (phi^T est + known) + a_e x,
        est'  = Gamma phi (x - xhat)^T P B_m,       est = [w_hat, theta_hat (2), sigma_hat]

    is linear time-invariant in ``[xhat, est, 1]`` (7 states; stable for any gamma and h: the
    Lyapunov function of eqs. (26)-(33) is non-increasing along the held system). Its structure
    makes it a 3-state one: every estimate moves along the fixed direction ``Gamma phi``, so
    ``est(t) = est(0) + Gamma phi r(t)`` with ``r(t) = int_0^t P B_m . (x - xhat)``, and
    ``phi^T est(t) = q0 + g r(t)`` with ``q0 = phi^T est(0)``, ``g = phi^T Gamma phi > 0``::

        xhat' = (A_m - a_e I) xhat + B_m g r + B_m (q0 + known) + a_e x,
        r'    = -P B_m . xhat + P B_m . x,          r(0) = 0,

    solved by one 4x4 ``expm`` per axis (``[xhat, r, 1]``) instead of a 7x7. The matrix is
    balanced by powers of two first (``r`` scaled so that ``g`` and ``P B_m`` weigh alike, the
    constant column to the size of the rest): the held system is stiff and far from normal at
    gamma = 1e4, and squaring the unbalanced matrix lost up to ~1e-8 relative (measured against
    an extended-precision solution; tests/test_l1_fast.py).
    """
    n = xhat.shape[0]
    gphi = consts.gammas * phi  # (n, 4)
    g = np.sum(gphi * phi, axis=1)
    q0 = np.sum(phi * est, axis=1)
    pb = consts.pb
    a_e = float(consts.vector[C_AE])
    m = np.zeros((n, 4, 4))
    m[:, 0:2, 0:2] = consts.ae * h
    m[:, 1, 2] = g * h
    m[:, 2, 0:2] = -pb * h
    m[:, 0, 3] = a_e * x[:, 0] * h
    m[:, 1, 3] = (a_e * x[:, 1] + q0 + known) * h
    m[:, 2, 3] = (pb[0] * x[:, 0] + pb[1] * x[:, 1]) * h
    alpha = _pow2(np.sqrt((abs(pb[0]) + abs(pb[1])) / g))
    m[:, 1, 2] *= alpha
    m[:, 2, [0, 1, 3]] /= alpha[:, None]
    rest = np.max(np.sum(np.abs(m[:, 0:3, 0:3]), axis=1), axis=1)
    colc = np.sum(np.abs(m[:, 0:3, 3]), axis=1)
    ok = (colc > 0.0) & (rest > 0.0)
    with np.errstate(over="ignore"):  # rest / subnormal colc is inf: _pow2 clamps it
        beta = np.where(ok, _pow2(np.where(ok, rest / np.where(ok, colc, 1.0), 1.0)), 1.0)
    m[:, 0:3, 3] *= beta[:, None]
    e = expm_batched(m)
    z0 = np.stack([xhat[:, 0], xhat[:, 1], np.zeros(n), 1.0 / beta], axis=1)
    z = np.einsum("nij,nj->ni", e[:, 0:3, :], z0)
    return z[:, 0:2], est + gphi * (alpha * z[:, 2])[:, None]


_kernel: ModuleType | None = None
_jit: ModuleType | None = None
_jit_failed = False


def kernel() -> ModuleType | None:
    """The compiled tick: the ahead-of-time build (:mod:`zfleet.agents.l1_aot`: no numba
    import, ~0.85 s less CPU per agent process) when it is built, else :func:`jit_kernel`, or
    None (numpy path) when ``ZFLEET_NO_JIT=1`` or neither is available. Loaded on first use:
    only L1 agents pay for it."""
    global _kernel
    if _kernel is not None or not jit_requested():
        return _kernel
    try:
        from zfleet.agents import l1_aot

        _kernel = l1_aot.load()
    except Exception as exc:  # a broken build must not stop the agent: the JIT serves
        log.warning("L1 kernel built ahead of time unavailable (%s); using numba's", exc)
    if _kernel is None:
        _kernel = jit_kernel()
    return _kernel


def jit_kernel() -> ModuleType | None:
    """:mod:`zfleet.agents.l1_kernel` (numba, compiled or loaded from its on-disk cache), or
    None when numba is not installed, ``ZFLEET_NO_JIT=1``, or it failed to load."""
    global _jit, _jit_failed
    if _jit is not None or _jit_failed or not jit_requested() or not numba_installed():
        return _jit
    try:
        ensure_cache_dir(Path(__file__).resolve().parent)
        from zfleet.agents import l1_kernel
    except Exception as exc:  # a broken numba install must not stop the agent
        _jit_failed = True
        log.warning("numba L1 kernel unavailable (%s); using the numpy L1 step", exc)
        return None
    _jit = l1_kernel
    return l1_kernel


def _f64(v: object) -> np.ndarray:
    """``v`` as a writable, contiguous float64 array (no copy when it already is one): a
    read-only or strided array is another numba signature, compiled on the spot (~10 s)."""
    a = np.asarray(v, np.float64)
    if a.flags.c_contiguous and a.flags.writeable:
        return a
    return np.array(a)


_warmed: set[int] = set()


def _warm(k: ModuleType) -> None:
    """Run the compiled tick once (compiling it, or loading it from the on-disk cache) when a
    law is built, not on the first tick of a run (~5 s to compile, ~0.1 s to load)."""
    if id(k) in _warmed:
        return
    c = step_constants(L1Params())
    z3, z32 = np.zeros(3), np.zeros((3, 2))
    for first in (True, False):
        k.projection_tick(
            c.vector,
            0.01,
            first,
            z3,
            z3,
            z3,
            z3,
            z3,
            z3,
            z3,
            z32.copy(),
            np.ones(3),
            z32.copy(),
            z3.copy(),
            z3.copy(),
            z32.copy(),
            z3.copy(),
        )
    _warmed.add(id(k))


@dataclass
class _Buffer:
    """The commands this law issued, oldest first: the plant sees the oldest one (eq. 24)."""

    depth: int
    items: deque[np.ndarray] = field(default_factory=deque)

    def fill(self, value: np.ndarray) -> None:
        self.items = deque([value.copy() for _ in range(self.depth + 1)], maxlen=self.depth + 1)

    def push(self, value: np.ndarray) -> None:
        self.items.append(value.copy())

    def replace_last(self, value: np.ndarray) -> None:
        self.items[-1] = value.copy()

    def delayed(self) -> np.ndarray:
        """Command the plant applied over the last period: issued ``depth`` ticks before it."""
        return self.items[0]

    def newest(self) -> np.ndarray:
        return self.items[-1]


class L1Law:
    """Modified L1 adaptive position law with actuator time delay (Sec. 3.1), a PositionLaw.

    ``accel`` returns ``baseline + u_ad`` with the PD baseline ``a_ref + k_g p_ref + kd v_ref +
    K_m x`` (identical to :class:`PDLaw` with the same gains, ``k_g = kp`` from eq. (34)) and the
    adaptive part ``u_ad`` of eqs. (34)-(37). Call ``applied`` with the acceleration the
    allocator really commanded so that the delay buffer holds what the plant will receive.
    """

    def __init__(self, params: L1Params | None = None, jit: bool | None = None) -> None:
        """``jit``: None = the compiled tick (:func:`kernel`) when numba is available, True =
        require it, False = the numpy path (the reference the kernel is tested against)."""
        self.params = params or L1Params()
        p = self.params
        c = step_constants(p)
        self.consts = c
        self.am = am_matrix(p.kp, p.kd)
        self.q = np.diag(np.asarray(p.q, float))
        self.p, self.pb, self.kg, self.km, self.gammas = c.p, c.pb, c.kg, c.km, c.gammas
        self._w_mid = 0.5 * (p.omega_bounds[0] + p.omega_bounds[1])
        self._w_half = 0.5 * (p.omega_bounds[1] - p.omega_bounds[0])
        self._buffer = _Buffer(p.delay_steps)
        self._realised: np.ndarray | None = None
        self._x_prev: np.ndarray | None = None
        self._ready = False
        k = kernel() if jit is None or jit else None
        if jit and k is None:
            raise RuntimeError(
                "compiled L1 step requested (jit=True) but not available "
                "(numba not installed, or ZFLEET_NO_JIT=1)"
            )
        self._kernel = k if p.adaptation == "projection" else None
        if self._kernel is not None:
            _warm(self._kernel)
        self._u = np.zeros(3)

    # -- PositionLaw ------------------------------------------------------------------------
    def reset(self, state: VehicleState) -> None:
        """Predictor at the measured state, estimates at their initial values, buffer zero."""
        pos = np.asarray(state.position, float)
        vel = np.asarray(state.velocity, float)
        self._p0 = pos.copy()
        self.xhat = np.stack([pos, vel], axis=1)  # (3, 2)
        self.omega_hat = np.full(3, self.params.omega0)
        self.theta_hat = np.zeros((3, 2))
        self.sigma_hat = np.zeros(3)
        self.sigma_pw = np.zeros((3, 2))  # piecewise law: [unmatched, matched] per axis
        self.u_ad = np.zeros(3)
        self.pred_err = np.zeros((3, 2))
        self._buffer.fill(np.zeros(3))
        self._realised = None
        self._x_prev = None
        self._ready = True

    def accel(self, state: VehicleState, ref: Reference, dt: float) -> np.ndarray:
        """Desired NED acceleration ``u_bl + u_ad`` for this tick (eqs. 25, 29, 34-37)."""
        if not self._ready:
            self.reset(state)
            first = True
        else:
            first = False
        prm = self.params
        pos = np.asarray(state.position, float)
        vel = np.asarray(state.velocity, float)
        realised = self._realised if prm.predictor_input == "realised" else None
        self._realised = None
        if realised is not None:
            u_d = realised
        elif prm.predictor_input == "undelayed":
            u_d = self._buffer.newest()
        else:
            u_d = self._buffer.delayed()
        h = float(dt) if dt > 0.0 else prm.control_period
        if self._kernel is not None:
            # the same tick as below, compiled (l1_kernel.projection_tick), state in place
            u = self._u
            self._kernel.projection_tick(
                self.consts.vector,
                h,
                first,
                pos,
                vel,
                _f64(ref.acceleration),
                _f64(ref.position),
                _f64(ref.velocity),
                _f64(u_d),
                self._p0,
                self.xhat,
                self.omega_hat,
                self.theta_hat,
                self.sigma_hat,
                self.u_ad,
                self.pred_err,
                u,
            )
            self._buffer.push(u)
            return u.copy()
        x = np.stack([pos, vel], axis=1)  # (3, 2)
        u_bl = (
            np.asarray(ref.acceleration, float)
            + self.kg * np.asarray(ref.position, float)
            + prm.kd * np.asarray(ref.velocity, float)
            + x @ self.km
        )

        if prm.adaptation == "projection":
            if not first:
                self._adapt_projection(x, u_d, h)
            eta = (
                np.sum(self.theta_hat * self._regressor_x(x), axis=1)
                + self.sigma_hat
                + (self.omega_hat - 1.0) * u_bl
            )
            w_eff = self.omega_hat
        else:
            if not first and self._x_prev is not None:
                # propagate the predictor over the last period with the input it had, then adapt
                self._predict_piecewise(self._x_prev, u_d, h)
                self._adapt_piecewise(x, h)
            eta = self.sigma_pw[:, 1]
            w_eff = np.full(3, prm.omega0)
        # eq. (37) exactly discretised: u_ad' = -k (w u_ad + eta), pole k w (eq. 36)
        target = -eta / w_eff
        pole = prm.k * w_eff if prm.bandwidth is None else np.full(3, prm.bandwidth)
        decay = np.exp(-pole * h)
        self.u_ad = clip_norm(decay * self.u_ad + (1.0 - decay) * target, prm.u_ad_max)
        u = clip_norm(u_bl + self.u_ad, prm.max_accel)
        self._x_prev = x
        self._buffer.push(u)
        return u

    def realised(self, accel: np.ndarray) -> None:
        """Told the acceleration the actuators produced over the last period (NED, from the
        allocator's nominal model); used by the next :meth:`accel` when ``predictor_input`` is
        ``"realised"``, ignored otherwise."""
        if self.params.predictor_input == "realised":
            self._realised = np.asarray(accel, float).copy()

    def applied(self, accel: np.ndarray) -> None:
        """Record what the allocator really commanded: that is what the plant gets tau later."""
        if self._ready:
            self._buffer.replace_last(np.asarray(accel, float))

    def diagnostics(self) -> dict[str, float]:
        """sigma_hat / theta_hat norms, omega_hat (mean, min), predictor error, |u_ad|."""
        if not self._ready:
            return {}
        if self.params.adaptation == "piecewise":
            sig = self.sigma_pw[:, 1]
        else:
            sig = self.sigma_hat
        return {
            "l1_sigma_hat_norm": float(np.linalg.norm(sig)),
            "l1_theta_hat_norm": float(np.linalg.norm(self.theta_hat)),
            "l1_omega_hat_mean": float(np.mean(self.omega_hat)),
            "l1_omega_hat_min": float(np.min(self.omega_hat)),
            "l1_pred_err_pos": float(np.linalg.norm(self.pred_err[:, 0])),
            "l1_pred_err_vel": float(np.linalg.norm(self.pred_err[:, 1])),
            "l1_u_ad_norm": float(np.linalg.norm(self.u_ad)),
        }

    # -- internals --------------------------------------------------------------------------
    def _regressor_x(self, x: np.ndarray) -> np.ndarray:
        if self.params.regressor == "velocity":
            return np.stack([np.zeros_like(x[:, 0]), x[:, 1]], axis=1)
        return np.stack([x[:, 0] - self._p0, x[:, 1]], axis=1)

    def _adapt_projection(self, x: np.ndarray, u_d: np.ndarray, h: float) -> None:
        """Predictor + eq. (29) over the last period, exactly, then projection of increments."""
        p = self.params
        # relative to the reset position p0 (A_m [p0, 0] = [0, -kp p0] cancels the kp p0 of the
        # known term kp p + kd v): same dynamics, better scaled expm(M h)
        shift = np.stack([self._p0, np.zeros(3)], axis=1)
        xm = x - shift  # the measured state, relative to p0
        # the regressor choice changes only what theta multiplies, never the measured state:
        # the predictor error x - xhat always compares positions too
        phi = np.column_stack([u_d, self._regressor_x(x), np.ones(3)])
        known = -(xm @ self.km)
        est0 = np.column_stack([self.omega_hat, self.theta_hat, self.sigma_hat])
        xhat_r, est = reduced_step(self.xhat - shift, est0, xm, phi, known, self.consts, h)
        # in place: the compiled tick updates the same arrays
        self.xhat[:] = xhat_r + shift
        w_old = (self.omega_hat - self._w_mid)[:, None]
        w_new = (est[:, 0] - self._w_mid)[:, None]
        self.omega_hat[:] = (
            self._w_mid + _projected_update(w_old, w_new, self._w_half, p.epsilon)[:, 0]
        )
        self.theta_hat[:] = _projected_update(self.theta_hat, est[:, 1:3], p.theta_bound, p.epsilon)
        self.sigma_hat[:] = _projected_update(
            self.sigma_hat[:, None], est[:, 3:4], p.sigma_bound, p.epsilon
        )[:, 0]
        self.pred_err[:] = x - self.xhat

    def _adapt_piecewise(self, x: np.ndarray, h: float) -> None:
        """Piecewise-constant law: sigma_hat = -Phi^-1 e^{A_s Ts} x_tilde (x_tilde = xhat - x)."""
        a = self.params.a_s
        e = np.exp(-a * h)
        phi = (1.0 - e) / a  # Phi = A_s^-1 (e^{A_s h} - I) for A_s = -a I
        x_tilde = self.xhat - x
        self.pred_err = -x_tilde
        self.sigma_pw = clamp_ball(-(e / phi) * x_tilde, self.params.sigma_bound)

    def _predict_piecewise(self, x: np.ndarray, u_d: np.ndarray, h: float) -> None:
        """Propagate ``xhat' = A x + B_m w0 u_d + sigma_hat + A_s (xhat - x)`` exactly over h."""
        a = self.params.a_s
        e = np.exp(-a * h)
        phi = (1.0 - e) / a
        c = np.stack([x[:, 1], self.params.omega0 * u_d], axis=1) + self.sigma_pw
        self.xhat = x + e * (self.xhat - x) + phi * c


if __name__ == "__main__":
    import time

    t0 = time.monotonic()
    law = L1Law()  # compiles the kernel into its on-disk cache (or loads it)
    print(
        f"zfleet: L1 kernel {'ready' if law._kernel is not None else 'not used (numpy path)'} "
        f"in {time.monotonic() - t0:.1f} s"
    )
    if law._kernel is not None and numba_installed():
        from zfleet.agents import l1_aot

        if law._kernel is jit_kernel():
            t0 = time.monotonic()
            try:  # what agents load instead: no numba import (l1_aot.py)
                path = l1_aot.build()
            except Exception as exc:  # no C compiler, say: agents load numba's cache instead
                print(f"zfleet: L1 kernel not built ahead of time ({exc}); agents use numba's")
            else:
                print(f"zfleet: L1 kernel built ahead of time in {time.monotonic() - t0:.1f} s")
                print(f"        {path}")
