"""Figures of a run folder (paper Figs. 2-14 style), one module per family:

- :mod:`~zfleet.launch.plots_maps`    ``traj2d.png`` map view, ``traj3d.png`` 3D view;
- :mod:`~zfleet.launch.plots_series`  ``errors.png``, ``agents.png``, ``inputs.png``, ``l1.png``;
- :mod:`~zfleet.launch.plots_style`   colours, decimation, snapshots, fault shading, titles and
  the atomic PNG writer they share.

:data:`FIGURES` is what a report draws, in order. Every file is written atomically
(:func:`zfleet.world.outputs.atomic_write_bytes`).
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

from .plots_maps import plot_traj2d, plot_traj3d
from .plots_series import (
    depth_rms_series,
    error_rows,
    input_groups,
    l1_estimates,
    plot_agents,
    plot_errors,
    plot_inputs,
    plot_l1,
    tracking_series,
)
from .rundata import RunData

__all__ = [
    "FIGURES",
    "depth_rms_series",
    "error_rows",
    "input_groups",
    "l1_estimates",
    "plot_agents",
    "plot_errors",
    "plot_inputs",
    "plot_l1",
    "plot_traj2d",
    "plot_traj3d",
    "tracking_series",
]

# (file name, caption, maker): a maker returns None when its figure does not apply to the run
FIGURES: tuple[tuple[str, str, Callable[[RunData, Path], Path | None]], ...] = (
    ("traj2d.png", "Horizontal trajectories", plot_traj2d),
    ("traj3d.png", "3D trajectories", plot_traj3d),
    ("errors.png", "Errors and safety margins over time", plot_errors),
    ("agents.png", "Per-agent error and altitude / depth error", plot_agents),
    ("inputs.png", "Actuator inputs", plot_inputs),
    ("l1.png", "L1 estimates", plot_l1),
)
