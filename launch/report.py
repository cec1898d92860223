"""Run report: ``report.md`` and its figures from a run folder written by the world server.

The header says which run this is (scenario, law, L1 predictor input, seed, mode), then when
the run settled, the errors after settling and over the fixed scoring window side by side, the
fault events in words, the per-agent tables and the figures of :mod:`zfleet.launch.plots`.
Reading the folder is :mod:`zfleet.launch.rundata`, its contract :mod:`zfleet.world.rundir`;
comparing two runs is :mod:`zfleet.launch.compare`; the command line is ``zfleet report``
(``launch/cli.py``).
"""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Any

from zfleet.world import rundir
from zfleet.world.outputs import write_text
from zfleet.world.rundir import AgentStat, FaultStat, Metric

from .plots import FIGURES
from .rundata import RunData, load_run

__all__ = ["ERROR_PAIRS", "write_report"]

# (label, metric after settling, metric over the fixed window): the errors scored both ways
ERROR_PAIRS: tuple[tuple[str, str, str], ...] = (
    ("formation error, RMS", Metric.formation_rms_m, Metric.formation_rms_window_m),
    (
        "containment error, max",
        Metric.containment_error_max_m,
        Metric.containment_error_max_window_m,
    ),
    (
        "tracking error (own desired point), RMS",
        Metric.tracking_rms_m,
        Metric.tracking_rms_window_m,
    ),
    ("altitude / depth error, RMS", Metric.z_rms_m, Metric.z_rms_window_m),
)
# shown elsewhere in the report, not in the metrics table
SHOWN_APART = frozenset(
    {
        Metric.per_agent,
        Metric.faults,
        Metric.scenario,
        Metric.mode,
        Metric.seed,
        Metric.task,
        Metric.complete,
        Metric.settled,
        Metric.settling_time_s,
        Metric.settle_threshold_m,
        Metric.window_start_s,
        *(k for _, a, b in ERROR_PAIRS for k in (a, b)),
    }
)
PER_AGENT_APART = frozenset(
    {AgentStat.kind, AgentStat.role, AgentStat.law, AgentStat.counters, AgentStat.controller}
)


# --------------------------------------------------------------------------------------------
# Formatting


def unit(key: str) -> str:
    """Unit of a metric from its name's suffix (``ticks_per_s`` is a rate, 1/s)."""
    if key.endswith("_per_s"):
        return "1/s"
    units = (
        ("_m", "m"),
        ("_s", "s"),
        ("_mps", "m/s"),
        ("_hz", "Hz"),
        ("_ms", "ms"),
        ("_us", "µs"),
        ("_deg", "deg"),
        ("_rad", "rad"),
    )
    for suffix, u in units:
        if key.endswith(suffix):
            return u
    return ""


def fmt(v: Any) -> str:
    """A value for a markdown cell: numbers to 4 significant digits, None as an em dash,
    dicts as ``k=v`` lists (never Python reprs)."""
    if v is None:
        return "—"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "NaN"
        if math.isinf(v):
            return "∞" if v > 0 else "−∞"
        if v != 0 and (abs(v) >= 1e5 or abs(v) < 1e-3):
            return f"{v:.3e}"
        return f"{v:.4g}"
    if isinstance(v, dict):
        return ", ".join(f"{k}={fmt(x)}" for k, x in v.items()) or "—"
    if isinstance(v, list | tuple):
        return "; ".join(fmt(x) for x in v) or "—"
    return str(v).replace("|", "\\|").replace("\n", " ")


def flatten(d: dict[str, Any], prefix: str = "") -> list[tuple[str, Any]]:
    """Nested dict -> [(dotted key, value)]."""
    out: list[tuple[str, Any]] = []
    for k, v in d.items():
        name = f"{prefix}{k}"
        if isinstance(v, dict):
            out.extend(flatten(v, f"{name}."))
        else:
            out.append((name, v))
    return out


def metrics_rows(metrics: dict[str, Any]) -> list[tuple[str, Any]]:
    """Every metric of metrics.json as (dotted key, value), per_agent left out."""
    return flatten({k: v for k, v in metrics.items() if k != Metric.per_agent})


def _seconds(v: Any) -> str:
    return "∞" if isinstance(v, float) and math.isinf(v) else f"{fmt(v)} s"


# --------------------------------------------------------------------------------------------
# Sections


def header_table(run: RunData, base: Path | None = None) -> list[str]:
    """Scenario, law, predictor input, seed, mode, task, vehicles: which run this is."""
    scen = run.run_dir / rundir.SCENARIO
    name = f"`{run.name}`"
    if scen.exists():
        rel = Path(os.path.relpath(scen, base or run.run_dir)).as_posix()
        name += f" ([{rundir.SCENARIO}]({rel}))"
    cells = [
        ("scenario", name),
        ("law", f"`{run.law}`"),
        ("predictor input", f"`{run.predictor_input}`"),
        ("seed", fmt(run.metrics.get(Metric.seed, run.scenario.get("seed")))),
        ("mode", fmt(run.metrics.get(Metric.mode))),
        ("task", run.task or fmt(None)),
    ]
    if run.ids:
        cells.append(("vehicles", f"{len(run.leaders)} leaders, {len(run.followers)} followers"))
    return [
        "| " + " | ".join(k for k, _ in cells) + " |",
        "|" + "---|" * len(cells),
        "| " + " | ".join(v for _, v in cells) + " |",
    ]


def settling_lines(run: RunData) -> list[str]:
    """When the run settled, in words ("settled" = stayed in the band until the end)."""
    m = run.metrics
    if Metric.settled not in m and Metric.settling_time_s not in m:
        return []
    thr = m.get(Metric.settle_threshold_m)
    band = f"{fmt(thr)} m" if thr is not None else "the settling band"
    what = "formation and containment errors" if run.task == "containment" else "formation error"
    ts = m.get(Metric.settling_time_s)
    end = fmt(m.get(Metric.sim_time_s, run.t_end))
    if m.get(Metric.settled) and ts is not None:
        return [
            f"**Settled at t = {fmt(ts)} s**: from then to the end of the run (t = {end} s) "
            f"the {what} stayed at or below {band} (`settled`, `settling_time_s`, "
            "`settle_threshold_m`)."
        ]
    return [
        f"**Not settled**: the {what} did not stay at or below {band} until the end "
        f"(t = {end} s); the after-settling metrics cover the last quarter of the run "
        "(`settled`, `settle_threshold_m`)."
    ]


def error_table(run: RunData) -> list[str]:
    """The headline errors after settling and over the fixed window, side by side."""
    m = run.metrics
    w0 = m.get(Metric.window_start_s)
    rows = [(label, a, b) for label, a, b in ERROR_PAIRS if a in m or b in m]
    if not rows:
        return []
    head = f"fixed window t ≥ {fmt(w0)} s" if w0 is not None else "fixed window"
    note = " (`window_start_s`)" if w0 is not None else ""
    lines = [
        f"Fixed window: t ≥ {fmt(w0)} s{note}.",
        "",
        f"| error | after settling | {head} | unit |",
        "|---|---:|---:|---|",
    ]
    lines += [
        f"| {label} (`{a}`, `{b}`) | {fmt(m.get(a))} | {fmt(m.get(b))} | {unit(a)} |"
        for label, a, b in rows
    ]
    if w0 is not None and run.t_end and w0 > run.t_end:
        lines += [
            "",
            f"The run ended (t = {fmt(run.t_end)} s) before the window starts: no window metrics.",
        ]
    return lines


def fault_lines(run: RunData) -> list[str]:
    """The faults section in words: events with times, then the counts."""
    faults = run.metrics.get(Metric.faults)
    if not isinstance(faults, dict):
        return []
    lines = [
        f"- {ev.label}: t = {fmt(ev.start)} s"
        + (f" to {fmt(ev.end)} s" if ev.end > ev.start else "")
        for ev in run.fault_events()
    ]
    for f in faults.get(FaultStat.injected) or ():
        if isinstance(f, dict) and f.get("kind") in ("crash", "freeze"):
            lines.append(
                f"- planned: {f.get('kind')} {', '.join(f.get('agents') or ())} at "
                f"t = {fmt(f.get('start'))} s"
            )
    counts = [
        (k, v)
        for k, v in faults.items()
        if k not in (FaultStat.injected, FaultStat.process_faults) and v not in (None, {}, [])
    ]
    for k, v in counts:
        suffix = " s" if k.endswith("_s") and not isinstance(v, dict) else ""
        if isinstance(v, dict):
            v = ", ".join(f"{a} {fmt(x)}{' s' if k.endswith('_s') else ''}" for a, x in v.items())
        lines.append(f"- {k.removesuffix('_s').replace('_', ' ')}: {fmt(v)}{suffix}")
    return lines if any(faults.get(k) for k in faults) else []


def _columns(per: dict[str, Any], part: str | None) -> list[str]:
    cols: list[str] = []
    for vals in per.values():
        if not isinstance(vals, dict):
            continue
        src = vals if part is None else vals.get(part)
        if not isinstance(src, dict):
            continue
        for k, _v in flatten(src):
            if (part is None and k.split(".")[0] in PER_AGENT_APART) or k in cols:
                continue
            cols.append(k)
    return cols


def per_agent_tables(run: RunData) -> list[str]:
    """Per agent: one vehicle column (kind, role, law, once), the metrics; the controller
    internals and counters in their own tables (counters zero for everyone left out)."""
    per = run.metrics.get(Metric.per_agent)
    if not isinstance(per, dict) or not per:
        return []
    info = dict(zip(run.ids, zip(run.kinds, run.roles, strict=True), strict=True))
    laws = run.laws()
    out: list[str] = []
    for part, title in (
        (None, "Per agent"),
        (AgentStat.controller, "Controller internals at the end (AgentDiag.controller)"),
        (AgentStat.counters, "Agent counters (AgentDiag.counters; all-zero omitted)"),
    ):
        cols = _columns(per, part)
        rows = {
            aid: dict(flatten(v if part is None else v.get(part) or {}))
            for aid, v in per.items()
            if isinstance(v, dict)
        }
        if part == AgentStat.counters:
            cols = [c for c in cols if any(r.get(c) not in (None, 0) for r in rows.values())]
        if not cols:
            continue
        head = ["agent", "vehicle", *[f"{c} [{unit(c)}]" if unit(c) else c for c in cols]]
        lines = [f"### {title}", "", "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
        for aid, flat in rows.items():
            kind, role = info.get(
                aid, (str(per[aid].get(AgentStat.kind, "")), str(per[aid].get(AgentStat.role, "")))
            )
            law = laws.get(aid, per[aid].get(AgentStat.law, ""))
            who = f"{kind.upper()} {role}, {law}".strip(", ")
            lines.append(
                "| " + " | ".join([f"`{aid}`", who, *[fmt(flat.get(c)) for c in cols]]) + " |"
            )
        out += [*lines, ""]
    return out


def banner(run: RunData) -> list[str]:
    """Warnings above everything: an incomplete run, files that could not be read."""
    lines: list[str] = []
    if run.metrics.get(Metric.complete) is False:
        reason = run.metrics.get(Metric.failure)
        lines.append(
            "> **⚠ INCOMPLETE RUN** — metrics.json says `complete: false`: the run stopped before "
            "the scenario's end, so the metrics cover only the recorded part."
            + (f" Reason: {fmt(reason)}." if reason else "")
        )
    lines += [f"> **⚠ {p}**" for p in run.problems]
    return [*lines, ""] if lines else []


def write_report(run_dir: Path, figures: bool = True) -> Path:
    """Write ``report.md`` and the figures of :data:`FIGURES` that apply into ``run_dir``.

    Returns the path of ``report.md``. A run without ``trajectories.npz`` still gets a report
    (metrics only, with a banner saying what is missing); a run without ``metrics.json`` gets
    figures and a banner. Figures that do not apply (no L1 agent, no diagnostics) are left out
    and a stale one from an earlier report is removed. ``figures=False`` writes the markdown
    only (figures of an earlier report stay, and stay linked).
    """
    run_dir = Path(run_dir)
    run = load_run(run_dir)
    shown = _draw_figures(run, figures)
    md: list[str] = [f"# zfleet run report: {run.name}", "", *banner(run)]
    md += [*header_table(run), "", f"Run folder: `{run_dir}`", ""]
    md += [*settling_lines(run), ""]
    errors = error_table(run)
    if errors:
        md += [
            "## Errors: after settling and over the fixed window",
            "",
            *errors,
            "",
            "After settling: from `settling_time_s` (or the last quarter if not settled); "
            "window: from `metrics.window_start` of the scenario, the same for every run, "
            "so two runs compare over the same time.",
            "",
        ]
    faults = fault_lines(run)
    if faults:
        md += ["## Faults", "", *faults, ""]
    rows = [(k, v) for k, v in metrics_rows(run.metrics) if k.split(".")[0] not in SHOWN_APART]
    if rows:
        md += ["## Other metrics", "", "| metric | value | unit |", "|---|---:|---|"]
        md += [f"| `{k}` | {fmt(v)} | {unit(k)} |" for k, v in rows]
        md.append("")
    per = per_agent_tables(run)
    if per:
        md += ["## Per agent (`per_agent`)", "", *per]
    md += figures_section(shown)
    path = run_dir / rundir.REPORT
    write_text(path, "\n".join(md))
    return path


def _draw_figures(run: RunData, draw: bool) -> list[tuple[str, str]]:
    """(file, caption) of the figures of :data:`~zfleet.launch.plots.FIGURES` the report
    shows: drawn now (``draw``; a stale one that no longer applies is removed), else those an
    earlier report left."""
    shown: list[tuple[str, str]] = []
    for fname, caption, maker in FIGURES:
        path = run.run_dir / fname
        if not draw:
            if path.exists():
                shown.append((fname, caption))
            continue
        if run.has_trajectories and maker(run, path) is not None:
            shown.append((fname, caption))
        else:
            path.unlink(missing_ok=True)
    return shown


def figures_section(shown: list[tuple[str, str]]) -> list[str]:
    """The figures, each under its caption, and the legend in words."""
    if not shown:
        return []
    md = ["## Figures", ""]
    for fname, caption in shown:
        md += [f"### {caption}", "", f"![{caption}]({fname})", ""]
    return md + [
        "Map view: East (y) to the right, North (x) up. UAVs in warm colours (▲), AUVs in "
        "cool colours (●); hollow marker = start, filled = end. The formation links or the "
        "leaders' hull are drawn at four instants, fainter for earlier ones. In 3D the "
        "altitude is −z (NED): UAVs above the water surface, AUVs below. Faults: link "
        "faults shaded amber on time plots and underlaid on the affected trajectories; "
        "crash ✖ (red, uncontrolled time shaded), freeze ◆ (blue), restart ✚ (green). The "
        "grey band from the dash-dotted line is the fixed scoring window.",
        "",
    ]
