"""What zfleet adds to a Zenoh sample on the wire: the attachment, and heartbeats.

Every sample's attachment is an 8-byte little-endian sequence number (the first sample is 1)
followed by the writer's constant msgpack part ``[writer id, ownership strength, lifespan,
flags]``, encoded once per publisher (and again when its strength or lifespan changes). It
never enters the msgspec payload. A sequence number with :data:`HEARTBEAT_BIT` set is a
heartbeat (an empty payload): the writer's last sequence number so far, as the RTPS HEARTBEAT
submessage carries; it lets a reader count a lost tail, and it travels on the sample's own key,
so it cannot overtake the data it counts.
"""

from __future__ import annotations

import struct

import msgspec

# Sporadic heartbeat period of advanced RELIABLE writers (last-sample miss detection), seconds,
# and the period at which plain RELIABLE writers check whether they owe their readers one.
HEARTBEAT_S = 0.5
# A plain RELIABLE writer idle for this many heartbeat periods repeats its heartbeat (a first
# one may have been lost with a link), doubling the gap up to the last value: 0.5, 1, 2, 4, 8 s.
HEARTBEAT_REPEAT = (1, 2, 4, 8, 16)
SEQ = struct.Struct("<Q")
SEQ_BYTES = SEQ.size
HEARTBEAT_BIT = 1 << 63
# Attachment flags: the writer is an advanced publisher with Zenoh sample-miss detection.
FLAG_MISS_DETECTION = 1
# Attachment flags: the writer refuses samples when its history stays full (RELIABLE +
# KEEP_ALL); Zenoh's miss detection never sees a refused sample, so readers check this
# writer's sequence numbers themselves (and leave its Zenoh miss reports aside).
FLAG_REFUSES = 2

attach_decoder = msgspec.msgpack.Decoder(tuple[str, int, float | None, int])


def attachment_tail(writer: str, strength: int, lifespan: float | None, flags: int) -> bytes:
    """The constant part of a writer's attachment; each sample prefixes its sequence number."""
    return msgspec.msgpack.encode((writer, strength, lifespan, flags))
