"""Synthetic recordings: worlds, a virtual spinning LiDAR, a KITTI raw writer and a route clicker.

    from topotraj.toolkit import synth
    net = synth.grid_network(seed=0)                       # or curvy_network / rural_network
    drive = synth.route_drive(net, seed=0, length_m=1500)  # PoseTrack at 10 Hz + the road centre
    world = synth.world_from_network(net, drive, seed=0)   # or synth.world_from_track(any_pose_track)
    synth.write_synthetic_kitti("out/kitti", world, drive.track, every=1)
    synth.write_click_files("out/clicks", world, "drive")
    scan = synth.LidarSimulator(world).render(origin, rotation)   # one scan, sensor frame

See docs/synthetic.md for what the world and the sensor contain and leave out.
"""

from .beams import HDL64E, PANDAR64, BeamTable
from .clicker import (
    Clicks,
    click_route,
    clicks_for_world,
    write_geojson,
    write_hmi_csv,
    write_kml,
)
from .kitti_writer import (
    KittiCalibration,
    oxts_packets,
    write_calibration,
    write_kitti_drive,
)
from .lidar import (
    KITTI_RIG,
    RURAL_RIG,
    LidarScan,
    LidarSimulator,
    SensorModel,
    SensorRig,
    lidar_poses,
)
from .materials import Mat
from .preview import bev_image, bev_statistics, range_profile
from .recording import RIGS, select_frames, write_click_files, write_synthetic_kitti
from .roads import (
    Drive,
    Road,
    RoadNetwork,
    RoadStyle,
    curvy_network,
    grid_network,
    route_drive,
    rural_network,
)
from .world import VehicleStates, World, world_from_network, world_from_track

__all__ = [
    "HDL64E",
    "KITTI_RIG",
    "PANDAR64",
    "RIGS",
    "RURAL_RIG",
    "BeamTable",
    "Clicks",
    "Drive",
    "KittiCalibration",
    "LidarScan",
    "LidarSimulator",
    "Mat",
    "Road",
    "RoadNetwork",
    "RoadStyle",
    "SensorModel",
    "SensorRig",
    "VehicleStates",
    "World",
    "bev_image",
    "bev_statistics",
    "click_route",
    "clicks_for_world",
    "curvy_network",
    "grid_network",
    "lidar_poses",
    "oxts_packets",
    "range_profile",
    "route_drive",
    "rural_network",
    "select_frames",
    "world_from_network",
    "world_from_track",
    "write_calibration",
    "write_click_files",
    "write_geojson",
    "write_hmi_csv",
    "write_kitti_drive",
    "write_kml",
    "write_synthetic_kitti",
]
