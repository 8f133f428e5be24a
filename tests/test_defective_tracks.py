"""Defective recordings are refused or repaired with a note, never ingested wrong: LiDAR scans missing,
non-finite OXTS packets, stamps out of order or repeated (KITTI raw drives and MCAP, real writers)."""

from __future__ import annotations

import dataclasses
import shutil
from pathlib import Path

import numpy as np
import pytest
from conftest import make_lidar_drive

from topotraj.toolkit.errors import InputFormatError, SourceError
from topotraj.toolkit.ingest import IngestOptions, ingest_recording, load_map
from topotraj.toolkit.shards.store import ShardStore
from topotraj.toolkit.sources.kitti import KittiRawDrive
from topotraj.toolkit.track import NONFINITE_NOTE, PoseTrack, increasing_rows

GAP = range(100, 140)  # 40 consecutive frames whose Velodyne scan is deleted


@pytest.fixture(scope="module")
def drive(tmp_path_factory) -> tuple[Path, Path]:
    """An intact KITTI raw drive (~330 frames, OXTS + Velodyne) and its click file."""
    return make_lidar_drive(tmp_path_factory.mktemp("intact"), length_m=300, points=300)


@pytest.fixture(scope="module")
def intact(drive, tmp_path_factory) -> ShardStore:
    d, clicks = drive
    return ShardStore(ingest_recording(d, tmp_path_factory.mktemp("intact-store"), load_map(clicks)).store)


def _copy(drive: Path, tmp_path: Path) -> Path:
    """A copy of the drive folder (and its date folder's calibration) to damage."""
    out = tmp_path / drive.parent.name / drive.name
    shutil.copytree(drive, out)
    for calib in drive.parent.glob("calib_*.txt"):
        shutil.copy(calib, out.parent)
    return out


def _without_scans(drive: Path, tmp_path: Path) -> Path:
    d = _copy(drive, tmp_path)
    for i in GAP:
        (d / "velodyne_points" / "data" / f"{i:010d}.bin").unlink()
    return d


def _keyframe_frames(store: ShardStore) -> np.ndarray:
    """The source frame (oxts file number) of each keyframe."""
    return store.read("track/frame_index")[store.read("keyframes/track_index")]


# -- 1. missing scans -------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def gappy(drive, tmp_path_factory) -> ShardStore:
    d, clicks = drive
    tmp = tmp_path_factory.mktemp("gappy")
    return ShardStore(ingest_recording(_without_scans(d, tmp), tmp / "s", load_map(clicks)).store)


def test_missing_scans_keep_the_keyframes_and_labels_of_the_pose_track(gappy, intact):
    # keyframes come from the pose track: the same as with every scan there
    np.testing.assert_array_equal(gappy.read("track/frame_index"), intact.read("track/frame_index"))
    np.testing.assert_allclose(gappy.read("keyframes/pose"), intact.read("keyframes/pose"))
    step = np.hypot(*np.diff(gappy.read("keyframes/pose")[:, :2], axis=0).T)
    assert step.max() < 4.0  # not the 30 m jump over the gap
    frames = _keyframe_frames(gappy)
    missing = np.isin(frames, GAP)
    assert missing.sum() >= 10
    scan_index = gappy.read("keyframes/scan_index")
    np.testing.assert_array_equal(scan_index < 0, missing)
    assert (gappy.read("keyframes/scan_dt_ns")[missing] == 0).all()
    # keyframes without a scan: an all-zero BEV row; the others the scan they had before
    bev, bev_intact = gappy.read("bev"), intact.read("bev")
    assert not bev[missing].any()
    np.testing.assert_array_equal(bev[~missing], bev_intact[~missing])
    # samples at those keyframes are dropped and counted; every other sample is the intact one
    kf, kf_intact = gappy.read("sample_keyframe"), intact.read("sample_keyframe")
    assert not missing[kf].any()
    dropped = int(missing[kf_intact].sum())
    assert dropped > 0 and len(kf) == len(kf_intact) - dropped
    keep = ~missing[kf_intact]
    np.testing.assert_array_equal(kf, kf_intact[keep])
    np.testing.assert_allclose(gappy.read("future"), intact.read("future")[keep], atol=1e-5)
    np.testing.assert_allclose(gappy.read("past"), intact.read("past")[keep], atol=1e-5)
    stats, notes = gappy.attrs["stats"], gappy.attrs["source"]["notes"]
    assert stats["samples_without_scan"] == dropped and stats["samples"] == len(kf)
    assert stats["keyframes_without_scan"] == int(missing.sum())
    assert "keyframes have no LiDAR scan" in notes["keyframes_without_scan"]
    assert notes["frames_without_scan"] == len(GAP)


def test_the_loader_and_relabelling_serve_no_keyframe_without_a_scan(gappy, drive, tmp_path):
    from topotraj.models.data import TrajectoryDataset
    from topotraj.toolkit.relabel import relabel_store

    ds = TrajectoryDataset([gappy.path])
    batch = ds.__getitems__(list(range(len(ds))))
    assert len(ds) == len(gappy) and (batch["bev"][:, 2].reshape(len(ds), -1).max(axis=1) > 0).all()
    copy = tmp_path / gappy.path.name
    shutil.copytree(gappy.path, copy)
    n = relabel_store(copy, load_map(drive[1]), include_current=False)
    after = ShardStore(copy)
    missing = after.read("keyframes/scan_index") < 0
    assert n == len(after) and not missing[after.read("sample_keyframe")].any()
    assert after.attrs["stats"]["samples_without_scan"] > 0


def test_predict_skips_keyframes_without_a_scan_and_says_how_many(gappy, drive, tmp_path):
    import zarr

    from topotraj.models.nonlearned import predict
    from topotraj.toolkit.predict import header, open_sink, predict_store

    topomap = load_map(drive[1])
    seen: list[np.ndarray] = []

    def const_vel(batch):
        seen.append(batch.keyframe)
        return predict("const-vel", batch.past, batch.route_past, batch.route)

    meta = header(gappy, topomap, "const-vel", None)
    missing = gappy.read("keyframes/scan_index") < 0
    assert meta["keyframes_without_scan"] == int(missing.sum()) > 0
    sinks = [open_sink(tmp_path / "p.zarr", meta), open_sink(tmp_path / "p.csv", meta)]
    n = predict_store(gappy, topomap, const_vel, sinks, chunk=32)
    served = np.concatenate(seen)
    assert n == len(served) == len(missing) - missing.sum() and not missing[served].any()
    g = zarr.open_group(str(tmp_path / "p.zarr"), mode="r")
    rows = g["keyframe"][...]
    np.testing.assert_array_equal(rows, np.where(missing, -1, np.arange(len(missing))))
    assert np.isnan(g["modes"][...][missing]).all() and np.isnan(g["probs"][...][missing]).all()
    assert (g["probs"][...][~missing] == 1).all()
    lines = (tmp_path / "p.csv").read_text().splitlines()
    assert len(lines) == 1 + n


def _mcap_drive(path: Path, drop: range = range(0), scan_shift_ns: int = 0, stamps=None) -> tuple[Path, PoseTrack]:
    """A 10 Hz MCAP drive (NavSatFix + Imu + PointCloud2) with the scans of ``drop`` left out, scan
    stamps shifted by ``scan_shift_ns`` or header stamps replaced by ``stamps`` {scan: t_ns} (log time kept)."""
    from topotraj.toolkit.synth.plain_drive import drive_along, road_centreline
    from topotraj.toolkit.synth.ros_writers import TS2, Extrinsics, SensorScan, _Messages, recording_messages, write_ros2_mcap

    rng = np.random.default_rng(3)
    track = drive_along(road_centreline(rng, 250.0), rng)
    pts = rng.uniform([-30, -30, -2.5, 0], [30, 30, 1, 1], size=(200, 4)).astype(np.float32)
    scans = [SensorScan(int(t) + scan_shift_ns, pts) for i, t in enumerate(track.t_ns) if i not in drop]
    msgs = _Messages(TS2, ros1=False)
    stamps = stamps or {}

    def restamped():
        k = 0
        for topic, t_ns, msg in recording_messages(msgs, track, scans, Extrinsics()):
            if topic.endswith("pointcloud"):
                if k in stamps:
                    msg = dataclasses.replace(msg, header=msgs.header(stamps[k], "velo_link"))
                k += 1
            yield topic, t_ns, msg

    write_ros2_mcap(path, restamped())
    return path, track


def test_mcap_scan_gap_is_filled_from_the_pose_track(tmp_path):
    full, _ = _mcap_drive(tmp_path / "full.mcap")
    gap, _ = _mcap_drive(tmp_path / "gap.mcap", drop=GAP)
    a = ShardStore(ingest_recording(full, tmp_path / "a").store)
    b = ShardStore(ingest_recording(gap, tmp_path / "b").store)
    np.testing.assert_allclose(b.read("keyframes/pose"), a.read("keyframes/pose"), atol=1e-6)
    np.testing.assert_array_equal(b.read("track/t_ns"), a.read("track/t_ns"))  # nominal times = the lost stamps
    frame = b.read("track/frame_index")
    assert (frame < 0).sum() == len(GAP)  # filled poses have no scan
    missing = b.read("keyframes/scan_index") < 0
    assert missing.sum() >= 10 and not b.read("bev")[missing].any()
    np.testing.assert_array_equal(b.read("bev")[~missing], a.read("bev")[~missing])
    notes = b.attrs["source"]["notes"]
    assert notes["poses_in_scan_gaps"].startswith(f"{len(GAP)} poses interpolated")
    assert b.attrs["stats"]["keyframes_without_scan"] == int(missing.sum())


def test_scan_and_pose_clocks_that_do_not_overlap_are_named(tmp_path):
    path, _ = _mcap_drive(tmp_path / "clocks.mcap", scan_shift_ns=3600 * 10**9)
    with pytest.raises(
        SourceError, match=r"clocks do not overlap: scans 2011-09-30T13:00:00.* poses 2011-09-30T12:00:00.*--pose-topic"
    ):
        ingest_recording(path, tmp_path / "s")


# -- 2. non-finite OXTS packets ---------------------------------------------------------------------
def _set_field(drive: Path, frames, field: int, value: str) -> None:
    for i in frames:
        p = drive / "oxts" / "data" / f"{i:010d}.txt"
        f = p.read_text().split()
        f[field] = value
        p.write_text(" ".join(f) + "\n")


@pytest.mark.parametrize(("field", "value"), [(5, "nan"), (0, "nan"), (1, "inf")], ids=["yaw-nan", "lat-nan", "lon-inf"])
def test_a_non_finite_oxts_packet_is_dropped_and_named(drive, tmp_path, field, value):
    from topotraj.models.nonlearned import predict
    from topotraj.toolkit.eval.evaluate import EvalConfig, evaluate_store

    d = _copy(drive[0], tmp_path)
    _set_field(d, [120], field, value)
    store = ShardStore(ingest_recording(d, tmp_path / "s", load_map(drive[1]), IngestOptions(lidar=False)).store)
    assert 120 not in store.read("track/frame_index")
    for name in ("track/pose", "keyframes/pose", "pose", "future"):
        assert np.isfinite(store.read(name)).all(), name
    notes = store.attrs["source"]["notes"]
    assert notes["dropped_oxts_frames"] == "frame 120 (nonfinite packet)"
    res = evaluate_store(store, lambda b: predict("const-vel", b.past, b.route_past, b.route), EvalConfig())
    assert all(np.isfinite(v) for v in res.by_level[0.0][0].values())


def test_a_drive_with_many_non_finite_packets_is_refused(drive, tmp_path):
    d = _copy(drive[0], tmp_path)
    _set_field(d, range(50, 100), 5, "nan")
    with pytest.raises(SourceError, match=r"oxts: 50 of \d+ OXTS frames have a non-finite .*frames 50, 51.* re-extract"):
        KittiRawDrive(d).pose_track()


def test_pose_track_drops_non_finite_rows_with_a_note_and_refuses_time_going_back():
    t = np.arange(5) * 100_000_000
    xy = np.column_stack([np.arange(5.0), np.zeros(5)])
    yaw = np.array([0.0, np.nan, 0.0, 0.0, 0.0])
    xy[3, 0] = np.inf
    track = PoseTrack(t_ns=t, xy=xy, yaw_rad=yaw, crs="EPSG:32632", meta={"rows": np.arange(5), "topic": "/x"})
    assert track.frame_index.tolist() == [0, 2, 4] and track.meta["rows"].tolist() == [0, 2, 4]
    assert track.meta[NONFINITE_NOTE] == {"count": 2, "frames": [1, 3]}
    with pytest.raises(InputFormatError, match=r"drive-x: pose times must increase, but row 2 .* re-ingest"):
        PoseTrack(t_ns=[0, 2, 2, 3], xy=np.zeros((4, 2)), yaw_rad=np.zeros(4), crs="EPSG:32632", source="drive-x")


def test_a_non_finite_row_of_any_source_is_dropped_with_a_note(tmp_path):
    """The generic guard, through a source that does not check itself: /tf poses in an MCAP."""
    from mcap.writer import Writer

    from topotraj.toolkit.synth.ros_writers import TS2, _Messages

    m = _Messages(TS2, ros1=False)
    typ = "tf2_msgs/msg/TFMessage"
    path = tmp_path / "tf.mcap"
    with open(path, "wb") as f:
        w = Writer(f)
        w.start(profile="ros2", library="test")
        channel = w.register_channel(
            "/tf", "cdr", w.register_schema(typ, "ros2msg", TS2.generate_msgdef(typ, ros_version=2)[0].encode())
        )
        for k in range(60):
            t = 1_700_000_000_000_000_000 + k * 100_000_000
            tf = m.t["geometry_msgs/msg/TransformStamped"](
                header=m.header(t, "odom"),
                child_frame_id="base_link",
                transform=m.t["geometry_msgs/msg/Transform"](
                    translation=m.vec3((np.nan if k == 20 else 1.0 * k, 0.0, 0.0)), rotation=m.quat((0.0, 0.0, 0.0, 1.0))
                ),
            )
            data = bytes(TS2.serialize_cdr(m.t[typ](transforms=[tf]), typ))
            w.add_message(channel, log_time=t, data=data, publish_time=t)
        w.finish()
    store = ShardStore(ingest_recording(path, tmp_path / "s").store)
    assert np.isfinite(store.read("track/pose")).all() and 20 not in store.read("track/frame_index")
    assert len(store.read("track/t_ns")) == 59
    assert store.attrs["source"]["notes"][NONFINITE_NOTE] == {"count": 1, "frames": [20]}


# -- 3. stamps out of order or repeated -------------------------------------------------------------
def test_increasing_rows_drops_the_fewest_and_keeps_the_first_of_a_repeat():
    for t, kept in (
        ([0, 1, 2, 3], [0, 1, 2, 3]),
        ([0, 1, 1, 2], [0, 1, 3]),
        ([0, 1, 2, 99, 3, 4], [0, 1, 2, 4, 5]),  # a stamp jumping ahead
        ([0, 1, 2, -9, 3, 4], [0, 1, 2, 4, 5]),  # a stamp jumping back
        ([], []),
    ):
        assert np.flatnonzero(increasing_rows(np.array(t, np.int64))).tolist() == kept


def test_kitti_stamps_out_of_order_or_repeated_drop_those_frames_with_a_note(drive, tmp_path):
    d = _copy(drive[0], tmp_path)
    ts = d / "oxts" / "timestamps.txt"
    lines = ts.read_text().splitlines()
    lines[50], lines[51] = lines[51], lines[50]  # two frames swapped
    lines[80] = lines[79]  # a repeated stamp
    lines[120] = lines[20]  # a stamp from 10 s before
    ts.write_text("\n".join(lines) + "\n")
    store = ShardStore(ingest_recording(d, tmp_path / "s", load_map(drive[1])).store)
    t, frames = store.read("track/t_ns"), store.read("track/frame_index")
    assert (np.diff(t) > 0).all() and (np.diff(frames) > 0).all()
    assert not np.isin([51, 80, 120], frames).any() and 50 in frames
    assert (np.abs(store.read("keyframes/scan_dt_ns")) < 1_000_000).all()
    notes = store.attrs["source"]["notes"]
    assert notes["dropped_oxts_frames"] == "frame 80 (duplicate timestamp); frames 51, 120 (backwards timestamp)"
    assert notes["dropped_duplicate_timestamp"] == 1 and notes["scans_without_pose"] == 3


def test_a_velodyne_stamp_out_of_order_refuses_that_scan(drive, intact, tmp_path):
    d = _copy(drive[0], tmp_path)
    frame = int(_keyframe_frames(intact)[30])
    lines = (d / "oxts" / "timestamps.txt").read_text().splitlines()
    lines[frame] = lines[frame - 100]
    (d / "velodyne_points" / "timestamps.txt").write_text("\n".join(lines) + "\n")
    store = ShardStore(ingest_recording(d, tmp_path / "s", load_map(drive[1])).store)
    scan_index = store.read("keyframes/scan_index")
    assert scan_index[30] == -1 and (scan_index[np.arange(len(scan_index)) != 30] >= 0).all()
    assert (np.abs(store.read("keyframes/scan_dt_ns")) < 1_000_000).all()
    assert (
        store.attrs["source"]["notes"]["refused_scans"] == f"velodyne_points/timestamps.txt: frame {frame} (backwards timestamp)"
    )
    assert 30 not in store.read("sample_keyframe")


def test_mcap_scan_stamps_out_of_order_are_used_in_stamp_order(tmp_path):
    probe, track = _mcap_drive(tmp_path / "probe.mcap")
    t = track.t_ns
    # scans 60 and 61 stamped the other way round; scan 90 repeats scan 89's stamp
    path, _ = _mcap_drive(tmp_path / "order.mcap", stamps={60: int(t[61]), 61: int(t[60]), 90: int(t[89])})
    store = ShardStore(ingest_recording(path, tmp_path / "s").store)
    t_ns = store.read("track/t_ns")
    assert (np.diff(t_ns) > 0).all()
    frames = store.read("track/frame_index")
    assert frames[60] == 61 and frames[61] == 60 and 90 not in frames
    notes = store.attrs["source"]["notes"]
    assert notes["scan_order"].startswith("1 scans are stamped earlier") and "1 scans repeat" in notes["scan_order"]
    assert notes["poses_in_scan_gaps"].startswith("1 poses")  # the repeat's slot is filled from the poses


def test_reference_csv_rows_without_a_position_are_dropped_with_a_note(tmp_path):
    from topotraj.toolkit.sources.keyframe_csv import ReferenceKeyframeCsv

    rows = [f"{1317384000 + i * 0.3:.6f},{49.0 + i * 2e-5:.8f},{8.4:.8f},112.0,0" for i in range(20)]
    rows[7] = "1317384002.100000,nan,8.4,112.0,0"
    rows[12] = "1317384003.600000,49.0003,inf,112.0,0"
    path = tmp_path / "kitti_99.csv"
    path.write_text("\n".join(rows) + "\n")
    src = ReferenceKeyframeCsv(path)
    track = src.pose_track()
    assert len(track) == 18 and np.isfinite(track.xy).all()
    assert "2 rows" in src.info.notes["dropped_rows"]
    half = [f"{1317384000 + i * 0.3:.6f},{49.0 + i * 2e-5:.8f},{'nan' if i % 2 else '8.4'},112.0,0" for i in range(20)]
    path.write_text("\n".join(half) + "\n")
    with pytest.raises(InputFormatError, match="rows have no valid latitude/longitude"):
        ReferenceKeyframeCsv(path).pose_track()


def test_verify_finds_a_sample_at_a_keyframe_without_a_scan(gappy, tmp_path):
    import zarr

    from topotraj.toolkit.shards.verify import verify_store

    store = tmp_path / gappy.path.name
    shutil.copytree(gappy.path, store)
    assert verify_store(store) == []
    scanless = int(np.flatnonzero(gappy.read("keyframes/scan_index") < 0)[0])
    zarr.open_array(str(store / "sample_keyframe"), mode="r+")[5] = scanless
    assert verify_store(store) == ["array sample_keyframe: 1 sample(s) at keyframes without a LiDAR scan (first at row 5)"]


def test_samples_across_a_gap_in_the_pose_track_are_dropped_and_counted():
    """A GNSS dropout (poses missing for 30 m of driving): no sample's past or future spans it."""
    from topotraj.toolkit.labels.samples import LabelParams, build_labels

    x = np.concatenate([np.arange(0, 200, 1.0), np.arange(230, 430, 1.0)])  # 1 m per frame, a 30 m hole at 200 m
    n = len(x)
    track = PoseTrack(
        t_ns=np.arange(n, dtype=np.int64) * 100_000_000,
        xy=np.stack([x + 500_000, np.full(n, 5_400_000.0)], axis=1),
        yaw_rad=np.zeros(n),
        crs="EPSG:32632",
    )
    route = np.stack([np.arange(-10, 450, 2.0) + 500_000, np.full(230, 5_400_000.0)], axis=1)
    params = LabelParams()
    labels = build_labels(track, route, params)
    steps = np.hypot(*np.diff(labels.future, axis=1).transpose(2, 0, 1))
    assert steps.max() < 2.5  # every future point 2 m from the last
    past = labels.past[:, : params.num_past]
    past_steps = np.hypot(*np.diff(past, axis=1).transpose(2, 0, 1))
    assert np.nanmax(past_steps) < 2.5
    # the keyframes whose 10 past or 10 future keyframes reach over the hole: about 20 of them
    assert 18 <= labels.stats["samples_across_pose_gap"] <= 21
    assert (
        len(labels) + labels.stats["samples_across_pose_gap"] + labels.stats["dropped_short_future"] + 2
        == labels.stats["keyframes"]
    )


def test_the_past_given_after_a_gap_in_the_pose_track_starts_after_it():
    """predict serves every keyframe: one just after a GNSS dropout gets no past from before the hole."""
    from topotraj.toolkit.labels.route import track_along_route
    from topotraj.toolkit.labels.samples import LabelParams, keyframe_context, segment_start

    x = np.concatenate([np.arange(0, 40, 2.0), np.arange(70, 110, 2.0)])  # keyframes 2 m apart, a 30 m hole
    poses = np.stack([x + 500_000, np.full(len(x), 5_400_000.0), np.zeros(len(x))], axis=1)
    route = np.stack([np.arange(-10, 130, 2.0) + 500_000, np.full(70, 5_400_000.0)], axis=1)
    params = LabelParams()
    assert segment_start(poses[:, :2], 2.0).tolist() == [0] * 20 + [20] * 20
    match = track_along_route(poses[:, :2], route, params.route).index
    past, _, _ = keyframe_context(poses, match, route, np.array([19, 20, 23, 35]), params)
    known = (~np.isnan(past[..., 0])).sum(axis=1)
    assert known.tolist() == [10, 0, 3, 10]
    assert np.nanmin(past[..., 1]) >= -20.0 - 1e-4  # nothing from across the hole (30 m behind and more)


def test_clocks_a_moment_apart_are_one_clock():
    """Only ranges over a second apart are called different clocks (wall clock vs use_sim_time)."""
    from topotraj.toolkit.sources.ros.summary import clock_mismatch

    assert clock_mismatch((10, 10), (11, 11)) is None  # one scan, one pose, 1 ns apart
    assert clock_mismatch((0, 5_000_000_000), (5_500_000_000, 9_000_000_000)) is None
    assert "do not overlap" in (clock_mismatch((0, 10), (3_600_000_000_000, 3_700_000_000_000)) or "")
