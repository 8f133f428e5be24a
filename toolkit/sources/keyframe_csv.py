"""The reference keyframe CSV (``kitti_XX.csv``): UNIX time (local time read as UTC+8), lat, lon, alt, 0.

These files have no heading, so the yaw is the track direction and the metadata says so. Their rows
are already keyframes (≥ 2 m apart); re-selecting keyframes keeps every row.
"""

from __future__ import annotations

from pathlib import Path
from typing import Iterator

import numpy as np

from ..errors import InputFormatError
from ..files import sha256_file
from ..geo import track_heading, utm_crs_for, wgs84_to_utm
from ..track import PoseTrack
from .base import Scan, SourceInfo

REFERENCE_TIME_OFFSET_S = 28_800
"""The reference wrote the KITTI local time string as UNIX seconds read as UTC+8; add this to get
the local time read as UTC, the clock topotraj uses for KITTI."""


def _parse_time_ns(text: str, path: Path, line: int) -> int:
    """'1317359765.640352010' → ns, exactly (no float rounding)."""
    whole, _, frac = text.strip().partition(".")
    if not whole.lstrip("-").isdigit() or (frac and not frac.isdigit()):
        raise InputFormatError(f"{path}: line {line} time {text!r} is not a number of seconds")
    return int(whole) * 1_000_000_000 + int((frac + "000000000")[:9] or 0)


class ReferenceKeyframeCsv:
    """A reference ``kitti_XX.csv`` as a pose-only recording."""

    def __init__(self, path: Path | str, crs: str | None = None):
        self.path = Path(path)
        self.crs = crs
        self.info = SourceInfo(name=self.path.stem, kind="reference-keyframe-csv")

    @property
    def has_lidar(self) -> bool:
        return False

    def pose_track(self) -> PoseTrack:
        rows = []
        for n, line in enumerate(self.path.read_text().splitlines(), start=1):
            if not line.strip():
                continue
            f = line.split(",")
            if len(f) < 4:
                raise InputFormatError(
                    f"{self.path}: line {n} has {len(f)} fields; expected time,lat,lon,alt,0 as in the reference kitti_XX.csv"
                )
            try:
                rows.append((_parse_time_ns(f[0], self.path, n), float(f[1]), float(f[2]), float(f[3])))
            except ValueError:
                raise InputFormatError(f"{self.path}: line {n} has a non-numeric latitude/longitude/altitude") from None
        if len(rows) < 2:
            raise InputFormatError(f"{self.path}: needs at least 2 rows, found {len(rows)}")
        t = np.array([r[0] for r in rows], dtype=np.int64) + REFERENCE_TIME_OFFSET_S * 1_000_000_000
        lat = np.array([r[1] for r in rows])
        lon = np.array([r[2] for r in rows])
        alt = np.array([r[3] for r in rows])
        bad = ~(np.isfinite(lat) & np.isfinite(lon) & (np.abs(lat) <= 90) & (np.abs(lon) <= 180))
        if bad.any():  # PoseTrack drops non-finite poses, but projecting them first would fail
            if bad.mean() > 0.1:
                raise InputFormatError(
                    f"{self.path}: {int(bad.sum())} of {len(bad)} rows have no valid latitude/longitude; fix the file"
                )
            self.info.notes["dropped_rows"] = f"{int(bad.sum())} rows without a valid latitude/longitude (lines dropped)"
            t, lat, lon, alt = t[~bad], lat[~bad], lon[~bad], alt[~bad]
        crs = self.crs or utm_crs_for(lat, lon)
        xy = wgs84_to_utm(lat, lon, crs)
        self.info.files = [{"path": self.path.name, "sha256": sha256_file(self.path)}]
        self.info.notes.update(heading="track (the file has no yaw)", timestamps="UNIX + 28800 s = local time read as UTC, ns")
        return PoseTrack(
            t_ns=t,
            xy=xy,
            yaw_rad=track_heading(xy),
            crs=crs,
            heading_source="track",
            latlon=np.column_stack([lat, lon]),
            alt_m=alt,
            source=self.path.name,
        )

    def scan_times_ns(self) -> np.ndarray:
        return np.zeros(0, dtype=np.int64)

    def read_scans(self, indices: np.ndarray) -> Iterator[Scan]:
        return iter(())


def looks_like_reference_csv(path: Path) -> bool:
    """True for a file whose first line reads as ``time,lat,lon,alt,0`` with a UNIX time."""
    if not path.is_file() or path.suffix.lower() != ".csv":
        return False
    try:
        with open(path, encoding="utf-8") as f:
            first = f.readline().split(",")
    except (OSError, UnicodeDecodeError):  # not text: not this format
        return False
    try:
        return len(first) == 5 and float(first[0]) > 1e8 and abs(float(first[1])) <= 90
    except ValueError:
        return False
