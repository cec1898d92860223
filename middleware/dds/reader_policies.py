"""The reader's QoS policies, one small object each, applied in a pipeline to every sample.

:func:`build` makes the pipeline once from the reader's profile: *filters* run before the
payload is decoded (``admit(sample, arrival)``: False drops the sample, counted), *keepers*
after (``keep(arrival, msg)``), and *tickers* on the QoS timer (``tick(now)``). The plain
profile (no deadline, lifespan, history, ownership, lease, VOLATILE replay, sample info) has
an empty pipeline, and its reader takes the fast path: decode and deliver. Order matters and
is the order of :func:`build`: incompatible writers, source time, VOLATILE, LIFESPAN, clock,
LIVELINESS lease, OWNERSHIP, then (decoded) HISTORY and DEADLINE.

Sequence numbers and gaps (RELIABILITY) are middleware/dds/reader_sequence.py's: they run on every
sample, heartbeats included, before any of these.
"""

from __future__ import annotations

import time
from collections import deque
from typing import TYPE_CHECKING, Any, NamedTuple, Protocol

from .events import DeadlineMissed, LifespanExpired
from .ownership import OwnershipArbiter
from .qos import Liveliness as LivelinessKind
from .qos import QoSProfile

if TYPE_CHECKING:
    import zenoh

    from .reader_sequence import WriterInfo
    from .subscriber import Subscriber

_monotonic = time.monotonic
_wall = time.time


class WriterState:
    """A matched (or MANUAL_BY_TOPIC-tracked) writer: its QoS, liveliness, last sample."""

    __slots__ = ("qos", "key", "alive", "last", "matched")

    def __init__(self, qos: QoSProfile | None, key: str) -> None:
        self.qos = qos
        self.key = key
        self.alive = True
        self.last: float | None = None
        self.matched = False


class Arrival:
    """One sample on its way through the pipeline."""

    __slots__ = ("key", "info", "src_time", "now")

    def __init__(self, key: str, info: WriterInfo) -> None:
        self.key = key
        self.info = info
        self.src_time: float | None = None  # seconds since the epoch (Zenoh timestamp)
        self.now = 0.0  # monotonic, for the policies that need it (Clock)


class Filter(Protocol):
    def admit(self, sample: zenoh.Sample, a: Arrival) -> bool: ...


class Keeper(Protocol):
    def keep(self, a: Arrival, msg: Any) -> None: ...


class Ticker(Protocol):
    def tick(self, now: float) -> None: ...


class Incompatible:
    """Drops the samples of writers whose offered QoS failed this reader's request (RxO)."""

    def __init__(self, sub: Subscriber[Any]) -> None:
        self._bad = sub._incompatible
        self._counters = sub._node.counters

    def admit(self, sample: zenoh.Sample, a: Arrival) -> bool:
        if self._bad and a.info.writer in self._bad:
            self._counters.add("incompatible_dropped")
            return False
        return True


class SourceTime:
    """Reads the sample's source timestamp when a policy needs it (``always``) or the writer
    has a lifespan."""

    def __init__(self, always: bool) -> None:
        self._always = always

    def admit(self, sample: zenoh.Sample, a: Arrival) -> bool:
        if self._always or a.info.span is not None:
            ts = sample.timestamp
            if ts is not None:
                a.src_time = ts.get_time_as_ntp64().as_secs_f64()
        return True


class Volatile:
    """DURABILITY VOLATILE on an advanced reader: drops samples written before the reader
    existed (Zenoh's miss recovery replays a writer's cache to new readers)."""

    def __init__(self, sub: Subscriber[Any], since: float) -> None:
        self.since = since
        self._counters = sub._node.counters

    def admit(self, sample: zenoh.Sample, a: Arrival) -> bool:
        if a.src_time is not None and a.src_time < self.since:
            self._counters.add("volatile_dropped")
            return False
        return True


class Lifespan:
    """LIFESPAN: drops a sample older than min(writer's, reader's) lifespan."""

    def __init__(self, sub: Subscriber[Any]) -> None:
        self._sub = sub
        self._counters = sub._node.counters

    def admit(self, sample: zenoh.Sample, a: Arrival) -> bool:
        span = a.info.span
        if span is None or a.src_time is None:
            return True
        age = _wall() - a.src_time
        if age <= span:
            return True
        self._counters.add("lifespan_dropped")
        self._sub._emit(
            LifespanExpired(
                side="reader",
                key=a.key,
                policy="lifespan",
                t=_wall(),
                writer=a.info.writer,
                age=age,
                lifespan=span,
            )
        )
        return False


class Clock:
    """The monotonic arrival time, for leases, ownership and deadlines."""

    def admit(self, sample: zenoh.Sample, a: Arrival) -> bool:
        a.now = _monotonic()
        return True


class Lease:
    """LIVELINESS MANUAL_BY_TOPIC: a writer silent for its lease is not alive (the timer);
    its next sample makes it alive again."""

    def __init__(self, sub: Subscriber[Any]) -> None:
        self._sub = sub

    def _lease_of(self, w: WriterState) -> float | None:
        if w.qos is not None and w.qos.liveliness is LivelinessKind.MANUAL_BY_TOPIC:
            return w.qos.lease
        if self._sub.qos.liveliness is LivelinessKind.MANUAL_BY_TOPIC:
            return self._sub.qos.lease
        return None

    def admit(self, sample: zenoh.Sample, a: Arrival) -> bool:
        writer = a.info.writer
        if not writer:
            return True
        sub = self._sub
        back = False
        with sub._lock:
            w = sub._writers.get(writer)
            if w is None:
                w = sub._writers[writer] = WriterState(None, a.key)
            w.last = a.now
            if not w.alive:
                w.alive = back = True
        if back:
            sub._liveliness(writer, True, "sample after lease expiry")
            if sub._arbiter is not None:
                sub._ownership(sub._arbiter.set_alive(writer, True, a.now, "writer back"))
        return True

    def tick(self, now: float) -> None:
        sub = self._sub
        expired: list[str] = []
        with sub._lock:
            for wid, w in sub._writers.items():
                lease = self._lease_of(w)
                if lease is not None and w.alive and w.last is not None and now - w.last > lease:
                    w.alive = False
                    expired.append(wid)
        for wid in expired:
            sub._liveliness(wid, False, "lease expired")
            if sub._arbiter is not None:
                sub._ownership(sub._arbiter.set_alive(wid, False, now, "owner's lease expired"))


class Exclusive:
    """OWNERSHIP EXCLUSIVE: only the owner of a key (strongest eligible writer) gets through."""

    def __init__(self, sub: Subscriber[Any], arbiter: OwnershipArbiter) -> None:
        self._sub = sub
        self._arbiter = arbiter
        self._counters = sub._node.counters

    def admit(self, sample: zenoh.Sample, a: Arrival) -> bool:
        accept, change = self._arbiter.offer(a.key, a.info.writer, a.info.strength, a.now)
        if change is not None:
            self._sub._ownership([change])
        if not accept:
            self._counters.add("ownership_dropped")
        return accept

    def tick(self, now: float) -> None:
        self._sub._ownership(self._arbiter.tick(now))


class KeepLast:
    """HISTORY KEEP_LAST depth: the last ``depth`` samples per key, each with its expiry
    (the writer's lifespan, or the reader's if shorter)."""

    def __init__(self, depth: int) -> None:
        self.depth = depth
        # key -> (expiry by the sample's source timestamp or None, sample), oldest first
        self.per_key: dict[str, deque[tuple[float | None, Any]]] = {}

    def keep(self, a: Arrival, msg: Any) -> None:
        q = self.per_key.get(a.key)
        if q is None:
            q = self.per_key.setdefault(a.key, deque(maxlen=self.depth))
        span, src = a.info.span, a.src_time
        # deque.append is atomic; readers copy with tuple().
        q.append((src + span if span is not None and src is not None else None, msg))

    def live(self, key: str) -> list[Any]:
        # tuple() copies the deque atomically (the sample thread appends without a lock).
        q = tuple(self.per_key.get(key, ()))
        now = _wall()
        return [m for expiry, m in q if expiry is None or expiry >= now]

    def latest(self, key: str) -> Any:
        q = self.per_key.get(key)
        try:
            expiry, msg = q[-1] if q else (None, None)
        except IndexError:  # pragma: no cover - deques never shrink
            return None
        if expiry is None or expiry >= _wall():
            return msg
        live = self.live(key)  # samples of another writer may outlive the last one
        return live[-1] if live else None


class Deadline:
    """DEADLINE (reader side): each key's period restarts with its sample; the timer raises
    ``deadline_missed`` for each period that passes without one."""

    def __init__(self, sub: Subscriber[Any], deadline: float) -> None:
        self._sub = sub
        self.deadline = deadline
        self.next: dict[str, float] = {}

    def keep(self, a: Arrival, msg: Any) -> None:
        with self._sub._lock:
            self.next[a.key] = a.now + self.deadline

    def tick(self, now: float) -> None:
        sub, dl = self._sub, self.deadline
        missed: list[str] = []
        with sub._lock:
            for key, nxt in self.next.items():
                if now > nxt:
                    self.next[key] = nxt + dl
                    sub.deadline_missed += 1
                    missed.append(key)
            total = sub.deadline_missed
        for key in missed:
            sub._emit(
                DeadlineMissed(
                    side="reader",
                    key=key,
                    policy="deadline",
                    t=time.time(),
                    deadline=dl,
                    total_count=total,
                )
            )


class Pipeline(NamedTuple):
    filters: tuple[Filter, ...]
    keepers: tuple[Keeper, ...]
    tickers: tuple[Ticker, ...]

    @property
    def empty(self) -> bool:
        return not (self.filters or self.keepers)


def build(
    sub: Subscriber[Any],
    *,
    need_time: bool,
    volatile_since: float | None,
    lease: Lease | None,
    exclusive: Exclusive | None,
    history: KeepLast | None,
    deadline: Deadline | None,
) -> Pipeline:
    """The pipeline of the policies given (None: not in the profile). Empty when there are
    none: the reader's fast path then applies (per sample: a writer's lifespan, or writers
    found incompatible, still send it through :data:`ALWAYS`'s filters)."""
    if not (need_time or volatile_since is not None or lease or exclusive or history or deadline):
        return Pipeline((), (), ())
    filters: list[Filter] = [Incompatible(sub), SourceTime(need_time)]
    if volatile_since is not None:
        filters.append(Volatile(sub, volatile_since))
    filters.append(Lifespan(sub))
    if lease or exclusive or deadline:
        filters.append(Clock())
    filters += [p for p in (lease, exclusive) if p is not None]
    keepers = [p for p in (history, deadline) if p is not None]
    tickers = [p for p in (deadline, lease, exclusive) if p is not None]
    return Pipeline(tuple(filters), tuple(keepers), tuple(tickers))


def always(sub: Subscriber[Any]) -> Pipeline:
    """The filters every reader applies to a sample the fast path cannot take (a writer with
    a lifespan, or writers found incompatible): the plain profile's slow path."""
    return Pipeline((Incompatible(sub), SourceTime(False), Lifespan(sub)), (), ())
