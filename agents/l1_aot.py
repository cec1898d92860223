"""The L1 tick (:func:`zfleet.agents.l1_kernel.projection_tick`) compiled ahead of time into an
extension module, so that an L1 agent runs the compiled tick without importing numba.

Loading numba's cached kernel costs an agent process ~0.6 s of CPU at start (numba's import
~0.2 s; its first call refreshes the CPU target's registries, which import numba's numpy
support and, through its BLAS check, scipy.linalg) and ~0.25 s more at exit (measured: bench
``l1_rtf --split``, docs/BENCHMARKS.md part 9): ~7 s of CPU per 9-agent run. The extension
module is the same function through the same numba pipeline (``numba.pycc``), built once by
``python -m zfleet.agents.l1`` (the install step); it imports in milliseconds and needs only
numpy. tests/test_l1_fast.py checks it bit for bit against the JIT kernel.

The module's name carries a digest of what its code depends on (this file's signature, the
kernel's source and the constants it takes from l1.py), so an edited kernel is never run from
a stale build: :func:`load` finds nothing and :func:`zfleet.agents.l1.kernel` uses the JIT.
"""

from __future__ import annotations

import hashlib
import importlib.machinery
import importlib.util
import os
import tempfile
import warnings
from pathlib import Path
from types import ModuleType

_HERE = Path(__file__).resolve().parent
_A1, _A2 = "f8[::1]", "f8[:, ::1]"
# projection_tick(c, h, first, pos, vel, ref_a, ref_p, ref_v, u_d, p0, xhat, omega, theta,
# sigma, u_ad, pred_err, u): the types L1Law.accel passes (C-contiguous float64 arrays)
SIGNATURE = (
    f"void({_A1}, f8, b1, {_A1}, {_A1}, {_A1}, {_A1}, {_A1}, {_A1}, {_A1}, "
    f"{_A2}, {_A1}, {_A2}, {_A1}, {_A1}, {_A2}, {_A1})"
)


def module_name() -> str:
    """``l1_aot_<digest>``: the digest of the signature, the kernel's source and the l1.py
    constants compiled into it."""
    from zfleet.agents import l1

    consts = {k: getattr(l1, k) for k in dir(l1) if k.startswith("C_")}
    consts.update(_PADE6=l1._PADE6, POW2_MAX_EXP=l1.POW2_MAX_EXP)
    h = hashlib.sha256(SIGNATURE.encode())
    h.update((_HERE / "l1_kernel.py").read_bytes())
    h.update(repr(sorted(consts.items())).encode())
    return f"l1_aot_{h.hexdigest()[:16]}"


def build_dir() -> Path:
    """Where the extension is kept: ``NUMBA_CACHE_DIR`` when set (or set by
    :func:`~zfleet.middleware.models.jit.ensure_cache_dir`: the source folder is read-only),
    else the source folder's ``__pycache__``."""
    from zfleet.middleware.models.jit import ensure_cache_dir

    ensure_cache_dir(_HERE)
    env = os.environ.get("NUMBA_CACHE_DIR")
    return Path(env) if env else _HERE / "__pycache__"


def _path(name: str) -> Path:
    return build_dir() / (name + importlib.machinery.EXTENSION_SUFFIXES[0])


def load() -> ModuleType | None:
    """The built extension module, or None when it is not built (or was built from another
    kernel). Never imports numba."""
    name = module_name()
    path = _path(name)
    if not path.exists():
        return None
    spec = importlib.util.spec_from_file_location(name, path)
    if spec is None or spec.loader is None:
        return None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def build() -> Path:
    """Compile the extension (~10 s of CPU, needs numba and a C compiler) and put it in
    :func:`build_dir` atomically (agents starting meanwhile see the old file or the new)."""
    from numba.core.errors import NumbaPendingDeprecationWarning
    from numba.pycc import CC

    from zfleet.agents import l1_kernel

    name = module_name()
    dest = _path(name)
    dest.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="zfleet-l1aot-", dir=dest.parent) as tmp:
        with warnings.catch_warnings():
            # numba.pycc is deprecated without a replacement yet; it is what we need here
            warnings.simplefilter("ignore", NumbaPendingDeprecationWarning)
            cc = CC(name)  # type: ignore[no-untyped-call]
            cc.output_dir = tmp
            cc.verbose = False
            export = cc.export("projection_tick", SIGNATURE)  # type: ignore[no-untyped-call]
            export(l1_kernel.projection_tick.py_func)
            cc.compile()
        os.replace(next(Path(tmp).glob(name + "*")), dest)  # tmp is on dest's file system
    return dest
