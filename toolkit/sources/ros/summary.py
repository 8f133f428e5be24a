"""``summarize_recording``: what ``topotraj inspect RECORDING`` shows for an MCAP file or ROS bag.

Topics with types, counts and time spans; the topics ingest would use (LiDAR, pose, IMU, tf); one scan
decoded (fields, point count, intensity normalisation, extrinsics); the pose track's size, CRS and
heading source, or why there is none. Everything is plain JSON-able values.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from ...errors import TopotrajError
from ...verdict import verdict
from ..facts import recording_facts
from .base import TopicInfo
from .counts import count_mismatch
from .pointcloud2 import POINTFIELD_NAMES, cloud_fields
from .reader import RosRecording


def _span(t0: int | None, t1: int | None) -> dict:
    if t0 is None or t1 is None:
        return {"start_ns": None, "end_ns": None, "duration_s": None}
    return {"start_ns": int(t0), "end_ns": int(t1), "duration_s": round((t1 - t0) / 1e9, 6)}


def _rate(count: int, t0: int | None, t1: int | None) -> float | None:
    """Messages per second over a topic's span ((count − 1) / span), None for fewer than 2 or no span."""
    if count < 2 or t0 is None or t1 is None or t1 <= t0:
        return None
    return round((count - 1) / ((t1 - t0) / 1e9), 3)


def summarize_recording(path: str | Path, *, decode_scan: bool = True, **options: Any) -> dict:
    """A JSON-able summary of a recording; ``options`` are :class:`RosRecording` keyword arguments.

    Reads every message's log time once (no decoding) for the per-topic time spans, decodes the pose
    topics for the track summary and, with ``decode_scan``, the first scan.
    """
    rec = RosRecording(path, **options)
    spans: dict[str, list[int]] = {}
    with rec._open() as be:  # one pass; only the first bytes of each message are needed (indexed MCAP: read so)
        for raw, _, _ in be.pass_messages((), list(rec.topics)):
            s = spans.get(raw.topic)
            if s is None:
                spans[raw.topic] = [raw.log_ns, raw.log_ns, 1]
            else:
                s[0], s[1], s[2] = min(s[0], raw.log_ns), max(s[1], raw.log_ns), s[2] + 1
    topics = []
    for name, info in sorted(rec.topics.items()):
        span = spans.get(name)
        t0, t1, seen = (span[0], span[1], span[2]) if span else (None, None, 0)
        topics.append({"topic": name, "type": info.msgtype, "count": int(seen), **_span(t0, t1), "rate_hz": _rate(seen, t0, t1)})
    all_t = [v for s in spans.values() for v in s[:2]]
    out: dict[str, Any] = {
        "path": str(rec.path),
        "format": rec.kind,
        "files": [str(p) for p in rec._files],
        "size_bytes": int(sum(p.stat().st_size for p in rec._files if p.is_file())),
        "message_count": int(sum(s[2] for s in spans.values())),
        **_span(min(all_t) if all_t else None, max(all_t) if all_t else None),
        "topics": topics,
    }
    pose: dict[str, Any]
    track = None
    try:
        track = rec.pose_track()
        pose = {
            "topic": rec.info.notes["pose"]["topic"],
            "kind": rec.info.notes["pose"]["kind"],
            "count": len(track),
            "crs": track.crs,
            "heading_source": track.heading_source,
            "vehicle_frame": rec.info.notes["pose"]["vehicle_frame"],
            **_span(int(track.t_ns[0]), int(track.t_ns[-1])),
        }
    except TopotrajError as e:
        pose = {"topic": None, "error": str(e)}
    out["uses"] = {
        "lidar": rec.lidar_topic,
        "pose": pose.get("topic"),
        "imu": rec.info.notes.get("pose", {}).get("imu_topic"),  # only when its orientation gives the heading
        "tf": rec.tf_topic if pose.get("kind") == "tf" else None,  # /tf is read only for /tf poses
        "tf_static": rec.tf_static_topic,
    }
    out["pose"] = pose
    scan: dict[str, Any] = {"topic": rec.lidar_topic, "count": 0}
    try:
        scan["count"] = len(rec.scan_times_ns()) if rec.has_lidar else 0
    except TopotrajError as e:  # raw packets that cannot be indexed (Ouster without its metadata): said, not fatal
        if rec._packets is None:
            raise
        scan["error"] = str(e)
    if rec.has_lidar and "error" not in scan:
        t = rec.scan_times_ns()
        if len(t):  # (none where the listed count was wrong)
            scan.update(_span(int(t.min()), int(t.max())))
        if decode_scan and len(t):
            try:
                scan.update(_first_scan(rec))
            except TopotrajError as e:
                scan["error"] = str(e)
    elif not rec.has_lidar:
        scan["error"] = rec._no_lidar_message()
    out["scan"] = scan
    out["notes"] = {k: v for k, v in rec.info.notes.items()}
    if rec.lidar_topic and "lidar_packets" in out["notes"]:
        out["notes"]["packets"] = packets_line(out["notes"]["lidar_packets"], scan.get("error"))
    if rec.has_lidar and pose.get("topic") and scan.get("start_ns") is not None:
        # Ingest interpolates a pose at each scan stamp: both must be on one clock and overlap.
        lo, hi = max(scan["start_ns"], pose["start_ns"]), min(scan["end_ns"], pose["end_ns"])
        out["scan_pose_overlap_s"] = round(max(0, hi - lo) / 1e9, 6)
        clocks = clock_mismatch((scan["start_ns"], scan["end_ns"]), (pose["start_ns"], pose["end_ns"]))
        if clocks:
            out["notes"]["clocks"] = clocks
    counts = counts_line(rec.topics, {t["topic"]: t["count"] for t in topics})
    if counts:
        out["notes"]["counts"] = counts
    facts = recording_facts(rec, track=track, check_plane=decode_scan and not scan.get("error"))
    out["verdict"] = verdict(facts).to_dict()
    return out


def _range(span: tuple[int, int]) -> str:
    start = str(np.datetime64(int(span[0]), "ns"))[:23]
    return f"{start} + {(span[1] - span[0]) / 1e9:.1f} s"


CLOCK_GAP_NS = 1_000_000_000
"""Scan and pose stamp ranges further apart than this (1 s) are on different clocks; closer ones are one clock."""


def clock_mismatch(scans: tuple[int, int], poses: tuple[int, int]) -> str | None:
    """One line with both time ranges where the scan and pose stamps (first, last in ns) lie more than
    :data:`CLOCK_GAP_NS` apart, e.g. wall-clock scans and simulated-time poses; None where they overlap or
    nearly do (a short recording whose one scan and one pose are a few ms apart is not a clock problem)."""
    if max(scans[0], poses[0]) - min(scans[1], poses[1]) <= CLOCK_GAP_NS:
        return None
    return (
        f"the scan and pose clocks do not overlap: scans {_range(scans)}, poses {_range(poses)}; one is probably "
        "wall-clock and the other simulated time (use_sim_time), so no scan gets a pose"
    )


def counts_line(listed: Mapping[str, TopicInfo], read: Mapping[str, int]) -> str | None:
    """One line naming the topics whose listed message count (bag metadata, MCAP statistics) is not the
    number of messages read, or None where all agree."""
    bad = count_mismatch(listed, read)
    return None if bad is None else f"the recording's message counts differ from its messages: {bad}; counted by a scan"


def packets_line(status: Mapping[str, Any], error: str | None) -> str:
    """One line on a raw packet LiDAR topic: decoded with which library (model, return mode), or why not."""
    if not status.get("decoded"):  # the verdict names the topic and says why
        return f"not decoded: {status['verdict']}"
    head = f"{status['topic']} holds raw {str(status['vendor']).capitalize()} packets ({status['type']})"
    if error:
        return f"{head}, not decoded: {error}"
    found = ", ".join(str(status[k]) for k in ("model", "return_mode", "udp_profile_lidar") if status.get(k))
    return f"{head}, decoded to points with {status['decoder']}" + (f" ({found})" if found else "")


def _ego_extent(pts: np.ndarray) -> dict | None:
    if len(pts) == 0:
        return None
    return {"min": [round(float(v), 3) for v in pts[:, :3].min(0)], "max": [round(float(v), 3) for v in pts[:, :3].max(0)]}


def _first_packet_scan(rec: RosRecording) -> dict:
    """Scan 0 of a raw packet topic, decoded: its point count, frame and intensity normalisation."""
    s = next(rec.read_scans(np.array([0])))
    notes = rec.info.notes
    frame = next(iter(notes.get("lidar_extrinsics", {})), None)
    return {
        "frame_id": frame,
        "packets": {k: v for k, v in notes.get("lidar_packets", {}).items() if not k.startswith("beam_")},  # angles: in the notes
        "points_kept": int(len(s.points)),
        "intensity": notes.get("intensity"),
        "extrinsics": notes.get("lidar_extrinsics", {}).get(frame) if frame else None,
        "ego_extent_m": _ego_extent(s.points),
    }


def _first_scan(rec: RosRecording) -> dict:
    """Fields and sizes of scan 0 as stored, and its point count after decoding into the ego frame."""
    if rec._packets is not None:
        return _first_packet_scan(rec)
    be, raw = rec._scan_message(0, rec._index())
    msg = be.decode(raw)
    fields = [
        {
            "name": f.name,
            "offset": f.offset,
            "datatype": POINTFIELD_NAMES.get(f.datatype, str(f.datatype)),
            "count": f.count,
        }
        for f in cloud_fields(msg)
    ]
    s = next(rec.read_scans(np.array([0])))
    pts = s.points
    return {
        "frame_id": msg.header.frame_id,
        "height": int(msg.height),
        "width": int(msg.width),
        "point_step": int(msg.point_step),
        "row_step": int(msg.row_step),
        "is_bigendian": bool(msg.is_bigendian),
        "fields": fields,
        "points_in_message": int(msg.height) * int(msg.width),
        "points_kept": int(len(pts)),
        "intensity": rec.info.notes.get("intensity"),
        "extrinsics": rec.info.notes.get("lidar_extrinsics", {}).get(msg.header.frame_id.lstrip("/")),
        "ego_extent_m": None
        if len(pts) == 0
        else {
            "min": [round(float(v), 3) for v in pts[:, :3].min(0)],
            "max": [round(float(v), 3) for v in pts[:, :3].max(0)],
        },
    }
