"""Which backend reads a recording, and the policy of opening it: rosbags where it can, the mcap reader
otherwise; a ROS2 bag folder without metadata.yaml read from its one storage file; a ROS1 bag without a
usable index refused, or with ``salvage`` read from a rebuilt copy. As rosbags' ``AnyReader`` facade and
the ``mcap`` library's ``make_reader``: callers ask :func:`open_backend` and get a :class:`~.base.Backend`.
"""

from __future__ import annotations

from pathlib import Path

from ...errors import SourceError, reason
from .. import ROS_STORAGE
from ..remote_file import RemoteRecordingFile
from .bag_backend import RosbagsBackend, SalvagedBagBackend, rebuilt_bag
from .base import Backend
from .damage import ROSBAG1_MAGIC, rosbag1_damage, rosbag1_refusal
from .lib_errors import rosbags_errors
from .mcap_backend import McapBackend, read_head, summary_gaps
from .mcap_chunks import check_chunk_indexes

MCAP_MAGIC = b"\x89MCAP0\r\n"


def sniff_format(path: Path) -> str:
    """ "rosbag2" (folder), "rosbag1", "mcap" or "db3" from the path and the file's magic bytes."""
    if path.is_dir():
        if (path / "metadata.yaml").exists():
            return "rosbag2"
        raise SourceError(
            f"{path} is a folder without metadata.yaml, so it is not a ROS2 bag; pass the bag folder, "
            "an .mcap file or a ROS1 .bag file"
        )
    if path.suffix == ".db3":
        return "db3"
    with path.open("rb") as f:
        head = f.read(16)
    if head.startswith(MCAP_MAGIC):
        return "mcap"
    if head.startswith(ROSBAG1_MAGIC):
        return "rosbag1"
    if not head:
        raise SourceError(f"{path} is empty; re-record or re-export it")
    raise SourceError(
        f"{path} is neither an MCAP file nor a ROS1 bag (unrecognised first bytes); pass an .mcap, a ROS1 "
        ".bag or a ROS2 bag folder"
    )


def open_backend(path: Path, *, salvage: bool = False) -> Backend:
    """The backend that reads ``path``: rosbags where it can, the mcap reader otherwise.

    ``salvage``: read an MCAP whose data section is cut off or corrupt up to the damage, or a ROS1 bag without
    a usable index from its complete chunks (noted), instead of refusing it.
    """
    if not path.exists():
        raise SourceError(f"{path} does not exist; pass an .mcap file, a ROS1 .bag or a ROS2 bag folder")
    if path.is_dir() and not (path / "metadata.yaml").exists():
        return open_unclosed_bag2(path, salvage=salvage)
    fmt = sniff_format(path)
    if fmt == "mcap":
        head = read_head(path)
        summary = head.summary
        if summary is not None:  # whichever library reads them, no chunk may claim an implausible size
            check_chunk_indexes(path, summary.chunk_indexes)
        # rosbags trusts the summary and reads unindexed files only in log-time order: give it only
        # indexed files whose summary is complete; the mcap reader scans the others. rosbags reads local files
        # only: an MCAP on object storage is read by the mcap reader through ranged reads (..remote_file).
        if (
            head.profile == "ros2"
            and not isinstance(path, RemoteRecordingFile)
            and summary is not None
            and summary.chunk_indexes
            and not summary_gaps(summary)
        ):
            try:
                return RosbagsBackend(path, fmt, summary)
            except rosbags_errors().read:  # an unreadable index, an odd schema: stream it
                pass
        return McapBackend(path, head, salvage=salvage)
    if fmt == "rosbag2":
        check_storage_chunks(path)
    try:
        return RosbagsBackend(path, fmt)
    except rosbags_errors().read as e:
        damage = rosbag1_damage(path, "index looks damaged" in reason(e)) if fmt == "rosbag1" else None
        if damage is None:
            raise open_error(path, fmt, e) from e
        if not salvage:
            raise SourceError(rosbag1_refusal(path, damage)) from e
    rebuilt = rebuilt_bag(path)
    if not rebuilt.messages:
        raise SourceError(
            f"{path}: {damage}, and no complete chunk could be read to rebuild it ({rebuilt.error}); nothing "
            "can be salvaged — re-copy the bag from where it was recorded"
        )
    try:
        return SalvagedBagBackend(path, damage, rebuilt)
    except rosbags_errors().read as e:
        raise open_error(path, fmt, e) from e


def check_storage_chunks(folder: Path) -> None:
    """The chunk sizes of a ROS2 bag folder's ``.mcap`` files checked before rosbags decompresses any
    (:func:`~.mcap_chunks.check_chunk_indexes`); a file whose header or summary cannot be read is left to rosbags
    to report."""
    for storage in sorted(folder.glob("*.mcap")):
        try:
            summary = read_head(storage).summary
        except SourceError:
            continue
        if summary is not None:
            check_chunk_indexes(storage, summary.chunk_indexes)


def open_unclosed_bag2(folder: Path, *, salvage: bool = False) -> Backend:
    """A ROS2 bag folder without metadata.yaml, which ``ros2 bag record`` writes only when it stops cleanly:
    its one storage file is read directly (metadata.yaml holds nothing the storage does not: counts and
    times come from the storage anyway), with a note; several files, whose order only metadata.yaml gives,
    are refused with what to do."""
    storage = sorted(p for p in folder.iterdir() if p.is_file() and p.suffix in ROS_STORAGE)
    if not storage:
        raise SourceError(
            f"{folder} is a folder without metadata.yaml or a .db3 / .mcap storage file, so it is not a ROS2 bag; "
            "pass the bag folder, an .mcap file or a ROS1 .bag file"
        )
    if len(storage) > 1:
        names = ", ".join(p.name for p in storage[:4]) + (", …" if len(storage) > 4 else "")
        raise SourceError(
            f"{folder} has no metadata.yaml (its recording was not closed) and {len(storage)} storage files "
            f"({names}), whose order only metadata.yaml gives; run `ros2 bag reindex {folder}` to write it, or "
            "ingest the storage files one by one"
        )
    backend = open_backend(storage[0], salvage=salvage)
    backend.notes["metadata"] = (
        f"the bag folder has no metadata.yaml (a `ros2 bag record` that is killed writes none): read its one "
        f"storage file {storage[0].name} directly; topics, counts and times are the storage's"
    )
    return backend


def open_error(path: Path, fmt: str, err: BaseException) -> SourceError:
    """One line on why rosbags cannot open a bag: an unsupported serialisation format is not corruption."""
    what = "ROS1 bag" if fmt == "rosbag1" else "ROS2 bag"
    text = reason(err)
    if "serialization format" in text.lower():
        return SourceError(
            f"{path}: its messages use a serialisation format that topotraj cannot read ({text}); only ROS "
            "cdr and ros1 messages are read — record or convert the bag with the default cdr format"
        )
    fix = "re-export it, or try `rosbag reindex`" if fmt == "rosbag1" else "re-export it"
    return SourceError(f"{path} cannot be opened as a {what} ({text}); the file is corrupt or incomplete — {fix}")
