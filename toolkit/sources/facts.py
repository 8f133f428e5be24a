"""The facts of a recording that the training verdict (:mod:`topotraj.toolkit.verdict`) looks at.

Read from an open :class:`~.base.Recording`: its pose track (or why there is none), the LiDAR topic, 2-D
laser scans and raw packet topics beside it, whether the first and middle scans lie in one plane, how far
the drive goes, and whether the scan and pose clocks overlap. ``ingest`` passes what it computed already
(its track, keyframes, samples); ``inspect`` lets this module compute them.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..errors import TopotrajError
from ..labels.keyframes import select_keyframes
from ..labels.samples import LabelParams
from ..track import PoseTrack
from ..verdict import (
    LASERSCAN,
    PLANE_TOLERANCE_M,
    WORLD_FRAMES,
    RecordingFacts,
    is_constant,
    plane_distance_m,
    raw_packet_reason,
)
from .base import Recording

READ_TYPES = frozenset(
    {
        "sensor_msgs/msg/PointCloud2",
        "sensor_msgs/msg/NavSatFix",
        "sensor_msgs/msg/Imu",
        "nav_msgs/msg/Odometry",
        "tf2_msgs/msg/TFMessage",
    }
)
"""Message types ingest reads; a topic of one of them that had to be skipped is named in the verdict."""


def _notes(rec: Recording) -> dict[str, Any]:
    """The recording's notes, without computing its file hashes (``RosRecording.info`` does on first use)."""
    info = getattr(rec, "_info", None)
    return (info if info is not None else rec.info).notes


def _pose(rec: Recording, track: PoseTrack | None) -> tuple[PoseTrack | None, str | None, str]:
    """(track, "topic (kind)" or the source, why there is none)."""
    if track is None:
        resolve = getattr(rec, "_resolve_pose", None)
        if resolve is not None:  # a ROS recording says why without the long error sentence
            res = resolve()
            if res.track is None:
                return None, None, res.reason
            track = res.track
        else:
            try:
                track = rec.pose_track()
            except TopotrajError as e:
                return None, None, str(e)
    pose = _notes(rec).get("pose") or {}
    label = f"{pose['topic']} ({pose['kind']})" if pose.get("topic") else track.source or "the recording's poses"
    return track, label, ""


def sensor_transform(track: PoseTrack) -> str | None:
    """A sentence where ``track`` is a constant transform from a frame that is no world frame (a sensor
    mounting published on /tf, e.g. cloud→radar), else None."""
    parent = track.meta.get("local_frame")
    if parent is None or str(parent) in WORLD_FRAMES or not is_constant(track.xy, track.yaw_rad):
        return None
    chain = track.meta.get("chain") or f"{parent}->?"
    ident = bool(np.allclose(track.xy, 0.0, atol=1e-6) and np.allclose(track.yaw_rad, 0.0, atol=1e-6))
    return (
        f"{track.meta.get('topic', '/tf')} {chain.replace('->', '→')} is the same transform in all {len(track)} poses"
        + (" (the identity)" if ident else "")
        + f", and {parent!r} is no world frame (map, odom, world)"
    )


def _planar(rec: Recording, topic: str) -> str | None:
    """A sentence where the first and the middle scan lie in one plane (a 2-D scanner's cloud), else None."""
    t = rec.scan_times_ns()
    if len(t) == 0:
        return None
    picks = np.unique([0, len(t) // 2])
    dists, points = [], 0
    try:
        for scan in rec.read_scans(picks):
            dists.append(plane_distance_m(scan.points))
            points += len(scan.points)
    except TopotrajError:  # a scan that cannot be decoded: ingest says so itself
        return None
    if not dists or max(dists) > PLANE_TOLERANCE_M:
        return None
    return f"every point of {topic} lies within {max(dists) * 100:.1f} cm of one plane ({points} points in {len(dists)} scans)"


def travel_m(xy: np.ndarray) -> float:
    """Path length (m) of a track (N, 2)."""
    return float(np.hypot(*np.diff(np.asarray(xy, np.float64), axis=0).T).sum()) if len(xy) > 1 else 0.0


def recording_facts(
    rec: Recording,
    *,
    params: LabelParams | None = None,
    lidar: bool = True,
    track: PoseTrack | None = None,
    keyframes: int | None = None,
    labelled: bool | None = None,
    samples: int | None = None,
    drops: dict[str, Any] | None = None,
    error: str | None = None,
    check_plane: bool = True,
) -> RecordingFacts:
    """The facts of ``rec`` (see :class:`~topotraj.toolkit.verdict.RecordingFacts`).

    ``lidar`` False: ``--no-lidar`` was given. ``track``/``keyframes``/``samples``/``drops``: what an ingest
    computed (else the pose track is read and its keyframes counted here). ``check_plane``: decode the first
    and middle scan to tell a 2-D scanner's cloud (two scans decoded).
    """
    params = params or LabelParams()
    topics: dict[str, Any] = dict(getattr(rec, "topics", {}) or {})
    types = {name: info.msgtype for name, info in topics.items() if info.count > 0}
    track, pose, no_pose = _pose(rec, track)
    lidar_topic = getattr(rec, "lidar_topic", None) if rec.has_lidar else None
    if rec.has_lidar and lidar_topic is None:
        lidar_topic = "velodyne_points"  # KITTI
    facts: dict[str, Any] = {
        "pose": pose,
        "no_pose": no_pose,
        "lidar": lidar_topic,
        "lidar_skipped": not lidar and rec.has_lidar,
        "laser_scans": tuple(sorted(t for t, typ in types.items() if typ == LASERSCAN)),
        "packets": tuple(sorted((t, typ) for t, typ in types.items() if raw_packet_reason(typ))),
        "labelled": labelled,
        "samples": samples,
        "drops": dict(drops or {}),
        "error": error,
        "params": params,
        "skipped": {  # only those of a type ingest reads matter to the verdict
            t: s["reason"] for t, s in (_notes(rec).get("skipped_topics") or {}).items() if s["type"] in READ_TYPES
        },
    }
    if track is not None:
        facts["sensor_transform"] = sensor_transform(track)
        facts["keyframes"] = keyframes if keyframes is not None else len(select_keyframes(track.xy, params.keyframe_spacing_m))
        facts["travel_m"] = travel_m(track.xy)
        facts["duration_s"] = float(track.t_ns[-1] - track.t_ns[0]) / 1e9 if len(track) else 0.0
        if lidar_topic is not None and getattr(rec, "scan_pose_track", None) is None:
            facts["clocks"] = _clocks(rec, track)
    if lidar_topic is not None and lidar and check_plane:
        facts["planar"] = _planar(rec, lidar_topic)
    return RecordingFacts(**facts)


def _clocks(rec: Recording, track: PoseTrack) -> str | None:
    from .ros.summary import clock_mismatch

    scan_t = rec.scan_times_ns()
    if len(scan_t) == 0 or len(track) == 0:
        return None
    return clock_mismatch((int(scan_t.min()), int(scan_t.max())), (int(track.t_ns[0]), int(track.t_ns[-1])))
