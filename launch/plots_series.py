"""Time-series figures of a run: ``errors.png`` (formation / containment error, minimum
separation and, with obstacles, minimum clearance; settling time and scoring window marked,
faults shaded), ``agents.png`` (each follower's error, each vehicle's altitude / depth error),
``inputs.png`` (every vehicle's actuator inputs, per model) and ``l1.png`` (the L1 estimates,
L1 runs only); the per-second tracking and depth series a comparison plots.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from matplotlib.lines import Line2D

from zfleet.world import rundir
from zfleet.world.rundir import Diag, Metric, Traj

from .plots_style import (
    RUN_COLORS,
    RUN_STYLES,
    WINDOW_COLOR,
    decimate,
    fault_handles,
    mark_window,
    number,
    run_title,
    save_figure,
    shade_faults,
    shade_runs_faults,
    vehicle_style,
)
from .rundata import RunData


def error_rows(runs: Sequence[RunData]) -> list[tuple[str, str]]:
    """(series key, y label) of the error figure's panels: the task's error, separation, and
    clearance only where some run has obstacles (no empty "no obstacles" panel)."""
    key, ylabel = runs[0].primary_error
    rows = [(key, ylabel), (Traj.min_separation, "min separation [m]\n(any two vehicles)")]
    if any(len(r.obstacles) for r in runs):
        rows.append((Traj.min_clearance, "min clearance [m]\n(surface distance to obstacles)"))
    return rows


def _draw_series(
    ax: Axes, run: RunData, key: str, color: str, label: str, ls: str = "-", lw: float = 1.4
) -> bool:
    s = run.series.get(key)
    if s is None or run.t is None or not np.isfinite(s).any():
        return False
    dec = decimate(len(run.t))
    # zorder above the grid and the shading, so an error that is 0 throughout stays visible
    ax.plot(run.t[dec], s[dec], color=color, lw=lw, ls=ls, label=label, zorder=4)
    return True


def draw_errors(axs: Sequence[Axes], runs: Sequence[RunData], labels: Sequence[str]) -> None:
    """Error, separation (and clearance) time series of one or more runs, one axis each."""
    rows = error_rows(runs)
    for ax, (k, yl) in zip(axs, rows, strict=True):
        _error_panel(ax, k, runs, labels, headline=k == rows[0][0])
        ax.set_ylabel(yl, fontsize=9)
        ax.grid(True, alpha=0.3)
        shade_runs_faults(ax, runs)
        mark_window(ax, runs[0])
    _mark_settling(axs, runs, labels)
    handles, _ = axs[0].get_legend_handles_labels()
    extra = [Line2D([], [], color=WINDOW_COLOR, ls="-.", lw=0.9, label="scoring window start")]
    extra += fault_handles(runs[0].fault_events())
    axs[0].legend(handles=handles + extra, fontsize=7, loc="upper right", framealpha=0.85)
    axs[-1].set_xlabel("sim time t [s]")


def _error_panel(
    ax: Axes, k: str, runs: Sequence[RunData], labels: Sequence[str], headline: bool
) -> None:
    """Series ``k`` of every run on ``ax``; the headline error gets the settling band."""
    multi = len(runs) > 1
    yl = dict(error_rows(runs))[k]
    drawn = False
    for j, (run, lab) in enumerate(zip(runs, labels, strict=True)):
        c = RUN_COLORS[j % len(RUN_COLORS)]
        own = yl.split("\n")[0].replace(" [m]", "")
        drawn |= _draw_series(
            ax,
            run,
            k,
            c,
            lab if multi else own,
            ls=RUN_STYLES[j % len(RUN_STYLES)] if multi else "-",
        )
        if not multi and k == Traj.containment_error:
            _draw_series(
                ax, run, Traj.formation_error, "0.5", "formation error (RMS, star offsets)", lw=1.0
            )
    if not drawn:
        ax.text(
            0.5, 0.5, "not recorded", transform=ax.transAxes, ha="center", va="center", color="0.4"
        )
    if k in (Traj.min_clearance, Traj.min_separation) and drawn:
        ax.axhline(0.0, color="black", lw=0.8, alpha=0.6)
    if headline and drawn:
        _settling_band(ax, k, runs, labels)


def _settling_band(ax: Axes, k: str, runs: Sequence[RunData], labels: Sequence[str]) -> None:
    """Limits that show the settling band; a note where containment stayed 0 throughout."""
    multi = len(runs) > 1
    shown = [k, Traj.formation_error] if not multi else [k]
    top = max(
        float(np.nanmax(r.series[x]))
        for r in runs
        for x in shown
        if x in r.series and np.isfinite(r.series[x]).any()
    )
    top = max(top, *(number(r.metrics.get(Metric.settle_threshold_m)) or 0.0 for r in runs))
    ax.set_ylim(-0.04 * max(top, 0.05), 1.08 * max(top, 0.05))
    thr = number(runs[0].metrics.get(Metric.settle_threshold_m))
    if thr is not None:
        ax.axhline(thr, color="0.3", ls=":", lw=0.9, zorder=1, label=f"settling band {thr:g} m")
    for j, run in enumerate(runs):
        s = run.series.get(k)
        if k == Traj.containment_error and s is not None and np.nanmax(s) <= 1e-9:
            note = (
                f"{labels[j]}: 0 throughout (inside the hull)"
                if multi
                else "containment error 0 throughout: every follower inside the leaders' hull"
            )
            ax.text(
                0.01,
                0.1 + 0.1 * j,
                note,
                transform=ax.transAxes,
                ha="left",
                fontsize=8,
                color=RUN_COLORS[j % len(RUN_COLORS)] if multi else "#1f77b4",
            )


def _mark_settling(axs: Sequence[Axes], runs: Sequence[RunData], labels: Sequence[str]) -> None:
    """Each run's settling time as a dashed line on every axis, or "not settled"."""
    multi = len(runs) > 1
    for j, (run, lab) in enumerate(zip(runs, labels, strict=True)):
        ts = number(run.metrics.get(Metric.settling_time_s))
        c = RUN_COLORS[j % len(RUN_COLORS)] if multi else "black"
        if ts is None:
            msg = "not settled" + (f" ({lab})" if multi else "")
            axs[0].text(
                0.01, 0.92 - 0.1 * j, msg, transform=axs[0].transAxes, fontsize=8, color=c, va="top"
            )
            continue
        for ax in axs:
            ax.axvline(ts, color=c, ls="--", lw=1.0, alpha=0.8)
        right = ts > 0.7 * max(run.t_end, 1e-9)
        axs[0].annotate(
            f"settled {ts:.1f} s" + (f" ({lab})" if multi else ""),
            (ts, 1.0),
            xycoords=("data", "axes fraction"),
            xytext=(-3 if right else 3, -12 - 11 * j),
            textcoords="offset points",
            fontsize=8,
            color=c,
            ha="right" if right else "left",
        )


def plot_errors(run: RunData, path: Path) -> Path:
    """Write the error / separation / clearance time series figure."""
    rows = error_rows([run])
    fig = Figure(figsize=(9.0, 2.4 * len(rows) + 0.8))
    axs = np.atleast_1d(fig.subplots(len(rows), 1, sharex=True))
    draw_errors(list(axs), [run], [run.name])
    fig.suptitle(
        f"{run_title(run)}\n{run.primary_error[0].replace('_', ' ')} and safety margins",
        fontsize=10,
    )
    fig.align_ylabels(axs)
    return save_figure(fig, path)


def vertical_error(run: RunData) -> dict[str, np.ndarray]:
    """Kind -> (T, n_kind) z - z_ref (NED, + = below the reference) of its vehicles that hold
    an altitude / depth."""
    if run.position is None or run.cruise_z is None:
        return {}
    out: dict[str, np.ndarray] = {}
    for kind in ("uav", "auv"):
        idx = [i for i, k in enumerate(run.kinds) if k == kind and np.isfinite(run.cruise_z[i])]
        if idx:
            out[kind] = run.position[:, idx, 2] - run.cruise_z[idx]
    return out


def _vehicles_of(run: RunData, kind: str) -> list[int]:
    assert run.cruise_z is not None
    return [i for i, k in enumerate(run.kinds) if k == kind and np.isfinite(run.cruise_z[i])]


VERTICAL_LABEL = {
    "uav": "UAV altitude error [m]\nz − z_ref (+ = too low)",
    "auv": "AUV depth error [m]\nz − z_ref (+ = too deep)",
}


def plot_agents(run: RunData, path: Path) -> Path | None:
    """Write each follower's horizontal error and each vehicle's altitude / depth error."""
    assert run.t is not None
    styles = vehicle_style(run)
    dec = decimate(len(run.t))
    vert = vertical_error(run)
    panels = (
        ["follower"] if run.follower_error is not None and run.follower_error.size else []
    ) + list(vert)
    if not panels:
        return None
    fig = Figure(figsize=(10.0, 2.6 * len(panels) + 0.8))
    axs = np.atleast_1d(fig.subplots(len(panels), 1, sharex=True))
    events = run.fault_events()
    for ax, panel in zip(axs, panels, strict=True):
        if panel == "follower":
            assert run.follower_error is not None
            for col, i in enumerate(run.followers):
                ax.plot(
                    run.t[dec],
                    run.follower_error[dec, col],
                    color=styles[i]["color"],
                    lw=1.1,
                    label=run.ids[i],
                )
            ax.set_ylabel("follower error [m]\n|p − p_d| horizontal", fontsize=9)
            ax.set_ylim(bottom=0.0)
        else:
            for col, i in enumerate(_vehicles_of(run, panel)):
                ax.plot(
                    run.t[dec],
                    vert[panel][dec, col],
                    color=styles[i]["color"],
                    lw=1.1,
                    label=run.ids[i],
                )
            ax.axhline(0.0, color="black", lw=0.7, alpha=0.6)
            ax.set_ylabel(VERTICAL_LABEL[panel], fontsize=9)
        shade_faults(ax, events)
        mark_window(ax, run)
        ax.grid(True, alpha=0.3)
        ax.legend(
            handles=ax.get_legend_handles_labels()[0] + fault_handles(events),
            fontsize=7,
            loc="center left",
            bbox_to_anchor=(1.01, 0.5),
        )
    axs[-1].set_xlabel("sim time t [s]")
    fig.suptitle(f"{run_title(run)}\nper-agent errors", fontsize=10)
    fig.align_ylabels(axs)
    return save_figure(fig, path)


def input_groups(run: RunData) -> list[tuple[tuple[str, ...], list[int]]]:
    """Vehicles grouped by their input names (one group per model)."""
    names = run.diag.get(Diag.input_names)
    if names is None or Diag.inputs not in run.diag or not len(run.diag[Diag.inputs]):
        return []
    groups: dict[tuple[str, ...], list[int]] = {}
    for i in range(len(run.ids)):
        own = tuple(str(x) for x in names[i] if str(x))
        if own:
            groups.setdefault(own, []).append(i)
    return list(groups.items())


def plot_inputs(run: RunData, path: Path) -> Path | None:
    """Write the actuator inputs of every vehicle: a row per model, a panel per component."""
    groups = input_groups(run)
    if not groups:
        return None
    u, t = run.diag[Diag.inputs], np.asarray(run.diag[Diag.input_t], float)
    styles = vehicle_style(run)
    dec = decimate(len(t))
    ncol = max(len(g[0]) for g in groups)
    fig = Figure(figsize=(2.9 * ncol + 1.6, 2.5 * len(groups) + 0.9))
    axs = np.atleast_2d(fig.subplots(len(groups), ncol, sharex=True, squeeze=False))
    events = run.fault_events()
    for r, (names, members) in enumerate(groups):
        kind = run.kinds[members[0]].upper()
        for c in range(ncol):
            ax = axs[r, c]
            if c >= len(names):
                ax.set_visible(False)
                continue
            for i in members:
                ax.plot(t[dec], u[dec, i, c], color=styles[i]["color"], lw=0.9, label=run.ids[i])
            shade_faults(ax, events)
            ax.set_title(f"{kind} {names[c]}", fontsize=9)
            ax.grid(True, alpha=0.3)
            ax.tick_params(labelsize=7)
        axs[r, len(names) - 1].legend(fontsize=7, loc="center left", bbox_to_anchor=(1.02, 0.5))
    for ax in axs[-1]:
        ax.set_xlabel("sim time t [s]", fontsize=8)
    fig.suptitle(
        f"{run_title(run)}\nactuator inputs (as commanded; applied tau later)", fontsize=10
    )
    return save_figure(fig, path)


def l1_estimates(run: RunData) -> list[tuple[str, str, np.ndarray]]:
    """(key, label, (D, N) values) of the L1 estimates the agents reported."""
    keys = [str(k) for k in run.diag.get(Diag.diag_keys, ())]
    diag = run.diag.get(Diag.diag)
    if diag is None or diag.ndim != 3 or diag.shape[2] != len(keys) or not len(diag):
        return []
    out = []
    for key, label in rundir.L1_ESTIMATES.items():
        if key in keys:
            vals = diag[:, :, keys.index(key)]
            if np.isfinite(vals).any():
                out.append((key, label, vals))
    return out


def plot_l1(run: RunData, path: Path) -> Path | None:
    """Write the L1 estimates over time (one panel per estimate, a line per L1 agent)."""
    rows = l1_estimates(run)
    if not rows or not run.is_l1:
        return None
    t = np.asarray(run.diag[Diag.diag_t], float)
    styles = vehicle_style(run)
    fig = Figure(figsize=(10.0, 2.0 * len(rows) + 1.0))
    axs = np.atleast_1d(fig.subplots(len(rows), 1, sharex=True))
    events = run.fault_events()
    for ax, (_key, label, vals) in zip(axs, rows, strict=True):
        for i, vid in enumerate(run.ids):
            if np.isfinite(vals[:, i]).any():
                ax.plot(
                    t, vals[:, i], color=styles[i]["color"], lw=1.0, marker=".", ms=3, label=vid
                )
        shade_faults(ax, events)
        ax.set_ylabel(label, fontsize=8)
        ax.grid(True, alpha=0.3)
    axs[0].legend(
        handles=axs[0].get_legend_handles_labels()[0] + fault_handles(events),
        fontsize=7,
        loc="center left",
        bbox_to_anchor=(1.01, 0.5),
    )
    axs[-1].set_xlabel("sim time t [s] (agents report once per second)")
    fig.suptitle(f"{run_title(run)}\nL1 estimates", fontsize=10)
    fig.align_ylabels(axs)
    return save_figure(fig, path)


def tracking_series(run: RunData) -> tuple[np.ndarray, np.ndarray] | None:
    """(seconds, RMS over agents of the distance to the own desired point) per second."""
    ms = run.diag.get(Diag.tracking_ms)
    if ms is None or not len(ms) or not np.isfinite(ms).any():
        return None
    with np.errstate(invalid="ignore"):
        pooled = np.sqrt(np.nanmean(np.where(np.isfinite(ms), ms, np.nan), axis=1))
    return np.arange(len(ms)) + 0.5, pooled


def depth_rms_series(run: RunData) -> dict[str, np.ndarray]:
    """Kind -> (T,) RMS over its vehicles of z - z_ref."""
    return {k: np.sqrt(np.mean(v**2, axis=1)) for k, v in vertical_error(run).items()}
