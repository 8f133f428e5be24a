"""Whole synthetic recordings: render a drive through a world and write it, plus the clicked map.

world = world_from_track(track, "urban", seed=0)          # or world_from_network(net, drive, seed)
folder = write_synthetic_kitti(out, world, track, every=1)  # KITTI raw drive with LiDAR
paths = write_click_files(out / "clicks", world, "drive")  # *_hmi.csv, .geojson, .kml
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np

from ..labels.keyframes import select_keyframes
from ..track import PoseTrack
from .clicker import clicks_for_world, write_geojson, write_hmi_csv, write_kml
from .kitti_writer import KittiCalibration, write_kitti_drive
from .lidar import KITTI_RIG, RURAL_RIG, LidarScan, LidarSimulator, SensorRig
from .world import World

RIGS = {"urban": KITTI_RIG, "rural": RURAL_RIG}
"""The sensor each world profile is recorded with: KITTI-like HDL-64E in town, Pandar64 on farm tracks."""


def select_frames(track: PoseTrack, every: int = 1, keyframes_only: bool = False) -> np.ndarray:
    """Frame indices to synthesise: every ``every``-th pose, or only the ≥ 2 m keyframes (SPEC §3)."""
    if every < 1:
        raise ValueError(f"every must be ≥ 1 (got {every})")
    if keyframes_only:
        return select_keyframes(track.xy)[::every]
    return np.arange(0, len(track), every)


def world_altitude(track: PoseTrack, states) -> np.ndarray:
    """(N,) altitude in metres: the track's first altitude (115 m, Karlsruhe, if unknown) plus the world's relief."""
    alt0 = float(track.alt_m[0]) if track.alt_m is not None and np.isfinite(track.alt_m[0]) else 115.0
    return alt0 + (states.z_m - states.z_m[0])


def write_synthetic_kitti(
    base_dir: Path | str,
    world: World,
    track: PoseTrack,
    rig: SensorRig | None = None,
    every: int = 1,
    keyframes_only: bool = False,
    drive: int | str = 1,
    progress: Callable[[int, int], None] | None = None,
    on_scan: Callable[[int, LidarScan], None] | None = None,
) -> Path:
    """Render ``track`` through ``world`` and write a KITTI raw drive under ``base_dir``; returns its folder.

    Every pose gets an OXTS packet (altitude, roll and pitch from the world); only the selected frames get a
    Velodyne scan (see :func:`select_frames`). ``progress(done, total)`` is called after each scan and
    ``on_scan(frame, scan)`` sees each rendered scan (e.g. to keep its ring numbers for other writers).
    """
    rig = rig or RIGS[world.profile]
    states = world.vehicle_states(track)
    sim = LidarSimulator(world, rig)
    frames = select_frames(track, every, keyframes_only)
    alt = world_altitude(track, states)

    def scans():
        for k, (i, scan) in enumerate(sim.render_track(track, frames, states=states)):
            if on_scan is not None:
                on_scan(i, scan)
            if progress is not None:
                progress(k + 1, len(frames))
            yield i, scan.points

    calib = KittiCalibration(lidar_in_imu_m=rig.lidar_in_imu_m)
    return write_kitti_drive(
        base_dir, track, scans(), alt_m=alt, roll_rad=states.roll_rad, pitch_rad=states.pitch_rad, drive=drive, calib=calib
    )


def write_click_files(out_dir: Path | str, world: World, stem: str, seed: int | None = None) -> dict[str, Path]:
    """The clicked route of ``world``'s drive as ``<stem>_hmi.csv``, ``<stem>.geojson`` and ``<stem>.kml``."""
    out_dir = Path(out_dir)
    clicks = clicks_for_world(world, seed)
    return {
        "hmi_csv": write_hmi_csv(out_dir / f"{stem}_hmi.csv", clicks),
        "geojson": write_geojson(out_dir / f"{stem}.geojson", clicks, stem),
        "kml": write_kml(out_dir / f"{stem}.kml", clicks, stem),
    }
