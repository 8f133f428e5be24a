"""Defects of real-world recordings, each written with the real writers (mcap, mcap-ros2-support, rosbags)
and then damaged or bent the way field recordings are: MCAP files cut off at any byte or with a zeroed
summary, ROS1 bags cut off, sqlite3 bags whose metadata.yaml counts are not the rows, Odometry of a sensor
or wheel frame, intensity scales."""

from __future__ import annotations

import json
import math
import re
import struct
import warnings
from pathlib import Path

import numpy as np
import pytest
from conftest import shared_path
from mcap.reader import make_reader
from test_ros_sources import (
    TS1,
    TS2,
    kitti2bag_messages,
    navsat,
    odom,
    quat,
    tf_msg,
    write_mcap_ros2,
    write_ros1_bag,
    write_ros2_bag,
    xyzi_cloud,
)
from typer.testing import CliRunner

from topotraj.cli._common import console
from topotraj.cli.app import app
from topotraj.cli.inspect_cmd import inspect_recording
from topotraj.toolkit.errors import SourceError
from topotraj.toolkit.sources import SourceOptions, open_recording
from topotraj.toolkit.sources.ros import RosRecording
from topotraj.toolkit.sources.ros.backend import open_backend

T0 = 1_700_000_000_000_000_000
DT = 100_000_000
N = 40
FOOTER = 1 + 8 + 8 + 8 + 4 + 8  # footer record and the closing magic


def drive_messages(n: int = N) -> list[tuple[str, int, object]]:
    """(topic, log time, message): n NavSatFix fixes 1.1 m apart heading north at 10 Hz, a 50-point cloud each."""
    rng = np.random.default_rng(1)
    out: list[tuple[str, int, object]] = []
    for k in range(n):
        t = T0 + k * DT
        out.append(("/gps/fix", t, navsat(TS2, t, "gps", 48.0 + k * 1e-5, 11.0)))
        out.append(("/lidar/points", t + 1, xyzi_cloud(TS2, t + 1, "lidar", rng.uniform(-20, 20, (50, 4)))))
    return out


@pytest.fixture(scope="module")
def drive(tmp_path_factory) -> Path:
    """An indexed ROS 2 MCAP with a few messages per chunk."""
    return write_mcap_ros2(tmp_path_factory.mktemp("defects") / "drive.mcap", drive_messages(), chunk_size=4000)


def layout(path: Path) -> dict[str, int]:
    """Byte offsets of a complete MCAP: where the summary section and the footer start, the third chunk (the last of fewer)."""
    data = path.read_bytes()
    (summary_start,) = struct.unpack_from("<Q", data, len(data) - FOOTER + 9)
    with path.open("rb") as f:
        chunks = sorted(c.chunk_start_offset for c in make_reader(f).get_summary().chunk_indexes)
    return {"summary": summary_start, "footer": len(data) - FOOTER, "size": len(data), "chunk2": chunks[min(2, len(chunks) - 1)]}


def damaged(src: Path, out: Path, how: str) -> Path:
    """``src`` cut off or zeroed as ``how`` says, written to ``out``."""
    data = bytearray(src.read_bytes())
    at = layout(src)
    if how == "cut inside a chunk":
        data = data[: at["chunk2"] + 40]
    elif how == "cut between chunks":
        data = data[: at["chunk2"]]
    elif how == "cut after the data section":
        data = data[: at["summary"]]
    elif how == "cut inside the summary":
        data = data[: (at["summary"] + at["footer"]) // 2]
    elif how == "cut inside the footer":
        data = data[: at["footer"] + 12]
    elif how == "end magic cut off":
        data = data[: at["size"] - 3]
    elif how == "summary zeroed":
        data[at["summary"] : at["footer"]] = bytes(at["footer"] - at["summary"])
    elif how == "summary and footer zeroed":
        data[at["summary"] :] = bytes(at["size"] - at["summary"])
    else:
        raise ValueError(how)
    out.write_bytes(bytes(data))
    return out


DATA_LOST = ["cut inside a chunk", "cut between chunks"]
NOTHING_LOST = [
    "cut after the data section",
    "cut inside the summary",
    "cut inside the footer",
    "end magic cut off",
    "summary zeroed",
    "summary and footer zeroed",
]


@pytest.fixture(autouse=True)
def no_raw_warnings():
    """Every test here fails on any warning: damage is reported in notes and errors, never as a warning."""
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        yield


# -- 1. MCAP files cut off or with a zeroed summary ---------------------------------------------------
@pytest.mark.parametrize("how", DATA_LOST)
def test_mcap_cut_inside_the_data_section_is_refused_in_one_line(drive, tmp_path, how):
    path = damaged(drive, tmp_path / "cut.mcap", how)
    with pytest.raises(SourceError) as e:
        open_recording(path)
    msg = str(e.value)
    assert "\n" not in msg and msg.startswith(f"{path}: the data section is cut off")
    assert "complete messages" in msg and "--salvage" in msg and "rest of the recording is lost" in msg


@pytest.mark.parametrize("how", DATA_LOST)
def test_salvage_keeps_the_complete_messages_and_notes_what_was_lost(drive, tmp_path, how):
    path = damaged(drive, tmp_path / "cut.mcap", how)
    rec = open_recording(path, SourceOptions(salvage=True))
    kept = rec.topics["/gps/fix"].count + rec.topics["/lidar/points"].count
    assert 0 < kept < 2 * N
    assert len(rec.pose_track()) == rec.topics["/gps/fix"].count and len(rec.scan_times_ns()) == rec.topics["/lidar/points"].count
    notes = rec.info.notes
    assert notes["damage"].startswith("the data section is cut off") and f"after {kept} complete messages" in notes["damage"]
    assert f"kept the {kept} complete messages" in notes["salvaged"] and "is lost" in notes["salvaged"]
    if how == "cut between chunks":  # the first two chunks are whole
        with drive.open("rb") as f:
            first = sorted(make_reader(f).get_summary().chunk_indexes, key=lambda c: c.chunk_start_offset)[:2]
            n_first = sum(1 for _ in make_reader(f).iter_messages(ending_before=first[1].message_end_time + 1))
        assert kept == n_first


@pytest.mark.parametrize("how", NOTHING_LOST)
def test_mcap_with_a_damaged_summary_loses_nothing_and_says_so(drive, tmp_path, how):
    path = damaged(drive, tmp_path / "d.mcap", how)
    rec = open_recording(path)  # accepted: every message of the data section is there
    assert {t: i.count for t, i in rec.topics.items()} == {"/gps/fix": N, "/lidar/points": N}
    assert len(rec.pose_track()) == N and len(rec.scan_times_ns()) == N
    damage = rec.info.notes["damage"]
    assert damage.startswith("summary section unreadable") and f"all {2 * N} messages of the data section were read" in damage
    assert "no message is lost" in damage and "salvaged" not in rec.info.notes
    if how == "summary zeroed":
        assert "the footer is intact but the summary section" in damage
    np.testing.assert_array_equal(next(rec.read_scans([N - 1])).points, next(open_recording(drive).read_scans([N - 1])).points)


def test_mcap_corrupt_inside_the_data_section_names_the_byte(drive, tmp_path):
    data = bytearray(damaged(drive, tmp_path / "z.mcap", "summary zeroed").read_bytes())
    at = layout(drive)
    data[at["chunk2"] + 60 : at["chunk2"] + 90] = b"\xff" * 30  # garbage inside the third chunk's data
    path = tmp_path / "garbled.mcap"
    path.write_bytes(bytes(data))
    with pytest.raises(SourceError, match=rf"garbled\.mcap: the data section is corrupt at byte {at['chunk2']} of"):
        open_recording(path)
    rec = open_recording(path, SourceOptions(salvage=True))
    assert rec.info.notes["damage"].startswith(f"the data section is corrupt at byte {at['chunk2']}")


def test_ingest_refuses_a_cut_off_mcap_and_salvage_ingests_it_with_notes(drive, tmp_path):
    path = damaged(drive, tmp_path / "cut.mcap", "cut inside a chunk")
    runner = CliRunner()
    refused = runner.invoke(app, ["ingest", str(path), "-o", str(tmp_path / "s"), "--no-lidar"])
    assert refused.exit_code == 1 and "Traceback" not in refused.output and "Warning" not in refused.output
    assert "the data section is cut off" in refused.output and "--salvage" in refused.output
    assert not (tmp_path / "s" / "cut.zarr").exists()
    ok = runner.invoke(app, ["ingest", str(path), "-o", str(tmp_path / "s"), "--no-lidar", "--salvage"])
    assert ok.exit_code == 0, ok.output
    attrs = json.loads((tmp_path / "s" / "cut.zarr" / "zarr.json").read_text())["attributes"]
    assert attrs["source"]["options"]["salvage"] is True
    assert attrs["source"]["notes"]["salvaged"].startswith("salvaged: kept the")
    assert attrs["source"]["notes"]["damage"].startswith("the data section is cut off")


def test_inspect_says_what_is_damaged_in_one_line(drive, tmp_path):
    for how, lost in (("cut inside a chunk", True), ("summary zeroed", False)):
        path = damaged(drive, tmp_path / f"{how.split()[0]}.mcap", how)
        with console.capture() as cap:
            ok = inspect_recording(path)
        lines = [line for line in cap.get().splitlines() if line.startswith("damaged:")]
        assert len(lines) == 1 and ok is not lost
        assert ("ingest refuses it; --salvage" in lines[0]) is lost


def test_source_options_carry_salvage_and_read_old_dicts():
    o = SourceOptions(salvage=True)
    assert o.to_dict()["salvage"] is True and SourceOptions.coerce(o.to_dict()) == o
    old = {k: v for k, v in SourceOptions().to_dict().items() if k != "salvage"}  # stored before --salvage existed
    assert SourceOptions.coerce(old).salvage is False


@pytest.mark.parametrize(
    "parts",
    [
        ("mcap_ros2_kitti2mcap_drive0002_f0-2", "kitti_2011_09_26_drive_0002_f0-2.mcap"),
        ("mcap_ros1_ouster_os1", "test.mcap"),
    ],
    ids=["kitti2mcap-ros2", "ouster-ros1"],
)
def test_real_mcap_with_its_summary_zeroed_or_cut_off(tmp_path, parts):
    real = shared_path("realdata", *parts)
    full = open_recording(real)
    zeroed = open_recording(damaged(real, tmp_path / "zeroed.mcap", "summary zeroed"))
    assert {t: i.count for t, i in zeroed.topics.items()} == {t: i.count for t, i in full.topics.items()}
    assert "no message is lost" in zeroed.info.notes["damage"]
    np.testing.assert_array_equal(next(zeroed.read_scans([1])).points, next(full.read_scans([1])).points)
    cut = damaged(real, tmp_path / "cut.mcap", "cut inside the summary")
    assert open_recording(cut).topics.keys() == full.topics.keys()
    data = real.read_bytes()
    short = tmp_path / "short.mcap"
    short.write_bytes(data[: len(data) // 2])
    with pytest.raises(SourceError, match="the data section is cut off"):
        open_recording(short)
    assert open_recording(short, SourceOptions(salvage=True)).info.notes["salvaged"].startswith("salvaged: kept")


# -- 1b. ROS1 bags cut off or never closed ----------------------------------------------------------
def ros1_bag(tmp_path: Path, compression: str | None) -> Path:
    """A kitti2bag-like ROS1 bag in five chunks."""
    return write_ros1_bag(tmp_path / f"full-{compression}.bag", kitti2bag_messages(TS1), compression, chunk_bytes=5000)


def chunk_messages(bag: Path) -> list[set[tuple[str, int]]]:
    """(topic, log time) of the messages of each chunk of an intact bag, in file order, from rosbags' index."""
    from rosbags.rosbag1 import Reader

    with Reader(bag) as r:
        starts = sorted(c.pos for c in r.chunk_infos)
        out: list[set[tuple[str, int]]] = [set() for _ in starts]
        for c in r.connections:
            for idx in r.indexes[c.id]:
                out[starts.index(idx.chunk_pos)].add((c.topic, idx.time))
    return out


def salvaged(path: Path) -> dict[tuple[str, int], bytes]:
    """(topic, log time) → message bytes, as ``--salvage`` reads the bag at ``path``."""
    with open_backend(path, salvage=True) as b:
        return {(m.topic, m.log_ns): bytes(m.data) for m in b.messages(b.topics)}


def unclosed(full: Path, out: Path) -> Path:
    """``full`` as ``rosbag record`` leaves a recording it never closed: ``index_pos = 0`` and no index."""
    data = bytearray(full.read_bytes())
    at = data.index(b"index_pos=") + len(b"index_pos=")
    (index_pos,) = struct.unpack_from("<Q", data, at)
    data[at : at + 8] = bytes(8)
    out.write_bytes(bytes(data[:index_pos]))
    return out


@pytest.mark.parametrize("compression", [None, "lz4", "bz2"])
@pytest.mark.parametrize("frac", [0.3, 0.8, 0.97])
def test_cut_off_ros1_bag_is_refused_and_salvage_keeps_its_complete_chunks(tmp_path, frac, compression):
    from rosbags.rosbag1 import Reader

    full = ros1_bag(tmp_path, compression)
    data = full.read_bytes()
    path = tmp_path / "cut.bag"
    path.write_bytes(data[: int(len(data) * frac)])
    with pytest.raises(SourceError) as e:
        RosRecording(path)
    msg = str(e.value)
    assert "\n" not in msg and msg.startswith(f"{path}: the bag")
    assert ("is cut off" in msg or "index" in msg) and "--salvage" in msg and "rosbag reindex" in msg

    rec = RosRecording(path, salvage=True)
    messages = salvaged(path)
    kept = set(messages)
    chunks = chunk_messages(full)
    whole = [c for c in chunks if c <= kept]  # rosbags' own index of the intact bag says which chunk holds what
    assert kept == set().union(*whole) and len(whole) == int(rec.info.notes["salvaged"].split("from the ")[1].split()[0])
    assert 0 < len(whole) <= len(chunks) and (len(whole) == len(chunks)) == (frac == 0.97)  # 0.97 cuts the index only
    with Reader(full) as r:  # kept bytes are the original's, message for message
        ref = {(c.topic, t): bytes(raw) for c, t, raw in r.messages()}
    assert all(raw == ref[key] for key, raw in messages.items())
    notes = rec.info.notes
    assert notes["damage"].startswith("the bag") and notes["salvaged"].startswith("salvaged: rebuilt the index from")
    assert ("no message is lost" in notes["salvaged"]) == (frac == 0.97)
    if "/kitti/oxts/gps/fix" in rec.topics:  # 0.3 keeps one chunk: a scan and /tf_static, LiDAR-only
        track, ref_track = rec.pose_track(), RosRecording(full).pose_track()
        at = np.searchsorted(ref_track.t_ns, track.t_ns)
        assert len(track) > 0 and np.array_equal(ref_track.t_ns[at], track.t_ns)
        np.testing.assert_allclose(track.xy, ref_track.xy[at], atol=1e-6)
        np.testing.assert_array_equal(  # a salvaged scan is the intact bag's scan
            next(rec.read_scans([0])).points, next(RosRecording(full).read_scans([0])).points
        )


@pytest.mark.parametrize("how", ["cut at half", "never closed"])
def test_real_rosbag_recording_salvaged_keeps_its_complete_chunks(tmp_path, how):
    """A bag written by ROS's own rosbag (a Husky: IMU, odometry, GNSS), whose chunks carry their connection
    records as rosbag writes them, cut off or with its index gone."""
    real = shared_path("realdata", "ros1_husky_imu_odom_navsatfix", "test1.bag")
    path = tmp_path / "husky.bag"
    if how == "cut at half":
        data = real.read_bytes()
        path.write_bytes(data[: len(data) // 2])
    else:
        unclosed(real, path)
    messages = salvaged(path)
    chunks = chunk_messages(real)
    whole = [c for c in chunks if c <= set(messages)]
    assert set(messages) == set().union(*whole) and (len(whole) == len(chunks)) == (how == "never closed")
    from rosbags.rosbag1 import Reader

    with Reader(real) as r:
        assert all(messages[(c.topic, t)] == bytes(raw) for c, t, raw in r.messages() if (c.topic, t) in messages)
    rec = RosRecording(path, salvage=True)
    assert len(rec.pose_track()) == rec.topics["/fix"].count > 0


def test_ros1_recording_never_closed_is_salvaged_whole(tmp_path):
    full = ros1_bag(tmp_path, "lz4")
    path = unclosed(full, tmp_path / "rec.bag.active")
    with pytest.raises(SourceError, match=r"the bag has no index \(its recording was not closed\).*--salvage"):
        RosRecording(path)
    rec, ref = open_recording(path, SourceOptions(salvage=True)), RosRecording(full)
    assert rec.info.name == "rec" and {t: i.count for t, i in rec.topics.items()} == {t: i.count for t, i in ref.topics.items()}
    assert "the whole file was read, so no message is lost" in rec.info.notes["salvaged"]
    np.testing.assert_array_equal(rec.pose_track().xy, ref.pose_track().xy)
    last = len(ref.scan_times_ns()) - 1
    np.testing.assert_array_equal(next(rec.read_scans([last])).points, next(ref.read_scans([last])).points)


def test_ros1_salvage_stops_at_a_damaged_chunk_and_says_where(tmp_path):
    from rosbags.rosbag1 import Reader

    full = ros1_bag(tmp_path, "lz4")
    with Reader(full) as r:
        third = sorted(c.pos for c in r.chunk_infos)[2]
    data = bytearray(unclosed(full, tmp_path / "u.bag").read_bytes())
    data[third + 80 : third + 120] = b"\xff" * 40  # inside the third chunk's compressed data
    path = tmp_path / "garbled.bag"
    path.write_bytes(bytes(data))
    rec = RosRecording(path, salvage=True)
    kept = set(salvaged(path))
    first_two = chunk_messages(full)[:2]
    assert kept == first_two[0] | first_two[1]
    assert (
        "are lost (damaged: a chunk" in rec.info.notes["salvaged"] and "from the 2 complete chunks" in rec.info.notes["salvaged"]
    )


def test_ros1_bag_without_one_complete_chunk_says_nothing_can_be_salvaged(tmp_path):
    data = ros1_bag(tmp_path, None).read_bytes()
    path = tmp_path / "stub.bag"
    path.write_bytes(data[:5000])  # the bag header and part of the first chunk
    with pytest.raises(SourceError, match=r"stub\.bag: the bag is cut off.*nothing can be salvaged"):
        RosRecording(path, salvage=True)


def test_ingest_refuses_a_cut_off_bag_and_salvage_ingests_it_with_notes(tmp_path):
    data = ros1_bag(tmp_path, "bz2").read_bytes()
    path = tmp_path / "cut.bag"
    path.write_bytes(data[: int(len(data) * 0.8)])
    runner = CliRunner()
    refused = runner.invoke(app, ["ingest", str(path), "-o", str(tmp_path / "s"), "--no-lidar"])
    assert refused.exit_code == 1 and "Traceback" not in refused.output and "--salvage" in refused.output
    assert not (tmp_path / "s" / "cut.zarr").exists()
    ok = runner.invoke(app, ["ingest", str(path), "-o", str(tmp_path / "s"), "--no-lidar", "--salvage"])
    assert ok.exit_code == 0, ok.output
    source = json.loads((tmp_path / "s" / "cut.zarr" / "zarr.json").read_text())["attributes"]["source"]
    assert source["options"]["salvage"] is True and source["notes"]["damage"].startswith("the bag is cut off")
    assert source["notes"]["salvaged"].startswith("salvaged: rebuilt the index from the 4 complete chunks")
    with console.capture() as cap:
        assert inspect_recording(path) is False  # part of it is lost
    assert "damaged: the bag is cut off" in cap.get()


# -- 2. ROS 2 bags whose metadata.yaml counts are not what the storage holds ---------------------------
def set_listed_count(bag: Path, topic: str, n: int) -> None:
    """Edit metadata.yaml so that it lists ``n`` messages on ``topic`` (the storage keeps its rows)."""
    meta = bag / "metadata.yaml"
    pattern = r"(- message_count: )\d+(\s*topic_metadata:\s*name: " + re.escape(topic) + r"\s)"
    text, k = re.subn(pattern, rf"\g<1>{n}\g<2>", meta.read_text())
    assert k == 1
    meta.write_text(text)


@pytest.mark.parametrize("storage", ["sqlite3", "mcap"])
def test_bag_topics_are_picked_and_counted_by_the_storage_not_metadata_yaml(tmp_path, storage):
    other = [("/gps/other", T0 + k * DT + 5, navsat(TS2, T0 + k * DT + 5, "gps2", 40.0, 11.0)) for k in range(3)]
    bag = write_ros2_bag(tmp_path / "bag", drive_messages(10) + other, storage=storage)
    set_listed_count(bag, "/gps/other", 99)  # the 3-message topic listed as the busiest GNSS
    set_listed_count(bag, "/lidar/points", 0)  # the LiDAR listed as empty
    rec = RosRecording(bag)
    assert {t: i.count for t, i in rec.topics.items()} == {"/gps/fix": 10, "/gps/other": 3, "/lidar/points": 10}
    assert rec.lidar_topic == "/lidar/points" and rec.has_lidar and len(rec.scan_times_ns()) == 10
    assert rec.info.notes["topics"]["pose_candidates"][0] == "/gps/fix" and len(rec.pose_track()) == 10
    note = rec.info.notes["counts"]
    assert "/gps/other 99 listed, 3 read" in note and "/lidar/points 0 listed, 10 read" in note
    assert (rec.start_ns, rec.end_ns) == (T0, T0 + 9 * DT + 1)


def test_bag_whose_metadata_agrees_has_no_counts_note(tmp_path):
    rec = RosRecording(write_ros2_bag(tmp_path / "bag", drive_messages(4)))
    assert "counts" not in rec.info.notes and rec.topics["/gps/fix"].count == 4


@pytest.mark.parametrize("storage", ["sqlite3", "mcap"])
def test_bag_folder_without_metadata_yaml_is_read_from_its_storage_file_with_a_note(tmp_path, storage):
    full = write_ros2_bag(tmp_path / "full", drive_messages(10), storage=storage)
    bag = tmp_path / "killed"
    bag.mkdir()
    (stored,) = [p for p in full.iterdir() if p.suffix in (".db3", ".mcap")]
    (bag / stored.name).write_bytes(stored.read_bytes())  # what a killed `ros2 bag record` leaves
    rec, ref = RosRecording(bag), RosRecording(full)
    assert rec.info.name == "killed" and {t: i.count for t, i in rec.topics.items()} == {"/gps/fix": 10, "/lidar/points": 10}
    assert (
        rec.info.notes["metadata"].startswith("the bag folder has no metadata.yaml") and stored.name in rec.info.notes["metadata"]
    )
    np.testing.assert_array_equal(rec.pose_track().xy, ref.pose_track().xy)
    np.testing.assert_array_equal(next(rec.read_scans([9])).points, next(ref.read_scans([9])).points)
    with console.capture() as cap:
        assert inspect_recording(bag) is True
    assert "metadata: the bag folder has no metadata.yaml" in cap.get()


def test_bag_folder_without_metadata_yaml_and_several_storage_files_says_what_to_do(tmp_path):
    bag = tmp_path / "split"
    bag.mkdir()
    for name in ("split_0.db3", "split_1.db3"):
        (bag / name).write_bytes(b"")
    with pytest.raises(
        SourceError, match=r"split has no metadata.yaml .* 2 storage files \(split_0.db3, split_1.db3\).*ros2 bag reindex"
    ):
        RosRecording(bag)
    (bag / "split_0.db3").unlink()
    (bag / "split_1.db3").unlink()
    with pytest.raises(SourceError, match="folder without metadata.yaml or a .db3 / .mcap storage file"):
        RosRecording(bag)


# -- 3. Odometry of a sensor or wheel frame ----------------------------------------------------------
IMU_IN_BASE = ((1.0, 0.5, 0.2), (0.0, 0.0, math.sin(math.pi / 4), math.cos(math.pi / 4)))  # yaw +90°
VELO_IN_BASE = ((0.3, 0.0, 1.6), (0.0, 0.0, 0.0, 1.0))


def odom_messages(ts, child: str, n: int = 6, static: bool = True, others: int = 0) -> list[tuple[str, int, object]]:
    """base_link drives east at 1 m per step (yaw 0); the Odometry reports the pose of ``child`` (imu_link:
    mounted at IMU_IN_BASE), /tf_static links base_link to imu_link and velodyne; ``others`` messages of
    a second child frame are mixed in."""
    t_base = np.array(IMU_IN_BASE[0])
    out: list[tuple[str, int, object]] = []
    if static:
        edges = [("base_link", "imu_link", *IMU_IN_BASE), ("base_link", "velodyne", *VELO_IN_BASE)]
        out.append(("/tf_static", T0, tf_msg(ts, T0, edges)))
    for k in range(n):
        t = T0 + k * DT
        base = np.array([float(k), 0.0, 0.0])
        if child == "imu_link":  # R_odom_base = I, so the IMU sits at base + t_base, turned by +90°
            xyz, q = base + t_base, IMU_IN_BASE[1]
        else:
            xyz, q = base, (0.0, 0.0, 0.0, 1.0)
        out.append(("/odom", t, odom(ts, t, "odom", child, tuple(xyz), q)))
        out.append(("/velodyne_points", t + 1, xyzi_cloud(ts, t + 1, "velodyne", np.array([[5.0, 0.0, 0.0, 0.5]]))))
    for k in range(others):
        t = T0 + k * DT + 7
        out.append(("/odom", t, odom(ts, t, "odom", "wheel_left", (99.0, 99.0, 0.0), (0.0, 0.0, 0.0, 1.0))))
    return out


@pytest.mark.parametrize("writer", ["mcap-ros2", "rosbag1"])
def test_odometry_of_a_sensor_frame_is_moved_to_base_link_by_tf_static(tmp_path, writer):
    if writer == "mcap-ros2":
        path = write_mcap_ros2(tmp_path / "odom.mcap", odom_messages(TS2, "imu_link"))
    else:
        path = write_ros1_bag(tmp_path / "odom.bag", odom_messages(TS1, "imu_link"))
    rec = RosRecording(path)
    track = rec.pose_track()
    np.testing.assert_allclose(track.xy, [[k, 0.0] for k in range(6)], atol=1e-9)
    np.testing.assert_allclose(track.yaw_rad, 0.0, atol=1e-9)
    np.testing.assert_allclose(track.alt_m, 0.0, atol=1e-9)
    pose = rec.info.notes["pose"]
    assert pose["vehicle_frame"] == "base_link"
    assert (
        pose["odometry_frame"]
        == "poses of 'base_link': the Odometry child frame 'imu_link' moved by /tf_static imu_link->base_link"
    )
    # the scan is in the ego frame of base_link: the point 5 m ahead of the LiDAR is 5.3 m ahead of base_link
    pts = next(rec.read_scans([0])).points
    np.testing.assert_allclose(pts[0, :2], [0.0, 5.3], atol=1e-5)


def test_odometry_with_zero_quaternions_of_a_sensor_frame_uses_the_direction_of_travel(tmp_path):
    msgs = odom_messages(TS2, "imu_link")
    for topic, _, m in msgs:
        if topic == "/odom":
            m.pose.pose.orientation = quat(TS2, (0.0, 0.0, 0.0, 0.0))
    rec = RosRecording(write_mcap_ros2(tmp_path / "z.mcap", msgs))
    track = rec.pose_track()
    assert track.heading_source == "track"
    np.testing.assert_allclose(track.xy, [[k, 0.0] for k in range(6)], atol=1e-9)
    np.testing.assert_allclose(track.yaw_rad, 0.0, atol=1e-9)


def test_odometry_of_a_frame_without_tf_says_which_frame_the_poses_are_of(tmp_path):
    rec = RosRecording(write_mcap_ros2(tmp_path / "w.mcap", odom_messages(TS2, "wheel_odom", static=False)))
    rec.pose_track()
    pose = rec.info.notes["pose"]
    assert pose["vehicle_frame"] == "wheel_odom"
    assert "poses of the Odometry child frame 'wheel_odom', not a vehicle body frame" in pose["odometry_frame"]
    assert "the ego frame is at 'wheel_odom'" in pose["odometry_frame"]
    asked = RosRecording(tmp_path / "w.mcap", frame="base_link")
    asked.pose_track()
    assert asked.info.notes["pose"]["vehicle_frame"] == "base_link"
    assert (
        "taken as 'base_link' unmoved: /tf_static has no chain from it to 'base_link'"
        in asked.info.notes["pose"]["odometry_frame"]
    )


def test_odometry_of_base_link_is_unchanged_and_other_child_frames_are_dropped(tmp_path):
    rec = RosRecording(write_mcap_ros2(tmp_path / "b.mcap", odom_messages(TS2, "base_link", others=3)))
    track = rec.pose_track()
    np.testing.assert_allclose(track.xy, [[k, 0.0] for k in range(6)], atol=1e-9)
    pose = rec.info.notes["pose"]
    assert pose["vehicle_frame"] == "base_link" and "odometry_frame" not in pose
    assert pose["other_child_frames_dropped"] == "3 messages of child frame wheel_left (not 'base_link')"


# -- 4. intensity: the field, its type and the scale used, said as such -----------------------------
def cloud_mcap(path: Path, layout: list[tuple[str, str]], intensity: np.ndarray) -> Path:
    """A ROS 2 MCAP with 3 clouds of the given structured ``layout`` (x, y, z random), one NavSatFix each."""
    from test_ros_sources import F4, cloud

    codes = {"<f4": F4, "<u2": 4, "<u1": 2}
    offsets = np.dtype(layout)
    fields = [(n, offsets.fields[n][1], codes[t]) for n, t in layout if not n.startswith("pad")]
    rng = np.random.default_rng(3)
    msgs = []
    for k in range(3):
        t = T0 + k * DT
        data = np.zeros(len(intensity), dtype=layout)
        data["x"], data["y"], data["z"] = rng.uniform(-20, 20, (3, len(intensity)))
        data[fields[3][0]] = intensity
        msgs.append(("/gps/fix", t, navsat(TS2, t, "gps", 48.0 + k * 1e-5, 11.0)))
        msgs.append(
            ("/points", t + 1, cloud(TS2, t + 1, "lidar", data.tobytes(), fields, 1, len(data), data.itemsize, data.nbytes))
        )
    return write_mcap_ros2(path, msgs)


XYZI = [("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("intensity", "<f4")]
OUSTER = XYZI + [("t", "<f4"), ("reflectivity", "<u2"), ("ring", "<u1"), ("pad", "<u1"), ("noise", "<u2")]


def scale_of(rec: RosRecording) -> tuple[str, np.ndarray]:
    points = next(rec.read_scans([0])).points
    return rec.info.notes["intensity"]["scale"], points[:, 3]


def test_float_intensity_in_0_255_without_sensor_fields_is_not_clipped_as_reflectance(tmp_path):
    values = np.linspace(0, 212, 40, dtype=np.float32)
    scale, got = scale_of(RosRecording(cloud_mcap(tmp_path / "v.mcap", XYZI, values)))
    assert scale == (
        "intensity field 'intensity' FLOAT32, 0-255 mapped to 0-1 "
        "(values up to 212 in the first scan are not in [0, 1]: taken as 0-255)"
    )
    np.testing.assert_allclose(got, values / 255.0, rtol=1e-6)


def test_reflectance_in_0_1_and_other_sensors_say_field_type_and_scale(tmp_path):
    unit = np.linspace(0, 0.9, 40, dtype=np.float32)
    scale, got = scale_of(RosRecording(cloud_mcap(tmp_path / "k.mcap", XYZI, unit)))
    assert scale == (
        "intensity field 'intensity' FLOAT32, 0-1 used as is "
        "(only x, y, z and an intensity field, as KITTI's reflectance: taken as in [0, 1])"
    )
    np.testing.assert_allclose(got, unit, rtol=1e-6)
    photons = np.linspace(0, 800, 40, dtype=np.float32)
    ouster = RosRecording(cloud_mcap(tmp_path / "o.mcap", OUSTER, photons))
    scale, got = scale_of(ouster)
    assert scale == "intensity field 'intensity' FLOAT32, 0-1000 mapped to 0-1 (Ouster signal photons, default 1000)"
    assert "KITTI" not in json.dumps(ouster.info.notes["intensity"])
    np.testing.assert_allclose(got, photons / 1000.0, rtol=1e-6)
    scale, got = scale_of(RosRecording(tmp_path / "o.mcap", intensity_max=90.0))
    assert scale == "intensity field 'intensity' FLOAT32, 0-90 mapped to 0-1 (configured: --intensity-max 90)"
    np.testing.assert_allclose(got, np.clip(photons / 90.0, 0, 1), rtol=1e-6)
    counts = np.arange(40, dtype=np.uint16) * 1000
    scale, _ = scale_of(RosRecording(cloud_mcap(tmp_path / "u.mcap", XYZI[:3] + [("intensity", "<u2")], counts)))
    assert scale == "intensity field 'intensity' UINT16, 0-65535 mapped to 0-1 (the full UINT16 range)"


def test_inspect_prints_the_intensity_scale_in_one_line(tmp_path):
    path = cloud_mcap(tmp_path / "v.mcap", XYZI, np.linspace(0, 212, 40, dtype=np.float32))
    with console.capture() as cap:
        assert inspect_recording(path)
    lines = [line for line in cap.get().splitlines() if line.startswith("intensity: ")]
    assert lines == [
        "intensity: intensity field 'intensity' FLOAT32, 0-255 mapped to 0-1 (values up to 212 in the first scan are not in [0, 1]: taken as 0-255)"
    ]
