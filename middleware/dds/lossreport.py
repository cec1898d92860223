"""Loss reports: a RELIABLE reader tells the writer which of its samples never arrived.

A RELIABLE + KEEP_ALL writer counts the samples it refuses (``blocking_timeout``) and the puts
Zenoh refuses (``put_errors``), but a sample it *did* hand to Zenoh and that a cut link then
dropped (the transport lease expiring while back-pressure held the link) is invisible to it:
its put returned. The reader sees the gap (sequence numbers, heartbeats). So the reader
reports each gap ``[first, last]`` to the writer, as an RTPS ACKNACK names the missing
sequence numbers, on ``@zflost/<writer zid>/<writer eid>``; the writer subtracts the
sequence numbers it spent itself (:class:`SpentSeqs`) and counts the rest as
``samples_lost_on_link_cut``. Reports are sent only on a gap (and repeated on the writer's
heartbeats while there were gaps), so they cost nothing while nothing is lost.
"""

from __future__ import annotations

from bisect import bisect_left, bisect_right

import msgspec

LOSS_ROOT = "@zflost"
# Ranges of spent sequence numbers a writer remembers (oldest forgotten first): refusals
# interleave with accepted samples, so a burst of refusals can be as many ranges.
MAX_RANGES = 65_536

# Gap ranges a reader repeats in each report to a writer (the latest ones): a report lost with
# a cut link is carried again by the next one, or by the reader's answer to the writer's next
# heartbeat. The writer counts each sequence number once per reader.
RECENT_RANGES = 16
# Readers a writer remembers the reported ranges of (the least recent forgotten first).
MAX_READERS = 256

_encoder = msgspec.msgpack.Encoder()
_decoder = msgspec.msgpack.Decoder(tuple[str, list[tuple[int, int]]])


def loss_key(writer_id: str) -> str:
    """The key a reader reports ``writer_id``'s (``<zid>.<eid>``) losses on."""
    zid, _, eid = writer_id.partition(".")
    return f"{LOSS_ROOT}/{zid}/{eid}"


def loss_keyexpr(zid: str) -> str:
    """The key expression of every loss report to the writers of session ``zid``."""
    return f"{LOSS_ROOT}/{zid}/*"


def encode_report(reader: str, ranges: list[tuple[int, int]]) -> bytes:
    return _encoder.encode((reader, ranges))


def decode_report(data: bytes) -> tuple[str, list[tuple[int, int]]]:
    """(reader id, gap ranges ``[first, last]``); ValueError naming the problem if ``data``
    is not a report."""
    try:
        reader, ranges = _decoder.decode(data)
    except msgspec.DecodeError as exc:
        raise ValueError(f"not a loss report: {exc}") from exc
    if len(ranges) > RECENT_RANGES:
        raise ValueError(f"loss report with {len(ranges)} ranges (at most {RECENT_RANGES})")
    for first, last in ranges:
        if not 0 < first <= last:
            raise ValueError(f"loss report range [{first}, {last}] is empty or not positive")
    return reader, ranges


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
        self.add_range(seq, seq)

    def add_range(self, first: int, last: int) -> None:
        """Add ``first..last`` (inclusive), merging the ranges it touches."""
        starts, ends = self._starts, self._ends
        i = bisect_left(ends, first - 1)  # ranges before i end before first - 1
        j = bisect_right(starts, last + 1)  # ranges from j on start after last + 1
        if i < j:  # [i, j) overlap or adjoin first..last
            first, last = min(first, starts[i]), max(last, ends[j - 1])
            del starts[i:j], ends[i:j]
        starts.insert(i, first)
        ends.insert(i, last)
        if len(starts) > self._max:
            del starts[0], ends[0]

    def uncovered(self, first: int, last: int) -> list[tuple[int, int]]:
        """The parts of ``first..last`` not in the set, in order."""
        starts, ends = self._starts, self._ends
        out: list[tuple[int, int]] = []
        cur = first
        i = bisect_left(ends, first)
        while i < len(starts) and starts[i] <= last:
            if starts[i] > cur:
                out.append((cur, starts[i] - 1))
            cur = max(cur, ends[i] + 1)
            i += 1
        if cur <= last:
            out.append((cur, last))
        return out

    def count_in(self, first: int, last: int) -> int:
        """How many of ``first..last`` (inclusive) are spent."""
        starts, ends = self._starts, self._ends
        i = bisect_left(ends, first)  # the first range ending at or after ``first``
        n = 0
        while i < len(starts) and starts[i] <= last:
            n += min(ends[i], last) - max(starts[i], first) + 1
            i += 1
        return n
