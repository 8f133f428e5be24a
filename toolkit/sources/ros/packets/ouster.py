"""Ouster lidar packets (``ouster_ros/PacketMsg``, ``ouster_sensor_msgs/PacketMsg``) → points, with ouster-sdk.

The Ouster drivers record each UDP lidar packet as one message (``buf``: the packet bytes; no header) and
the sensor's JSON metadata as a ``std_msgs/String`` on ``<namespace>/metadata`` (beam angles, the packet
profile, columns and rows, lidar-to-sensor transform). ouster-sdk reads that metadata (``SensorInfo``),
parses each packet with the profile it names (``PacketFormat``), batches the packets of one frame id into a
``LidarFrame`` (``FrameBatcher``) and projects its range image with ``XYZLut``: one scan is one frame id
(one revolution, ``columns_per_frame`` columns of ``pixels_per_column`` beams).

Frame: ``XYZLut`` without extrinsics gives Ouster's *sensor* frame, x forward, y left, z up, metres, with
the lidar-to-sensor transform of the metadata applied — the ``os_sensor`` frame ouster-ros publishes its
clouds in (ROS REP 103). Pixels with range 0 (no return) are dropped. Intensity: the ``SIGNAL`` field
(photons) where the profile has it, scaled as the ouster-ros cloud's ``intensity`` is
(:data:`~..pointcloud2.OUSTER_INTENSITY_MAX`), else the calibrated ``REFLECTIVITY`` 0–255 (the low-data-rate
profile ``RNG15_RFL8_NIR8`` has no signal).

Install: ouster-sdk pins ``rosbags==0.9.23`` (for its own bag reader) against topotraj's ``rosbags>=0.10``,
so it cannot be a pip extra of topotraj; ``pip install --no-deps ouster-sdk==1.0.1`` installs it without
its pins, and the packet core used here needs only numpy.
"""

from __future__ import annotations

import importlib.metadata
from typing import Any

import numpy as np

from ....errors import SourceError
from ..pointcloud2 import OUSTER_INTENSITY_MAX, OUSTER_REFLECTIVITY_MAX
from . import OUSTER, require

SENSOR_FRAME = "os_sensor"
"""The frame the points are in (ouster-ros's name for Ouster's sensor frame)."""

MIN_FRAME_SHARE = 0.5
"""A frame id with fewer packets than this share of a full frame (the recording's first or last, cut) is no scan."""


def is_metadata_topic(topic: str) -> bool:
    return topic.rstrip("/").rsplit("/", 1)[-1] == "metadata"


def metadata_topic(lidar_topic: str, string_topics: list[str]) -> str | None:
    """The ``…/metadata`` String topic of the driver that recorded ``lidar_topic``: the one in its namespace,
    else the only one; None where there is none (or several, none in its namespace)."""
    cands = sorted(t for t in string_topics if is_metadata_topic(t))
    ns = lidar_topic.rstrip("/").rsplit("/", 1)[0]
    same = [t for t in cands if t.rstrip("/").rsplit("/", 1)[0] == ns]
    if same:
        return same[0]
    return cands[0] if len(cands) == 1 else None


class OusterDecoder:
    """Decodes the lidar packets of one topic with the sensor metadata of its driver.

    Args:
        topic, msgtype: the packet topic and its type (for messages).
        metadata: the sensor's JSON metadata (the ``data`` of the metadata String message).
        metadata_topic: where it came from (for messages).
    """

    def __init__(self, topic: str, msgtype: str, metadata: str, metadata_topic: str) -> None:
        self.core = core = require(OUSTER, topic, msgtype)
        self.topic = topic
        try:
            self.info = core.SensorInfo(metadata)
        except (RuntimeError, ValueError) as e:  # what ouster-sdk raises on metadata it cannot parse
            raise SourceError(
                f"{metadata_topic}: the Ouster sensor metadata could not be read ({e}); it is not the driver's JSON metadata"
            ) from None
        self.format = core.PacketFormat(self.info)
        self.lut = core.XYZLut(self.info)
        fields = {str(f) for f in core.LidarFrame(self.info).fields}
        self.intensity_field = "SIGNAL" if "SIGNAL" in fields else "REFLECTIVITY"
        self.intensity_max = OUSTER_INTENSITY_MAX if self.intensity_field == "SIGNAL" else OUSTER_REFLECTIVITY_MAX
        fmt = self.info.format
        self.columns, self.rows = int(fmt.columns_per_frame), int(fmt.pixels_per_column)
        self.packets_per_frame = -(-self.columns // int(fmt.columns_per_packet))

    def _buf(self, msg: Any) -> np.ndarray:
        buf = np.asarray(msg.buf, dtype=np.uint8)
        if len(buf) != self.format.lidar_packet_size:
            raise SourceError(
                f"{self.topic}: a lidar packet of {len(buf)} bytes, where the sensor metadata's profile "
                f"({self.info.format.udp_profile_lidar}) has {self.format.lidar_packet_size}; the metadata is of another "
                "sensor or mode"
            )
        return buf

    def frame_id(self, msg: Any) -> int:
        """The frame id of one packet message."""
        return int(self.format.frame_id(self._buf(msg)))

    def decode(self, msgs: list[Any]) -> np.ndarray:
        """(N, 4) float32 x, y, z (m, sensor frame), raw intensity of the packets of one frame (N = pixels with
        a return)."""
        core = self.core
        batcher, frame = core.FrameBatcher(self.info), core.LidarFrame(self.info)
        for m in msgs:
            p = core.LidarPacket(self.format)
            p.buf[:] = self._buf(m)
            batcher.batch(p, frame)
        rng = frame.field(core.ChanField.RANGE)
        valid = rng > 0
        xyz = self.lut(frame)[valid]
        inten = frame.field(getattr(core.ChanField, self.intensity_field))[valid]
        return np.ascontiguousarray(np.column_stack([xyz, inten]), dtype=np.float32)

    def note(self) -> dict:
        """The sensor metadata recorded beside the scans (into the source notes and the store's attributes)."""
        info = self.info
        return {
            "vendor": "ouster",
            "decoder": f"ouster-sdk {importlib.metadata.version('ouster-sdk')}",
            "model": str(info.prod_line),
            "serial": str(info.sn),
            "firmware": str(info.fw_rev),
            "lidar_mode": str(info.config.lidar_mode),
            "udp_profile_lidar": str(info.format.udp_profile_lidar),
            "columns_per_frame": self.columns,
            "pixels_per_column": self.rows,
            "intensity_field": self.intensity_field,
            "beam_altitude_angles_deg": [round(float(a), 4) for a in info.beam_altitude_angles],
            "beam_azimuth_angles_deg": [round(float(a), 4) for a in info.beam_azimuth_angles],
            "lidar_to_sensor_transform": np.asarray(info.lidar_to_sensor_transform).round(6).tolist(),
            "frame": f"{SENSOR_FRAME} (Ouster sensor frame: x forward, y left, z up)",
        }
