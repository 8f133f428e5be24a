"""A plain-geometry drive and its clicked map, for the tests (e.g. ``tests/conftest.py``) and benchmarks.

No world and no LiDAR: a smooth road of straights and curves in UTM zone 32N near Karlsruhe, driven
at a varying speed with 10 Hz poses (including a stop), written as a KITTI raw OXTS drive, plus the
sparse, noisy clicks a person would place along it (reference ``*_hmi.csv`` layout).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..geo import arc_length, densify, interpolate_at, track_heading, utm_to_wgs84
from ..track import PoseTrack, ins_track
from .kitti_writer import write_kitti_drive

CRS = "EPSG:32632"
ORIGIN = np.array([456_000.0, 5_427_000.0])  # near KITTI's Karlsruhe, zone 32N
START_NS = int(np.datetime64("2011-09-30T12:00:00", "ns").astype(np.int64))


def road_centreline(rng: np.random.Generator, length_m: float) -> np.ndarray:
    """(M, 2) UTM polyline ~``length_m`` long: straights joined by 45–100° curves of 20–60 m radius."""
    pts = [ORIGIN.copy()]
    heading = rng.uniform(-np.pi, np.pi)
    total = 0.0
    while total < length_m:
        straight = rng.uniform(60, 180)
        for _ in np.arange(1.0, straight, 1.0):
            pts.append(pts[-1] + [np.cos(heading), np.sin(heading)])
        total += straight
        turn = np.deg2rad(rng.uniform(45, 100)) * rng.choice([-1, 1])
        radius = rng.uniform(20, 60)
        steps = max(2, int(abs(turn) * radius))
        for _ in range(steps):
            heading += turn / steps
            pts.append(pts[-1] + abs(turn) * radius / steps * np.array([np.cos(heading), np.sin(heading)]))
        total += abs(turn) * radius
    return np.asarray(pts)


def drive_along(centre: np.ndarray, rng: np.random.Generator, lane_offset_m: float = 1.8) -> PoseTrack:
    """10 Hz poses in the right-hand lane of ``centre``: 6–14 m/s with one 3 s stop midway."""
    s_total = arc_length(centre)[-1]
    t, s, speed, stop_at, stopped = [0.0], [0.0], 8.0, 0.5 * s_total, 0.0
    while s[-1] < s_total - 1.0:
        if stopped == 0.0 and s[-1] >= stop_at:
            for _ in range(30):  # standing still: KITTI-like jitter-free stop
                t.append(t[-1] + 0.1)
                s.append(s[-1])
            stopped = 1.0
        speed = float(np.clip(speed + rng.normal(0, 0.3), 6.0, 14.0))
        t.append(t[-1] + 0.1)
        s.append(min(s[-1] + speed * 0.1, s_total))
    s_a = np.asarray(s)
    on_centre = interpolate_at(centre, s_a)
    tangent = interpolate_at(centre, np.minimum(s_a + 0.5, s_total)) - interpolate_at(centre, np.maximum(s_a - 0.5, 0))
    tangent /= np.maximum(np.hypot(*tangent.T), 1e-9)[:, None]
    right = np.column_stack([tangent[:, 1], -tangent[:, 0]])
    xy = on_centre + lane_offset_m * right
    yaw = np.arctan2(tangent[:, 1], tangent[:, 0])
    return ins_track(np.asarray(t), xy, yaw, CRS, START_NS, 115.0, "plain-drive")


def clicks_along(centre: np.ndarray, rng: np.random.Generator, noise_m: float = 1.0) -> np.ndarray:
    """Sparse clicks (C, 2, UTM) a person would place: every 50–150 m on straights, every 10–20 m
    through curves, each off by Gaussian noise of ``noise_m`` per axis."""
    s_all = arc_length(centre)
    s_total = s_all[-1]
    heading = np.unwrap(track_heading(centre))
    curving = np.abs(np.gradient(heading)) > 0.005
    marks = [0.0]
    while marks[-1] < s_total:
        i = int(np.searchsorted(s_all, marks[-1]))
        step = rng.uniform(10, 20) if curving[min(i, len(curving) - 1)] else rng.uniform(50, 150)
        # stop a straight's click at the start of the next curve, as a person would
        ahead = np.flatnonzero(curving[i:] & (s_all[i:] > marks[-1] + 5))
        if not curving[min(i, len(curving) - 1)] and len(ahead):
            step = min(step, s_all[i + ahead[0]] - marks[-1])
        marks.append(min(marks[-1] + step, s_total))
    pts = interpolate_at(centre, np.asarray(marks))
    return pts + rng.normal(0, noise_m, size=pts.shape)


def write_plain_drive(out_dir: Path | str, seed: int = 0, length_m: float = 900.0, drive: int = 9000) -> tuple[Path, Path]:
    """Write a KITTI raw OXTS drive ``2011_09_30_drive_<drive>_sync`` and its click file; returns
    (drive folder, clicks CSV)."""
    rng = np.random.default_rng(seed)
    out_dir = Path(out_dir)
    centre = road_centreline(rng, length_m)
    track = drive_along(centre, rng)
    folder = write_kitti_drive(out_dir, track, drive=drive)
    clicks = densify(clicks_along(centre, rng), 2.0)
    latlon = utm_to_wgs84(clicks, CRS)
    csv_path = out_dir / "plain_drive_hmi.csv"
    csv_path.write_text("".join(f"0.0,{lat:.10f},{lon:.10f},0.0,0.0\n" for lat, lon in latlon))
    return folder, csv_path


CAMERA_TOPIC = "/camera/image_raw"


def write_plain_recording(
    path: Path | str,
    seed: int = 0,
    length_m: float = 300.0,
    points: int = 2000,
    camera_bytes: int = 0,
    chunk_size: int = 1024 * 1024,
    frames: int | None = None,
) -> tuple[Path, Path]:
    """The plain drive as a ROS 2 MCAP, or a ROS1 bag where ``path`` ends in ``.bag`` (kitti2bag topics,
    :mod:`.ros_writers`' layouts): 10 Hz
    NavSatFix + Imu and a PointCloud2 of ``points`` uniform random points per pose, optionally a 10 Hz
    ``sensor_msgs/Image`` of ``camera_bytes`` random bytes (a topic ingest does not read; MCAP only), in zstd chunks of
    about ``chunk_size`` bytes; ``frames``: only the first this many poses (a short file for the tests).
    Returns (MCAP, clicks CSV beside it)."""
    from .ros_writers import TS2, Extrinsics, SensorScan, _Messages, recording_messages, write_bag, write_ros2_mcap

    rng = np.random.default_rng(seed)
    path = Path(path)
    centre = road_centreline(rng, length_m)
    track = drive_along(centre, rng)
    if frames is not None:
        track = track.subset(np.arange(min(frames, len(track))))
    lo, hi = [-40, -40, -3.5, 0], [40, 40, 2, 1]
    scans = (SensorScan(int(t) + 5_000_000, rng.uniform(lo, hi, (points, 4)).astype(np.float32)) for t in track.t_ns)
    msgs = _Messages(TS2, ros1=False)
    bag = path.suffix == ".bag"
    if bag and camera_bytes:
        raise ValueError("camera_bytes: the camera topic is written to MCAP files only")

    def with_camera():
        for topic, t_ns, msg in recording_messages(msgs, track, scans, Extrinsics()):
            yield topic, t_ns, msg
            if camera_bytes and topic.endswith("gps/fix"):
                side = int(np.sqrt(camera_bytes / 3))
                image = TS2.types["sensor_msgs/msg/Image"](
                    header=msgs.header(t_ns, "camera"),
                    height=side,
                    width=side,
                    encoding="rgb8",
                    is_bigendian=0,
                    step=3 * side,
                    data=rng.integers(0, 256, 3 * side * side, dtype=np.uint8),
                )
                yield CAMERA_TOPIC, t_ns, image

    if bag:
        write_bag(path, track, scans)
    else:
        write_ros2_mcap(path, with_camera(), chunk_size=chunk_size)
    clicks = densify(clicks_along(centre, rng), 2.0)
    csv_path = path.with_name(f"{path.stem}_hmi.csv")
    latlon = utm_to_wgs84(clicks, CRS)
    csv_path.write_text("".join(f"0.0,{lat:.10f},{lon:.10f},0.0,0.0\n" for lat, lon in latlon))
    return path, csv_path
