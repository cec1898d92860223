"""What every figure of a run shares: colours and markers, decimation, snapshots, fault
shading and legends, the run's title line, and writing a PNG atomically.

Positions are NED: x north, y east, z down, so UAVs have z < 0 and AUVs z > 0; plots show
altitude ``-z``. Only matplotlib's Agg canvas is used (no pyplot, no display).
"""

from __future__ import annotations

import io
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Patch

from zfleet.world.outputs import atomic_write_bytes
from zfleet.world.rundir import Metric

from .rundata import FaultEvent, RunData

DPI = 150
MAX_PLOT_POINTS = 3000
N_SNAPSHOTS = 4
SNAPSHOT_ALPHAS = (0.22, 0.42, 0.66, 0.95)

# Colour family by vehicle kind: UAVs warm, AUVs cool. Marker by kind too.
UAV_COLORS = ("#d62728", "#ff7f0e", "#a0522d", "#e377c2", "#b8860b", "#8b0000")
AUV_COLORS = ("#1f77b4", "#17becf", "#2ca02c", "#6a3d9a", "#08306b", "#66a61e", "#4a90d9")
KIND_MARKER = {"uav": "^", "auv": "o"}
SHAPE_COLOR = "0.15"
OBSTACLE_COLOR = "0.45"
SPHERE_COLOR = "#9e7bb5"
RUN_COLORS = ("#1f77b4", "#d62728", "#2ca02c", "#9467bd")
RUN_STYLES = ("-", "--", ":", "-.")
# fault shading / markers: link faults amber, crash red, freeze blue, restart green
FAULT_COLOR = {
    "drop": "#f0a000",
    "delay": "#f0a000",
    "partition": "#e06000",
    "crash": "#d62728",
    "freeze": "#1f78b4",
    "restart": "#2ca02c",
}
FAULT_MARKER = {"crash": "X", "freeze": "D", "restart": "P"}
WINDOW_COLOR = "0.35"


def save_figure(fig: Figure, path: Path) -> Path:
    """Render ``fig`` to a PNG atomically; returns ``path``."""
    FigureCanvasAgg(fig)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=DPI, bbox_inches="tight")
    atomic_write_bytes(path, buf.getvalue())
    return path


def star_segments(points: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
    """Segments drawing the followers' shape.

    Points close to the centroid are joined to every outer point (spokes); the outer points are
    joined as a pentagram when there are five, else as a polygon in angular order.
    """
    pts = np.asarray(points, dtype=float)
    pts = pts[np.all(np.isfinite(pts), axis=1)]
    if len(pts) < 2:
        return []
    c = pts.mean(axis=0)
    r = np.linalg.norm(pts - c, axis=1)
    inner = r < 0.25 * max(r.max(), 1e-9)
    outer = pts[~inner]
    ang = np.arctan2(outer[:, 1] - c[1], outer[:, 0] - c[0])
    outer = outer[np.argsort(ang)]
    segs: list[tuple[np.ndarray, np.ndarray]] = []
    m = len(outer)
    if m == 2:
        segs.append((outer[0], outer[1]))
    elif m >= 3:
        step = 2 if m == 5 else 1
        segs.extend((outer[i], outer[(i + step) % m]) for i in range(m))
    for p in pts[inner]:
        segs.extend((p, q) for q in outer)
    return segs


def finite_range(rows: np.ndarray) -> tuple[int, int] | None:
    """First and last sample index where a (T, 3) trajectory is finite."""
    ok = np.flatnonzero(np.all(np.isfinite(rows), axis=1))
    if len(ok) == 0:
        return None
    return int(ok[0]), int(ok[-1])


def snapshot_indices(run: RunData) -> list[int]:
    """Up to four sample indices spread over the part of the run where every vehicle is known."""
    assert run.position is not None
    ok = np.flatnonzero(np.all(np.isfinite(run.position), axis=(1, 2)))
    if len(ok) == 0:
        return []
    picks = np.linspace(0, len(ok) - 1, N_SNAPSHOTS).round().astype(int)
    return sorted({int(ok[p]) for p in picks})


def decimate(n_t: int) -> np.ndarray:
    step = max(1, math.ceil(n_t / MAX_PLOT_POINTS))
    idx = np.arange(0, n_t, step)
    if n_t and idx[-1] != n_t - 1:
        idx = np.append(idx, n_t - 1)
    return idx


def vehicle_style(run: RunData) -> list[dict[str, Any]]:
    """Colour, marker, width and legend label of each vehicle."""
    styles = []
    counts = {"uav": 0, "auv": 0}
    for vid, kind, role in zip(run.ids, run.kinds, run.roles, strict=True):
        fam = "uav" if kind == "uav" else "auv"
        palette = UAV_COLORS if fam == "uav" else AUV_COLORS
        color = palette[counts[fam] % len(palette)]
        counts[fam] += 1
        styles.append(
            {
                "color": color,
                "marker": KIND_MARKER[fam],
                "lw": 2.0 if role == "leader" else 1.4,
                "label": f"{vid} ({kind.upper()} {role})",
            }
        )
    return styles


def snapshot_time(run: RunData, k: int) -> str:
    assert run.t is not None
    return f"t={run.t[k]:.0f} s" if abs(run.t[k]) >= 10 else f"t={run.t[k]:.1f} s"


def time_index(run: RunData, t: float) -> int:
    assert run.t is not None
    return int(np.clip(np.searchsorted(run.t, t), 0, len(run.t) - 1))


def number(v: Any) -> float | None:
    if isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v):
        return float(v)
    return None


def run_title(run: RunData) -> str:
    """One line naming the run: scenario, law, predictor input, seed, mode."""
    bits = [run.name, f"law {run.law}"]
    if run.is_l1:
        bits.append(f"predictor input {run.predictor_input}")
    for key in (Metric.seed, Metric.mode):
        if key in run.metrics:
            bits.append(f"{key} {run.metrics[key]}")
    return " · ".join(bits)


def fault_handles(events: Sequence[FaultEvent], markers: bool = False) -> list[Any]:
    """Legend entries for the kinds of fault in ``events`` (markers: trajectory style)."""
    out: list[Any] = []
    seen: set[str] = set()
    for ev in events:
        kind = "link fault" if ev.kind in ("drop", "delay", "partition") else ev.kind
        if kind in seen:
            continue
        seen.add(kind)
        color = FAULT_COLOR.get(ev.kind, "0.5")
        if markers and ev.kind in FAULT_MARKER:
            out.append(
                Line2D(
                    [],
                    [],
                    marker=FAULT_MARKER[ev.kind],
                    ms=9,
                    color=color,
                    mec="black",
                    ls="none",
                    label=kind,
                )
            )
        elif markers:
            out.append(
                Line2D([], [], color=color, lw=7, alpha=0.35, label=f"{kind} (affected stretch)")
            )
        elif ev.kind == "restart":
            out.append(Line2D([], [], color=color, ls="--", lw=1.2, label=kind))
        else:
            out.append(
                Patch(
                    facecolor=color,
                    alpha=0.18,
                    label=f"{kind} (uncontrolled)" if ev.kind == "crash" else kind,
                )
            )
    return out


def shade_faults(ax: Axes, events: Sequence[FaultEvent], color: str | None = None) -> None:
    """Fault intervals shaded on a time axis; instants (restarts) as dashed lines."""
    for ev in events:
        c = color or FAULT_COLOR.get(ev.kind, "0.5")
        if ev.end > ev.start:
            ax.axvspan(ev.start, ev.end, color=c, alpha=0.15, lw=0, zorder=0)
        ax.axvline(
            ev.start, color=c, ls="--" if ev.kind == "restart" else ":", lw=1.1, alpha=0.9, zorder=1
        )


def shade_runs_faults(ax: Axes, runs: Sequence[RunData]) -> None:
    """Faults of one or more runs: the first run's shaded in the fault colours; another run's,
    where they differ, as lines at their start and end in that run's colour."""
    events = [r.fault_events() for r in runs]
    shade_faults(ax, events[0])
    for j, ev in enumerate(events[1:], start=1):
        if ev != events[0]:  # the other run's own fault times, as lines in its colour
            c = RUN_COLORS[j % len(RUN_COLORS)]
            for e in ev:
                for x in {e.start, e.end}:
                    ax.axvline(x, color=c, ls=(0, (2, 2)), lw=1.0, alpha=0.9, zorder=1)


def mark_window(ax: Axes, run: RunData) -> None:
    w0 = number(run.metrics.get(Metric.window_start_s))
    if w0 is not None and w0 <= run.t_end:
        ax.axvspan(w0, run.t_end, color=WINDOW_COLOR, alpha=0.05, lw=0, zorder=0)
        ax.axvline(w0, color=WINDOW_COLOR, ls="-.", lw=0.9, zorder=1)
