"""Recording sources. :func:`open_recording` picks the reader for a path."""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from ..errors import SourceError
from .base import DEFAULT_SENSOR_HEIGHT_M, Recording, Scan, SourceInfo
from .keyframe_csv import ReferenceKeyframeCsv, looks_like_reference_csv
from .kitti import KittiRawDrive, looks_like_kitti_drive

ROS_SUFFIXES = (".mcap", ".bag", ".db3")
ROS_STORAGE = (".mcap", ".db3")
"""What a ROS2 bag folder stores its messages in."""


def looks_like_ros(p: Path) -> bool:
    """An MCAP, a ROS1 bag (``.bag.active`` too: a recording ``rosbag record`` did not close), a ``.db3``, or a
    ROS2 bag folder (``metadata.yaml``, or only storage files where a killed ``ros2 bag record`` wrote none)."""
    if p.is_dir():
        return (p / "metadata.yaml").is_file() or any(c.suffix in ROS_STORAGE for c in p.iterdir() if c.is_file())
    return p.suffix.lower() in ROS_SUFFIXES or p.name.lower().endswith(".bag.active")


@dataclass(frozen=True)
class SourceOptions:
    """How to read a recording; each reader takes the fields that apply to it.

    Attributes:
        use_calib: KITTI / bags: apply the recording's IMU → LiDAR calibration when it has one.
        sensor_height_m: LiDAR height above the ground, m (points are shifted so the ground is z ≈ 0).
        crs: projected CRS for the poses (e.g. "EPSG:32632"); None = the UTM zone of the data.
        lidar_topic, pose_topic, imu_topic: MCAP / bags: topics to use instead of the ones found by type.
        frame: MCAP / bags: the vehicle frame (a tf child frame, e.g. "base_link").
        intensity_max: MCAP / bags: the sensor intensity that maps to 1.0 (None = per sensor).
        lidar_model: MCAP / bags of raw LiDAR packets: the model where the packets do not name it (e.g.
            "HDL-64E"; ``--lidar-model``).
        time_source: MCAP / bags: "header" (the header stamps) or "log" (the recording's log time) times the
            scans and poses, for sensors whose stamps are on clocks that do not overlap.
        salvage: ingest the complete messages of an MCAP whose data section is cut off or corrupt, or the
            complete chunks of a ROS1 bag without a usable index (its index rebuilt in a temporary copy);
            what was kept and lost goes to the notes. Without it such files are refused.
    """

    use_calib: bool = True
    sensor_height_m: float = DEFAULT_SENSOR_HEIGHT_M
    crs: str | None = None
    lidar_topic: str | None = None
    pose_topic: str | None = None
    imu_topic: str | None = None
    frame: str | None = None
    intensity_max: float | None = None
    salvage: bool = False
    lidar_model: str | None = None
    time_source: str = "header"

    @classmethod
    def coerce(cls, value: SourceOptions | dict | None) -> SourceOptions:
        """``value`` as options: already options, a dict of their fields, or None (the defaults)."""
        if value is None:
            return cls()
        return value if isinstance(value, SourceOptions) else cls(**value)

    def to_dict(self) -> dict:
        return asdict(self)


def open_recording(path: Path | str | Any, options: SourceOptions | dict | None = None) -> Recording:
    """Open ``path`` with the reader its layout calls for.

    - a KITTI raw drive folder (``…_sync`` with ``oxts/``) → :class:`KittiRawDrive`
    - a reference keyframe CSV (``kitti_XX.csv``) → :class:`ReferenceKeyframeCsv`
    - ``.mcap``, ROS1 ``.bag`` (or ``.bag.active``), a ROS2 bag folder → the ROS reader
    - ``s3://`` (``gs://``, ``az://``) URLs: an MCAP read in place, anything else staged (:mod:`.remote_file`)
    """
    o = SourceOptions.coerce(options)
    if not isinstance(path, Path) and "://" in str(path):  # s3://, gs://, az:// (file:// is a local path)
        from ..shards.remote import RemotePath, parse_location

        loc = parse_location(path)
        if isinstance(loc, RemotePath):
            from .remote_file import open_remote_recording

            return open_remote_recording(loc, o)
        path = loc
    p = Path(path)
    if not p.exists():
        raise SourceError(f"{p} does not exist")
    if looks_like_kitti_drive(p):
        return KittiRawDrive(p, use_calib=o.use_calib, sensor_height_m=o.sensor_height_m, crs=o.crs)
    if looks_like_reference_csv(p):
        return ReferenceKeyframeCsv(p, crs=o.crs)
    if looks_like_ros(p):
        try:
            from .ros.reader import RosRecording
        except ImportError as e:  # pragma: no cover - the ROS reader ships with the package
            raise SourceError(f"{p}: the MCAP/bag reader is unavailable ({e})") from None
        return RosRecording(p, **o.to_dict())
    if p.is_dir() and any(p.glob("*_sync")):
        raise SourceError(f"{p} is a KITTI date folder; pass one of its drive folders, e.g. {next(p.glob('*_sync'))}")
    raise SourceError(
        f"{p}: not a recording topotraj knows (a KITTI raw drive folder, a reference keyframe CSV, "
        ".mcap, .bag or a ROS2 bag folder)"
    )


__all__ = ["open_recording", "SourceOptions", "Recording", "Scan", "SourceInfo", "KittiRawDrive", "ReferenceKeyframeCsv"]
