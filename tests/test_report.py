"""Run report: figures and markdown from synthetic run folders (no middleware, no world server)."""

from __future__ import annotations

import json
import struct
from pathlib import Path

import numpy as np
import pytest

from zfleet.launch.compare import compare
from zfleet.launch.report import fmt as _fmt
from zfleet.launch.report import write_report
from zfleet.launch.rundata import load_run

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
    root: Path,
    task: str,
    *,
    complete: bool = True,
    seed: int = 0,
    gain: float = 1.0,
    law: str = "l1/projection",
    obstacles_on: bool = True,
    faults: bool = False,
) -> Path:
    """Write a plausible synthetic run folder (trajectories.npz, diagnostics.npz, metrics.json,
    scenario.toml)."""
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
    if not obstacles_on:
        obstacles = np.zeros((0, 5))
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

    run = root / f"{name}-{seed}-{law.replace('/', '_')}"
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
        follower_error=np.linalg.norm(hor, axis=2),
        cruise_z=np.array([-12.0 if k == "uav" else 6.0 for k in kinds]),
    )
    n = n_l + n_f
    keys = ["l1_sigma_hat_norm", "l1_omega_hat_mean", "l1_u_ad_norm"]
    diag_t = np.arange(0.0, 60.0, 1.0)
    diag = np.stack(
        [
            np.outer(1 - np.exp(-diag_t / 5), np.ones(n)),
            np.full((len(diag_t), n), 0.97),
            np.full((len(diag_t), n), 0.5),
        ],
        axis=2,
    )
    u = np.full((n_t, n, 6), np.nan)
    u[:, :n_l, :4] = 200 + np.sin(t)[:, None, None]
    u[:, n_l:, :] = np.cos(t)[:, None, None]
    names = [["Ω1 [rad/s]", "Ω2 [rad/s]", "Ω3 [rad/s]", "Ω4 [rad/s]", "", ""]] * n_l + [
        ["X [N]", "Y [N]", "Z [N]", "K [N m]", "M [N m]", "N [N m]"]
    ] * n_f
    np.savez(
        run / "diagnostics.npz",
        input_t=t,
        inputs=u,
        input_names=np.array(names),
        diag_t=diag_t,
        diag_keys=np.array(keys),
        diag=diag if law.startswith("l1") else np.zeros((0, n, 0)),
        tracking_ms=np.full((60, n), 0.04 / gain),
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
        "ticks_per_s": 97.0,
        "dt": 0.2,
        "window_start_s": 10.0,
        "formation_rms_window_m": float(np.sqrt(np.mean(form_err[t >= 10] ** 2))),
        "settle_threshold_m": 0.5,
        "settled": settled is not None,
        "per_agent": {
            aid: {
                "path_length_m": float(np.sum(np.linalg.norm(np.diff(pos[:, i], axis=0), axis=1))),
                "max_speed_mps": float(np.linalg.norm(vel[:, i], axis=1).max()),
                "late_commands": int(i == 1),
                "kind": kinds[i],
                "role": roles[i],
                "law": law,
                "uncontrolled_ticks": 25 if faults and aid == "auv1" else 0,
                "counters": {"decode_errors": 0, "neighbour_timeouts": 2},
                "controller": {"l1_sigma_hat_norm": 0.5} if law.startswith("l1") else {},
            }
            for i, aid in enumerate(ids)
        },
    }
    if faults:
        metrics["faults"] = {
            "injected": [
                {
                    "kind": "drop",
                    "start": 20.0,
                    "duration": 5.0,
                    "rate": 0.3,
                    "links": ["uav*->auv*"],
                    "agents": [],
                },
                {"kind": "crash", "start": 30.0, "agents": ["auv1"]},
            ],
            "dropped_messages": 123,
            "held_commands": 0,
            "uncontrolled_ticks": 25,
            "process_faults": [{"kind": "crash", "target": "auv1", "t": 30.0}],
            "restarts": {"auv1": 1},
            "downtime_s": {"auv1": 5.0},
        }
    (run / "metrics.json").write_text(json.dumps(metrics, indent=2))
    (run / "scenario.toml").write_text(
        f'name = "{name}"\ntask = "{task}"\nseed = {seed}\n\n[controller]\n'
        f'law = "{law.split("/")[0]}"\npredictor_input = "delayed"\n'
    )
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


@pytest.mark.unit
@pytest.mark.parametrize("task", ["formation", "containment"])
def test_write_report(tmp_path: Path, task: str) -> None:
    run = make_run(tmp_path, task)
    md_path = write_report(run)
    assert md_path == run / "report.md"
    figs = ("traj2d.png", "traj3d.png", "errors.png", "agents.png", "inputs.png", "l1.png")
    for name in figs:
        _check_png(run / name)
    md = md_path.read_text()
    metrics = json.loads((run / "metrics.json").read_text())
    for key in metrics:
        if key not in ("per_agent", "scenario", "mode", "seed", "task", "complete"):
            assert f"`{key}`" in md, f"metric {key!r} missing from report.md"
    for aid in metrics["per_agent"]:
        assert f"`{aid}`" in md
    for name in (*figs, "scenario.toml"):
        assert f"]({name})" in md
    assert "INCOMPLETE" not in md
    assert not list(run.glob(".*tmp")) and not list(run.glob(".*.png"))  # no temp files left


def _header(md: str) -> dict[str, str]:
    lines = md.splitlines()
    i = next(j for j, line in enumerate(lines) if line.startswith("| scenario |"))
    keys = [c.strip() for c in lines[i].strip("|").split("|")]
    vals = [c.strip() for c in lines[i + 2].strip("|").split("|")]
    return dict(zip(keys, vals, strict=True))


@pytest.mark.unit
def test_header_names_scenario_law_predictor_seed_mode(tmp_path: Path) -> None:
    md = write_report(make_run(tmp_path, "containment", seed=3), figures=False).read_text()
    head = _header(md)
    assert head["scenario"].startswith("`containment-obstacles`")
    assert head["law"] == "`l1/projection`"
    assert head["predictor input"] == "`delayed`"  # from the resolved scenario.toml
    assert head["seed"] == "3" and head["mode"] == "l1" and head["task"] == "containment"
    md = write_report(make_run(tmp_path, "formation", law="baseline"), figures=False).read_text()
    head = _header(md)
    assert head["law"] == "`baseline`" and head["predictor input"] == "`n/a`"


@pytest.mark.unit
def test_mixed_laws_are_named_with_counts(tmp_path: Path) -> None:
    run_dir = make_run(tmp_path, "formation")
    m = json.loads((run_dir / "metrics.json").read_text())
    m["per_agent"]["uav0"]["law"] = "baseline"
    (run_dir / "metrics.json").write_text(json.dumps(m))
    run = load_run(run_dir)
    assert run.law == "l1/projection ×3, baseline ×1"
    assert run.predictor_inputs() == {"auv0": "delayed", "auv1": "delayed", "auv2": "delayed"}


@pytest.mark.unit
def test_settling_said_in_words(tmp_path: Path) -> None:
    md = write_report(make_run(tmp_path, "formation"), figures=False).read_text()
    m = json.loads((make_run(tmp_path, "formation", seed=5) / "metrics.json").read_text())
    assert "**Settled at t = " in md and "stayed at or below 0.5 m" in md
    assert m["settled"] is True
    run = make_run(tmp_path, "formation", seed=6, gain=0.05)
    mm = json.loads((run / "metrics.json").read_text())
    mm.update(settled=False, settling_time_s=None)
    (run / "metrics.json").write_text(json.dumps(mm))
    md = write_report(run, figures=False).read_text()
    assert "**Not settled**" in md and "did not stay at or below 0.5 m" in md


@pytest.mark.unit
def test_window_metrics_next_to_settling_ones(tmp_path: Path) -> None:
    md = write_report(make_run(tmp_path, "formation"), figures=False).read_text()
    row = next(line for line in md.splitlines() if "`formation_rms_window_m`" in line)
    assert "| fixed window t ≥ 10 s |" in md
    m = json.loads((next(tmp_path.iterdir()) / "metrics.json").read_text())
    cells = [c.strip() for c in row.strip("|").split("|")]
    assert cells[1] == _fmt(m["formation_rms_m"]) and cells[2] == _fmt(m["formation_rms_window_m"])


@pytest.mark.unit
def test_defects_of_issue_22_are_gone(tmp_path: Path) -> None:
    """Per-agent table without repeated kind/role, ticks_per_s in 1/s, faults in words."""
    md = write_report(make_run(tmp_path, "containment", faults=True), figures=False).read_text()
    table = next(line for line in md.splitlines() if line.startswith("| agent | vehicle |"))
    cols = [c.strip() for c in table.strip("|").split("|")]
    assert "kind" not in cols and "role" not in cols and "law" not in cols
    assert "| `auv1` | AUV follower, l1/projection |" in md
    assert "| `ticks_per_s` | 97 | 1/s |" in md
    assert "{'" not in md and "'kind'" not in md  # no Python dicts
    assert "- drop 30% uav*->auv*: t = 20 s to 25 s" in md
    # the crash lasts the world's 25 uncontrolled ticks of auv1 (x dt 0.2 s), then a restart
    assert "- crash auv1, restarted after 5.0 s: t = 30 s to 35 s" in md
    assert "- restart auv1: t = 35 s" in md
    assert "- downtime: auv1 5 s" in md


@pytest.mark.unit
def test_fault_events(tmp_path: Path) -> None:
    run = load_run(make_run(tmp_path, "formation", faults=True))
    ev = {e.kind: e for e in run.fault_events()}
    assert set(ev) == {"drop", "crash", "restart"}
    assert (ev["drop"].start, ev["drop"].end) == (20.0, 25.0)
    assert set(ev["drop"].targets) == set(run.ids)  # uav* and auv* ends
    assert (ev["crash"].start, ev["crash"].end, ev["crash"].targets) == (30.0, 35.0, ("auv1",))
    assert ev["restart"].start == 35.0
    assert load_run(make_run(tmp_path, "formation", seed=9)).fault_events() == []


@pytest.mark.unit
def test_panels_present_or_absent(tmp_path: Path) -> None:
    """No empty 'no obstacles' panel; no L1 figure for a baseline run; clearance panel with
    obstacles; L1 estimates for an L1 run."""
    from zfleet.launch import plots

    with_obs = load_run(make_run(tmp_path, "formation"))
    no_obs = load_run(make_run(tmp_path, "formation", obstacles_on=False, seed=1))
    assert [k for k, _ in plots.error_rows([with_obs])][-1] == "min_clearance"
    assert "min_clearance" not in [k for k, _ in plots.error_rows([no_obs])]
    run = make_run(tmp_path, "formation", obstacles_on=False, seed=2, law="baseline")
    md = write_report(run).read_text()
    assert "no obstacles" not in md and not (run / "l1.png").exists() and "l1.png" not in md
    assert (run / "inputs.png").exists() and (run / "agents.png").exists()
    est = plots.l1_estimates(with_obs)
    assert [k for k, _, _ in est] == ["l1_sigma_hat_norm", "l1_omega_hat_mean", "l1_u_ad_norm"]
    assert plots.l1_estimates(load_run(run)) == []
    assert [names for names, _ in plots.input_groups(with_obs)] == [
        ("Ω1 [rad/s]", "Ω2 [rad/s]", "Ω3 [rad/s]", "Ω4 [rad/s]"),
        ("X [N]", "Y [N]", "Z [N]", "K [N m]", "M [N m]", "N [N m]"),
    ]


@pytest.mark.unit
def test_stale_l1_figure_is_removed(tmp_path: Path) -> None:
    run = make_run(tmp_path, "formation", law="baseline")
    (run / "l1.png").write_bytes(b"old")
    write_report(run)
    assert not (run / "l1.png").exists()


@pytest.mark.unit
def test_incomplete_banner(tmp_path: Path) -> None:
    run = make_run(tmp_path, "formation", complete=False)
    md = write_report(run, figures=False).read_text()
    assert "INCOMPLETE RUN" in md
    assert md.index("INCOMPLETE RUN") < md.index("| scenario |")


@pytest.mark.unit
def test_report_without_trajectories(tmp_path: Path) -> None:
    run = make_run(tmp_path, "formation")
    (run / "trajectories.npz").unlink()
    md = write_report(run).read_text()
    assert "trajectories.npz" in md and "missing" in md
    assert "formation_rms_m" in md
    assert not (run / "traj2d.png").exists()


@pytest.mark.unit
def test_bad_shape_names_field(tmp_path: Path) -> None:
    run = make_run(tmp_path, "formation")
    with np.load(run / "trajectories.npz") as npz:
        arrays = dict(npz)
    arrays["min_separation"] = arrays["min_separation"][:-5]
    np.savez(run / "trajectories.npz", **arrays)
    with pytest.raises(ValueError, match="min_separation"):
        load_run(run)


@pytest.mark.unit
def test_bad_diagnostics_is_a_problem_not_a_crash(tmp_path: Path) -> None:
    run = make_run(tmp_path, "formation")
    np.savez(run / "diagnostics.npz", inputs=np.zeros((3, 2, 1)), input_t=np.zeros(3))
    md = write_report(run).read_text()
    assert "'inputs' has shape (3, 2, 1)" in md and not (run / "inputs.png").exists()


@pytest.mark.unit
def test_missing_run_folder(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError):
        write_report(tmp_path / "nope")


@pytest.mark.unit
def test_compare(tmp_path: Path) -> None:
    a = make_run(tmp_path, "containment", seed=1, gain=1.0, law="baseline")
    b = make_run(tmp_path, "containment", seed=2, gain=0.4)
    out = tmp_path / "cmp"
    md_path = compare(a, b, out)
    assert md_path == out / "compare.md"
    for name in ("compare_errors.png", "compare_traj2d.png", "compare_traj3d.png"):
        _check_png(out / name)
        assert f"]({name})" in md_path.read_text()
    md = md_path.read_text()
    # labelled by law and scenario; B ran L1, so the ratio is B / A = L1 / baseline, in words
    assert "## A: baseline, containment-obstacles" in md
    assert "## B: l1/projection (delayed), containment-obstacles" in md
    assert "| metric | A | B | ratio B ÷ A | unit |" in md
    assert "Ratio = **B ÷ A** (l1/projection ÷ baseline)" in md
    ma = json.loads((a / "metrics.json").read_text())
    mb = json.loads((b / "metrics.json").read_text())
    row = next(line for line in md.splitlines() if line.startswith("| `formation_rms_m` |"))
    assert row.split("|")[4].strip() == f"{mb['formation_rms_m'] / ma['formation_rms_m']:.3g}"
    for key in ma:
        if key != "per_agent":
            assert f"`{key}`" in md


@pytest.mark.unit
def test_compare_labels_and_panels(tmp_path: Path) -> None:
    from zfleet.launch import compare as cmp
    from zfleet.launch import plots

    a = make_run(tmp_path, "formation", seed=1)
    b = make_run(tmp_path, "formation", seed=2)
    ra, rb = load_run(a), load_run(b)
    assert cmp.default_labels(ra, rb) == (
        "l1/projection (delayed), formation-obstacles, seed 1",
        "l1/projection (delayed), formation-obstacles, seed 2",
    )
    assert cmp.ratio_order(ra, rb) == (0, 1)
    md = compare(a, b, tmp_path / "c", labels=("first", "second")).read_text()
    assert "# zfleet comparison: first vs second" in md and "ratio A ÷ B" in md
    # the errors L1 is for: tracking and altitude / depth, from diagnostics.npz / cruise_z
    tr = plots.tracking_series(ra)
    assert tr is not None and np.allclose(tr[1], 0.2)
    depth = plots.depth_rms_series(ra)
    assert set(depth) == {"uav", "auv"} and depth["uav"].shape == ra.t.shape


@pytest.mark.system
def test_report_of_a_real_short_run(tmp_path: Path) -> None:
    """A real lock-step run (router, world and agent processes) writes the run-folder contract
    of zfleet.world.rundir, and its report names the run and draws the L1 estimates."""
    from tests.conftest import assert_no_orphans, run_zfleet
    from zfleet.world import rundir

    out = tmp_path / "run"
    r = run_zfleet(
        [
            "run",
            "containment",
            "--duration",
            "2.5",
            "--controller",
            "l1",
            "--seed",
            "4",
            "--out",
            str(out),
            "--set",
            "metrics.window_start=1.5",
            "--set",
            "models.uav=point",
            "--set",
            "models.auv=point",
        ],
        timeout=300,
    )
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    assert_no_orphans(out)
    with np.load(out / rundir.TRAJECTORIES) as npz:
        assert set(npz.files) == set(rundir.TRAJECTORY_KEYS) == set(rundir.Traj)
        n_t = len(npz["t"])
    with np.load(out / rundir.DIAGNOSTICS) as npz:
        assert set(npz.files) == set(rundir.DIAGNOSTIC_KEYS)
        assert npz["inputs"].shape == (n_t - 1, 9, 3)  # every tick but the final state
        assert np.isfinite(npz["inputs"]).all()
        assert list(npz["input_names"][0]) == ["a_x [m/s²]", "a_y [m/s²]", "a_z [m/s²]"]
        assert "l1_sigma_hat_norm" in list(npz["diag_keys"]) and len(npz["diag_t"]) >= 2
        assert npz["tracking_ms"].shape[1] == 9
    m = json.loads((out / rundir.METRICS).read_text())
    # exactly the contract's fields (world/rundir.py): top level, faults, safety; per agent
    # the ones that apply to it
    assert set(m) == set(rundir.Metric), set(m) ^ set(rundir.Metric)
    assert set(m["faults"]) == set(rundir.FaultStat), set(m["faults"]) ^ set(rundir.FaultStat)
    assert set(m["safety"]) == set(rundir.SafetyStat)
    assert set(m["per_agent"]) == {f"uav{i}" for i in range(1, 5)} | {
        f"auv{i}" for i in range(1, 6)
    }
    rows = m["per_agent"].values()
    assert set().union(*rows) == set(rundir.AgentStat), set().union(*rows) ^ set(rundir.AgentStat)
    files = {p.name for p in out.iterdir()}
    assert {
        rundir.TRAJECTORIES,
        rundir.DIAGNOSTICS,
        rundir.METRICS,
        rundir.SCENARIO,
        rundir.REPORT,
        rundir.PIDS,
    } <= files
    assert not files & {rundir.PARTIAL, rundir.SAMPLES_SPOOL, rundir.INPUTS_SPOOL}
    assert m["window_start_s"] == 1.5
    for key in (
        "formation_rms_window_m",
        "containment_error_max_window_m",
        "z_rms_window_m",
        "tracking_rms_window_m",
    ):
        assert isinstance(m[key], float), (key, m[key])
    md = (out / rundir.REPORT).read_text()
    head = _header(md)
    assert head["law"] == "`l1/projection`" and head["predictor input"] == "`realised`"
    assert head["seed"] == "4" and head["mode"] == "lockstep"
    assert "| fixed window t ≥ 1.5 s |" in md
    for name in ("traj2d.png", "traj3d.png", "errors.png", "agents.png", "inputs.png", "l1.png"):
        _check_png(out / name)
        assert f"]({name})" in md
