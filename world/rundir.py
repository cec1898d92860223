"""The run-folder contract: the file names, the npz array names and the metrics.json fields the
world and the launcher write and the readers (``launch/rundata.py``, report, compare, plots)
read. One definition: writers and readers use these names, never the strings
(``tests/test_report.py`` checks a recorded run folder holds exactly them). It lives in
``world`` because the world must not import ``launch``.

Each key set is a :class:`~enum.StrEnum` whose member names are the keys
(``Traj.position == "position"``), with a table of what each means.

Shapes: T recorded ticks, N vehicles, F followers, M obstacles, U the widest actuator input,
D diagnostics samples (the agents' periodic ``AgentDiag``, 1 per ``DIAG_EVERY`` ticks), S whole
seconds of sim time.
"""

from __future__ import annotations

from enum import StrEnum, auto

# -- files ------------------------------------------------------------------------------------
TRAJECTORIES = "trajectories.npz"
DIAGNOSTICS = "diagnostics.npz"
METRICS = "metrics.json"
SCENARIO = "scenario.toml"  # the resolved scenario (launch.scenario.to_toml)
REPORT = "report.md"
PIDS = "pids.json"  # process name -> pid of every child the launcher started
PARTIAL = "PARTIAL"  # present: the folder's files are incomplete; its first line says why
SAMPLES_SPOOL = ".samples.f8"  # the recording while the run lasts (removed once written)
INPUTS_SPOOL = ".inputs.f8"


class Traj(StrEnum):
    """The arrays of trajectories.npz."""

    t = auto()
    ids = auto()
    kinds = auto()
    roles = auto()
    task = auto()
    position = auto()
    velocity = auto()
    euler = auto()
    desired = auto()
    follower_error = auto()
    formation_error = auto()
    containment_error = auto()
    min_separation = auto()
    clearance = auto()
    min_clearance = auto()
    obstacles = auto()
    axes = auto()
    cruise_z = auto()


TRAJECTORY_KEYS: dict[Traj, str] = {
    Traj.t: "(T,) sim time [s]",
    Traj.ids: "(N,) vehicle ids",
    Traj.kinds: "(N,) uav | auv",
    Traj.roles: "(N,) leader | follower",
    Traj.task: "() formation | containment",
    Traj.position: "(T, N, 3) NED position [m]",
    Traj.velocity: "(T, N, 3) NED velocity [m/s]",
    Traj.euler: "(T, N, 3) roll, pitch, yaw [rad]",
    Traj.desired: "(T, N, 3) desired point [m], NaN for leaders",
    Traj.follower_error: "(T, F) |p - p_d| per follower in metrics.axes [m]",
    Traj.formation_error: "(T,) RMS of follower_error [m]",
    Traj.containment_error: "(T,) largest follower distance outside the leaders' hull [m]",
    Traj.min_separation: "(T,) smallest distance between two vehicles [m]",
    Traj.clearance: "(T, N) distance to the nearest obstacle surface [m]",
    Traj.min_clearance: "(T,) smallest clearance [m]",
    Traj.obstacles: "(M, >=5) rows [x, y, z, radius, shape (0 cylinder, 1 sphere), ...]",
    Traj.axes: "(2,) the position components formation / containment count in",
    Traj.cruise_z: "(N,) NED z each vehicle should hold, NaN if none [m]",
}


class Diag(StrEnum):
    """The arrays of diagnostics.npz (what the agents and the world said besides positions)."""

    input_t = auto()
    inputs = auto()
    input_names = auto()
    diag_t = auto()
    diag_keys = auto()
    diag = auto()
    tracking_ms = auto()


DIAGNOSTIC_KEYS: dict[Diag, str] = {
    Diag.input_t: "(T,) sim time of each input row [s]",
    Diag.inputs: "(T, N, U) actuator input the world took for the tick (commanded, held or "
    "idle; the plant applies it tau later), NaN-padded past a model's width",
    Diag.input_names: "(N, U) name [unit] of each input component, '' past a model's width",
    Diag.diag_t: "(D,) sim time of each diagnostics sample [s]",
    Diag.diag_keys: "(K,) controller diagnostic names (e.g. l1_sigma_hat_norm)",
    Diag.diag: "(D, N, K) controller diagnostics per agent, NaN where not reported",
    Diag.tracking_ms: "(S, N) mean squared distance to the own desired point per second [m^2]",
}


class Metric(StrEnum):
    """The top-level fields of metrics.json."""

    # the run: which one, how far it got
    scenario = auto()
    task = auto()
    mode = auto()
    seed = auto()
    dt = auto()
    complete = auto()
    failure = auto()
    ticks = auto()
    sim_time_s = auto()
    wall_time_s = auto()
    realtime_factor = auto()
    ticks_per_s = auto()
    # the scores (world/recorder.py): after settling, and over the fixed window
    formation_rms_m = auto()
    containment_error_max_m = auto()
    min_separation_m = auto()
    min_clearance_m = auto()
    settling_time_s = auto()
    settled = auto()
    settle_threshold_m = auto()
    collisions = auto()
    z_rms_m = auto()
    tracking_rms_m = auto()
    window_start_s = auto()
    formation_rms_window_m = auto()
    containment_error_max_window_m = auto()
    z_rms_window_m = auto()
    tracking_rms_window_m = auto()
    # counters of the world server
    late_commands = auto()
    decode_errors = auto()
    rejected = auto()
    overrun_ticks = auto()
    # sections: FaultStat, SafetyStat, AgentStat per agent id
    faults = auto()
    safety = auto()
    per_agent = auto()


class FaultStat(StrEnum):
    """metrics.json ``faults``: what was injected and what it cost."""

    injected = auto()  # the link / process faults of the plan and of runtime chaos
    dropped_messages = auto()
    held_commands = auto()
    uncontrolled_ticks = auto()
    downtime_s = auto()  # agent id -> uncontrolled ticks x dt
    holds = auto()  # ticks the world held at for process faults
    lost_agents = auto()
    process_faults = auto()  # executed by the launcher: {kind, target, t}
    restarts = auto()  # agent id -> restarts (the launcher's)


class SafetyStat(StrEnum):
    """metrics.json ``safety``: the agents' obstacle safety filter (agents/safety.py)."""

    active_ticks = auto()
    held_ticks = auto()
    infeasible_ticks = auto()
    held_agents = auto()


class AgentStat(StrEnum):
    """metrics.json ``per_agent.<id>``: one agent's scores and counters (a row holds those
    that apply: a leader has no follower error, an agent that never reported no law)."""

    kind = auto()
    role = auto()
    law = auto()
    final_error_m = auto()
    rms_error_after_settling_m = auto()
    rms_error_window_m = auto()
    z_rms_after_settling_m = auto()
    z_rms_window_m = auto()
    tracking_rms_m = auto()
    tracking_rms_window_m = auto()
    path_length_m = auto()
    min_clearance_m = auto()
    late_commands = auto()
    commands = auto()
    uncontrolled_ticks = auto()
    downtime_s = auto()
    fault_held_commands = auto()
    counters = auto()  # AgentDiag.counters
    controller = auto()  # AgentDiag.controller (the law's internals at the end)


# AgentDiag.controller keys of the L1 law that the report plots (agents/l1.py diagnostics)
L1_ESTIMATES: dict[str, str] = {
    "l1_sigma_hat_norm": "|sigma_hat| [m/s^2]",
    "l1_omega_hat_mean": "omega_hat (mean of axes)",
    "l1_omega_hat_min": "omega_hat (min of axes)",
    "l1_u_ad_norm": "|u_ad| [m/s^2]",
    "l1_pred_err_pos": "|x_hat - x| position [m]",
}
