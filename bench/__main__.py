"""``python -m bench`` (``make bench``): every benchmark and target in one run, the whole report.

The parts run one after another, each printing a progress line (with the load average) and
its time; a part that fails prints why and the rest go on, its targets N/A with that reason.
Baselines are always measured in the same run as zfleet and compared as ratios: the machine is
shared and absolute numbers move. bench/report.py turns the results into the targets and the
document, whole (``--out -``: print only). Parts, and what they cost on a quiet 2-core machine
with the defaults (~11 min in all):

- pubsub: two-process latency + throughput, zfleet / raw zenoh / CycloneDDS (~2 min);
- codec: msgspec against json and pickle (~10 s);
- scenarios: lock-step ticks/s of the built-in scenarios (~40 s);
- skeleton: containment against its raw-zenoh skeleton, one process per agent and one batched
  host, router and p2p, interleaved rounds (~3.5 min);
- threads: per-thread CPU per tick of zfleet and the skeleton, both layouts (~1.5 min);
- scale: 100 agents of ``swarm``, lock-step and 50 Hz realtime, batched hosts, and lock-step
  ``--no-batch`` (~45 s);
- startup: 500 agents' lock-step start-up, batched hosts (~30 s);
- agent_tick: the agent's tick and ``Cascade.command`` with L1, in process (~10 s);
- l1_rtf: containment with L1 against the baseline law, alternating runs (~1.5 min);
- physics: vehicle-steps per second, world tick, controller cost (~1 min).
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import os
import platform
import shlex
import sys
import tempfile
import time
from collections.abc import Callable
from importlib import metadata
from pathlib import Path

import msgspec

from . import agent_tick, codec, l1_rtf, pubsub, scenarios
from . import profile as prof_mod
from . import report as rep
from . import scale as scale_mod
from . import skeleton as skeleton_mod

ROOT = Path(__file__).resolve().parent.parent


def _version(dist: str) -> str:
    try:
        return metadata.version(dist)
    except metadata.PackageNotFoundError:
        return "not installed"


def _load() -> str:
    return " ".join(f"{x:.2f}" for x in os.getloadavg()) if hasattr(os, "getloadavg") else "?"


def machine() -> dict[str, str]:
    model = "?"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return {
        "nproc": str(
            len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
        ),
        "cpu": model,
        "os": platform.platform(),
        "python": platform.python_version(),
        "eclipse-zenoh": _version("eclipse-zenoh"),
        "msgspec": _version("msgspec"),
        "cyclonedds": _version("cyclonedds"),
        "py-spy": _version("py-spy"),
        "loadavg at start": _load(),
    }


def _say(line: str) -> None:
    print(line, flush=True)


# ---- the parts: each fills its fields of Results (or raises: the part failed) -------------
def part_pubsub(r: rep.Results, a: argparse.Namespace) -> None:
    subs = tuple(int(x) for x in a.subs.split(",") if x)
    dds_reason = "skipped (--no-dds)" if a.no_dds else pubsub.dds_available()
    r.subs, r.msgs = subs, a.msgs
    r.commands[rep.PUBSUB] = (
        f"python -m bench.pubsub --pings {a.pings} --msgs {a.msgs} --subs {a.subs}"
        + (" --no-dds" if a.no_dds else "")
    )
    res = pubsub.run_all(
        a.pings, max(10, a.pings // 10), a.msgs, subs, with_dds=dds_reason is None, log=_say
    )
    if dds_reason:
        for c in pubsub.DDS_CASES:
            res.append(pubsub.Result(c, error=dds_reason))
    r.pubsub = res


def part_codec(r: rep.Results, a: argparse.Namespace) -> None:
    r.commands[rep.CODEC] = "python -m bench --only codec --out -"
    r.codecs = codec.run()


def part_scenarios(r: rep.Results, a: argparse.Namespace) -> None:
    r.commands[rep.SCENARIOS] = (
        f"zfleet run NAME --duration {a.duration:g} --no-report, for each built-in scenario "
        f"(python -m bench --only scenarios --duration {a.duration:g})"
    )
    r.scenarios = scenarios.run(a.duration, log=_say)


def part_skeleton(r: rep.Results, a: argparse.Namespace) -> None:
    r.commands[rep.SKELETON] = (
        f"python -m bench.skeleton --hosts --duration {a.skeleton_duration:g} "
        f"--repeat {a.skeleton_rounds}"
    )
    r.skeleton = skeleton_mod.run(
        "containment",
        a.skeleton_duration,
        a.skeleton_rounds,
        log=_say,
        cases=skeleton_mod.CASES + skeleton_mod.HOST_CASES,
        errors=r.skeleton_errors,
    )
    if not any(r.skeleton.values()):
        raise RuntimeError(
            "no case ran: " + "; ".join(f"{k}: {v}" for k, v in r.skeleton_errors.items())
        )


def _thread_command(layout: str, a: argparse.Namespace) -> str:
    procs, skel, host = rep.THREAD_RUNS[layout]
    d = a.threads_host_duration if host else a.threads_duration
    return (
        f"python -m bench.profile containment --duration {d:g} --threads {','.join(procs)}"
        + (" --skeleton" if skel else "")
        + (" --host" if host else "")
    )


def part_threads(r: rep.Results, a: argparse.Namespace) -> None:
    r.commands[rep.THREADS] = "; ".join(_thread_command(lay, a) for lay in rep.THREAD_RUNS)
    r.threads = {}
    for layout, (procs, skel, host) in rep.THREAD_RUNS.items():
        d = a.threads_host_duration if host else a.threads_duration
        try:
            res = prof_mod.thread_cpu_per_tick("containment", d, procs, skeleton=skel, host=host)
        except (RuntimeError, OSError) as exc:
            r.thread_errors[layout] = str(exc)
            _say(f"  {layout:<14} ERROR {exc}")
            continue
        r.threads[layout] = res
        _say(
            f"  {layout:<14} "
            + ", ".join(f"{p} {sum(k.values()):.2f}" for p, k in res.items())
            + " ms CPU per tick"
        )
    if not r.threads:
        raise RuntimeError("; ".join(f"{k}: {v}" for k, v in r.thread_errors.items()))


def part_scale(r: rep.Results, a: argparse.Namespace) -> None:
    ns = tuple(int(x) for x in a.scale_ns.split(",") if x)
    r.commands[rep.SCALE] = (
        f"python -m bench.scale --ns {a.scale_ns} --duration {a.scale_duration:g} "
        f"--realtime-max {rep.REALTIME_N}"
    )
    res = scale_mod.run(
        ns,
        duration=a.scale_duration,
        realtime_max=rep.REALTIME_N,
        log=_say,
        target_n=-1,  # the 500-agent row is the start-up part's
    )
    # what batching buys: the same lock-step fleet with per-vehicle messages (--no-batch)
    n = max(ns)
    k = max(1, math.ceil(n / scale_mod.PROCESSES))
    with tempfile.TemporaryDirectory(prefix="zfleet-scale-") as tmp:
        nb = scale_mod.run_one(n, k, "lockstep", a.scale_duration, Path(tmp), extra=("--no-batch",))
    nb.mode = "lockstep --no-batch"
    _say(f"  {scale_mod.line(nb)}")
    r.commands[rep.SCALE] += (
        f"; the --no-batch row: bench.scale.run_one({n}, {k}, 'lockstep', "
        f"{a.scale_duration:g}, root, extra=('--no-batch',))"
    )
    r.scale = [*res, nb]


def part_startup(r: rep.Results, a: argparse.Namespace) -> None:
    n = rep.STARTUP_N
    k = max(1, math.ceil(n / scale_mod.PROCESSES))
    r.commands[rep.STARTUP] = f"python -m bench.scale --startup {n} (its batched row)"
    with tempfile.TemporaryDirectory(prefix="zfleet-startup-") as tmp:
        res = scale_mod.run_one(n, k, "lockstep", 1.0, Path(tmp), timeout=scale_mod.TARGET_TIMEOUT)
    _say(f"  {scale_mod.line(res)}  start-up {scale_mod._f(res.startup_s)} s")
    r.startup = res


def part_agent_tick(r: rep.Results, a: argparse.Namespace) -> None:
    r.commands[rep.AGENT_TICK] = (
        f"python -m bench.agent_tick --no-rtf --rounds {a.tick_rounds} --window {a.tick_window:g}"
    )
    r.agent_tick = agent_tick.measure("", a.tick_rounds, a.tick_window, log=_say)


def part_l1_rtf(r: rep.Results, a: argparse.Namespace) -> None:
    r.commands[rep.L1_RTF] = (
        f"python -m bench.l1_rtf --duration {a.l1_duration:g} --rounds {a.l1_rounds}"
    )
    r.l1_rtf = l1_rtf.measure(a.l1_duration, a.l1_rounds, log=_say, cpu=r.l1_cpu)


def part_physics(r: rep.Results, a: argparse.Namespace) -> None:
    from . import physics

    r.commands[rep.PHYSICS] = "python -m bench.physics"
    r.physics = physics.main()


def part_pyspy(r: rep.Results, a: argparse.Namespace) -> None:
    r.commands[rep.PYSPY] = f"python -m bench.profile containment --duration {a.profile_duration:g}"
    r.pyspy = prof_mod.profile("containment", a.profile_duration)


PARTS: dict[str, tuple[str, Callable[[rep.Results, argparse.Namespace], None]]] = {
    rep.PUBSUB: ("pub/sub, two processes per case", part_pubsub),
    rep.CODEC: ("codecs", part_codec),
    rep.SCENARIOS: ("lock-step scenarios", part_scenarios),
    rep.SKELETON: ("containment against its skeleton, interleaved rounds", part_skeleton),
    rep.THREADS: ("per-thread CPU per tick, zfleet and skeleton", part_threads),
    rep.SCALE: ("100 agents, lock-step and 50 Hz realtime", part_scale),
    rep.STARTUP: (f"{rep.STARTUP_N} agents' lock-step start-up", part_startup),
    rep.AGENT_TICK: ("the agent's tick and the L1 step, in process", part_agent_tick),
    rep.L1_RTF: ("L1 against the baseline law, alternating runs", part_l1_rtf),
    rep.PHYSICS: ("physics and controller cost", part_physics),
    rep.PYSPY: ("py-spy profile of containment", part_pyspy),
}


def run_parts(
    r: rep.Results,
    a: argparse.Namespace,
    chosen: list[str],
    parts: dict[str, tuple[str, Callable[[rep.Results, argparse.Namespace], None]]] = PARTS,
) -> None:
    """Every part in ``chosen``, in order, with a progress line each; one that raises is
    recorded in ``r.failed`` with why, and the rest go on."""
    t_start = time.monotonic()
    for i, name in enumerate(chosen, 1):
        label, fn = parts[name]
        r.loads[name] = _load()
        _say(
            f"[{i}/{len(chosen)}] {name}: {label} (load {r.loads[name]}, "
            f"{time.monotonic() - t_start:.0f} s so far) ..."
        )
        t0 = time.monotonic()
        try:
            fn(r, a)
        except Exception as exc:  # a failed part must not end the run: the rest still measure
            r.failed[name] = f"failed: {type(exc).__name__}: {str(exc)[:300]}"
            _say(f"  {name} FAILED ({r.failed[name]}); going on")
        r.seconds[name] = time.monotonic() - t0
        _say(f"  {name} took {r.seconds[name]:.0f} s")


def parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="python -m bench", description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="small counts and short runs (develop)")
    ap.add_argument(
        "--only", help="only these parts, comma-separated: " + ", ".join(PARTS), default=""
    )
    ap.add_argument("--pings", type=int, default=2000, help="round trips per pub/sub case")
    ap.add_argument("--msgs", type=int, default=20000, help="messages per throughput case")
    ap.add_argument("--subs", default="1,3", help="subscriber counts, e.g. 1,3")
    ap.add_argument("--duration", type=float, default=5.0, help="sim seconds per scenario")
    ap.add_argument("--skeleton-duration", type=float, default=4.0)
    ap.add_argument("--skeleton-rounds", type=int, default=3)
    ap.add_argument("--threads-duration", type=float, default=10.0, help="one process per agent")
    ap.add_argument(
        "--threads-host-duration",
        type=float,
        default=20.0,
        help="one host (faster: longer, for two of zfleet's 2 s progress lines)",
    )
    ap.add_argument("--scale-ns", default=str(rep.REALTIME_N), help="fleet sizes of the scale part")
    ap.add_argument("--scale-duration", type=float, default=4.0)
    ap.add_argument("--tick-rounds", type=int, default=5)
    ap.add_argument("--tick-window", type=float, default=0.1)
    ap.add_argument("--l1-duration", type=float, default=10.0)
    ap.add_argument("--l1-rounds", type=int, default=3)
    ap.add_argument("--profile-duration", type=float, default=10.0, help="of --pyspy")
    ap.add_argument("--no-dds", action="store_true")
    for name in PARTS:
        if name != rep.PYSPY:
            ap.add_argument(f"--no-{name.replace('_', '-')}", action="store_true")
    ap.add_argument("--pyspy", action="store_true", help="also a py-spy profile (not by default)")
    ap.add_argument(
        "--out",
        type=Path,
        default=ROOT / "docs" / "BENCHMARKS.md",
        help="Markdown report (default docs/BENCHMARKS.md); '-' for none",
    )
    ap.add_argument(
        "--save",
        type=Path,
        default=ROOT / "build" / "bench-results.json",
        help="the run's results as JSON (default build/bench-results.json; '-' for none)",
    )
    ap.add_argument(
        "--render",
        type=Path,
        metavar="JSON",
        help="measure nothing: write --out from a --save file (the report's code changed)",
    )
    return ap


QUICK = {
    "pings": 300,
    "msgs": 5000,
    "subs": "1",
    "duration": 2.0,
    "skeleton_duration": 2.0,
    "skeleton_rounds": 1,
    "threads_duration": 6.0,
    "threads_host_duration": 16.0,
    "scale_duration": 2.0,
    "tick_rounds": 2,
    "tick_window": 0.05,
    "l1_duration": 3.0,
    "l1_rounds": 1,
    "profile_duration": 4.0,
}


def chosen_parts(a: argparse.Namespace, r: rep.Results) -> list[str]:
    """The parts to run, in order; those left out say why in ``r.failed``."""
    only = [p.strip() for p in a.only.split(",") if p.strip()]
    bad = [p for p in only if p not in PARTS]
    if bad:
        raise SystemExit(f"--only {','.join(bad)}: no such part (known: {', '.join(PARTS)})")
    out = []
    for name in PARTS:
        flag = f"--no-{name.replace('_', '-')}"
        if only and name not in only:
            r.failed[name] = f"not run (--only {a.only})"
        elif name == rep.PYSPY and not (a.pyspy or name in only):
            r.failed[name] = "not run (--pyspy)"
        elif name != rep.PYSPY and getattr(a, f"no_{name}"):
            r.failed[name] = f"skipped ({flag})"
        else:
            out.append(name)
    return out


class SavedRun(msgspec.Struct):
    """A ``--save`` file: the machine, the command line, its wall seconds, the results."""

    info: dict[str, str]
    command: str
    elapsed: float
    results: rep.Results


def save(path: Path, r: rep.Results, info: dict[str, str], command: str, elapsed: float) -> None:
    """The results of a run as JSON (the py-spy profile left out), for ``--render``."""
    run = SavedRun(info, command, elapsed, dataclasses.replace(r, pyspy=None))
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(msgspec.json.encode(run))


def load(path: Path) -> tuple[rep.Results, dict[str, str], str, float]:
    """A ``save`` file back (SystemExit naming the file and the problem if it is not one)."""
    try:
        d = msgspec.json.decode(path.read_bytes(), type=SavedRun)
        return d.results, d.info, d.command, d.elapsed
    except (OSError, msgspec.DecodeError, msgspec.ValidationError) as exc:
        raise SystemExit(f"--render {path}: not a results file of python -m bench: {exc}") from None


def main(argv: list[str] | None = None) -> int:
    a = parser().parse_args(argv)
    if a.render:
        r, info, command, elapsed = load(a.render)
        doc = rep.document(r, info, command, elapsed)
        if str(a.out) == "-":
            _say(doc)
        else:
            a.out.write_text(doc)
            _say(f"wrote {a.out} from {a.render}")
        return 0
    if a.quick:
        for k, v in QUICK.items():
            setattr(a, k, v)
    command = "python -m bench " + shlex.join(argv if argv is not None else sys.argv[1:])
    r = rep.Results(commands={"all": command.strip()})
    chosen = chosen_parts(a, r)
    info = machine()
    _say("zfleet bench: " + ", ".join(f"{k} {v}" for k, v in info.items()))
    t_start = time.monotonic()
    run_parts(r, a, chosen)
    elapsed = time.monotonic() - t_start
    _say("")
    _say("\n".join(rep.render(rep.sections(r, md=False), md=False)))
    done = rep.targets(r)
    _say(
        "targets: "
        + ", ".join(f"{v} {sum(t.verdict == v for t in done)}" for v in ("PASS", "MISS", "N/A"))
        + f"; {elapsed:.0f} s in all, load {_load()}"
    )
    if str(a.save) != "-":
        save(a.save, r, info, command.strip(), elapsed)
        _say(f"saved the results to {a.save} (python -m bench --render {a.save})")
    if str(a.out) != "-":
        a.out.parent.mkdir(parents=True, exist_ok=True)
        a.out.write_text(rep.document(r, info, command.strip(), elapsed))
        _say(f"wrote {a.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
