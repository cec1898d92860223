"""The world's recording: spooled to disk in chunks (flat memory), the same arrays as kept in
memory, output errors as one line and a PARTIAL marker, run folders that stay inside runs/."""

from __future__ import annotations

import gc
import os
from pathlib import Path

import msgspec
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from zfleet.launch.launcher import default_out_dir
from zfleet.launch.scenario import load, world_spec
from zfleet.world import metrics as m
from zfleet.world import recorder as rec_mod
from zfleet.world import rundir
from zfleet.world.outputs import PARTIAL_NAME, mark_partial, output_error
from zfleet.world.recorder import Recorder
from zfleet.world.spec import WorldSpec, WorldVehicle

pytestmark = pytest.mark.unit


def _spec(n_followers: int = 2) -> WorldSpec:
    vs = [WorldVehicle(id="uav1", kind="uav", role="leader", start=(0.0, 0.0, -10.0))]
    vs += [
        WorldVehicle(
            id=f"auv{i}",
            kind="auv",
            role="follower",
            start=(float(i), 0.0, 5.0),
            leaders=("uav1",),
            offset=(float(i), 1.0, 15.0),
            cruise_z=5.0,
        )
        for i in range(1, n_followers + 1)
    ]
    return WorldSpec(name="rec", task="formation", vehicles=tuple(vs), duration=1.0)


def _fill(rec: Recorder, samples: np.ndarray) -> None:
    """Each sample's position, velocity, euler; its inputs: the first two velocity rows."""
    rec.input_names = [("ax", "ay", "az")] * rec.n
    for i, s in enumerate(samples):
        rec.record(0.01 * i, s[0], s[1], s[2])
        rec.record_inputs(0.01 * i, list(s[1]))


def _rss_kb() -> int:
    with open("/proc/self/status") as f:
        return next(int(line.split()[1]) for line in f if line.startswith("VmRSS:"))


@settings(
    max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(
    n=st.integers(0, 3 * rec_mod.CHUNK_ROWS + 7),
    followers=st.integers(1, 4),
    seed=st.integers(0, 2**31),
)
def test_spooled_recording_equals_the_in_memory_one(tmp_path_factory, n, followers, seed):
    """Across chunk boundaries (0, a partial chunk, several), every array of a spooled
    recording is the in-memory one, and the spool file is gone after the write."""
    spec = _spec(followers)
    rng = np.random.default_rng(seed)
    samples = rng.normal(size=(n, 3, followers + 1, 3)) * 10
    out = tmp_path_factory.mktemp("spool")
    mem, disk = Recorder(spec, np.zeros((0, 5))), Recorder(spec, np.zeros((0, 5)), spool_dir=out)
    disk.open()
    _fill(mem, samples)
    _fill(disk, samples)
    a, b = mem.arrays(), disk.arrays()
    assert a.keys() == b.keys() == set(rundir.Traj)
    for k in a:
        assert np.array_equal(a[k], b[k], equal_nan=a[k].dtype.kind == "f"), k
    assert a["position"].shape == (n, followers + 1, 3)
    assert np.array_equal(a["position"], samples[:, 0]) and np.array_equal(
        a["euler"], samples[:, 2]
    )
    da, db = mem.diagnostic_arrays({}), disk.diagnostic_arrays({})
    assert da.keys() == set(rundir.Diag)
    for k in da:
        assert np.array_equal(da[k], db[k], equal_nan=da[k].dtype.kind == "f"), k
    assert np.array_equal(da["inputs"], samples[:, 1]) and len(da["input_t"]) == n
    if n:
        ia, ib = mem.instant(), disk.instant()
        assert ia.keys() == ib.keys()
        assert all(np.array_equal(ia[k], ib[k], equal_nan=True) for k in ia)
        # the live sample is the last recorded one's metrics, to the bit
        f, c, sep, clear, _, _ = mem._metrics(samples[-1, 0])
        assert ia["formation_error_m"] == m.rms(f) and ia["min_separation_m"] == sep
        assert np.array_equal(ia["containment_error_m"], c, equal_nan=True)
        assert ia["min_clearance_m"] == float(clear.min(initial=np.inf))
    written = disk.write(out, {})
    # the recorder's share of metrics.json: contract fields only (the world adds the rest)
    assert set(written) <= set(rundir.Metric) and written.keys() >= {
        rundir.Metric.formation_rms_m,
        rundir.Metric.tracking_rms_window_m,
    }
    assert all(set(row) <= set(rundir.AgentStat) for row in written["per_agent"].values())
    assert not (out / rec_mod.SPOOL_NAME).exists() and (out / "metrics.json").is_file()
    assert not (out / rec_mod.INPUTS_SPOOL_NAME).exists()


def test_recording_memory_is_flat(tmp_path):
    """2e5 samples (and inputs) of 5 vehicles: the process grows by less than 2 MB (lists of
    per-tick arrays, as before, grew ~0.9 KB per sample: 180 MB)."""
    rec = Recorder(_spec(4), np.zeros((0, 5)), spool_dir=tmp_path)
    rec.open()
    pos = np.ones((5, 3))
    rec.input_names = [("ax", "ay", "az")] * 5
    inputs = list(pos)
    for i in range(20_000):  # warm-up: first chunks, allocator pools
        rec.record(i * 0.01, pos, pos, pos)
        rec.record_inputs(i * 0.01, inputs)
    gc.collect()
    before = _rss_kb()
    for i in range(200_000):
        rec.record(i * 0.01, pos, pos, pos)
        rec.record_inputs(i * 0.01, inputs)
    gc.collect()
    grown = _rss_kb() - before
    assert grown < 2048, f"RSS grew {grown} KB over 2e5 samples"
    assert os.path.getsize(tmp_path / rec_mod.SPOOL_NAME) >= 200_000 * rec.width * 8
    rec.close()


def test_a_full_spool_raises_oserror_and_partial_marks_the_folder(tmp_path, monkeypatch):
    """What the world's run loop turns into one line and a PARTIAL file."""
    rec = Recorder(_spec(1), np.zeros((0, 5)), spool_dir=tmp_path)
    rec.open()

    class Full:
        def write(self, _data: bytes) -> int:
            raise OSError(28, "No space left on device", str(tmp_path / rec_mod.SPOOL_NAME))

        def flush(self) -> None: ...

        def close(self) -> None: ...

    rec._samples_spool._file.close()
    monkeypatch.setattr(rec._samples_spool, "_file", Full())
    pos = np.zeros((2, 3))
    with pytest.raises(OSError) as info:
        for i in range(rec_mod.CHUNK_ROWS + 1):
            rec.record(i * 0.01, pos, pos, pos)
    err = output_error(tmp_path, info.value)
    assert str(err) == f"cannot write {tmp_path / rec_mod.SPOOL_NAME}: No space left on device"
    assert mark_partial(tmp_path, f"world: {err}")
    assert (tmp_path / PARTIAL_NAME).read_text().startswith("world: cannot write")


@settings(max_examples=200, deadline=None)
@given(name=st.text(min_size=1, max_size=80))
def test_default_run_folder_never_leaves_runs(name):
    """Any scenario name (``../../x``, ``/etc/passwd``, dots, separators, unicode) gives one
    folder directly under the root."""
    sc = msgspec.structs.replace(load("formation"), name=name)
    root = Path("/nonexistent-root/runs")
    out = default_out_dir(sc, root)
    assert out.parent == root and out.name not in ("", ".", "..")
    assert "/" not in out.name and not out.name.startswith(".")
    assert out.resolve().parent == root.resolve()


def test_world_spec_still_compiles():  # the recorder's spec comes from the scenario
    spec = world_spec(load("formation"))
    assert Recorder(spec, np.zeros((0, 5))).width == 1 + 9 * len(spec.vehicles)
