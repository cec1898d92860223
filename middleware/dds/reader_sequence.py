"""The reader's SEQUENCE policy: per-writer sequence numbers, gaps, heartbeats, token flaps.

A RELIABLE reader of a writer that Zenoh's miss detection does not cover (a plain writer, or
one that refuses samples) counts that writer's gaps from the sequence number in each sample's
attachment (middleware/dds/wire.py) and from its heartbeats (a lost tail). The state per writer
outlives a new attachment (a strength change) and a token flap (a reconnect), so a gap across
either is a loss like any other.
"""

from __future__ import annotations

from collections import OrderedDict, deque
from typing import TYPE_CHECKING, Any

from .entity import min_opt
from .lossreport import RECENT_RANGES
from .wire import FLAG_MISS_DETECTION, FLAG_REFUSES, HEARTBEAT_BIT, SEQ, SEQ_BYTES, attach_decoder

if TYPE_CHECKING:
    import zenoh

    from .subscriber import Subscriber

# Distinct writers a subscriber remembers attachments of (a bound against garbage senders),
# and the sequence numbers of writers whose token went (they may come back: a token flap).
MAX_WRITERS = 1024
_unpack_seq = SEQ.unpack_from


class WriterInfo:
    """What a subscriber knows from one writer's attachment (cached by its constant part)."""

    __slots__ = ("writer", "strength", "span", "check_seq", "report", "seq", "recent")

    def __init__(
        self, writer: str, strength: int, span: float | None, check_seq: bool, report: bool = False
    ) -> None:
        self.writer = writer
        self.strength = strength
        self.span = span  # min(reader, writer) lifespan
        self.check_seq = check_seq  # this reader detects gaps of this writer itself
        self.report = report  # and reports them to the writer (middleware/dds/lossreport.py)
        self.seq = 0  # last sequence number seen (0: none yet)
        # the latest gaps reported to the writer (repeated: a report may be lost with a link)
        self.recent: deque[tuple[int, int]] | None = deque(maxlen=RECENT_RANGES) if report else None


class Sequence:
    """Resolves each sample's writer (:meth:`arrive`) and counts its gaps on the reader."""

    def __init__(
        self, sub: Subscriber[Any], reliable: bool, recovers: bool, lifespan: float | None
    ) -> None:
        self._sub = sub
        self._reliable = reliable
        self._recovers = recovers  # Zenoh miss detection + recovery
        self._lifespan = lifespan
        self._lock = sub._lock
        self._infos: dict[bytes, WriterInfo] = {}  # attachment tail -> writer info
        self._info_tails: dict[str, bytes] = {}  # writer id -> attachment tail
        # Last sequence numbers (and latest reported gaps) of writers whose token went.
        self._departed: OrderedDict[str, tuple[int, Any]] = OrderedDict()
        self.anonymous = WriterInfo("", 0, lifespan, False)
        # (attachment length, constant part, info) of the latest writer seen
        self._none: tuple[int, bytes, WriterInfo] = (-1, b"", self.anonymous)
        self._last = self._none

    def arrive(self, sample: zenoh.Sample) -> WriterInfo | None:
        """The writer of ``sample`` after its sequence number is checked; None if the sample
        was a heartbeat (nothing to deliver)."""
        att = sample.attachment
        if att is None:
            return self.anonymous
        raw = att.to_bytes()
        # Most samples come from the writer of the sample before: compare its attachment's
        # constant part in place (no slice, no hash) before looking the writer up.
        prev = self._last
        if len(raw) == prev[0] and raw.endswith(prev[1]):
            info = prev[2]
        else:
            tail = raw[SEQ_BYTES:]
            found = self._infos.get(tail)
            if found is None:
                info = self._writer_info(raw)
            else:
                info = found
                if info.writer:
                    self._last = (len(raw), tail, info)
        if info.writer and raw[SEQ_BYTES - 1] & 0x80:  # HEARTBEAT_BIT (u64 LE): zfleet only
            self._heartbeat(info, _unpack_seq(raw)[0] & ~HEARTBEAT_BIT)
            return None
        if info.check_seq:
            seq = _unpack_seq(raw)[0]
            last = info.seq
            if seq > last:
                info.seq = seq
                if last and seq != last + 1:
                    self._sub._gap(info, last + 1, seq - 1)
        return info

    def _writer_info(self, raw: bytes) -> WriterInfo:
        """Decode (once per writer) the constant part of an attachment."""
        tail = raw[SEQ_BYTES:]
        try:
            if len(raw) <= SEQ_BYTES:
                raise ValueError("short attachment")
            writer, strength, lifespan, flags = attach_decoder.decode(tail)
        except Exception:  # not a zfleet attachment: an anonymous writer
            info = self.anonymous
        else:
            # Gaps are this reader's to detect unless Zenoh's miss detection covers the pair.
            check = self._reliable and not (
                self._recovers and flags & FLAG_MISS_DETECTION and not flags & FLAG_REFUSES
            )
            info = WriterInfo(
                writer,
                strength,
                min_opt(self._lifespan, lifespan),
                check,
                check and bool(flags & FLAG_REFUSES),
            )
        with self._lock:
            if info.writer:
                # The writer's sequence goes on across a new attachment (its strength changed)
                # and across a token flap.
                old_tail = self._info_tails.get(info.writer)
                old = self._infos.pop(old_tail, None) if old_tail is not None else None
                seq, recent = (
                    (old.seq, old.recent)
                    if old is not None
                    else self._departed.pop(info.writer, (0, None))
                )
                info.seq = seq
                if recent and info.recent is not None:
                    info.recent.extend(recent)
                if old is not None and self._last[2] is old:
                    self._last = self._none
            if len(self._infos) < MAX_WRITERS:
                self._infos[tail] = info
                if info.writer:
                    self._info_tails[info.writer] = tail
                    self._last = (len(raw), tail, info)
        return info

    def _heartbeat(self, info: WriterInfo, last: int) -> None:
        """A writer's heartbeat: it has sent ``last`` samples; what this reader has not seen
        of them is lost (a lost tail)."""
        if not info.check_seq:
            return
        seen = info.seq
        if last > seen:
            info.seq = last
            if seen:
                self._sub._gap(info, seen + 1, last)
        elif info.recent:  # nothing new: repeat the latest gaps, in case a report was lost
            self._sub._report(info)

    def depart(self, writer: str) -> None:
        """``writer``'s token went: keep its last sequence number (call with the lock held)."""
        tail = self._info_tails.pop(writer, None)
        if tail is not None:
            info = self._infos.pop(tail, None)
            if info is not None and self._last[2] is info:
                self._last = self._none
            if info is not None and info.seq:
                self._departed[writer] = (info.seq, info.recent)
                while len(self._departed) > MAX_WRITERS:
                    self._departed.popitem(last=False)

    def counts_gaps_of(self, writer: str) -> bool:
        """Whether this reader counts ``writer``'s gaps itself (so Zenoh's miss reports of
        that writer are not counted twice)."""
        tail = self._info_tails.get(writer)
        info = self._infos.get(tail) if tail is not None else None
        return info is not None and info.check_seq
