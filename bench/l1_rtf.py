"""L1 against the baseline law in lock-step containment (issue 23): ``python -m bench.l1_rtf``.

``zfleet run containment --controller l1`` and ``--controller baseline``, same duration, lock-step,
alternating, ``--rounds`` times each; prints every run's real-time factor (the world's metrics:
sim time / wall time of the ticking loop, start-up excluded), the median of each law and their
ratio. Target: L1 / baseline >= 0.85 (the L1 step was 1.31-1.37x vs 2.17-2.27x before it).
Each run's CPU seconds (all its processes, start-up included: ``getrusage(RUSAGE_CHILDREN)``)
are printed too: unlike the real-time factor they hardly move with the load of a shared machine.
``--paired`` runs the two laws at the same time instead (each its own router and processes), so
both see the same background load; the ratio is then the median of the pairs' ratios.
``--split`` divides each run's CPU seconds into start-up (launch to the world's "agents up"),
the running loop (to the world's last progress line, so up to 2 s of wall time of it counts
as the end) and the end (the rest and the exit of every process), summed over the run's
processes (/proc of each, at those log lines): where the L1 runs' extra CPU goes.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import tempfile
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

from .scenarios import ROOT, zfleet_bin

TARGET = 0.85
PROGRESS = ".world: t="  # the world's progress line, every 2 s of wall time
LAWS = ("baseline", "l1")


def _children_cpu() -> float:
    ru = resource.getrusage(resource.RUSAGE_CHILDREN)
    return ru.ru_utime + ru.ru_stime


def _proc_cpu(pid: int) -> float:
    """CPU seconds (user + system) of a live process, 0.0 when it has ended."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            fields = f.read().rsplit(")", 1)[1].split()
    except OSError:
        return 0.0
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def run_once(
    law: str,
    duration: float,
    out: Path,
    scenario: str = "containment",
    split: dict[str, float] | None = None,
) -> tuple[float, float]:
    """(real-time factor, CPU seconds) of one lock-step run of ``scenario`` with ``law``;
    ``split`` (if given) gets the CPU seconds of ``start``, ``loop`` and ``end`` (module doc)."""
    cmd = [
        *zfleet_bin(),
        "run",
        scenario,
        "--controller",
        law,
        "--mode",
        "lockstep",
        "--duration",
        str(duration),
        "--out",
        str(out),
        "--no-report",
    ]
    cpu0 = _children_cpu()
    proc = subprocess.Popen(
        cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True
    )
    lines: list[str] = []
    marks: dict[str, float] = {}
    try:
        assert proc.stdout is not None
        for line in proc.stdout:
            lines.append(line)
            mark = "start" if "agents up;" in line else "loop" if PROGRESS in line else ""
            if mark and split is not None and (out / "pids.json").exists():
                pids = [proc.pid, *json.loads((out / "pids.json").read_text()).values()]
                marks[mark] = sum(_proc_cpu(p) for p in pids)
        proc.wait(timeout=max(180.0, 30.0 * duration))
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    cpu = _children_cpu() - cpu0
    metrics = out / "metrics.json"
    if proc.returncode != 0 or not metrics.exists():
        tail = " | ".join("".join(lines).strip().splitlines()[-3:])
        raise RuntimeError(f"{' '.join(cmd)}: exit {proc.returncode}: {tail}")
    rtf = json.loads(metrics.read_text())["realtime_factor"]
    if rtf is None:
        raise RuntimeError(f"{metrics}: realtime_factor is null")
    if split is not None:
        if set(marks) != {"start", "loop"}:
            raise RuntimeError(f"{' '.join(cmd)}: no 'agents up' / progress lines to split at")
        split.update(
            start=marks["start"], loop=marks["loop"] - marks["start"], end=cpu - marks["loop"]
        )
    return float(rtf), cpu


def measure(
    duration: float = 20.0,
    rounds: int = 3,
    log: object = print,
    scenario: str = "containment",
    cpu: dict[str, list[float]] | None = None,
    split: dict[str, list[dict[str, float]]] | None = None,
) -> dict[str, list[float]]:
    """{law: [rtf per round]}, the laws alternating so that both see the same machine load;
    ``cpu`` (if given) gets each run's CPU seconds, all processes, per law; ``split`` each
    run's start / loop / end CPU seconds (:func:`run_once`)."""
    rtfs: dict[str, list[float]] = {law: [] for law in LAWS}
    with tempfile.TemporaryDirectory(prefix="zfleet-l1rtf-") as tmp:
        for r in range(rounds):
            for law in LAWS if r % 2 == 0 else LAWS[::-1]:
                parts: dict[str, float] | None = {} if split is not None else None
                rtf, cpu_s = run_once(law, duration, Path(tmp) / f"{law}-{r}", scenario, parts)
                rtfs[law].append(rtf)
                if cpu is not None:
                    cpu.setdefault(law, []).append(cpu_s)
                if split is not None and parts is not None:
                    split.setdefault(law, []).append(parts)
                if callable(log):
                    more = (
                        f" (start {parts['start']:.1f}, loop {parts['loop']:.1f}, "
                        f"end {parts['end']:.1f})"
                        if parts
                        else ""
                    )
                    log(
                        f"  {scenario} --controller {law:<8} round {r + 1}: rtf {rtf:.2f}x, "
                        f"CPU {cpu_s:.1f} s{more} load {os.getloadavg()[0]:.1f}"
                    )
    return rtfs


def measure_paired(
    duration: float = 20.0, pairs: int = 3, log: object = print, scenario: str = "containment"
) -> list[tuple[float, float]]:
    """[(baseline rtf, l1 rtf)] of ``pairs`` runs of the two laws side by side."""
    out: list[tuple[float, float]] = []
    with tempfile.TemporaryDirectory(prefix="zfleet-l1rtf-") as tmp, ThreadPoolExecutor(2) as pool:
        for r in range(pairs):
            futs = {
                law: pool.submit(run_once, law, duration, Path(tmp) / f"{law}-{r}", scenario)
                for law in LAWS
            }
            (base, _), (l1, _) = futs["baseline"].result(), futs["l1"].result()
            out.append((base, l1))
            if callable(log):
                log(
                    f"  pair {r + 1}: rtf baseline {base:.2f}x, l1 {l1:.2f}x, ratio {l1 / base:.2f}"
                )
    return out


def summary(rtfs: dict[str, list[float]]) -> tuple[float, float, float]:
    """(median baseline rtf, median L1 rtf, L1 / baseline)."""
    base = statistics.median(rtfs["baseline"])
    l1 = statistics.median(rtfs["l1"])
    return base, l1, l1 / base


def verdict_line(rtfs: dict[str, list[float]], duration: float) -> str:
    base, l1, ratio = summary(rtfs)
    ok = "PASS" if ratio >= TARGET else "MISS"
    return (
        f"{ok:<4}  L1 / baseline containment real-time factor {ratio:.2f}x "
        f"(target >= {TARGET}x): median rtf l1 {l1:.2f}x, baseline {base:.2f}x "
        f"({len(rtfs['l1'])} lock-step runs of {duration:g} s each)"
    )


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=20.0, help="sim seconds per run")
    ap.add_argument("--rounds", type=int, default=3, help="runs per law")
    ap.add_argument("--scenario", default="containment")
    ap.add_argument("--paired", action="store_true", help="run the two laws side by side")
    ap.add_argument(
        "--split", action="store_true", help="CPU of start-up / loop / end per run (module doc)"
    )
    args = ap.parse_args(argv)
    if args.paired:
        pairs = measure_paired(args.duration, args.rounds, scenario=args.scenario)
        ratio = statistics.median(l1 / base for base, l1 in pairs)
        ok = "PASS" if ratio >= TARGET else "MISS"
        print(
            f"{ok:<4}  L1 / baseline containment real-time factor {ratio:.2f}x "
            f"(target >= {TARGET}x): median of {len(pairs)} side-by-side pairs, "
            f"{args.duration:g} s each"
        )
        return
    split: dict[str, list[dict[str, float]]] | None = {} if args.split else None
    cpu: dict[str, list[float]] = {}
    rtfs = measure(args.duration, args.rounds, scenario=args.scenario, cpu=cpu, split=split)
    for law in LAWS:
        line = f"  {law:<8} median CPU s per run {statistics.median(cpu[law]):.1f}"
        if split:
            line += ", " + ", ".join(
                f"{part} {statistics.median(p[part] for p in split[law]):.1f}"
                for part in ("start", "loop", "end")
            )
        print(line)
    print(verdict_line(rtfs, args.duration))


if __name__ == "__main__":
    main()
