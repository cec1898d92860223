"""Loss reports: a RELIABLE reader tells the writer which of its samples never arrived.

A RELIABLE + KEEP_ALL writer counts the samples it refuses (``blocking_timeout``) and the puts
Zenoh refuses (``put_errors``), but a sample it *did* hand to Zenoh and that a cut link then
dropped (the transport lease expiring while back-pressure held the link) is invisible to it:
its put returned. The reader sees the gap (sequence numbers, heartbeats). So the reader
reports each gap ``[first, last]`` to the writer, as an RTPS ACKNACK names the missing
sequence numbers, on ``@zflost/<writer zid>/<writer eid>``; the writer subtracts the
sequence numbers it spent itself (:class:`SpentSeqs`) and counts the rest as
``samples_lost_on_link_cut``. Reports are sent only on a gap, so they cost nothing while
nothing is lost.
"""

from __future__ import annotations

from bisect import bisect_left, bisect_right

import msgspec

LOSS_ROOT = "@zflost"
# Ranges of spent sequence numbers a writer remembers (oldest forgotten first): refusals
# interleave with accepted samples, so a burst of refusals can be as many ranges.
MAX_RANGES = 65_536

_encoder = msgspec.msgpack.Encoder()
_decoder = msgspec.msgpack.Decoder(tuple[str, int, int])


def loss_key(writer_id: str) -> str:
    """The key a reader reports ``writer_id``'s (``<zid>.<eid>``) losses on."""
    zid, _, eid = writer_id.partition(".")
    return f"{LOSS_ROOT}/{zid}/{eid}"


def loss_keyexpr(zid: str) -> str:
    """The key expression of every loss report to the writers of session ``zid``."""
    return f"{LOSS_ROOT}/{zid}/*"


def encode_report(reader: str, first: int, last: int) -> bytes:
    return _encoder.encode((reader, first, last))


def decode_report(data: bytes) -> tuple[str, int, int]:
    """(reader id, first, last); ValueError if ``data`` is not a report."""
    try:
        reader, first, last = _decoder.decode(data)
    except msgspec.DecodeError as exc:
        raise ValueError(f"not a loss report: {exc}") from exc
    if not 0 < first <= last:
        raise ValueError(f"loss report range [{first}, {last}] is empty or not positive")
    return reader, first, last


class SpentSeqs:
    """The sequence numbers a writer spent without sending (refused, or refused by Zenoh), as
    sorted disjoint ranges, so a reader's gap can be split into those and the lost ones.
    Not thread-safe: the publisher holds its lock around it."""

    def __init__(self, max_ranges: int = MAX_RANGES) -> None:
        self._starts: list[int] = []
        self._ends: list[int] = []  # inclusive
        self._max = max_ranges

    def __len__(self) -> int:
        return len(self._starts)

    def add(self, seq: int) -> None:
        starts, ends = self._starts, self._ends
        i = bisect_right(starts, seq)  # ranges [0, i) start at or before seq
        if i and ends[i - 1] >= seq:
            return  # already in
        joins_left = bool(i) and ends[i - 1] == seq - 1
        joins_right = i < len(starts) and starts[i] == seq + 1
        if joins_left and joins_right:
            ends[i - 1] = ends[i]
            del starts[i], ends[i]
        elif joins_left:
            ends[i - 1] = seq
        elif joins_right:
            starts[i] = seq
        else:
            starts.insert(i, seq)
            ends.insert(i, seq)
            if len(starts) > self._max:
                del starts[0], ends[0]

    def count_in(self, first: int, last: int) -> int:
        """How many of ``first..last`` (inclusive) are spent."""
        starts, ends = self._starts, self._ends
        i = bisect_left(ends, first)  # the first range ending at or after ``first``
        n = 0
        while i < len(starts) and starts[i] <= last:
            n += min(ends[i], last) - max(starts[i], first) + 1
            i += 1
        return n
