"""zfleet.middleware: Zenoh sessions, key expressions, msgspec messages and the QoS seam.

Nothing here knows about robots; ``world`` and ``agents`` build on it.
"""
