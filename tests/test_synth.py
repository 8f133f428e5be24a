"""Synthetic recordings: the world, the virtual LiDAR, the KITTI raw writer and the clicker.

What a user would check: the same seed writes the same bytes; the rings on flat ground sit where the beam
table says; nothing is seen behind a wall; things ahead / to the left land at +x / +y like a real Velodyne;
pykitti reads the written drive back with the poses we put in; the clicked map is sparse and on the road.
"""

from __future__ import annotations

import hashlib
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from conftest import shared_path

from topotraj.toolkit import synth
from topotraj.toolkit.geo import arc_length, meridian_convergence
from topotraj.toolkit.synth.lidar import SensorModel, SensorRig, _rot_zyx
from topotraj.toolkit.synth.world import Boxes, Cylinders, Mat, empty_world


# -- fixtures ------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def urban():
    """A short drive through a generated city grid and its world (built once for the module)."""
    net = synth.grid_network(seed=4, size_m=(500.0, 500.0))
    drive = synth.route_drive(net, seed=4, length_m=160.0)
    world = synth.world_from_network(net, drive, seed=4, extent_m=90.0)
    return net, drive, world


def _digest(folder: Path) -> dict[str, str]:
    return {
        str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(folder.rglob("*"))
        if p.is_file() and (p.suffix == ".bin" or "oxts" in p.parts)
    }


def _quiet_rig(rig: SensorRig) -> SensorRig:
    """The same sensor without range noise/quantisation and without the vehicle body in the way."""
    beams = replace(rig.beams, range_noise_m=0.0, range_resolution_m=1e-5)
    return replace(rig, beams=beams, ego_mask=())


LEVEL = np.eye(3)


# -- determinism ----------------------------------------------------------------------------------
def test_same_seed_writes_the_same_bytes(tmp_path, urban):
    _, drive, _ = urban
    track = drive.track.subset(np.arange(0, 60))
    digests = []
    for run in ("a", "b"):
        net = synth.grid_network(seed=4, size_m=(500.0, 500.0))
        world = synth.world_from_network(net, synth.route_drive(net, seed=4, length_m=160.0), seed=4, extent_m=90.0)
        folder = synth.write_synthetic_kitti(tmp_path / run, world, track, every=20)
        digests.append(_digest(folder))
    assert len([k for k in digests[0] if k.endswith(".bin")]) == 3
    assert digests[0] == digests[1]
    # and a different seed gives a different world
    net = synth.grid_network(seed=5, size_m=(500.0, 500.0))
    other = synth.world_from_network(net, synth.route_drive(net, seed=5, length_m=160.0), seed=5, extent_m=90.0)
    assert len(other.boxes) != len(urban[2].boxes) or not np.allclose(other.boxes.centre[:3], urban[2].boxes.centre[:3])


def test_every_kth_frame_matches_the_full_render(urban):
    _, drive, world = urban
    track = drive.track.subset(np.arange(0, 12))
    sim = synth.LidarSimulator(world)
    full = {i: s.points for i, s in sim.render_track(track, np.arange(0, 12, 2))}
    part = {i: s.points for i, s in synth.LidarSimulator(world).render_track(track, np.array([4, 10]))}
    for i in (4, 10):
        np.testing.assert_array_equal(full[i], part[i])


# -- sensor geometry ------------------------------------------------------------------------------
@pytest.mark.parametrize("rig", [synth.KITTI_RIG, synth.RURAL_RIG], ids=["hdl64e", "pandar64"])
def test_ground_rings_on_a_flat_plane_match_the_beam_table(rig):
    rig = _quiet_rig(rig)
    h = rig.lidar_height_m
    sim = synth.LidarSimulator(empty_world(), rig, SensorModel(random_loss=0.0, signal_ref=1e-9))
    scan = sim.render(np.array([0.0, 0.0, h]), LEVEL, seed=1)
    r = np.hypot(scan.points[:, 0], scan.points[:, 1])
    el, _ = rig.beams.sorted_angles_rad()
    lift = rig.beams.sorted_vertical_offsets()  # HDL-64E: the upper block's lasers sit 0.21 m higher
    np.testing.assert_allclose(scan.points[:, 2], -h, atol=1e-3)  # every point on the plane z = −h
    checked = 0
    for b, e in enumerate(el):
        reach = (h + lift[b]) / np.tan(-e) if e < 0 else np.inf
        if reach > sim.ground_range_m:
            assert not np.any(scan.ring == b), f"beam {b} at {np.degrees(e):.2f}° cannot reach the ground"
            continue
        if reach > 80.0:
            continue
        ring = r[scan.ring == b]
        assert len(ring) > 0.9 * rig.beams.n_azimuth
        np.testing.assert_allclose(np.median(ring), reach, rtol=1e-4)
        checked += 1
    assert checked >= 35  # HDL-64E: 48 beams reach the ground within 80 m, Pandar64: 38


def test_nothing_is_seen_behind_a_wall():
    world = empty_world()
    # a wall 10 m ahead: 0.3 m thick, 12 m wide, 4 m tall
    world.boxes = Boxes(
        np.array([[10.15, 0.0, 2.0]]),
        np.array([[0.15, 6.0, 2.0]]),
        np.zeros(1),
        np.array([Mat.WALL], np.uint8),
        np.zeros(1, np.float32),
        np.zeros(1, bool),
    )
    rig = _quiet_rig(synth.KITTI_RIG)
    scan = synth.LidarSimulator(world, rig, SensorModel(random_loss=0.0, signal_ref=1e-9)).render(
        np.array([0.0, 0.0, 1.73]), LEVEL, seed=2
    )
    p = scan.points
    az = np.degrees(np.arctan2(p[:, 1], p[:, 0]))
    shadow = (np.abs(az) < 25.0) & (p[:, 2] > -1.73 * 0.9)  # rays into the wall's angular extent, not the floor
    assert shadow.sum() > 1000
    on_wall = scan.material[shadow] == Mat.WALL
    assert on_wall.mean() > 0.99
    assert np.all(p[shadow, 0] < 10.0 + 1e-3)  # nothing behind the front face
    assert np.all(p[:, 0][(np.abs(az) < 25.0)] < 10.0 + 1e-3)  # the floor behind the wall is hidden too
    assert np.abs(p[shadow & (scan.material == Mat.WALL), 0] - 10.0).max() < 1e-3


@pytest.mark.parametrize("yaw_deg", [0.0, 90.0, -135.0])
def test_sensor_frame_is_x_forward_y_left_z_up(yaw_deg):
    yaw = np.radians(yaw_deg)
    fwd, left = np.array([np.cos(yaw), np.sin(yaw)]), np.array([-np.sin(yaw), np.cos(yaw)])
    world = empty_world()
    ahead, port = 12.0 * fwd, 8.0 * left
    world.cylinders = Cylinders(
        np.array([ahead, port]),
        np.zeros(2),
        np.array([2.5, 2.5]),
        np.array([0.4, 0.4]),
        np.array([Mat.PERSON, Mat.BARK], np.uint8),
    )
    scan = synth.LidarSimulator(world, _quiet_rig(synth.KITTI_RIG)).render(
        np.array([0.0, 0.0, 1.73]), _rot_zyx(yaw, 0.0, 0.0), seed=3
    )
    a = scan.points[scan.material == Mat.PERSON]
    b = scan.points[scan.material == Mat.BARK]
    assert len(a) > 50 and len(b) > 50
    assert 11.5 < np.median(a[:, 0]) < 12.0 and abs(np.median(a[:, 1])) < 0.2  # ahead → +x
    assert 7.5 < np.median(b[:, 1]) < 8.0 and abs(np.median(b[:, 0])) < 0.2  # left → +y
    assert a[:, 2].max() > 0.0 > a[:, 2].min()  # z up: the 2.5 m pole spans the 1.73 m sensor height


def test_kitti_intensity_is_reflectance_in_0_1_quantised(urban):
    _, drive, world = urban
    ((_, scan),) = synth.LidarSimulator(world).render_track(drive.track, np.array([30]))
    i = scan.points[:, 3]
    assert i.min() >= 0.0 and i.max() <= 0.99
    np.testing.assert_allclose(i * 100, np.round(i * 100), atol=1e-3)
    assert 60_000 < len(scan.points) < 130_000  # an HDL-64E city scan: ~120 k points


# -- KITTI writer --------------------------------------------------------------------------------
def test_pykitti_reads_the_written_drive_with_our_poses(tmp_path, urban):
    pykitti = pytest.importorskip("pykitti")
    _, drive, world = urban
    track = drive.track.subset(np.arange(0, 80))
    folder = synth.write_synthetic_kitti(tmp_path, world, track, every=40)
    date, number = folder.parent.name, folder.name.split("_drive_")[1][:4]
    ds = pykitti.raw(str(tmp_path), date, number)
    assert len(ds.oxts) == len(track) and len(ds.timestamps) == len(track)
    assert [Path(f).name for f in ds.velo_files] == ["0000000000.bin", "0000000040.bin"]
    # translation: pykitti's Mercator east/north agrees with our UTM track, up to the grid convergence
    gamma = float(np.mean(meridian_convergence(track.latlon[:, 0], track.latlon[:, 1], track.crs)))
    c, s = np.cos(-gamma), np.sin(-gamma)
    d_utm = track.xy - track.xy[0]
    d_true = np.column_stack([c * d_utm[:, 0] - s * d_utm[:, 1], s * d_utm[:, 0] + c * d_utm[:, 1]])
    t_pk = np.array([o.T_w_imu[:2, 3] for o in ds.oxts])
    scale = np.linalg.norm(t_pk[-1]) / np.linalg.norm(d_true[-1])
    assert abs(scale - 1) < 3e-3  # Mercator on a sphere vs UTM on the ellipsoid
    np.testing.assert_allclose(t_pk, d_true * scale, atol=0.02)
    # heading: pykitti's rotation has the INS yaw (true east) = our grid yaw − γ
    yaw_pk = np.array([np.arctan2(o.T_w_imu[1, 0], o.T_w_imu[0, 0]) for o in ds.oxts])
    gam = meridian_convergence(track.latlon[:, 0], track.latlon[:, 1], track.crs)
    np.testing.assert_allclose(np.angle(np.exp(1j * (yaw_pk - (track.yaw_rad - gam)))), 0.0, atol=1e-9)
    # the Velodyne scan pykitti reads is the one we rendered
    ((_, scan),) = synth.LidarSimulator(world).render_track(track, np.array([40]), states=world.vehicle_states(track))
    np.testing.assert_array_equal(ds.get_velo(1), scan.points)
    # the calibration puts the Velodyne where the rig has it
    lever = np.linalg.inv(ds.calib.T_velo_imu)[:3, 3]
    np.testing.assert_allclose(lever, synth.KITTI_RIG.lidar_in_imu_m, atol=1e-6)


def test_toolkit_reader_gets_the_track_back(tmp_path, urban):
    from topotraj.toolkit.sources.kitti import KittiRawDrive

    _, drive, world = urban
    track = drive.track.subset(np.arange(0, 50))
    states = world.vehicle_states(track)
    folder = synth.write_synthetic_kitti(tmp_path, world, track, every=25)
    back = KittiRawDrive(folder).pose_track()
    np.testing.assert_array_equal(back.t_ns, track.t_ns)
    np.testing.assert_allclose(back.xy, track.xy, atol=1e-3)
    np.testing.assert_allclose(np.angle(np.exp(1j * (back.yaw_rad - track.yaw_rad))), 0.0, atol=1e-6)
    p = back.meta["oxts"]
    np.testing.assert_allclose(p[:, 3], states.roll_rad, atol=1e-12)
    np.testing.assert_allclose(p[:, 4], states.pitch_rad, atol=1e-12)
    np.testing.assert_allclose(p[:, 2] - p[0, 2], states.z_m - states.z_m[0], atol=1e-9)
    speed = np.hypot(p[:, 6], p[:, 7])
    step = np.hypot(*np.diff(track.xy, axis=0).T) / 0.1
    np.testing.assert_allclose(speed[1:-1], 0.5 * (step[1:] + step[:-1]), atol=0.05)
    assert np.all(np.abs(p[:, 13] - 9.81) < 1.0)  # az: specific force, gravity included
    stamps = (folder / "velodyne_points" / "timestamps.txt").read_text().splitlines()
    assert len(stamps) == len(track) and len(stamps[0]) == len("2011-09-26 13:00:00.000000000")


# -- worlds ---------------------------------------------------------------------------------------
def test_the_vehicle_drives_on_its_road_in_its_lane(urban):
    _, drive, world = urban
    _, mat = world.ground_at(world.to_local(drive.track.xy))
    assert np.isin(mat, [Mat.ASPHALT, Mat.MARKING]).all()


@pytest.mark.parametrize("profile", ["urban", "rural"])
def test_world_under_a_real_kitti_drive(profile):
    from topotraj.toolkit.sources.kitti import KittiRawDrive

    folder = shared_path("kitti-oxts", "2011_09_30", "2011_09_30_drive_0027_sync")
    track = KittiRawDrive(folder).pose_track().subset(np.arange(0, 400))
    world = synth.world_from_track(track, profile, seed=1)
    _, mat = world.ground_at(world.to_local(track.xy))
    road = [Mat.ASPHALT, Mat.MARKING] if profile == "urban" else [Mat.GRAVEL, Mat.DIRT, Mat.GRASS]
    assert np.isin(mat, road).mean() > 0.98
    if profile == "urban":
        assert len(world.boxes) > 50 and len(world.cylinders) > 10
    else:
        assert len(world.ellipsoids) + len(world.boxes) > 20
    states = world.vehicle_states(track)
    assert np.abs(np.degrees(states.roll_rad)).max() < 6 and np.abs(np.degrees(states.pitch_rad)).max() < 6


def test_rural_network_drive_and_scan():
    net = synth.rural_network(seed=2, size_m=(1200.0, 1200.0), n_nodes=6)
    drive = synth.route_drive(net, seed=2, length_m=300.0)
    world = synth.world_from_network(net, drive, seed=2, extent_m=90.0)
    assert world.profile == "rural" and all(r.style.kind == "rural" for r in world.roads)
    assert all(3.0 <= r.style.width_m <= 5.0 and r.style.curb_height_m == 0 for r in world.roads)
    ((_, scan),) = synth.LidarSimulator(world, synth.RURAL_RIG).render_track(drive.track, np.array([60]))
    assert len(scan.points) > 30_000
    assert np.isin(scan.material, [Mat.GRAVEL, Mat.DIRT, Mat.GRASS, Mat.FIELD]).mean() > 0.4


def test_drive_timing_is_realistic(urban):
    _, drive, _ = urban
    t = drive.track.t_ns
    assert np.all(np.diff(t) == 100_000_000)  # 10 Hz
    v = np.hypot(*np.diff(drive.track.xy, axis=0).T) / 0.1
    assert v.max() < 14.0 and np.abs(np.diff(v)).max() / 0.1 < 3.5  # ≤ 50 km/h, smooth acceleration


# -- clicker ---------------------------------------------------------------------------------------
def test_clicks_are_sparse_noisy_and_on_the_road(tmp_path, urban):
    from topotraj.toolkit.maps.build import build_map

    _, drive, world = urban
    paths = synth.write_click_files(tmp_path, world, "drive")
    route_len = arc_length(world.drive_centreline)[-1]
    clicks = synth.clicks_for_world(world)
    assert 2 <= len(clicks.xy) <= route_len / 10
    centre = world.drive_centreline + world.origin_xy
    d = np.hypot(*(clicks.xy[:, None, :] - centre[None, :, :]).transpose(2, 0, 1)).min(axis=1)
    assert d.max() < 6.0 and 0.3 < d.mean() < 3.5  # metres-level noise around the road centre
    lines = paths["hmi_csv"].read_text().splitlines()
    assert all(line.startswith("0.0,") and line.endswith(",0.0,0.0") for line in lines)
    for key in ("hmi_csv", "geojson", "kml"):
        m = build_map([paths[key]])
        assert np.hypot(*np.diff(m.xy, axis=0).T).max() <= 2.0 + 1e-6
        dd = np.hypot(*(m.xy[:, None, :] - (drive.path + world.origin_xy)[None, ::5, :]).transpose(2, 0, 1)).min(axis=1)
        assert np.median(dd) < 4.0
        np.testing.assert_allclose(m.xy[0], clicks.xy[0], atol=0.01)


def test_keyframe_selection_and_moving_cars(urban):
    _, drive, world = urban
    kf = synth.select_frames(drive.track, keyframes_only=True)
    step = np.hypot(*np.diff(drive.track.xy[kf], axis=0).T)
    assert kf[0] == 0 and np.all(step >= 2.0 - 1e-9) and len(kf) < len(drive.track)
    np.testing.assert_array_equal(synth.select_frames(drive.track, every=7), np.arange(0, len(drive.track), 7))
    assert len(world.movers) > 0
    a, b = world.movers_at(0.0), world.movers_at(2.0)
    if len(a) and len(b):
        assert not np.allclose(a.centre[:1], b.centre[:1])  # they drive


def test_occupancy_bits_and_offset_polyline():
    from topotraj.toolkit.synth.occupancy import Occupancy, Occupied
    from topotraj.toolkit.synth.roads import offset_polyline

    road = np.array([[0.0, 10.0], [25.0, 10.0], [50.0, 10.0]])
    np.testing.assert_allclose(offset_polyline(road, 2.0), road + [0.0, 2.0])  # left of an eastward road is north
    occ = Occupancy(np.array([0.0, 0.0]), np.array([50.0, 50.0]))
    occ.line(road, 6.0, Occupied.ROAD)
    occ.mark_point(np.array([25.0, 30.0]), 1.0, Occupied.SMALL_OBJECT)
    assert occ.blocked(np.array([20.0, 11.0]), Occupied.ROAD | Occupied.EGO_PATH)
    assert not occ.blocked(np.array([20.0, 11.0]), Occupied.SOLID | Occupied.SMALL_OBJECT)
    assert not occ.blocked(np.array([20.0, 20.0]), Occupied.ROAD)
    assert occ.blocked(np.array([25.0, 30.0]), Occupied.SMALL_OBJECT)
    assert occ.query(np.array([[-100.0, -100.0]]))[0] == 0  # outside the grid: free
