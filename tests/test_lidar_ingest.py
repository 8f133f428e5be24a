"""LiDAR into stores: the stored BEV of a real KITTI scan against an independent computation; resuming."""

import numpy as np
import pytest
from conftest import make_lidar_drive, shared_path

from topotraj.toolkit.bev import quantize, rasterize_reference
from topotraj.toolkit.errors import InputFormatError
from topotraj.toolkit.grid import PAPER_GRID
from topotraj.toolkit.ingest import IngestOptions, ingest_recording, load_map
from topotraj.toolkit.shards.store import ShardStore, is_complete, partial_path
from topotraj.toolkit.sources.kitti import KittiRawDrive


def test_stored_bev_equals_pykitti_based_computation(tmp_path):
    pykitti = pytest.importorskip("pykitti")
    base = shared_path("realdata", "kitti_raw_2011_09_26_drive_0002_f0-2")
    drive = base / "2011_09_26" / "2011_09_26_drive_0002_sync"
    res = ingest_recording(drive, tmp_path)
    store = ShardStore(res.store)
    assert store.has_bev and store.attrs["source"]["notes"]["extrinsics"].startswith("calib_imu_to_velo.txt")
    k = int(store.read("keyframes/scan_index")[0])
    # independent: pykitti's scan and its IMU←Velodyne transform
    data = pykitti.raw(str(base), "2011_09_26", "0002")
    velo = data.get_velo(k)
    t_imu_velo = np.linalg.inv(data.calib.T_velo_imu)
    p_imu = velo[:, :3] @ t_imu_velo[:3, :3].T + t_imu_velo[:3, 3]
    velo_origin_z = t_imu_velo[2, 3]
    ego = np.column_stack([-p_imu[:, 1], p_imu[:, 0], p_imu[:, 2] + 1.73 - velo_origin_z, velo[:, 3]])
    expect = quantize(rasterize_reference(ego, PAPER_GRID))
    got = store.read("bev")[0]
    differ = np.count_nonzero(got != expect)
    # float32 vs float64 transforms may move a handful of points across a cell edge
    assert differ <= 0.001 * got.size, differ
    assert got[2].astype(bool).sum() > 10_000  # a real scan fills many cells


def test_no_calib_uses_default_extrinsics_and_says_so(tmp_path):
    drive = shared_path("realdata", "kitti_raw_2011_10_03_drive_0027_f0-5", "2011_10_03", "2011_10_03_drive_0027_sync")
    res = ingest_recording(drive, tmp_path, options=IngestOptions(source_options={"use_calib": False}))
    notes = ShardStore(res.store).attrs["source"]["notes"]
    assert notes["extrinsics"].startswith("default")
    scan = next(KittiRawDrive(drive, use_calib=False).read_scans(np.array([0])))
    ground = scan.points[(np.hypot(scan.points[:, 0], scan.points[:, 1]) < 15) & (np.abs(scan.points[:, 2]) < 0.5)]
    assert abs(np.median(ground[:, 2])) < 0.25  # ground near z = 0 after the 1.73 m shift


def test_killed_ingest_resumes_where_it_stopped(tmp_path, monkeypatch):
    drive, clicks = make_lidar_drive(tmp_path / "rec")
    topomap = load_map(clicks)
    calls = {"n": 0}
    real = KittiRawDrive.read_scans

    def dying(self, indices):
        for scan in real(self, indices):
            calls["n"] += 1
            if calls["n"] > 100:
                raise KeyboardInterrupt  # the user pressed Ctrl-C in the second shard
            yield scan

    monkeypatch.setattr(KittiRawDrive, "read_scans", dying)
    with pytest.raises(KeyboardInterrupt):
        ingest_recording(drive, tmp_path / "s", topomap)
    final = tmp_path / "s" / f"{drive.name}.zarr"
    assert not final.exists() and partial_path(final).exists()
    monkeypatch.setattr(KittiRawDrive, "read_scans", real)
    res = ingest_recording(drive, tmp_path / "s", topomap)
    assert res.stats["resumed_at_keyframe"] == 64  # the first shard was kept
    assert is_complete(res.store) and not partial_path(final).exists()
    # the resumed store equals one built in a single run
    fresh = ingest_recording(drive, tmp_path / "fresh", topomap)
    np.testing.assert_array_equal(ShardStore(res.store).read("bev"), ShardStore(fresh.store).read("bev"))
    np.testing.assert_array_equal(ShardStore(res.store).read("route_mask"), ShardStore(fresh.store).read("route_mask"))


def test_truncated_bin_names_the_file(tmp_path):
    drive, clicks = make_lidar_drive(tmp_path / "rec", length_m=200)
    bad = sorted((drive / "velodyne_points" / "data").glob("*.bin"))[0]
    bad.write_bytes(bad.read_bytes()[:-5])
    with pytest.raises(InputFormatError, match=rf"{bad.name}: size \d+ bytes is not a multiple of 16"):
        ingest_recording(drive, tmp_path / "s", load_map(clicks))
    assert not (tmp_path / "s" / f"{drive.name}.zarr").exists()


def test_relabel_keeps_the_bev_without_reading_lidar(tmp_path, monkeypatch):
    from topotraj.toolkit.relabel import relabel_store

    drive, clicks = make_lidar_drive(tmp_path / "rec", length_m=200)
    res = ingest_recording(drive, tmp_path / "s", load_map(clicks))
    bev_before = ShardStore(res.store).read("bev")
    shard = next(p for p in (res.store / "bev" / "c").rglob("*") if p.is_file())
    inode = shard.stat().st_ino

    def no_lidar(*a, **k):
        raise AssertionError("relabelling must not read scans")

    monkeypatch.setattr(KittiRawDrive, "read_scans", no_lidar)
    n = relabel_store(res.store, load_map(clicks), include_current=False)
    after = ShardStore(res.store)
    assert n == len(after) and not after.attrs["label_params"]["include_current"]
    np.testing.assert_array_equal(after.read("bev"), bev_before)
    assert (res.store / shard.relative_to(res.store)).stat().st_ino == inode  # hard-linked, not copied
    # a keyframe spacing that would need other scans is refused with what to do instead
    with pytest.raises(Exception, match="rerun topotraj ingest --overwrite"):
        relabel_store(res.store, load_map(clicks), keyframe_spacing_m=3.0)
