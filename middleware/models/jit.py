"""Whether numba-compiled fast paths may be used, and where their compiled code is cached.

Shared by the world's physics kernels (:mod:`zfleet.world.fast`) and the agents' L1 step
(:mod:`zfleet.agents.l1`), which may not import each other. Every compiled path keeps a numpy
reference and falls back to it when numba is not importable or when ``ZFLEET_NO_JIT=1``.
Compiled code is cached on disk (``cache=True``): next to the source when that is writable, else
under ``NUMBA_CACHE_DIR`` (set here to a per-user temporary folder when the user did not choose
one and the source folder is read-only). numba reads ``NUMBA_CACHE_DIR`` when it is imported, so
:func:`ensure_cache_dir` runs before the first import of a kernels module.
"""

from __future__ import annotations

import importlib.util
import os
from pathlib import Path


def jit_requested() -> bool:
    """False when the environment forces the numpy path (``ZFLEET_NO_JIT`` = 1/true/yes)."""
    return os.environ.get("ZFLEET_NO_JIT", "").strip().lower() not in ("1", "true", "yes")


def numba_installed() -> bool:
    """numba can be imported (without importing it: that costs ~0.4 s)."""
    return importlib.util.find_spec("numba") is not None


def ensure_cache_dir(source_dir: Path) -> None:
    """Point numba's cache at a writable folder if ``source_dir/__pycache__`` is not."""
    if os.environ.get("NUMBA_CACHE_DIR"):
        return
    cache = source_dir / "__pycache__"
    try:
        cache.mkdir(exist_ok=True)
        writable = os.access(cache, os.W_OK)
    except OSError:
        writable = False
    if not writable:
        import tempfile  # only here: ~5 ms of every process's start-up otherwise

        fallback = Path(tempfile.gettempdir()) / f"zfleet-numba-{os.getuid()}"
        fallback.mkdir(parents=True, exist_ok=True)
        os.environ["NUMBA_CACHE_DIR"] = str(fallback)
