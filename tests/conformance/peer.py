"""One writer or reader process of a conformance case, on zfleet or on CycloneDDS.

``python -m tests.conformance.peer BACKEND CONFIG_JSON`` (BACKEND: ``zfleet`` | ``dds``). The
config says the role, the QoS (a :class:`QoSProfile` as JSON, whatever the backend: the DDS side
maps it onto cyclonedds policies) and what to do; see :class:`Config`. The process prints JSON
lines on stdout: ``{"ready": true}`` once its entities exist, ``{"written": n, "refused": r}``
when a writer has written its ``count`` (``r`` of them refused), and ``{"result": {...}}``
when told ``stop``. Commands on stdin: ``go`` (a writer starts writing), ``strength N`` (a
writer changes its ownership strength), ``stop`` (print the result and exit).

The shape of a sample follows the OMG interoperability suite's ShapeType: ``color`` is the
instance (the key), ``n`` the increasing "size", ``w`` which writer sent it.
"""

from __future__ import annotations

import json
import os
import sys
import threading
import time
from collections import defaultdict
from typing import Any

import msgspec

from zfleet.middleware.dds.qos import (
    Durability,
    History,
    Liveliness,
    Ownership,
    QoSProfile,
    Reliability,
)

# Results list every sample up to this many; beyond, only the per-writer summaries.
MAX_LISTED = 5000


class Config(msgspec.Struct, kw_only=True):
    role: str  # writer | reader
    qos: QoSProfile
    topic: str = "Square"
    instances: list[str] = msgspec.field(default_factory=lambda: ["BLUE"])
    tag: int = 0  # writer: the "w" field of its samples
    count: int = 0  # writer: samples per instance (0: until "stop")
    period: float = 0.0  # writer: seconds between two rounds of writes
    pad: int = 0  # writer: payload bytes added to each sample
    work: float = 0.0  # reader: seconds of work per sample (a slow reader)
    read_period: float | None = None  # reader: take samples every read_period (None: listener)
    connect: list[str] = []  # zfleet: router endpoints
    callbacks: str = "direct"  # zfleet reader: how its callback runs
    max_seconds: float = 120.0  # the process exits by itself after this long


class Shape(msgspec.Struct):
    color: str
    n: int
    w: int
    pad: bytes = b""


def emit(obj: dict[str, Any]) -> None:
    sys.stdout.write(json.dumps(obj) + "\n")
    sys.stdout.flush()


def busy(seconds: float) -> None:
    """Spin for ``seconds`` (a reader's work per sample; sleep() is far too coarse)."""
    end = time.perf_counter() + seconds
    while time.perf_counter() < end:
        pass


class Record:
    """What a reader saw: samples, and the QoS events of its side."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.samples: list[tuple[str, int, int]] = []
        self.count = 0
        self.per: dict[str, dict[str, Any]] = {}
        self.events: dict[str, int] = defaultdict(int)
        self.lost = 0
        self.liveliness: list[bool] = []
        self.reads: list[list[tuple[str, int, int]]] = []
        self.t_first: float | None = None

    def sample(self, color: str, w: int, n: int) -> None:
        with self.lock:
            self.count += 1
            if self.t_first is None:
                self.t_first = time.time()
            if len(self.samples) < MAX_LISTED:
                self.samples.append((color, w, n))
            p = self.per.get(f"{w}/{color}")
            if p is None:
                self.per[f"{w}/{color}"] = {
                    "count": 1,
                    "first": n,
                    "last": n,
                    "in_order": True,
                    "increasing": True,
                }
                return
            p["count"] += 1
            if n != p["last"] + 1:
                p["in_order"] = False  # a gap, a duplicate or out of order
            if n <= p["last"]:
                p["increasing"] = False  # a duplicate or out of order
            p["last"] = max(p["last"], n)

    def event(self, name: str, n: int = 1) -> None:
        with self.lock:
            self.events[name] += n

    def result(self) -> dict[str, Any]:
        with self.lock:
            return {
                "count": self.count,
                "per": self.per,
                "events": dict(self.events),
                "lost": self.lost,
                "liveliness": self.liveliness,
                "samples": self.samples if self.count <= MAX_LISTED else None,
                "reads": self.reads,
                "t_first": self.t_first,
            }


# ---- zfleet -----------------------------------------------------------------------------------
class ZfleetPeer:
    def __init__(self, cfg: Config, rec: Record) -> None:
        from zfleet.middleware.dds.pubsub import Node
        from zfleet.middleware.dds.session import open_session

        self.cfg, self.rec = cfg, rec
        self.node = Node(
            open_session("client", connect=cfg.connect),
            f"conf-{cfg.role}",
            on_event=self._on_event,
            callbacks=cfg.callbacks,
        )  # type: ignore[arg-type]
        self.pubs: dict[str, Any] = {}
        self.sub: Any = None
        self._taken: dict[str, int] = defaultdict(lambda: -1)
        q = cfg.qos
        if cfg.role == "writer":
            for color in cfg.instances:
                self.pubs[color] = self.node.publisher(f"conf/{cfg.topic}/{color}", q)
        else:
            if cfg.read_period is not None and q.history is History.KEEP_ALL:
                # zfleet keeps no history under KEEP_ALL (the callback sees everything): a
                # polling reader keeps the RESOURCE_LIMITS bound per key instead.
                q = q.replace(history=History.KEEP_LAST, depth=q.history_bound)
            cb = self._on_sample if cfg.read_period is None else None
            self.sub = self.node.subscriber(f"conf/{cfg.topic}/*", Shape, q, cb)

    def _on_event(self, ev: Any) -> None:
        name = type(ev).__name__
        tag = msgspec.json.decode(msgspec.json.encode(ev))["event"]
        self.rec.event(tag)
        if name == "SampleLost":
            with self.rec.lock:
                self.rec.lost += ev.count
        elif name == "LivelinessChanged":
            with self.rec.lock:
                self.rec.liveliness.append(ev.alive)

    def _on_sample(self, msg: Shape, key: str) -> None:
        if self.cfg.work:
            busy(self.cfg.work)
        self.rec.sample(msg.color, msg.w, msg.n)

    def read(self) -> list[tuple[str, int, int]]:
        """Take what is new (DDS take()): samples of history() not taken before."""
        got: list[tuple[str, int, int]] = []
        for key in sorted(self.sub.keys()):
            for m in self.sub.history(key):
                k = f"{m.w}/{m.color}"
                if m.n > self._taken[k]:
                    self._taken[k] = m.n
                    got.append((m.color, m.w, m.n))
        for c, w, n in got:
            self.rec.sample(c, w, n)
        return got

    def write(self, color: str, n: int, pad: bytes) -> tuple[bool, float]:
        t0 = time.monotonic()
        ok = self.pubs[color].put(Shape(color, n, self.cfg.tag, pad))
        return ok, time.monotonic() - t0

    def set_strength(self, s: int) -> None:
        for p in self.pubs.values():
            p.set_ownership_strength(s)

    def writer_stats(self) -> dict[str, Any]:
        ps = list(self.pubs.values())
        # A put that timed out (history full for max_blocking_time) is a refused write, as
        # DDS's RETCODE_TIMEOUT; zfleet's readers count it too (a sequence gap).
        return {
            "put_errors": sum(p.put_errors + p.blocking_timeouts for p in ps),
            "blocking_timeouts": sum(p.blocking_timeouts for p in ps),
            "max_send_blocked": max((p.max_send_blocked for p in ps), default=0.0),
            "lost_on_link_cut": sum(p.samples_lost_on_link_cut for p in ps),
            "heartbeats": sum(p.heartbeats for p in ps),
            "events": self.node.counters.snapshot(),
        }

    def close(self) -> None:
        self.node.close()


# ---- CycloneDDS -------------------------------------------------------------------------------
def _dds_qos(q: QoSProfile) -> Any:
    from cyclonedds.core import Policy, Qos
    from cyclonedds.util import duration

    def d(s: float | None) -> Any:
        return duration(infinite=True) if s is None else duration(seconds=s)

    pol: list[Any] = [
        Policy.Reliability.Reliable(d(q.max_blocking_time))
        if q.reliability is Reliability.RELIABLE
        else Policy.Reliability.BestEffort,
        Policy.Durability.TransientLocal
        if q.durability is Durability.TRANSIENT_LOCAL
        else Policy.Durability.Volatile,
        Policy.History.KeepAll
        if q.history is History.KEEP_ALL
        else Policy.History.KeepLast(q.depth),
        Policy.Ownership.Exclusive
        if q.ownership is Ownership.EXCLUSIVE
        else Policy.Ownership.Shared,
        Policy.OwnershipStrength(q.ownership_strength),
        Policy.Deadline(d(q.deadline)),
        Policy.Lifespan(d(q.lifespan)),
        (
            Policy.Liveliness.ManualByTopic(d(q.lease))
            if q.liveliness is Liveliness.MANUAL_BY_TOPIC
            else Policy.Liveliness.Automatic(d(q.lease))
        ),
    ]
    history = pol[2]
    if q.history is History.KEEP_ALL:
        pol.append(
            Policy.ResourceLimits(
                max_samples=-1, max_instances=-1, max_samples_per_instance=q.history_bound
            )
        )
    if q.durability is Durability.TRANSIENT_LOCAL:
        # CycloneDDS keeps a TRANSIENT_LOCAL writer's history for late joiners as its
        # DURABILITY_SERVICE says (default KEEP_LAST 1): sized like the history, as zfleet's.
        pol.append(
            Policy.DurabilityService(
                cleanup_delay=0,
                history=history,
                max_samples=-1,
                max_instances=-1,
                max_samples_per_instance=q.history_bound,
            )
        )
    return Qos(*pol)


class DdsPeer:
    def __init__(self, cfg: Config, rec: Record) -> None:
        from cyclonedds.core import Listener
        from cyclonedds.domain import DomainParticipant
        from cyclonedds.pub import DataWriter
        from cyclonedds.sub import DataReader
        from cyclonedds.topic import Topic

        from .dds_types import ShapeType

        self.cfg, self.rec, self.cls = cfg, rec, ShapeType
        self.dp = DomainParticipant(int(os.environ.get("ZFLEET_CONF_DOMAIN", "0")))
        self.topic = Topic(self.dp, cfg.topic, ShapeType)
        self.qos = _dds_qos(cfg.qos)
        self.put_errors = 0
        self.blocking_timeouts = 0
        r = self.rec

        def status(name: str) -> Any:
            return lambda entity, st: r.event(name)

        def on_lost(entity: Any, st: Any) -> None:
            r.event("sample_lost")
            with r.lock:
                r.lost += int(st.total_count_change)

        def on_liveliness(entity: Any, st: Any) -> None:
            r.event("liveliness_changed")
            with r.lock:
                if st.alive_count_change > 0:
                    r.liveliness.append(True)
                if st.not_alive_count_change > 0:
                    r.liveliness.append(False)

        if cfg.role == "reader" and cfg.read_period is None:
            extra: dict[str, Any] = {"on_data_available": self._on_data}
        else:
            extra = {}
        listener = Listener(
            **extra,
            on_requested_incompatible_qos=status("incompatible_qos"),
            on_offered_incompatible_qos=status("incompatible_qos"),
            on_requested_deadline_missed=status("deadline_missed"),
            on_offered_deadline_missed=status("deadline_missed"),
            on_liveliness_lost=status("liveliness_lost"),
            on_liveliness_changed=on_liveliness,
            on_sample_lost=on_lost,
        )
        if cfg.role == "writer":
            self.writer = DataWriter(self.dp, self.topic, qos=self.qos, listener=listener)
        else:
            self.reader = DataReader(self.dp, self.topic, qos=self.qos, listener=listener)

    def _on_data(self, reader: Any) -> None:
        for s in reader.take(N=256):
            if not getattr(s.sample_info, "valid_data", True):
                continue
            if self.cfg.work:
                busy(self.cfg.work)
            self.rec.sample(s.color, int(s.w), int(s.n))

    def read(self) -> list[tuple[str, int, int]]:
        got = [
            (s.color, int(s.w), int(s.n))
            for s in self.reader.take(N=10_000)
            if getattr(s.sample_info, "valid_data", True)
        ]
        for c, w, n in got:
            self.rec.sample(c, w, n)
        return got

    def write(self, color: str, n: int, pad: bytes) -> tuple[bool, float]:
        t0 = time.monotonic()
        try:
            self.writer.write(self.cls(color=color, n=n, w=self.cfg.tag, pad=list(pad)))
            ok = True
        except Exception:  # DDSException: RETCODE_TIMEOUT after max_blocking_time
            self.put_errors += 1
            ok = False
        blocked = time.monotonic() - t0
        if blocked > self.cfg.qos.max_blocking_time:
            self.blocking_timeouts += 1
        return ok, blocked

    def set_strength(self, s: int) -> None:
        from cyclonedds.core import Policy, Qos

        self.writer.set_qos(Qos(Policy.OwnershipStrength(s)))

    def writer_stats(self) -> dict[str, Any]:
        return {
            "put_errors": self.put_errors,
            "blocking_timeouts": self.blocking_timeouts,
            "max_send_blocked": None,
            "lost_on_link_cut": None,
            "heartbeats": None,
            "events": dict(self.rec.events),
        }

    def close(self) -> None:
        return None


# ---- roles ------------------------------------------------------------------------------------
def run_writer(peer: ZfleetPeer | DdsPeer, cfg: Config, commands: Any) -> dict[str, Any]:
    go = threading.Event()
    stop = threading.Event()
    lock = threading.Lock()

    def control() -> None:
        for line in commands:
            word, _, arg = line.strip().partition(" ")
            if word == "go":
                go.set()
            elif word == "strength":
                with lock:
                    peer.set_strength(int(arg))
                emit({"strength": int(arg)})
            elif word == "stop":
                break
        stop.set()
        go.set()

    threading.Thread(target=control, daemon=True).start()
    emit({"ready": True})
    go.wait(cfg.max_seconds)
    pad = bytes(cfg.pad)
    sent = failed = 0
    max_blocked = 0.0
    t0 = time.monotonic()
    n = 0
    while not stop.is_set() and (cfg.count == 0 or n < cfg.count):
        n += 1
        for color in cfg.instances:
            with lock:
                ok, blocked = peer.write(color, n, pad)
            sent += 1
            failed += not ok
            max_blocked = max(max_blocked, blocked)
        if cfg.count and n == cfg.count:
            emit({"written": sent, "refused": failed})
        if cfg.period:
            stop.wait(cfg.period)
        if time.monotonic() - t0 > cfg.max_seconds:
            break
    elapsed = time.monotonic() - t0
    stop.wait(cfg.max_seconds)
    return {
        "sent": sent,
        "false_returns": failed,
        "max_blocked": max_blocked,
        "elapsed": elapsed,
        **peer.writer_stats(),
    }


def run_reader(
    peer: ZfleetPeer | DdsPeer, cfg: Config, rec: Record, commands: Any
) -> dict[str, Any]:
    stop = threading.Event()

    def control() -> None:
        for line in commands:
            if line.strip() == "stop":
                break
        stop.set()

    threading.Thread(target=control, daemon=True).start()
    emit({"ready": True})
    if cfg.read_period is not None:
        while not stop.wait(cfg.read_period):
            got = peer.read()
            with rec.lock:
                rec.reads.append(got)
    else:
        while not stop.wait(0.5):  # progress, so a case can wait for a slow reader to drain
            with rec.lock:
                emit({"progress": rec.count, "lost": rec.lost})
    return rec.result()


def main() -> None:
    backend, raw = sys.argv[1], sys.argv[2]
    cfg = msgspec.json.decode(raw, type=Config)
    rec = Record()
    peer: ZfleetPeer | DdsPeer = ZfleetPeer(cfg, rec) if backend == "zfleet" else DdsPeer(cfg, rec)
    threading.Timer(cfg.max_seconds + 30, lambda: os._exit(3)).start()  # never outlive a test
    try:
        if cfg.role == "writer":
            res = run_writer(peer, cfg, sys.stdin)
            res["events"] = {**res.get("events", {}), **dict(rec.events)}
        else:
            res = run_reader(peer, cfg, rec, sys.stdin)
        emit({"result": res})
    finally:
        peer.close()
    os._exit(0)


if __name__ == "__main__":
    main()
