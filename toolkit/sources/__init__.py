"""Recording sources. :func:`open_recording` picks the reader for a path."""

from __future__ import annotations

from pathlib import Path

from ..errors import SourceError
from .base import Recording, Scan, SourceInfo
from .keyframe_csv import ReferenceKeyframeCsv, looks_like_reference_csv
from .kitti import KittiRawDrive, looks_like_kitti_drive

ROS_SUFFIXES = (".mcap", ".bag", ".db3")


def open_recording(path: Path | str, **options) -> Recording:
    """Open ``path`` with the reader its layout calls for.

    - a KITTI raw drive folder (``…_sync`` with ``oxts/``) → :class:`KittiRawDrive`
    - a reference keyframe CSV (``kitti_XX.csv``) → :class:`ReferenceKeyframeCsv`
    - ``.mcap``, ROS1 ``.bag``, a ROS2 bag folder (``metadata.yaml``) → the ROS reader

    ``options`` go to the reader (e.g. ``use_calib``, ``sensor_height_m``, ``lidar_topic``).
    """
    p = Path(path)
    if not p.exists():
        raise SourceError(f"{p} does not exist")
    if looks_like_kitti_drive(p):
        return KittiRawDrive(p, **{k: v for k, v in options.items() if k in ("use_calib", "sensor_height_m", "crs")})
    if looks_like_reference_csv(p):
        return ReferenceKeyframeCsv(p, crs=options.get("crs"))
    if p.suffix.lower() in ROS_SUFFIXES or (p.is_dir() and (p / "metadata.yaml").is_file()):
        try:
            from .ros.reader import RosRecording
        except ImportError as e:  # pragma: no cover - the ROS reader ships with the package
            raise SourceError(f"{p}: the MCAP/bag reader is unavailable ({e})") from None
        return RosRecording(p, **options)
    if p.is_dir() and any(p.glob("*_sync")):
        raise SourceError(f"{p} is a KITTI date folder; pass one of its drive folders, e.g. {next(p.glob('*_sync'))}")
    raise SourceError(
        f"{p}: not a recording topotraj knows (a KITTI raw drive folder, a reference keyframe CSV, "
        ".mcap, .bag or a ROS2 bag folder)"
    )


__all__ = ["open_recording", "Recording", "Scan", "SourceInfo", "KittiRawDrive", "ReferenceKeyframeCsv"]
