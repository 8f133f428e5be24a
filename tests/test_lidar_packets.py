"""Raw LiDAR packets decoded to points (toolkit/sources/ros/packets/), against real recordings with ground truth.

``../shared/data/realdata/raw_lidar_packets/`` holds a VLP-16 and a Hesai XT32 ROS 2 bag with the cloud the nebula
driver decodes from the same packets (``<log time of the last message>.pcd``), and an Ouster ROS 1 bag with its
sensor metadata. Decoded scans are read through the public reader (``open_recording`` → ``read_scans``) and compared
with the driver's cloud moved to the ego frame by the same extrinsics computed independently
(:func:`~topotraj.toolkit.sources.ros.transforms.lidar_extrinsics`).
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import run_cli, shared_path

from topotraj.toolkit.errors import SourceError
from topotraj.toolkit.sources import SourceOptions, open_recording
from topotraj.toolkit.sources.ros.transforms import lidar_extrinsics

PACKETS = ("realdata", "raw_lidar_packets")
VLP16 = (*PACKETS, "velodyne_vlp16_nebula")
XT32 = (*PACKETS, "hesai_xt32_nebula")
OUSTER = (*PACKETS, "ouster_os_512x10", "512x10_raw.bag")


def need(module: str, extra: str) -> None:
    pytest.importorskip(module, reason=f"needs {module} ({extra}, installed by `make setup`)")


# -- helpers: the driver's PCD, nearest neighbours, the ego transform --------------------------------------
PCD_TYPES = {("F", "4"): "f4", ("F", "8"): "f8", ("U", "1"): "u1", ("U", "2"): "u2", ("U", "4"): "u4", ("I", "4"): "i4"}


def read_pcd(path: Path) -> np.ndarray:
    """A binary PCD v0.7 file (as nebula writes them) as a structured array; refuses other encodings."""
    raw = path.read_bytes()
    end = raw.index(b"\nDATA ") + 1
    line_end = raw.index(b"\n", end)
    header = {ln.split()[0]: ln.split()[1:] for ln in raw[:end].decode().splitlines() if ln and not ln.startswith("#")}
    data = raw[end:line_end].decode().split()[1]
    assert data == "binary", f"{path}: DATA {data}, this reader handles binary"
    dtype = np.dtype([(n, "<" + PCD_TYPES[(t, s)]) for n, t, s in zip(header["FIELDS"], header["TYPE"], header["SIZE"])])
    return np.frombuffer(raw[line_end + 1 :], dtype, count=int(header["POINTS"][0]))


def nearest(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """For each row of ``a`` (N, 3) the distance to the nearest row of ``b`` (M, 3), brute force in blocks."""
    a, b = a.astype(np.float64), b.astype(np.float64)
    bb = (b * b).sum(1)
    out = np.empty(len(a))
    for s in range(0, len(a), 256):
        blk = a[s : s + 256]
        d2 = (blk * blk).sum(1)[:, None] + bb[None, :] - 2.0 * blk @ b.T
        out[s : s + 256] = np.sqrt(np.maximum(d2.min(1), 0.0))
    return out


def to_ego(xyz: np.ndarray, frame: str, height: float = 1.73) -> np.ndarray:
    """Sensor-frame points (x forward, y left) in the ego frame of a recording without /tf_static (KITTI mounting)."""
    tf, _ = lidar_extrinsics(frame, None, None, height)
    return xyz @ tf[:3, :3].T + tf[:3, 3]


def bag_folder(parts: tuple[str, ...]) -> tuple[Path, Path]:
    root = shared_path(*parts)
    return next(p for p in root.iterdir() if p.is_dir()), next(root.glob("*.pcd"))


def last_scan(rec) -> tuple[int, np.ndarray]:
    t = rec.scan_times_ns()
    scan = next(rec.read_scans([len(t) - 1]))
    return len(t), scan.points


# -- Velodyne -------------------------------------------------------------------------------------------------------
def test_vlp16_packets_decode_to_the_nebula_cloud():
    need("velodyne_decoder", "topotraj[velodyne]")
    bag, pcd = bag_folder(VLP16)
    with open_recording(bag) as rec:
        assert rec.lidar_topic == "/velodyne_packets"
        n, pts = last_scan(rec)  # the .pcd is named after the last message's log time
        note = rec.info.notes["lidar_packets"]
    assert n == 4
    assert note["model"] == "VLP16" and note["model_source"] == "packets" and note["return_mode"] == "BOTH"
    gt = read_pcd(pcd)
    truth = to_ego(np.column_stack([gt["x"], gt["y"], gt["z"]]), "velodyne")
    assert abs(len(pts) - len(truth)) <= 0.01 * len(truth)  # 14816 vs 14831: the driver's range limits differ a little
    d = nearest(pts[::10, :3], truth)
    assert np.median(d) < 0.015 and np.percentile(d, 99) < 0.05, (np.median(d), np.percentile(d, 99))
    back = nearest(truth[::10], pts[:, :3])
    assert np.median(back) < 0.015 and np.percentile(back, 99) < 0.05
    assert 0.0 <= pts[:, 3].min() and pts[:, 3].max() <= 1.0 and pts[:, 3].max() > 0.2  # 0–255 mapped to 0–1


def test_vlp16_model_flag_and_a_wrong_model():
    need("velodyne_decoder", "topotraj[velodyne]")
    bag, _ = bag_folder(VLP16)
    with open_recording(bag) as rec:
        _, auto = last_scan(rec)
    with open_recording(bag, SourceOptions(lidar_model="vlp-16")) as rec:
        _, flagged = last_scan(rec)
        assert rec.info.notes["lidar_packets"]["model_source"] == "--lidar-model"
    np.testing.assert_array_equal(auto, flagged)
    with open_recording(bag, SourceOptions(lidar_model="HDL-32E")) as rec:
        with pytest.raises(
            SourceError, match=r"/velodyne_packets: velodyne-decoder cannot decode these packets .*--lidar-model HDL-32E"
        ):
            last_scan(rec)
    with open_recording(bag, SourceOptions(lidar_model="VLP-99")) as rec:
        with pytest.raises(SourceError, match=r"--lidar-model 'VLP-99' is not a Velodyne model .* VLP16"):
            last_scan(rec)


def test_ros1_velodyne_scan_reads_as_the_ros2_bag(tmp_path):
    """The same real packets re-recorded with rosbags' ROS 1 writer (type name ``velodyne_msgs/VelodyneScan``)."""
    need("velodyne_decoder", "topotraj[velodyne]")
    from rosbags.highlevel import AnyReader
    from rosbags.rosbag1 import Writer

    from topotraj.toolkit.sources.ros.packets.msgs import _typestore, deserialize

    bag, _ = bag_folder(VLP16)
    ros1 = _typestore("ros1")
    out = tmp_path / "vlp16.bag"
    with AnyReader([bag], default_typestore=_typestore("cdr")) as r, Writer(out) as w:
        conn = w.add_connection("/velodyne_packets", "velodyne_msgs/msg/VelodyneScan", typestore=ros1)
        for c, t, raw in r.messages():
            msg = deserialize(raw, c.msgtype, "cdr", "test")
            header = ros1.types["std_msgs/msg/Header"](seq=0, stamp=msg.header.stamp, frame_id=msg.header.frame_id)
            scan = ros1.types["velodyne_msgs/msg/VelodyneScan"](header=header, packets=msg.packets)
            w.write(conn, t, ros1.serialize_ros1(scan, "velodyne_msgs/msg/VelodyneScan"))
    with open_recording(bag) as rec2, open_recording(out) as rec1:
        assert rec1.kind == "rosbag1" and rec1.topics["/velodyne_packets"].msgtype == "velodyne_msgs/msg/VelodyneScan"
        np.testing.assert_array_equal(rec1.scan_times_ns(), rec2.scan_times_ns())
        for a, b in zip(rec1.read_scans([0, 3]), rec2.read_scans([0, 3])):
            np.testing.assert_array_equal(a.points, b.points)


def test_packets_without_their_decoder_are_refused_in_one_line(monkeypatch):
    bag, _ = bag_folder(VLP16)
    monkeypatch.setitem(sys.modules, "velodyne_decoder", None)  # as if topotraj[velodyne] were not installed
    with open_recording(bag) as rec:
        assert rec.has_lidar and not rec.info.notes["lidar_packets"]["decoded"]
        with pytest.raises(SourceError) as e:
            last_scan(rec)
    msg = str(e.value)
    assert "/velodyne_packets holds raw Velodyne packets" in msg and "pip install 'topotraj[velodyne]'" in msg
    assert "\n" not in msg


# -- Hesai ----------------------------------------------------------------------------------------------------------
def test_xt32_packets_decode_to_the_nebula_cloud():
    need("hydra4", "topotraj[hesai]")
    bag, pcd = bag_folder(XT32)
    with open_recording(bag) as rec:
        assert rec.lidar_topic == "/pandar_packets"
        n, pts = last_scan(rec)
        note = rec.info.notes["lidar_packets"]
    assert n == 4 and note["model"] == "PandarXT32" and note["protocol"] == "6.1"
    gt = read_pcd(pcd)
    # nebula's cloud is in Hesai's native frame (x right, y forward); the ROS sensor frame is x forward, y left.
    truth = to_ego(np.column_stack([gt["y"], -gt["x"], gt["z"]]), "hesai")
    # hydra4 keeps one return per dual-return firing, nebula also the differing second return (≈3.5 % here).
    assert 0.95 * len(truth) <= len(pts) <= len(truth), (len(pts), len(truth))
    d = nearest(pts[::100, :3], truth)
    assert np.percentile(d, 99) < 1e-4, np.percentile(d, 99)  # every decoded point is one of the driver's
    back = nearest(truth[::100], pts[:, :3])
    assert np.median(back) < 1e-4 and np.mean(back < 1e-3) > 0.95


def test_hesai_packets_of_another_model_are_refused():
    need("hydra4", "topotraj[hesai]")
    from rosbags.highlevel import AnyReader

    from topotraj.toolkit.sources.ros.packets.hesai import HesaiDecoder
    from topotraj.toolkit.sources.ros.packets.msgs import _typestore, deserialize

    bag, _ = bag_folder(XT32)
    with AnyReader([bag], default_typestore=_typestore("cdr")) as r:
        c, _, raw = next(iter(r.messages()))
        msg = deserialize(raw, c.msgtype, "cdr", "test")
    data = msg.packets[0].data.copy()
    data[2:4] = (4, 3)  # the protocol version of a Pandar64's packets
    msg.packets[0].data = data
    with pytest.raises(
        SourceError, match=r"/pandar_packets: raw Hesai packets of UDP protocol 4\.3 cannot be decoded here .*PointCloud2"
    ):
        HesaiDecoder("/pandar_packets", c.msgtype).decode(msg)


# -- Ouster ---------------------------------------------------------------------------------------------------------
def test_ouster_packets_batch_into_one_plausible_scan():
    need("ouster.sdk.core", "ouster-sdk, `pip install --no-deps ouster-sdk==1.0.1`")
    bag = shared_path(*OUSTER)
    with open_recording(bag) as rec:
        assert rec.lidar_topic == "/os_node0/lidar_packets"  # not the imu_packets of the same type
        n, pts = last_scan(rec)
        note = rec.info.notes["lidar_packets"]
    assert n == 1  # 32 packets × 16 columns = one 512-column frame
    assert (note["model"], note["lidar_mode"], note["columns_per_frame"], note["pixels_per_column"]) == (
        "OS-0-128",
        "512x10",
        512,
        128,
    )
    assert len(note["beam_altitude_angles_deg"]) == 128  # the sensor metadata goes to the notes (the store's attributes)
    xyz = pts[:, :3] - np.array([0.0, 0.0, 1.73])  # back to the sensor frame's height (the rotation keeps lengths)
    r = np.linalg.norm(xyz, axis=1)
    assert 10_000 < len(pts) <= 512 * 128 and r.min() > 0.0 and r.max() < 55.0  # OS0: 50 m maximum range
    # A floor below the sensor: the fullest 5 cm layer under it is a level plane.
    z = xyz[:, 2]
    hist, edges = np.histogram(z[z < -0.2], bins=np.arange(-3.0, -0.2, 0.05))
    lo = edges[int(np.argmax(hist))]
    band = xyz[(z > lo - 0.05) & (z < lo + 0.1)]
    a = np.column_stack([band[:, 0], band[:, 1], np.ones(len(band))])
    (sx, sy, c), *_ = np.linalg.lstsq(a, band[:, 2], rcond=None)
    resid = band[:, 2] - a @ np.array([sx, sy, c])
    assert len(band) > 1000 and -1.5 < c < -0.3, (len(band), c)
    assert np.degrees(np.arctan(np.hypot(sx, sy))) < 3.0 and np.sqrt(np.mean(resid**2)) < 0.03


def test_ouster_scan_is_what_ouster_sdk_makes_of_the_packets():
    """ouster-sdk's own path over the bag (rosbags reader, FrameBatcher, XYZLut) gives the points ingest stores."""
    need("ouster.sdk.core", "ouster-sdk, `pip install --no-deps ouster-sdk==1.0.1`")
    import ouster.sdk.core as core
    from rosbags.highlevel import AnyReader

    bag = shared_path(*OUSTER)
    with AnyReader([bag]) as r:
        meta = next(r.deserialize(raw, c.msgtype).data for c, _, raw in r.messages() if c.topic == "/os_node0/metadata")
        bufs = [r.deserialize(raw, c.msgtype).buf for c, _, raw in r.messages() if c.topic == "/os_node0/lidar_packets"]
    info = core.SensorInfo(meta)
    fmt = core.PacketFormat(info)
    batcher, frame = core.FrameBatcher(info), core.LidarFrame(info)
    for b in bufs:
        p = core.LidarPacket(fmt)
        p.buf[:] = b
        batcher.batch(p, frame)
    assert frame.complete()
    valid = frame.field(core.ChanField.RANGE) > 0
    expect = to_ego(core.XYZLut(info)(frame)[valid], "os_sensor")
    refl = frame.field(core.ChanField.REFLECTIVITY)[valid] / 255.0  # this profile (RNG15_RFL8_NIR8) has no SIGNAL
    with open_recording(bag) as rec:
        _, pts = last_scan(rec)
    np.testing.assert_allclose(pts[:, :3], expect, atol=1e-5)
    np.testing.assert_allclose(pts[:, 3], refl, atol=1e-6)


# -- the CLI ----------------------------------------------------------------------------------------------------------
def test_inspect_names_the_packet_topic_and_its_decoder():
    need("velodyne_decoder", "topotraj[velodyne]")
    bag, _ = bag_folder(VLP16)
    run = run_cli("inspect", str(bag))
    assert run.returncode == 0, run.stderr
    text = " ".join(run.stdout.split())
    assert (
        "packets: /velodyne_packets holds raw Velodyne packets (velodyne_msgs/msg/VelodyneScan), decoded to points with velodyne-decoder"
        in text
    )


def test_ingest_of_packets_without_poses_says_so(tmp_path):
    need("velodyne_decoder", "topotraj[velodyne]")
    bag, _ = bag_folder(VLP16)
    run = run_cli("ingest", str(bag), "--out", str(tmp_path / "out"), "--engine", "local")
    text = " ".join((run.stdout + run.stderr).split())
    assert "has no usable pose" in text and "LiDAR-only" in text, text
    assert "Traceback" not in text


# -- topic choice and missing metadata, on the real packets re-recorded with rosbags' ROS 1 writer --------------------
def rerecord_ouster(out: Path, keep_metadata: bool) -> Path:
    from rosbags.highlevel import AnyReader
    from rosbags.rosbag1 import Writer

    src = shared_path(*OUSTER)
    with AnyReader([src]) as r, Writer(out) as w:
        conns = {}
        for c, t, raw in r.messages():
            if c.topic.endswith("metadata") and not keep_metadata:
                continue
            if c.topic not in conns:
                conns[c.topic] = w.add_connection(c.topic, c.msgtype, typestore=r.typestore)
            w.write(conns[c.topic], t, raw)
    return out


def test_ouster_packets_without_metadata_are_refused(tmp_path):
    need("ouster.sdk.core", "ouster-sdk, `pip install --no-deps ouster-sdk==1.0.1`")
    bag = rerecord_ouster(tmp_path / "no_metadata.bag", keep_metadata=False)
    with open_recording(bag) as rec:
        assert rec.lidar_topic == "/os_node0/lidar_packets"
        with pytest.raises(SourceError) as e:
            rec.scan_times_ns()
    assert "/os_node0/lidar_packets holds raw Ouster packets" in str(e.value) and "metadata" in str(e.value)
    run = run_cli("inspect", str(bag))
    assert "not decoded" in " ".join(run.stdout.split()) and "Traceback" not in run.stdout + run.stderr


def test_lidar_topic_picks_packets_over_a_cloud(tmp_path):
    """A recording with the driver's cloud and its packets: the cloud by default, the packets by --lidar-topic."""
    need("velodyne_decoder", "topotraj[velodyne]")
    from rosbags.highlevel import AnyReader
    from rosbags.rosbag1 import Writer

    from topotraj.toolkit.sources.ros.packets.msgs import _typestore, deserialize

    bag, pcd = bag_folder(VLP16)
    gt = read_pcd(pcd)
    ros1 = _typestore("ros1")
    T = ros1.types
    xyzi = np.column_stack([gt["x"], gt["y"], gt["z"], gt["intensity"].astype(np.float32)]).astype(np.float32)
    fields = [
        T["sensor_msgs/msg/PointField"](name=n, offset=4 * k, datatype=7, count=1)
        for k, n in enumerate("x y z intensity".split())
    ]
    out = tmp_path / "both.bag"
    with AnyReader([bag], default_typestore=_typestore("cdr")) as r, Writer(out) as w:
        packets = w.add_connection("/velodyne_packets", "velodyne_msgs/msg/VelodyneScan", typestore=ros1)
        points = w.add_connection("/velodyne_points", "sensor_msgs/msg/PointCloud2", typestore=ros1)
        for c, t, raw in r.messages():
            msg = deserialize(raw, c.msgtype, "cdr", "test")
            header = T["std_msgs/msg/Header"](seq=0, stamp=msg.header.stamp, frame_id="velodyne")
            scan = T["velodyne_msgs/msg/VelodyneScan"](header=header, packets=msg.packets)
            w.write(packets, t, ros1.serialize_ros1(scan, "velodyne_msgs/msg/VelodyneScan"))
            cloud = T["sensor_msgs/msg/PointCloud2"](
                header=header, height=1, width=len(xyzi), fields=fields, is_bigendian=False, point_step=16,
                row_step=16 * len(xyzi), data=xyzi.view(np.uint8).reshape(-1), is_dense=True,
            )  # fmt: skip
            w.write(points, t, ros1.serialize_ros1(cloud, "sensor_msgs/msg/PointCloud2"))
    with open_recording(out, SourceOptions(lidar_model="VLP-16")) as rec:
        assert rec.lidar_topic == "/velodyne_points" and "lidar_packets" not in rec.info.notes
        assert (
            rec.info.notes["lidar_model"]
            == "--lidar-model VLP-16 not used: the LiDAR topic /velodyne_points is not raw Velodyne packets"
        )
    with open_recording(out, SourceOptions(lidar_topic="/velodyne_packets")) as rec:
        assert rec.lidar_topic == "/velodyne_packets" and rec.info.notes["lidar_packets"]["decoded"]
        _, pts = last_scan(rec)
    assert abs(len(pts) - len(gt)) <= 0.01 * len(gt)


def test_ros2_mcap_and_ouster_sensor_msgs_names(tmp_path):
    """The real packets re-recorded with rosbags' ROS 2 writer: VLP-16 scans in an MCAP bag folder (its indexed
    first pass reads only each scan's header), and the Ouster packets as ROS 2 ouster-ros names them."""
    need("velodyne_decoder", "topotraj[velodyne]")
    need("ouster.sdk.core", "ouster-sdk, `pip install --no-deps ouster-sdk==1.0.1`")
    from rosbags.highlevel import AnyReader
    from rosbags.rosbag2 import StoragePlugin, Writer

    from topotraj.toolkit.sources.ros.packets.msgs import _typestore

    cdr = _typestore("cdr")
    bag, _ = bag_folder(VLP16)
    out = tmp_path / "vlp16_mcap"
    with AnyReader([bag], default_typestore=cdr) as r, Writer(out, version=8, storage_plugin=StoragePlugin.MCAP) as w:
        conn = w.add_connection("/velodyne_packets", "velodyne_msgs/msg/VelodyneScan", typestore=cdr)
        for _, t, raw in r.messages():
            w.write(conn, t, raw)
    with open_recording(bag) as a, open_recording(out) as b:
        assert b.kind == "rosbag2-mcap"
        np.testing.assert_array_equal(a.scan_times_ns(), b.scan_times_ns())
        np.testing.assert_array_equal(last_scan(a)[1], last_scan(b)[1])

    src = shared_path(*OUSTER)
    out = tmp_path / "ouster_ros2"
    names = {
        "/os_node0/lidar_packets": "/ouster/lidar_packets",
        "/os_node0/imu_packets": "/ouster/imu_packets",
        "/os_node0/metadata": "/ouster/metadata",
    }
    with AnyReader([src]) as r, Writer(out, version=8) as w:
        conns = {}
        for c, t, raw in r.messages():
            msg = r.deserialize(raw, c.msgtype)
            typ = "std_msgs/msg/String" if c.topic.endswith("metadata") else "ouster_sensor_msgs/msg/PacketMsg"
            if c.topic not in conns:
                conns[c.topic] = w.add_connection(names[c.topic], typ, typestore=cdr)
            ros2 = cdr.types[typ](data=msg.data) if typ.startswith("std") else cdr.types[typ](buf=msg.buf)
            w.write(conns[c.topic], t, cdr.serialize_cdr(ros2, typ))
    with open_recording(src) as a, open_recording(out) as b:
        assert b.lidar_topic == "/ouster/lidar_packets" and b.info.notes["lidar_packets"]["metadata_topic"] == "/ouster/metadata"
        np.testing.assert_array_equal(last_scan(a)[1], last_scan(b)[1])
