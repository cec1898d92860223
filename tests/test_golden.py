"""Golden metrics: the six paper scenarios, lock-step, fixed seed, short, bit-identical.

Each run's metrics.json (without its wall-clock and network-timing fields) and a SHA-256 of
every recorded array must equal tests/golden/<scenario>.json exactly, so a refactor that changes
behaviour fails here. A change on purpose: rerun with ZFLEET_UPDATE_GOLDEN=1, which rewrites the
files, and commit them on their own with the reason. The numbers are this platform's (numpy /
numba builds): a different one may need its own regeneration.
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from .conftest import assert_no_orphans, run_zfleet

pytestmark = pytest.mark.system

GOLDEN = Path(__file__).parent / "golden"
UPDATE = os.environ.get("ZFLEET_UPDATE_GOLDEN") == "1"
PAPER_SCENARIOS = [
    "formation",
    "formation-disturbed",
    "formation-obstacles",
    "containment",
    "containment-disturbed",
    "containment-obstacles",
]
DURATION_S = 8.0  # the containment leaders start moving at 5 s
SEED = 1
# what the wall clock or the network's timing decides, not the simulation
VOLATILE = {"wall_time_s", "realtime_factor", "ticks_per_s", "counters"}
VOLATILE_ARRAYS = {"tracking_ms"}


def _strip(value: Any) -> Any:
    if isinstance(value, dict):
        return {k: _strip(v) for k, v in value.items() if k not in VOLATILE}
    return value


def _digest(path: Path) -> dict[str, str]:
    """SHA-256 of each array's dtype, shape and bytes."""
    out = {}
    with np.load(path) as z:
        for name in sorted(z.files):
            if name in VOLATILE_ARRAYS:
                continue
            a = np.ascontiguousarray(z[name])
            h = hashlib.sha256(f"{a.dtype.str}{a.shape}".encode())
            h.update(a.tobytes())
            out[name] = h.hexdigest()
    return out


def record(run_dir: Path) -> dict[str, Any]:
    """The golden record of one run folder."""
    metrics = json.loads((run_dir / "metrics.json").read_text())
    return {
        "metrics": _strip(metrics),
        "arrays": {f: _digest(run_dir / f) for f in ("trajectories.npz", "diagnostics.npz")},
    }


def _diff(want: Any, got: Any, path: str = "") -> list[str]:
    if isinstance(want, dict) and isinstance(got, dict):
        return [
            d
            for k in sorted(set(want) | set(got))
            for d in _diff(want.get(k, "<absent>"), got.get(k, "<absent>"), f"{path}.{k}")
        ]
    same = json.dumps(want) == json.dumps(got)  # (NaN equals itself here; 0.1 is its repr)
    return [] if same else [f"{path.lstrip('.')}: golden {want!r}, now {got!r}"]


@pytest.mark.parametrize("name", PAPER_SCENARIOS)
def test_paper_scenario_matches_golden(name: str, tmp_path: Path) -> None:
    out = tmp_path / "run"
    r = run_zfleet(
        [
            "run",
            name,
            "--duration",
            str(DURATION_S),
            "--seed",
            str(SEED),
            "--mode",
            "lockstep",
            "--out",
            str(out),
            "--no-report",
        ],
        timeout=240,
    )
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    assert_no_orphans(out)
    got = record(out)
    m = got["metrics"]
    assert m["complete"] and m["ticks"] == round(DURATION_S / m["dt"]), m
    path = GOLDEN / f"{name}.json"
    if UPDATE:
        GOLDEN.mkdir(exist_ok=True)
        path.write_text(json.dumps(got, indent=1, sort_keys=True) + "\n")
    assert path.is_file(), f"{path}: no golden record; run with ZFLEET_UPDATE_GOLDEN=1"
    want = json.loads(path.read_text())
    diffs = _diff(want, got)
    assert not diffs, f"{name} differs from {path}:\n" + "\n".join(diffs[:40])
