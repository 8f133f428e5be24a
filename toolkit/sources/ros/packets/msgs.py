"""The packet message definitions, and raw message bytes (ROS 1 or CDR) → message objects through rosbags.

ROS 2 bags written before Iron store no message definitions, and the Humble type store the backends use
has none of these, so the packet types are registered here in a type store of their own, from the
definitions the drivers ship (velodyne_msgs of ros-drivers/velodyne, pandar_msgs of tier4's nebula and
hesai drivers, ouster_ros / ouster_sensor_msgs of ouster-lidar/ouster-ros).
"""

from __future__ import annotations

from functools import lru_cache
from typing import Any

from ....errors import SourceError

DEFINITIONS: dict[str, str] = {
    "velodyne_msgs/msg/VelodynePacket": "builtin_interfaces/Time stamp\nuint8[1206] data\n",
    "velodyne_msgs/msg/VelodyneScan": "std_msgs/Header header\nvelodyne_msgs/VelodynePacket[] packets\n",
    "pandar_msgs/msg/PandarPacket": "builtin_interfaces/Time stamp\nuint8[1500] data\nuint32 size\n",
    "pandar_msgs/msg/PandarScan": "std_msgs/Header header\npandar_msgs/PandarPacket[] packets\n",
    "ouster_ros/msg/PacketMsg": "uint8[] buf\n",
    "ouster_sensor_msgs/msg/PacketMsg": "uint8[] buf\n",
}
"""ROS 2 message definitions (ROS 1's ``time stamp`` is the same two 32-bit fields)."""


@lru_cache(maxsize=2)
def _typestore(encoding: str) -> Any:
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.ROS1_NOETIC if encoding == "ros1" else Stores.ROS2_HUMBLE)
    types: dict = {}
    for name, text in DEFINITIONS.items():
        types.update(get_types_from_msg(text, name))
    store.register(types)
    return store


def deserialize(data: bytes | memoryview, msgtype: str, encoding: str, where: str) -> Any:
    """The message object of ``data`` (``msgtype`` in ROS 2 form, ``encoding`` "ros1" or "cdr");
    ``where`` names the message in the one-line error a corrupt message gives."""
    store = _typestore(encoding)
    try:
        if encoding == "ros1":
            return store.deserialize_ros1(bytes(data), msgtype)
        return store.deserialize_cdr(bytes(data), msgtype)
    except Exception as e:  # rosbags raises struct, index and value errors on bytes that do not fit the type
        raise SourceError(
            f"{where}: the {msgtype} message could not be decoded ({type(e).__name__}: {e}); it is corrupt or "
            "its definition differs from the driver's"
        ) from e
