"""KITTI raw drives: ``<date>/<date>_drive_NNNN_sync/{oxts,velodyne_points}`` plus ``<date>/calib_*.txt``.

Reads the 30-field OXTS packets (blank lines, gaps, the 2011_10_03 float-formatted flag fields),
nanosecond local timestamps, Velodyne ``.bin`` scans and the IMU→Velodyne calibration.
pykitti is the independent reader the tests compare against.
"""

from __future__ import annotations

from pathlib import Path
from typing import Iterator

import numpy as np

from ..errors import InputFormatError, SourceError
from ..files import sha256_file
from ..geo import meridian_convergence, utm_crs_for, wgs84_to_utm
from ..track import PoseTrack, increasing_rows
from .base import DEFAULT_SENSOR_HEIGHT_M, Scan, SourceInfo

OXTS_FIELDS = (
    "lat lon alt roll pitch yaw vn ve vf vl vu ax ay az af al au wx wy wz wf wl wu "
    "pos_accuracy vel_accuracy navstat numsats posmode velmode orimode"
).split()
"""The 30 OXTS packet fields, in file order (KITTI raw ``dataformat.txt``)."""

ODOMETRY_TO_RAW = {
    "00": "2011_10_03/2011_10_03_drive_0027_sync",
    "02": "2011_10_03/2011_10_03_drive_0034_sync",
    "05": "2011_09_30/2011_09_30_drive_0018_sync",
    "07": "2011_09_30/2011_09_30_drive_0027_sync",
    "08": "2011_09_30/2011_09_30_drive_0028_sync",
    "09": "2011_09_30/2011_09_30_drive_0033_sync",
    "10": "2011_09_30/2011_09_30_drive_0034_sync",
}
"""KITTI odometry sequence → its raw drive folder (relative to a KITTI raw root), for the sequences the paper
uses (SPEC §9). Sequence 08 is raw frames 1100–5170 of its drive; the reference CSV covers the whole drive."""

MAX_BAD_FRAMES = 0.10
"""A drive with more than this share of OXTS frames non-finite or stamped back in time is refused."""

VELO_TO_EGO = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
"""Rotation from a forward-left-up frame (Velodyne, IMU) to ego right-forward-up: ego x = −y, ego y = x."""


def parse_kitti_timestamps(path: Path) -> np.ndarray:
    """``timestamps.txt`` → (N,) int64 nanoseconds of the local time string read as UTC; blank lines → -1."""
    lines = path.read_text().splitlines()
    out = np.full(len(lines), -1, dtype=np.int64)
    for i, line in enumerate(lines):
        s = line.strip()
        if not s:
            continue
        try:
            out[i] = np.datetime64(s.replace(" ", "T"), "ns").astype(np.int64)
        except ValueError:
            raise InputFormatError(
                f"{path}: line {i + 1} {s!r} is not a KITTI timestamp (YYYY-MM-DD HH:MM:SS.fffffffff)"
            ) from None
    return out


def frame_stamps(stamps: np.ndarray, index: np.ndarray) -> np.ndarray:
    """The stamp (N,) int64 ns of each frame number ``index`` (N,) from a ``timestamps.txt`` (-1: none)."""
    out = np.full(len(index), -1, dtype=np.int64)
    inside = (index >= 0) & (index < len(stamps))
    out[inside] = stamps[index[inside]]
    return out


def usable_frames(t_ns: np.ndarray, valid: np.ndarray) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """Which frames of a synced drive to use: (rows (K,) in file order, {reason: dropped rows}).

    Frames are in file-number order, which is the order they were taken in; a frame is dropped when it
    has no stamp (``t_ns`` −1), is not ``valid`` (e.g. non-finite values), or its stamp does not follow:
    the fewest frames are dropped so that the stamps of the rest strictly increase, the first of a
    repeated stamp kept ("duplicate": the same stamp as the frame before; else "backwards", also for a
    stamp that jumps ahead). Reasons without rows are left out.
    """
    t_ns = np.asarray(t_ns, np.int64)
    stamped = t_ns >= 0
    rows = np.flatnonzero(stamped & valid)
    order = increasing_rows(t_ns[rows])
    kept = rows[order]
    out_of_order = rows[~order]
    before = rows[np.maximum(np.flatnonzero(~order) - 1, 0)]  # the usable frame before each
    repeat = (before < out_of_order) & (t_ns[before] == t_ns[out_of_order])
    dropped = {
        "without_timestamp": np.flatnonzero(~stamped),
        "nonfinite_packet": np.flatnonzero(stamped & ~valid),
        "duplicate_timestamp": out_of_order[repeat],
        "backwards_timestamp": out_of_order[~repeat],
    }
    return kept, {k: v for k, v in dropped.items() if len(v)}


def _frames(index: np.ndarray, dropped: dict[str, np.ndarray], limit: int = 10) -> str:
    """``dropped`` rows as frame numbers, one clause per reason, e.g. "frames 51 (backwards_timestamp)"."""
    parts = []
    for reason, rows in dropped.items():
        shown = ", ".join(str(int(index[r])) for r in rows[:limit])
        more = f" and {len(rows) - limit} more" if len(rows) > limit else ""
        parts.append(f"{'frame' if len(rows) == 1 else 'frames'} {shown}{more} ({reason.replace('_', ' ')})")
    return "; ".join(parts)


def read_oxts_packet(path: Path) -> np.ndarray:
    """One ``oxts/data/NNNNNNNNNN.txt`` → (30,) float64 (flags kept as floats; some drives write them so)."""
    parts = path.read_text().split()
    if len(parts) != 30:
        raise InputFormatError(f"{path}: expected 30 OXTS fields, found {len(parts)}; the file is truncated or not OXTS")
    try:
        return np.array([float(p) for p in parts])
    except ValueError:
        raise InputFormatError(f"{path}: a field is not a number; the file is not a valid OXTS packet") from None


def read_calib_file(path: Path) -> dict[str, np.ndarray]:
    """KITTI ``key: v1 v2 …`` calibration file → {key: float array}; non-numeric lines (calib_time) skipped."""
    out: dict[str, np.ndarray] = {}
    for line in path.read_text().splitlines():
        if ":" not in line:
            continue
        key, value = line.split(":", 1)
        try:
            out[key.strip()] = np.array([float(v) for v in value.split()])
        except ValueError:
            continue
    return out


def read_velodyne_bin(path: Path) -> np.ndarray:
    """A Velodyne ``.bin`` → (N, 4) float32 x, y, z, reflectance in the Velodyne frame."""
    size = path.stat().st_size
    if size % 16:
        raise InputFormatError(f"{path}: size {size} bytes is not a multiple of 16 (4 float32 per point); the scan is truncated")
    return np.fromfile(path, dtype="<f4").reshape(-1, 4)


class KittiRawDrive:
    """A KITTI raw drive folder as a :class:`~topotraj.toolkit.sources.base.Recording`.

    Args:
        path: the ``<date>_drive_NNNN_sync`` folder (holds ``oxts/``; ``velodyne_points/`` optional).
        use_calib: move points into the IMU frame with ``calib_imu_to_velo.txt`` when it exists (found
            next to the drive or in its date folder). Without it the Velodyne is assumed at the IMU
            position with axes aligned (the reference's behaviour), and the metadata says so.
        sensor_height_m: height of the Velodyne above the ground; z is shifted so the ground is ≈ 0.
        crs: projected CRS for the poses (e.g. "EPSG:32632"); default: the UTM zone of the data.
    """

    def __init__(
        self, path: Path | str, use_calib: bool = True, sensor_height_m: float = DEFAULT_SENSOR_HEIGHT_M, crs: str | None = None
    ):
        self.path = Path(path)
        self.oxts_dir = self.path / "oxts"
        if not (self.oxts_dir / "data").is_dir():
            raise SourceError(
                f"{self.path}: no oxts/data folder; pass a KITTI raw drive folder like 2011_09_30/2011_09_30_drive_0034_sync"
            )
        self.velo_dir = self.path / "velodyne_points"
        self.sensor_height_m = float(sensor_height_m)
        self.crs = crs
        self._calib_path = self._find_calib("calib_imu_to_velo.txt") if use_calib else None
        self.info = SourceInfo(name=self.path.name, kind="kitti-raw")
        self._track: PoseTrack | None = None
        self._velo_files: list[Path] | None = None

    # -- discovery ----------------------------------------------------------------------------
    def _find_calib(self, name: str) -> Path | None:
        for folder in (self.path, self.path.parent):
            if (folder / name).is_file():
                return folder / name
        return None

    @property
    def has_lidar(self) -> bool:
        return (self.velo_dir / "data").is_dir() and any((self.velo_dir / "data").glob("*.bin"))

    # -- poses ----------------------------------------------------------------------------------
    def pose_track(self) -> PoseTrack:
        """All OXTS frames with a timestamp and a fix, in UTM; yaw is the INS heading in grid terms."""
        if self._track is None:
            self._track = self._read_track()
        return self._track

    def _read_track(self) -> PoseTrack:
        files = sorted((self.oxts_dir / "data").glob("*.txt"))
        if not files:
            raise SourceError(f"{self.oxts_dir / 'data'}: no OXTS packets (*.txt); the drive has no poses")
        ts_path = self.oxts_dir / "timestamps.txt"
        if not ts_path.is_file():
            raise SourceError(f"{ts_path}: missing; KITTI raw OXTS needs its timestamps.txt")
        stamps = parse_kitti_timestamps(ts_path)
        index = np.array([int(f.stem) for f in files], dtype=np.int64)
        packets = np.stack([read_oxts_packet(f) for f in files])
        t_ns = frame_stamps(stamps, index)
        sel, dropped = usable_frames(t_ns, np.isfinite(packets[:, [0, 1, 5]]).all(axis=1))
        bad = len(dropped.get("nonfinite_packet", [])) + len(dropped.get("backwards_timestamp", []))
        if bad > MAX_BAD_FRAMES * len(files):
            raise SourceError(
                f"{self.oxts_dir}: {bad} of {len(files)} OXTS frames have a non-finite lat/lon/yaw or a timestamp "
                f"that goes back in time ({_frames(index, dropped)}); more than {MAX_BAD_FRAMES:.0%} are unusable, "
                "so the drive is refused: re-extract it from the KITTI raw archive"
            )
        if len(sel) == 0:
            raise SourceError(f"{ts_path}: no OXTS frame has a timestamp; the drive has no usable poses")
        p = packets[sel]
        lat, lon = p[:, 0], p[:, 1]
        crs = self.crs or utm_crs_for(lat, lon)
        xy = wgs84_to_utm(lat, lon, crs)
        # INS yaw is measured from true east; UTM grid east differs by the meridian convergence.
        gamma = meridian_convergence(lat, lon, crs)
        yaw = p[:, 5] + gamma
        self.info.files.append({"path": str(ts_path.relative_to(self.path)), "sha256": sha256_file(ts_path)})
        self.info.notes.update(
            heading="ins",
            yaw_frame="utm-grid (INS yaw + meridian convergence)",
            meridian_convergence_rad=float(np.mean(gamma)),
            oxts_frames=len(files),
            dropped_without_timestamp=len(dropped.get("without_timestamp", [])),
            dropped_duplicate_timestamp=len(dropped.get("duplicate_timestamp", [])),
            timestamps="local time read as UTC, ns; frames in file order, a frame whose stamp does not follow is dropped",
        )
        if dropped:
            self.info.notes["dropped_oxts_frames"] = _frames(index, dropped)
        return PoseTrack(
            t_ns=t_ns[sel],
            xy=xy,
            yaw_rad=yaw,
            crs=crs,
            heading_source="ins",
            latlon=np.column_stack([lat, lon]),
            alt_m=p[:, 2],
            frame_index=index[sel],
            source=self.path.name,
            meta={"oxts": p},
        )

    # -- LiDAR ------------------------------------------------------------------------------------
    def velodyne_files(self) -> list[Path]:
        if self._velo_files is None:
            d = self.velo_dir / "data"
            self._velo_files = sorted(d.glob("*.bin")) if d.is_dir() else []
        return self._velo_files

    def scan_times_ns(self) -> np.ndarray:
        """Scan stamps: ``velodyne_points/timestamps.txt`` when present, else the OXTS stamp of the same frame."""
        files = self.velodyne_files()
        if not files:
            return np.zeros(0, dtype=np.int64)
        index = np.array([int(f.stem) for f in files], dtype=np.int64)
        ts_path = self.velo_dir / "timestamps.txt"
        if ts_path.is_file():
            stamps = parse_kitti_timestamps(ts_path)
            self.info.notes["scan_time"] = "velodyne_points/timestamps.txt"
        else:
            stamps = parse_kitti_timestamps(self.oxts_dir / "timestamps.txt")
            self.info.notes["scan_time"] = "oxts/timestamps.txt (no velodyne timestamps.txt; frames are synced)"
        return frame_stamps(stamps, index)

    def usable_scans(self) -> np.ndarray:
        """(S,) bool per Velodyne file: False where ``velodyne_points/timestamps.txt`` gives it no stamp,
        or a stamp that does not follow the frames before it (such scans are refused, noted)."""
        files = self.velodyne_files()
        ts_path = self.velo_dir / "timestamps.txt"
        if not files or not ts_path.is_file():
            return np.ones(len(files), bool)
        index = np.array([int(f.stem) for f in files], dtype=np.int64)
        keep, dropped = usable_frames(self.scan_times_ns(), np.ones(len(files), bool))
        if dropped:
            self.info.notes["refused_scans"] = f"{ts_path.relative_to(self.path)}: " + _frames(index, dropped)
        usable = np.zeros(len(files), bool)
        usable[keep] = True
        return usable

    def scan_pose_track(self) -> tuple[PoseTrack, np.ndarray]:
        """(the full pose track, (N,) scan index of each of its frames, -1 where none).

        A ``_sync`` drive's scan i belongs to OXTS frame i (file numbers match), as in the reference.
        Every OXTS frame keeps its pose whether or not it has a scan file, so keyframes follow the pose
        track however many scans are missing; scans without that OXTS frame are left out.
        """
        track = self.pose_track()
        files = self.velodyne_files()
        scan_frame = np.array([int(f.stem) for f in files], dtype=np.int64)
        assert track.frame_index is not None  # PoseTrack fills it in __post_init__
        row = np.searchsorted(track.frame_index, scan_frame)  # frame_index increases (file order)
        row_c = np.minimum(row, max(len(track) - 1, 0))
        paired = (row < len(track)) & (track.frame_index[row_c] == scan_frame)
        usable = paired & self.usable_scans()
        scans = np.full(len(track), -1, dtype=np.int64)
        scans[row[usable]] = np.flatnonzero(usable)
        self.info.notes["scans_without_pose"] = int(np.count_nonzero(~paired))
        self.info.notes["frames_without_scan"] = int(np.count_nonzero(scans < 0))
        self.info.notes["scan_pose"] = (
            "OXTS frame with the scan's file number (synced drive); OXTS frames without a scan keep their pose"
        )
        return track, scans

    def velo_to_ego(self) -> tuple[np.ndarray, np.ndarray]:
        """(R (3,3), t (3,)) mapping Velodyne points to the ego frame: p_ego = R p_velo + t.

        With calibration: p_imu = R_iv^T (p_velo − T_iv), then the IMU's forward-left-up axes become
        ego right-forward-up and z is shifted so the ground (``sensor_height_m`` below the Velodyne)
        is at 0. Without calibration the Velodyne is taken to sit at the ego origin (reference).
        """
        if self._calib_path is not None:
            c = read_calib_file(self._calib_path)
            if "R" not in c or "T" not in c or c["R"].size != 9 or c["T"].size != 3:
                raise InputFormatError(f"{self._calib_path}: needs R (9 numbers) and T (3 numbers)")
            r_iv, t_iv = c["R"].reshape(3, 3), c["T"]
            r_vi = r_iv.T
            rot = VELO_TO_EGO @ r_vi
            t = VELO_TO_EGO @ (-r_vi @ t_iv)
            velo_origin_z = t[2]
            t = t + np.array([0.0, 0.0, self.sensor_height_m - velo_origin_z])
            self.info.notes["extrinsics"] = f"{self._calib_path.name} (IMU frame, ground at z=0)"
        else:
            rot, t = VELO_TO_EGO.copy(), np.array([0.0, 0.0, self.sensor_height_m])
            self.info.notes["extrinsics"] = "default: Velodyne at the ego origin, axes aligned (no calib_imu_to_velo.txt)"
        self.info.notes["sensor_height_m"] = self.sensor_height_m
        return rot, t

    def read_scans(self, indices: np.ndarray) -> Iterator[Scan]:
        files = self.velodyne_files()
        times = self.scan_times_ns()
        rot, t = self.velo_to_ego()
        rot32, t32 = rot.astype(np.float32), t.astype(np.float32)
        for i in np.asarray(indices, dtype=np.int64):
            pts = read_velodyne_bin(files[i])
            out = np.empty_like(pts)
            out[:, :3] = pts[:, :3] @ rot32.T + t32
            out[:, 3] = pts[:, 3]
            yield Scan(t_ns=int(times[i]), points=out, index=int(i))


def looks_like_kitti_drive(path: Path) -> bool:
    return path.is_dir() and (path / "oxts" / "data").is_dir()


# -- writing ------------------------------------------------------------------------------------
def format_kitti_timestamp(t_ns: int) -> str:
    """ns (local time read as UTC) → ``YYYY-MM-DD HH:MM:SS.fffffffff``."""
    s = str(np.datetime64(int(t_ns), "ns"))  # 'YYYY-MM-DDTHH:MM:SS.fffffffff'
    date, _, clock = s.partition("T")
    whole, _, frac = clock.partition(".")
    return f"{date} {whole}.{(frac + '000000000')[:9]}"
