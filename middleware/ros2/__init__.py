"""ROS 2 without a ROS install: message definitions, RIHS01 type hashes, CDR, the NED <-> ENU
frames, and rmw_zenoh's wire format (`zfleet run --ros2`, docs/INTEROP.md)."""
