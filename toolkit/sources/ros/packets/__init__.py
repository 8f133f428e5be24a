"""Raw LiDAR packet topics: which message types hold packets, and which decoder turns them into points.

Drivers often record the sensor's UDP packets instead of point clouds. A packet topic is the LiDAR source
of a recording when it has no ``sensor_msgs/PointCloud2`` topic, or when ``--lidar-topic`` names it
(:mod:`..topics`). Each vendor's decoder is a library from the package index, installed as the table says
and imported only when a packet topic is decoded (:func:`require`):

====================================  ========  ================  ======================  =======================
message type                          vendor    library           install                 one scan is
====================================  ========  ================  ======================  =======================
``velodyne_msgs/msg/VelodyneScan``    Velodyne  velodyne-decoder  ``topotraj[velodyne]``  one message
``pandar_msgs/msg/PandarScan``        Hesai     hydra4            ``topotraj[hesai]``     one message
``ouster_ros/msg/PacketMsg``          Ouster    ouster-sdk        ``--no-deps``, below    packets of one frame id
``ouster_sensor_msgs/msg/PacketMsg``  Ouster    ouster-sdk        ``--no-deps``, below    packets of one frame id
====================================  ========  ================  ======================  =======================

ROS 1 names (``velodyne_msgs/VelodyneScan``) are the same types (:func:`~..base.normalize_msgtype`).
Decoded points are in the sensor's own frame, x forward, y left, z up (each module says how its library's
frame relates to that), with the vendor's raw intensity; :mod:`.source` feeds them into the scan path.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from types import ModuleType

from ....errors import SourceError


@dataclass(frozen=True)
class PacketKind:
    """A packet message type: who makes it and what decodes it."""

    vendor: str  # "velodyne", "hesai", "ouster"
    library: str  # the package index name of the decoder
    module: str  # the Python module the decoder library is imported as
    install: str  # what to install for it (one phrase)
    per_message: bool  # one message holds one revolution (else packets are grouped by frame id)


VELODYNE = PacketKind("velodyne", "velodyne-decoder", "velodyne_decoder", "pip install 'topotraj[velodyne]'", True)
HESAI = PacketKind("hesai", "hydra4", "hydra4", "pip install 'topotraj[hesai]'", True)
OUSTER = PacketKind(
    "ouster",
    "ouster-sdk",
    "ouster.sdk.core",
    # ouster-sdk pins rosbags==0.9.23 (for its own bag reader, which topotraj does not use) against topotraj's
    # rosbags>=0.10, so pip cannot resolve it as an extra; installed without its pins its packet core works.
    "pip install --no-deps 'ouster-sdk==1.0.1'",
    False,
)

PACKET_TYPES: dict[str, PacketKind] = {
    "velodyne_msgs/msg/VelodyneScan": VELODYNE,
    "pandar_msgs/msg/PandarScan": HESAI,
    "ouster_ros/msg/PacketMsg": OUSTER,
    "ouster_sensor_msgs/msg/PacketMsg": OUSTER,
}
"""Message type (ROS 2 form) → its :class:`PacketKind`."""

OUSTER_METADATA_TYPE = "std_msgs/msg/String"
"""The Ouster drivers publish the sensor's JSON metadata as a String on ``<namespace>/metadata``."""


def is_packet_type(msgtype: str) -> bool:
    return msgtype in PACKET_TYPES


def require(kind: PacketKind, topic: str, msgtype: str) -> ModuleType:
    """The decoder library of ``kind`` imported, or a one-line SourceError saying what to install."""
    try:
        return importlib.import_module(kind.module)
    except ImportError as e:
        raise SourceError(
            f"{topic} holds raw {kind.vendor.capitalize()} packets ({msgtype}); decoding them needs {kind.library}, "
            f"which is not installed ({e.name or e}): {kind.install}"
        ) from None


def available(kind: PacketKind) -> bool:
    """Whether the decoder library of ``kind`` can be imported (without importing it)."""
    import importlib.util

    try:
        return importlib.util.find_spec(kind.module) is not None
    except (ImportError, ValueError):  # a parent package missing
        return False
