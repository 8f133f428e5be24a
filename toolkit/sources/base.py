"""What every recording source provides: a pose track and (optionally) LiDAR scans in the ego frame.

A source is opened from a path (KITTI raw drive folder, reference keyframe CSV, ``.mcap``, ROS1 ``.bag``,
ROS2 bag folder) and exposes the same small interface, so ingest never needs to know the format.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Iterator, Protocol

import numpy as np

from ..track import PoseTrack

DEFAULT_SENSOR_HEIGHT_M = 1.73
"""KITTI Velodyne mount height above the ground; added to z so the ground is near z = 0 (SPEC §2)."""


@dataclass
class Scan:
    """One LiDAR sweep, already in the ego frame.

    Attributes:
        t_ns: scan timestamp, nanoseconds, on the same clock as the source's pose track.
        points: (N, 4) float32 x (right), y (forward), z (up, ground ≈ 0), intensity in [0, 1].
        index: position of this scan in its source (file number, message number).
    """

    t_ns: int
    points: np.ndarray
    index: int


@dataclass
class SourceInfo:
    """Provenance of a recording: name, files and their hashes, and what was assumed while reading it."""

    name: str
    kind: str
    files: list[dict] = field(default_factory=list)  # [{"path": str, "sha256": str, "bytes": int}]
    notes: dict = field(default_factory=dict)  # e.g. {"calibration": "calib_imu_to_velo.txt", "heading": "ins"}


class Recording(Protocol):
    """Interface of every source. ``scans`` may be empty for pose-only sources (``has_lidar`` False)."""

    @property
    def info(self) -> SourceInfo:
        """Provenance; readers add to its ``notes`` and ``files`` while reading."""
        ...

    @property
    def has_lidar(self) -> bool: ...

    def pose_track(self) -> PoseTrack:
        """The full pose track of the recording (every pose frame, not only keyframes)."""
        ...

    def scan_times_ns(self) -> np.ndarray:
        """(S,) int64 timestamps of all scans, without decoding them."""
        ...

    def read_scans(self, indices: np.ndarray) -> Iterator[Scan]:
        """Decode the scans at ``indices`` (into ``scan_times_ns``) in order, yielding ego-frame points."""
        ...
