"""The pose builders of the ROS reader as pure functions over collected rows (no recording needed)."""

from __future__ import annotations

import numpy as np
import pytest

from topotraj.toolkit.sources.ros.poses import (
    LOCAL_CRS,
    FixRows,
    ImuRows,
    NoPose,
    OdomRows,
    TfRows,
    clean_stamps,
    dynamic_graph,
    first_frame,
    gnss_fixes,
    gnss_track,
    imu_yaw,
    odometry_track,
    static_graph,
    tf_track,
)
from topotraj.toolkit.sources.ros.scans import make_scan_index

S = 1_000_000_000
T0 = 1_700_000_000 * S


def yaw_quat(yaw: float) -> tuple[float, float, float, float]:
    return (0.0, 0.0, float(np.sin(yaw / 2)), float(np.cos(yaw / 2)))


def no_static(target: str, source: str) -> None:
    return None


def test_clean_stamps_fills_zeros_sorts_drops_duplicates_and_notes_it():
    t = np.array([T0 + 2, 0, T0 + 1, T0 + 1, T0 + 5])
    log = np.array([T0 + 2, T0 + 3, T0 + 1, T0 + 1, T0 + 5])
    meta: dict = {}
    ts, rows = clean_stamps(t, log, np.array([True, True, True, True, False]), meta)
    assert ts.tolist() == [T0 + 1, T0 + 2, T0 + 3] and rows.tolist() == [2, 0, 1]
    assert meta == {"zero_stamps_log_time_used": 1, "time_backwards": 1, "duplicate_stamps_dropped": 1}
    ts, rows = clean_stamps(np.array([T0, T0 + 1]), np.array([T0, T0 + 1]), meta=(clean := {}))
    assert rows.tolist() == [0, 1] and clean == {}


def test_first_frame_keeps_the_readers_or_chain():
    assert first_frame(["", "gps", "imu"]) == "gps" and first_frame(["", ""]) == "" and first_frame([]) is None


def fix_rows(n: int, status: int = 0) -> FixRows:
    rows = [(T0 + k * S // 10, T0 + k * S // 10, "gps", 49.0 + k * 1e-5, 8.4, 110.0, status) for k in range(n)]
    return FixRows.from_rows(rows)


def test_gnss_without_a_fix_or_messages_is_no_pose():
    with pytest.raises(NoPose, match="none of its 3 NavSatFix messages has a fix"):
        gnss_fixes(fix_rows(3, status=-1), "/fix")
    with pytest.raises(NoPose, match="no messages"):
        gnss_fixes(FixRows.from_rows([]), "/fix")


def test_gnss_track_with_imu_heading_and_without():
    fixes = gnss_fixes(fix_rows(10), "/fix")
    assert fixes.crs == "EPSG:32632" and fixes.frame == "gps" and fixes.frame_index.tolist() == list(range(10))
    imu = ImuRows.from_rows([(T0 + k * S // 20, 0, "imu", *yaw_quat(0.3), 0.0) for k in range(40)])
    yaw, how = imu_yaw(imu, "/imu", fixes.t_ns, "gps", no_static)
    assert yaw is not None and np.allclose(yaw, 0.3) and how.startswith("ins: /imu orientation (no /tf_static imu->gps")
    track = gnss_track(fixes, yaw, how, topic="/fix", imu_topic="/imu", source="rosbag1")
    assert track.heading_source == "ins" and track.source == "rosbag1 /fix + /imu" and track.meta["imu_topic"] == "/imu"
    assert np.allclose(track.yaw_rad, 0.3 + track.meta["meridian_convergence_rad"])
    north = gnss_track(fixes, None, "track: no sensor_msgs/Imu topic", topic="/fix", imu_topic=None, source="rosbag1")
    assert north.heading_source == "track" and np.allclose(north.yaw_rad, np.pi / 2, atol=0.02)
    assert "yaw_frame" not in fixes.meta  # the fixes are not changed by building a track


def test_imu_yaw_refuses_no_orientation_tilt_and_other_clocks():
    t = np.array([T0, T0 + S])
    flat = ImuRows.from_rows([(T0, 0, "imu", *yaw_quat(0.0), -1.0)])
    assert imu_yaw(flat, "/imu", t, None, no_static)[0] is None
    tilted = ImuRows.from_rows([(T0, 0, "imu", 0.0, float(np.sin(0.5)), 0.0, float(np.cos(0.5)), 0.0)])
    yaw, how = imu_yaw(tilted, "/imu", t, None, no_static)
    assert yaw is None and "from vertical" in how
    late = ImuRows.from_rows([(T0 + 100 * S, 0, "imu", *yaw_quat(0.0), 0.0)])
    assert "do not overlap" in imu_yaw(late, "/imu", t, None, no_static)[1]
    assert imu_yaw(None, None, t, None, no_static) == (None, "track: no sensor_msgs/Imu topic")


def test_odometry_track_drops_nonfinite_and_uses_its_frames():
    rows = [(T0 + k * S, T0 + k * S, "odom", "base_link", float(k), 0.0, 0.0, *yaw_quat(0.1)) for k in range(4)]
    rows[1] = rows[1][:4] + (float("nan"),) + rows[1][5:]
    track, frame = odometry_track(OdomRows.from_rows(rows), "/odom", "mcap-ros1")
    assert frame == "base_link" and track.crs == LOCAL_CRS and track.meta["nonfinite_dropped"] == 1
    assert track.frame_index.tolist() == [0, 2, 3] and np.allclose(track.yaw_rad, 0.1)
    assert odometry_track(OdomRows.from_rows(rows), "/odom", "x", frame="vehicle")[1] == "vehicle"


def test_tf_chain_track_and_graph_repairs():
    static = static_graph(TfRows.from_rows([(T0, [(T0, "base_link", "velo", 0.8, 0.0, 1.7, 0.0, 0.0, 0.0, 1.0)])]))
    msgs = [
        (
            T0 + k * S,
            [
                (0 if k == 0 else T0 + k * S, "map", "base_link", float(k), 0.0, 0.0, *yaw_quat(0.0)),
                (T0 + k * S, "base_link", "imu", 0.0, 0.0, 0.5, 0.0, 0.0, 0.0, 1.0),
            ],
        )
        for k in range(3)
    ]
    graph, notes = dynamic_graph(static, TfRows.from_rows(msgs))
    assert notes == {"tf_zero_stamps": "1 /tf transforms had a zero stamp; their log time is used"}
    assert ("base_link", "imu") in graph.static and ("base_link", "velo") in graph.static
    track, body = tf_track(graph, "/tf", "mcap-ros2")  # REP-105 base_link, not the sensor below it (imu is on /tf too)
    assert body == "base_link" and track.xy[:, 0].tolist() == [0.0, 1.0, 2.0] and track.meta["chain"] == "map->base_link"
    track, body = tf_track(graph, "/tf", "mcap-ros2", frame="base_link")
    assert body == "base_link" and track.source == "mcap-ros2 /tf map->base_link" and np.allclose(track.alt_m, 0.0)
    with pytest.raises(NoPose, match="no transforms"):
        tf_track(dynamic_graph(static, None)[0], "/tf", "x")


def test_scan_index_fills_zero_stamps_and_notes_order():
    notes: dict = {}
    index = make_scan_index([T0, T0 + 2, T0 + 1], [0, T0 + 5, T0 + 4], ["a", "b", "c"], [None] * 3, None, notes)
    assert index.t_ns.tolist() == [T0, T0 + 5, T0 + 4] and index.locs is None and not index.log_sorted
    assert notes["scan_stamps"].startswith("1 of 3 scans") and notes["scan_stamp_order"].startswith("1 scans")
