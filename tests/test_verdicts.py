"""Every outcome says what it means: the training verdict of ``ingest`` and ``inspect RECORDING`` on recordings
written by the official writers (mcap, rosbags, the synth writers) and on the real recordings of ../shared/data;
``eval``/``label``/``train`` refusing zero samples with the reason; ROS 2 bags with topics whose message
definitions rosbags cannot read; ``--time-source log`` for scan and pose clocks that do not overlap."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from conftest import run_cli, shared_path
from test_ros_layouts import write_messages
from test_ros_sources import TS2, navsat, tf_msg, xyzi_cloud

from topotraj.toolkit.labels.samples import LabelParams
from topotraj.toolkit.verdict import RecordingFacts, Verdict, length_needed_m, raw_packet_reason, verdict

T0 = 1_700_000_000_000_000_000
DT = 100_000_000
LAT0, LON0 = 48.0, 11.0
M_PER_DEG_LAT = 111_200.0  # near 48° N, good to a few per cent for the distances below


def verdict_line(text: str) -> str:
    """The one "usable for training: …" line of a command's output (rich may wrap long lines: joined)."""
    flat = " ".join(text.split())
    i = flat.find("usable for training:")
    assert i >= 0, text
    return flat[i:]


def cloud_points(rng: np.random.Generator, planar: bool = False, n: int = 300) -> np.ndarray:
    """(n, 4) x, y, z, intensity in the sensor frame: a 3-D scene, or a 2-D scanner's points (z = 0)."""
    z = np.zeros(n) if planar else rng.uniform(-1.5, 3.0, n)
    return np.column_stack([rng.uniform(-30, 30, (n, 2)), z, rng.uniform(0, 1, n)]).astype(np.float32)


def drive_messages(metres: float, frames: int = 40, planar: bool = False, gnss: bool = True) -> list:
    """(topic, log time, message): a NavSatFix drive north over ``metres`` and a cloud per frame."""
    rng = np.random.default_rng(3)
    out: list = []
    for k in range(frames):
        t = T0 + k * DT
        if gnss:
            lat = LAT0 + metres * k / max(frames - 1, 1) / M_PER_DEG_LAT
            out.append(("/gps/fix", t, navsat(TS2, t, "base_link", lat, LON0)))
        out.append(("/points", t + 1, xyzi_cloud(TS2, t + 1, "base_link", cloud_points(rng, planar))))
    return out


def inspect_verdict(path: Path) -> str:
    run = run_cli("inspect", path)
    assert run.returncode == 0, run.stdout + run.stderr
    assert "Traceback" not in run.stderr
    return verdict_line(run.stdout)


# -- the rules themselves -------------------------------------------------------------------------------
GOOD = RecordingFacts(pose="/fix (navsatfix)", lidar="/points", keyframes=40, travel_m=80.0, labelled=True, samples=27)


@pytest.mark.parametrize(
    "change, says",
    [
        (dict(pose=None, no_pose="no NavSatFix"), "no pose source (no NavSatFix)"),
        (dict(lidar=None), "poses only / no LiDAR"),
        (dict(lidar_skipped=True), "--no-lidar"),
        (dict(labelled=False, samples=None), "no map given, so it is unlabelled: pass --map MAP"),
        (dict(keyframes=5, samples=0), "too short for past + future: 5 keyframes, 80.0 m of travel; a sample needs 12"),
        (dict(keyframes=1, samples=0, duration_s=60.0), "the vehicle is stationary: in 60 s it never moves 2 m"),
        (dict(keyframes=1, samples=0, duration_s=0.2), "too short for past + future: 1 keyframe, 80.0 m"),
        (dict(lidar=None, laser_scans=("/scan",)), "a 2-D laser scan (LaserScan on /scan) rather than a 3-D point cloud"),
        (dict(planar="every point of /points lies within 0.0 cm of one plane"), "a 2-D laser scan rather than a 3-D"),
        (dict(sensor_transform="/tf cloud→radar is constant"), "a sensor-to-sensor transform"),
        (
            dict(lidar=None, packets=(("/p", "velodyne_msgs/msg/VelodyneScan"),)),
            "not decoded; decoding needs velodyne-decoder (pip install 'topotraj[velodyne]')",
        ),
        (dict(clocks="the scan and pose clocks do not overlap"), "pass --time-source log"),
        (dict(samples=0, drops={"samples_without_scan": 9}), "no sample was labelled (9 keyframes without a LiDAR scan)"),
    ],
)
def test_each_rule_says_why_in_one_reason(change, says):
    assert verdict(GOOD) == Verdict(True, [], None) and verdict(GOOD).line() == "usable for training: yes"
    v = verdict(replace(GOOD, **change))
    assert not v.usable and len(v.reasons) == 1 and says in v.reasons[0], v.reasons
    assert v.line().startswith("usable for training: no, because ")


def test_the_length_needed_comes_from_the_label_parameters():
    p = LabelParams(keyframe_spacing_m=3.0, num_future=6, min_past=2, num_past=4, include_current=False)
    assert length_needed_m(p) == (2 + 1 + 6 - 1) * 3.0  # two past, the current one, six future, 3 m apart
    v = verdict(replace(GOOD, keyframes=4, params=p))
    assert "a sample needs 9 keyframes 3 m apart (2 past, 6 future), at least 24 m of travel" in v.reasons[0]
    assert verdict(replace(GOOD, labelled=None, samples=None)).line() == (
        "usable for training: yes (ingest it with --map MAP to label it)"
    )


@pytest.mark.parametrize(
    "msgtype, extra",
    [
        ("velodyne_msgs/msg/VelodyneScan", "pip install 'topotraj[velodyne]'"),
        ("pandar_msgs/msg/PandarScan", "pip install 'topotraj[hesai]'"),
        ("ouster_ros/msg/PacketMsg", "pip install --no-deps 'ouster-sdk==1.0.1'"),
    ],
)
def test_raw_packet_types_name_the_extra_that_decodes_them(msgtype, extra):
    assert raw_packet_reason(msgtype).endswith(f"({extra})")  # type: ignore[union-attr]
    assert raw_packet_reason("sensor_msgs/msg/PointCloud2") is None


# -- real recordings from ../shared/data ---------------------------------------------------------------------
REAL = "realdata"


@pytest.mark.parametrize(
    "parts, says",
    [
        (("raw_lidar_packets", "velodyne_vlp16_nebula", "1673400471837873222"), ["no pose source"]),
        (("raw_lidar_packets", "hesai_xt32_nebula", "1673400677802009732"), ["no pose source"]),
        (("raw_lidar_packets", "ouster_os_512x10", "512x10_raw.bag"), ["no pose source"]),
        (("mcap_ros1_ouster_os1", "test.mcap"), ["no pose source"]),
        (("mcap_ros2_kitti2mcap_drive0002_f0-2", "kitti_2011_09_26_drive_0002_f0-2.mcap"), ["too short for past + future"]),
    ],
    ids=["velodyne-packets", "hesai-packets", "ouster-packets", "ouster-mcap", "kitti2mcap"],
)
def test_real_recordings_get_their_verdict_from_inspect(parts, says):
    line = inspect_verdict(shared_path(REAL, *parts))
    assert line.startswith("usable for training: no, because")
    for s in says:
        assert s in line, line
    assert "packets" not in line, line  # raw packets are decoded (tests/test_lidar_packets.py): only the pose lacks


def test_inspect_prints_a_header_and_a_topic_table_like_ros2_bag_info_and_the_verdict():
    """The real Husky bag: GNSS, IMU and wheel odometry, no LiDAR."""
    bag = shared_path(REAL, "ros1_husky_imu_odom_navsatfix", "test1.bag")
    out = run_cli("inspect", bag).stdout
    assert verdict_line(out).startswith("usable for training: no, because poses only / no LiDAR")
    for key in (
        "path:",
        "format:   rosbag1",
        "duration: 395.307 s",
        "start:    2015-05-21 19:11:38.025",
        "size:",
        "messages: 16806",
    ):
        assert key in out, out
    rows = {line.split("│")[1].strip(): line for line in out.splitlines() if line.count("│") > 5}
    assert "poses" in rows["/fix"] and "unused" in rows["/imu/data"]
    rate = float(rows["/imu/data"].split("│")[4])  # 11865 messages over 395.28 s
    assert abs(rate - 11864 / 395.28) < 0.1


def test_inspect_json_is_the_summary_with_the_verdict():
    bag = shared_path(REAL, "raw_lidar_packets", "velodyne_vlp16_nebula", "1673400471837873222")
    run = run_cli("inspect", bag, "--json")
    assert run.returncode == 0, run.stderr
    blob = json.loads(run.stdout)
    assert blob["format"] == "rosbag2-sqlite3" and blob["topics"][0]["type"] == "velodyne_msgs/msg/VelodyneScan"
    assert blob["topics"][0]["count"] == 4 and blob["topics"][0]["rate_hz"] == pytest.approx(10.0, abs=0.1)
    assert blob["verdict"]["usable"] is False and any("no pose source" in r for r in blob["verdict"]["reasons"])
    assert blob["scan"]["topic"] == "/velodyne_packets"  # the decoded packets are the LiDAR


def test_a_short_real_kitti_drive_with_its_map_ingests_and_eval_label_train_refuse_zero_samples(tmp_path):
    drive = shared_path(REAL, "kitti_raw_2011_10_03_drive_0027_f0-5", "2011_10_03", "2011_10_03_drive_0027_sync")
    topomap = shared_path("kitti-topometric", "kitti_00_hmi.csv")  # odometry 00 is this drive
    out = tmp_path / "s"
    run = run_cli("ingest", drive, "-o", out, "--map", topomap)
    assert run.returncode == 0, run.stderr
    assert "2011_10_03_drive_0027_sync: usable for training: no, because the drive is too short" in " ".join(run.stdout.split())
    shown = run_cli("inspect", out / "2011_10_03_drive_0027_sync.zarr").stdout  # the store says it too
    assert "usable for training: no, because the drive is too short" in " ".join(shown.replace("│", " ").split())
    not_json = run_cli("inspect", out, "--json")
    assert not_json.returncode == 1 and "--json prints the summary of a recording" in not_json.stderr
    for args in (
        ["eval", "--data", out, "--model", "const-vel"],
        ["label", out, "--map", topomap],
        ["train", "--data", out, "--out", tmp_path / "run"],
    ):
        refused = run_cli(*args)
        lines = [x for x in refused.stderr.splitlines() if x.startswith("error:")]
        assert refused.returncode == 1 and "Traceback" not in refused.stderr, refused.stderr
        assert (
            len(lines) == 1 and "holds no usable sample, because 2011_10_03_drive_0027_sync: the drive is too short" in lines[0]
        )
        assert "at least 22 m of travel" in lines[0]
    assert not (tmp_path / "run").exists()


# -- recordings from the official writers -----------------------------------------------------------------
def test_synth_mcap_and_bag_of_a_real_drive_are_usable_and_ingest_labelled(tmp_path):
    from topotraj.toolkit.synth.plain_drive import drive_along, road_centreline
    from topotraj.toolkit.synth.ros_writers import SensorScan, write_bag, write_mcap

    rng = np.random.default_rng(4)
    track = drive_along(road_centreline(rng, 60.0), rng)
    keep = np.arange(0, len(track), 5)
    scans = [SensorScan(int(track.t_ns[i]) + 3_000_000, cloud_points(rng, n=100)) for i in keep]
    mcap_path = write_mcap(tmp_path / "drive.mcap", track, scans)
    bag_path = write_bag(tmp_path / "drive.bag", track, scans)
    for path in (mcap_path, bag_path):
        assert inspect_verdict(path) == "usable for training: yes (ingest it with --map MAP to label it)"
    assert track.latlon is not None
    clicks = tmp_path / "clicks_hmi.csv"
    clicks.write_text("".join(f"0.0,{lat:.10f},{lon:.10f},0.0,0.0\n" for lat, lon in track.latlon[::10]))
    run = run_cli("ingest", mcap_path, "-o", tmp_path / "s", "--map", clicks)
    assert run.returncode == 0, run.stderr
    assert "drive.mcap: usable for training: yes" in run.stdout
    unlabelled = run_cli("ingest", bag_path, "-o", tmp_path / "u")
    assert "drive.bag: usable for training: no, because no map given, so it is unlabelled: pass --map MAP" in " ".join(
        unlabelled.stdout.split()
    )
    refused = run_cli("eval", "--data", tmp_path / "u", "--model", "const-vel")
    assert refused.returncode == 1 and "drive: the store lacks labels (ingested without --map)" in refused.stderr


def test_mcap_verdicts_too_short_stationary_and_planar(tmp_path):
    short = inspect_verdict(write_messages(tmp_path / "short.mcap", drive_messages(12.0)))
    assert "the drive is too short for past + future: 6 keyframes, 12.0 m of travel" in short  # 2.4 m steps
    assert "at least 22 m of travel" in short
    still = inspect_verdict(write_messages(tmp_path / "still.mcap", drive_messages(0.0, frames=60)))
    assert "the vehicle is stationary" in still
    flat = inspect_verdict(write_messages(tmp_path / "flat.mcap", drive_messages(80.0, planar=True)))
    assert "a 2-D laser scan rather than a 3-D point cloud: every point of /points lies within 0.0 cm of one plane" in flat
    assert inspect_verdict(write_messages(tmp_path / "ok.mcap", drive_messages(80.0))).startswith("usable for training: yes")


def laser_scan(t_ns: int, frame: str = "laser"):
    ranges = np.full(181, 5.0, np.float32)
    return TS2.types["sensor_msgs/msg/LaserScan"](
        header=TS2.types["std_msgs/msg/Header"](
            stamp=TS2.types["builtin_interfaces/msg/Time"](sec=t_ns // 10**9, nanosec=t_ns % 10**9), frame_id=frame
        ),
        angle_min=-np.pi / 2,
        angle_max=np.pi / 2,
        angle_increment=np.pi / 180,
        time_increment=0.0,
        scan_time=0.1,
        range_min=0.1,
        range_max=30.0,
        ranges=ranges,
        intensities=np.zeros(181, np.float32),
    )


def test_a_laserscan_recording_is_a_2d_scan_not_a_point_cloud(tmp_path):
    msgs = [m for m in drive_messages(80.0) if m[0] == "/gps/fix"]
    msgs += [("/scan", T0 + k * DT + 5, laser_scan(T0 + k * DT + 5)) for k in range(40)]
    line = inspect_verdict(write_messages(tmp_path / "sick.mcap", msgs))
    assert "a 2-D laser scan (LaserScan on /scan) rather than a 3-D point cloud" in line
    out = run_cli("inspect", tmp_path / "sick.mcap").stdout
    assert "unused: a 2-D laser scan" in " ".join(out.split())


def test_an_identity_tf_between_two_sensor_frames_is_no_pose(tmp_path):
    """The SICK case: a 2-D scanner's cloud and an identity /cloud→/radar transform, which ingest took as the
    vehicle's poses (exit 0, a near-empty BEV)."""
    rng = np.random.default_rng(5)
    ident = ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0))
    msgs = []
    for k in range(30):
        t = T0 + k * DT
        msgs.append(("/tf", t, tf_msg(TS2, t, [("cloud", "radar", *ident)])))
        msgs.append(("/cloud", t + 1, xyzi_cloud(TS2, t + 1, "cloud", cloud_points(rng, planar=True))))
    path = write_messages(tmp_path / "sick_radar.mcap", msgs)
    line = inspect_verdict(path)
    assert "the pose is a sensor-to-sensor transform, not the vehicle's motion: /tf cloud→radar" in line
    assert "(the identity)" in line and "a 2-D laser scan rather than a 3-D point cloud" in line
    run = run_cli("ingest", path, "-o", tmp_path / "s")
    assert "sick_radar.mcap: usable for training: no, because the pose is a sensor-to-sensor transform" in " ".join(
        run.stdout.split()
    )


# -- ROS 2 bags whose service-event topics rosbags cannot read -------------------------------------------
SERVICE_EVENT = "rcl_interfaces/srv/GetParameters_Event"
SERVICE_EVENT_DEF = """service_msgs/ServiceEventInfo info
GetParameters_Request[<=1] request
GetParameters_Response[<=1] response
================================================================================
MSG: service_msgs/ServiceEventInfo
uint8 REQUEST_SENT = 0
uint8 event_type
builtin_interfaces/Time stamp
char[16] client_gid
int64 sequence_number
================================================================================
MSG: rcl_interfaces/GetParameters_Request
string[] names
================================================================================
MSG: rcl_interfaces/GetParameters_Response
ParameterValue[] values
================================================================================
MSG: rcl_interfaces/ParameterValue
uint8 type
bool bool_value
"""
"""What ``ros2 bag record`` (Jazzy) stores for a service-event topic: the event with its request and response."""


def bag_with_service_events(path: Path, storage: str) -> Path:
    """A ROS 2 bag folder written by rosbags' writer: a drive (NavSatFix + PointCloud2) and a service-event topic."""
    from rosbags.rosbag2 import StoragePlugin, Writer

    plugin = StoragePlugin.SQLITE3 if storage == "sqlite3" else StoragePlugin.MCAP
    with Writer(path, version=9, storage_plugin=plugin) as w:
        conns: dict = {}
        for topic, t, msg in drive_messages(60.0, frames=30):
            if topic not in conns:
                conns[topic] = w.add_connection(topic, msg.__msgtype__, typestore=TS2)
            w.write(conns[topic], t, TS2.serialize_cdr(msg, msg.__msgtype__))
        event = w.add_connection(
            "/node/get_parameters/_service_event", SERVICE_EVENT, msgdef=SERVICE_EVENT_DEF, rihs01="RIHS01_" + "0" * 64
        )
        for k in range(3):
            w.write(event, T0 + k * DT + 7, bytes(4 + 40))
    return path


@pytest.mark.parametrize("storage", ["sqlite3", "mcap"])
def test_a_bag_with_service_event_topics_is_read_without_them_not_refused_as_corrupt(tmp_path, storage):
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    bag = bag_with_service_events(tmp_path / "bag", storage)
    with pytest.raises(Exception, match="GetParameters_Event"):  # rosbags alone refuses the whole bag
        with AnyReader([bag], default_typestore=get_typestore(Stores.ROS2_HUMBLE)):
            pass
    run = run_cli("inspect", bag)
    assert run.returncode == 0 and "corrupt" not in run.stdout + run.stderr, run.stdout + run.stderr
    flat = " ".join(run.stdout.split())
    assert f"skipped: /node/get_parameters/_service_event ({SERVICE_EVENT}): an unsupported message definition" in flat
    assert verdict_line(run.stdout) == "usable for training: yes (ingest it with --map MAP to label it)"
    ingest = run_cli("ingest", bag, "-o", tmp_path / "s")
    assert ingest.returncode == 0, ingest.stderr
    notes = json.loads((tmp_path / "s" / "bag.zarr" / "zarr.json").read_text())["attributes"]["source"]["notes"]
    assert notes["skipped_topics"]["/node/get_parameters/_service_event"]["count"] == 3


# -- scan and pose clocks that do not overlap ------------------------------------------------------------------
def test_clocks_that_do_not_overlap_are_refused_naming_time_source_and_ingest_by_log_time(tmp_path):
    msgs = []
    for topic, t, msg in drive_messages(80.0):
        if topic == "/gps/fix":  # the GNSS node stamps on simulated time from 1 s; the log time is the wall clock
            k = (t - T0) // DT
            msg = navsat(TS2, 10**9 + k * DT, "base_link", msg.latitude, msg.longitude)
        msgs.append((topic, t, msg))
    path = write_messages(tmp_path / "sim.mcap", msgs)
    assert "pass --time-source log" in inspect_verdict(path)
    refused = run_cli("ingest", path, "-o", tmp_path / "s")
    assert refused.returncode == 1 and "the scan and pose clocks do not overlap" in refused.stderr
    assert "pass --time-source log" in " ".join(refused.stderr.split())
    ok = run_cli("ingest", path, "-o", tmp_path / "s", "--time-source", "log")
    assert ok.returncode == 0, ok.stderr
    attrs = json.loads((tmp_path / "s" / "sim.zarr" / "zarr.json").read_text())["attributes"]
    assert attrs["source"]["options"]["time_source"] == "log" and attrs["stats"]["keyframes_without_scan"] == 0
    bad = run_cli("ingest", path, "-o", tmp_path / "s", "--time-source", "gps")
    assert bad.returncode == 1 and "--time-source must be header or log" in bad.stderr


def test_a_topic_whose_recorded_type_hash_does_not_match_its_definition_is_skipped_and_named(tmp_path):
    from rosbags.rosbag2 import Writer

    from topotraj.toolkit.sources.ros import RosRecording

    with Writer(tmp_path / "bag", version=9) as w:
        fix = w.add_connection("/gps/fix", "sensor_msgs/msg/NavSatFix", typestore=TS2)
        odd = w.add_connection("/thing", "my_msgs/msg/Thing", msgdef="int32 a\n", rihs01="RIHS01_" + "1" * 64)
        for k in range(3):
            m = navsat(TS2, T0 + k * DT, "gps", LAT0 + k * 1e-5, LON0)
            w.write(fix, T0 + k * DT, TS2.serialize_cdr(m, m.__msgtype__))
            w.write(odd, T0 + k * DT + 1, bytes(8))
    rec = RosRecording(tmp_path / "bag")
    assert set(rec.topics) == {"/gps/fix"} and len(rec.pose_track()) == 3
    skipped = rec.info.notes["skipped_topics"]["/thing"]
    assert skipped["type"] == "my_msgs/msg/Thing" and skipped["count"] == 3
    assert "its type hash RIHS01_" in skipped["reason"] and "is not the recorded RIHS01_1111" in skipped["reason"]
