"""``topotraj synth``: one synthetic recording in any of the three formats, plus its clicked map.

The scene is rendered once; the KITTI raw drive is always written (it is also what the MCAP and bag
writers read the scans back from), and the same scans, poses and attitude go into every format, so
ingesting any of them gives the same samples.
"""

from __future__ import annotations

import re
import shutil
import tempfile
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Callable, Literal

import numpy as np

from ..errors import ConfigError, SourceError
from ..sources import open_recording
from ..sources.kitti import KittiRawDrive, read_velodyne_bin
from ..track import PoseTrack
from .lidar import LidarScan
from .osm_writer import write_osm
from .recording import RIGS, world_altitude, write_click_files, write_synthetic_kitti
from .roads import RoadNetwork, curvy_network, grid_network, route_drive, rural_network
from .ros_writers import Attitude, Extrinsics, SensorScan, write_bag, write_mcap
from .world import World, world_from_network, world_from_track

Format = Literal["kitti", "mcap", "bag"]
FORMATS: tuple[Format, ...] = ("kitti", "mcap", "bag")
Progress = Callable[[str, int, int], None]
NAME_RE = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]*")


@dataclass(frozen=True)
class SynthRequest:
    """What to synthesise. ``from_drive``: any recording with poses (e.g. a real KITTI OXTS drive);
    otherwise a generated network (``grid``/``curvy`` in town, ``rural`` tracks) ``length_m`` long."""

    out: Path
    formats: tuple[Format, ...] = ("kitti",)
    env: Literal["urban", "rural"] = "urban"
    from_drive: Path | None = None
    length_m: float = 600.0
    seed: int = 0
    every: int = 1
    keyframes_only: bool = False
    network: Literal["grid", "curvy", "rural"] | None = None
    drive: int | str | None = None  # the KITTI folder's drive part; None: "<name>-<seed>"
    name: str = "synth"

    @property
    def drive_label(self) -> int | str:
        """What the KITTI drive folder is called after (``<date>_drive_<label>_sync``): distinct for every
        name and seed, so several synthetic drives can be ingested into one folder."""
        return self.drive if self.drive is not None else f"{self.name}-{self.seed}"


def network_for(req: SynthRequest) -> RoadNetwork:
    """The generated road network of a request without ``from_drive`` (same seed, same network)."""
    kind = req.network or ("rural" if req.env == "rural" else ("grid" if req.seed % 2 == 0 else "curvy"))
    builders: dict[str, Callable[[int], RoadNetwork]] = {"grid": grid_network, "curvy": curvy_network, "rural": rural_network}
    return builders[kind](req.seed)


def scene(req: SynthRequest) -> tuple[World, PoseTrack]:
    """The world and the drive through it."""
    if req.from_drive is not None:
        track = open_recording(req.from_drive).pose_track()
        if not track.crs.upper().startswith("EPSG:"):
            raise SourceError(f"{req.from_drive}: its poses are not georeferenced ({track.crs}); synth needs a GNSS track")
        return world_from_track(track, req.env, req.seed), track
    net = network_for(req)
    drive = route_drive(net, req.seed, req.length_m)
    return world_from_network(net, drive, req.seed), drive.track


def synthesise(req: SynthRequest, progress: Progress | None = None) -> dict[str, Path]:
    """Render and write the recording; returns {"kitti"|"mcap"|"bag"|"hmi_csv"|"geojson"|"kml"|"osm": path}
    ("osm": the generated network as OSM XML, not written for ``from_drive``)."""
    for f in req.formats:
        if f not in FORMATS:
            raise ValueError(f"unknown format {f!r}; choose from {', '.join(FORMATS)}")
    if not NAME_RE.fullmatch(req.name):
        raise ConfigError(f"synth name {req.name!r}: use letters, digits, '.', '_' or '-' (it names the drive folder and files)")
    world, track = scene(req)
    req.out.mkdir(parents=True, exist_ok=True)
    out: dict[str, Path] = {}
    rings: dict[int, np.ndarray] = {}
    keep_kitti = "kitti" in req.formats
    kitti_base = req.out / "kitti" if keep_kitti else Path(tempfile.mkdtemp(prefix="topotraj-synth-", dir=req.out))

    def keep_ring(i: int, scan: LidarScan) -> None:
        rings[i] = scan.ring.astype(np.uint16)

    def tick(done: int, total: int) -> None:
        if progress is not None:
            progress("render", done, total)

    try:
        drive_dir = write_synthetic_kitti(
            kitti_base,
            world,
            track,
            every=req.every,
            keyframes_only=req.keyframes_only,
            drive=req.drive_label,
            progress=tick,
            on_scan=keep_ring if set(req.formats) - {"kitti"} else None,
        )
        if keep_kitti:
            out["kitti"] = drive_dir
        ros_formats = [f for f in req.formats if f != "kitti"]
        if ros_formats:
            rig = RIGS[world.profile]
            states = world.vehicle_states(track)
            full = replace(track, alt_m=world_altitude(track, states))
            attitude = Attitude(states.roll_rad, states.pitch_rad)
            frames = np.array(sorted(rings), dtype=np.int64)
            bins = KittiRawDrive(drive_dir).velodyne_files()

            def scans():
                for k, (i, path) in enumerate(zip(frames, bins)):
                    yield SensorScan(int(full.t_ns[i]), read_velodyne_bin(path), rings[int(i)])
                    if progress is not None:
                        progress("write", k + 1, len(frames))

            # distinct stems, so the stores of both land side by side when ingested together
            writers = {"mcap": (write_mcap, "_ros2.mcap"), "bag": (write_bag, "_ros1.bag")}
            for f in ros_formats:
                writer, suffix = writers[f]
                out[f] = writer(
                    req.out / f"{req.name}{suffix}", full, scans(), Extrinsics(translation_m=rig.lidar_in_imu_m), attitude
                )
    finally:
        if not keep_kitti:
            shutil.rmtree(kitti_base, ignore_errors=True)
    out.update(write_click_files(req.out / "clicks", world, req.name, seed=req.seed))
    if req.from_drive is None:  # the network's ways as an OSM extract, for build-map --osm ... --along
        out["osm"] = write_osm(network_for(req), req.out / "clicks" / f"{req.name}.osm")
    return out
