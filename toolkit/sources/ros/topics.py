"""Which topics of a recording :class:`~.reader.RosRecording` reads, found by message type.

Each role (IMU, GNSS, odometry) takes the busiest topic of its type unless one is given, which is then
checked, the LiDAR the PointCloud2 topic with the largest clouds (else a raw packet topic, :mod:`.packets`);
the pose candidates are tried in the order NavSatFix, /tf, Odometry.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

from ...errors import SourceError
from .base import TopicInfo
from .packets import PACKET_TYPES

POINTCLOUD2 = "sensor_msgs/msg/PointCloud2"
NAVSATFIX = "sensor_msgs/msg/NavSatFix"
IMU = "sensor_msgs/msg/Imu"
ODOMETRY = "nav_msgs/msg/Odometry"
TFMESSAGE = "tf2_msgs/msg/TFMessage"
POSE_TYPES = {NAVSATFIX: "navsatfix", TFMESSAGE: "tf", ODOMETRY: "odometry"}
"""Message type of a pose topic → the kind of track it gives."""


def topic_listing(topics: Mapping[str, TopicInfo], limit: int = 20) -> str:
    """ "/a (Type, 12), /b (Type, 3), …" for error messages: at most ``limit`` topics, sorted by name."""
    items = [f"{t} ({i.msgtype.split('/')[-1]}, {i.count})" for t, i in sorted(topics.items())]
    if not items:
        return "none"
    more = len(items) - limit
    return ", ".join(items[:limit]) + (f" and {more} more" if more > 0 else "")


def check_topic(path: Path, topics: Mapping[str, TopicInfo], role: str, types: set[str], topic: str) -> str:
    """The message type of ``topic``, after checking that it exists and is one of ``types`` (else SourceError)."""
    info = topics.get(topic)
    if info is None:
        raise SourceError(f"{path} has no topic {topic!r} for the {role}; its topics are {topic_listing(topics)}")
    if info.msgtype not in types:
        raise SourceError(
            f"{path}: topic {topic} is {info.msgtype}, not {' or '.join(sorted(types))} as the {role} needs; "
            f"its topics are {topic_listing(topics)}"
        )
    return info.msgtype


def pick_topic(
    path: Path, topics: Mapping[str, TopicInfo], role: str, types: set[str], override: str | None, notes: dict
) -> str | None:
    """``override`` (checked), else the topic of one of ``types`` with the most messages (ties: by name).

    Where several topics qualify, the choice is written to ``notes["topic_choices"][role]``.
    """
    if override is not None:
        check_topic(path, topics, role, types, override)
        return override
    cands = [i for i in topics.values() if i.msgtype in types and i.count > 0]
    if not cands:
        return None
    best = sorted(cands, key=lambda i: (-i.count, i.topic))[0]
    if len(cands) > 1:
        notes.setdefault("topic_choices", {})[role] = (
            f"{best.topic} chosen (most messages) over {', '.join(sorted(i.topic for i in cands if i is not best))}"
        )
    return best.topic


def pick_lidar(
    path: Path, topics: Mapping[str, TopicInfo], override: str | None, points: Mapping[str, int], notes: dict
) -> str | None:
    """``override`` (checked), else the PointCloud2 topic with the most points per message (``points``: of a
    sample message per topic), then the most messages: a radar target list or a cluster cloud sends more,
    smaller clouds than the LiDAR. The choice and the alternatives go to ``notes["topic_choices"]["LiDAR"]``.
    """
    if override is not None:
        if override in topics and topics[override].msgtype in PACKET_TYPES:  # raw packets, decoded (.packets)
            return override
        return pick_topic(path, topics, "LiDAR", {POINTCLOUD2}, override, notes)
    if not any(i.msgtype == POINTCLOUD2 and i.count > 0 for i in topics.values()):
        return pick_packets(path, topics, notes)
    if len(points) < 2:
        return pick_topic(path, topics, "LiDAR", {POINTCLOUD2}, override, notes)
    cands = [i for i in topics.values() if i.msgtype == POINTCLOUD2 and i.count > 0]
    if not cands:
        return None
    ranked = sorted(cands, key=lambda i: (-points.get(i.topic, -1), -i.count, i.topic))
    best = ranked[0]

    def size(i: TopicInfo) -> str:
        n = points.get(i.topic)
        return f"{i.topic} ({'?' if n is None else n} points, {i.count} messages)"

    if len(ranked) > 1:
        others = ", ".join(size(i) for i in ranked[1:])
        notes.setdefault("topic_choices", {})["LiDAR"] = f"{size(best)} chosen (most points per message) over {others}"
    return best.topic


def pick_packets(path: Path, topics: Mapping[str, TopicInfo], notes: dict) -> str | None:
    """The raw LiDAR packet topic (:data:`~.packets.PACKET_TYPES`) with the most messages, for a recording with
    no PointCloud2; an Ouster driver's ``…imu_packets`` (the same message type) is not a LiDAR."""
    cands = {
        t: i for t, i in topics.items() if i.msgtype in PACKET_TYPES and i.count > 0 and "imu" not in t.rsplit("/", 1)[-1].lower()
    }
    return pick_topic(path, cands, "LiDAR", set(PACKET_TYPES), None, notes)


def _tf_named(topics: Mapping[str, TopicInfo], name: str) -> str | None:
    return name if topics.get(name, TopicInfo("", "", 0)).msgtype == TFMESSAGE else None


@dataclass(frozen=True)
class TopicChoice:
    """The topics a recording is read from (None where it has none)."""

    lidar: str | None
    imu: str | None
    tf: str | None  # "/tf" where it is a TFMessage topic
    tf_static: str | None  # "/tf_static" likewise
    pose_candidates: list[tuple[str, str]]  # (kind, topic), tried in this order


def choose_topics(
    path: Path,
    topics: Mapping[str, TopicInfo],
    notes: dict,
    *,
    lidar_topic: str | None = None,
    pose_topic: str | None = None,
    imu_topic: str | None = None,
    cloud_points: Mapping[str, int] | None = None,
) -> TopicChoice:
    """The LiDAR, IMU, /tf, /tf_static and pose topics; overrides are checked (SourceError if unusable).

    ``cloud_points``: points in a sample message of each PointCloud2 topic (see :func:`pick_lidar`).
    """
    lidar = pick_lidar(path, topics, lidar_topic, cloud_points or {}, notes)
    imu = pick_topic(path, topics, "IMU", {IMU}, imu_topic, notes)
    tf, tf_static = _tf_named(topics, "/tf"), _tf_named(topics, "/tf_static")
    if pose_topic is not None:
        cands = [(POSE_TYPES[check_topic(path, topics, "pose", set(POSE_TYPES), pose_topic)], pose_topic)]
    else:
        cands = []
        gnss = pick_topic(path, topics, "GNSS", {NAVSATFIX}, None, notes)
        if gnss:
            cands.append(("navsatfix", gnss))
        if tf and topics[tf].count:
            cands.append(("tf", tf))
        odom = pick_topic(path, topics, "odometry", {ODOMETRY}, None, notes)
        if odom:
            cands.append(("odometry", odom))
    return TopicChoice(lidar, imu, tf, tf_static, cands)
