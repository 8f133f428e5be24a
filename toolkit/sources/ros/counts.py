"""Message counts of a ROS 2 bag from its storage, where ``metadata.yaml`` may say otherwise.

rosbags takes a ROS 2 bag's per-topic counts and time span from ``metadata.yaml``, which a bag that was
cut off, merged or edited by hand can contradict (a count of 0 for a busy topic, or more than it holds).
Topics are picked by their counts (the LiDAR, the GNSS), so the counts are taken from the storage: the
rows of each sqlite3 file, the statistics record of each MCAP file.
"""

from __future__ import annotations

import sqlite3
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path

from .base import TopicInfo
from .lib_errors import MCAP_ERRORS


@dataclass(frozen=True)
class StorageCounts:
    """Messages per topic in a bag's storage files, and the span of their log times (ns; None without any)."""

    counts: dict[str, int]
    start_ns: int | None
    end_ns: int | None


def _sqlite_counts(path: Path) -> tuple[dict[str, int], list[int]]:
    """(messages per topic name, [first, last log time]) of one rosbag2 sqlite3 file (read-only)."""
    con = sqlite3.connect(f"{path.resolve().as_uri()}?mode=ro", uri=True)
    try:
        rows = con.execute(
            "SELECT topics.name, COUNT(*), MIN(messages.timestamp), MAX(messages.timestamp) "
            "FROM messages JOIN topics ON topics.id = messages.topic_id GROUP BY topics.name"
        ).fetchall()
    finally:
        con.close()
    times = [int(t) for _, _, lo, hi in rows for t in (lo, hi)]
    return {str(name): int(n) for name, n, _, _ in rows}, times


def _mcap_counts(path: Path) -> tuple[dict[str, int], list[int]] | None:
    """The same from one MCAP file's statistics record, or None where it has none."""
    from mcap.reader import SeekingReader

    with path.open("rb") as f:
        summary = SeekingReader(f).get_summary()
    if summary is None or summary.statistics is None:
        return None
    stats = summary.statistics
    counts: dict[str, int] = {}
    for cid, n in stats.channel_message_counts.items():
        channel = summary.channels.get(cid)
        if channel is None:
            return None
        counts[channel.topic] = counts.get(channel.topic, 0) + int(n)
    times = [int(stats.message_start_time), int(stats.message_end_time)] if stats.message_count else []
    return counts, times


def storage_counts(files: Iterable[Path]) -> StorageCounts | None:
    """What the ``.db3`` and ``.mcap`` files of a bag hold, or None where a file cannot be counted (a
    compressed file, an MCAP without statistics, an unreadable one): then the metadata stays as it is."""
    errors: tuple[type[Exception], ...] = (sqlite3.Error, *MCAP_ERRORS)
    counts: dict[str, int] = {}
    times: list[int] = []
    found = False
    for path in files:
        try:
            if path.suffix == ".db3":
                got: tuple[dict[str, int], list[int]] | None = _sqlite_counts(path)
            elif path.suffix == ".mcap":
                got = _mcap_counts(path)
            else:
                continue
        except errors:
            return None
        if got is None:
            return None
        found = True
        for topic, n in got[0].items():
            counts[topic] = counts.get(topic, 0) + n
        times += got[1]
    if not found:
        return None
    return StorageCounts(counts, min(times) if times else None, max(times) if times else None)


def count_mismatch(listed: Mapping[str, TopicInfo], read: Mapping[str, int], limit: int = 5) -> str | None:
    """The topics whose listed message count (bag metadata, MCAP statistics) is not the number of
    messages read, as "/a 7 listed, 5 read, …" (at most ``limit``), or None where all agree."""
    bad = [f"{t} {i.count} listed, {read.get(t, 0)} read" for t, i in sorted(listed.items()) if i.count != read.get(t, 0)]
    if not bad:
        return None
    more = f" and {len(bad) - limit} more" if len(bad) > limit else ""
    return ", ".join(bad[:limit]) + more
