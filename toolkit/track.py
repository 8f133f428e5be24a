"""The pose track: where the vehicle was, when, and which way it faced.

Every pose source (KITTI oxts, reference keyframe CSV, MCAP/bag NavSatFix+Imu, Odometry, /tf) produces
one :class:`PoseTrack`; everything downstream (keyframes, labels, shards) reads only this type.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np

HeadingSource = Literal["ins", "track"]


@dataclass
class PoseTrack:
    """A time-ordered vehicle pose track in one UTM CRS.

    Attributes:
        t_ns: (N,) int64 timestamps, nanoseconds. For KITTI: local wall-clock time read as UTC.
        xy: (N, 2) float64 UTM easting, northing in metres.
        yaw_rad: (N,) float64 heading, 0 = east, counter-clockwise positive.
        crs: the UTM CRS of ``xy``, e.g. "EPSG:32632".
        heading_source: "ins" when the yaw came from the recording's orientation, "track" when derived
            from the direction of travel (recorded in shard metadata).
        latlon: (N, 2) WGS84 degrees, kept for provenance and for writing maps/reports.
        alt_m: (N,) altitude in metres (NaN where unknown).
        frame_index: (N,) int64 index of each pose in its source (e.g. the oxts file number).
        source: a short human name of where the track came from.
    """

    t_ns: np.ndarray
    xy: np.ndarray
    yaw_rad: np.ndarray
    crs: str
    heading_source: HeadingSource = "ins"
    latlon: np.ndarray | None = None
    alt_m: np.ndarray | None = None
    frame_index: np.ndarray | None = None
    source: str = ""
    meta: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.t_ns = np.asarray(self.t_ns, dtype=np.int64)
        self.xy = np.asarray(self.xy, dtype=np.float64).reshape(-1, 2)
        self.yaw_rad = np.asarray(self.yaw_rad, dtype=np.float64)
        n = len(self.t_ns)
        if self.frame_index is None:
            self.frame_index = np.arange(n, dtype=np.int64)
        if not (len(self.xy) == len(self.yaw_rad) == len(self.frame_index) == n):
            raise ValueError(f"pose track arrays disagree in length: t {n}, xy {len(self.xy)}, yaw {len(self.yaw_rad)}")

    def __len__(self) -> int:
        return len(self.t_ns)

    @property
    def poses(self) -> np.ndarray:
        """(N, 3) x, y, yaw_rad."""
        return np.column_stack([self.xy, self.yaw_rad])

    def subset(self, idx: np.ndarray) -> PoseTrack:
        """The track at the given indices (same CRS and provenance)."""
        assert self.frame_index is not None  # filled in __post_init__
        return PoseTrack(
            t_ns=self.t_ns[idx],
            xy=self.xy[idx],
            yaw_rad=self.yaw_rad[idx],
            crs=self.crs,
            heading_source=self.heading_source,
            latlon=None if self.latlon is None else self.latlon[idx],
            alt_m=None if self.alt_m is None else self.alt_m[idx],
            frame_index=self.frame_index[idx],
            source=self.source,
            meta=dict(self.meta),
        )
