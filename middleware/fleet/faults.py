"""Fault injection plan: drops, delays and partitions on links between named nodes.

A link is ``source -> destination`` between node names (agent ids, ``world``). Decisions are a
pure function of (seed, fault, source, destination, tick) — never of arrival order or wall
time — so a lock-step run with faults is reproducible. Crashes and freezes are process faults,
executed by the launcher; they are listed here so one plan describes a whole run.

Every process of a fleet builds the same :class:`FaultPlan` from the scenario and consults it
through :class:`~zfleet.middleware.fleet.tickstore.TickStore` (what a reader may use at tick k).
"""

from __future__ import annotations

import fnmatch
import hashlib
import math
import struct
import threading
from collections.abc import Iterable
from typing import Annotated, Literal

import msgspec

from .keys import check_name
from .units import DAY_S, Fraction, Id, Seconds, ShortText

FaultKind = Literal["drop", "delay", "partition", "crash", "freeze"]
# how long a link fault lasts: (0, DAY_S], or inf (until the end; checked in check_fault)
FaultSpan = Annotated[float, msgspec.Meta(gt=0.0)]
LinkDelay = Annotated[float, msgspec.Meta(ge=0.0, le=60.0)]  # s; a link delay beyond a minute
MAX_FAULT_TARGETS = 1024  # links or agents of one fault
PROCESS_FAULTS = ("crash", "freeze")  # executed by the launcher, on processes
MAX_TICK = 2**53  # the largest tick a message carries (messages.Tick)


def fault_tick(t: float, dt: float) -> int:
    """The tick a process fault at sim time ``t`` lands on: the first whose time is >= t
    (to a billionth of a tick, so t = k * dt lands on k whatever the rounding)."""
    x = t / dt - 1e-9
    if not x < MAX_TICK:  # +inf, NaN or beyond any run: a tick never reached
        return MAX_TICK if x == x else 0
    return max(0, math.ceil(x))


# Set to "1" where no launcher holds the agents' pids (docker compose): an agent told to crash
# exits by itself with CRASH_EXIT (128 + SIGKILL), and the restart policy brings it back.
SELF_CRASH_ENV, CRASH_EXIT = "ZFLEET_SELF_CRASH", 137
# Set to "1" by the launcher (`zfleet run`) for the world it starts: only then is there someone
# to answer a lock-step fault hold. A world without it (compose, by hand) does not hold; its
# process faults happen when they happen (SELF_CRASH) and their losses are expected.
SUPERVISED_ENV = "ZFLEET_SUPERVISED"


class Fault(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """One scheduled fault, in sim time.

    * drop: each message on a matching link is lost with probability ``rate``;
    * delay: messages on matching links arrive ``delay`` (+ uniform ``jitter``) seconds late;
    * partition: ``agents`` are cut off from every other node (world included);
    * crash: SIGKILL each of ``agents`` (an agent id or ``world``) at ``start``;
    * freeze: SIGSTOP each of ``agents`` at ``start`` for ``duration`` seconds (sim seconds in
      lock-step, where both ends are fault holds; wall seconds in realtime).

    ``links`` are ``"src->dst"`` glob patterns (``"uav*->auv*"``, ``"*->world"``).
    """

    kind: FaultKind
    start: Seconds = 0.0
    duration: FaultSpan = math.inf
    links: Annotated[tuple[ShortText, ...], msgspec.Meta(max_length=MAX_FAULT_TARGETS)] = ()
    agents: Annotated[tuple[Id, ...], msgspec.Meta(max_length=MAX_FAULT_TARGETS)] = ()
    rate: Fraction = 1.0
    delay: LinkDelay = 0.0
    jitter: LinkDelay = 0.0

    def active(self, t: float) -> bool:
        return self.start <= t < self.start + self.duration

    def matches(self, src: str, dst: str) -> bool:
        for pattern in self.links:
            a, _, b = pattern.partition("->")
            if fnmatch.fnmatchcase(src, a.strip() or "*") and fnmatch.fnmatchcase(
                dst, b.strip() or "*"
            ):
                return True
        return False


def check_fault(f: Fault) -> str | None:
    """The rules of ``f`` its field types cannot state, as ``"field: problem"``, or None.

    The value bounds (finite, non-negative, a day at most, ...) are the field types': they
    hold for every *decoded* Fault (scenario file, ``--set``, a ChaosRequest off the wire).
    This repeats the ones a Fault built in Python could break (NaN, negative), so a
    hand-built fault passes the same gate.
    """
    if f.kind in ("drop", "delay") and not f.links:
        return "links: a drop/delay fault needs at least one 'src->dst' pattern"
    if f.kind in ("partition", "crash", "freeze") and not f.agents:
        return "agents: needs at least one node name"
    for p in f.links:
        if "->" not in p:
            return f"links: {p!r} is not of the form 'src->dst'"
    for name in f.agents:
        try:
            check_name(name, "node")
        except ValueError as exc:
            return f"agents: {exc}"
    if not 0.0 <= f.rate <= 1.0:
        return f"rate: must be in [0, 1], got {f.rate!r}"
    for field, value in (("delay", f.delay), ("jitter", f.jitter)):
        if not 0.0 <= value <= 60.0:
            return f"{field}: must be in [0, 60] s, got {value!r}"
    if not 0.0 <= f.start <= DAY_S:
        return f"start: must be in [0, {DAY_S:g}] s, got {f.start!r}"
    if not (0.0 < f.duration <= DAY_S or f.duration == math.inf):
        return f"duration: must be in (0, {DAY_S:g}] s or inf (until the end), got {f.duration!r}"
    if f.kind == "freeze" and f.duration == math.inf:
        return "duration: a freeze needs a finite duration, got inf"
    return None


def _uniform(seed: int, index: int, src: str, dst: str, k: int) -> float:
    """Deterministic U[0, 1) from the identity of one message on one link."""
    h = hashlib.blake2b(f"{seed}|{index}|{src}|{dst}|{k}".encode(), digest_size=8).digest()
    n: int = struct.unpack("<Q", h)[0]
    return n / 2**64


class FaultPlan:
    """The link faults of a run (scheduled ones from the scenario plus runtime ones)."""

    def __init__(self, faults: Iterable[Fault] = (), seed: int = 0, dt: float = 0.01) -> None:
        self.seed = seed
        self.dt = dt
        self._lock = threading.Lock()
        self.faults: list[Fault] = list(faults)
        # the link faults with their indices, rebuilt when self.faults grows (it is asked per
        # neighbour per tick)
        self._links: tuple[tuple[int, Fault], ...] = ()
        self._links_of = -1  # len(self.faults) that _links was built for

    def add(self, fault: Fault) -> None:
        """Add a runtime fault (from `zfleet chaos`)."""
        with self._lock:
            self.faults.append(fault)

    def _link_faults(self) -> tuple[tuple[int, Fault], ...]:
        if self._links_of != len(self.faults):
            with self._lock:
                links = tuple(
                    (i, f)
                    for i, f in enumerate(self.faults)
                    if f.kind in ("drop", "delay", "partition")
                )
                self._links, self._links_of = links, len(self.faults)
        return self._links

    @property
    def empty(self) -> bool:
        return not self._link_faults()

    def dropped(self, src: str, dst: str, k: int) -> bool:
        """Is the message that ``src`` sent to ``dst`` at tick ``k`` lost?"""
        t = k * self.dt
        for i, f in self._link_faults():
            if not f.active(t):
                continue
            if f.kind == "partition" and (src in f.agents) != (dst in f.agents):
                return True
            if (
                f.kind == "drop"
                and f.matches(src, dst)
                and (f.rate >= 1.0 or _uniform(self.seed, i, src, dst, k) < f.rate)
            ):
                return True
        return False

    def delay_ticks(self, src: str, dst: str, k: int) -> int:
        """How many ticks late the message of tick ``k`` on src->dst arrives (0 = on time)."""
        t = k * self.dt
        total = 0.0
        for i, f in self._link_faults():
            if f.kind == "delay" and f.active(t) and f.matches(src, dst):
                u = _uniform(self.seed, i + 7919, src, dst, k)
                total += f.delay + f.jitter * u
        return int(round(total / self.dt))
