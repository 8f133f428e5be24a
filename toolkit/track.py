"""The pose track: where the vehicle was, when, and which way it faced.

Every pose source (KITTI oxts, reference keyframe CSV, MCAP/bag NavSatFix+Imu, Odometry, /tf) produces
one :class:`PoseTrack`; everything downstream (keyframes, labels, shards) reads only this type.
"""

from __future__ import annotations

from bisect import bisect_left
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from .errors import InputFormatError

HeadingSource = Literal["ins", "track"]

NONFINITE_NOTE = "nonfinite_poses_dropped"
"""``PoseTrack.meta`` key (and recording note) of the rows dropped for a non-finite position or yaw."""


def increasing_rows(t_ns: np.ndarray) -> np.ndarray:
    """(N,) bool: the rows kept so that ``t_ns`` (N,), in its given order, strictly increases.

    The longest strictly increasing subsequence: the fewest rows are dropped, whether one stamp jumps
    back or ahead; of equal stamps (a repeated stamp) the first is kept. O(N log N).
    """
    t = np.asarray(t_ns, np.int64)
    n = len(t)
    # Longest strictly decreasing run read from the end = longest increasing run preferring early rows.
    tails: list[int] = []  # tails[k]: the largest last-read value (negated stamp) ending a run of k + 1
    tail_row: list[int] = []
    prev = np.full(n, -1, np.int64)
    for i in range(n - 1, -1, -1):
        v = int(-t[i])
        k = bisect_left(tails, v)
        if k == len(tails):
            tails.append(v)
            tail_row.append(i)
        else:
            tails[k], tail_row[k] = v, i
        prev[i] = tail_row[k - 1] if k else -1
    keep = np.zeros(n, bool)
    i = tail_row[-1] if tail_row else -1
    while i >= 0:
        keep[i] = True
        i = int(prev[i])
    return keep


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
        meta: source details; per-row arrays (length N) in it are kept aligned with the rows.

    Invariants, enforced on construction: ``t_ns`` strictly increases (sources sort and drop repeated
    stamps themselves; a track that does not is refused with :class:`InputFormatError`), and every
    position and yaw is finite: rows that are not are dropped and listed in ``meta[NONFINITE_NOTE]``.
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
        finite = np.isfinite(self.xy).all(axis=1) & np.isfinite(self.yaw_rad)
        if not finite.all():
            self._drop_rows(finite)
        back = np.flatnonzero(np.diff(self.t_ns) <= 0)
        if len(back):
            i = int(back[0]) + 1
            raise InputFormatError(
                f"{self.source or 'pose track'}: pose times must increase, but row {i} (frame {int(self.frame_index[i])}, "
                f"{int(self.t_ns[i])} ns) is not after row {i - 1} ({int(self.t_ns[i - 1])} ns)"
                f"{' and ' + str(len(back) - 1) + ' more' if len(back) > 1 else ''}; a store with such a track is "
                "defective: re-ingest its recording"
            )

    def _drop_rows(self, keep: np.ndarray) -> None:
        """Keep only the rows ``keep`` (N,) bool, noting the frames of the others in ``meta``."""
        assert self.frame_index is not None  # set before
        n = len(self.t_ns)
        dropped = self.frame_index[~keep]
        self.meta = {k: v[keep] if isinstance(v, np.ndarray) and v.shape[:1] == (n,) else v for k, v in self.meta.items()}
        self.meta[NONFINITE_NOTE] = {"count": int(len(dropped)), "frames": [int(f) for f in dropped[:20]]}
        self.t_ns, self.xy, self.yaw_rad = self.t_ns[keep], self.xy[keep], self.yaw_rad[keep]
        self.frame_index = self.frame_index[keep]
        self.latlon = None if self.latlon is None else np.asarray(self.latlon)[keep]
        self.alt_m = None if self.alt_m is None else np.asarray(self.alt_m)[keep]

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


def ins_track(
    t_s: np.ndarray,
    xy: np.ndarray,
    yaw_rad: np.ndarray,
    crs: str,
    start_ns: int,
    alt_m: float,
    source: str,
    meta: dict | None = None,
) -> PoseTrack:
    """A georeferenced track as an INS records it (what the synthetic drives are): ``t_s`` (N,) seconds after
    ``start_ns`` (rounded to whole ns), ``xy`` (N, 2) metres in the projected ``crs``, ``yaw_rad`` (N,) in grid
    terms, one altitude for all; WGS84 from the projection."""
    from .geo import utm_to_wgs84  # pyproj, only for the tracks that need it

    t_ns = start_ns + np.round(np.asarray(t_s) * 1e9).astype(np.int64)
    return PoseTrack(
        t_ns=t_ns,
        xy=xy,
        yaw_rad=yaw_rad,
        crs=crs,
        heading_source="ins",
        latlon=utm_to_wgs84(xy, crs),
        alt_m=np.full(len(t_ns), alt_m),
        source=source,
        meta=meta if meta is not None else {},
    )
