"""Write synthetic drives as KITTI raw folders that pykitti and :mod:`topotraj.toolkit.sources.kitti` read.

Layout (as KITTI's ``*_sync`` drives)::

    <base>/<date>/calib_cam_to_cam.txt, calib_imu_to_velo.txt, calib_velo_to_cam.txt
    <base>/<date>/<date>_drive_<NNNN>_sync/oxts/{data/NNNNNNNNNN.txt, timestamps.txt, dataformat.txt}
    <base>/<date>/<date>_drive_<NNNN>_sync/velodyne_points/{data/NNNNNNNNNN.bin, timestamps*.txt}

OXTS packets are physically consistent with the pose track and the body state: lat/lon of the IMU path,
altitude from the world's ground, roll/pitch of the body, yaw measured from *true* east (the track's UTM-grid
yaw minus the meridian convergence — what a real INS reports, and what the KITTI reader adds back),
velocities and accelerations by central differences, accelerations as specific force (gravity included,
like a real IMU: az ≈ 9.81 at rest), angular rates from the Euler-angle derivatives.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..geo import meridian_convergence, utm_to_wgs84
from ..sources.kitti import OXTS_FIELDS, format_kitti_timestamp
from ..track import PoseTrack

GRAVITY = 9.81

_FIELD_HELP = {
    "lat": "latitude of the oxts-unit (deg)",
    "lon": "longitude of the oxts-unit (deg)",
    "alt": "altitude of the oxts-unit (m)",
    "roll": "roll angle (rad), 0 = level, positive = left side up, range: -pi .. +pi",
    "pitch": "pitch angle (rad), 0 = level, positive = front down, range: -pi/2 .. +pi/2",
    "yaw": "heading (rad), 0 = east, positive = counter clockwise, range: -pi .. +pi",
    "vn": "velocity towards north (m/s)",
    "ve": "velocity towards east (m/s)",
    "vf": "forward velocity, parallel to earth-surface (m/s)",
    "vl": "leftward velocity, parallel to earth-surface (m/s)",
    "vu": "upward velocity, perpendicular to earth-surface (m/s)",
    "ax": "acceleration in x, i.e. in direction of vehicle front (m/s^2)",
    "ay": "acceleration in y, i.e. in direction of vehicle left (m/s^2)",
    "az": "acceleration in z, i.e. in direction of vehicle top (m/s^2)",
    "af": "forward acceleration (m/s^2)",
    "al": "leftward acceleration (m/s^2)",
    "au": "upward acceleration (m/s^2)",
    "wx": "angular rate around x (rad/s)",
    "wy": "angular rate around y (rad/s)",
    "wz": "angular rate around z (rad/s)",
    "wf": "angular rate around forward axis (rad/s)",
    "wl": "angular rate around leftward axis (rad/s)",
    "wu": "angular rate around upward axis (rad/s)",
    "pos_accuracy": "position accuracy (north/east in m)",
    "vel_accuracy": "velocity accuracy (north/east in m/s)",
    "navstat": "navigation status",
    "numsats": "number of satellites tracked by primary GPS receiver",
    "posmode": "position mode of primary GPS receiver",
    "velmode": "velocity mode of primary GPS receiver",
    "orimode": "orientation mode of primary GPS receiver",
}


@dataclass(frozen=True)
class KittiCalibration:
    """The rig written to the three calib files.

    Attributes:
        lidar_in_imu_m: Velodyne origin in the IMU frame (x forward, y left, z up); axes aligned.
        cam0_in_velo_m: camera 0 origin in the Velodyne frame.
        focal_px, image_size: rectified pinhole cameras 0–3 (KITTI: ≈ 721 px, 1242 × 375).
        baselines_m: x offsets of cameras 0–3 from camera 0 in the rectified frame (to the right positive).
        calib_time: the ``calib_time:`` string.
    """

    lidar_in_imu_m: tuple[float, float, float] = (0.81, -0.32, 0.80)
    cam0_in_velo_m: tuple[float, float, float] = (0.27, 0.0, -0.08)
    focal_px: float = 720.0
    image_size: tuple[int, int] = (1242, 375)
    baselines_m: tuple[float, float, float, float] = (0.0, 0.54, -0.06, 0.48)
    calib_time: str = "01-Jan-2020 00:00:00"


def _fmt(values) -> str:
    return " ".join(f"{float(v):.6e}" for v in np.ravel(values))


def write_calibration(date_dir: Path, calib: KittiCalibration = KittiCalibration()) -> None:
    """Write ``calib_imu_to_velo.txt``, ``calib_velo_to_cam.txt`` and ``calib_cam_to_cam.txt`` into ``date_dir``.

    calib_imu_to_velo: p_velo = R p_imu + T with R = I, T = −lidar_in_imu. calib_velo_to_cam: the axis swap
    to camera coordinates (x right, y down, z forward) and the camera's offset. cam_to_cam: ideal rectified
    cameras with KITTI's stereo layout, so pykitti's derived baselines come out as ``baselines_m``.
    """
    date_dir.mkdir(parents=True, exist_ok=True)
    t_iv = -np.asarray(calib.lidar_in_imu_m, np.float64)
    (date_dir / "calib_imu_to_velo.txt").write_text(f"calib_time: {calib.calib_time}\nR: {_fmt(np.eye(3))}\nT: {_fmt(t_iv)}\n")
    r_cv = np.array([[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]])  # velo (fwd, left, up) → cam (right, down, fwd)
    t_cv = -r_cv @ np.asarray(calib.cam0_in_velo_m, np.float64)
    (date_dir / "calib_velo_to_cam.txt").write_text(
        f"calib_time: {calib.calib_time}\nR: {_fmt(r_cv)}\nT: {_fmt(t_cv)}\n"
        f"delta_f: {_fmt([0.0, 0.0])}\ndelta_c: {_fmt([0.0, 0.0])}\n"
    )
    w, h = calib.image_size
    f = calib.focal_px
    k = np.array([[f, 0.0, w / 2], [0.0, f, h / 2], [0.0, 0.0, 1.0]])
    lines = [f"calib_time: {calib.calib_time}", f"corner_dist: {_fmt([0.0995])}"]
    for i, b in enumerate(calib.baselines_m):
        p = np.hstack([k, np.array([[-f * b], [0.0], [0.0]])])
        lines += [
            f"S_0{i}: {_fmt([1392.0, 512.0])}",
            f"K_0{i}: {_fmt([[f, 0, 696.0], [0, f, 256.0], [0, 0, 1]])}",
            f"D_0{i}: {_fmt(np.zeros(5))}",
            f"R_0{i}: {_fmt(np.eye(3))}",
            f"T_0{i}: {_fmt([-b, 0.0, 0.0])}",
            f"S_rect_0{i}: {_fmt([float(w), float(h)])}",
            f"R_rect_0{i}: {_fmt(np.eye(3))}",
            f"P_rect_0{i}: {_fmt(p)}",
        ]
    (date_dir / "calib_cam_to_cam.txt").write_text("\n".join(lines) + "\n")


def _grad(v: np.ndarray, t: np.ndarray) -> np.ndarray:
    if len(t) < 2:
        return np.zeros_like(v)
    return np.gradient(v, t, axis=0)


def oxts_packets(track: PoseTrack, alt_m: np.ndarray, roll_rad: np.ndarray, pitch_rad: np.ndarray) -> np.ndarray:
    """(N, 30) OXTS packets for a pose track with per-pose altitude (m), roll and pitch (rad, OXTS signs).

    Yaw is written from true east: yaw_true = yaw_grid − γ (γ = meridian convergence). Accelerations are
    specific force (gravity included) in the body frame (ax, ay, az) and in the level heading frame
    (af, al, au); angular rates in the body frame (wx, wy, wz) and the heading frame (wf, wl, wu).
    """
    n = len(track)
    latlon = track.latlon if track.latlon is not None else utm_to_wgs84(track.xy, track.crs)
    t = (track.t_ns - track.t_ns[0]) * 1e-9
    gamma = meridian_convergence(latlon[:, 0], latlon[:, 1], track.crs)
    yaw_grid = np.unwrap(track.yaw_rad)
    yaw = yaw_grid - gamma
    # grid velocity → true east/north
    v_grid = _grad(track.xy, t)
    cg, sg = np.cos(-gamma), np.sin(-gamma)
    ve = cg * v_grid[:, 0] - sg * v_grid[:, 1]
    vn = sg * v_grid[:, 0] + cg * v_grid[:, 1]
    vu = _grad(np.asarray(alt_m, np.float64), t)
    cy, sy = np.cos(yaw), np.sin(yaw)
    vf = ve * cy + vn * sy
    vl = -ve * sy + vn * cy
    # specific force in ENU, then into the heading frame (f, l, u) and the body frame (x, y, z)
    a_enu = np.column_stack([_grad(ve, t), _grad(vn, t), _grad(vu, t) + GRAVITY])
    af = a_enu[:, 0] * cy + a_enu[:, 1] * sy
    al = -a_enu[:, 0] * sy + a_enu[:, 1] * cy
    au = a_enu[:, 2]
    cp, sp = np.cos(pitch_rad), np.sin(pitch_rad)
    cr, sr = np.cos(roll_rad), np.sin(roll_rad)
    # body = Rx(roll)^T Ry(pitch)^T · heading frame
    x1 = cp * af - sp * au
    z1 = sp * af + cp * au
    ax = x1
    ay = cr * al + sr * z1
    az = -sr * al + cr * z1
    # Euler (ZYX) rates → body rates, then into the heading frame
    droll, dpitch, dyaw = _grad(np.unwrap(roll_rad), t), _grad(np.unwrap(pitch_rad), t), _grad(yaw, t)
    wx = droll - dyaw * sp
    wy = dpitch * cr + dyaw * cp * sr
    wz = -dpitch * sr + dyaw * cp * cr
    # heading frame = Ry(pitch) Rx(roll) · body
    wy1 = cr * wy - sr * wz
    wz1 = sr * wy + cr * wz
    wf = cp * wx + sp * wz1
    wl = wy1
    wu = -sp * wx + cp * wz1
    out = np.zeros((n, 30))
    out[:, 0:2] = latlon
    out[:, 2] = alt_m
    out[:, 3] = roll_rad
    out[:, 4] = pitch_rad
    out[:, 5] = np.angle(np.exp(1j * yaw))
    out[:, 6:11] = np.column_stack([vn, ve, vf, vl, vu])
    out[:, 11:17] = np.column_stack([ax, ay, az, af, al, au])
    out[:, 17:23] = np.column_stack([wx, wy, wz, wf, wl, wu])
    out[:, 23:30] = [0.02, 0.02, 4, 10, 5, 5, 6]  # RTK-fixed, like KITTI's good stretches
    return out


def _packet_line(p: np.ndarray) -> str:
    """One OXTS line like KITTI 2011_09_26: 25 numbers in %.14g, then the five integer flags."""
    return " ".join([f"{v:.14g}" for v in p[:25]] + [str(round(v)) for v in p[25:]]) + "\n"


def drive_folder(base_dir: Path | str, track: PoseTrack, drive: int | str) -> tuple[Path, str]:
    """(``<base>/<date>/<date>_drive_<drive>_sync``, date) for a track; the date is its first local timestamp's.
    ``drive``: a number (written NNNN, as KITTI's) or a name (``synth`` writes ``<name>-<seed>``; pykitti opens
    either: ``pykitti.raw(base, date, drive)``)."""
    date = format_kitti_timestamp(int(track.t_ns[0]))[:10].replace("-", "_")
    label = f"{drive:04d}" if isinstance(drive, int) else drive
    return Path(base_dir) / date / f"{date}_drive_{label}_sync", date


def write_kitti_drive(
    base_dir: Path | str,
    track: PoseTrack,
    scans: Iterable[tuple[int, np.ndarray]] = (),
    *,
    alt_m: np.ndarray | None = None,
    roll_rad: np.ndarray | None = None,
    pitch_rad: np.ndarray | None = None,
    drive: int | str = 1,
    calib: KittiCalibration = KittiCalibration(),
    scan_period_s: float = 0.1,
) -> Path:
    """Write a KITTI raw drive; returns the ``*_sync`` folder.

    Args:
        base_dir: the KITTI root (``pykitti.raw(base_dir, date, f"{drive:04d}")`` opens the result).
        track: the IMU's pose track (one OXTS packet per pose).
        scans: (frame index, (N, 4) float32 Velodyne-frame points) pairs; frames may be a subset (every k-th,
            keyframes), files keep their frame numbers. Points are written as little-endian float32.
        alt_m / roll_rad / pitch_rad: per pose, e.g. from :meth:`World.vehicle_states`; default: the track's
            altitude (0 if unknown) and a level body.
        drive: the drive number (or name) in the folder name.
        calib: rig written to the calib files (the LiDAR pose must match the one the scans were rendered with).
        scan_period_s: sweep duration; ``timestamps_start/end`` are the stamp ∓ half of it.
    """
    n = len(track)
    folder, _ = drive_folder(base_dir, track, drive)
    write_calibration(folder.parent, calib)
    if alt_m is None:
        alt_m = track.alt_m if track.alt_m is not None and np.all(np.isfinite(track.alt_m)) else np.zeros(n)
    roll_rad = np.zeros(n) if roll_rad is None else np.asarray(roll_rad, np.float64)
    pitch_rad = np.zeros(n) if pitch_rad is None else np.asarray(pitch_rad, np.float64)
    packets = oxts_packets(track, np.asarray(alt_m, np.float64), roll_rad, pitch_rad)
    oxts = folder / "oxts"
    (oxts / "data").mkdir(parents=True, exist_ok=True)
    for i, p in enumerate(packets):
        (oxts / "data" / f"{i:010d}.txt").write_text(_packet_line(p))
    stamps = [format_kitti_timestamp(int(t)) for t in track.t_ns]
    (oxts / "timestamps.txt").write_text("".join(s + "\n" for s in stamps))
    (oxts / "dataformat.txt").write_text("".join(f"{f}: {_FIELD_HELP[f]}\n" for f in OXTS_FIELDS))
    velo = folder / "velodyne_points"
    (velo / "data").mkdir(parents=True, exist_ok=True)
    half_ns = round(scan_period_s * 0.5e9)
    (velo / "timestamps.txt").write_text("".join(s + "\n" for s in stamps))
    (velo / "timestamps_start.txt").write_text("".join(format_kitti_timestamp(int(t) - half_ns) + "\n" for t in track.t_ns))
    (velo / "timestamps_end.txt").write_text("".join(format_kitti_timestamp(int(t) + half_ns) + "\n" for t in track.t_ns))
    for i, pts in scans:
        if not 0 <= i < n:
            raise ValueError(f"scan frame {i} is outside the track's {n} poses")
        np.ascontiguousarray(pts, dtype="<f4").reshape(-1, 4).tofile(velo / "data" / f"{i:010d}.bin")
    return folder
