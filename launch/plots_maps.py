"""Map figures of a run: ``traj2d.png`` (East horizontal, North vertical: every vehicle,
obstacles, the formation links / containment hull at four instants, fault events marked) and
``traj3d.png`` (altitude up, the water surface, obstacles, the hull projected to the AUVs'
depth). Paper Figs. 2-14 style.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Circle, Patch
from matplotlib.ticker import MaxNLocator

from zfleet.middleware.models.hull import hull_indices

from .plots_style import (
    FAULT_COLOR,
    FAULT_MARKER,
    OBSTACLE_COLOR,
    SHAPE_COLOR,
    SNAPSHOT_ALPHAS,
    SPHERE_COLOR,
    UAV_COLORS,
    decimate,
    fault_handles,
    finite_range,
    run_title,
    save_figure,
    snapshot_indices,
    snapshot_time,
    star_segments,
    time_index,
    vehicle_style,
)
from .rundata import RunData


def draw_traj2d(ax: Axes, run: RunData, legend: bool = True, title: str | None = None) -> None:
    """Map view on ``ax``: East horizontal, North vertical (the scenario's horizontal axes)."""
    assert run.position is not None and run.t is not None
    north_i, east_i = run.axes
    _obstacles_2d(ax, run, (east_i, north_i))
    _shapes_2d(ax, run, (east_i, north_i))
    _tracks_2d(ax, run, (east_i, north_i))
    _mark_faults_2d(ax, run, (east_i, north_i))
    if run.desired is not None and len(run.t):
        d = run.desired[-1]
        ok = np.all(np.isfinite(d), axis=1)
        if ok.any():
            ax.plot(d[ok, east_i], d[ok, north_i], "x", color="black", ms=6, mew=1.2, zorder=5)
    ax.set_xlabel("East y [m]" if east_i == 1 else f"axis {east_i} [m]")
    ax.set_ylabel("North x [m]" if north_i == 0 else f"axis {north_i} [m]")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, alpha=0.3)
    ax.set_title(title or f"{run_title(run)}\nhorizontal trajectories", fontsize=10)
    if legend:
        ax.legend(
            handles=_legend_handles(ax, run),
            loc="upper left",
            bbox_to_anchor=(1.02, 1.0),
            fontsize=8,
            frameon=True,
            borderaxespad=0.0,
        )


def _obstacles_2d(ax: Axes, run: RunData, cols: tuple[int, int]) -> None:
    """Cylinders hatched grey, spheres (their full radius) dashed violet."""
    east_i, north_i = cols
    for o in run.obstacles:
        r, shape = o[3], o[4]
        centre = (o[east_i], o[north_i])
        if int(shape) == 1:
            ax.add_patch(
                Circle(
                    centre,
                    r,
                    facecolor=SPHERE_COLOR,
                    alpha=0.35,
                    edgecolor="0.15",
                    ls="--",
                    lw=1.2,
                    zorder=1,
                )
            )
        else:
            ax.add_patch(
                Circle(
                    centre,
                    r,
                    facecolor=OBSTACLE_COLOR,
                    alpha=0.35,
                    edgecolor="0.2",
                    lw=1.2,
                    hatch="//",
                    zorder=1,
                )
            )


def _shapes_2d(ax: Axes, run: RunData, cols: tuple[int, int]) -> None:
    """Formation / containment shape at a few instants, older ones fainter."""
    assert run.position is not None
    east_i, north_i = cols
    snaps = snapshot_indices(run)
    alphas = SNAPSHOT_ALPHAS[-len(snaps) :] if snaps else ()
    for k, alpha in zip(snaps, alphas, strict=True):
        h = run.position[k][:, [east_i, north_i]]
        if run.task == "containment" and len(run.leaders) >= 2:
            _containment_2d(ax, run, h, alpha)
        elif run.leaders and run.followers:
            _formation_2d(ax, run, h, alpha)
        cx, cy = np.nanmean(h[:, 0]), np.nanmean(h[:, 1])
        ax.annotate(
            snapshot_time(run, k),
            (cx, cy),
            fontsize=7,
            color="0.1",
            ha="center",
            va="bottom",
            xytext=(0, 6),
            textcoords="offset points",
            zorder=6,
            bbox={
                "boxstyle": "round,pad=0.15",
                "fc": "white",
                "ec": "none",
                "alpha": 0.55 + 0.4 * alpha,
            },
        )


def _containment_2d(ax: Axes, run: RunData, h: np.ndarray, alpha: float) -> None:
    """The leaders' hull (dashed) and the followers' star of one instant ``h`` (N, 2)."""
    lead, foll = run.leaders, run.followers
    hull = [lead[j] for j in hull_indices(h[lead])]
    ring = h[hull + hull[:1]]
    ax.plot(ring[:, 0], ring[:, 1], ls="--", color=UAV_COLORS[0], lw=1.3, alpha=alpha, zorder=2)
    for a, b in star_segments(h[foll]):
        ax.plot([a[0], b[0]], [a[1], b[1]], color=SHAPE_COLOR, lw=0.9, alpha=alpha, zorder=2)


def _formation_2d(ax: Axes, run: RunData, h: np.ndarray, alpha: float) -> None:
    """Each follower linked to its nearest leader, the followers' hull dotted."""
    lead, foll = run.leaders, run.followers
    for f in foll:
        d = np.linalg.norm(h[lead] - h[f], axis=1)
        li = lead[int(np.nanargmin(d))] if np.any(np.isfinite(d)) else lead[0]
        ax.plot(
            [h[li, 0], h[f, 0]],
            [h[li, 1], h[f, 1]],
            color=SHAPE_COLOR,
            lw=0.9,
            alpha=alpha,
            zorder=2,
        )
    if len(foll) >= 3:
        order = [foll[j] for j in hull_indices(h[foll])]
        ring = h[order + order[:1]]
        ax.plot(ring[:, 0], ring[:, 1], color=SHAPE_COLOR, ls=":", lw=0.9, alpha=alpha, zorder=2)


def _tracks_2d(ax: Axes, run: RunData, cols: tuple[int, int]) -> None:
    """Every vehicle's track; hollow marker at its start, filled at its end."""
    assert run.position is not None and run.t is not None
    east_i, north_i = cols
    pos = run.position
    dec = decimate(len(run.t))
    for i, st in enumerate(vehicle_style(run)):
        p = pos[dec, i]
        ax.plot(
            p[:, east_i], p[:, north_i], color=st["color"], lw=st["lw"], label=st["label"], zorder=3
        )
        rng = finite_range(pos[:, i])
        if rng is None:
            continue
        s, e = pos[rng[0], i], pos[rng[1], i]
        ax.plot(
            s[east_i],
            s[north_i],
            marker=st["marker"],
            ms=7,
            mfc="white",
            mec=st["color"],
            mew=1.5,
            ls="none",
            zorder=4,
        )
        ax.plot(
            e[east_i],
            e[north_i],
            marker=st["marker"],
            ms=9,
            mfc=st["color"],
            mec="black",
            mew=0.8,
            ls="none",
            zorder=5,
        )


def _legend_handles(ax: Axes, run: RunData) -> list[Any]:
    handles, _labels = ax.get_legend_handles_labels()
    extra: list[Any] = [
        Line2D([], [], marker="o", ms=7, mfc="white", mec="0.3", ls="none", label="start"),
        Line2D([], [], marker="o", ms=8, mfc="0.3", mec="black", ls="none", label="end"),
    ]
    if run.desired is not None and np.isfinite(run.desired).any():
        extra.append(Line2D([], [], marker="x", color="black", ls="none", label="desired (end)"))
    if run.task == "containment":
        extra.append(Line2D([], [], ls="--", color=UAV_COLORS[0], label="leaders' hull"))
        extra.append(Line2D([], [], color=SHAPE_COLOR, lw=0.9, label="followers' star"))
    else:
        extra.append(Line2D([], [], color=SHAPE_COLOR, lw=0.9, label="leader-follower links"))
    shapes = set(run.obstacles[:, 4].astype(int).tolist()) if len(run.obstacles) else set()
    if 0 in shapes:
        extra.append(
            Patch(
                facecolor=OBSTACLE_COLOR,
                alpha=0.35,
                edgecolor="0.2",
                hatch="//",
                label="cylinder obstacle",
            )
        )
    if 1 in shapes:
        extra.append(
            Patch(
                facecolor=SPHERE_COLOR,
                alpha=0.35,
                edgecolor="0.15",
                ls="--",
                label="sphere obstacle (full radius)",
            )
        )
    return handles + extra + fault_handles(run.fault_events(), markers=True)


def _mark_faults_2d(ax: Axes, run: RunData, cols: tuple[int, int]) -> None:
    """Link-fault stretches of a trajectory underlaid in amber; crash (X), freeze (D) and
    restart (P) marked where the vehicle was."""
    assert run.position is not None
    index = {vid: i for i, vid in enumerate(run.ids)}
    for ev in run.fault_events():
        color = FAULT_COLOR.get(ev.kind, "0.5")
        k0 = time_index(run, ev.start)
        for vid in ev.targets:
            i = index.get(vid)
            if i is None:
                continue
            if ev.kind in FAULT_MARKER:
                p = run.position[k0, i]
                ax.plot(
                    p[cols[0]],
                    p[cols[1]],
                    marker=FAULT_MARKER[ev.kind],
                    ms=11,
                    color=color,
                    mec="black",
                    mew=0.8,
                    ls="none",
                    zorder=7,
                )
            else:
                seg = run.position[k0 : time_index(run, ev.end) + 1, i]
                ax.plot(
                    seg[:, cols[0]],
                    seg[:, cols[1]],
                    color=color,
                    lw=7,
                    alpha=0.35,
                    solid_capstyle="round",
                    zorder=2.5,
                )


def _map_extent(run: RunData) -> tuple[float, float]:
    """(East span, North span) in metres of trajectories and obstacles."""
    assert run.position is not None
    north_i, east_i = run.axes
    p = run.position.reshape(-1, 3)
    p = p[np.all(np.isfinite(p), axis=1)]
    pts = [p[:, [east_i, north_i]]] if len(p) else []
    for o in run.obstacles:
        c = np.array([o[east_i], o[north_i]])
        pts.append(np.stack([c - o[3], c + o[3]]))
    if not pts:
        return 1.0, 1.0
    allp = np.concatenate(pts)
    span = allp.max(axis=0) - allp.min(axis=0)
    return max(float(span[0]), 1.0), max(float(span[1]), 1.0)


def _map_figsize(run: RunData, height: float = 7.0) -> tuple[float, float]:
    """Figure size that fits the map's aspect ratio, plus room for the legend."""
    de, dn = _map_extent(run)
    width = float(np.clip(height * 0.92 * de / dn, 4.5, 12.0)) + 3.2
    return width, height


def plot_traj2d(run: RunData, path: Path) -> Path:
    """Write the map-view trajectory figure (paper Figs. 2, 4, 6, 9, 11, 13)."""
    fig = Figure(figsize=_map_figsize(run))
    ax = fig.add_subplot()
    draw_traj2d(ax, run)
    return save_figure(fig, path)


Box = tuple[float, float, float, float, float, float]  # East, North, altitude limits
# positions -> (East, North, altitude): the 3D view's axes
XYZ = Callable[[np.ndarray], tuple[np.ndarray, np.ndarray, np.ndarray]]


def draw_traj3d(ax: Any, run: RunData) -> None:
    """3D view: East, North, altitude (-z) up."""
    assert run.position is not None and run.t is not None
    north_i, east_i = run.axes
    vert_i = 3 - north_i - east_i

    def xyz(p: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return p[..., east_i], p[..., north_i], -p[..., vert_i]

    box = _box_3d(run, xyz)
    x0, x1, y0, y1, z0, z1 = box
    # Water surface.
    gx, gy = np.meshgrid([x0, x1], [y0, y1])
    ax.plot_surface(gx, gy, np.zeros_like(gx), color="#6baed6", alpha=0.15, shade=False, zorder=0)
    _obstacles_3d(ax, run, (east_i, north_i, vert_i), box)
    _shapes_3d(ax, run, xyz)
    _tracks_3d(ax, run, xyz)
    _faults_3d(ax, run, xyz)
    ax.set_xlim(x0, x1)
    ax.set_ylim(y0, y1)
    ax.set_zlim(z0, z1)
    # few ticks: East labels of a long run overlapped with matplotlib's default count
    ax.xaxis.set_major_locator(MaxNLocator(nbins=5, steps=[1, 2, 2.5, 5, 10]))
    ax.yaxis.set_major_locator(MaxNLocator(nbins=5, steps=[1, 2, 2.5, 5, 10]))
    ax.zaxis.set_major_locator(MaxNLocator(nbins=4))
    span = max(x1 - x0, y1 - y0)
    ax.set_box_aspect((x1 - x0, y1 - y0, max(z1 - z0, 0.3 * span)))
    ax.set_xlabel("East y [m]")
    ax.set_ylabel("North x [m]")
    ax.set_zlabel("altitude −z [m]")
    ax.view_init(elev=22, azim=-60)


def _box_3d(run: RunData, xyz: XYZ) -> Box:
    """The scene's limits: every finite position and obstacle, padded, the surface in view."""
    assert run.position is not None
    north_i, east_i = run.axes
    pos = run.position
    finite = pos[np.all(np.isfinite(pos), axis=-1)]
    if len(finite) == 0:
        finite = np.zeros((1, 3))
    ex, ny, alt = xyz(finite)
    x0, x1 = float(ex.min()), float(ex.max())
    y0, y1 = float(ny.min()), float(ny.max())
    for o in run.obstacles:
        x0, x1 = min(x0, o[east_i] - o[3]), max(x1, o[east_i] + o[3])
        y0, y1 = min(y0, o[north_i] - o[3]), max(y1, o[north_i] + o[3])
    pad = 0.05 * max(x1 - x0, y1 - y0, 1.0)
    z0, z1 = min(float(alt.min()), 0.0), max(float(alt.max()), 0.0)
    zpad = 0.08 * max(z1 - z0, 1.0)
    return x0 - pad, x1 + pad, y0 - pad, y1 + pad, z0 - zpad, z1 + zpad


def _obstacles_3d(ax: Any, run: RunData, cols: tuple[int, int, int], box: Box) -> None:
    """Spheres as spheres; cylinders as columns clipped at their vertical limits."""
    east_i, north_i, vert_i = cols
    z0, z1 = box[4], box[5]
    th = np.linspace(0, 2 * np.pi, 40)
    for o in run.obstacles:
        ox, oy, oz, r = o[east_i], o[north_i], -o[vert_i], o[3]
        if int(o[4]) == 1:
            u, v = np.meshgrid(th, np.linspace(0, np.pi, 20))
            ax.plot_surface(
                ox + r * np.cos(u) * np.sin(v),
                oy + r * np.sin(u) * np.sin(v),
                oz + r * np.cos(v),
                color=OBSTACLE_COLOR,
                alpha=0.3,
                shade=True,
                linewidth=0,
            )
        else:
            # altitude is -z (NED): a column's z_min (top) / z_max (bottom) clip it; NaN or a
            # 5-column row is unbounded
            top = -float(o[5]) if len(o) > 6 and np.isfinite(o[5]) else z1
            bottom = -float(o[6]) if len(o) > 6 and np.isfinite(o[6]) else z0
            tt, zz = np.meshgrid(th, [max(z0, bottom), min(z1, top)])
            ax.plot_surface(
                ox + r * np.cos(tt),
                oy + r * np.sin(tt),
                zz,
                color=OBSTACLE_COLOR,
                alpha=0.25,
                shade=True,
                linewidth=0,
            )


def _shapes_3d(ax: Any, run: RunData, xyz: XYZ) -> None:
    """Shapes at the snapshots: the leaders' hull and its projection to the followers' depth
    with the followers' star, or the leader-follower links."""
    assert run.position is not None
    snaps = snapshot_indices(run)
    alphas = SNAPSHOT_ALPHAS[-len(snaps) :] if snaps else ()
    lead, foll = run.leaders, run.followers
    for k, alpha in zip(snaps, alphas, strict=True):
        px, py, pz = xyz(run.position[k])
        if run.task == "containment" and len(lead) >= 2:
            _containment_3d(ax, run, (px, py, pz), alpha, last=k == snaps[-1])
        elif lead and foll:
            for f in foll:
                d = np.hypot(px[lead] - px[f], py[lead] - py[f])
                li = lead[int(np.nanargmin(d))] if np.any(np.isfinite(d)) else lead[0]
                ax.plot(
                    [px[li], px[f]],
                    [py[li], py[f]],
                    [pz[li], pz[f]],
                    color=SHAPE_COLOR,
                    lw=0.8,
                    alpha=alpha,
                )


def _containment_3d(
    ax: Any, run: RunData, p: tuple[np.ndarray, np.ndarray, np.ndarray], alpha: float, last: bool
) -> None:
    px, py, pz = p
    lead, foll = run.leaders, run.followers
    h = np.stack([px, py], axis=1)
    hull = [lead[j] for j in hull_indices(h[lead])]
    ring = hull + hull[:1]
    ax.plot(px[ring], py[ring], pz[ring], color=UAV_COLORS[0], lw=1.0, alpha=alpha)
    depth = float(np.nanmean(pz[foll])) if foll else 0.0
    ax.plot(
        px[ring],
        py[ring],
        np.full(len(ring), depth),
        ls="--",
        color=UAV_COLORS[0],
        lw=1.3,
        alpha=alpha,
    )
    if last:
        for j in hull:
            ax.plot(
                [px[j], px[j]],
                [py[j], py[j]],
                [pz[j], depth],
                ls=":",
                color=UAV_COLORS[0],
                lw=0.8,
                alpha=0.7,
            )
    for a, b in star_segments(np.stack([px[foll], py[foll], pz[foll]], axis=1)):
        ax.plot([a[0], b[0]], [a[1], b[1]], [a[2], b[2]], color=SHAPE_COLOR, lw=0.8, alpha=alpha)


def _tracks_3d(ax: Any, run: RunData, xyz: XYZ) -> None:
    """Every vehicle's track; hollow marker at its start, filled at its end."""
    assert run.position is not None and run.t is not None
    pos = run.position
    dec = decimate(len(run.t))
    for i, st in enumerate(vehicle_style(run)):
        x, y, z = xyz(pos[dec, i])
        ax.plot(x, y, z, color=st["color"], lw=st["lw"], label=st["label"])
        rng = finite_range(pos[:, i])
        if rng is None:
            continue
        for k, filled in ((rng[0], False), (rng[1], True)):
            sx, sy, sz = xyz(pos[k, i])
            ax.plot(
                [sx],
                [sy],
                [sz],
                marker=st["marker"],
                ms=8 if filled else 6,
                ls="none",
                mfc=st["color"] if filled else "white",
                mec="black" if filled else st["color"],
                mew=0.8 if filled else 1.4,
            )


def _faults_3d(ax: Any, run: RunData, xyz: XYZ) -> None:
    """Crash, freeze and restart marked where the vehicle was."""
    assert run.position is not None
    index = {vid: i for i, vid in enumerate(run.ids)}
    for ev in run.fault_events():
        if ev.kind not in FAULT_MARKER:
            continue
        k0 = time_index(run, ev.start)
        for vid in ev.targets:
            if vid in index:
                fx, fy, fz = xyz(run.position[k0, index[vid]])
                ax.plot(
                    [fx],
                    [fy],
                    [fz],
                    marker=FAULT_MARKER[ev.kind],
                    ms=10,
                    ls="none",
                    color=FAULT_COLOR[ev.kind],
                    mec="black",
                    mew=0.8,
                )


def plot_traj3d(run: RunData, path: Path) -> Path:
    """Write the 3D trajectory figure (paper Figs. 3, 5, 7, 10, 12, 14)."""
    fig = Figure(figsize=(10.0, 7.5))
    ax = fig.add_subplot(projection="3d")
    draw_traj3d(ax, run)
    handles, _ = ax.get_legend_handles_labels()
    handles.append(Patch(facecolor="#6baed6", alpha=0.3, label="water surface (z=0)"))
    if run.task == "containment":
        handles.append(Line2D([], [], color=UAV_COLORS[0], label="leaders' hull"))
        handles.append(
            Line2D([], [], ls="--", color=UAV_COLORS[0], label="hull projected to AUV depth")
        )
    else:
        handles.append(Line2D([], [], color=SHAPE_COLOR, lw=0.9, label="leader-follower links"))
    if len(run.obstacles):
        handles.append(Patch(facecolor=OBSTACLE_COLOR, alpha=0.35, label="obstacle"))
    handles += fault_handles(
        [e for e in run.fault_events() if e.kind in FAULT_MARKER], markers=True
    )
    fig.legend(handles=handles, loc="center left", bbox_to_anchor=(0.82, 0.5), fontsize=8)
    fig.subplots_adjust(left=0.0, right=0.86, bottom=0.02, top=0.95)
    ax.set_title(f"{run_title(run)}\n3D trajectories (vertical axis not to scale)", fontsize=10)
    return save_figure(fig, path)
