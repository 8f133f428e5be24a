"""MCAP and ROS bag sources: files written with the real writers (rosbags, mcap, mcap-ros2-support), read back
by the independent readers and by ``RosRecording``; the shared real recordings; and every kind of bad input."""

from __future__ import annotations

import dataclasses
import math
import warnings
from pathlib import Path

import numpy as np
import pytest
from conftest import shared_path
from pyproj import Transformer
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from topotraj.toolkit.errors import InputFormatError, SourceError
from topotraj.toolkit.geo import meridian_convergence
from topotraj.toolkit.sources.ros import LOCAL_CRS, RosRecording, summarize_recording

TS1 = get_typestore(Stores.ROS1_NOETIC)
TS1.register(get_types_from_msg("geometry_msgs/TransformStamped[] transforms", "tf2_msgs/msg/TFMessage"))
TS2 = get_typestore(Stores.ROS2_HUMBLE)
T0 = 1_317_042_164_317_412_000  # KITTI local wall-clock read as UTC, like kitti2bag writes it
DT = 100_000_000
F4 = 7


# -- independent maths ------------------------------------------------------------------------------
def euler_quat(roll: float, pitch: float, yaw: float) -> list[float]:
    """tf.transformations.quaternion_from_euler (static xyz), which kitti2bag uses for the OXTS attitude."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return [
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
        cr * cp * cy + sr * sp * sy,
    ]


def rot(q) -> np.ndarray:
    x, y, z, w = np.asarray(q, float) / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def to_ego(p_sensor: np.ndarray, r: np.ndarray, t: np.ndarray, sensor_height: float = 1.73) -> np.ndarray:
    """Sensor points → vehicle frame (x fwd, y left) → ego (x right, y fwd), ground lifted to z ≈ 0."""
    v = p_sensor.astype(np.float64) @ r.T + t
    return np.column_stack([-v[:, 1], v[:, 0], v[:, 2] + sensor_height - t[2]])


# -- message builders (rosbags typestore classes; ROS1 and ROS2 flavours) ---------------------------
def _t(ts, t_ns):
    return ts.types["builtin_interfaces/msg/Time"](sec=t_ns // 1_000_000_000, nanosec=t_ns % 1_000_000_000)


def header(ts, t_ns, frame):
    h = ts.types["std_msgs/msg/Header"]
    return h(seq=0, stamp=_t(ts, t_ns), frame_id=frame) if ts is TS1 else h(stamp=_t(ts, t_ns), frame_id=frame)


def cloud(ts, t_ns, frame, data: bytes, fields, height, width, point_step, row_step, big=False):
    pf = ts.types["sensor_msgs/msg/PointField"]
    return ts.types["sensor_msgs/msg/PointCloud2"](
        header=header(ts, t_ns, frame),
        height=height,
        width=width,
        fields=[pf(name=n, offset=o, datatype=d, count=1) for n, o, d in fields],
        is_bigendian=big,
        point_step=point_step,
        row_step=row_step,
        data=np.frombuffer(data, dtype=np.uint8),
        is_dense=False,
    )


def xyzi_cloud(ts, t_ns, frame, pts: np.ndarray, names=("x", "y", "z", "i")):
    pts = np.ascontiguousarray(pts, dtype=np.float32)
    fields = [(n, 4 * k, F4) for k, n in enumerate(names)]
    return cloud(ts, t_ns, frame, pts.tobytes(), fields, 1, len(pts), 16, 16 * len(pts))


def navsat(ts, t_ns, frame, lat, lon, alt=100.0, status=0):
    return ts.types["sensor_msgs/msg/NavSatFix"](
        header=header(ts, t_ns, frame),
        status=ts.types["sensor_msgs/msg/NavSatStatus"](status=status, service=1),
        latitude=lat,
        longitude=lon,
        altitude=alt,
        position_covariance=np.zeros(9),
        position_covariance_type=0,
    )


def vec3(ts, x=0.0, y=0.0, z=0.0):
    return ts.types["geometry_msgs/msg/Vector3"](x=x, y=y, z=z)


def quat(ts, q):
    return ts.types["geometry_msgs/msg/Quaternion"](x=q[0], y=q[1], z=q[2], w=q[3])


def imu(ts, t_ns, frame, q, cov0=0.0):
    cov = np.zeros(9)
    cov[0] = cov0
    return ts.types["sensor_msgs/msg/Imu"](
        header=header(ts, t_ns, frame),
        orientation=quat(ts, q),
        orientation_covariance=cov,
        angular_velocity=vec3(ts),
        angular_velocity_covariance=np.zeros(9),
        linear_acceleration=vec3(ts, z=9.81),
        linear_acceleration_covariance=np.zeros(9),
    )


def tf_msg(ts, t_ns, edges):
    """edges: [(parent, child, translation, quaternion)]."""
    return ts.types["tf2_msgs/msg/TFMessage"](
        transforms=[
            ts.types["geometry_msgs/msg/TransformStamped"](
                header=header(ts, t_ns, p),
                child_frame_id=c,
                transform=ts.types["geometry_msgs/msg/Transform"](translation=vec3(ts, *tr), rotation=quat(ts, q)),
            )
            for p, c, tr, q in edges
        ]
    )


def odom(ts, t_ns, parent, child, xyz, q):
    pose = ts.types["geometry_msgs/msg/PoseWithCovariance"](
        pose=ts.types["geometry_msgs/msg/Pose"](
            position=ts.types["geometry_msgs/msg/Point"](x=xyz[0], y=xyz[1], z=xyz[2]), orientation=quat(ts, q)
        ),
        covariance=np.zeros(36),
    )
    twist = ts.types["geometry_msgs/msg/TwistWithCovariance"](
        twist=ts.types["geometry_msgs/msg/Twist"](linear=vec3(ts), angular=vec3(ts)), covariance=np.zeros(36)
    )
    return ts.types["nav_msgs/msg/Odometry"](header=header(ts, t_ns, parent), child_frame_id=child, pose=pose, twist=twist)


# -- writers --------------------------------------------------------------------------------------
def write_ros1_bag(path: Path, messages, compression: str | None = None, chunk_bytes: int | None = None) -> Path:
    from rosbags.rosbag1 import Writer

    w = Writer(path)
    if compression:
        w.set_compression(getattr(Writer.CompressionFormat, compression.upper()))
    if chunk_bytes:
        w.chunk_threshold = chunk_bytes
    with w:
        conns = {}
        for topic, t_log, msg in messages:
            if topic not in conns:
                conns[topic] = w.add_connection(topic, msg.__msgtype__, typestore=TS1)
            w.write(conns[topic], t_log, TS1.serialize_ros1(msg, msg.__msgtype__))
    return path


def write_ros2_bag(path: Path, messages, storage: str = "sqlite3") -> Path:
    from rosbags.rosbag2 import StoragePlugin, Writer

    plugin = StoragePlugin.SQLITE3 if storage == "sqlite3" else StoragePlugin.MCAP
    with Writer(path, version=9, storage_plugin=plugin) as w:
        conns = {}
        for topic, t_log, msg in messages:
            if topic not in conns:
                conns[topic] = w.add_connection(topic, msg.__msgtype__, typestore=TS2)
            w.write(conns[topic], t_log, TS2.serialize_cdr(msg, msg.__msgtype__))
    return path


def plain(msg):
    """A rosbags message as the dicts, lists and bytes that mcap-ros2-support's encoder takes."""
    if dataclasses.is_dataclass(msg):
        names = [f.name for f in dataclasses.fields(msg) if not f.name.isupper() and not f.name.startswith("__")]
        return {n: plain(getattr(msg, n)) for n in names}
    if isinstance(msg, np.ndarray):
        return msg.tobytes() if msg.dtype == np.uint8 else msg.tolist()
    if isinstance(msg, list):
        return [plain(m) for m in msg]
    return msg


def write_mcap_ros2(path: Path, messages, chunk_size: int = 1 << 20) -> Path:
    from mcap_ros2.writer import Writer

    with path.open("wb") as f:
        w = Writer(f, chunk_size=chunk_size)
        schemas = {}
        for topic, t_log, msg in messages:
            typ = msg.__msgtype__
            if typ not in schemas:
                schemas[typ] = w.register_msgdef(typ, TS2.generate_msgdef(typ, ros_version=2)[0])
            w.write_message(topic, schemas[typ], plain(msg), log_time=t_log, publish_time=t_log)
        w.finish()
    return path


def write_mcap_ros1(path: Path, messages, indexed: bool = True) -> Path:
    """ROS1-profile MCAP with the plain mcap writer and rosbags' ROS1 serialiser (what `mcap convert` makes)."""
    from mcap.writer import IndexType, Writer

    with path.open("wb") as f:
        kw = (
            {}
            if indexed
            else dict(
                index_types=IndexType.NONE,
                repeat_channels=False,
                repeat_schemas=False,
                use_statistics=False,
                use_summary_offsets=False,
            )
        )
        w = Writer(f, **kw)
        w.start(profile="ros1", library="topotraj-tests")
        ids: dict[str, int] = {}
        schemas: dict[str, int] = {}
        for topic, t_log, msg in messages:
            typ = msg.__msgtype__
            if typ not in schemas:
                text, _ = TS1.generate_msgdef(typ)
                schemas[typ] = w.register_schema(typ.replace("/msg/", "/"), "ros1msg", text.encode())
            if topic not in ids:
                ids[topic] = w.register_channel(topic, "ros1", schemas[typ])
            w.add_message(ids[topic], t_log, TS1.serialize_ros1(msg, typ), t_log)
        w.finish()
    return path


# -- scenario: a kitti2bag-style ROS1 bag -------------------------------------------------------------
UTM32 = Transformer.from_crs("EPSG:32632", "EPSG:4326", always_xy=True)
N_FRAMES = 6
YAW = [0.3 + 0.05 * k for k in range(N_FRAMES)]
XY = np.cumsum([[0.0, 0.0]] + [[math.cos(YAW[k]), math.sin(YAW[k])] for k in range(N_FRAMES - 1)], axis=0) * 1.2 + [
    456000.0,
    5430000.0,
]
Q_IMU_VELO = euler_quat(0.0148, 0.002, -0.0008)  # about the real 2011_09_26 imu→velo rotation
T_IMU_VELO = np.array([0.81, -0.32, 0.80])
RNG = np.random.default_rng(42)
VELO = [np.column_stack([RNG.normal(0, 15, (200, 3)), RNG.uniform(0, 1, 200)]).astype(np.float32) for _ in range(N_FRAMES)]
VELO[2][5, 0] = np.nan
VELO[2][9, 2] = np.inf
VELO[4] = VELO[4][:0]  # an empty scan


def kitti2bag_messages(ts=TS1):
    lonlat = [UTM32.transform(x, y) for x, y in XY]
    msgs = []
    static = tf_msg(
        ts,
        T0,
        [
            ("base_link", "imu_link", (-1.405, 0.32, 0.93), (0, 0, 0, 1)),
            ("imu_link", "velo_link", T_IMU_VELO, Q_IMU_VELO),
        ],
    )
    fix_order = [0, 2, 1, 3, 4, 5, 5]  # header stamps of frames 1 and 2 swapped, frame 5 twice
    for i, k in enumerate(fix_order):
        t_log = T0 + i * DT + 1000
        lon, lat = lonlat[k]
        fix = navsat(ts, T0 + k * DT, "imu_link", lat, lon, status=-1 if k == 3 else 0)
        msgs.append(("/kitti/oxts/gps/fix", t_log, fix))
    for k in range(N_FRAMES):
        t = T0 + k * DT
        msgs.append(("/tf_static", t, static))
        pose = ("world", "imu_link", (*(XY[k] - XY[0]), 0.0), euler_quat(0, 0, YAW[k]))
        msgs.append(("/tf", t, tf_msg(ts, t, [pose])))
        msgs.append(("/kitti/oxts/imu", t, imu(ts, t, "imu_link", euler_quat(0.01, -0.02, YAW[k]))))
        msgs.append(("/kitti/velo/pointcloud", t - 18_000_000, xyzi_cloud(ts, t - 18_000_000, "velo_link", VELO[k])))
    return sorted(msgs, key=lambda m: m[1])


@pytest.fixture(scope="module")
def kitti_bag(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("k2b") / "kitti_2011_09_26_drive_0002_synced.bag"
    return write_ros1_bag(path, kitti2bag_messages(), "lz4")


def test_kitti2bag_bag_round_trip_with_rosbags_and_recording(kitti_bag):
    with AnyReader([kitti_bag]) as r:  # the independent reader sees what was written
        counts = {c.topic: c.msgcount for c in r.connections}
        assert counts["/kitti/velo/pointcloud"] == N_FRAMES and counts["/kitti/oxts/gps/fix"] == 7
    rec = RosRecording(kitti_bag)
    assert rec.kind == "rosbag1" and rec.has_lidar
    assert rec.info.notes["topics"]["lidar"] == "/kitti/velo/pointcloud"

    track = rec.pose_track()
    keep = [0, 1, 2, 4, 5]  # frame 3 has no fix; the duplicate of frame 5 is dropped; order is restored
    assert track.crs == "EPSG:32632" and track.heading_source == "ins"
    np.testing.assert_array_equal(track.t_ns, [T0 + k * DT for k in keep])
    np.testing.assert_allclose(track.xy, XY[keep], atol=1e-6)
    # ENU yaw + meridian convergence = heading in UTM grid terms (as for KITTI OXTS)
    gamma = meridian_convergence(track.latlon[:, 0], track.latlon[:, 1], track.crs)
    np.testing.assert_allclose(track.yaw_rad, np.array([YAW[k] for k in keep]) + gamma, atol=1e-9)
    assert track.meta["yaw_frame"].startswith("utm-grid")
    pose_notes = rec.info.notes["pose"]
    assert pose_notes["gnss_no_fix_dropped"] == 1 and pose_notes["time_backwards"] == 1
    assert pose_notes["duplicate_stamps_dropped"] == 1 and pose_notes["vehicle_frame"] == "imu_link"

    times = rec.scan_times_ns()
    np.testing.assert_array_equal(times, [T0 + k * DT - 18_000_000 for k in range(N_FRAMES)])
    scans = list(rec.read_scans(np.arange(N_FRAMES)))
    assert [s.index for s in scans] == list(range(N_FRAMES))
    want = to_ego(VELO[0][:, :3], rot(Q_IMU_VELO), T_IMU_VELO)
    np.testing.assert_allclose(scans[0].points[:, :3], want, atol=1e-4)
    np.testing.assert_array_equal(scans[0].points[:, 3], VELO[0][:, 3])  # field `i` is KITTI reflectance
    assert len(scans[2].points) == 198 and np.isfinite(scans[2].points).all()
    assert scans[4].points.shape == (0, 4)
    notes = rec.info.notes
    assert notes["scan_stats"]["nonfinite_dropped"] == 2 and notes["scan_stats"]["empty"] == 1
    assert notes["intensity"]["field"] == "i" and notes["intensity"]["max"] == 1.0
    assert notes["lidar_extrinsics"]["velo_link"]["applied"] == "/tf_static imu_link->velo_link"


def test_kitti2bag_without_calibration_uses_the_kitti_mounting(kitti_bag):
    rec = RosRecording(kitti_bag, use_calib=False, sensor_height_m=1.73)  # what `ingest --no-calib` passes
    pts = next(rec.read_scans([0])).points
    np.testing.assert_allclose(pts[:, :3], to_ego(VELO[0][:, :3], np.eye(3), np.zeros(3)), atol=1e-5)
    assert "use_calib=False" in rec.info.notes["lidar_extrinsics"]["velo_link"]["applied"]


def test_read_scans_decodes_only_what_is_asked_in_the_order_asked(kitti_bag):
    rec = RosRecording(kitti_bag)
    got = [s.index for s in rec.read_scans([3, 1, 3])]
    assert got == [3, 1, 3]
    assert rec.info.notes["scan_stats"]["decoded"] == 2
    with pytest.raises(IndexError, match="scan index 6 is out of range.*6 scans"):
        rec.read_scans([6])


@pytest.mark.parametrize("compression", [None, "bz2", "lz4"])
def test_ros1_bag_reads_with_any_chunk_compression(tmp_path, compression):
    msgs = [m for m in kitti2bag_messages() if m[0] in ("/kitti/velo/pointcloud", "/kitti/oxts/gps/fix")]
    rec = RosRecording(write_ros1_bag(tmp_path / "b.bag", msgs, compression, chunk_bytes=4000))
    assert len(rec.scan_times_ns()) == N_FRAMES
    pts = next(rec.read_scans([1])).points
    assert pts.shape == (200, 4)
    assert rec.pose_track().heading_source == "track"  # no Imu topic


def test_kitti2bag_frame_override_puts_the_ego_origin_at_base_link(kitti_bag):
    rec = RosRecording(kitti_bag, frame="base_link")
    pts = next(rec.read_scans([0])).points
    t_base_velo = np.array([-1.405, 0.32, 0.93]) + T_IMU_VELO  # base_link → imu_link is a pure translation
    np.testing.assert_allclose(pts[:, :3], to_ego(VELO[0][:, :3], rot(Q_IMU_VELO), t_base_velo), atol=1e-4)
    track = rec.pose_track()  # the GNSS/INS position moved back by the imu_link offset, in the heading's frame
    yaw = np.array([YAW[k] for k in (0, 1, 2, 4, 5)])
    lever = np.column_stack([np.cos(yaw) * -1.405 - np.sin(yaw) * 0.32, np.sin(yaw) * -1.405 + np.cos(yaw) * 0.32])
    np.testing.assert_allclose(track.xy, XY[[0, 1, 2, 4, 5]] - lever, atol=1e-6)
    assert "to 'base_link'" in track.meta["lever_arm"]


# -- scenario: ROS2 MCAP with poses only on /tf, a big-endian organised cloud ----------------------
T2 = 1_700_000_000_000_000_000
H, W, STEP, ROW = 2, 3, 24, 3 * 24 + 8  # rows padded by 8 bytes; 4 padding bytes after z
Q_MAP_ODOM = euler_quat(0, 0, math.radians(30))


def organised_cloud(k: int) -> tuple[bytes, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(k)
    xyz = rng.normal(0, 5, (H, W, 3)).astype(">f4")
    inten = rng.integers(0, 256, (H, W)).astype("u1")
    buf = bytearray(rng.integers(0, 256, H * ROW, dtype=np.uint8).tobytes())
    for r in range(H):
        for c in range(W):
            b = r * ROW + c * STEP
            buf[b : b + 12] = xyz[r, c].tobytes()
            buf[b + 16] = int(inten[r, c])
            buf[b + 18 : b + 20] = np.uint16(r).astype(">u2").tobytes()
    return bytes(buf), xyz.reshape(-1, 3).astype(np.float64), inten.reshape(-1).astype(np.float64)


def tf_mcap_messages():
    ts = TS2
    fields = [("x", 0, F4), ("y", 4, F4), ("z", 8, F4), ("intensity", 16, 2), ("ring", 18, 4)]
    mount = ("base_link", "lidar", (1.0, 0.0, 1.5), euler_quat(0, 0, math.pi / 2))
    msgs = [("/tf_static", T2, tf_msg(ts, T2, [mount]))]
    for k in range(5):
        t = T2 + k * DT
        edges = [("odom", "base_link", (2.0 * k, 0.0, 0.0), euler_quat(0, 0, 0.1 * k))]
        if k in (0, 4):
            edges.append(("map", "odom", (10.0, 20.0, 0.0), Q_MAP_ODOM))
        msgs.append(("/tf", t, tf_msg(ts, t, edges)))
        data, _, _ = organised_cloud(k)
        stamp = 0 if k == 1 else t  # one scan without a header stamp
        msgs.append(("/lidar/points", t + 5, cloud(ts, stamp, "lidar", data, fields, H, W, STEP, ROW, big=True)))
        msgs.append(("/imu", t, imu(ts, t, "base_link", (0, 0, 0, 1))))
    return msgs


@pytest.fixture(scope="module")
def tf_mcap(tmp_path_factory) -> Path:
    return write_mcap_ros2(tmp_path_factory.mktemp("ros2") / "drive.mcap", tf_mcap_messages(), chunk_size=512)


def expected_tf_points(k: int) -> tuple[np.ndarray, np.ndarray]:
    _, xyz, inten = organised_cloud(k)
    # base_link→lidar: yaw +90°, (1, 0, 1.5); ego = (-y_base, x_base, z_base + 1.8 - 1.5)
    return np.column_stack([-xyz[:, 0], 1.0 - xyz[:, 1], xyz[:, 2] + 1.8]), inten / 255.0


def test_ros2_mcap_round_trip_with_mcap_reader_and_recording(tf_mcap):
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    with tf_mcap.open("rb") as f:  # the independent reader decodes what was written
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        msgs = list(reader.iter_decoded_messages(topics=["/lidar/points"]))
    assert len(msgs) == 5 and msgs[0].decoded_message.height == H and msgs[0].decoded_message.is_bigendian

    rec = RosRecording(tf_mcap, sensor_height_m=1.8)
    assert rec.kind == "mcap-ros2"
    track = rec.pose_track()
    assert track.crs == LOCAL_CRS and track.meta["local_frame"] == "map"
    assert track.meta["chain"] == "map->odom->base_link"
    c, s = math.cos(math.radians(30)), math.sin(math.radians(30))
    want_xy = np.array([[10 + 2 * k * c, 20 + 2 * k * s] for k in range(5)])
    np.testing.assert_allclose(track.xy, want_xy, atol=1e-9)
    np.testing.assert_allclose(track.yaw_rad, [math.radians(30) + 0.1 * k for k in range(5)], atol=1e-9)

    times = rec.scan_times_ns()
    assert times[1] == T2 + DT + 5 and times[0] == T2  # zero header stamp → log time, flagged
    assert "1 of 5 scans have a zero header stamp" in rec.info.notes["scan_stamps"]
    for scan in rec.read_scans([0, 3]):
        want, inten = expected_tf_points(scan.index)
        np.testing.assert_allclose(scan.points[:, :3], want, atol=1e-5)
        np.testing.assert_allclose(scan.points[:, 3], inten, atol=1e-7)
    assert rec.info.notes["intensity"]["sensor"] == "spinning" and rec.info.notes["intensity"]["max"] == 255.0


def test_truncated_mcap_is_refused_or_salvaged_keeping_every_complete_message(tf_mcap, tmp_path):
    data = tf_mcap.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: int(len(data) * 0.4)])
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no raw warning reaches the user
        with pytest.raises(SourceError, match=r"cut\.mcap: the data section is cut off.*mcap recover.*--salvage"):
            RosRecording(cut, sensor_height_m=1.8)
        rec = RosRecording(cut, sensor_height_m=1.8, salvage=True)
        n = len(rec.scan_times_ns())
        assert 0 < n < 5
        assert "lost" in rec.info.notes["salvaged"] and f"/lidar/points {n}" in rec.info.notes["salvaged"]
        want, _ = expected_tf_points(0)
        np.testing.assert_allclose(next(rec.read_scans([0])).points[:, :3], want, atol=1e-5)
    stub = tmp_path / "stub.mcap"
    stub.write_bytes(data[:12])
    with pytest.raises(SourceError, match=r"stub\.mcap: the MCAP header cannot be read"):
        RosRecording(stub)


def test_unindexed_ros2_mcap_is_read_by_streaming(tmp_path):
    from mcap.reader import make_reader
    from mcap.writer import IndexType, Writer

    path = tmp_path / "noindex.mcap"
    with path.open("wb") as f:
        w = Writer(
            f,
            index_types=IndexType.NONE,
            repeat_channels=False,
            repeat_schemas=False,
            use_statistics=False,
            use_summary_offsets=False,
        )
        w.start(profile="ros2", library="topotraj-tests")
        ids, schemas = {}, {}
        for topic, t_log, msg in tf_mcap_messages():
            typ = msg.__msgtype__
            if typ not in schemas:
                schemas[typ] = w.register_schema(typ, "ros2msg", TS2.generate_msgdef(typ, ros_version=2)[0].encode())
            if topic not in ids:
                ids[topic] = w.register_channel(topic, "cdr", schemas[typ])
            w.add_message(ids[topic], t_log, TS2.serialize_cdr(msg, typ), t_log)
        w.finish()
    with path.open("rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is None or not summary.chunk_indexes
    rec = RosRecording(path, sensor_height_m=1.8)
    assert len(rec.scan_times_ns()) == 5 and len(rec.pose_track()) == 5
    want, _ = expected_tf_points(4)
    np.testing.assert_allclose(next(rec.read_scans([4])).points[:, :3], want, atol=1e-5)


# -- scenario: ROS1-profile MCAP (Odometry poses, no /tf_static) ---------------------------------------
def ros1_mcap_messages():
    ts = TS1
    msgs = []
    for k in range(4):
        t = T0 + k * DT
        msgs.append(("/odom", t, odom(ts, t, "odom", "base_link", (3.0 * k, 1.0, 0.0), euler_quat(0, 0, 0.2))))
        msgs.append(("/velodyne_points", t, xyzi_cloud(ts, t, "velodyne", VELO[0][:50], ("x", "y", "z", "intensity"))))
        msgs.append(("/imu", t, imu(ts, t, "imu", (0, 0, 0, 0), cov0=-1.0)))
    return msgs


@pytest.mark.parametrize("indexed", [True, False], ids=["indexed", "unindexed"])
def test_ros1_profile_mcap_with_odometry(tmp_path, indexed):
    from mcap.reader import make_reader
    from mcap_ros1.decoder import DecoderFactory

    path = write_mcap_ros1(tmp_path / "ros1.mcap", ros1_mcap_messages(), indexed=indexed)
    with path.open("rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        decoded = [m.decoded_message for m in reader.iter_decoded_messages(topics=["/odom"])]
    assert [d.pose.pose.position.x for d in decoded] == [0.0, 3.0, 6.0, 9.0]

    rec = RosRecording(path)
    assert rec.kind == "mcap-ros1"
    if not indexed:
        assert "read by streaming" in rec.info.notes["index"]
    track = rec.pose_track()
    assert track.crs == LOCAL_CRS and track.meta["local_frame"] == "odom" and track.heading_source == "ins"
    np.testing.assert_allclose(track.xy[:, 0], [0, 3, 6, 9])
    np.testing.assert_allclose(track.yaw_rad, 0.2)
    pts = next(rec.read_scans([2])).points
    np.testing.assert_allclose(pts[:, :3], to_ego(VELO[0][:50, :3], np.eye(3), np.zeros(3)), atol=1e-5)
    assert rec.info.notes["lidar_extrinsics"]["velodyne"]["source"] == "kitti-default"


# -- scenario: ROS2 bag folders (sqlite3 and mcap storage); GNSS without a fix --------------------------
def ros2_bag_messages(all_fix_lost: bool):
    ts = TS2
    msgs = []
    for k in range(4):
        t = T2 + k * DT
        status = -1 if all_fix_lost or k == 0 else 2
        msgs.append(("/gps/fix", t, navsat(ts, t, "gps", 48.0 + 1e-5 * k, 11.0, status=status)))
        msgs.append(("/odom", t, odom(ts, t, "odom", "base_link", (1.0 * k, 0.0, 0.0), (0, 0, 0, 1))))
        pts = VELO[1][:30]
        layout = [("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("intensity", "<f4"), ("ring", "<u2"), ("pad", "V2")]
        data = np.zeros(30, dtype=layout)
        data["x"], data["y"], data["z"], data["intensity"] = pts[:, 0], pts[:, 1], pts[:, 2], pts[:, 3] * 255
        fields = [("x", 0, F4), ("y", 4, F4), ("z", 8, F4), ("intensity", 12, F4), ("ring", 16, 4)]
        msgs.append(("/velodyne_points", t, cloud(ts, t, "velodyne", data.tobytes(), fields, 1, 30, 20, 600)))
    return msgs


@pytest.mark.parametrize("storage", ["sqlite3", "mcap"])
def test_ros2_bag_folder_round_trip(tmp_path, storage):
    path = write_ros2_bag(tmp_path / "bag", ros2_bag_messages(all_fix_lost=False), storage)
    with AnyReader([path]) as r:
        assert {c.topic: c.msgcount for c in r.connections}["/velodyne_points"] == 4
    rec = RosRecording(path)
    assert rec.kind == f"rosbag2-{storage}"
    track = rec.pose_track()
    assert len(track) == 3 and track.crs == "EPSG:32632" and track.heading_source == "track"
    assert rec.info.notes["pose"]["gnss_no_fix_dropped"] == 1
    pts = next(rec.read_scans([0])).points
    np.testing.assert_allclose(pts[:, :3], to_ego(VELO[1][:30, :3], np.eye(3), np.zeros(3)), atol=1e-5)
    np.testing.assert_allclose(pts[:, 3], VELO[1][:30, 3], atol=1e-6)  # a ring field → 0-255 driver intensity


def test_gnss_without_any_fix_falls_back_to_odometry_or_fails_clearly(tmp_path):
    path = write_ros2_bag(tmp_path / "nofix", ros2_bag_messages(all_fix_lost=True))
    rec = RosRecording(path)
    track = rec.pose_track()
    assert track.crs == LOCAL_CRS and track.meta["local_frame"] == "odom"
    assert "none of its 4 NavSatFix messages has a fix" in track.meta["pose_fallback"]
    with pytest.raises(SourceError, match=r"nofix has no usable pose \(/gps/fix: none of its 4 NavSatFix"):
        RosRecording(path, pose_topic="/gps/fix").pose_track()


# -- bad input --------------------------------------------------------------------------------------
def test_corrupt_bag_chunk_is_one_clear_error(tmp_path):
    path = write_ros1_bag(tmp_path / "corrupt.bag", kitti2bag_messages(), "bz2", chunk_bytes=3000)
    data = bytearray(path.read_bytes())
    starts = [i for i in range(len(data) - 4) if data[i : i + 4] == b"BZh9"]
    assert len(starts) > 3
    pos = starts[len(starts) // 2] + 40
    data[pos : pos + 64] = bytes(64)
    path.write_bytes(bytes(data))
    rec = RosRecording(path)  # the index at the end is intact
    message = r"corrupt\.bag: reading /kitti/velo/pointcloud failed after \d+ messages.*corrupt"
    with pytest.raises(SourceError, match=message):
        rec.scan_times_ns()


def test_recording_without_pointcloud2_names_its_topics(tmp_path):
    msgs = [m for m in kitti2bag_messages() if m[0] == "/kitti/oxts/gps/fix"]
    rec = RosRecording(write_ros1_bag(tmp_path / "gps_only.bag", msgs))
    assert not rec.has_lidar and len(rec.scan_times_ns()) == 0
    assert list(rec.read_scans([])) == []
    message = r"gps_only\.bag has no sensor_msgs/PointCloud2.*/kitti/oxts/gps/fix \(NavSatFix, 7\)"
    with pytest.raises(SourceError, match=message):
        rec.read_scans([0])
    with pytest.raises(SourceError, match=r"has no topic '/velo'.*NavSatFix"):
        RosRecording(tmp_path / "gps_only.bag", lidar_topic="/velo")
    with pytest.raises(SourceError, match="is sensor_msgs/msg/NavSatFix, not sensor_msgs/msg/PointCloud2"):
        RosRecording(tmp_path / "gps_only.bag", lidar_topic="/kitti/oxts/gps/fix")


def test_pointcloud2_shorter_than_its_header_names_file_topic_and_message(tmp_path):
    good = xyzi_cloud(TS1, T0, "velo_link", VELO[0][:10])
    bad = xyzi_cloud(TS1, T0 + DT, "velo_link", VELO[0][:10])
    bad.data = bad.data[:100]  # the header still says 10 points of 16 bytes
    rec = RosRecording(write_ros1_bag(tmp_path / "short.bag", [("/velo", T0, good), ("/velo", T0 + DT, bad)]))
    assert len(next(rec.read_scans([0])).points) == 10
    message = r"short\.bag: PointCloud2 message 1 on /velo: .*has 100 bytes but 1×10 points"
    with pytest.raises(InputFormatError, match=message):
        list(rec.read_scans([1]))


def test_not_a_recording(tmp_path):
    with pytest.raises(SourceError, match="does not exist"):
        RosRecording(tmp_path / "missing.mcap")
    junk = tmp_path / "junk.bag"
    junk.write_bytes(b"hello world, not a bag")
    with pytest.raises(SourceError, match=r"junk\.bag is neither an MCAP file nor a ROS1 bag"):
        RosRecording(junk)
    with pytest.raises(SourceError, match="without metadata.yaml"):
        RosRecording(tmp_path)


def test_summary_of_a_written_bag(kitti_bag):
    s = summarize_recording(kitti_bag)
    topics = {t["topic"]: t for t in s["topics"]}
    assert topics["/kitti/velo/pointcloud"]["count"] == N_FRAMES
    assert topics["/kitti/oxts/gps/fix"]["type"] == "sensor_msgs/msg/NavSatFix"
    assert s["uses"] == {
        "lidar": "/kitti/velo/pointcloud",
        "pose": "/kitti/oxts/gps/fix",
        "imu": "/kitti/oxts/imu",
        "tf": None,  # the poses come from NavSatFix + Imu; /tf is not needed
        "tf_static": "/tf_static",
    }
    assert s["pose"]["count"] == 5 and s["pose"]["heading_source"] == "ins"
    assert s["scan_pose_overlap_s"] > 0.3  # scans and poses share one clock
    assert [f["name"] for f in s["scan"]["fields"]] == ["x", "y", "z", "i"]
    assert s["scan"]["points_kept"] == 200 and s["scan"]["count"] == N_FRAMES


# -- the shared real recordings ---------------------------------------------------------------------
def test_real_kitti2mcap_matches_the_kitti_raw_files():
    mcap = shared_path("realdata", "mcap_ros2_kitti2mcap_drive0002_f0-2", "kitti_2011_09_26_drive_0002_f0-2.mcap")
    raw = shared_path("realdata", "kitti_raw_2011_09_26_drive_0002_f0-2", "2011_09_26")
    rec = RosRecording(mcap)
    np.testing.assert_array_equal(rec.scan_times_ns(), [1317042164317412000, 1317042164420553000, 1317042164523680000])
    track = rec.pose_track()
    assert len(track) == 3 and track.crs == LOCAL_CRS and track.heading_source == "ins"
    oxts = [np.loadtxt(raw / "2011_09_26_drive_0002_sync" / "oxts" / "data" / f"{k:010d}.txt") for k in range(3)]
    np.testing.assert_allclose(track.yaw_rad, [o[5] for o in oxts], atol=1e-9)  # /tf rotation is the OXTS attitude

    calib = {}
    for line in (raw / "calib_imu_to_velo.txt").read_text().splitlines():
        key, _, val = line.partition(":")
        if key in ("R", "T"):
            calib[key] = np.array(val.split(), float)
    r_vi, t_vi = calib["R"].reshape(3, 3), calib["T"]  # velo ← imu
    r_iv, t_iv = r_vi.T, -r_vi.T @ t_vi  # imu ← velo, what kitti2mcap writes as base_link → velodyne
    for scan in rec.read_scans([0, 2]):
        bin_file = raw / "2011_09_26_drive_0002_sync" / "velodyne_points" / "data" / f"{scan.index:010d}.bin"
        velo = np.fromfile(bin_file, np.float32).reshape(-1, 4)
        assert len(scan.points) == len(velo) == [121071, 120854, 120791][scan.index]
        np.testing.assert_allclose(scan.points[:, :3], to_ego(velo[:, :3], r_iv, t_iv), atol=2e-4)
        np.testing.assert_array_equal(scan.points[:, 3], velo[:, 3])
        ring = np.hypot(scan.points[:, 0], scan.points[:, 1])
        ground = scan.points[(ring > 5) & (ring < 15), 2]
        hist, edges = np.histogram(ground, bins=np.arange(-1, 1.01, 0.05))
        assert abs(edges[np.argmax(hist)]) < 0.15  # the road is near z = 0


def test_real_ouster_ros1_mcap_is_lidar_only():
    from mcap.reader import make_reader
    from mcap_ros1.decoder import DecoderFactory

    path = shared_path("realdata", "mcap_ros1_ouster_os1", "test.mcap")
    rec = RosRecording(path)
    assert rec.kind == "mcap-ros1" and rec.has_lidar and rec.lidar_topic == "/os1_cloud_node/points"
    message = r"test\.mcap has no usable pose .* so it is LiDAR-only; its topics are .*/os1_cloud_node/points \(Point"
    with pytest.raises(SourceError, match=message):
        rec.pose_track()
    assert not rec.has_poses
    np.testing.assert_array_equal(rec.scan_times_ns(), [1588075038629915872, 1588075038729033505])

    with path.open("rb") as f:  # independent decoding: structured numpy over the raw data
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        clouds = [m.decoded_message for m in reader.iter_decoded_messages(topics=["/os1_cloud_node/points"])]
    names = ["x", "y", "z", "intensity"]
    dt = np.dtype({"names": names, "formats": ["<f4"] * 4, "offsets": [0, 4, 8, 16], "itemsize": 48})
    for scan, msg in zip(rec.read_scans([0, 1]), clouds):
        assert (msg.height, msg.width, msg.point_step) == (64, 2048, 48)
        a = np.frombuffer(msg.data, dt)
        hit = (a["x"] != 0) | (a["y"] != 0) | (a["z"] != 0)
        assert len(scan.points) == hit.sum() == [45716, 45809][scan.index]
        # os1_sensor ← os1_lidar is a 180° yaw and 36 mm up: ego = (y_l, -x_l, z_l + 1.73)
        want = np.column_stack([a["y"][hit], -a["x"][hit], a["z"][hit] + 1.73])
        np.testing.assert_allclose(scan.points[:, :3], want, atol=1e-5)
        np.testing.assert_allclose(scan.points[:, 3], np.clip(a["intensity"][hit] / 1000.0, 0, 1), rtol=1e-6)
    notes = rec.info.notes
    assert notes["intensity"]["sensor"] == "ouster" and notes["intensity"]["max"] == 1000.0
    assert notes["lidar_extrinsics"]["os1_lidar"]["vehicle_frame"] == "os1_sensor"
    assert notes["lidar_only"].startswith("no pose: no sensor_msgs/NavSatFix")


def test_real_husky_bag_gnss_imu_odometry():
    path = shared_path("realdata", "ros1_husky_imu_odom_navsatfix", "test1.bag")
    rec = RosRecording(path)
    assert rec.kind == "rosbag1" and not rec.has_lidar
    track = rec.pose_track()
    assert len(track) == 989 and track.crs == "EPSG:32619"
    assert track.heading_source == "track" and "from vertical" in track.meta["heading"]  # the IMU is mounted y-up
    with AnyReader([path]) as r:
        conn = next(c for c in r.connections if c.topic == "/fix")
        first = r.deserialize(next(r.messages([conn]))[2], conn.msgtype)
    np.testing.assert_allclose(track.latlon[0], [first.latitude, first.longitude])
    assert 42.3757 < track.latlon[:, 0].min() and track.latlon[:, 0].max() < 42.3772

    odo = RosRecording(path, pose_topic="/husky_velocity_controller/odom").pose_track()
    assert len(odo) == 3952 and odo.crs == LOCAL_CRS and odo.heading_source == "ins"
    with pytest.raises(SourceError, match=r"test1\.bag has no sensor_msgs/PointCloud2 .*/imu/data \(Imu, 11865\)"):
        rec.read_scans([0])

    s = summarize_recording(path)
    counts = {t["topic"]: t["count"] for t in s["topics"]}
    assert counts == {"/fix": 989, "/husky_velocity_controller/odom": 3952, "/imu/data": 11865}
    assert s["uses"]["pose"] == "/fix" and s["scan"]["count"] == 0
    assert "no sensor_msgs/PointCloud2" in s["scan"]["error"]
    assert round(s["duration_s"]) == 395


# -- reading cost: one metadata pass; scans read where they are, once ----------------------------------
BIG = [RNG.normal(0, 20, (65_000, 4)).astype(np.float32) for _ in range(N_FRAMES)]  # 1 MB clouds


def big_kitti_messages(shuffle: bool = False):
    """kitti2bag_messages(TS2) with 1 MB clouds, so that with 128 kB chunks every chunk ends with one scan
    after the GNSS, IMU and tf messages logged before it (the layout of ``synth.ros_writers.write_mcap``).
    ``shuffle``: written out of log-time order, two scans sharing a log time."""
    msgs, k = [], 0
    for topic, t_log, msg in kitti2bag_messages(TS2):
        if topic == "/kitti/velo/pointcloud":
            stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
            msg = xyzi_cloud(TS2, stamp, "velo_link", BIG[k])
            k += 1
        msgs.append((topic, t_log, msg))
    if shuffle:
        scans = [i for i, m in enumerate(msgs) if m[0] == "/kitti/velo/pointcloud"]
        msgs[scans[3]] = (msgs[scans[3]][0], msgs[scans[2]][1], msgs[scans[3]][2])  # a log-time tie
        msgs[scans[1]] = (msgs[scans[1]][0], msgs[scans[4]][1] + 7, msgs[scans[1]][2])  # logged late
        msgs = [msgs[i] for i in np.random.default_rng(8).permutation(len(msgs))]
    return msgs


def write_mcap_plain(path: Path, messages, chunk_size: int, compression: str = "zstd", index: str = "all") -> Path:
    """ROS 2 MCAP with the plain mcap writer (chunk compression and index records chosen)."""
    from mcap.writer import CompressionType, IndexType, Writer

    index_types = {"all": IndexType.ALL, "chunk": IndexType.CHUNK}[index]
    with path.open("wb") as f:
        w = Writer(f, chunk_size=chunk_size, compression=getattr(CompressionType, compression.upper()), index_types=index_types)
        w.start(profile="ros2", library="topotraj-tests")
        ids, schemas = {}, {}
        for topic, t_log, msg in messages:
            typ = msg.__msgtype__
            if typ not in schemas:
                schemas[typ] = w.register_schema(typ, "ros2msg", TS2.generate_msgdef(typ, ros_version=2)[0].encode())
            if topic not in ids:
                ids[topic] = w.register_channel(topic, "cdr", schemas[typ])
            w.add_message(ids[topic], t_log, bytes(TS2.serialize_cdr(msg, typ)), t_log)
        w.finish()
    return path


@pytest.fixture(scope="module")
def chunked_mcap(tmp_path_factory) -> Path:
    return write_mcap_ros2(tmp_path_factory.mktemp("chunked") / "drive.mcap", big_kitti_messages(), chunk_size=1 << 17)


@pytest.fixture
def chunk_readers(monkeypatch):
    """Every McapChunks made while the test runs (one per pass or scan reader), to read their stats."""
    from topotraj.toolkit.sources.ros import mcap_chunks

    made = []
    init = mcap_chunks.McapChunks.__init__

    def spy(self, *a, **kw):
        init(self, *a, **kw)
        made.append(self)

    monkeypatch.setattr(mcap_chunks.McapChunks, "__init__", spy)
    return made


def generic_reading(monkeypatch):
    """Read MCAP files only through rosbags / the mcap reader, topic by topic in log-time order, as before
    the direct chunk path existed (the reference the direct path must match)."""
    from topotraj.toolkit.sources.ros import backend

    monkeypatch.setattr(backend.RosbagsBackend, "_mcap_chunks", lambda self: None)
    monkeypatch.setattr(backend.McapBackend, "_mcap_chunks", lambda self: None)


def read_everything(path: Path, **kw) -> dict:
    rec = RosRecording(path, **kw)
    track = rec.pose_track()
    times = rec.scan_times_ns()
    scans = list(rec.read_scans(np.arange(len(times))))
    return {
        "track": {k: getattr(track, k) for k in ("t_ns", "xy", "yaw_rad", "latlon", "alt_m", "frame_index")},
        "meta": track.meta,
        "times": times,
        "frames": rec._index().frames,
        "scans": [(s.index, s.t_ns, s.points) for s in scans],
        "vehicle": rec.vehicle_frame(),
        "notes": {k: v for k, v in rec.info.notes.items() if k != "format"},
    }


def assert_same_reading(a: dict, b: dict) -> None:
    for k, v in a["track"].items():
        np.testing.assert_array_equal(v, b["track"][k], err_msg=k)
    np.testing.assert_array_equal(a["times"], b["times"])
    assert a["meta"] == b["meta"] and a["frames"] == b["frames"] and a["vehicle"] == b["vehicle"]
    assert [s[:2] for s in a["scans"]] == [s[:2] for s in b["scans"]]
    for sa, sb in zip(a["scans"], b["scans"]):
        np.testing.assert_array_equal(sa[2], sb[2])
    assert a["notes"] == b["notes"]


def test_indexed_mcap_metadata_is_one_pass_decompressing_each_chunk_once_in_part(chunked_mcap, chunk_readers):
    from mcap.reader import make_reader

    with chunked_mcap.open("rb") as f:
        chunks = make_reader(f).get_summary().chunk_indexes
    assert len(chunks) == N_FRAMES + 1  # the first chunk ends with scan 0, the others with one scan each
    total = sum(c.uncompressed_size for c in chunks)

    rec = RosRecording(chunked_mcap)
    assert len(rec.pose_track()) == 5 and len(rec.scan_times_ns()) == N_FRAMES
    rec.vehicle_frame()
    assert rec._passes == 1 and len(chunk_readers) == 1
    stats = chunk_readers[0].stats
    assert stats["chunks_read_in_part"] <= len(chunks) and stats["chunks_read_whole"] == 0
    assert stats["bytes_decompressed"] < total / 3  # GNSS, IMU, tf and scan headers, not most of the points

    got = [s.index for block in ([0, 2], [3], [5]) for s in rec.read_scans(block)]
    assert got == [0, 2, 3, 5]
    assert rec._passes == 1 and len(chunk_readers) == 2  # one reader kept open across the calls
    assert chunk_readers[1].stats["chunks_read_whole"] == 4  # exactly the chunks of the scans asked for
    assert next(rec.read_scans([5])).index == 5 and chunk_readers[1].stats["chunks_read_whole"] == 4  # kept
    rec.close()
    assert rec._scan_be is None and next(rec.read_scans([1])).index == 1  # reopens after close


def test_direct_mcap_reading_matches_reading_through_rosbags_and_mcap(chunked_mcap, tmp_path, monkeypatch):
    shuffled = write_mcap_ros2(tmp_path / "shuffled.mcap", big_kitti_messages(shuffle=True), chunk_size=1 << 17)
    ros1 = write_mcap_ros1(tmp_path / "ros1.mcap", ros1_mcap_messages())
    lz4 = write_mcap_plain(tmp_path / "lz4.mcap", big_kitti_messages(), 1 << 15, "lz4")
    plain = write_mcap_plain(tmp_path / "none.mcap", big_kitti_messages(shuffle=True), 1 << 15, "none")
    cases = [
        (chunked_mcap, {}),
        (shuffled, {}),
        (shuffled, {"pose_topic": "/tf"}),
        (ros1, {}),
        (lz4, {}),
        (plain, {"frame": "base_link"}),
    ]
    direct = [read_everything(p, **kw) for p, kw in cases]
    generic_reading(monkeypatch)
    for (p, kw), got in zip(cases, direct):
        assert_same_reading(got, read_everything(p, **kw))

    # and the order is the log-time order of an independent reader (stable for equal log times)
    with AnyReader([shuffled]) as r:
        conns = [c for c in r.connections if c.topic == "/kitti/velo/pointcloud"]
        stamps = [r.deserialize(raw, c.msgtype).header.stamp for c, _, raw in r.messages(conns)]
    assert direct[1]["times"].tolist() == [s.sec * 1_000_000_000 + s.nanosec for s in stamps]
    assert direct[1]["times"].tolist() != sorted(direct[1]["times"].tolist())  # scan 1 was logged late


def test_bag_metadata_is_one_pass_and_scans_stream_once_across_calls(kitti_bag, monkeypatch):
    from topotraj.toolkit.sources.ros import backend

    calls, lidar_yields = [], [0]
    messages = backend.RosbagsBackend.messages

    def counting(self, topics, *a, **kw):
        topics = list(topics)
        calls.append(sorted(topics))
        for raw in messages(self, topics, *a, **kw):
            lidar_yields[0] += raw.topic == "/kitti/velo/pointcloud"
            yield raw

    monkeypatch.setattr(backend.RosbagsBackend, "messages", counting)
    opens = [0]
    reopen = backend.RosbagsBackend.reopen
    monkeypatch.setattr(backend.RosbagsBackend, "reopen", lambda self: (opens.__setitem__(0, opens[0] + 1), reopen(self))[1])

    rec = RosRecording(kitti_bag)
    rec.pose_track()
    rec.scan_times_ns()
    rec.vehicle_frame()
    assert len(calls) == 1 and opens[0] == 1 and rec._passes == 1
    assert set(calls[0]) == {"/kitti/velo/pointcloud", "/kitti/oxts/gps/fix", "/kitti/oxts/imu", "/tf_static"}
    lidar_yields[0] = 0
    got = [s.index for block in ([0, 1], [2, 3], [4, 5]) for s in rec.read_scans(block)]
    assert got == list(range(N_FRAMES))
    assert len(calls) == 2 and opens[0] == 2 and lidar_yields[0] == N_FRAMES  # one forward read, each scan once
    assert next(rec.read_scans([1])).index == 1 and len(calls) == 3  # going back starts a new read


@pytest.mark.parametrize("storage", ["sqlite3", "mcap"])
def test_ros2_bag_folder_passes(tmp_path, storage):
    rec = RosRecording(write_ros2_bag(tmp_path / "bag", ros2_bag_messages(all_fix_lost=False), storage))
    rec.pose_track()
    if storage == "sqlite3":  # one query per topic: the pose does not read the clouds
        assert rec._scan_index is None
    else:  # one pass, and the folder's single .mcap file is read by location
        assert rec._passes == 1 and rec._scan_index is not None and rec._scan_index.locs is not None
    assert len(rec.scan_times_ns()) == 4


def test_corrupt_scan_chunk_fails_its_crc_when_the_scan_is_read(tmp_path):
    path = write_mcap_plain(tmp_path / "crc.mcap", big_kitti_messages(), 1 << 17, "none")
    data = bytearray(path.read_bytes())
    at = data.find(BIG[2][50_000:50_002].tobytes())  # inside scan 2's points, which the metadata pass does not read
    assert at > 0
    data[at] ^= 0xFF
    path.write_bytes(bytes(data))
    rec = RosRecording(path)
    assert len(rec.pose_track()) == 5 and len(rec.scan_times_ns()) == N_FRAMES
    assert next(rec.read_scans([1])).index == 1
    with pytest.raises(SourceError, match=r"crc\.mcap: reading a /kitti/velo/pointcloud message .*fails its CRC.*corrupt"):
        next(rec.read_scans([2]))


def test_long_frame_id_beyond_the_header_prefix_is_read_in_full(tmp_path):
    from topotraj.toolkit.sources.ros.backend import header_stamp
    from topotraj.toolkit.sources.ros.mcap_chunks import HEAD_BYTES

    frame = "lidar_" + "x" * 300
    msgs = [("/points", T2 + k * DT, xyzi_cloud(TS2, T2 + k * DT + 7, frame, BIG[k][:5000])) for k in range(3)]
    rec = RosRecording(write_mcap_plain(tmp_path / "long.mcap", msgs, 1 << 20))
    np.testing.assert_array_equal(rec.scan_times_ns(), [T2 + k * DT + 7 for k in range(3)])
    assert rec._index().frames == [frame] * 3 and rec._index().locs is not None
    raw = bytes(TS2.serialize_cdr(msgs[0][2], "sensor_msgs/msg/PointCloud2"))
    assert header_stamp(raw, "cdr") == (T2 + 7, frame)
    with pytest.raises(IndexError):
        header_stamp(raw[:HEAD_BYTES], "cdr")  # a prefix that cuts the frame_id is not read as a shorter name


def test_mcap_with_chunk_index_but_no_message_indexes_is_read(tmp_path):
    path = write_mcap_plain(tmp_path / "chunkonly.mcap", big_kitti_messages(), 1 << 17, index="chunk")
    want = read_everything(write_mcap_plain(tmp_path / "all.mcap", big_kitti_messages(), 1 << 17))
    assert_same_reading(read_everything(path), want)  # rosbags alone reads no message of such a file
