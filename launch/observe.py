"""``zfleet observe``: a read-only Zenoh client that feeds a running fleet into rerun.

The observer attaches at any time (obstacles, scenario summary and world status are LATCHED, so
a late joiner gets them at once), declares subscribers only (never a publisher, never a
liveliness token) and logs on the ``sim_time`` timeline taken from the messages' ``t``.

Threads: Zenoh callbacks only append ``(kind, msg)`` to a bounded deque (drop-oldest); one worker
thread drains it and talks to rerun. A slow rerun sink therefore never holds a Zenoh receive
thread, and if the worker falls behind the oldest samples are discarded (counted in
``observer/dropped``). Poses are decimated to ``--rate`` Hz of sim time.

Why a frozen (SIGSTOP) observer does not stall the fleet (docs/OBSERVER.md has the numbers):
Zenoh has no subscriber-side QoS; congestion control is the *publisher's*. The fleet's state,
shared, cmd and diag keys are RELIABLE + KEEP_ALL, i.e. Zenoh BLOCK, and the router forwards
them to the observer's link with that setting; only ``metrics`` is BEST_EFFORT (DROP). So the
observer keeps its link's BLOCK traffic small: it subscribes to ``state/*`` (a few hundred bytes
per vehicle per tick), ``metrics``, the rare ``diag/*`` and the latched keys, and *not* to
``shared/*``, ``cmd/*`` or the clock. A 10 s freeze queues about 1-2 MB, which the router's TX
queue and the kernel socket buffers absorb: the router's forwarding to the agents never waits.
A freeze long enough to fill them would stall the router's forwarding for at most Zenoh's
``transport/link/tx/queue/congestion_control/block/wait_before_close`` (5 s by default) before
it closes the observer's link (the observer, a client, reconnects on SIGCONT). Making even that
impossible needs an observer-only key published with SENSOR_DATA (DROP) by the world.

World frame is NED (x north, y east, z down); ``world`` is logged with ViewCoordinates FRD so
the viewer shows altitude up.

Entity tree::

    world                       ViewCoordinates FRD (= NED)
    world/surface               water surface, a thin translucent box at z = 0
    world/obstacles/cylinders   Cylinders3D (vertical, infinite in the model; drawn finite)
    world/obstacles/spheres     Ellipsoids3D
    world/vehicles/<id>         UAV: orange flat box; AUV: blue torpedo ellipsoid (pose, label)
    world/trails/<id>           LineStrips3D of the last ``--trail`` seconds
    world/links                 leader -> follower segments
    world/hull                  leaders' horizontal convex hull (at the followers' mean depth)
    metrics/<name>              Scalars: formation_error_m, containment_error_m,
                                min_separation_m, min_clearance_m
    diag/<id>/<name>            Scalars: controller internals (L1 estimates) from AgentDiag
    observer/dropped            Scalars: samples the observer discarded so far
    status                      TextLog of the world status
"""

from __future__ import annotations

import argparse
import logging
import math
import signal
import sys
import threading
import time
import tomllib
from collections import deque
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from zfleet.middleware.fleet.exitcodes import ExitCode
from zfleet.middleware.models.hull import hull_ring

from .webview import LOOPBACK, WebViewerError

log = logging.getLogger("zfleet.observe")

UAV_COLOR = (255, 140, 0)
AUV_COLOR = (30, 120, 255)
LEADER_LINK_COLOR = (200, 200, 200)
HULL_COLOR = (0, 200, 90)
OBSTACLE_COLOR = (200, 40, 40, 160)
SURFACE_COLOR = (40, 140, 220, 50)
METRIC_FIELDS = ("formation_error_m", "containment_error_m", "min_separation_m", "min_clearance_m")


def euler_to_quat_xyzw(roll: float, pitch: float, yaw: float) -> tuple[float, float, float, float]:
    """ZYX (yaw, pitch, roll) Euler angles -> unit quaternion (x, y, z, w), body to NED."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return (
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
        cr * cp * cy + sr * sp * sy,
    )


class SampleQueue:
    """Bounded drop-oldest queue fed from Zenoh callbacks (append only: cheap, lock-free)."""

    def __init__(self, maxlen: int = 4096) -> None:
        self._q: deque[tuple[str, Any]] = deque(maxlen=maxlen)
        self.dropped = 0

    def push(self, kind: str, msg: Any) -> None:
        if len(self._q) == self._q.maxlen:
            self.dropped += 1  # the append below discards the oldest sample
        self._q.append((kind, msg))

    def drain(self, limit: int = 100_000) -> list[tuple[str, Any]]:
        out: list[tuple[str, Any]] = []
        try:
            while len(out) < limit:
                out.append(self._q.popleft())
        except IndexError:
            pass
        return out

    def __len__(self) -> int:
        return len(self._q)


class RerunLogger:
    """Turns fleet messages into rerun entities on the ``sim_time`` timeline."""

    def __init__(self, rec: Any, rate_hz: float = 20.0, trail_s: float = 20.0) -> None:
        import rerun as rr

        self.rr = rr
        self.rec = rec
        self.period = 1.0 / rate_hz if rate_hz > 0 else 0.0
        self.trail_len = max(2, int(trail_s * max(rate_hz, 1.0)))
        self.kinds: dict[str, str] = {}
        self.roles: dict[str, str] = {}
        self.leader_of: dict[str, list[str]] = {}
        self.positions: dict[str, np.ndarray] = {}
        self.trails: dict[str, deque[tuple[float, ...]]] = {}
        self.last_t: dict[str, float] = {}
        self.last_frame_t = -math.inf
        self.z_range = (-20.0, 15.0)
        self.counts: dict[str, int] = {}
        rec.log("world", rr.ViewCoordinates.FRD, static=True)

    # ---- helpers -------------------------------------------------------------------------
    def _time(self, t: float) -> None:
        self.rec.set_time("sim_time", duration=float(t))

    def _count(self, what: str) -> None:
        self.counts[what] = self.counts.get(what, 0) + 1

    # ---- latched -------------------------------------------------------------------------
    def scenario(self, msg: Any) -> None:
        """ScenarioSummary: kinds, roles, leader links, and the surface extent."""
        rr = self.rr
        self._count("scenario")
        followers: list[str] = []
        leaders: list[str] = []
        for vid, kind, role in msg.vehicles:
            self.kinds[vid] = kind
            self.roles[vid] = role
            (leaders if role == "leader" else followers).append(vid)
        parsed: dict[str, Any] = {}
        if msg.toml:
            try:
                parsed = tomllib.loads(msg.toml)
            except tomllib.TOMLDecodeError:
                parsed = {}
        named = {
            v.get("id"): v.get("leader") for v in parsed.get("vehicles", []) if isinstance(v, dict)
        }
        for f in followers:
            lead = named.get(f)
            self.leader_of[f] = [lead] if isinstance(lead, str) and lead in leaders else leaders
        xy = [np.zeros(2)]
        path = parsed.get("path")
        wps = path.get("waypoints") if isinstance(path, dict) else None
        if wps:
            xy.extend(np.asarray(w, float)[:2] for w in wps)
        for v in parsed.get("vehicles", []):
            if isinstance(v, dict) and v.get("start"):
                xy.append(np.asarray(v["start"], float)[:2])
        pts = np.array(xy)
        lo, hi = pts.min(axis=0) - 15.0, pts.max(axis=0) + 15.0
        centre, half = (lo + hi) / 2, (hi - lo) / 2
        self.rec.log(
            "world/surface",
            rr.Boxes3D(
                centers=[(centre[0], centre[1], 0.0)],
                half_sizes=[(half[0], half[1], 0.01)],
                colors=[SURFACE_COLOR],
                fill_mode="solid",
            ),
            static=True,
        )
        self.rec.log(
            "status",
            rr.TextLog(f"scenario {msg.name} ({msg.task}), {len(msg.vehicles)} vehicles"),
            static=True,
        )

    def obstacles(self, msg: Any) -> None:
        """Obstacles: vertical cylinders and spheres (static)."""
        rr = self.rr
        self._count("obstacles")
        cyl = [o for o in msg.obstacles if o.shape == "cylinder"]
        sph = [o for o in msg.obstacles if o.shape == "sphere"]
        z0, z1 = self.z_range
        self.rec.log(
            "world/obstacles/cylinders",
            rr.Cylinders3D(
                centers=[(o.center[0], o.center[1], (z0 + z1) / 2) for o in cyl],
                radii=[o.radius for o in cyl],
                lengths=[z1 - z0] * len(cyl),
                colors=[OBSTACLE_COLOR] * len(cyl),
                fill_mode="solid",
            ),
            static=True,
        )
        self.rec.log(
            "world/obstacles/spheres",
            rr.Ellipsoids3D(
                centers=[o.center for o in sph],
                half_sizes=[(o.radius,) * 3 for o in sph],
                colors=[OBSTACLE_COLOR] * len(sph),
                fill_mode="solid",
            ),
            static=True,
        )

    def status(self, msg: Any) -> None:
        self._count("status")
        self._time(msg.t)
        level = "ERROR" if msg.state == "failed" else "INFO"
        text = f"world {msg.state} at k={msg.k}" + (f": {msg.detail}" if msg.detail else "")
        self.rec.log("status", self.rr.TextLog(text, level=level))

    # ---- streams -------------------------------------------------------------------------
    def state(self, msg: Any) -> None:
        """VehicleState: pose + trail, decimated to the logger's rate in sim time."""
        rr = self.rr
        vid = msg.id
        self._count("state")
        last = self.last_t.get(vid, -math.inf)
        if msg.t < last:  # time went backwards: a new run on the same fleet
            self.trails.pop(vid, None)
            self.last_frame_t = -math.inf
        elif msg.t < last + self.period - 1e-9:
            self.positions[vid] = np.asarray(msg.position, float)
            return
        self.last_t[vid] = msg.t
        self.kinds.setdefault(vid, msg.kind)
        pos = tuple(float(v) for v in msg.position)
        self.positions[vid] = np.asarray(pos)
        self._time(msg.t)
        quat = rr.Quaternion(xyzw=euler_to_quat_xyzw(*msg.euler))
        if msg.kind == "uav":
            shape: Any = rr.Boxes3D(
                centers=[pos],
                half_sizes=[(0.6, 0.6, 0.12)],
                quaternions=[quat],
                colors=[UAV_COLOR],
                labels=[vid],
                fill_mode="solid",
            )
        else:
            shape = rr.Ellipsoids3D(
                centers=[pos],
                half_sizes=[(0.9, 0.2, 0.2)],
                quaternions=[quat],
                colors=[AUV_COLOR],
                labels=[vid],
                fill_mode="solid",
            )
        self.rec.log(f"world/vehicles/{vid}", shape)
        trail = self.trails.setdefault(vid, deque(maxlen=self.trail_len))
        trail.append(pos)
        if len(trail) >= 2:
            color = UAV_COLOR if msg.kind == "uav" else AUV_COLOR
            self.rec.log(
                f"world/trails/{vid}", rr.LineStrips3D([list(trail)], colors=[color], radii=[0.04])
            )
        if msg.t >= self.last_frame_t + self.period - 1e-9:
            self.last_frame_t = msg.t
            self._frame()

    def _frame(self) -> None:
        """Leader-follower links and the leaders' hull from the latest positions."""
        rr = self.rr
        segs = [
            [self.positions[f].tolist(), self.positions[lead].tolist()]
            for f, leads in self.leader_of.items()
            if f in self.positions
            for lead in leads
            if lead in self.positions
        ]
        if segs:
            self.rec.log(
                "world/links",
                rr.LineStrips3D(segs, colors=[LEADER_LINK_COLOR] * len(segs), radii=[0.02]),
            )
        leaders = [v for v, r in self.roles.items() if r == "leader" and v in self.positions]
        if len(leaders) >= 3:
            hull = hull_ring(np.array([self.positions[v][:2] for v in leaders]))
            fol = [
                self.positions[v][2]
                for v, r in self.roles.items()
                if r != "leader" and v in self.positions
            ]
            z = float(np.mean(fol)) if fol else 0.0
            ring = [(float(x), float(y), z) for x, y in hull]
            ring.append(ring[0])
            self.rec.log("world/hull", rr.LineStrips3D([ring], colors=[HULL_COLOR], radii=[0.05]))

    def metrics(self, msg: Any) -> None:
        self._count("metrics")
        self._time(msg.t)
        for name in METRIC_FIELDS:
            value = float(getattr(msg, name))
            if math.isfinite(value):
                self.rec.log(f"metrics/{name}", self.rr.Scalars(value))

    def diag(self, msg: Any) -> None:
        self._count("diag")
        self._time(msg.t)
        for name, value in msg.controller.items():
            if isinstance(value, int | float) and math.isfinite(value):
                self.rec.log(f"diag/{msg.id}/{name}", self.rr.Scalars(float(value)))

    def dropped(self, t: float, n: int) -> None:
        self._time(t)
        self.rec.log("observer/dropped", self.rr.Scalars(float(n)))


class Observer:
    """Subscribes read-only to one fleet and logs it to a rerun recording from a worker."""

    def __init__(
        self,
        node: Any,
        fleet: str,
        rec: Any,
        rate_hz: float = 20.0,
        trail_s: float = 20.0,
        queue_len: int = 4096,
    ) -> None:
        from zfleet.middleware.dds.qos import CONTROL, LATCHED, SENSOR_DATA
        from zfleet.middleware.fleet.keys import FleetKeys
        from zfleet.middleware.fleet.messages import (
            AgentDiag,
            MetricsSample,
            Obstacles,
            ScenarioSummary,
            VehicleState,
            WorldStatus,
        )

        self.node = node
        self.keys = k = FleetKeys(fleet)
        self.queue = SampleQueue(queue_len)
        self.logger = RerunLogger(rec, rate_hz, trail_s)
        self.stop_event = threading.Event()
        self.done = threading.Event()
        self.world_state = ""
        self._world_seen = False

        def push(kind: str) -> Callable[[Any, str], None]:
            return lambda msg, _key: self.queue.push(kind, msg)

        # Subscriber QoS only shapes the local keeping (see module docstring for the link).
        node.subscriber(k.scenario, ScenarioSummary, LATCHED, push("scenario"))
        node.subscriber(k.obstacles, Obstacles, LATCHED, push("obstacles"))
        node.subscriber(k.status, WorldStatus, LATCHED, self._on_status)
        node.subscriber(k.state("*"), VehicleState, SENSOR_DATA, push("state"))
        node.subscriber(k.metrics, MetricsSample, SENSOR_DATA, push("metrics"))
        node.subscriber(k.diag("*"), AgentDiag, CONTROL, push("diag"))
        node.liveliness(k.alive("world", "*"), self._on_world_alive)
        self._worker = threading.Thread(target=self._work, name="observe-rerun", daemon=True)

    def _on_status(self, msg: Any, _key: str) -> None:
        self.queue.push("status", msg)
        self.world_state = msg.state
        if msg.state in ("done", "failed"):
            self.done.set()

    def _on_world_alive(self, _key: str, up: bool) -> None:
        if up:
            self._world_seen = True
        elif self._world_seen:
            log.info("the world went away")
            self.done.set()

    def _work(self) -> None:
        lg = self.logger
        handlers: dict[str, Callable[[Any], None]] = {
            "scenario": lg.scenario,
            "obstacles": lg.obstacles,
            "status": lg.status,
            "state": lg.state,
            "metrics": lg.metrics,
            "diag": lg.diag,
        }
        reported = 0
        last_t = 0.0
        while True:
            batch = self.queue.drain()
            for kind, msg in batch:
                try:
                    handlers[kind](msg)
                    last_t = getattr(msg, "t", last_t)
                except Exception as exc:  # one bad sample must not kill the observer
                    self.node.ratelog.warning(f"log:{kind}", "logging %s failed: %r", kind, exc)
            if self.queue.dropped != reported:
                reported = self.queue.dropped
                lg.dropped(last_t, reported)
            if not batch:
                if self.stop_event.is_set():
                    return
                time.sleep(0.02)

    def run(
        self,
        duration: float | None = None,
        linger: float = 0.5,
        alive: Callable[[], bool] | None = None,
    ) -> int:
        """Log until stopped, the world is done/gone, or ``duration`` wall seconds pass.

        ``alive``: the sink's health (the web viewer's server); when it says False the observer
        stops and returns ExitCode.FAILED.
        """
        self._worker.start()
        print(f"zfleet observe: attached to fleet {self.keys.fleet!r}", flush=True)
        end = time.monotonic() + duration if duration is not None else math.inf
        code = ExitCode.OK
        while not self.stop_event.is_set() and not self.done.is_set():
            if time.monotonic() >= end:
                break
            if alive is not None and not alive():
                log.error("the rerun sink went away; stopping")
                code = ExitCode.FAILED
                break
            self.stop_event.wait(0.1)
        if self.done.is_set():
            time.sleep(linger)  # the last states / metrics still in flight
        self.stop_event.set()
        self._worker.join(timeout=30.0)
        log.info("observer: %s, dropped %d", self.logger.counts, self.queue.dropped)
        return code

    def stop(self) -> None:
        self.stop_event.set()


def web_blueprint() -> Any:
    """The layout a browser opens with: the 3D fleet left, metrics and status right.

    The blueprint and selection panels start collapsed (a remote observer watches; the buttons
    top right bring them back); the time panel keeps its play / follow controls.
    """
    import rerun.blueprint as rrb

    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Spatial3DView(origin="/world", name="fleet"),
            rrb.Vertical(
                rrb.TimeSeriesView(origin="/metrics", name="metrics"),
                rrb.TextLogView(origin="/status", name="status"),
                row_shares=[3, 1],
            ),
            column_shares=[3, 1],
        ),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        rrb.TimePanel(state="collapsed"),
    )


def _open_sink(args: argparse.Namespace) -> tuple[Any, Any]:
    """A rerun RecordingStream wired to the sink the flags ask for, and the web viewer if any."""
    import rerun as rr

    rec = rr.RecordingStream(f"zfleet_{args.fleet}", make_default=False)
    viewer = None
    if args.save:
        Path(args.save).parent.mkdir(parents=True, exist_ok=True)
        rec.save(args.save)
        print(f"zfleet observe: saving to {args.save}", flush=True)
    elif args.connect_viewer:
        rec.connect_grpc(args.connect_viewer)
    elif args.web:
        from .webview import serve

        viewer = serve(args.web_host, args.web_port or 0, args.grpc_port or 0)
        try:
            rec.connect_grpc(viewer.grpc_url, default_blueprint=web_blueprint())
        except Exception:
            viewer.close()
            raise
        print(f"zfleet observe: web viewer: {viewer.url}", flush=True)
    else:
        rec.spawn()
    return rec, viewer


def _check_port(value: int | None, flag: str) -> str | None:
    if value is not None and not 0 <= value <= 65535:
        return f"{flag} must be a TCP port in 0..65535 (0: a free one), got {value}"
    return None


def cmd_observe(args: argparse.Namespace) -> int:
    """Entry point of ``zfleet observe``."""
    from zfleet.launch.errors import open_cli_session
    from zfleet.middleware.fleet.keys import check_name

    logging.basicConfig(
        level=logging.DEBUG if getattr(args, "verbose", False) else logging.INFO,
        format="%(levelname)-7s %(name)s: %(message)s",
        stream=sys.stderr,
    )
    try:
        check_name(args.fleet, "fleet")
    except ValueError as exc:
        print(f"zfleet: {exc}", file=sys.stderr)
        return ExitCode.USAGE
    if args.duration is not None and args.duration <= 0:
        print(f"zfleet: --duration must be > 0, got {args.duration}", file=sys.stderr)
        return ExitCode.USAGE
    for value, flag in ((args.web_port, "--web-port"), (args.grpc_port, "--grpc-port")):
        if problem := _check_port(value, flag):
            print(f"zfleet: {problem}", file=sys.stderr)
            return ExitCode.USAGE
    session = open_cli_session(
        args.zmode, connect=args.connect or (), config_file=args.zenoh_config, fleet=args.fleet
    )
    return _observe(args, session)


def _observe(args: argparse.Namespace, session: Any) -> int:
    """Open the sink, attach, log until the world is done (--web: until stopped), clean up."""
    from zfleet.middleware.dds.pubsub import Node

    node = Node(session, "observer")
    rec = viewer = None
    started = time.monotonic()
    try:
        try:
            rec, viewer = _open_sink(args)
        except WebViewerError as exc:
            print(f"zfleet observe: cannot serve the web viewer: {exc}", file=sys.stderr)
            return ExitCode.FAILED
        except Exception as exc:
            print(f"zfleet: cannot open the rerun sink: {exc}", file=sys.stderr)
            return ExitCode.FAILED
        obs = Observer(node, args.fleet, rec, rate_hz=args.rate, trail_s=args.trail)
        interrupted = threading.Event()

        def on_signal(_s: int, _f: Any) -> None:
            interrupted.set()
            obs.stop()

        old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
        try:
            alive = viewer.alive if viewer is not None else None
            code = obs.run(args.duration, alive=alive)
            if viewer is not None and code == ExitCode.OK and not interrupted.is_set():
                code = _keep_serving(viewer, interrupted, started, args.duration)
            return code
        finally:
            for s, h in old.items():
                signal.signal(s, h)
    finally:
        node.close()  # explicit: a callback subscriber can hang interpreter exit otherwise
        if rec is not None:
            try:
                rec.flush()
                rec.disconnect()
            except Exception as exc:  # a sink that went away must not turn a stop into a crash
                log.warning("the rerun sink did not take the last samples: %s", exc)
        if viewer is not None:
            viewer.close()


def _keep_serving(
    viewer: Any, interrupted: threading.Event, started: float, duration: float | None
) -> int:
    """After the world is done, a browser may still want the run: serve until told to stop."""
    end = started + duration if duration is not None else math.inf
    if time.monotonic() >= end:
        return ExitCode.OK
    until = "Ctrl-C" if duration is None else f"Ctrl-C or {duration:g} s after the start"
    print(f"zfleet observe: the world is done; the web viewer stays up until {until}", flush=True)
    while not interrupted.is_set() and time.monotonic() < end:
        if not viewer.alive():
            return _viewer_died(viewer)
        interrupted.wait(0.2)
    return ExitCode.OK


def _viewer_died(viewer: Any) -> int:
    print(
        f"zfleet observe: the web viewer server (pid {viewer.proc.pid}) exited with "
        f"{viewer.proc.returncode}: {viewer.log_tail(300).strip()}",
        file=sys.stderr,
    )
    return ExitCode.FAILED


def observer_args(fleet: str, connect: Sequence[str], sink: Sequence[str]) -> list[str]:
    """The ``zfleet`` argv of an observer child (used by ``zfleet run --observe/--record``)."""
    args = ["observe", "--fleet", fleet, *sink]
    for ep in connect:
        args += ["--connect", ep]
    return args


def add_parser(subparsers: Any) -> None:
    """Register ``zfleet observe``."""
    p = subparsers.add_parser(
        "observe",
        help="attach read-only to a running fleet and feed rerun",
        description="Subscribe read-only to a fleet's keys (late joiners get obstacles and the "
        "scenario at once) and log poses, trails, links, hull, obstacles and "
        "metrics to rerun on the sim_time timeline.",
    )
    p.add_argument("--fleet", default="default", metavar="NAME", help="fleet name")
    sink = p.add_mutually_exclusive_group()
    sink.add_argument("--spawn", action="store_true", help="spawn a local viewer (default)")
    sink.add_argument(
        "--connect-viewer",
        metavar="URL",
        help="stream to a running viewer, e.g. rerun+http://127.0.0.1:9876/proxy",
    )
    sink.add_argument(
        "--web",
        action="store_true",
        help="serve rerun's web viewer fed live from the fleet and print its URL "
        "(a remote observer needs only a browser; docs/TOOLS.md)",
    )
    sink.add_argument("--serve-web", dest="web", action="store_true", help=argparse.SUPPRESS)
    sink.add_argument("--save", metavar="FILE.rrd", help="write an .rrd file")
    w = p.add_argument_group("web viewer (--web)")
    w.add_argument(
        "--web-host",
        default=LOOPBACK,
        metavar="ADDR",
        help="address both web servers bind to: 127.0.0.1 is this machine only, "
        "0.0.0.0 every interface (browsers on other machines)",
    )
    w.add_argument(
        "--web-port",
        type=int,
        metavar="PORT",
        help="HTTP port of the viewer page (default: a free port)",
    )
    w.add_argument(
        "--grpc-port",
        type=int,
        metavar="PORT",
        help="gRPC port the page reads the recording from (default: a free port)",
    )
    p.add_argument(
        "--duration",
        type=float,
        metavar="S",
        help="stop after S wall seconds (default: when the world is done; with --web "
        "on Ctrl-C, so a browser can still look at the finished run)",
    )
    p.add_argument(
        "--rate",
        type=float,
        default=20.0,
        metavar="HZ",
        help="pose logging rate in sim time (default 20)",
    )
    p.add_argument(
        "--trail",
        type=float,
        default=20.0,
        metavar="S",
        help="trail length in sim seconds (default 20)",
    )
    g = p.add_argument_group("zenoh")
    g.add_argument(
        "--connect",
        action="append",
        metavar="EP",
        help="router endpoint, e.g. tcp/127.0.0.1:7447 (repeatable)",
    )
    g.add_argument(
        "--zmode",
        choices=["client", "peer"],
        default="client",
        help="zenoh session mode (default client)",
    )
    g.add_argument("--zenoh-config", metavar="FILE", help="zenoh JSON5 config file")
    p.set_defaults(func=cmd_observe)
