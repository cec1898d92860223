"""rmw_zenoh's wire format: key expressions, liveliness tokens, QoS strings, the attachment.

As rmw_zenoh's design document (docs/design.md of ros2/rmw_zenoh) defines them:

- data key: ``<domain_id>/<fully qualified name>/<type name>/<type hash>``, the name without
  its leading and trailing ``/``, the type name DDS's (``nav_msgs::msg::dds_::Odometry_``),
  the hash RIHS01 (typehash.py);
- liveliness tokens: ``@ros2_lv/<domain_id>/<session id>/<node id>/<node id>/NN/<enclave>/
  <namespace>/<node name>`` for a node, and ``@ros2_lv/<domain_id>/<session id>/<node id>/
  <entity id>/<MP|MS>/<enclave>/<namespace>/<node name>/<topic>/<type name>/<type hash>/<qos>``
  for a publisher or subscription; names *mangled* (every ``/`` written ``%``), an empty
  enclave or namespace ``%``;
- the QoS string (rmw_zenoh's ``qos_to_keyexpr``): ``<reliability>:<durability>:<history>,
  <depth>:<deadline s>,<ns>:<lifespan s>,<ns>:<liveliness>,<lease s>,<ns>`` with rmw's enum
  values (rmw/types.h), each left empty where it equals rmw_zenoh's default (RELIABLE,
  VOLATILE, KEEP_LAST 42, infinite durations, AUTOMATIC);
- the attachment of every sample: sequence number (int64 LE), source timestamp (ns since the
  UNIX epoch, int64 LE), the GID's length as one byte (16) and the GID: 33 bytes;
- an entity's GID: XXH3-128 of its liveliness token, the low 64 bits then the high 64 bits
  (little-endian, as rmw_zenoh's liveliness_utils.cpp copies them).
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

from .msgdefs import full_name

ADMIN_SPACE = "@ros2_lv"
NODE, PUBLISHER, SUBSCRIPTION = "NN", "MP", "MS"
GID_SIZE = 16
ATTACHMENT = struct.Struct(f"<qqB{GID_SIZE}s")  # 8 + 8 + 1 + 16 = 33 bytes

# rmw/types.h enum values
RELIABLE, BEST_EFFORT = 1, 2
TRANSIENT_LOCAL, VOLATILE = 1, 2
KEEP_LAST, KEEP_ALL = 1, 2
AUTOMATIC, MANUAL_BY_TOPIC = 1, 3
# RMW_DURATION_INFINITE as (sec, nsec)
INFINITE = (9223372036, 854775807)


@dataclass(frozen=True)
class RmwQos:
    """An rmw QoS profile (the fields the token encodes); the defaults are rmw_zenoh's."""

    reliability: int = RELIABLE
    durability: int = VOLATILE
    history: int = KEEP_LAST
    depth: int = 42
    deadline: tuple[int, int] = INFINITE
    lifespan: tuple[int, int] = INFINITE
    liveliness: int = AUTOMATIC
    lease: tuple[int, int] = INFINITE


DEFAULT_QOS = RmwQos()


def qos_keyexpr(q: RmwQos) -> str:
    """The QoS string of a liveliness token (rmw_zenoh's qos_to_keyexpr)."""
    d = DEFAULT_QOS

    def part(value: int, default: int) -> str:
        return "" if value == default else str(value)

    return (
        f"{part(q.reliability, d.reliability)}:{part(q.durability, d.durability)}:"
        f"{part(q.history, d.history)},{part(q.depth, d.depth)}:"
        f"{part(q.deadline[0], d.deadline[0])},{part(q.deadline[1], d.deadline[1])}:"
        f"{part(q.lifespan[0], d.lifespan[0])},{part(q.lifespan[1], d.lifespan[1])}:"
        f"{part(q.liveliness, d.liveliness)},{part(q.lease[0], d.lease[0])},"
        f"{part(q.lease[1], d.lease[1])}"
    )


def dds_type_name(name: str) -> str:
    """``pkg/msg/Type`` (or ``pkg/Type``) as DDS names it: ``pkg::msg::dds_::Type_``."""
    pkg, _, tp = full_name(name).split("/")
    return f"{pkg}::msg::dds_::{tp}_"


def mangle(name: str) -> str:
    """A name with every ``/`` written ``%``; an empty name (or ``/``) is ``%``."""
    return name.replace("/", "%") if name not in ("", "/") else "%"


def topic_key(domain: int, name: str, type_name: str, type_hash: str) -> str:
    """The data key expression of a topic (``type_name`` DDS's, ``type_hash`` RIHS01)."""
    return f"{domain}/{name.strip('/')}/{type_name}/{type_hash}"


def node_token(
    domain: int, zid: str, node_id: int, namespace: str, node: str, enclave: str = ""
) -> str:
    """A node's liveliness token (entity kind NN)."""
    return (
        f"{ADMIN_SPACE}/{domain}/{zid}/{node_id}/{node_id}/{NODE}/{mangle(enclave)}/"
        f"{mangle(namespace)}/{mangle(node)}"
    )


def endpoint_token(
    domain: int,
    zid: str,
    node_id: int,
    entity_id: int,
    kind: str,
    namespace: str,
    node: str,
    topic: str,
    type_name: str,
    type_hash: str,
    qos: RmwQos,
    enclave: str = "",
) -> str:
    """A publisher's (MP) or subscription's (MS) liveliness token."""
    return (
        f"{ADMIN_SPACE}/{domain}/{zid}/{node_id}/{entity_id}/{kind}/{mangle(enclave)}/"
        f"{mangle(namespace)}/{mangle(node)}/{mangle(topic)}/{mangle(type_name)}/"
        f"{mangle(type_hash)}/{qos_keyexpr(qos)}"
    )


def attachment(seq: int, source_timestamp_ns: int, gid: bytes) -> bytes:
    """The 33-byte attachment of one sample."""
    if len(gid) != GID_SIZE:
        raise ValueError(f"gid: {len(gid)} bytes, rmw_zenoh's are {GID_SIZE}")
    return ATTACHMENT.pack(seq, source_timestamp_ns, GID_SIZE, gid)


def require_extra() -> None:
    """ImportError naming the ``ros`` extra unless what --ros2 needs beyond the base install
    (``xxhash``, for the GIDs) is there: ``zfleet run --ros2`` asks before it starts."""
    try:
        import xxhash  # noqa: F401
    except ImportError as exc:
        raise ImportError(
            "--ros2 needs the 'ros' extra (pip install 'zfleet[ros]'): "
            "xxhash, for rmw_zenoh's entity GIDs"
        ) from exc


def entity_gid(token: str) -> bytes:
    """An entity's GID from its liveliness token (XXH3-128, low then high 64 bits, LE).
    Needs ``xxhash`` (the ``ros`` extra): ImportError names it."""
    require_extra()
    import xxhash

    return int(xxhash.xxh3_128_intdigest(token.encode())).to_bytes(16, "little")
