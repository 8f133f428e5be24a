"""A packet topic read as scans: the scan index of grouped packets, decoding, what inspect says about it.

:class:`PacketScans` is what :class:`~..reader.RosRecording` holds for a LiDAR topic of raw packets
(:data:`~.PACKET_TYPES`). Velodyne and Hesai scans are one message each, indexed by their header like
PointCloud2 (:mod:`..scans`); Ouster scans are runs of packets with one frame id, indexed here in a pass
of their own (log time of a scan's first packet as its stamp: the packets carry no ROS header) and read
back by the log-time range of their packets. Decoded points come back as a plain x, y, z, intensity
cloud (:class:`~..pointcloud2.CloudMessage`), so the PointCloud2 path moves them to the ego frame, drops
what it drops and normalises intensity as for any cloud.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from ....errors import SourceError
from ..base import Backend, RawMessage, TopicInfo
from ..pointcloud2 import CloudMessage, IntensitySpec, PointField
from ..scans import ScanCursor, ScanIndex, make_scan_index
from . import OUSTER_METADATA_TYPE, PACKET_TYPES, available
from .msgs import deserialize
from .ouster import MIN_FRAME_SHARE, SENSOR_FRAME, OusterDecoder, metadata_topic

XYZI_FIELDS = [PointField(n, 4 * k, 7) for k, n in enumerate(("x", "y", "z", "intensity"))]
"""FLOAT32 x, y, z, intensity: the layout decoded packets are handed on in."""


def as_cloud(points: np.ndarray, frame: str) -> CloudMessage:
    """(N, 4) float32 points as a one-row PointCloud2-like cloud."""
    pts = np.ascontiguousarray(points, dtype=np.float32)
    return CloudMessage(XYZI_FIELDS, 16, 16 * len(pts), 1, len(pts), False, pts.view(np.uint8).reshape(-1), frame)


class PacketScans:
    """The raw packet topic ``topic`` of the recording at ``path`` as scans.

    Args:
        path: the recording (for messages).
        topics: its topics (the Ouster metadata topic is looked up among them).
        topic: the packet topic (its type one of :data:`~.PACKET_TYPES`).
        model: ``--lidar-model`` (Velodyne: the model where the packets do not name it).
    """

    def __init__(self, path: Path, topics: Mapping[str, TopicInfo], topic: str, model: str | None = None) -> None:
        self.path, self.topic, self.model = path, topic, model
        self.msgtype = topics[topic].msgtype
        self.kind = PACKET_TYPES[self.msgtype]
        self.metadata_topic: str | None = None
        if self.kind.vendor == "ouster":
            strings = [t for t, i in topics.items() if i.msgtype == OUSTER_METADATA_TYPE and i.count > 0]
            self.metadata_topic = metadata_topic(topic, strings)
        self._decoder: Any = None
        self._groups: list[tuple[int, int, int]] = []  # Ouster: (first log ns, last log ns, frame id) per scan

    @property
    def grouped(self) -> bool:
        """Whether a scan is several messages (Ouster) rather than one."""
        return not self.kind.per_message

    def status(self) -> dict:
        """What inspect and the notes say: the topic, its vendor, the decoder and whether it will decode."""
        out: dict[str, Any] = {
            "topic": self.topic,
            "type": self.msgtype,
            "vendor": self.kind.vendor,
            "decoder": self.kind.library,
        }
        if self.kind.vendor == "ouster":
            out["metadata_topic"] = self.metadata_topic
        problem = self.problem()
        out["decoded"] = problem is None
        out["verdict"] = f"raw packets, decoded to points with {self.kind.library}" if problem is None else problem
        return out

    def problem(self) -> str | None:
        """Why the packets cannot be decoded, found without reading them (missing library, no metadata), or None."""
        if not available(self.kind):
            return (
                f"{self.topic} holds raw {self.kind.vendor.capitalize()} packets ({self.msgtype}); decoding them needs "
                f"{self.kind.library}, which is not installed: {self.kind.install}"
            )
        if self.kind.vendor == "ouster" and self.metadata_topic is None:
            return (
                f"{self.topic} holds raw Ouster packets, but the recording has no std_msgs/String '…/metadata' topic with the "
                "sensor's JSON metadata, without which they cannot be decoded; record the driver's metadata topic too"
            )
        return None

    def _check(self) -> None:
        problem = self.problem()
        if problem is not None:
            raise SourceError(f"{self.path}: {problem}")

    def decoder(self, be: Backend) -> Any:
        """The vendor decoder (built on first use; Ouster's from the metadata message, read through ``be``)."""
        if self._decoder is None:
            self._check()
            vendor = self.kind.vendor
            if vendor == "velodyne":
                from .velodyne import VelodyneDecoder

                self._decoder = VelodyneDecoder(self.topic, self.msgtype, self.model)
            elif vendor == "hesai":
                from .hesai import HesaiDecoder

                self._decoder = HesaiDecoder(self.topic, self.msgtype, self.model)
            else:
                assert self.metadata_topic is not None  # _check refuses an Ouster topic without metadata
                self._decoder = OusterDecoder(self.topic, self.msgtype, self._metadata(be), self.metadata_topic)
        return self._decoder

    def _metadata(self, be: Backend) -> str:
        assert self.metadata_topic is not None
        it = be.messages([self.metadata_topic])
        try:
            raw = next(it, None)
        finally:
            close = getattr(it, "close", None)
            if close is not None:
                close()
        if raw is None:
            raise SourceError(f"{self.path}: the metadata topic {self.metadata_topic} has no message to decode {self.topic} with")
        return str(be.decode(raw).data)

    def _message(self, be: Backend, raw: RawMessage) -> Any:
        return deserialize(raw.data, self.msgtype, be.raw_encoding(raw), f"{self.path}: {self.topic} at log time {raw.log_ns} ns")

    # -- Ouster: the scan index of packets grouped by frame id --------------------------------------
    def build_index(self, open_backend: Callable[[], Backend], notes: dict) -> ScanIndex:
        """One scan per run of packets with one frame id (runs shorter than :data:`~.ouster.MIN_FRAME_SHARE`
        of a frame dropped, with a note); stamps are the log time of each run's first packet."""
        with open_backend() as be:
            dec = self.decoder(be)
            runs: list[list[int]] = []  # [first log, last log, frame id, packets]
            for raw in be.messages([self.topic]):
                fid = dec.frame_id(self._message(be, raw))
                if runs and runs[-1][2] == fid:
                    runs[-1][1] = raw.log_ns
                    runs[-1][3] += 1
                else:
                    runs.append([raw.log_ns, raw.log_ns, fid, 1])
        need = MIN_FRAME_SHARE * dec.packets_per_frame
        kept = [r for r in runs if r[3] >= need]
        if len(kept) < len(runs):
            notes["packet_frames"] = (
                f"{len(runs) - len(kept)} of {len(runs)} Ouster frames on {self.topic} have fewer than "
                f"{MIN_FRAME_SHARE:.0%} of their {dec.packets_per_frame} packets (cut at the recording's start or end, "
                "or packets lost) and are left out"
            )
        self._groups = [(r[0], r[1], r[2]) for r in kept]
        logs = [g[0] for g in self._groups]
        notes["packet_scan_stamps"] = "Ouster packets carry no ROS header: each scan is stamped with its first packet's log time"
        return make_scan_index(logs, list(logs), [SENSOR_FRAME] * len(logs), [None] * len(logs), None, notes)

    # -- reading one scan --------------------------------------------------------------------------
    def read(self, pos: int, index: ScanIndex, cursor: ScanCursor) -> tuple[CloudMessage, str]:
        """Scan ``pos`` decoded: its points (sensor frame, raw intensity) as a cloud, and its frame; what a
        decoder refuses is raised with the recording named."""
        try:
            return self._read(pos, index, cursor)
        except SourceError as e:
            text = str(e)
            if text.startswith(str(self.path)):
                raise
            raise SourceError(f"{self.path}: {text}") from e

    def _read(self, pos: int, index: ScanIndex, cursor: ScanCursor) -> tuple[CloudMessage, str]:
        if not self.grouped:
            be, raw = cursor.message(pos, index)
            msg = self._message(be, raw)
            pts = self.decoder(be).decode(msg)
            frame = str(msg.header.frame_id).lstrip("/")
            return as_cloud(pts, frame), frame
        be = cursor.reader()
        first, last, fid = self._groups[pos]
        dec = self.decoder(be)
        msgs = []
        for raw in be.messages([self.topic], first, last + 1):
            m = self._message(be, raw)
            if dec.frame_id(m) == fid:
                msgs.append(m)
        return as_cloud(dec.decode(msgs), SENSOR_FRAME), SENSOR_FRAME

    def intensity(self, intensity_max: float | None) -> IntensitySpec:
        """How the decoded intensity maps to [0, 1]: the vendor's scale, or ``--intensity-max``."""
        vendor_max = float(self._decoder.intensity_max) if self._decoder is not None else 255.0
        if intensity_max is not None:
            return IntensitySpec("intensity", float(intensity_max), self.kind.vendor, "configured", "FLOAT32")
        return IntensitySpec(
            "intensity", vendor_max, self.kind.vendor, f"{self.kind.vendor} packets, decoded by {self.kind.library}", "FLOAT32"
        )

    def note(self) -> dict:
        """The packet topic's status with what the decoder found (model, return mode, Ouster metadata)."""
        out = self.status()
        if self._decoder is not None:
            out.update(self._decoder.note())
        return out
