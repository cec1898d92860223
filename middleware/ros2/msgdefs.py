"""ROS 2 message definitions (``.msg`` text) of the types zfleet writes, for ``ros2msg`` schemas.

An MCAP channel with ``message_encoding = "cdr"`` carries its type as a ``ros2msg`` schema: the
root type's fields, then each type it depends on, first use first, under a line of 80 ``=`` and
``MSG: pkg/Type`` (the concatenation rosbag2 and Foxglove read). The field lists are those of
ROS 2 Kilted's ``.msg`` files without comments and constants; tests/test_tools.py compares
the composed text with an independent generator's. The same table is the one definition the
rmw_zenoh path builds on: the type hashes (typehash.py), the CDR encoder (cdr.py) and the
message structs (types.py); launch/ros_types.py holds these types as CycloneDDS IDL structs.
"""

from __future__ import annotations

SEPARATOR = "=" * 80

# pkg/Type -> its fields, one per line, as in the .msg file (comments and blank lines dropped)
FIELDS: dict[str, str] = {
    "nav_msgs/Odometry": "std_msgs/Header header\nstring child_frame_id\n"
    "geometry_msgs/PoseWithCovariance pose\n"
    "geometry_msgs/TwistWithCovariance twist",
    "std_msgs/Header": "builtin_interfaces/Time stamp\nstring frame_id",
    "builtin_interfaces/Time": "int32 sec\nuint32 nanosec",
    "geometry_msgs/PoseWithCovariance": "geometry_msgs/Pose pose\nfloat64[36] covariance",
    "geometry_msgs/Pose": "geometry_msgs/Point position\ngeometry_msgs/Quaternion orientation",
    "geometry_msgs/Point": "float64 x\nfloat64 y\nfloat64 z",
    "geometry_msgs/Quaternion": "float64 x\nfloat64 y\nfloat64 z\nfloat64 w",
    "geometry_msgs/TwistWithCovariance": "geometry_msgs/Twist twist\nfloat64[36] covariance",
    "geometry_msgs/Twist": "geometry_msgs/Vector3 linear\ngeometry_msgs/Vector3 angular",
    "geometry_msgs/Vector3": "float64 x\nfloat64 y\nfloat64 z",
    "rosgraph_msgs/Clock": "builtin_interfaces/Time clock",
    "builtin_interfaces/Duration": "int32 sec\nuint32 nanosec",
    "std_msgs/ColorRGBA": "float32 r\nfloat32 g\nfloat32 b\nfloat32 a",
    "visualization_msgs/MarkerArray": "visualization_msgs/Marker[] markers",
    "visualization_msgs/Marker": "std_msgs/Header header\nstring ns\nint32 id\nint32 type\n"
    "int32 action\ngeometry_msgs/Pose pose\n"
    "geometry_msgs/Vector3 scale\nstd_msgs/ColorRGBA color\n"
    "builtin_interfaces/Duration lifetime\nbool frame_locked\n"
    "geometry_msgs/Point[] points\nstd_msgs/ColorRGBA[] colors\n"
    "string texture_resource\n"
    "sensor_msgs/CompressedImage texture\n"
    "visualization_msgs/UVCoordinate[] uv_coordinates\n"
    "string text\nstring mesh_resource\n"
    "visualization_msgs/MeshFile mesh_file\n"
    "bool mesh_use_embedded_materials",
    "sensor_msgs/CompressedImage": "std_msgs/Header header\nstring format\nuint8[] data",
    "visualization_msgs/UVCoordinate": "float32 u\nfloat32 v",
    "visualization_msgs/MeshFile": "string filename\nuint8[] data",
}

# Field defaults of the .msg files that are not zero (geometry_msgs/Quaternion's ``float64 w 1``):
# the structs of types.py start from them, as rosidl's do. Not part of the type hash (REP-2011
# hashes without default values) nor of the schema text above.
DEFAULTS: dict[str, dict[str, float]] = {"geometry_msgs/Quaternion": {"w": 1.0}}

# visualization_msgs/Marker's type and action constants used here (Marker.msg)
SPHERE, CYLINDER, ADD = 2, 3, 0


def full_name(name: str) -> str:
    """``pkg/Type`` as ``pkg/msg/Type`` (the form type descriptions and rmw names use)."""
    pkg, _, tp = name.replace("/msg/", "/").partition("/")
    return f"{pkg}/msg/{tp}"


def short_name(name: str) -> str:
    """``pkg/msg/Type`` as ``pkg/Type`` (the keys of FIELDS)."""
    return name.replace("/msg/", "/")


def _dependencies(name: str) -> list[str]:
    """The message types ``name``'s fields use, in field order (arrays by element type)."""
    out = []
    for line in FIELDS[name].splitlines():
        ftype = line.split()[0].split("[")[0]
        if "/" in ftype:
            out.append(ftype)
    return out


def ros2msg(root: str) -> str:
    """The ``ros2msg`` schema text of ``root`` (``pkg/Type`` or ``pkg/msg/Type``)."""
    root = root.replace("/msg/", "/")
    order: list[str] = []

    def visit(name: str) -> None:
        for dep in _dependencies(name):
            if dep not in order:
                order.append(dep)
                visit(dep)

    visit(root)
    parts = [FIELDS[root]] + [f"{SEPARATOR}\nMSG: {d}\n{FIELDS[d]}" for d in order]
    return "\n".join(parts) + "\n"
