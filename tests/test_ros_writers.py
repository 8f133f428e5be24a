"""The MCAP and bag writers, read back by the independent readers (mcap, rosbags) and by our source."""

import numpy as np
import pytest

from topotraj.toolkit.geo import meridian_convergence
from topotraj.toolkit.sources.ros.reader import RosRecording
from topotraj.toolkit.synth.plain_drive import drive_along, road_centreline
from topotraj.toolkit.synth.ros_writers import (
    GPS_TOPIC,
    IMU_TOPIC,
    LIDAR_TOPIC,
    TF_STATIC_TOPIC,
    SensorScan,
    write_bag,
    write_mcap,
)


@pytest.fixture(scope="module")
def recording():
    rng = np.random.default_rng(4)
    track = drive_along(road_centreline(rng, 120.0), rng)
    scans = [
        SensorScan(
            int(t) + 3_000_000,
            np.c_[rng.uniform(-30, 30, (500, 3)), rng.uniform(0, 1, 500)].astype(np.float32),
            (np.arange(500) % 64).astype(np.uint16),
        )
        for t in track.t_ns[::2]
    ]
    return track, scans


def test_mcap_is_indexed_zstd_ros2_and_decodes_with_mcap_ros2(recording, tmp_path):
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    track, scans = recording
    path = write_mcap(tmp_path / "d.mcap", track, scans)
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        assert reader.get_header().profile == "ros2"
        assert summary.chunk_indexes and all(c.compression == "zstd" for c in summary.chunk_indexes)
        counts = {summary.channels[k].topic: v for k, v in summary.statistics.channel_message_counts.items()}
        assert counts == {LIDAR_TOPIC: len(scans), GPS_TOPIC: len(track), IMU_TOPIC: len(track), TF_STATIC_TOPIC: 1}
        first = next(m for _, ch, _, m in reader.iter_decoded_messages(topics=[LIDAR_TOPIC]))
    assert [f.name for f in first.fields] == ["x", "y", "z", "intensity", "ring"] and first.point_step == 20
    rec = np.frombuffer(
        bytes(first.data),
        np.dtype({"names": ["x", "intensity", "ring"], "formats": ["<f4", "<f4", "<u2"], "offsets": [0, 12, 16], "itemsize": 20}),
    )
    np.testing.assert_array_equal(rec["x"], scans[0].points[:, 0])
    np.testing.assert_allclose(rec["intensity"], scans[0].points[:, 3] * 255, rtol=1e-6)
    np.testing.assert_array_equal(rec["ring"], scans[0].ring)


def test_bag_is_kitti2bag_layout_and_reads_with_anyreader(recording, tmp_path):
    from rosbags.highlevel import AnyReader

    track, scans = recording
    path = write_bag(tmp_path / "d.bag", track, scans)
    with AnyReader([path]) as reader:
        topics = {c.topic: c.msgtype for c in reader.connections}
        assert topics[LIDAR_TOPIC] == "sensor_msgs/msg/PointCloud2" and topics[GPS_TOPIC] == "sensor_msgs/msg/NavSatFix"
        conn = [c for c in reader.connections if c.topic == GPS_TOPIC]
        fixes = [reader.deserialize(raw, c.msgtype) for c, _, raw in reader.messages(connections=conn)]
        clouds = [c for c in reader.connections if c.topic == LIDAR_TOPIC]
        cloud = next(reader.deserialize(raw, c.msgtype) for c, _, raw in reader.messages(connections=clouds))
    np.testing.assert_allclose([f.latitude for f in fixes], track.latlon[:, 0], atol=1e-12)
    assert [f.name for f in cloud.fields] == ["x", "y", "z", "i"] and cloud.point_step == 16
    np.testing.assert_array_equal(np.frombuffer(cloud.data.tobytes(), "<f4").reshape(-1, 4), scans[0].points)


@pytest.mark.parametrize("writer", [write_mcap, write_bag])
def test_our_source_reads_back_the_poses_and_points(recording, tmp_path, writer):
    track, scans = recording
    path = writer(tmp_path / ("d.mcap" if writer is write_mcap else "d.bag"), track, scans)
    rec = RosRecording(path)
    got = rec.pose_track()
    np.testing.assert_allclose(got.xy, track.xy, atol=1e-6)
    assert got.heading_source == "ins"
    np.testing.assert_allclose(np.angle(np.exp(1j * (got.yaw_rad - track.yaw_rad))), 0, atol=1e-9)
    np.testing.assert_array_equal(rec.scan_times_ns(), [s.t_ns for s in scans])
    pts = next(rec.read_scans(np.array([1]))).points
    v = scans[1].points
    # KITTI default mounting from /tf_static: velo at (-0.81, 0.32, 0.80) in imu_link; ego x = −y, y = x
    np.testing.assert_allclose(pts[:, 0], -(v[:, 1] + 0.32), atol=1e-5)
    np.testing.assert_allclose(pts[:, 1], v[:, 0] - 0.81, atol=1e-5)
    np.testing.assert_allclose(pts[:, 3], v[:, 3], atol=1e-6)  # intensity back in [0, 1]
    assert meridian_convergence(track.latlon[:1, 0], track.latlon[:1, 1], track.crs)[0] != 0
