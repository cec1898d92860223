"""Compare two runs (for instance L1 against the baseline law): ``compare.md`` and figures.

- ``compare_errors.png``  the task's error, the tracking error (distance of each agent to its
  own desired point, RMS per second), the altitude / depth error (RMS over vehicles), minimum
  separation and (with obstacles) clearance of both runs on shared time axes, faults shaded;
- ``compare_traj2d.png``  map views side by side at the same scale;
- ``compare_traj3d.png``  both runs' 3D trajectories overlaid (run A solid, run B dashed).

Runs are labelled by law (and L1 predictor input) and scenario, unless ``labels`` are given.
The ratio column is L1 ÷ the other law when exactly one run ran L1 (as docs/EXPERIMENTS.md),
else A ÷ B; compare.md says which in words.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.figure import Figure
from matplotlib.lines import Line2D

from zfleet.world.outputs import write_text
from zfleet.world.rundir import FaultStat, Metric

from .plots_maps import draw_traj2d, draw_traj3d
from .plots_series import depth_rms_series, draw_errors, error_rows, tracking_series
from .plots_style import (
    RUN_COLORS,
    RUN_STYLES,
    decimate,
    save_figure,
    shade_runs_faults,
    vehicle_style,
)
from .report import banner, fault_lines, fmt, header_table, metrics_rows, settling_lines, unit
from .rundata import RunData, load_run

__all__ = ["compare", "default_labels", "ratio_order"]

NO_RATIO = frozenset(
    {Metric.seed, Metric.complete, Metric.dt, Metric.window_start_s, Metric.settle_threshold_m}
)


def default_labels(a: RunData, b: RunData) -> tuple[str, str]:
    """Law (predictor input) and scenario of each run; made distinct by seed, then folder."""
    la, lb = a.label, b.label
    if la == lb:
        sa, sb = a.metrics.get(Metric.seed), b.metrics.get(Metric.seed)
        if sa != sb:
            return f"{la}, seed {sa}", f"{lb}, seed {sb}"
        return f"{la} [{a.run_dir.name}]", f"{lb} [{b.run_dir.name}]"
    return la, lb


def ratio_order(a: RunData, b: RunData) -> tuple[int, int]:
    """(numerator, denominator) run index of the ratio column: L1 over the other law when
    exactly one run ran L1, else A over B."""
    if a.is_l1 != b.is_l1:
        return (0, 1) if a.is_l1 else (1, 0)
    return 0, 1


def _ratio(num: Any, den: Any) -> str:
    ok = all(isinstance(v, int | float) and not isinstance(v, bool) for v in (num, den))
    if not ok:
        return "—"
    num, den = float(num), float(den)
    if not (math.isfinite(num) and math.isfinite(den)):
        return "—"
    if den == 0:
        return "1" if num == 0 else "—"
    return f"{num / den:.3g}"


def _draw_compare_errors(runs: list[RunData], labels: list[str], path: Path) -> Path:
    rows = error_rows(runs)
    key_rows = [
        rows[0],
        ("tracking", "tracking error [m]\n(RMS over agents, per second)"),
        ("vertical", "altitude / depth error [m]\n(RMS of z − z_ref)"),
        *rows[1:],
    ]
    fig = Figure(figsize=(9.5, 2.2 * len(key_rows) + 0.8))
    axs = list(np.atleast_1d(fig.subplots(len(key_rows), 1, sharex=True)))
    draw_errors([axs[0], *axs[3:]], runs, labels)
    for j, (run, lab) in enumerate(zip(runs, labels, strict=True)):
        c, ls = RUN_COLORS[j], RUN_STYLES[j]
        tr = tracking_series(run)
        if tr is not None:
            axs[1].step(tr[0], tr[1], where="mid", color=c, ls=ls, lw=1.4, label=lab)
        assert run.t is not None
        dec = decimate(len(run.t))
        for kind, series in depth_rms_series(run).items():
            axs[2].plot(
                run.t[dec],
                series[dec],
                color=c,
                lw=1.4 if kind == "auv" else 1.0,
                ls=ls if kind == "auv" else ":",
                label=f"{lab}: {kind.upper()}",
            )
    for ax, (_k, yl) in zip(axs[1:3], key_rows[1:3], strict=True):
        shade_runs_faults(ax, runs)
        ax.set_ylabel(yl, fontsize=9)
        ax.grid(True, alpha=0.3)
        ax.set_ylim(bottom=0.0)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=7, loc="upper right")
        else:
            ax.text(
                0.5,
                0.5,
                "not recorded (no diagnostics.npz / cruise_z)",
                transform=ax.transAxes,
                ha="center",
                va="center",
                color="0.4",
            )
    same = all(r.fault_events() == runs[0].fault_events() for r in runs)
    fig.suptitle(
        f"{labels[0]}\nvs {labels[1]}: errors and safety margins"
        + (
            ""
            if same
            else f"\n(faults: {labels[0]} shaded, {labels[1]} dashed lines where its times differ)"
        ),
        fontsize=10,
    )
    fig.align_ylabels(axs)
    return save_figure(fig, path)


def _draw_compare_traj2d(a: RunData, b: RunData, la: str, lb: str, path: Path) -> Path:
    fig = Figure(figsize=(15.0, 6.5))
    ax1, ax2 = fig.subplots(1, 2)
    draw_traj2d(ax1, a, legend=False, title=f"{la}: {a.name}")
    draw_traj2d(ax2, b, legend=True, title=f"{lb}: {b.name}")
    for ax in (ax1, ax2):  # same scale on both panels
        ax.apply_aspect()
    xs = [*ax1.get_xlim(), *ax2.get_xlim()]
    ys = [*ax1.get_ylim(), *ax2.get_ylim()]
    for ax in (ax1, ax2):
        ax.set_xlim(min(xs), max(xs))
        ax.set_ylim(min(ys), max(ys))
        ax.set_aspect("equal", adjustable="box")
    return save_figure(fig, path)


def _draw_compare_traj3d(runs: list[RunData], labels: list[str], path: Path) -> Path:
    fig = Figure(figsize=(10.5, 7.5))
    ax = fig.add_subplot(projection="3d")
    draw_traj3d(ax, runs[0])  # the scene (surface, obstacles, hull) of run A
    handles: list[Any] = []
    for j, run in enumerate(runs[1:], start=1):
        assert run.position is not None and run.t is not None
        north_i, east_i = run.axes
        vert_i = 3 - north_i - east_i
        dec = decimate(len(run.t))
        for i, st in enumerate(vehicle_style(run)):
            p = run.position[dec, i]
            ax.plot(
                p[:, east_i],
                p[:, north_i],
                -p[:, vert_i],
                color=st["color"],
                lw=st["lw"],
                ls=RUN_STYLES[j],
                alpha=0.9,
            )
        # widen the scene of run A to hold this run too
        fin = run.position[np.all(np.isfinite(run.position), axis=-1)]
        if len(fin):
            lims = [ax.get_xlim(), ax.get_ylim(), ax.get_zlim()]
            cols = [fin[:, east_i], fin[:, north_i], -fin[:, vert_i]]
            new = [
                (min(lo, float(c.min())), max(hi, float(c.max())))
                for (lo, hi), c in zip(lims, cols, strict=True)
            ]
            ax.set_xlim(*new[0])
            ax.set_ylim(*new[1])
            ax.set_zlim(*new[2])
            span = max(new[0][1] - new[0][0], new[1][1] - new[1][0])
            ax.set_box_aspect(
                (
                    new[0][1] - new[0][0],
                    new[1][1] - new[1][0],
                    max(new[2][1] - new[2][0], 0.3 * span),
                )
            )
    for j, lab in enumerate(labels):
        handles.append(Line2D([], [], color="0.2", ls=RUN_STYLES[j], label=lab))
    vehicles = [
        Line2D([], [], color=st["color"], label=st["label"]) for st in vehicle_style(runs[0])
    ]
    fig.legend(handles=handles + vehicles, loc="center left", bbox_to_anchor=(0.8, 0.5), fontsize=8)
    fig.subplots_adjust(left=0.0, right=0.84, bottom=0.02, top=0.95)
    ax.set_title(
        f"{labels[0]} (solid)\nvs {labels[1]} (dashed)\n3D trajectories "
        "(vertical axis not to scale)",
        fontsize=9,
    )
    return save_figure(fig, path)


def compare(run_a: Path, run_b: Path, out_dir: Path, labels: Any = None) -> Path:
    """Compare two runs; write ``compare.md`` and the figures into ``out_dir``.

    ``labels`` names the runs (default :func:`default_labels`). The table lists every metric
    of either run and the ratio of :func:`ratio_order`. Returns the path of ``compare.md``.
    """
    a, b = load_run(Path(run_a)), load_run(Path(run_b))
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    labels = list(labels) if labels is not None else list(default_labels(a, b))
    if len(labels) != 2:
        raise ValueError(f"labels must name exactly two runs, got {labels}")
    la, lb = str(labels[0]), str(labels[1])

    figures: list[tuple[str, str]] = []
    if a.has_trajectories and b.has_trajectories:
        _draw_compare_errors([a, b], [la, lb], out_dir / "compare_errors.png")
        figures.append(("compare_errors.png", "Errors over time, both runs"))
        _draw_compare_traj2d(a, b, la, lb, out_dir / "compare_traj2d.png")
        figures.append(("compare_traj2d.png", "Horizontal trajectories side by side"))
        _draw_compare_traj3d([a, b], [la, lb], out_dir / "compare_traj3d.png")
        figures.append(("compare_traj3d.png", "3D trajectories overlaid"))

    num, den = ratio_order(a, b)
    runs = (a, b)
    ln, ld = "AB"[num], "AB"[den]
    laws = f"{runs[num].law} ÷ {runs[den].law}" if runs[num].law != runs[den].law else ""
    rows_a, rows_b = dict(metrics_rows(a.metrics)), dict(metrics_rows(b.metrics))
    keys = [
        k
        for k in list(rows_a) + [k for k in rows_b if k not in rows_a]
        if k
        not in (
            f"{Metric.faults}.{FaultStat.injected}",
            f"{Metric.faults}.{FaultStat.process_faults}",
        )
    ]  # in words above
    md = [f"# zfleet comparison: {la} vs {lb}", ""]
    for tag, lab, run in (("A", la, a), ("B", lb, b)):
        md += [
            f"## {tag}: {lab}",
            "",
            f"Run folder: `{run.run_dir}`",
            "",
            *header_table(run, out_dir),
            "",
            *settling_lines(run),
            "",
        ]
        faults = fault_lines(run)
        md += ["Faults:", "", *faults, ""] if faults else []
        md += [line for line in banner(run) if line] + [""] if banner(run) else []
    md += [
        "## Metrics",
        "",
        f"Ratio = **{ln} ÷ {ld}**" + (f" ({laws})" if laws else "") + " for every metric "
        f"(below 1: {ln} has the smaller value"
        + (
            "; L1 over the other law, as docs/EXPERIMENTS.md"
            if runs[num].is_l1 and not runs[den].is_l1
            else ""
        )
        + "). Window metrics (`*_window_*`) score "
        "both runs over the same fixed window; the after-settling ones start at each run's "
        "own settling time.",
        "",
        f"| metric | A | B | ratio {ln} ÷ {ld} | unit |",
        "|---|---:|---:|---:|---|",
    ]
    rows = (rows_a, rows_b)
    for k in keys:
        va, vb = rows_a.get(k), rows_b.get(k)
        ratio = "—" if k in NO_RATIO else _ratio(rows[num].get(k), rows[den].get(k))
        md.append(f"| `{k}` | {fmt(va)} | {fmt(vb)} | {ratio} | {unit(k)} |")
    md.append("")
    for fname, caption in figures:
        md += [f"## {caption}", "", f"![{caption}]({fname})", ""]
    if not figures:
        md += ["> **⚠ trajectories missing for at least one run: no comparison figures.**", ""]
    path = out_dir / "compare.md"
    write_text(path, "\n".join(md))
    return path
