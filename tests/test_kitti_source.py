"""KITTI raw OXTS reading, checked against pykitti and the reference keyframe CSVs."""

import math

import numpy as np
import pytest
from conftest import shared_path

from topotraj.toolkit.errors import InputFormatError, SourceError
from topotraj.toolkit.labels.keyframes import select_keyframes
from topotraj.toolkit.sources import open_recording
from topotraj.toolkit.sources.keyframe_csv import ReferenceKeyframeCsv
from topotraj.toolkit.sources.kitti import ODOMETRY_TO_RAW, KittiRawDrive, format_kitti_timestamp, parse_kitti_timestamps

SEQUENCES = ODOMETRY_TO_RAW


def test_poses_agree_with_pykitti():
    pykitti = pytest.importorskip("pykitti")
    base = shared_path("realdata", "kitti_raw_2011_09_26_drive_0001_oxts_only")
    data = pykitti.raw(str(base), "2011_09_26", "0001")
    ref = [o.T_w_imu for o in data.oxts]
    track = KittiRawDrive(base / "2011_09_26" / "2011_09_26_drive_0001_sync").pose_track()
    assert len(track) == len(ref) == 108
    # pykitti: spherical Mercator, true north up. Ours: UTM grid. Yaw differs by the meridian convergence.
    conv = track.yaw_rad - np.array([math.atan2(T[1, 0], T[0, 0]) for T in ref])
    assert np.ptp(conv) < 1e-4  # γ changes slightly with position along the drive
    assert np.rad2deg(conv.mean()) == pytest.approx(-0.43, abs=0.05)
    # Displacements agree after undoing that rotation, up to pykitti's spherical scale (< 0.3 %).
    d_ours = track.xy - track.xy[0]
    c, s = np.cos(-conv.mean()), np.sin(-conv.mean())
    d_ours = d_ours @ np.array([[c, s], [-s, c]])
    d_ref = np.array([T[:2, 3] for T in ref])
    dist = np.hypot(*d_ref.T)
    err = np.hypot(*(d_ours - d_ref).T)
    assert dist.max() > 50  # the drive moves
    assert np.all(err <= 0.003 * dist + 0.01)


def test_float_formatted_flags_and_nanosecond_stamps():
    drive = shared_path("kitti-oxts", SEQUENCES["00"])  # 2011_10_03 writes its flags as floats
    rec = KittiRawDrive(drive)
    track = rec.pose_track()
    assert len(track) == 4544
    assert track.meta["oxts"][0, 25:27].tolist() == [4.0, 8.0]  # navstat, numsats from "4.000…", "8.000…"
    stamps = (drive / "oxts" / "timestamps.txt").read_text().splitlines()
    assert format_kitti_timestamp(track.t_ns[0]) == stamps[0].strip()
    assert np.all(np.diff(track.t_ns) > 0)


@pytest.mark.parametrize("seq", sorted(SEQUENCES))
def test_keyframes_reproduce_the_reference_csv(seq):
    track = KittiRawDrive(shared_path("kitti-oxts", SEQUENCES[seq])).pose_track()
    ref = ReferenceKeyframeCsv(shared_path("kitti-topometric", f"kitti_{seq}.csv")).pose_track()
    ours = select_keyframes(track.xy, 2.0)
    # the reference's times are float-printed: match each row to the nearest OXTS frame (≤ 2 µs)
    j = np.clip(np.searchsorted(track.t_ns, ref.t_ns), 1, len(track) - 1)
    j = np.where(np.abs(track.t_ns[j - 1] - ref.t_ns) < np.abs(track.t_ns[j] - ref.t_ns), j - 1, j)
    assert np.abs(track.t_ns[j] - ref.t_ns).max() < 2_000
    assert abs(len(ours) - len(j)) <= 2
    exact = len(np.intersect1d(ours, j)) / len(j)
    near = np.mean(np.isin(j, ours) | np.isin(j - 1, ours) | np.isin(j + 1, ours))
    if seq == "10":
        assert np.array_equal(ours, j)  # 366 of 366, frame for frame
    else:
        # near-ties at the 2 m threshold shift the following keyframes by one frame
        assert exact >= 0.65 and near >= 0.95, (exact, near)


def test_reference_csv_has_track_heading():
    rec = open_recording(shared_path("kitti-topometric", "kitti_10.csv"))
    track = rec.pose_track()
    assert track.heading_source == "track" and not rec.has_lidar
    assert len(track) == 366
    assert len(select_keyframes(track.xy)) == 366  # rows are already keyframes


def _drive(tmp_path, packets, stamps):
    d = tmp_path / "2011_01_01" / "2011_01_01_drive_0001_sync" / "oxts"
    (d / "data").mkdir(parents=True)
    for i, p in enumerate(packets):
        (d / "data" / f"{i:010d}.txt").write_text(p)
    (d / "timestamps.txt").write_text(stamps)
    return d.parent


GOOD = "48.98 8.39 116.0 0 0 1.0 " + "0 " * 17 + "0.1 0.1 4 8 5 5 6\n"


def test_bad_oxts_names_the_file(tmp_path):
    drive = _drive(tmp_path, [GOOD, "48.98 8.39 116.0 0 0\n"], "2011-01-01 10:00:00.000000000\n2011-01-01 10:00:00.100000000\n")
    with pytest.raises(InputFormatError, match=r"0000000001.txt: expected 30 OXTS fields, found 5"):
        KittiRawDrive(drive).pose_track()


def test_blank_and_duplicate_timestamps_are_dropped_and_counted(tmp_path):
    stamps = "2011-01-01 10:00:00.000000000\n\n2011-01-01 10:00:00.000000000\n2011-01-01 10:00:00.300000000\n"
    drive = _drive(tmp_path, [GOOD] * 4, stamps)
    rec = KittiRawDrive(drive)
    track = rec.pose_track()
    assert track.frame_index.tolist() == [0, 3]
    assert rec.info.notes["dropped_without_timestamp"] == 1
    assert rec.info.notes["dropped_duplicate_timestamp"] == 1


def test_not_a_drive(tmp_path):
    with pytest.raises(SourceError, match="no oxts/data folder"):
        KittiRawDrive(tmp_path)
    (tmp_path / "x.txt").write_text("hello")
    with pytest.raises(SourceError, match="not a recording topotraj knows"):
        open_recording(tmp_path / "x.txt")


def test_bad_timestamp_line(tmp_path):
    (tmp_path / "timestamps.txt").write_text("2011-01-01 10:00:00.0\nyesterday\n")
    with pytest.raises(InputFormatError, match="line 2"):
        parse_kitti_timestamps(tmp_path / "timestamps.txt")
