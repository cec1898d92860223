"""The ``zfleet`` command line.

Exit codes: 0 success; 1 a process or the run failed; 2 bad input (scenario, flag, file);
3 an agent lost its world; 4 the world's agents never came up; 130 interrupted.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import os
import signal
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from zfleet.agents.spec import LAW_NAMES as CONTROLLERS  # the laws: one list
from zfleet.middleware.fleet.exitcodes import ExitCode
from zfleet.world import rundir

from .errors import (
    SessionError,
    UsageError,
    add_zenoh_flags,
    session_from_args,
)

CONTROLLER_HELP = (
    "position law, for comparison: sets [controller] law, which every vehicle "
    "uses unless its own [vehicles.controller] names one (default: the "
    "scenario's; l1, the paper's modified L1, in the six paper scenarios and the "
    "demo; baseline in swarm)"
)
# Modules that add verbs: each has add_parser(subparsers) and sets func= on its parsers.
EXTRA_VERBS: tuple[str, ...] = (
    "zfleet.launch.observe",  # zfleet observe
    "zfleet.launch.compose",  # zfleet compose
    "zfleet.launch.topic",  # zfleet topic echo / pub / list
    "zfleet.launch.chaos",  # zfleet chaos drop / delay / partition / kill / freeze
    "zfleet.launch.node",  # zfleet node list
    "zfleet.launch.logs",  # zfleet logs RUN [NAME] [-f]
    "zfleet.launch.bag",  # zfleet record / play (MCAP)
    "zfleet.launch.bridge",  # zfleet bridge dds (ROS 2 / DDS, docs/INTEROP.md)
)


def _setup_logging(verbose: bool = False) -> None:
    logging.basicConfig(
        level=logging.DEBUG if verbose else logging.INFO,
        format="%(levelname)-7s %(name)s: %(message)s",
        stream=sys.stderr,
    )


def _scenario_sets(args: argparse.Namespace) -> list[str | tuple[str, str]]:
    """The ``--set`` overrides, then the scenario flags as (assignment, flag) overrides, so an
    error names the flag the person typed (``--duration 1e+308``)."""
    sets: list[str | tuple[str, str]] = list(args.set or [])
    for flag, path in (
        ("duration", "duration"),
        ("seed", "seed"),
        ("mode", "clock.mode"),
        ("fleet", "fleet"),
        ("controller", "controller.law"),
    ):
        value = getattr(args, flag, None)
        if value is not None:
            text = f"{path}={value!r}" if isinstance(value, str) else f"{path}={value}"
            sets.append((text, f"--{flag} {value}"))
    return sets


def _load(source: str, sets: Sequence[str | tuple[str, str]]):  # noqa: ANN202 - Scenario
    from .scenario import ScenarioError, load

    try:
        return load(source, list(sets))
    except ScenarioError as exc:
        raise UsageError(str(exc)) from None


# the CLI's session and its flags live with open_cli_session (launch/errors.py)
_session, _zenoh_flags = session_from_args, add_zenoh_flags


_EARLY_STOP: list[int] = []


def _early_handler(signum: int, _frame: object) -> None:
    """Installed first thing in main(): a stop request that arrives while the process is still
    importing numpy / zenoh is remembered, not fatal, so the world still writes its outputs."""
    _EARLY_STOP.append(signum)


def _stop_on_signals(stop: object) -> None:
    def handler(_signum: int, _frame: object) -> None:
        stop()  # type: ignore[operator]

    for s in (signal.SIGINT, signal.SIGTERM):
        signal.signal(s, handler)
    if _EARLY_STOP:
        stop()  # type: ignore[operator]


# ---- verbs -----------------------------------------------------------------------------------
def cmd_scenarios(args: argparse.Namespace) -> int:
    from .scenario import builtin_names, load

    for name in builtin_names():
        sc = load(name)
        print(f"{name:<24} {sc.task:<12} {len(sc.vehicles)} vehicles  {sc.description}")
    return ExitCode.OK


def cmd_validate(args: argparse.Namespace) -> int:
    for f in args.files:
        sc = _load(f, args.set or [])
        print(
            f"{f}: ok ({sc.name}: {sc.task}, {len(sc.vehicles)} vehicles, "
            f"{len(sc.obstacles)} obstacles, {sc.duration:g} s)"
        )
    return ExitCode.OK


def cmd_world(args: argparse.Namespace) -> int:
    from zfleet.middleware.dds.discovery import Discovery
    from zfleet.middleware.dds.pubsub import Node
    from zfleet.middleware.dds.ratelimit import RateLimitedLog
    from zfleet.world.server import WorldServer

    from .scenario import world_spec

    _setup_logging(args.verbose)
    sc = _load(args.scenario, _scenario_sets(args))
    spec = world_spec(sc)
    if args.batch < 0:
        raise UsageError(f"--batch {args.batch}: must be >= 1 (or 0: no batches)")
    out = Path(args.out or ".")
    domain = _ros_domain(args) if getattr(args, "ros2", False) else None
    session = _session(args, 10.0, fleet_name="world")
    # The world's wildcard readers (cmd/*, diag/*, ...) watch every discovery token anyway:
    # watching all from the start spares one liveliness subscription with history per key of
    # its per-vehicle writers (2 x N, redundant once the first wildcard reader is declared)
    hub = Discovery(session, RateLimitedLog(logging.getLogger("zfleet.discovery")), watch_all=True)
    node = Node(session, "world", callbacks="direct", owns_session=False, discovery=hub)
    ros2 = None
    try:
        server = WorldServer(node, spec, out, batch=args.batch)
        if domain is not None:
            ros2 = server.ros2 = _world_ros2(node, sc, domain)
        _stop_on_signals(server.stop)
        return server.run()
    finally:
        if ros2 is not None:
            logging.getLogger("zfleet.ros2").info("ros2: %s", ros2.stats())
            ros2.close()
        node.close()
        hub.close()
        session.close()


def _world_ros2(node: Any, sc: Any, domain: int) -> Any:
    """The world's rmw_zenoh publisher (middleware/ros2/publisher.py); a cmd_vel from ROS for
    an external leader goes on the fleet's ``ext/<id>`` key, as the DDS bridge sends it."""
    import time

    from zfleet.middleware.fleet.keys import FleetKeys
    from zfleet.middleware.fleet.messages import VelocityCommand
    from zfleet.middleware.fleet.topics import topic_profile

    try:
        from zfleet.middleware.ros2.publisher import RmwZenohPublisher
    except ImportError as exc:
        raise UsageError(f"zfleet world --ros2: {exc}") from exc
    keys = FleetKeys(sc.fleet)
    external = [v.id for v in sc.vehicles if v.external]
    pubs = {
        vid: node.publisher(keys.external(vid), topic_profile({}, "external")) for vid in external
    }

    def on_command(vid: str, v: tuple[float, float, float]) -> None:
        pubs[vid].put(VelocityCommand(t=time.time(), id=vid, velocity=v))

    try:
        return RmwZenohPublisher(
            node.session,
            sc.fleet,
            domain,
            [v.id for v in sc.vehicles],
            external=external,
            on_command=on_command,
        )
    except ImportError as exc:
        raise UsageError(f"zfleet world --ros2: {exc}") from exc


def _ros_domain(args: argparse.Namespace) -> int:
    """--ros-domain, else $ROS_DOMAIN_ID, else 0; 0..232 as ROS 2 allows (ROS_DOMAIN_ID)."""
    raw = args.ros_domain if args.ros_domain is not None else os.environ.get("ROS_DOMAIN_ID", "0")
    try:
        domain = int(raw)
    except ValueError:
        raise UsageError(f"ROS_DOMAIN_ID={raw!r}: expected an integer 0..232") from None
    if not 0 <= domain <= 232:
        raise UsageError(f"--ros-domain {domain}: expected 0..232 (ROS_DOMAIN_ID)")
    return domain


def _ros2_flags(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--ros2",
        action="store_true",
        help="also publish the fleet as ROS 2 topics on Zenoh in rmw_zenoh's format "
        "(odometry, /clock, obstacles): a ROS 2 node on rmw_zenoh_cpp connected "
        "to the fleet's router sees them (docs/INTEROP.md)",
    )
    p.add_argument(
        "--ros-domain",
        type=int,
        metavar="N",
        help="with --ros2: the ROS domain id (default $ROS_DOMAIN_ID, else 0)",
    )


def cmd_agent(args: argparse.Namespace) -> int:
    from zfleet.agents.agent import Agent
    from zfleet.agents.factory import build_controller
    from zfleet.middleware.dds.pubsub import Node
    from zfleet.middleware.fleet.startup import freeze_start_up_objects

    from .scenario import ScenarioError, agent_spec

    _setup_logging(args.verbose)
    sc = _load(args.scenario, _scenario_sets(args))
    try:
        spec = agent_spec(sc, args.id)
        controller = build_controller(spec)
    except (ScenarioError, ValueError) as exc:
        raise UsageError(str(exc)) from None
    node = Node(
        _session(args, sc.clock.start_timeout, fleet_name=args.id), args.id, callbacks="direct"
    )
    try:
        agent = Agent(node, spec, controller)
        _stop_on_signals(agent.stop)
        freeze_start_up_objects()  # as a host's and the world's: no gen-2 pause over them
        return agent.run()
    finally:
        node.close()


def cmd_agents(args: argparse.Namespace) -> int:
    """Several agents in one process (agents/host.py): each its own Node, Zenoh session (or one
    for the host: ``--share-session``) and liveliness token, each ``run()`` in its own thread;
    ``--batch K``: per-host batches on the lock-step path. SIGTERM / SIGINT stop them all; the
    exit code is the first non-zero agent code (1 if an agent raised), else 0."""
    from zfleet.agents.factory import build_controller
    from zfleet.agents.host import Host

    from .scenario import ScenarioError, agent_spec

    _setup_logging(args.verbose)
    ids = [x.strip() for x in args.ids.split(",") if x.strip()]
    if not ids or len(set(ids)) != len(ids):
        raise UsageError(f"--ids {args.ids!r}: give distinct, comma-separated vehicle ids")
    if args.batch < 0:
        raise UsageError(f"--batch {args.batch}: must be >= 1 (or 0: no batches)")
    sc = _load(args.scenario, _scenario_sets(args))
    try:
        built = [(s, build_controller(s)) for s in (agent_spec(sc, i) for i in ids)]
        host = Host(
            built,
            lambda name: _session(args, sc.clock.start_timeout, fleet_name=name),
            share_session=args.share_session,
            batch=args.batch,
            fleet_ids=[v.id for v in sc.vehicles],
        )
    except (ScenarioError, ValueError) as exc:
        raise UsageError(str(exc)) from None
    _stop_on_signals(host.stop)
    return host.run()


def cmd_router(args: argparse.Namespace) -> int:
    import threading

    from zfleet.middleware.dds.session import open_router

    from .endpoints import register

    _setup_logging(args.verbose)
    try:
        router, endpoints = open_router(args.listen or (), config_file=args.zenoh_config)
    except (FileNotFoundError, ValueError) as exc:
        raise UsageError(str(exc)) from None
    stop = threading.Event()
    _stop_on_signals(stop.set)
    print(f"zfleet router listening on {', '.join(endpoints)}", flush=True)
    unregister = register("router", endpoints)
    try:
        stop.wait()
    finally:
        unregister()
        router.close()
    return ExitCode.OK


def cmd_run(args: argparse.Namespace) -> int:
    """Exit 0 only for a complete run: the world's own failure (``complete: false``, e.g. the
    router or agents lost) fails the world's process and so the run; an output error is one
    line and exit 1."""
    from zfleet.world.outputs import OutputError

    from .launcher import Launcher, default_out_dir

    _setup_logging(args.verbose)
    sc = _load(args.scenario, _scenario_sets(args))
    per = int(getattr(args, "agents_per_process", 1) or 1)
    if per < 1:
        raise UsageError(f"--agents-per-process {per}: must be >= 1")
    if getattr(args, "data_path", "router") == "p2p" and getattr(args, "secure", False):
        raise UsageError(
            "--data-path p2p links the world and the agents without the router, "
            "whose TLS and access control --secure relies on: use --data-path "
            "router with --secure"
        )
    if per > 1 and getattr(args, "secure", False):
        raise UsageError(
            "--secure gives every agent process its own certificate: "
            "use it with --agents-per-process 1"
        )
    ros2_domain = _ros_domain(args) if getattr(args, "ros2", False) else None
    if ros2_domain is not None and getattr(args, "secure", False):
        raise UsageError(
            "--ros2 with --secure: the router's access control has no rules for "
            "ROS keys (@ros2_lv/**, <domain>/**) yet; use one or the other"
        )
    if ros2_domain is not None:  # fail here, not in the world process after the router is up
        from zfleet.middleware.ros2.rmw import require_extra

        try:
            require_extra()
        except ImportError as exc:
            raise UsageError(f"zfleet run {exc}") from exc
    out = Path(args.out) if args.out else default_out_dir(sc)
    try:
        result = Launcher(
            sc,
            out,
            listen=args.listen or (),
            observers=_observers(args, sc, out),
            secure=getattr(args, "secure", False),
            agents_per_process=per,
            share_session=getattr(args, "share_session", False),
            ros2_domain=ros2_domain,
            batch=not getattr(args, "no_batch", False),
            data_path=getattr(args, "data_path", "router"),
        ).run()
    except OutputError as exc:
        print(f"zfleet run: {exc}", file=sys.stderr)
        return ExitCode.FAILED
    if result.output_error:
        print(f"zfleet run: {result.output_error} (run folder marked partial)", file=sys.stderr)
        return ExitCode.FAILED
    failed = {n: c for n, c in result.codes.items() if c != 0}
    for name, code in result.optional_codes.items():  # observers never fail a run
        if code not in (0, None):
            logging.getLogger("zfleet.launch").warning("%s exited with code %s", name, code)
    metrics = out / rundir.METRICS
    if metrics.is_file() and not args.no_report:
        try:
            from .report import write_report

            print(f"zfleet: report {write_report(out)}")
        except Exception as exc:  # a broken plot must not hide the run's result
            logging.getLogger("zfleet.launch").error("report failed: %r", exc)
            failed.setdefault("report", 1)
    if metrics.is_file():
        _print_summary(metrics)
    if result.interrupted:
        print("zfleet: interrupted", file=sys.stderr)
        return ExitCode.INTERRUPTED
    if failed:
        print(
            f"zfleet: failed: {', '.join(f'{n} (exit {c})' for n, c in failed.items())}",
            file=sys.stderr,
        )
        return ExitCode.FAILED
    return ExitCode.OK


def _observers(args: argparse.Namespace, sc: object, out: Path) -> list[tuple[str, list[str]]]:
    """The observer children ``--observe`` / ``--record`` ask for: (name, zfleet argv)."""
    from .observe import observer_args

    fleet = str(getattr(sc, "fleet", "default"))
    sinks: list[tuple[str, list[str]]] = []
    mode = getattr(args, "observe", None)
    if mode == "spawn":
        sinks.append(("observer", ["--spawn"]))
    elif mode == "web":
        sinks.append(("observer", ["--web"]))
    if mode == "save" or getattr(args, "record", False):
        sinks.append(("recorder", ["--save", str(out / "recording.rrd")]))
    return [(name, observer_args(fleet, (), sink)) for name, sink in sinks]


def _print_summary(path: Path) -> None:
    import json

    try:
        m = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        print(f"  (cannot read {path}: {exc})")
        return
    if m.get("failure"):
        print(f"  {'failure':<26} {m['failure']}")
    keys = (
        "formation_rms_m",
        "containment_error_max_m",
        "min_separation_m",
        "min_clearance_m",
        "settling_time_s",
        "collisions",
        "ticks",
        "realtime_factor",
        "late_commands",
        "decode_errors",
    )
    for k in keys:
        v = m.get(k)
        print(f"  {k:<26} {v:.4g}" if isinstance(v, float) else f"  {k:<26} {v}")


def cmd_report(args: argparse.Namespace) -> int:
    from .report import write_report

    run = Path(args.run_dir)
    if not (run / rundir.METRICS).is_file():
        raise UsageError(f"{run}: not a run folder (no {rundir.METRICS})")
    print(write_report(run))
    return ExitCode.OK


def cmd_compare(args: argparse.Namespace) -> int:
    from .compare import compare

    a, b = Path(args.run_a), Path(args.run_b)
    for run in (a, b):
        if not (run / rundir.METRICS).is_file():
            raise UsageError(f"{run}: not a run folder (no {rundir.METRICS})")
    out = Path(args.out) if args.out else Path("runs") / f"compare-{a.name}-vs-{b.name}"
    labels = getattr(args, "label", None)
    if labels is not None and len(labels) != 2:
        raise UsageError(
            f"--label given {len(labels)} time(s): give it twice (RUN_A, RUN_B) or not at all"
        )
    print(compare(a, b, out, labels))
    return ExitCode.OK


# ---- parser ----------------------------------------------------------------------------------
def _scenario_flags(p: argparse.ArgumentParser) -> None:
    p.add_argument("--duration", type=float, metavar="S", help="sim seconds to run")
    p.add_argument("--seed", type=int, metavar="N", help="seed of the disturbances")
    p.add_argument("--mode", choices=["lockstep", "realtime"], help="clock mode")
    p.add_argument("--fleet", metavar="NAME", help="fleet name (key-expression prefix)")
    p.add_argument(
        "--set",
        action="append",
        metavar="PATH=VALUE",
        help="override a scenario field, e.g. --set clock.dt=0.02 "
        "--set vehicles.auv1.tau=0.2 (repeatable)",
    )


class HelpFormatter(argparse.RawDescriptionHelpFormatter):
    """Every option's help states its default (when it has one worth stating)."""

    def _get_help_string(self, action: argparse.Action) -> str | None:
        text = action.help or ""
        default = action.default
        if (
            "%(default)" in text
            or default in (None, False, argparse.SUPPRESS)
            or isinstance(action, argparse._HelpAction | argparse._VersionAction)
            or not action.option_strings
        ):
            return text
        return f"{text} (default: %(default)s)"


def _subparsers(parser: argparse.ArgumentParser) -> list[argparse.ArgumentParser]:
    """Every parser under ``parser`` (verbs, and verbs of verbs), depth first."""
    out: list[argparse.ArgumentParser] = []
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for sub in dict.fromkeys(action.choices.values()):
                out += [sub, *_subparsers(sub)]
    return out


def _version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        ours = version("zfleet")
    except PackageNotFoundError:
        ours = "unknown"
    try:
        zenoh_v = version("eclipse-zenoh")
    except PackageNotFoundError:
        zenoh_v = "unknown"
    return f"zfleet {ours} (eclipse-zenoh {zenoh_v}, Python {sys.version.split()[0]})"


# The verbs of the fleet's own processes, which `zfleet run` starts once per agent host: their
# parser leaves out the tool verbs (EXTRA_VERBS), whose imports were ~40 % of a host's
# start-up CPU before its first agent (docs/adr/0005-large-fleets.md)
PROCESS_VERBS = frozenset({"world", "agent", "agents"})


class _VersionAction(argparse.Action):
    """``--version``: the versions are looked up (package metadata) only when asked for."""

    def __init__(self, option_strings: Sequence[str], dest: str, help: str | None = None) -> None:
        super().__init__(option_strings, dest, nargs=0, default=argparse.SUPPRESS, help=help)

    def __call__(self, parser: argparse.ArgumentParser, *_args: Any, **_kwargs: Any) -> None:
        print(_version())
        parser.exit()


def build_parser(verb: str | None = None) -> argparse.ArgumentParser:
    """The command line; ``verb`` one of :data:`PROCESS_VERBS`: the parser of that verb's
    process, without the tool verbs (their modules are not imported)."""
    parser = argparse.ArgumentParser(
        prog="zfleet",
        formatter_class=HelpFormatter,
        description="Heterogeneous UAV/AUV fleet over Eclipse Zenoh: formation and containment "
        "control with flocking and local controllers, one process per agent.",
        epilog="exit codes: 0 ok, 1 failure, 2 bad input, 3 world lost, 4 agents never came up, "
        "130 interrupted",
    )
    parser.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    parser.add_argument(
        "--version",
        action=_VersionAction,
        help="print the versions of zfleet and Zenoh and exit",
    )
    sub = parser.add_subparsers(dest="verb", required=True, metavar="VERB")

    p = sub.add_parser(
        "run",
        help="run a scenario: router + world + one process per agent",
        description="Start an embedded router, the world server and one process "
        "per agent; supervise them; write the run folder and report.",
    )
    p.add_argument("scenario", metavar="NAME|FILE", help="built-in name or TOML file")
    _scenario_flags(p)
    p.add_argument("--out", metavar="DIR", help="run folder (default runs/<name>-<timestamp>)")
    p.add_argument(
        "--listen",
        action="append",
        metavar="EP",
        help="router endpoint (default tcp/127.0.0.1:<free port>)",
    )
    p.add_argument("--controller", choices=CONTROLLERS, help=CONTROLLER_HELP)
    p.add_argument("--no-report", action="store_true", help="skip the figures and report.md")
    p.add_argument(
        "--agents-per-process",
        type=int,
        default=1,
        metavar="K",
        help="host K agents per process (`zfleet agents`; each still its own Zenoh "
        "session and liveliness token); default 1: one process per agent",
    )
    p.add_argument(
        "--share-session",
        action="store_true",
        help="with --agents-per-process K: the K agents of a process share one "
        "Zenoh session (each keeps its own entities and liveliness token)",
    )
    p.add_argument(
        "--no-batch",
        action="store_true",
        help="with --agents-per-process K: per-vehicle keys on the lock-step path "
        "instead of one States / Commands / shared-state batch per host and "
        "tick (the default; same trajectories, fewer messages)",
    )
    p.add_argument(
        "--data-path",
        choices=["router", "p2p"],
        default="router",
        help="the lock-step traffic: through the launcher's router (default), or "
        "peer to peer between the world and the agents (Zenoh peers on "
        "loopback; observers and tools still attach through the router)",
    )
    p.add_argument(
        "--secure",
        action="store_true",
        help="mutual TLS with per-role certificates (made in <run>/secure) and a "
        "router access-control list (docs/SECURITY.md)",
    )
    p.add_argument(
        "--observe",
        choices=["spawn", "web", "save"],
        help="start a read-only rerun observer with the fleet: spawn a viewer, serve "
        "a web viewer, or save <run>/recording.rrd (docs/OBSERVER.md)",
    )
    p.add_argument(
        "--record",
        action="store_true",
        help="save <run>/recording.rrd (replay: rerun <run>/recording.rrd)",
    )
    _ros2_flags(p)
    p.set_defaults(func=cmd_run)

    p = sub.add_parser("world", help="the world server (clock, physics, obstacles, metrics)")
    p.add_argument(
        "--scenario",
        required=True,
        metavar="NAME|FILE",
        help="built-in scenario name or TOML file (the same for every process)",
    )
    p.add_argument(
        "--out",
        metavar="DIR",
        help="where trajectories.npz / metrics.json go (default: the current folder)",
    )
    p.add_argument(
        "--batch",
        type=int,
        default=0,
        metavar="K",
        help="the agents run K per process (zfleet run's grouping): one States "
        "sample per host and tick, the hosts' Commands batches; the "
        "per-vehicle state keys are put only while someone reads them; "
        "default 0: per-vehicle keys",
    )
    _scenario_flags(p)
    _zenoh_flags(p)
    _ros2_flags(p)
    p.set_defaults(func=cmd_world)

    p = sub.add_parser("agent", help="one agent: flocking + local controller for one vehicle")
    p.add_argument("--id", required=True, help="vehicle id in the scenario")
    p.add_argument(
        "--scenario",
        required=True,
        metavar="NAME|FILE",
        help="built-in scenario name or TOML file (the world's)",
    )
    p.add_argument("--controller", choices=CONTROLLERS, help=CONTROLLER_HELP)
    _scenario_flags(p)
    _zenoh_flags(p)
    p.set_defaults(func=cmd_agent)

    p = sub.add_parser(
        "agents", help="several agents in one process, one thread and one Zenoh session each"
    )
    p.add_argument("--ids", required=True, metavar="ID,ID,...", help="vehicle ids to host")
    p.add_argument(
        "--batch",
        type=int,
        default=0,
        metavar="K",
        help="the world batches per host of K agents (zfleet run's grouping: the "
        "scenario's vehicles K per process, in order): take this host's states "
        "in one sample per tick and send its commands and shared states in one "
        "each; default 0: per-vehicle keys",
    )
    p.add_argument(
        "--share-session",
        action="store_true",
        help="one Zenoh session for all hosted agents (each keeps its own "
        "publishers, subscribers and liveliness token): for hundreds of agents "
        "on few cores, where a session per agent overloads the machine",
    )
    p.add_argument(
        "--scenario",
        required=True,
        metavar="NAME|FILE",
        help="built-in scenario name or TOML file (the world's)",
    )
    p.add_argument("--controller", choices=CONTROLLERS, help=CONTROLLER_HELP)
    _scenario_flags(p)
    _zenoh_flags(p)
    p.set_defaults(func=cmd_agents)

    p = sub.add_parser("router", help="a standalone Zenoh router")
    p.add_argument(
        "--listen",
        action="append",
        metavar="EP",
        help="endpoint (default tcp/127.0.0.1:<free port>)",
    )
    p.add_argument(
        "--zenoh-config",
        metavar="FILE",
        help="zenoh JSON5 config file to start from (e.g. TLS, docs/SECURITY.md)",
    )
    p.set_defaults(func=cmd_router)

    p = sub.add_parser("validate", help="check scenario files; errors name file, field, value")
    p.add_argument("files", nargs="+", metavar="FILE", help="scenario TOML files or names")
    p.add_argument(
        "--set",
        action="append",
        metavar="PATH=VALUE",
        help="override a field before checking (repeatable)",
    )
    p.set_defaults(func=cmd_validate)

    p = sub.add_parser("scenarios", help="list the built-in scenarios")
    p.set_defaults(func=cmd_scenarios)

    p = sub.add_parser("report", help="(re)generate figures and report.md of a run folder")
    p.add_argument(
        "run_dir",
        metavar="RUN_DIR",
        help="a run folder (runs/<name>-<timestamp>) holding metrics.json",
    )
    p.set_defaults(func=cmd_report)

    for verb_module in EXTRA_VERBS if verb not in PROCESS_VERBS else ():
        importlib.import_module(verb_module).add_parser(sub)

    p = sub.add_parser("compare", help="overlay two runs (e.g. L1 vs baseline)")
    p.add_argument("run_a", metavar="RUN_A", help="first run folder")
    p.add_argument("run_b", metavar="RUN_B", help="second run folder")
    p.add_argument(
        "-o",
        "--out",
        metavar="DIR",
        help="where the comparison goes (default: runs/compare-<A>-vs-<B>)",
    )
    p.add_argument(
        "--label",
        action="append",
        metavar="NAME",
        help="legend name of RUN_A, then of RUN_B (twice; default: each run's law, "
        "L1 predictor input and scenario)",
    )
    p.set_defaults(func=cmd_compare)
    for each in _subparsers(parser):
        each.formatter_class = HelpFormatter
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, _early_handler)
    words = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser(next((w for w in words if not w.startswith("-")), None))
    args = parser.parse_args(words)
    if os.environ.get("RUST_LOG"):  # Zenoh's own log (e.g. RUST_LOG=zenoh=info), on request
        import zenoh

        zenoh.init_log_from_env_or("error")
    try:
        return int(args.func(args))
    except UsageError as exc:
        print(f"zfleet: {exc}", file=sys.stderr)
        return ExitCode.USAGE
    except SessionError as exc:
        print(f"zfleet {args.verb}: {exc}", file=sys.stderr)
        return ExitCode.FAILED
    except KeyboardInterrupt:
        return ExitCode.INTERRUPTED


if __name__ == "__main__":
    sys.exit(main())
