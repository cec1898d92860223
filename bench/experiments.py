"""Controller and network experiments (issues 4 and 7): ``python -m bench.experiments``.

A. L1 vs baseline on the six built-in scenarios;
B. actuator-delay sweep tau in {0, 0.05, 0.1, 0.2} s on containment-disturbed, L1 vs baseline;
C. degradation: formation RMS and containment error vs drop rate on the agents' shared-state
   links (0, 10, 30, 50, 70 %), L1 vs baseline, as a table and docs/degradation.png;
S. the six scenarios x {l1, baseline} x seeds 1..N (``--seeds N``, default 3): fixed-window
   formation RMS / containment error, min clearance, collisions, in their own section of
   docs/EXPERIMENTS.md (``--only S`` runs just these and leaves the rest of the doc as it is).

Every run is a real `zfleet run` (lock-step, real models); results are appended to
runs/experiments.json as they come, so an interrupted sweep keeps what it measured.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
SIX = [
    "formation",
    "formation-disturbed",
    "formation-obstacles",
    "containment",
    "containment-disturbed",
    "containment-obstacles",
]
LAWS = ["baseline", "l1"]
TAUS = [0.0, 0.05, 0.1, 0.2]
RATES = [0.0, 0.1, 0.3, 0.5, 0.7]
KEYS = [
    "tracking_rms_m",
    "formation_rms_m",
    "containment_error_max_m",
    "z_rms_m",
    "tracking_rms_window_m",
    "formation_rms_window_m",
    "z_rms_window_m",
    "settling_time_s",
    "min_separation_m",
    "collisions",
    "late_commands",
    "realtime_factor",
]
# set S: scored over the fixed window only, so the laws and seeds share one window
SEED_KEYS = [
    "formation_rms_window_m",
    "containment_error_max_window_m",
    "min_clearance_m",
    "collisions",
]
SEEDS_BEGIN, SEEDS_END = "<!-- set S: begin -->", "<!-- set S: end -->"
SCORING = [
    "How runs are scored (metrics.json, `zfleet.world.recorder`): `*_m` errors are taken after "
    "each run's own settling time (`settling_time_s`: from then to the end of the run the "
    "formation / containment error stays within `settle_threshold_m`; not settled: the last "
    "quarter); `*_window_m` errors over the fixed window t >= `metrics.window_start` (default "
    "10 s), the same for every run of a scenario, so two laws are compared over the same time. "
    "Ratios are L1 / baseline: below 1, L1 has the smaller error. `zfleet compare L1_RUN "
    "BASELINE_RUN` prints the same direction (L1 over the other law) and says so.",
    "",
]
AGENT_LINKS = ["uav*->auv*", "auv*->auv*", "uav*->uav*", "auv*->uav*"]


def run(scenario: str, law: str, duration: float, extra: list[str]) -> dict[str, Any]:
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "run"
        cmd = [
            sys.executable,
            "-m",
            "zfleet.launch.cli",
            "run",
            scenario,
            "--controller",
            law,
            "--duration",
            str(duration),
            "--out",
            str(out),
            "--no-report",
            *extra,
        ]
        t0 = time.monotonic()
        r = subprocess.run(cmd, capture_output=True, text=True, timeout=1800)
        m = (
            json.loads((out / "metrics.json").read_text())
            if (out / "metrics.json").exists()
            else {}
        )
        return {
            "scenario": scenario,
            "law": law,
            "duration": duration,
            "extra": extra,
            "code": r.returncode,
            "wall_s": time.monotonic() - t0,
            **{k: m.get(k) for k in (*KEYS, *SEED_KEYS, "window_start_s")},
            "dropped": (m.get("faults") or {}).get("dropped_messages"),
        }


def plan(duration: float, seeds: int = 3) -> list[tuple[str, str, str, list[str]]]:
    jobs: list[tuple[str, str, str, list[str]]] = []
    for seed in range(1, seeds + 1):
        for sc in SIX:
            for law in ("l1", "baseline"):
                # all agents in one process on one session: the cheapest launch, same physics
                jobs.append(
                    (
                        f"S seed={seed}",
                        sc,
                        law,
                        ["--seed", str(seed), "--agents-per-process", "16", "--share-session"],
                    )
                )
    for sc in SIX:
        for law in [*LAWS, "pid"]:
            jobs.append(("A", sc, law, []))
    for tau in TAUS:
        for law in LAWS:
            sets = []
            for vid in ("uav1", "uav2", "uav3", "uav4", "auv1", "auv2", "auv3", "auv4", "auv5"):
                sets += ["--set", f"vehicles.{vid}.tau={tau}"]
            jobs.append((f"B tau={tau}", "containment-disturbed", law, sets))
    for rate in RATES:
        for law in LAWS:
            f = tempfile.NamedTemporaryFile("w", suffix=".toml", delete=False)
            links = ", ".join(f'"{x}"' for x in AGENT_LINKS)
            f.write(
                f'extends = "containment"\nname = "containment-drop-{rate}"\n'
                f'[[faults]]\nkind = "drop"\nlinks = [{links}]\nrate = {rate}\n'
                f"start = 0.0\n"
                if rate > 0
                else 'extends = "containment"\n'
            )
            f.close()
            jobs.append((f"C rate={rate}", f.name, law, []))
    return jobs


def _key(label: str, scenario: str, law: str) -> tuple[str, str, str]:
    """What identifies a run across sweeps (sets B and C: the label; A and S: the scenario)."""
    return label, scenario if label == "A" or label.startswith("S") else "", law


def fmt(v: Any) -> str:
    if v is None:
        return "—"
    return f"{v:.3g}" if isinstance(v, float) else str(v)


def report(results: list[dict[str, Any]]) -> list[str]:
    out = [
        "# Experiments: L1 vs baseline, delay sweep, degradation under loss",
        "",
        "Command: `.venv/bin/python -m bench.experiments` (lock-step, real models, "
        f"{results[0]['duration'] if results else '?'} s sim per run).",
        "",
        *SCORING,
    ]
    head = ["set", "scenario", "law", *KEYS, "dropped msgs", "exit"]
    out.append("| " + " | ".join(head) + " |")
    out.append("|" + "|".join(["---"] * 3 + ["---:"] * (len(head) - 3)) + "|")
    order = {law: i for i, law in enumerate(["baseline", "pid", "l1"])}
    seeded = [r for r in results if r["set"].startswith("S")]
    results = sorted(
        [r for r in results if not r["set"].startswith("S")],
        key=lambda r: (
            r["set"][0],
            r["set"],
            SIX.index(r["scenario"]) if r["scenario"] in SIX else 0,
            order.get(r["law"], 9),
        ),
    )
    for r in results:
        name = "containment (generated)" if r["scenario"].endswith(".toml") else r["scenario"]
        out.append(
            "| "
            + " | ".join(
                [
                    r["set"],
                    name,
                    r["law"],
                    *(fmt(r.get(k)) for k in KEYS),
                    fmt(r["dropped"]),
                    str(r["code"]),
                ]
            )
            + " |"
        )
    return out + [""] + ratios(results) + seeds_section(seeded)


def seeds_section(results: list[dict[str, Any]]) -> list[str]:
    """Set S as a markdown section between :data:`SEEDS_BEGIN` / :data:`SEEDS_END`: one row
    per scenario, law and seed, then the mean over the seeds per scenario and law."""
    results = [r for r in results if r["set"].startswith("S")]
    if not results:
        return []
    seeds = sorted({int(r["set"].split("=")[1]) for r in results})
    dur = results[0]["duration"]
    window = results[0].get("window_start_s")
    out = [
        SEEDS_BEGIN,
        f"## The six paper scenarios: L1 (default) and baseline, {len(seeds)} seeds",
        "",
        f"Command: `nice -n 10 .venv/bin/python -m bench.experiments --only S --seeds "
        f"{len(seeds)} --duration {dur:g}` (lock-step, real models, {dur:g} s sim per run, "
        f"seeds {', '.join(map(str, seeds))} via `--seed`). Every error here is over the "
        f"fixed window t >= {window if window is not None else '?'} s "
        "(`*_window_m` of metrics.json), the same for both laws and all seeds; min "
        "clearance is to the nearest obstacle surface over the whole run (—: the scenario has "
        "no obstacles; containment error —: a formation task); collisions count entries "
        "into an obstacle. Every agent of a run in one process on a shared "
        "session (`--agents-per-process 16 --share-session`).",
        "",
        "| scenario | law | seed | " + " | ".join(SEED_KEYS) + " | exit |",
        "|---|---|---:|" + "---:|" * (len(SEED_KEYS) + 1),
    ]
    key = {s: i for i, s in enumerate(SIX)}
    rows = sorted(
        results,
        key=lambda r: (key.get(r["scenario"], 9), r["law"] != "l1", int(r["set"].split("=")[1])),
    )
    for r in rows:
        out.append(
            f"| {r['scenario']} | {r['law']} | {r['set'].split('=')[1]} | "
            + " | ".join(fmt(r.get(k)) for k in SEED_KEYS)
            + f" | {r['code']} |"
        )
    out += [
        "",
        "Mean over the seeds (collisions: the sum; min clearance: the minimum):",
        "",
        "| scenario | law | runs | " + " | ".join(SEED_KEYS) + " |",
        "|---|---|---:|" + "---:|" * len(SEED_KEYS),
    ]
    for sc in SIX:
        for law in ("l1", "baseline"):
            group = [r for r in rows if r["scenario"] == sc and r["law"] == law]
            if not group:
                continue
            cells = []
            for k in SEED_KEYS:
                vals = [r[k] for r in group if r.get(k) is not None]
                agg = (
                    (
                        sum(vals)
                        if k == "collisions"
                        else min(vals)
                        if k == "min_clearance_m"
                        else sum(vals) / len(vals)
                    )
                    if vals
                    else None
                )
                cells.append(fmt(agg))
            out.append(f"| {sc} | {law} | {len(group)} | " + " | ".join(cells) + " |")
    return [*out, "", SEEDS_END, ""]


def splice(doc: str, section: list[str]) -> str:
    """``doc`` with its set-S section replaced by ``section`` (inserted before the first
    ``## Reading`` heading, else appended, when it has none)."""
    text = "\n".join(section)
    if SEEDS_BEGIN in doc and SEEDS_END in doc:
        a = doc.index(SEEDS_BEGIN)
        b = doc.index(SEEDS_END) + len(SEEDS_END)
        return doc[:a] + text.rstrip("\n") + doc[b:]
    at = doc.find("\n## Reading")
    if at < 0:
        return doc.rstrip("\n") + "\n\n" + text
    return doc[: at + 1] + text + "\n" + doc[at + 1 :]


RATIO_KEYS = (
    "tracking_rms_m",
    "formation_rms_m",
    "z_rms_m",
    "tracking_rms_window_m",
    "formation_rms_window_m",
    "z_rms_window_m",
)


def ratios(results: list[dict[str, Any]]) -> list[str]:
    """L1 / baseline ratios of tracking RMSE and formation RMS per scenario (sets A and B),
    after settling and over the fixed window."""
    by = {(r["set"], r["scenario"], r["law"]): r for r in results}
    out = [
        "L1 / baseline, same scenario and seed (below 1: L1 better):",
        "",
        "| set | scenario | " + " | ".join(f"{k} L1/baseline" for k in RATIO_KEYS) + " |",
        "|---|---|" + "---:|" * len(RATIO_KEYS),
    ]
    for (label, sc, law), r in by.items():
        base = by.get((label, sc, "baseline"))
        if law != "l1" or base is None or label.startswith("C"):
            continue
        cells = []
        for k in RATIO_KEYS:
            a, b = r.get(k), base.get(k)
            cells.append(f"{a / b:.2f}" if a is not None and b else "—")
        out.append(f"| {label} | {sc} | " + " | ".join(cells) + " |")
    return out + [""]


def plot(results: list[dict[str, Any]], path: Path) -> None:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(9, 3.8), dpi=120)
    FigureCanvasAgg(fig)
    axes = fig.subplots(1, 2)
    for law, style in (("baseline", "o--"), ("l1", "s-")):
        rows = sorted(
            (float(r["set"].split("=")[1]), r)
            for r in results
            if r["set"].startswith("C") and r["law"] == law
        )
        if not rows:
            continue
        x = [100 * a for a, _ in rows]
        axes[0].plot(x, [r["formation_rms_m"] for _, r in rows], style, label=law)
        axes[1].plot(x, [r["containment_error_max_m"] for _, r in rows], style, label=law)
    for ax, title in zip(
        axes,
        ("formation RMS after settling [m]", "containment error max after settling [m]"),
        strict=True,
    ):
        ax.set_xlabel("drop rate on agent-to-agent links [%]")
        ax.set_title(title, fontsize=10)
        ax.grid(alpha=0.3)
        ax.legend()
    fig.suptitle("containment: degradation under message loss (lock-step, seeded drops)")
    fig.tight_layout()
    fig.savefig(path)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--duration", type=float, default=30.0)
    ap.add_argument("--only", help="run only sets starting with this letter (A, B, C or S)")
    ap.add_argument("--seeds", type=int, default=3, help="seeds of set S (1..N)")
    ap.add_argument("--laws", help="run only these laws, comma-separated (e.g. pid)")
    ap.add_argument(
        "--report-only",
        action="store_true",
        help="run nothing: rewrite docs/EXPERIMENTS.md from runs/experiments.json",
    )
    args = ap.parse_args()
    store = ROOT / "runs" / "experiments.json"
    store.parent.mkdir(exist_ok=True)
    laws = set(args.laws.split(",")) if args.laws else None
    jobs = (
        []
        if args.report_only
        else [
            j
            for j in plan(args.duration, args.seeds)
            if (not args.only or j[0].startswith(args.only)) and (laws is None or j[2] in laws)
        ]
    )
    # runs not repeated now (--only, --laws) are kept from the last sweep of the same duration
    old = json.loads(store.read_text()) if store.exists() else []
    again = {_key(label, sc, law) for label, sc, law, _ in jobs}
    results: list[dict[str, Any]] = [
        r
        for r in old
        if r.get("duration") == args.duration
        and _key(r["set"], r["scenario"], r["law"]) not in again
    ]
    for label, sc, law, extra in jobs:
        r = run(sc, law, args.duration, extra)
        r["set"] = label
        results.append(r)
        results.sort(key=lambda x: (x["set"][0], x["set"]))
        store.write_text(json.dumps(results, indent=1))
        print(
            f"{label:<12} {Path(sc).stem:<24} {law:<8} rms {fmt(r['formation_rms_m']):>6} "
            f"cont {fmt(r['containment_error_max_m']):>6} z {fmt(r['z_rms_m']):>6} "
            f"rtf {fmt(r['realtime_factor'])} exit {r['code']}",
            flush=True,
        )
    doc = ROOT / "docs" / "EXPERIMENTS.md"
    if args.only == "S":  # the rest of the doc was measured by other sweeps: leave it
        seeded = [r for r in results if r["set"].startswith("S")]
        doc.write_text(splice(doc.read_text() if doc.exists() else "", seeds_section(seeded)))
        print("wrote the set-S section of docs/EXPERIMENTS.md")
        return
    md = report(results)
    if any(r["set"].startswith("C") for r in results):
        plot(results, ROOT / "docs" / "degradation.png")
        md += ["![degradation](degradation.png)", ""]
    doc.write_text("\n".join(md))
    print("wrote docs/EXPERIMENTS.md")


if __name__ == "__main__":
    main()
