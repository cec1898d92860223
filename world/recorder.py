"""Ground-truth recording of a run and the metrics of metrics.json (docs/ARCHITECTURE.md
"Metrics").

Samples (and the applied inputs) go into a fixed chunk of rows; a full chunk is appended to
a spool file in the run folder (``.samples.f8``, ``.inputs.f8``), so the world's memory stays
flat however long the run (docs/adr/0007-recording-spooled-to-disk.md). The files are read
back, memory-mapped, when the run is written, and removed once it is.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from zfleet.middleware.models.hull import hull_distance
from zfleet.middleware.models.obstacles import as_rows

from . import metrics as m
from . import rundir
from .outputs import write_json, write_npz
from .rundir import AgentStat, Diag, Metric, Traj
from .spec import WorldSpec

CHUNK_ROWS = 512  # samples buffered in memory before they are appended to the spool file
SPOOL_NAME = rundir.SAMPLES_SPOOL
INPUTS_SPOOL_NAME = rundir.INPUTS_SPOOL

# Inputs are recorded for fleets up to this size: the per-tick concatenate costs ~1 us for 9
# vehicles but ~0.2 ms for 500 (timeit, 2 loaded cores), and a plot of 500 vehicles' inputs
# says nothing.
INPUTS_MAX_VEHICLES = 64


class RowSpool:
    """Rows of ``width`` float64 appended in chunks of :data:`CHUNK_ROWS` to ``path`` (None:
    the chunks stay in memory). Appending raises OSError when the file cannot be written."""

    def __init__(self, width: int, path: Path | None) -> None:
        self.width = width
        self.path = path
        self._chunk = np.zeros((CHUNK_ROWS, width))
        self._used = 0
        self._chunks: list[np.ndarray] = []
        self._file: Any = None
        self.rows = 0

    def open(self) -> None:
        if self.path is not None and self._file is None:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._file = open(self.path, "wb")  # noqa: SIM115 - closed in close()/all()

    def next_row(self) -> np.ndarray:
        """The row to fill (valid until the next call)."""
        if self._used == CHUNK_ROWS:
            self.flush()
        row = self._chunk[self._used]
        self._used += 1
        self.rows += 1
        return row

    def flush(self) -> None:
        if not self._used:
            return
        rows = self._chunk[: self._used]
        if self.path is None:
            self._chunks.append(rows.copy())
        else:
            self.open()
            self._file.write(rows.tobytes())
            self._file.flush()
        self._used = 0

    def all(self) -> np.ndarray:
        """Every row, (rows, width): memory-mapped from the file if there is one."""
        self.flush()
        if self.path is None:
            return np.concatenate(self._chunks) if self._chunks else np.zeros((0, self.width))
        if self._file is not None:
            self._file.close()
            self._file = None
        if not self.rows:
            return np.zeros((0, self.width))
        return np.memmap(self.path, dtype=np.float64, mode="r", shape=(self.rows, self.width))

    def close(self, remove: bool) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None
        if remove and self.path is not None:
            self.path.unlink(missing_ok=True)


class Recorder:
    """Records positions and per-tick metrics; computes the summary at the end.

    ``spool_dir``: where the samples are spooled (the run folder); None keeps every chunk in
    memory (unit tests, short runs)."""

    def __init__(
        self, spec: WorldSpec, obstacles: np.ndarray, spool_dir: Path | None = None
    ) -> None:
        self.spec = spec
        self.obstacles = as_rows(obstacles)  # (M, 7): [x, y, z, radius, shape, z_min, z_max]
        vs = spec.vehicles
        self.n = len(vs)
        self.ids = [v.id for v in vs]
        index = {v.id: i for i, v in enumerate(vs)}
        self.leaders = np.array([i for i, v in enumerate(vs) if v.role == "leader"], int)
        self.followers = np.array([i for i, v in enumerate(vs) if v.role == "follower"], int)
        # desired = W @ positions + offsets, for followers (rows of W for leaders stay 0).
        self.W = np.zeros((self.n, self.n))
        self.offsets = np.zeros((self.n, 3))
        for i, v in enumerate(vs):
            if v.role != "follower":
                continue
            w = v.weights or (1.0 / len(v.leaders),) * len(v.leaders)
            for lid, wj in zip(v.leaders, w, strict=True):
                self.W[i, index[lid]] = wj
            self.offsets[i] = v.offset
        self.axes = list(spec.metrics.axes)
        # one row per sample: t, position (n x 3), velocity (n x 3), euler (n x 3)
        self.width = 1 + 9 * self.n
        self.spool: Path | None = None if spool_dir is None else spool_dir / SPOOL_NAME
        self._samples_spool = RowSpool(self.width, self.spool)
        self._spool_dir = spool_dir
        self._inputs: RowSpool | None = None  # t + every vehicle's input, from the first tick
        self._last_pos = np.full((self.n, 3), np.nan)
        self.collisions = 0
        # diagnostics.npz (rundir.DIAGNOSTIC_KEYS): applied inputs, flat per tick (one
        # concatenate on the per-tick path), and the agents' periodic controller diagnostics
        self.input_names: list[tuple[str, ...]] = [()] * self.n  # set by the world's plant
        self.diag_rows: list[tuple[float, str, dict[str, float]]] = []

    @property
    def samples(self) -> int:
        return self._samples_spool.rows

    def open(self) -> None:
        """Create the spool file now (an unwritable run folder fails here, before the run)."""
        self._samples_spool.open()

    def _samples(self) -> np.ndarray:
        return self._samples_spool.all()

    def close(self, remove: bool = True) -> None:
        """Close the spool files; remove them unless they hold the only copy of the run."""
        self._samples_spool.close(remove)
        if self._inputs is not None:
            self._inputs.close(remove)

    def desired(self, pos: np.ndarray) -> np.ndarray:
        d = self.W @ pos + self.offsets
        d[self.leaders] = np.nan
        return d

    def record(self, t: float, pos: np.ndarray, vel: np.ndarray, eul: np.ndarray) -> None:
        """Store one sample. The metrics are computed from the samples when the run is
        written (:meth:`arrays`), not here: this is on the world's per-tick path.
        Raises OSError when the spool file cannot be written (disk full)."""
        row = self._samples_spool.next_row()
        n3 = 3 * self.n
        row[0] = t
        row[1 : 1 + n3] = pos.ravel()
        row[1 + n3 : 1 + 2 * n3] = vel.ravel()
        row[1 + 2 * n3 :] = eul.ravel()
        self._last_pos[:] = row[1 : 1 + n3].reshape(self.n, 3)

    def record_inputs(self, t: float, inputs: list[np.ndarray]) -> None:
        """Store the actuator inputs taken for the tick starting at ``t`` (fleets of up to
        :data:`INPUTS_MAX_VEHICLES`)."""
        if self.n > INPUTS_MAX_VEHICLES:
            return
        flat = np.concatenate(inputs) if inputs else np.zeros(0)
        if self._inputs is None:  # the plant's input widths are fixed: one row width
            self._inputs = RowSpool(
                1 + len(flat),
                None if self._spool_dir is None else self._spool_dir / INPUTS_SPOOL_NAME,
            )
        if len(flat) + 1 != self._inputs.width:
            return  # cannot happen with one plant; never a ragged spool
        row = self._inputs.next_row()
        row[0] = t
        row[1:] = flat

    def record_diag(self, t: float, vid: str, controller: dict[str, float]) -> None:
        """Store one periodic AgentDiag's controller internals (sigma_hat, omega_hat, ...)."""
        self.diag_rows.append((t, vid, dict(controller)))

    def diagnostic_arrays(self, tracking: dict[str, list[float]]) -> dict[str, np.ndarray]:
        """The arrays of diagnostics.npz; ``tracking`` is each agent's ``tracking_ms``."""
        widths = [len(names) for names in self.input_names]
        u_max = max(widths, default=0)
        spooled = self._inputs.all() if self._inputs is not None else np.zeros((0, 1))
        if spooled.shape[1] != 1 + sum(widths):  # names that do not fit the inputs taken
            spooled = np.zeros((0, 1 + sum(widths)))
        input_t = np.array(spooled[:, 0])
        flat = np.array(spooled[:, 1:])
        inputs = np.full((len(flat), self.n, u_max), np.nan)
        start = 0
        for i, w in enumerate(widths):
            inputs[:, i, :w] = flat[:, start : start + w]
            start += w
        names = np.array(
            [[*own, *([""] * (u_max - len(own)))] for own in self.input_names], dtype=str
        ).reshape(self.n, u_max)
        keys = sorted({k for _, _, c in self.diag_rows for k in c})
        times = sorted({t for t, _, _ in self.diag_rows})
        t_index = {t: j for j, t in enumerate(times)}
        k_index = {k: j for j, k in enumerate(keys)}
        index = {vid: i for i, vid in enumerate(self.ids)}
        diag = np.full((len(times), self.n, len(keys)), np.nan)
        for t, vid, c in self.diag_rows:
            if vid in index:
                for k, v in c.items():
                    diag[t_index[t], index[vid], k_index[k]] = v
        n_s = max((len(v) for v in tracking.values()), default=0)
        track = np.full((n_s, self.n), np.nan)
        for vid, ms in tracking.items():
            if vid in index and ms:
                track[: len(ms), index[vid]] = ms
        return {
            Diag.input_t: input_t,
            Diag.inputs: inputs,
            Diag.input_names: names,
            Diag.diag_t: np.array(times, float),
            Diag.diag_keys: np.array(keys, dtype=str),
            Diag.diag: diag,
            Diag.tracking_ms: track,
        }

    def instant(self) -> dict[str, float]:
        """The metrics of the newest sample (for observers' MetricsSample): those of
        :meth:`_metrics` without the close pairs and obstacle entries, which only the
        collision count at the end needs (at N = 100 they were 40 % of this call)."""
        f, c, sep, clearance = self._errors(self._last_pos)
        return {
            "formation_error_m": m.rms(f),
            "containment_error_m": c,
            "min_separation_m": sep,
            "min_clearance_m": float(clearance.min(axis=1, initial=np.inf).min(initial=np.inf)),
        }

    def _metrics(
        self, pos: np.ndarray
    ) -> tuple[np.ndarray, float, float, np.ndarray, set[tuple[int, int]], set[tuple[int, int]]]:
        """One sample's follower errors, containment error, minimum separation, clearances,
        close pairs and (vehicle, obstacle) pairs inside an obstacle."""
        f, c, sep, clearance = self._errors(pos)
        clear = clearance.min(axis=1, initial=np.inf)
        close = m.close_pairs(pos, self.spec.metrics.collision_distance_m)
        inside = set(zip(*np.nonzero(clearance < 0), strict=True))
        return f, c, sep, clear, close, inside

    def _errors(self, pos: np.ndarray) -> tuple[np.ndarray, float, float, np.ndarray]:
        """One sample's follower errors, containment error, minimum separation and (N, M)
        obstacle clearances."""
        des = self.desired(pos)
        f = m.formation_errors(pos[self.followers], des[self.followers], self.axes)
        if self.spec.task == "containment" and len(self.leaders):
            ax = self.axes
            hull = hull_distance(pos[self.followers][:, ax], pos[self.leaders][:, ax])
            c = float(hull.max(initial=0.0))
        else:
            c = float("nan")
        sep = m.pairwise_min_distance(pos)
        return f, c, sep, m.obstacle_clearance(pos, self.obstacles)

    def arrays(self) -> dict[str, np.ndarray]:
        """Every recorded sample and its metrics; counts :attr:`collisions` (new close pairs
        and new obstacle entries, sample to sample)."""
        vs = self.spec.vehicles
        rows = self._samples()
        n3 = 3 * self.n
        t_all = np.array(rows[:, 0])
        pos = np.array(rows[:, 1 : 1 + n3]).reshape(-1, self.n, 3)
        vel = np.array(rows[:, 1 + n3 : 1 + 2 * n3]).reshape(-1, self.n, 3)
        eul = np.array(rows[:, 1 + 2 * n3 :]).reshape(-1, self.n, 3)
        del rows
        f_rows, c_err, sep, clear_rows = [], [], [], []
        collisions = 0
        was_close: set[tuple[int, int]] = set()
        was_inside: set[tuple[int, int]] = set()
        for p in pos:
            f, c, s, cl, close, inside = self._metrics(p)
            collisions += len(close - was_close) + len(inside - was_inside)
            was_close, was_inside = close, inside
            f_rows.append(f)
            c_err.append(c)
            sep.append(s)
            clear_rows.append(cl)
        self.collisions = collisions
        desired = np.array([self.desired(p) for p in pos]).reshape(-1, self.n, 3)
        f_err = np.array(f_rows).reshape(len(t_all), len(self.followers))
        clear = np.array(clear_rows).reshape(len(t_all), self.n)
        return {
            Traj.t: t_all,
            Traj.ids: np.array(self.ids),
            Traj.kinds: np.array([v.kind for v in vs]),
            Traj.roles: np.array([v.role for v in vs]),
            Traj.task: np.array(self.spec.task),
            Traj.position: pos,
            Traj.velocity: vel,
            Traj.euler: eul,
            Traj.desired: desired,
            Traj.follower_error: f_err,
            Traj.formation_error: np.sqrt(np.mean(f_err**2, axis=1))
            if f_err.size
            else np.zeros(len(t_all)),
            Traj.containment_error: np.array(c_err),
            Traj.min_separation: np.array(sep),
            Traj.clearance: clear,
            Traj.min_clearance: clear.min(axis=1, initial=np.inf),
            Traj.obstacles: self.obstacles,
            Traj.axes: np.array(self.axes),
            Traj.cruise_z: np.array([np.nan if v.cruise_z is None else v.cruise_z for v in vs]),
        }

    def summary(self, arrays: dict[str, np.ndarray]) -> dict[str, Any]:
        """The metrics of metrics.json: after settling where the definition says so, and over
        the fixed window ``t >= metrics.window_start`` (the same for every run of a scenario,
        so two runs are scored alike)."""
        thr = self.spec.metrics.settle_threshold_m
        f = arrays[Traj.formation_error]
        c = arrays[Traj.containment_error]
        settle_on = f if self.spec.task == "formation" else np.fmax(f, np.nan_to_num(c))
        idx = m.settling_index(settle_on, thr) if len(f) else None
        settled = idx is not None
        start = idx if settled else int(len(f) * 0.75)
        t = arrays[Traj.t]
        after = slice(start, None)
        w0 = self.spec.metrics.window_start
        win = m.window_mask(t, w0)
        per_agent: dict[str, dict[str, Any]] = {}
        fe = arrays[Traj.follower_error]
        pos = arrays[Traj.position]
        for col, i in enumerate(self.followers):
            per_agent[self.ids[i]] = {
                AgentStat.final_error_m: float(fe[-1, col]) if len(fe) else None,
                AgentStat.rms_error_after_settling_m: m.rms(fe[after, col]),
                AgentStat.rms_error_window_m: m.rms(fe[win, col]) if win.any() else None,
            }
        depth_err, depth_win = [], []
        for i, v in enumerate(self.spec.vehicles):
            row = per_agent.setdefault(v.id, {})
            if v.cruise_z is not None and len(pos):
                dz = pos[:, i, 2] - v.cruise_z
                row[AgentStat.z_rms_after_settling_m] = m.rms(dz[after])
                row[AgentStat.z_rms_window_m] = m.rms(dz[win]) if win.any() else None
                depth_err.append(dz[after])
                depth_win.append(dz[win])
            steps = np.linalg.norm(np.diff(pos[:, i], axis=0), axis=1) if len(pos) else []
            row.update(
                {
                    AgentStat.kind: v.kind,
                    AgentStat.role: v.role,
                    AgentStat.path_length_m: float(np.sum(steps)),
                    AgentStat.min_clearance_m: float(
                        arrays[Traj.clearance][:, i].min(initial=np.inf)
                    ),
                }
            )
        containment = self.spec.task == "containment"
        return {
            Metric.formation_rms_m: m.rms(f[after]),
            Metric.containment_error_max_m: (
                float(np.nanmax(c[after], initial=0.0)) if containment else None
            ),
            Metric.min_separation_m: float(arrays[Traj.min_separation].min(initial=np.inf)),
            Metric.min_clearance_m: float(arrays[Traj.min_clearance].min(initial=np.inf)),
            Metric.settling_time_s: float(t[idx]) if settled else None,
            # settled: from settling_time_s to the end the error stayed <= the threshold
            Metric.settled: settled,
            Metric.settle_threshold_m: thr,
            Metric.collisions: int(self.collisions),
            # altitude / depth hold of every vehicle after settling (where L1 removes the
            # buoyancy / weight error the nominal model does not know)
            Metric.z_rms_m: m.rms(np.concatenate(depth_err)) if depth_err else None,
            # the same errors over the fixed window (None if the run ended before it)
            Metric.window_start_s: w0,
            Metric.formation_rms_window_m: m.rms(f[win]) if win.any() else None,
            Metric.containment_error_max_window_m: (
                float(np.nanmax(c[win], initial=0.0)) if containment and win.any() else None
            ),
            Metric.z_rms_window_m: (
                m.rms(np.concatenate(depth_win)) if depth_win and win.any() else None
            ),
            Metric.per_agent: per_agent,
        }

    def write(self, out_dir: Path, extra: dict[str, Any]) -> dict[str, Any]:
        arrays = self.arrays()
        summary = self.summary(arrays)
        per_agent = summary.pop(Metric.per_agent)
        for aid, more in extra.pop(Metric.per_agent, {}).items():
            per_agent.setdefault(aid, {}).update(more)
        t = arrays[Traj.t]
        start = summary[Metric.settling_time_s]
        if start is None:
            start = 0.75 * float(t[-1]) if len(t) else 0.0
        # the per-second tracking_ms each agent reported goes to diagnostics.npz, its RMS
        # after settling and over the window to metrics.json
        tracking = {
            aid: row.pop(Diag.tracking_ms)
            for aid, row in per_agent.items()
            if row.get(Diag.tracking_ms) is not None
        }
        summary[Metric.tracking_rms_m] = tracking_rms(
            tracking, start, per_agent, AgentStat.tracking_rms_m
        )
        summary[Metric.tracking_rms_window_m] = tracking_rms(
            tracking,
            summary[Metric.window_start_s],
            per_agent,
            AgentStat.tracking_rms_window_m,
            strict=True,
        )
        result = {**summary, **extra, Metric.per_agent: per_agent}
        write_npz(out_dir / rundir.TRAJECTORIES, arrays)
        write_npz(out_dir / rundir.DIAGNOSTICS, self.diagnostic_arrays(tracking))
        write_json(out_dir / rundir.METRICS, result)
        self.close(remove=True)
        return result


def tracking_rms(
    tracking: dict[str, list[float]],
    start_s: float,
    per_agent: dict[str, dict[str, Any]],
    key: str,
    strict: bool = False,
) -> float | None:
    """RMS distance of each agent to its own desired point from ``start_s`` on, from the
    per-second mean squares ``tracking`` (index = whole second; the second holding
    ``start_s`` counts). Each agent's row of ``per_agent`` gets ``key``; returns the RMS over
    all agents that reported, or None if none did. Past the last second: the last second
    counts, unless ``strict`` (then None: the run ended before ``start_s``)."""
    first = int(start_s)
    pooled: list[float] = []
    for aid, ms in tracking.items():
        after = [float(v) for v in ms[first:]]
        if not after and not strict:
            after = [float(v) for v in ms[-1:]]
        per_agent.setdefault(aid, {})[key] = float(np.sqrt(np.mean(after))) if after else None
        pooled.extend(after)
    return float(np.sqrt(np.mean(pooled))) if pooled else None
