"""Every MCAP layout the ``mcap`` writer can produce, read by ``inspect`` and by ingest's topic discovery.

One small ROS 2 recording (NavSatFix + PointCloud2, and a schemaless JSON channel) is written with each
combination of the ``mcap.writer.Writer`` options that change what the summary section holds: chunking,
index records, statistics, summary offsets, channels and schemas repeated in the summary, CRCs.
"""

from __future__ import annotations

import itertools
from pathlib import Path

import numpy as np
import pytest
from mcap.writer import IndexType, Writer
from test_ros_sources import TS2, navsat, xyzi_cloud

from topotraj.toolkit.sources.ros import RosRecording, summarize_recording

T0 = 1_700_000_000_000_000_000
N = 5
LIDAR, GNSS, NOTES = "/lidar/points", "/gps/fix", "/notes"


def small_ros2_messages() -> list[tuple[str, int, object]]:
    """(topic, log time, message): N NavSatFix fixes and N 50-point clouds, in log-time order."""
    rng = np.random.default_rng(0)
    out: list[tuple[str, int, object]] = []
    for k in range(N):
        t = T0 + k * 100_000_000
        out.append((GNSS, t, navsat(TS2, t, "gps", 48.0 + k * 1e-5, 11.0)))
        out.append((LIDAR, t + 1, xyzi_cloud(TS2, t + 1, "lidar", rng.normal(0, 5, (50, 4)))))
    return out


def write_layout(path: Path, *, schemaless: bool = True, empty_topic: bool = False, **options) -> Path:
    """The small recording written with ``mcap.writer.Writer(**options)``; ``schemaless`` adds a JSON
    channel without schema (id 0), ``empty_topic`` a registered channel without messages."""
    with path.open("wb") as f:
        w = Writer(f, **options)
        w.start(profile="ros2", library="topotraj-tests")
        ids: dict[str, int] = {}
        schemas: dict[str, int] = {}
        if empty_topic:
            sid = w.register_schema("rcl_interfaces/msg/Log", "ros2msg", b"uint8 level\nstring msg\n")
            w.register_channel("/rosout", "cdr", sid)
        for topic, t, msg in small_ros2_messages():
            typ = msg.__msgtype__  # type: ignore[attr-defined]
            if typ not in schemas:
                schemas[typ] = w.register_schema(typ, "ros2msg", TS2.generate_msgdef(typ, ros_version=2)[0].encode())
            if topic not in ids:
                ids[topic] = w.register_channel(topic, "cdr", schemas[typ])
            w.add_message(ids[topic], t, bytes(TS2.serialize_cdr(msg, typ)), t)
        if schemaless:
            c = w.register_channel(NOTES, "json", 0)
            w.add_message(c, T0 + 10**9, b'{"note": 1}', T0 + 10**9)
        w.finish()
    return path


OPTIONS = {
    "use_chunking": [True, False],
    "index_types": [IndexType.ALL, IndexType.CHUNK, IndexType.NONE],
    "use_statistics": [True, False],
    "repeat_channels": [True, False],
    "repeat_schemas": [True, False],
    "use_summary_offsets": [True, False],
    "enable_crcs": [True, False],
}


def _layouts() -> list[dict]:
    out = []
    for values in itertools.product(*OPTIONS.values()):
        kw = dict(zip(OPTIONS, values))
        if not kw["use_chunking"] and kw["index_types"] == IndexType.CHUNK:
            continue  # without chunks there is no chunk index: the same file as IndexType.NONE
        if not kw["enable_crcs"] and not (kw["use_statistics"] and kw["repeat_channels"]):
            continue  # CRCs change no record's content: checked on a few layouts only
        out.append(kw)
    return out


def _name(kw: dict) -> str:
    short = {True: "1", False: "0"}
    return "-".join(f"{k.split('_')[-1]}{v.name.lower() if isinstance(v, IndexType) else short[v]}" for k, v in kw.items())


LAYOUTS = _layouts()


@pytest.mark.parametrize("options", LAYOUTS, ids=[_name(kw) for kw in LAYOUTS])
def test_every_writer_layout_gives_the_same_topics_counts_and_tracks(tmp_path, options):
    path = write_layout(tmp_path / "drive.mcap", **options)
    s = summarize_recording(path)
    topics = {t["topic"]: (t["type"], t["count"]) for t in s["topics"]}
    assert topics[GNSS] == ("sensor_msgs/msg/NavSatFix", N)
    assert topics[LIDAR] == ("sensor_msgs/msg/PointCloud2", N)
    assert topics[NOTES][1] == 1  # the schemaless channel is listed, not read
    assert s["message_count"] == 2 * N + 1
    assert s["uses"]["lidar"] == LIDAR and s["uses"]["pose"] == GNSS
    assert s["scan"]["count"] == N and s["scan"]["points_kept"] == 50
    assert s["pose"]["count"] == N
    rec = RosRecording(path)
    assert rec.topics[LIDAR].count == N and rec.topics[GNSS].count == N
    assert len(rec.scan_times_ns()) == N and len(rec.pose_track()) == N


@pytest.mark.parametrize("repeat", [True, False])
def test_channels_only_in_the_data_section_are_found_by_a_scan_and_said_so(tmp_path, repeat):
    path = write_layout(tmp_path / "d.mcap", repeat_channels=repeat, repeat_schemas=repeat)
    rec = RosRecording(path)
    assert rec.lidar_topic == LIDAR and rec.topics[LIDAR].msgtype == "sensor_msgs/msg/PointCloud2"
    if not repeat:
        assert "incomplete" in rec.info.notes["index"] and "channels" in rec.info.notes["index"]


def test_a_topic_without_messages_is_listed_with_0(tmp_path):
    for stats in (True, False):
        s = summarize_recording(write_layout(tmp_path / f"e{stats}.mcap", empty_topic=True, use_statistics=stats))
        topics = {t["topic"]: t for t in s["topics"]}
        assert topics["/rosout"]["count"] == 0 and topics["/rosout"]["duration_s"] is None
        assert topics[LIDAR]["count"] == N


# -- which topics ingest uses -----------------------------------------------------------------------
def write_messages(path: Path, messages) -> Path:
    """A ROS 2 MCAP of ``messages`` (topic, log time, rosbags message) with the default writer options."""
    with path.open("wb") as f:
        w = Writer(f)
        w.start(profile="ros2", library="topotraj-tests")
        ids: dict[str, int] = {}
        schemas: dict[str, int] = {}
        for topic, t, msg in sorted(messages, key=lambda m: m[1]):
            typ = msg.__msgtype__
            if typ not in schemas:
                schemas[typ] = w.register_schema(typ, "ros2msg", TS2.generate_msgdef(typ, ros_version=2)[0].encode())
            if topic not in ids:
                ids[topic] = w.register_channel(topic, "cdr", schemas[typ])
            w.add_message(ids[topic], t, bytes(TS2.serialize_cdr(msg, typ)), t)
        w.finish()
    return path


def test_lidar_is_the_cloud_with_most_points_not_most_messages(tmp_path):
    rng = np.random.default_rng(1)
    radar = [
        ("/radar/targets", T0 + k * 25_000_000, xyzi_cloud(TS2, T0 + k * 25_000_000, "radar", rng.normal(0, 9, (8, 4))))
        for k in range(4 * N)
    ]
    path = write_messages(tmp_path / "radar.mcap", small_ros2_messages() + radar)
    rec = RosRecording(path)
    assert rec.lidar_topic == LIDAR
    note = rec.info.notes["topic_choices"]["LiDAR"]
    assert (
        note == f"{LIDAR} (50 points, {N} messages) chosen (most points per message) over /radar/targets (8 points, 20 messages)"
    )
    assert RosRecording(path, lidar_topic="/radar/targets").lidar_topic == "/radar/targets"


def test_vehicle_frame_is_base_link_not_a_wheel_and_old_tf_messages_are_read(tmp_path):
    from rosbags.typesys import get_types_from_msg
    from test_ros_sources import TS1, tf_msg, write_ros1_bag

    TS1.register(get_types_from_msg("geometry_msgs/TransformStamped[] transforms", "tf/msg/tfMessage"))
    q0 = [0.0, 0.0, 0.0, 1.0]
    msgs = []
    for k in range(N):  # odom -> base_link at 10 Hz, the wheels below base_link at 40 Hz
        t = T0 + k * 100_000_000
        m = tf_msg(TS1, t, [("odom", "base_link", (1.0 * k, 0.0, 0.0), q0)])
        msgs.append(("/tf", t, m))
        for j in range(4):
            tw = t + j * 25_000_000 + 1
            wheels = tf_msg(TS1, tw, [("base_link", w, (0.5, y, 0.0), q0) for w, y in (("wheel_l", 0.8), ("wheel_r", -0.8))])
            msgs.append(("/tf", tw, wheels))
    for _, _, m in msgs:  # written as ROS1 tf/tfMessage
        m.__msgtype__ = "tf/msg/tfMessage"
    rec = RosRecording(write_ros1_bag(tmp_path / "old_tf.bag", msgs))
    assert rec.topics["/tf"].msgtype == "tf2_msgs/msg/TFMessage"
    track = rec.pose_track()
    assert rec.info.notes["pose"]["vehicle_frame"] == "base_link" and len(track) == N
    np.testing.assert_allclose(track.xy[:, 0], np.arange(N, dtype=float))


# -- error text: one line, the real reason ------------------------------------------------------------
def test_unreadable_mcap_header_names_the_reason_without_empty_parentheses(tmp_path):
    from topotraj.toolkit.errors import SourceError

    path = tmp_path / "cut.mcap"
    path.write_bytes(b"\x89MCAP0\r\n\x01")
    with pytest.raises(SourceError) as e:
        RosRecording(path)
    assert "()" not in str(e.value) and "\n" not in str(e.value)


def test_unsupported_serialisation_format_is_not_called_corrupt(tmp_path):
    from test_ros_sources import write_ros2_bag

    from topotraj.toolkit.errors import SourceError

    bag = write_ros2_bag(tmp_path / "bag", small_ros2_messages())
    meta = bag / "metadata.yaml"
    meta.write_text(meta.read_text().replace("serialization_format: cdr", "serialization_format: protobuf"))
    with pytest.raises(SourceError, match="serialisation format that topotraj cannot read") as e:
        RosRecording(bag)
    assert "corrupt" not in str(e.value) and "\n" not in str(e.value)


def test_long_library_errors_become_one_short_line():
    from topotraj.toolkit.sources.ros.backend import reason

    err = ValueError("bad definition:\n" + "\n".join(f"float64 field_{k}" for k in range(200)) + "\n")
    text = reason(err)
    assert "\n" not in text and len(text) < 300 and text.startswith("ValueError: bad definition: float64 field_0")
    assert reason(OSError()) == "OSError"
