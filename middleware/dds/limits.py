"""Limits of the generic layer, enforced at every reader before decoding."""

# Subscribers drop (and count as decode errors) any payload larger than this, undecoded.
MAX_PAYLOAD_BYTES = 1 << 20
