"""Reading a run folder (the contract is :mod:`zfleet.world.rundir`) into a :class:`RunData`.

Besides the arrays, a run says *which run it is*: scenario, law and L1 predictor input (from
the agents' final ``AgentDiag`` in ``metrics.json`` and the resolved ``scenario.toml``), seed,
mode, and the fault events (link faults, crashes, freezes, restarts) the figures mark.
"""

from __future__ import annotations

import fnmatch
import json
import math
import tomllib
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from zfleet.agents.spec import ControllerSpec
from zfleet.world import rundir
from zfleet.world.rundir import AgentStat, Diag, FaultStat, Metric, Traj

__all__ = ["FaultEvent", "RunData", "load_run"]


@dataclass(frozen=True)
class FaultEvent:
    """One fault on the time axis: ``[start, end]`` in sim time (end = start for an instant)."""

    kind: str  # drop | delay | partition | crash | freeze | restart
    start: float
    end: float
    targets: tuple[str, ...]  # vehicle ids it hits (empty: every link it names)
    label: str


@dataclass
class RunData:
    """Everything read from one run folder (arrays follow :mod:`zfleet.world.rundir`)."""

    run_dir: Path
    metrics: dict[str, Any]
    scenario: dict[str, Any] = field(default_factory=dict)  # the resolved scenario.toml
    t: np.ndarray | None = None  # (T,)
    ids: list[str] = field(default_factory=list)
    kinds: list[str] = field(default_factory=list)
    roles: list[str] = field(default_factory=list)
    task: str = ""
    position: np.ndarray | None = None  # (T, N, 3) NED
    desired: np.ndarray | None = None  # (T, N, 3), NaN for leaders
    follower_error: np.ndarray | None = None  # (T, F)
    cruise_z: np.ndarray | None = None  # (N,)
    series: dict[str, np.ndarray] = field(default_factory=dict)  # (T,) time series
    obstacles: np.ndarray = field(default_factory=lambda: np.zeros((0, 5)))
    axes: tuple[int, int] = (0, 1)
    diag: dict[str, np.ndarray] = field(default_factory=dict)  # diagnostics.npz
    problems: list[str] = field(default_factory=list)  # what could not be read

    @property
    def has_trajectories(self) -> bool:
        """True if ``trajectories.npz`` was read and holds samples."""
        return self.t is not None and self.position is not None and len(self.t) > 0

    @property
    def name(self) -> str:
        """Scenario name (from metrics.json), else the run folder's name."""
        return str(
            self.metrics.get(Metric.scenario) or self.scenario.get("name") or self.run_dir.name
        )

    @property
    def t_end(self) -> float:
        """Last recorded sim time (0 without samples)."""
        return float(self.t[-1]) if self.t is not None and len(self.t) else 0.0

    @property
    def leaders(self) -> list[int]:
        """Indices of leader vehicles."""
        return [i for i, r in enumerate(self.roles) if r == "leader"]

    @property
    def followers(self) -> list[int]:
        """Indices of follower vehicles."""
        return [i for i, r in enumerate(self.roles) if r != "leader"]

    @property
    def primary_error(self) -> tuple[str, str]:
        """(series key, axis label) of the task's headline error."""
        if self.task == "containment":
            return Traj.containment_error, "containment error [m]\n(max distance outside hull)"
        return Traj.formation_error, "formation error [m]\n(RMS horizontal)"

    # -- which run is this ---------------------------------------------------------------------
    def _controller(self, vid: str) -> dict[str, Any]:
        """The resolved controller table of vehicle ``vid`` (its own, else the scenario's)."""
        base = dict(self.scenario.get("controller") or {})
        for v in self.scenario.get("vehicles") or ():
            if isinstance(v, dict) and v.get("id") == vid and isinstance(v.get("controller"), dict):
                return {**base, **v["controller"]}
        return base

    def laws(self) -> dict[str, str]:
        """Agent id -> the position law it ran: its final AgentDiag's ``law`` (e.g.
        ``l1/projection``), else the scenario's ``controller.law``."""
        per = self.metrics.get(Metric.per_agent)
        per = per if isinstance(per, dict) else {}
        ids = (
            self.ids
            or [
                str(v.get("id")) for v in self.scenario.get("vehicles") or () if isinstance(v, dict)
            ]
            or list(per)
        )
        out: dict[str, str] = {}
        for vid in ids:
            row = per.get(vid)
            said = row.get(AgentStat.law) if isinstance(row, dict) else None
            out[vid] = (
                str(said) if said else str(self._controller(vid).get("law", ControllerSpec().law))
            )
        return out

    def predictor_inputs(self) -> dict[str, str]:
        """L1 agent id -> what drives its predictor (``controller.predictor_input``)."""
        default = ControllerSpec().predictor_input
        return {
            vid: str(self._controller(vid).get("predictor_input", default))
            for vid, law in self.laws().items()
            if law.startswith("l1")
        }

    @property
    def law(self) -> str:
        """The law in words: ``l1/projection``, or ``l1/projection ×5, baseline ×4``."""
        return _summarise(self.laws().values()) or "unknown"

    @property
    def predictor_input(self) -> str:
        """The L1 predictor input in words, ``n/a`` when no agent ran L1."""
        return _summarise(self.predictor_inputs().values()) or "n/a"

    @property
    def is_l1(self) -> bool:
        """True if any agent ran the L1 law."""
        return any(law.startswith("l1") for law in self.laws().values())

    @property
    def label(self) -> str:
        """Short legend name: law, predictor input (L1), scenario."""
        law = self.law
        if self.is_l1 and self.predictor_input != "n/a":
            law += f" ({self.predictor_input})"
        return f"{law}, {self.name}"

    # -- faults ---------------------------------------------------------------------------------
    def fault_events(self) -> list[FaultEvent]:
        """Link faults (scenario plan and runtime chaos), process faults and restarts, in sim
        time, clipped to the run. A crash is uncontrolled until its agent's restart (crash
        time + its share of ``downtime_s``) or the end of the run."""
        faults = self.metrics.get(Metric.faults)
        if not isinstance(faults, dict):
            return []
        end = self.t_end
        events: list[FaultEvent] = []
        for f in faults.get(FaultStat.injected) or ():
            if not isinstance(f, dict) or f.get("kind") not in ("drop", "delay", "partition"):
                continue
            start = _num(f.get("start"), 0.0)
            dur = _num(f.get("duration"), math.inf)
            if start > end and end > 0:
                continue
            stop = min(start + dur, end) if end > 0 else start + (0 if math.isinf(dur) else dur)
            links = tuple(str(x) for x in f.get("links") or ())
            agents = tuple(str(x) for x in f.get("agents") or ())
            targets = agents or self._link_targets(links)
            what = ", ".join(agents) if agents else ", ".join(links) or "all links"
            kind = str(f["kind"])
            detail = (
                f" {_num(f.get('rate'), 1.0):.0%}"
                if kind == "drop"
                else f" {_num(f.get('delay'), 0.0):g} s"
                if kind == "delay"
                else ""
            )
            events.append(FaultEvent(kind, start, stop, targets, f"{kind}{detail} {what}"))
        downtime = _table(faults, FaultStat.downtime_s)
        restarts = _table(faults, FaultStat.restarts)
        process = [p for p in faults.get(FaultStat.process_faults) or () if isinstance(p, dict)]
        per_target = Counter(str(p.get("target")) for p in process)
        per = _table(self.metrics, Metric.per_agent)
        dt = _num(self.metrics.get(Metric.dt), 0.0)
        for p in process:
            kind, target, t0 = str(p.get("kind")), str(p.get("target")), _num(p.get("t"), 0.0)
            row = _table(per, target)
            ticks = _num(row.get(AgentStat.uncontrolled_ticks), 0.0)
            # a crash lasts the world's uncontrolled ticks of that agent (ground truth);
            # a freeze (token still alive) its downtime
            lost = (
                ticks * dt if kind == "crash" and ticks and dt else _num(downtime.get(target), 0.0)
            )
            share = lost / max(per_target[target], 1)
            back = _num(restarts.get(target), 0.0) > 0 or kind == "freeze"
            t1 = min(t0 + share, end) if back and share > 0 else end
            label = f"{kind} {target}"
            if kind == "crash":
                label += f", restarted after {share:.1f} s" if back else ", not restarted"
            elif kind == "freeze":
                label += f" for {share:.1f} s"
            events.append(FaultEvent(kind, t0, max(t1, t0), (target,), label))
            if kind == "crash" and back:
                events.append(FaultEvent("restart", t1, t1, (target,), f"restart {target}"))
        return events

    def _link_targets(self, links: tuple[str, ...]) -> tuple[str, ...]:
        """Vehicles on either end of ``src->dst`` glob patterns."""
        hit = []
        for vid in self.ids:
            for pattern in links:
                a, _, b = pattern.partition("->")
                if any(fnmatch.fnmatchcase(vid, side.strip() or "*") for side in (a, b)):
                    hit.append(vid)
                    break
        return tuple(hit)


def _table(d: dict[str, Any], key: str) -> dict[str, Any]:
    """``d[key]`` if it is a table (JSON object), else an empty one."""
    v = d.get(key)
    return v if isinstance(v, dict) else {}


def _num(v: Any, default: float) -> float:
    if isinstance(v, int | float) and not isinstance(v, bool):
        return float(v)
    return default


def _summarise(values: Any) -> str:
    """``a`` when all equal, else ``a ×3, b ×2`` (most common first)."""
    counts = Counter(values)
    if not counts:
        return ""
    if len(counts) == 1:
        return next(iter(counts))
    return ", ".join(f"{v} ×{n}" for v, n in counts.most_common())


def _as_str_list(arr: np.ndarray) -> list[str]:
    return [str(x) for x in np.asarray(arr).reshape(-1)]


def _series(npz: Any, key: str, n_t: int, path: Path) -> np.ndarray:
    s = np.asarray(npz[key], dtype=float).reshape(-1)
    if len(s) != n_t:
        raise ValueError(f"{path}: '{key}' has {len(s)} samples, 't' has {n_t}")
    return s


def load_run(run_dir: Path) -> RunData:
    """Read a run folder: ``trajectories.npz``, ``diagnostics.npz``, ``metrics.json`` and
    ``scenario.toml`` (keys and shapes: :mod:`zfleet.world.rundir`).

    A missing file is recorded in :attr:`RunData.problems` (the report shows it); if neither
    trajectories nor metrics exist, or an array has the wrong shape, the error names the file
    and the array.
    """
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        raise FileNotFoundError(f"run folder not found: {run_dir}")
    traj_path, metrics_path = run_dir / rundir.TRAJECTORIES, run_dir / rundir.METRICS
    if not traj_path.exists() and not metrics_path.exists():
        raise FileNotFoundError(
            f"{run_dir} holds neither {rundir.TRAJECTORIES} nor {rundir.METRICS}"
        )

    problems: list[str] = []
    metrics: dict[str, Any] = {}
    if metrics_path.exists():
        try:
            loaded = json.loads(metrics_path.read_text())
        except json.JSONDecodeError as exc:
            raise ValueError(f"{metrics_path}: invalid JSON: {exc}") from exc
        if not isinstance(loaded, dict):
            raise ValueError(f"{metrics_path}: expected a JSON object, got {type(loaded).__name__}")
        metrics = loaded
    else:
        problems.append(f"`{rundir.METRICS}` is missing: no metrics table.")

    scenario: dict[str, Any] = {}
    scen_path = run_dir / rundir.SCENARIO
    if scen_path.exists():
        try:
            scenario = tomllib.loads(scen_path.read_text())
        except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
            problems.append(
                f"`{rundir.SCENARIO}` cannot be read ({exc}): law and predictor "
                "input come from metrics.json only."
            )

    run = RunData(run_dir=run_dir, metrics=metrics, scenario=scenario, problems=problems)
    if not traj_path.exists():
        problems.append(f"`{rundir.TRAJECTORIES}` is missing: no figures.")
        return run
    _read_trajectories(run, traj_path)
    _read_diagnostics(run, run_dir / rundir.DIAGNOSTICS)
    if run.t is not None and len(run.t) == 0:
        problems.append("the run recorded no samples: no figures.")
    return run


def _read_trajectories(run: RunData, path: Path) -> None:
    """trajectories.npz into ``run``; ValueError names the file and the array at fault."""
    try:
        npz = np.load(path, allow_pickle=False)
    except (OSError, ValueError) as exc:
        raise ValueError(f"{path}: cannot read: {exc}") from exc
    with npz:
        t, ids, pos = _required(npz, path)
        n_t, n = len(t), len(ids)
        kinds = _names(npz, Traj.kinds, "auv", n, path)
        roles = _names(npz, Traj.roles, "follower", n, path)
        run.task = (
            str(npz[Traj.task]) if Traj.task in npz.files else str(run.metrics.get(Metric.task, ""))
        )
        if Traj.desired in npz.files:
            run.desired = _shaped(
                npz, Traj.desired, pos.shape, "'position' " + str(pos.shape), path
            )
        for key in (
            Traj.formation_error,
            Traj.containment_error,
            Traj.min_separation,
            Traj.min_clearance,
        ):
            if key in npz.files:
                run.series[key] = _series(npz, key, n_t, path)
        n_f = sum(r.lower() != "leader" for r in roles)
        if Traj.follower_error in npz.files:
            run.follower_error = _shaped(
                npz,
                Traj.follower_error,
                (n_t, n_f),
                f"expected (T, followers) = ({n_t}, {n_f})",
                path,
            )
        if Traj.cruise_z in npz.files:
            run.cruise_z = _per_vehicle_values(npz, Traj.cruise_z, n, path)
        if Traj.obstacles in npz.files:
            run.obstacles = _obstacles(npz, path)
        if Traj.axes in npz.files:
            run.axes = _axes(npz, path)
    run.t, run.ids, run.position = t, ids, pos
    run.kinds = [k.lower() for k in kinds]
    run.roles = [r.lower() for r in roles]


def _required(npz: Any, path: Path) -> tuple[np.ndarray, list[str], np.ndarray]:
    """t, ids and position, consistent with each other."""
    for key in (Traj.t, Traj.ids, Traj.position):
        if key not in npz.files:
            raise ValueError(f"{path}: required array '{key}' is missing")
    t = np.asarray(npz[Traj.t], dtype=float).reshape(-1)
    ids = _as_str_list(npz[Traj.ids])
    pos = np.asarray(npz[Traj.position], dtype=float)
    n_t, n = len(t), len(ids)
    if pos.shape != (n_t, n, 3):
        raise ValueError(
            f"{path}: 'position' has shape {pos.shape}, expected (T, N, 3) = ({n_t}, {n}, 3)"
        )
    return t, ids, pos


def _names(npz: Any, key: str, default: str, n: int, path: Path) -> list[str]:
    """One string per vehicle (kinds, roles); ``default`` for each if the array is absent."""
    vals = _as_str_list(npz[key]) if key in npz.files else [default] * n
    if len(vals) != n:
        raise ValueError(f"{path}: '{key}' has {len(vals)} entries, 'ids' has {n}")
    return vals


def _shaped(npz: Any, key: str, shape: tuple[int, ...], expected: str, path: Path) -> np.ndarray:
    a = np.asarray(npz[key], dtype=float)
    if a.shape != shape:
        raise ValueError(f"{path}: '{key}' has shape {a.shape}, {expected}")
    return a


def _per_vehicle_values(npz: Any, key: str, n: int, path: Path) -> np.ndarray:
    a = np.asarray(npz[key], dtype=float).reshape(-1)
    if len(a) != n:
        raise ValueError(f"{path}: '{key}' has {len(a)} entries, 'ids' has {n}")
    return a


def _obstacles(npz: Any, path: Path) -> np.ndarray:
    """(M, >=5) rows; an older 4-column file gets shape 0 (cylinder)."""
    obstacles = np.asarray(npz[Traj.obstacles], dtype=float)
    if obstacles.size == 0:
        return np.zeros((0, 5))
    if obstacles.ndim != 2 or obstacles.shape[1] < 4:
        raise ValueError(f"{path}: 'obstacles' has shape {obstacles.shape}, expected (M, 5)")
    if obstacles.shape[1] == 4:
        return np.hstack([obstacles, np.zeros((len(obstacles), 1))])
    return obstacles


def _axes(npz: Any, path: Path) -> tuple[int, int]:
    a = np.asarray(npz[Traj.axes]).astype(int).reshape(-1)
    if len(a) != 2 or not all(0 <= v <= 2 for v in a) or a[0] == a[1]:
        raise ValueError(f"{path}: 'axes' = {a.tolist()}, expected two of 0, 1, 2")
    return int(a[0]), int(a[1])


def _read_diagnostics(run: RunData, path: Path) -> None:
    """diagnostics.npz is optional (older run folders): a bad one is a problem, not an error."""
    if not path.exists():
        return
    n = len(run.ids)
    try:
        with np.load(path, allow_pickle=False) as npz:
            arrays = {k: npz[k] for k in npz.files}
    except (OSError, ValueError) as exc:
        run.problems.append(f"`{rundir.DIAGNOSTICS}` cannot be read ({exc}): no input or L1 plots.")
        return
    # key -> (number of axes, the one that counts vehicles)
    expect = {
        Diag.inputs: (3, 1),
        Diag.diag: (3, 1),
        Diag.tracking_ms: (2, 1),
        Diag.input_names: (2, 0),
    }
    for key, (ndim, axis) in expect.items():
        a = arrays.get(key)
        if a is not None and (a.ndim != ndim or a.shape[axis] != n):
            run.problems.append(
                f"`{rundir.DIAGNOSTICS}`: '{key}' has shape {a.shape}, "
                f"expected {ndim} axes, axis {axis} the N = {n} vehicles: "
                "ignored."
            )
            arrays.pop(key)
    for a_key, t_key in ((Diag.inputs, Diag.input_t), (Diag.diag, Diag.diag_t)):
        a, t = arrays.get(a_key), arrays.get(t_key)
        if a is not None and (t is None or len(t) != len(a)):
            run.problems.append(
                f"`{rundir.DIAGNOSTICS}`: '{a_key}' has {len(a)} rows, "
                f"'{t_key}' {0 if t is None else len(t)}: ignored."
            )
            arrays.pop(a_key)
    run.diag = arrays
