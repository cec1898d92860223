"""Whether the compiled (numba) physics kernels of :mod:`zfleet.world.kernels` are used.

The kernels are an optional fast path: every model keeps its numpy ``derivative_numpy`` as the
reference, and falls back to it when numba is not importable or when ``ZFLEET_NO_JIT=1``.
numba is imported lazily, on the first compiled call, so processes that never integrate
(agents, the CLI) do not pay for it. The switch and the on-disk cache of compiled code are
:mod:`zfleet.middleware.models.jit`'s (shared with the agents' L1 step).
"""

from __future__ import annotations

import logging
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np

from zfleet.middleware.models.jit import ensure_cache_dir, jit_requested, numba_installed

log = logging.getLogger("zfleet.world")

_kernels: ModuleType | None = None
_failed = False


def jit_available() -> bool:
    """numba is installed, not disabled by ``ZFLEET_NO_JIT`` and did not fail to load."""
    return jit_requested() and not _failed and numba_installed()


def kernels() -> ModuleType | None:
    """The compiled kernels module, or None (numpy path) when the JIT is not available."""
    global _kernels, _failed
    if _kernels is not None:
        return _kernels
    if not jit_available():
        return None
    try:
        ensure_cache_dir(Path(__file__).resolve().parent)
        from zfleet.world import kernels as k
    except Exception as exc:  # a broken numba install must not stop the world
        _failed = True
        log.warning("numba kernels unavailable (%s); using the numpy physics", exc)
        return None
    _kernels = k
    return k


def resolve(jit: bool | None) -> bool:
    """A model's ``jit`` argument: None = use the kernels when available; True = require them."""
    if jit is None:
        return jit_available()
    if jit and not jit_available():
        raise RuntimeError(
            "numba kernels requested (jit=True) but not available "
            "(numba not installed, or ZFLEET_NO_JIT=1)"
        )
    return bool(jit)


def rows(a: np.ndarray, n: int, k: int) -> np.ndarray:
    """``a`` as a C-contiguous float64 (n, k) array (broadcast if needed) for the kernels."""
    if (
        type(a) is np.ndarray
        and a.dtype == np.float64
        and a.shape == (n, k)
        and a.flags.c_contiguous
    ):  # the usual case, per kernel call: nothing to convert
        return a
    a = np.asarray(a, np.float64)
    if a.shape != (n, k):
        a = np.broadcast_to(a, (n, k))
    return np.ascontiguousarray(a)


class KernelDispatch:
    """The compiled-or-numpy dispatch shared by the vehicle models.

    A model sets ``KERNEL`` (the prefix of its ``<prefix>_derivative`` / ``<prefix>_integrate``
    kernels), ``jit``, and implements ``_kernel_args`` (the kernels' arguments, or None when the
    kernels are not used) and ``derivative_numpy`` (the reference).
    """

    KERNEL = ""
    jit = False

    def _kernel_args(self, x: np.ndarray, u: np.ndarray, env: Any) -> tuple | None:
        raise NotImplementedError

    def derivative_numpy(self, x: np.ndarray, u: np.ndarray, env: Any) -> np.ndarray:
        raise NotImplementedError

    def derivative(self, x: np.ndarray, u: np.ndarray, env: Any) -> np.ndarray:
        """dx/dt: the compiled kernel when ``jit``, else :meth:`derivative_numpy`."""
        ka = self._kernel_args(x, u, env)
        if ka is None:
            return self.derivative_numpy(x, u, env)
        return getattr(ka[0], f"{self.KERNEL}_derivative")(*ka[1])

    def integrate_steps(
        self, x: np.ndarray, u: np.ndarray, env: object, steps: int, h: float
    ) -> np.ndarray | None:
        """``steps`` RK4 steps of ``h`` in one compiled call, or None without the kernels."""
        ka = self._kernel_args(x, u, env)
        if ka is None:
            return None
        return getattr(ka[0], f"{self.KERNEL}_integrate")(*ka[1], int(steps), float(h))


def warm_cache() -> bool:
    """Compile (or load) every kernel once, so the first world of a fresh install does not pay
    the compile time inside a run; True if the kernels are in use (``make`` calls this)."""
    from zfleet.world.mares import Mares
    from zfleet.world.model import Environment, integrate
    from zfleet.world.quadrotor import Quadrotor

    if kernels() is None:
        return False
    for model in (Quadrotor(), Mares()):
        x = model.initial_state(np.zeros((1, 3)), np.zeros((1, 3)))
        integrate(model, x, model.hover_input(1), Environment(1), 0.01, 0.002)
    return True


if __name__ == "__main__":
    import time

    t0 = time.monotonic()
    used = warm_cache()
    print(
        f"zfleet: physics kernels {'ready' if used else 'not used (numpy path)'} "
        f"in {time.monotonic() - t0:.1f} s"
    )
