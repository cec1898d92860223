"""One process of a two-process pub/sub benchmark: ``python -m bench.peer ROLE BACKEND CFG``.

Roles: ``echo`` (returns every ping), ``ping`` (measures round trips), ``sink`` (counts),
``source`` (sends ``n`` messages back to back). Backends: ``zfleet`` (typed Node pub/sub with
the Table 6 profile), ``raw`` (zenoh-python put / declare_subscriber on the same bytes),
``decode`` (raw, plus by hand what no typed layer in Python can skip: the writer builds and
encodes each VehicleState, the reader decodes it), ``dds`` (CycloneDDS-python, RELIABLE +
KEEP_ALL, an IdlStruct with the same fields, WaitSet + take loop) and ``dds-octets`` (the same
DDS entities on an octet[320] carrying VehicleState's msgpack bytes).

Protocol with the parent (bench.pubsub): the child prints one JSON line ``{"ready": true}``
once its entities exist, then reads ``go`` / ``quit`` lines on stdin, and prints its result
as one JSON line. Times are CLOCK_MONOTONIC (system-wide, comparable across processes).
"""

from __future__ import annotations

import json
import sys
import threading
import time
from collections.abc import Callable
from typing import Any

import msgspec

from .payload import dds_sample, dds_type, sample_bytes, sample_state

PING, PONG, DATA = "bench/ping", "bench/pong", "bench/data"


def emit(obj: dict[str, Any]) -> None:
    sys.stdout.write(json.dumps(obj) + "\n")
    sys.stdout.flush()


class Stdin:
    """Reads control lines from the parent on a thread; ``wait(word)`` blocks for one."""

    def __init__(self) -> None:
        self._seen: set[str] = set()
        self._cond = threading.Condition()
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        for line in sys.stdin:
            with self._cond:
                self._seen.add(line.strip())
                self._cond.notify_all()
        with self._cond:  # parent gone: behave as if told to quit
            self._seen.add("quit")
            self._cond.notify_all()

    def wait(self, word: str, timeout: float | None = None) -> bool:
        with self._cond:
            return self._cond.wait_for(lambda: word in self._seen or "quit" in self._seen, timeout)

    def has(self, word: str) -> bool:
        with self._cond:
            return word in self._seen


# ---- backends ---------------------------------------------------------------------------
# Each backend offers: sender(key) -> send(i), echoer(in_key, out_key), subscribe(key, cb),
# wait_matched(n, timeout) and close(). ``cb`` gets no argument (the message is consumed).


class ZenohBackend:
    """zfleet typed pub/sub (typed=True) or raw zenoh-python on the same session config;
    ``decode``: raw, with msgspec by hand: the writer encodes each message, the reader (and
    the echo) decodes it."""

    def __init__(self, cfg: dict[str, Any], typed: bool, decode: bool = False) -> None:
        import zenoh

        from zfleet.middleware.dds.pubsub import Node
        from zfleet.middleware.dds.session import open_session

        self.zenoh = zenoh
        self.typed = typed
        self.decode = decode
        if cfg["topology"] == "router":
            self.session = open_session("client", connect=cfg["connect"])
        else:
            self.session = open_session(
                "peer", connect=cfg.get("connect", ()), listen=cfg.get("listen", ())
            )
        self.node = Node(self.session, "bench")
        self._raw: list[Any] = []

    def _raw_pub(self, key: str) -> Any:
        z = self.zenoh
        pub = self.session.declare_publisher(
            key, congestion_control=z.CongestionControl.BLOCK, reliability=z.Reliability.RELIABLE
        )
        self._raw.append(pub)
        return pub

    def sender(self, key: str) -> Callable[[int], None]:
        if self.typed:
            from zfleet.middleware.fleet.topics import TABLE6

            pub = self.node.publisher(key, TABLE6)
            base = sample_state()
            replace = msgspec.structs.replace
            return lambda i: pub.put(replace(base, k=i))
        raw = self._raw_pub(key)
        if self.decode:  # a typed writer's least: build and encode each message
            base, enc = sample_state(), msgspec.msgpack.Encoder().encode
            replace = msgspec.structs.replace
            return lambda i: raw.put(enc(replace(base, k=i)))
        payload = sample_bytes()
        return lambda i: raw.put(payload)

    def subscribe(self, key: str, cb: Callable[[], None]) -> None:
        if self.typed:
            from zfleet.middleware.fleet.messages import VehicleState
            from zfleet.middleware.fleet.topics import TABLE6

            self.node.subscriber(key, VehicleState, TABLE6, lambda _m, _k: cb())
        elif self.decode:
            from zfleet.middleware.fleet.messages import VehicleState

            dec = msgspec.msgpack.Decoder(VehicleState).decode

            def on_typed(sample: Any) -> None:
                dec(sample.payload.to_bytes())
                cb()

            self._raw.append(self.session.declare_subscriber(key, on_typed))
        else:

            def on_sample(sample: Any) -> None:
                sample.payload.to_bytes()
                cb()

            self._raw.append(self.session.declare_subscriber(key, on_sample))

    def echoer(self, in_key: str, out_key: str) -> None:
        if self.typed:
            from zfleet.middleware.fleet.messages import VehicleState
            from zfleet.middleware.fleet.topics import TABLE6

            pub = self.node.publisher(out_key, TABLE6)
            self.node.subscriber(in_key, VehicleState, TABLE6, lambda m, _k: pub.put(m))
        elif self.decode:
            from zfleet.middleware.fleet.messages import VehicleState

            dec, enc = msgspec.msgpack.Decoder(VehicleState).decode, msgspec.msgpack.encode
            raw = self._raw_pub(out_key)
            self._raw.append(
                self.session.declare_subscriber(
                    in_key, lambda s: raw.put(enc(dec(s.payload.to_bytes())))
                )
            )
        else:
            raw = self._raw_pub(out_key)
            self._raw.append(
                self.session.declare_subscriber(in_key, lambda s: raw.put(s.payload.to_bytes()))
            )

    def wait_matched(self, n: int, timeout: float) -> None:
        return None  # the parent waits a settle time instead

    def close(self) -> None:
        for e in reversed(self._raw):
            try:
                e.undeclare()
            except Exception:
                pass
        self.node.close()


class DdsBackend:
    """CycloneDDS-python as its best user writes it: RELIABLE + KEEP_ALL + VOLATILE on both
    ends (as zfleet's Table 6 profile), readers drained by a WaitSet + ``take`` loop on their
    own thread (no Listener callback per sample). ``octets``: the topic type is a fixed octet
    array carrying VehicleState's msgpack bytes, so the writer encodes and the reader decodes
    each message with msgspec, exactly the work of zfleet's typed path."""

    def __init__(self, cfg: dict[str, Any], octets: bool = False) -> None:
        from cyclonedds.core import Policy, Qos
        from cyclonedds.domain import DomainParticipant
        from cyclonedds.util import duration

        self.octets = octets
        self.cls = dds_type(octets)
        self.qos = Qos(
            Policy.Reliability.Reliable(duration(seconds=10)),
            Policy.History.KeepAll,
            Policy.Durability.Volatile,
        )
        self.dp = DomainParticipant(cfg["domain"])
        self._topics: dict[str, Any] = {}
        self.writers: list[Any] = []
        self.readers: list[Any] = []
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []

    def _topic(self, key: str) -> Any:
        from cyclonedds.topic import Topic

        name = key.replace("/", "_")
        if name not in self._topics:
            self._topics[name] = Topic(self.dp, name, self.cls)
        return self._topics[name]

    def _writer(self, key: str) -> Any:
        from cyclonedds.pub import DataWriter

        w = DataWriter(self.dp, self._topic(key), qos=self.qos)
        self.writers.append(w)
        return w

    def _reader(self, key: str, on_batch: Callable[[list[Any]], None]) -> None:
        """A reader and its take loop: wait on the WaitSet, take up to 256, hand them over."""
        from cyclonedds.core import InstanceState, ReadCondition, SampleState, ViewState, WaitSet
        from cyclonedds.sub import DataReader
        from cyclonedds.util import duration

        r = DataReader(self.dp, self._topic(key), qos=self.qos)
        cond = ReadCondition(r, SampleState.Any | ViewState.Any | InstanceState.Any)
        ws = WaitSet(self.dp)
        ws.attach(cond)
        self.readers.append(r)

        def loop() -> None:
            while not self._stop.is_set():
                ws.wait(duration(milliseconds=100))
                while batch := r.take(N=256):
                    on_batch(batch)

        t = threading.Thread(target=loop, daemon=True)
        t.start()
        self._threads.append(t)

    def sender(self, key: str) -> Callable[[int], None]:
        w, cls = self._writer(key), self.cls
        replace = msgspec.structs.replace
        if self.octets:
            from .dds_types import OCTETS

            base, enc = sample_state(), msgspec.msgpack.Encoder().encode

            def send(i: int) -> None:
                b = enc(replace(base, k=i))
                w.write(cls(n=len(b), data=b.ljust(OCTETS, b"\0")))

            return send
        base = dds_sample(cls)
        fields = {
            f: getattr(base, f)
            for f in ("v", "t", "id", "kind", "position", "velocity", "euler", "omega", "x")
        }
        return lambda i: w.write(cls(k=i, **fields))

    def subscribe(self, key: str, cb: Callable[[], None]) -> None:
        if self.octets:
            from zfleet.middleware.fleet.messages import VehicleState

            dec = msgspec.msgpack.Decoder(VehicleState).decode

            def on_batch(batch: list[Any]) -> None:
                for s in batch:
                    dec(s.data[: s.n])
                    cb()
        else:

            def on_batch(batch: list[Any]) -> None:
                for _ in batch:
                    cb()

        self._reader(key, on_batch)

    def echoer(self, in_key: str, out_key: str) -> None:
        w, cls = self._writer(out_key), self.cls
        if self.octets:  # decode and re-encode, as zfleet's typed echo does
            from zfleet.middleware.fleet.messages import VehicleState

            dec, enc = msgspec.msgpack.Decoder(VehicleState).decode, msgspec.msgpack.encode

            def on_batch(batch: list[Any]) -> None:
                for s in batch:
                    b = enc(dec(s.data[: s.n]))
                    w.write(cls(n=len(b), data=b.ljust(len(s.data), b"\0")))
        else:

            def on_batch(batch: list[Any]) -> None:
                for s in batch:
                    w.write(s)

        self._reader(in_key, on_batch)

    def wait_matched(self, n: int, timeout: float) -> None:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if all(len(w.get_matched_subscriptions()) >= n for w in self.writers) and all(
                len(r.get_matched_publications()) >= 1 for r in self.readers
            ):
                return
            time.sleep(0.01)

    def close(self) -> None:
        self._stop.set()
        for t in self._threads:
            t.join(timeout=1.0)


def make_backend(name: str, cfg: dict[str, Any]) -> ZenohBackend | DdsBackend:
    if name in ("dds", "dds-octets"):
        return DdsBackend(cfg, octets=name == "dds-octets")
    return ZenohBackend(cfg, typed=name == "zfleet", decode=name == "decode")


# ---- roles ------------------------------------------------------------------------------
def role_echo(b: ZenohBackend | DdsBackend, ctl: Stdin, cfg: dict[str, Any]) -> None:
    b.echoer(PING, PONG)
    emit({"ready": True})
    ctl.wait("quit")
    emit({"done": True})


def role_ping(b: ZenohBackend | DdsBackend, ctl: Stdin, cfg: dict[str, Any]) -> None:
    got = threading.Event()
    b.subscribe(PONG, got.set)
    send = b.sender(PING)
    emit({"ready": True})
    ctl.wait("go")
    b.wait_matched(1, 10.0)
    end = time.monotonic() + 15.0  # handshake: until the first pong comes back
    while time.monotonic() < end:
        got.clear()
        send(0)
        if got.wait(0.1):
            break
    else:
        emit({"error": "no pong within 15 s"})
        return
    time.sleep(0.05)
    rtts: list[int] = []
    timeouts = 0
    clock = time.perf_counter_ns
    for i in range(cfg["warmup"] + cfg["n"]):
        got.clear()
        t0 = clock()
        send(i)
        if not got.wait(1.0):
            timeouts += 1
            continue
        if i >= cfg["warmup"]:
            rtts.append(clock() - t0)
        if cfg.get("gap_s"):
            time.sleep(cfg["gap_s"])
    emit({"rtt_ns": rtts, "timeouts": timeouts})


def role_sink(b: ZenohBackend | DdsBackend, ctl: Stdin, cfg: dict[str, Any]) -> None:
    n = cfg["n"]
    state = {"count": 0, "first": 0, "last": 0}
    done = threading.Event()
    clock = time.monotonic_ns

    def on_msg() -> None:
        now = clock()
        if state["count"] == 0:
            state["first"] = now
        state["count"] += 1
        state["last"] = now
        if state["count"] >= n:
            done.set()

    b.subscribe(DATA, on_msg)
    emit({"ready": True})
    while not done.wait(0.1):
        if ctl.has("quit"):
            break
    emit({"count": state["count"], "first_ns": state["first"], "last_ns": state["last"]})
    ctl.wait("quit")


def role_source(b: ZenohBackend | DdsBackend, ctl: Stdin, cfg: dict[str, Any]) -> None:
    send = b.sender(DATA)
    emit({"ready": True})
    ctl.wait("go")
    b.wait_matched(cfg["nsubs"], 10.0)
    t0 = time.monotonic_ns()
    for i in range(cfg["n"]):
        send(i)
    t1 = time.monotonic_ns()
    emit({"start_ns": t0, "end_ns": t1})
    ctl.wait("quit")


ROLES = {"echo": role_echo, "ping": role_ping, "sink": role_sink, "source": role_source}


def main(argv: list[str]) -> int:
    role, backend, cfg = argv[0], argv[1], json.loads(argv[2])
    ctl = Stdin()
    b = make_backend(backend, cfg)
    try:
        ROLES[role](b, ctl, cfg)
    finally:
        b.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
