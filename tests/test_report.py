"""Run report: figures and markdown from synthetic run folders (no middleware, no world server)."""

from __future__ import annotations

import json
import struct
from pathlib import Path

import numpy as np
import pytest

from zfleet.launch.report import compare, load_run, write_report

PNG_SIG = b"\x89PNG\r\n\x1a\n"


def _hull_distance(p: np.ndarray, poly: np.ndarray) -> float:
    """Horizontal distance from p to a convex CCW polygon (0 inside)."""
    n = len(poly)
    inside = True
    best = np.inf
    for i in range(n):
        a, b = poly[i], poly[(i + 1) % n]
        ab, ap = b - a, p - a
        if ab[0] * ap[1] - ab[1] * ap[0] < 0:
            inside = False
        s = np.clip(np.dot(ap, ab) / np.dot(ab, ab), 0.0, 1.0)
        best = min(best, float(np.linalg.norm(p - (a + s * ab))))
    return 0.0 if inside else best


def make_run(
    root: Path, task: str, *, complete: bool = True, seed: int = 0, gain: float = 1.0
) -> Path:
    """Write a plausible synthetic run folder (trajectories.npz, metrics.json, scenario.toml)."""
    rng = np.random.default_rng(seed)
    t = np.arange(0.0, 60.0 + 1e-9, 0.2)
    n_t = len(t)
    if task == "formation":
        leaders = [np.stack([0.8 * t, 10 * np.sin(t / 15), np.full(n_t, -10.0)], axis=1)]
        ang = np.deg2rad([90.0, 210.0, 330.0])
        offsets = np.stack([5 * np.cos(ang), 5 * np.sin(ang), np.full(3, 15.0)], axis=1)
        obstacles = np.array([[24.0, -10.0, 0.0, 3.0, 0.0], [40.0, 12.0, 5.0, 2.0, 1.0]])
        name = "formation-obstacles"
    else:
        c = np.stack([0.6 * t, 0.3 * t, np.zeros(n_t)], axis=1)
        sq = np.array([[10.0, 10.0], [-10.0, 10.0], [-10.0, -10.0], [10.0, -10.0]])
        leaders = [c + np.array([x, y, -12.0]) for x, y in sq]
        ang = np.deg2rad(90.0 + 72.0 * np.arange(5))
        offsets = np.stack([5 * np.cos(ang), 5 * np.sin(ang), np.full(5, 6.0)], axis=1)
        obstacles = np.array([[20.0, 25.0, 0.0, 3.0, 0.0], [10.0, -8.0, 5.0, 2.0, 1.0]])
        name = "containment-obstacles"
    n_l, n_f = len(leaders), len(offsets)
    pos = np.zeros((n_t, n_l + n_f, 3))
    desired = np.full_like(pos, np.nan)
    for i, lp in enumerate(leaders):
        pos[:, i] = lp
    centre = np.mean(leaders, axis=0)
    centre[:, 2] = 0.0
    decay = np.exp(-gain * t / 8.0)[:, None]
    for j, off in enumerate(offsets):
        d = centre + off
        e0 = rng.normal(0.0, 6.0, 3) * np.array([1.0, 1.0, 0.3])
        wobble = 0.3 * np.sin(t / 3 + j)[:, None] * np.array([1.0, -1.0, 0.2])
        desired[:, n_l + j] = d
        pos[:, n_l + j] = d + e0 * decay + wobble / gain
    vel = np.gradient(pos, t, axis=0)
    ids = [f"uav{i}" for i in range(n_l)] + [f"auv{j}" for j in range(n_f)]
    kinds = ["uav"] * n_l + ["auv"] * n_f
    roles = ["leader"] * n_l + ["follower"] * n_f

    hor = pos[:, n_l:, :2] - desired[:, n_l:, :2]
    form_err = np.sqrt(np.mean(np.sum(hor**2, axis=2), axis=1))
    cont_err = np.zeros(n_t)
    if task == "containment":
        for k in range(n_t):
            poly = pos[k, :n_l, :2]
            cont_err[k] = max(_hull_distance(pos[k, n_l + j, :2], poly) for j in range(n_f))
    diff = pos[:, :, None, :] - pos[:, None, :, :]
    dist = np.linalg.norm(diff, axis=3)
    dist[:, np.arange(n_l + n_f), np.arange(n_l + n_f)] = np.inf
    min_sep = dist.min(axis=(1, 2))
    clear = np.full((n_t, n_l + n_f), np.inf)
    for ox, oy, oz, r, shape in obstacles:
        if shape == 0:
            d = np.hypot(pos[..., 0] - ox, pos[..., 1] - oy) - r
        else:
            d = np.linalg.norm(pos - np.array([ox, oy, oz]), axis=2) - r
        clear = np.minimum(clear, d)
    min_clear = clear.min(axis=1)

    run = root / f"{name}-{seed}"
    run.mkdir(parents=True)
    np.savez_compressed(
        run / "trajectories.npz",
        t=t,
        ids=np.array(ids),
        kinds=np.array(kinds),
        roles=np.array(roles),
        task=np.array(task),
        position=pos,
        velocity=vel,
        euler=np.zeros_like(pos),
        desired=desired,
        formation_error=form_err,
        containment_error=cont_err,
        min_separation=min_sep,
        min_clearance=min_clear,
        obstacles=obstacles,
        axes=np.array([0, 1]),
    )
    settled = t[np.argmax(form_err < 0.5)] if (form_err < 0.5).any() else None
    metrics = {
        "scenario": name,
        "mode": "l1" if gain >= 1 else "baseline",
        "seed": seed,
        "complete": complete,
        "formation_rms_m": float(np.sqrt(np.mean(form_err[t > 20] ** 2))),
        "containment_error_max_m": float(cont_err.max()),
        "min_separation_m": float(min_sep.min()),
        "min_clearance_m": float(min_clear.min()),
        "settling_time_s": None if settled is None else float(settled),
        "collisions": 0,
        "ticks": n_t,
        "sim_time_s": float(t[-1]),
        "wall_time_s": 61.3,
        "realtime_factor": 0.98,
        "late_commands": 3,
        "decode_errors": 0,
        "per_agent": {
            aid: {
                "path_length_m": float(np.sum(np.linalg.norm(np.diff(pos[:, i], axis=0), axis=1))),
                "max_speed_mps": float(np.linalg.norm(vel[:, i], axis=1).max()),
                "late_commands": int(i == 1),
            }
            for i, aid in enumerate(ids)
        },
    }
    (run / "metrics.json").write_text(json.dumps(metrics, indent=2))
    (run / "scenario.toml").write_text(f'name = "{name}"\ntask = "{task}"\n')
    return run


def _check_png(path: Path) -> None:
    assert path.exists(), path
    data = path.read_bytes()
    assert data[:8] == PNG_SIG, f"{path} is not a PNG"
    assert data[12:16] == b"IHDR"
    width, height = struct.unpack(">II", data[16:24])
    assert 600 <= width <= 4000, (path, width)
    assert 400 <= height <= 3000, (path, height)
    assert len(data) > 10_000, (path, len(data))


@pytest.mark.parametrize("task", ["formation", "containment"])
def test_write_report(tmp_path: Path, task: str) -> None:
    run = make_run(tmp_path, task)
    md_path = write_report(run)
    assert md_path == run / "report.md"
    for name in ("traj2d.png", "traj3d.png", "errors.png"):
        _check_png(run / name)
    md = md_path.read_text()
    metrics = json.loads((run / "metrics.json").read_text())
    for key in metrics:
        assert key in md, f"metric {key!r} missing from report.md"
    for aid in metrics["per_agent"]:
        assert f"`{aid}`" in md
    for name in ("traj2d.png", "traj3d.png", "errors.png", "scenario.toml"):
        assert f"]({name})" in md
    assert "INCOMPLETE" not in md
    assert not list(run.glob(".*tmp")) and not list(run.glob(".*.png"))  # no temp files left


def test_incomplete_banner(tmp_path: Path) -> None:
    run = make_run(tmp_path, "formation", complete=False)
    md = write_report(run).read_text()
    assert "INCOMPLETE RUN" in md
    assert md.index("INCOMPLETE RUN") < md.index("## Metrics")


def test_report_without_trajectories(tmp_path: Path) -> None:
    run = make_run(tmp_path, "formation")
    (run / "trajectories.npz").unlink()
    md = write_report(run).read_text()
    assert "trajectories.npz" in md and "missing" in md
    assert "formation_rms_m" in md
    assert not (run / "traj2d.png").exists()


def test_bad_shape_names_field(tmp_path: Path) -> None:
    run = make_run(tmp_path, "formation")
    with np.load(run / "trajectories.npz") as npz:
        arrays = dict(npz)
    arrays["min_separation"] = arrays["min_separation"][:-5]
    np.savez(run / "trajectories.npz", **arrays)
    with pytest.raises(ValueError, match="min_separation"):
        load_run(run)


def test_missing_run_folder(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError):
        write_report(tmp_path / "nope")


def test_compare(tmp_path: Path) -> None:
    a = make_run(tmp_path, "containment", seed=1, gain=1.0)
    b = make_run(tmp_path, "containment", seed=2, gain=0.4)
    out = tmp_path / "cmp"
    md_path = compare(a, b, out, labels=("L1", "baseline"))
    assert md_path == out / "compare.md"
    for name in ("compare_errors.png", "compare_traj2d.png"):
        _check_png(out / name)
    md = md_path.read_text()
    assert "| metric | L1 | baseline | ratio baseline/L1 |" in md
    for key in json.loads((a / "metrics.json").read_text()):
        if key != "per_agent":
            assert f"`{key}`" in md
    assert "](compare_errors.png)" in md and "](compare_traj2d.png)" in md
