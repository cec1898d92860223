"""Issue 19: a sample lost after the writer handed it to Zenoh (a link cut) is counted by the
writer too, from its readers' loss reports (middleware/dds/lossreport.py)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import msgspec
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from zfleet.middleware.dds.lossreport import SpentSeqs, decode_report, encode_report, loss_key
from zfleet.middleware.fleet.topics import TABLE6

from .conftest import wait_until


@pytest.mark.unit
@settings(max_examples=200, deadline=None)
@given(
    st.lists(st.integers(1, 300), max_size=200),
    st.lists(st.tuples(st.integers(1, 320), st.integers(0, 40)), max_size=20),
)
def test_spent_seqs_counts_like_a_set(spent, queries):
    """Sequence numbers added in any order (refusals and failed sends interleave): the
    ranges stay disjoint and count exactly what a set would."""
    s = SpentSeqs()
    for seq in spent:
        s.add(seq)
    ref = set(spent)
    for first, span in queries:
        last = first + span
        assert s.count_in(first, last) == sum(1 for q in range(first, last + 1) if q in ref)
    assert s.count_in(1, 300) == len(ref)
    starts, ends = s._starts, s._ends
    assert all(a <= b for a, b in zip(starts, ends, strict=True))
    assert all(ends[i] + 1 < starts[i + 1] for i in range(len(starts) - 1))  # merged


@pytest.mark.unit
def test_spent_seqs_forgets_the_oldest_ranges_beyond_its_bound():
    s = SpentSeqs(max_ranges=3)
    for seq in (1, 3, 5, 7):
        s.add(seq)
    assert len(s) == 3 and s.count_in(1, 7) == 3 and s.count_in(1, 1) == 0


@pytest.mark.unit
@settings(max_examples=200, deadline=None)
@given(
    st.lists(st.tuples(st.integers(1, 300), st.integers(0, 20)), max_size=30),
    st.tuples(st.integers(1, 320), st.integers(0, 60)),
)
def test_ranges_merge_and_uncovered_is_the_set_difference(ranges, query):
    s = SpentSeqs()
    ref: set[int] = set()
    for first, span in ranges:
        s.add_range(first, first + span)
        ref |= set(range(first, first + span + 1))
    first, last = query[0], query[0] + query[1]
    parts = s.uncovered(first, last)
    assert [q for a, b in parts for q in range(a, b + 1)] == [
        q for q in range(first, last + 1) if q not in ref
    ]
    assert s.count_in(first, last) == len(ref & set(range(first, last + 1)))
    assert all(s._ends[i] + 1 < s._starts[i + 1] for i in range(len(s) - 1))


@pytest.mark.unit
def test_loss_reports_round_trip_and_bad_ones_name_the_problem():
    assert decode_report(encode_report("z.7", [(3, 9), (12, 12)])) == ("z.7", [(3, 9), (12, 12)])
    assert loss_key("abc.12") == "@zflost/abc/12"
    with pytest.raises(ValueError, match="not a loss report"):
        decode_report(b"\x01\x02")
    with pytest.raises(ValueError, match=r"\[5, 4\]"):
        decode_report(encode_report("z.7", [(5, 4)]))
    with pytest.raises(ValueError, match="17 ranges"):
        decode_report(encode_report("z.7", [(1, 1)] * 17))


_CUT_READER = """
import json, sys
import msgspec
from zfleet.middleware.dds.pubsub import Node
from zfleet.middleware.dds.session import open_session
from zfleet.middleware.dds.qos import lease_overrides
from zfleet.middleware.fleet.topics import TABLE6

class Blob(msgspec.Struct):
    k: int
    data: bytes

got = {"count": 0, "last": 0, "increasing": True, "lost": 0}
def on_sample(m, key):
    got["increasing"] &= m.k > got["last"]
    got["last"] = m.k
    got["count"] += 1
def on_event(ev):
    if type(ev).__name__ == "SampleLost":
        got["lost"] += ev.count
# A 1 s lease: the router cuts this reader's link 1 s after it stops answering.
n = Node(open_session("client", connect=[sys.argv[1]], overrides=lease_overrides(1.0)),
         "cut-reader", on_event=on_event, callbacks="direct")
sub = n.subscriber("zfleet/t/cut/a", Blob, TABLE6, on_sample)
print(sub.id, flush=True)
for line in sys.stdin:
    if not line.strip():
        break
    print(json.dumps(got), flush=True)
n.close()
"""


class KBlob(msgspec.Struct):
    k: int
    data: bytes


@pytest.mark.system
@pytest.mark.serial
@pytest.mark.timeout(90)
def test_writer_counts_samples_a_cut_link_lost(fleet):
    """A RELIABLE + KEEP_ALL writer to a reader process that is SIGSTOPped for 3 s with a 1 s
    lease: the router cuts the reader's link, and what was on its way (and what the writer
    sent while the reader was cut off) never arrives, though the writer's puts returned.
    After SIGCONT the reader reconnects and counts every missing sample; the writer counts
    the same ones, minus those it refused itself: refused + lost on the link = the reader's
    sample_lost, and received + sample_lost = written."""
    client, eps = fleet
    proc = subprocess.Popen(
        [sys.executable, "-c", _CUT_READER, eps[0]],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        reader_id = proc.stdout.readline().strip()
        events = []
        w = client("w", on_event=events.append)
        pub = w.publisher("zfleet/t/cut/a", TABLE6.replace(max_samples=200))
        assert pub.reports_loss
        assert wait_until(lambda: any(v[0] == "r" for v in w._known.values()), 5.0)
        pad = b"x" * 1000
        k = 0

        def write(seconds: float) -> None:
            nonlocal k
            end = time.monotonic() + seconds
            while time.monotonic() < end:
                k += 1
                pub.put(KBlob(k, pad))
                time.sleep(0.001)

        write(0.5)
        os.kill(proc.pid, signal.SIGSTOP)
        write(3.0)
        os.kill(proc.pid, signal.SIGCONT)
        write(4.0)  # the reader reconnects meanwhile
        assert pub.flush(30.0)

        def reader() -> dict:
            proc.stdin.write("?\n")
            proc.stdin.flush()
            return json.loads(proc.stdout.readline())

        deadline = time.monotonic() + 30.0
        res = reader()
        while res["count"] + res["lost"] < k and time.monotonic() < deadline:
            time.sleep(0.3)
            res = reader()
        spent = pub.blocking_timeouts + pub.put_errors
        assert wait_until(lambda: spent + pub.samples_lost_on_link_cut >= res["lost"], 10.0)
        cut = pub.samples_lost_on_link_cut
        print(
            f"{k} puts, {pub.blocking_timeouts} refused, {pub.put_errors} put errors, "
            f"{cut} lost on the cut link (writer); reader: {res}"
        )
        assert res["count"] + res["lost"] == k and res["increasing"]
        assert cut > 0, "the link was not cut: nothing lost on the way"
        assert spent + cut == res["lost"]
        assert w.counters.get("samples_lost_on_link_cut") == cut
        lost = [e for e in events if type(e).__name__ == "SampleLost"]
        assert lost and all(
            e.side == "writer" and e.reader == reader_id and e.writer == pub.id for e in lost
        )
        assert sum(e.count for e in lost) == cut and lost[-1].total_count == cut
    finally:
        os.kill(proc.pid, signal.SIGCONT)
        try:
            proc.stdin.write("\n")
            proc.stdin.flush()
            proc.wait(10)
        except (subprocess.TimeoutExpired, BrokenPipeError):
            proc.kill()
            proc.wait(5)


@pytest.mark.system
def test_a_repeated_report_is_counted_once_and_refusals_never(fleet):
    """Reports repeat the reader's latest gaps: the writer counts each sequence number once
    per reader, and never one it refused itself."""
    client, _ = fleet
    w = client("w")
    pub = w.publisher("zfleet/t/rep/a", TABLE6)
    for k in range(10):
        pub.put(KBlob(k, b""))
    pub._spent.add(4)  # as if put 4 had been refused
    pub._reader_lost("r1", [(3, 6)])
    assert pub.samples_lost_on_link_cut == 3
    pub._reader_lost("r1", [(3, 6), (8, 9)])
    assert pub.samples_lost_on_link_cut == 5
    pub._reader_lost("r2", [(3, 6)])  # another reader's loss counts for it
    assert pub.samples_lost_on_link_cut == 8
    pub._reader_lost("r1", [(9, 40)])  # 10 is new; 11-40 were never written
    assert pub.samples_lost_on_link_cut == 9
    assert w.counters.get("samples_lost_on_link_cut") == 9
