"""Defective recordings are refused or repaired with a note, never ingested wrong: LiDAR scans missing,
non-finite OXTS packets, stamps out of order or repeated (KITTI raw drives and MCAP, real writers)."""

from __future__ import annotations

import numpy as np
import pytest

from topotraj.toolkit.errors import InputFormatError
from topotraj.toolkit.track import NONFINITE_NOTE, PoseTrack, increasing_rows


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


def test_increasing_rows_drops_the_fewest_and_keeps_the_first_of_a_repeat():
    for t, kept in (
        ([0, 1, 2, 3], [0, 1, 2, 3]),
        ([0, 1, 1, 2], [0, 1, 3]),
        ([0, 1, 2, 99, 3, 4], [0, 1, 2, 4, 5]),  # a stamp jumping ahead
        ([0, 1, 2, -9, 3, 4], [0, 1, 2, 4, 5]),  # a stamp jumping back
        ([], []),
    ):
        assert np.flatnonzero(increasing_rows(np.array(t, np.int64))).tolist() == kept
