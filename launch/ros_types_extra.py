"""More ROS 2 message types as CycloneDDS IDL structs (launch/ros_types.py's conventions):
diagnostic_msgs (Kilted), what ``zfleet bridge dds`` writes the fleet's metrics and world
status as.

No ``from __future__ import annotations``: cyclonedds reads the field types at runtime.
"""

from dataclasses import dataclass, field

from cyclonedds.idl import IdlStruct
from cyclonedds.idl.types import sequence, uint8

from .ros_types import Header


@dataclass
class KeyValue(IdlStruct, typename="diagnostic_msgs::msg::dds_::KeyValue_"):
    key: str = ""
    value: str = ""


@dataclass
class DiagnosticStatus(IdlStruct, typename="diagnostic_msgs::msg::dds_::DiagnosticStatus_"):
    level: uint8 = 0  # .msg ``byte``: an octet in IDL, one byte in CDR
    name: str = ""
    message: str = ""
    hardware_id: str = ""
    values: sequence[KeyValue] = field(default_factory=list)


@dataclass
class DiagnosticArray(IdlStruct, typename="diagnostic_msgs::msg::dds_::DiagnosticArray_"):
    header: Header = field(default_factory=Header)
    status: sequence[DiagnosticStatus] = field(default_factory=list)


# diagnostic_msgs/DiagnosticStatus levels (DiagnosticStatus.msg)
OK, WARN, ERROR, STALE = 0, 1, 2, 3
