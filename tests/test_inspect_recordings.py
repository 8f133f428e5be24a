"""``topotraj inspect RECORDING`` on valid recordings that hold little: no messages, only attachments or
metadata, no statistics, topics without messages, bag metadata whose counts are not the rows."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
from mcap.writer import Writer
from test_ros_layouts import GNSS, LIDAR, N, small_ros2_messages, write_layout
from test_ros_sources import write_ros2_bag

from topotraj.cli._common import console
from topotraj.cli.inspect_cmd import inspect_recording


def inspect_text(path: Path) -> str:
    """What ``topotraj inspect`` prints for ``path`` (it must not raise)."""
    with console.capture() as cap:
        assert inspect_recording(path)
    return cap.get()


def write_without_messages(path: Path, *, attachment: bool = False, metadata: bool = False, channel: bool = False) -> Path:
    with path.open("wb") as f:
        w = Writer(f)
        w.start(profile="ros2", library="topotraj-tests")
        if channel:
            w.register_channel("/rosout", "cdr", w.register_schema("rcl_interfaces/msg/Log", "ros2msg", b"uint8 level\n"))
        if attachment:
            w.add_attachment(1, 1, "calib.yaml", "text/yaml", b"a: 1\n")
        if metadata:
            w.add_metadata("info", {"robot": "r1"})
        w.finish()
    return path


@pytest.mark.parametrize("kind", ["empty", "attachment", "metadata", "attachment+metadata", "channel without messages"])
def test_mcap_without_messages_is_shown_not_a_traceback(tmp_path, kind):
    path = write_without_messages(
        tmp_path / "x.mcap", attachment="attachment" in kind, metadata="metadata" in kind, channel="channel" in kind
    )
    out = inspect_text(path)
    assert "0 messages" in out
    if "channel" in kind:
        assert re.search(r"/rosout\s.*Log\s.*\b0\b\s.*-", out)
    else:
        assert "no topics" in out


def test_topic_with_0_messages_next_to_busy_ones(tmp_path):
    out = inspect_text(write_layout(tmp_path / "r.mcap", empty_topic=True))
    assert re.search(r"/rosout\s.*\b0\b\s.*-", out) and re.search(rf"{LIDAR}\s.*\b{N}\b", out)


def test_no_statistics_record_says_counted_by_a_scan(tmp_path):
    out = inspect_text(write_layout(tmp_path / "ns.mcap", use_statistics=False))
    assert "no statistics record: topics counted by a scan" in out
    assert f"{2 * N + 1} messages" in out


@pytest.mark.parametrize("listed", [7, 0])
def test_sqlite3_bag_whose_metadata_counts_differ_from_its_rows(tmp_path, listed):
    bag = write_ros2_bag(tmp_path / "bag", small_ros2_messages())
    meta = bag / "metadata.yaml"
    pattern = r"(topics_with_message_count:\s*- message_count: )\d+(\s*topic_metadata:\s*name: (\S+))"
    first = re.search(pattern, meta.read_text())
    assert first is not None
    meta.write_text(re.sub(pattern, rf"\g<1>{listed}\g<2>", meta.read_text(), count=1))
    out = inspect_text(bag)
    assert f"{first.group(3)} {listed} listed, {N} read" in out
    assert re.search(rf"{GNSS}\s.*\b{N}\b", out) and re.search(rf"{LIDAR}\s.*\b{N}\b", out)


def test_scan_and_pose_clocks_that_do_not_overlap_are_one_line_with_both_ranges(tmp_path):
    from test_ros_layouts import write_messages
    from test_ros_sources import TS2, navsat

    sim = [m for m in small_ros2_messages() if m[0] == LIDAR]  # wall clock (2023)
    fixes = [(GNSS, m[1], navsat(TS2, 10**9 + k * 10**8, "gps", 48.0 + k * 1e-5, 11.0)) for k, m in enumerate(sim)]
    out = inspect_text(write_messages(tmp_path / "sim.mcap", sim + fixes))
    line = next(x for x in out.splitlines() if x.startswith("clocks:"))
    assert "do not overlap: scans 2023-11-14T22:13:20.000 + 0.4 s, poses 1970-01-01T00:00:01.000 + 0.4 s" in line


def test_inspect_prints_the_lidar_choice_and_the_alternatives(tmp_path):
    import numpy as np
    from test_ros_layouts import T0, write_messages
    from test_ros_sources import TS2, xyzi_cloud

    rng = np.random.default_rng(2)
    radar = [("/radar", T0 + k * 10**7, xyzi_cloud(TS2, T0 + k * 10**7, "radar", rng.normal(0, 9, (8, 4)))) for k in range(20)]
    out = inspect_text(write_messages(tmp_path / "r.mcap", small_ros2_messages() + radar))
    assert f"LiDAR: {LIDAR} (50 points, {N} messages) chosen (most points per message) over /radar (8 points, 20" in out
