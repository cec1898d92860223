"""The typed publish/subscribe seam: msgspec on the wire, QoS profiles mapped onto Zenoh.

No other module of zfleet calls Zenoh's put / subscribe / liveliness directly: a :class:`Node`
owns the session and hands out :class:`Publisher` and :class:`Subscriber` objects. Decoding
failures are counted per key and logged (rate-limited); nothing raises out of a Zenoh callback.
docs/QOS.md has the policy table; docs/adr/0009-reader-qos-pipeline.md the layout:

- middleware/dds/node.py: :class:`Node` (events, timer registration, sender thread, loss reports);
- middleware/dds/publisher.py: :class:`Publisher` (sequence numbers, heartbeats, deadline, lease,
  runtime QoS changes); middleware/dds/writer_history.py: its RELIABLE + KEEP_ALL history and the
  node's sender thread;
- middleware/dds/subscriber.py: :class:`Subscriber`; middleware/dds/reader_sequence.py: per-writer
  sequence numbers and gaps; middleware/dds/reader_policies.py: one object per reader policy
  (VOLATILE, LIFESPAN, lease, OWNERSHIP, HISTORY, DEADLINE), built once into a pipeline;
- middleware/dds/wire.py: the attachment and heartbeats; middleware/dds/qostimer.py: the QoS timer;
  middleware/dds/lossreport.py: readers' loss reports to writers; middleware/dds/entity.py: what
  publishers and subscribers share; middleware/dds/liveliness.py: liveliness watching.

This module keeps the names other modules import.
"""

from __future__ import annotations

from .entity import Counters, EventCallback, SampleInfo, direct, uses_advanced
from .liveliness import Liveliness
from .node import Node
from .publisher import Publisher
from .qostimer import TICK_S, TIMER, QosTimer
from .reader_sequence import MAX_WRITERS
from .subscriber import Subscriber
from .wire import (
    FLAG_MISS_DETECTION,
    FLAG_REFUSES,
    HEARTBEAT_BIT,
    HEARTBEAT_REPEAT,
    HEARTBEAT_S,
    SEQ_BYTES,
)
from .writer_history import CLOSE_FLUSH_S, MAX_PENDING_BYTES

__all__ = [
    "CLOSE_FLUSH_S",
    "FLAG_MISS_DETECTION",
    "FLAG_REFUSES",
    "HEARTBEAT_BIT",
    "HEARTBEAT_REPEAT",
    "HEARTBEAT_S",
    "MAX_PENDING_BYTES",
    "MAX_WRITERS",
    "SEQ_BYTES",
    "TICK_S",
    "TIMER",
    "Counters",
    "EventCallback",
    "Liveliness",
    "Node",
    "Publisher",
    "QosTimer",
    "SampleInfo",
    "Subscriber",
    "direct",
    "uses_advanced",
]
