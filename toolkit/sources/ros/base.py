"""What every ROS file backend gives: :class:`TopicInfo`, :class:`RawMessage` and the :class:`Backend` ABC.

A backend reads raw messages (bytes, not decoded) of one recording: :mod:`.bag_backend` (rosbags'
``AnyReader``) and :mod:`.mcap_backend` (the ``mcap`` reader) implement it, :mod:`.open` picks one — as the
``mcap`` library's ``McapReader`` ABC and ``make_reader``. This module imports no backend, so the modules
that only need the types (:mod:`.counts`, :mod:`.topics`, :mod:`.poses`, :mod:`.scans`) stay leaves.

For indexed MCAP files (either backend) :meth:`Backend.pass_messages` reads the chunks directly
(:mod:`.mcap_chunks`): one pass in file order that decompresses each chunk at most once and, for the
LiDAR, only as far as its header, and hands back where each scan is so that
:meth:`Backend.read_located` can decompress exactly the chunks of the scans asked for later.

Every loop over a library's message iterator goes through :func:`guarded`, which turns what the library
raises on a corrupt file into one :class:`SourceError` naming the file, the topics and how far it got.
"""

from __future__ import annotations

import struct
from abc import ABC, abstractmethod
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NamedTuple, TypeVar

from ...errors import SourceError
from .lib_errors import CHUNK_ERRORS
from .mcap_chunks import ChunkMessage, Location, McapChunks

T = TypeVar("T")


@dataclass(frozen=True)
class TopicInfo:
    """A topic in a recording: ROS2-style type name (``sensor_msgs/msg/PointCloud2``) and message count."""

    topic: str
    msgtype: str
    count: int


class RawMessage(NamedTuple):
    topic: str
    log_ns: int
    data: bytes | memoryview
    ref: Any  # backend-specific handle used by ``decode`` (connection or schema/channel)


TYPE_ALIASES = {"tf/msg/tfMessage": "tf2_msgs/msg/TFMessage"}
"""Message types read as another with the same fields: ROS1's old ``tf/tfMessage`` is ``tf2_msgs/TFMessage``."""


def normalize_msgtype(name: str) -> str:
    """``sensor_msgs/PointCloud2`` (ROS1) → ``sensor_msgs/msg/PointCloud2``; ROS2 names unchanged; aliases
    (:data:`TYPE_ALIASES`) resolved."""
    parts = name.split("/")
    if len(parts) == 2:
        name = f"{parts[0]}/msg/{parts[1]}"
    return TYPE_ALIASES.get(name, name)


def header_stamp(data: bytes | memoryview, encoding: str) -> tuple[int, str]:
    """(stamp_ns, frame_id) of a message whose first field is ``std_msgs/Header``, read from raw bytes.

    ROS1: uint32 seq, uint32 sec, uint32 nsec, uint32 length + frame_id. CDR: 4-byte encapsulation
    header (byte 1 = 0 big endian, else little endian), int32 sec, uint32 nanosec, uint32 length +
    NUL-terminated frame_id. Lets scan times be listed without deserialising point data.

    Raises ``struct.error`` or ``IndexError`` when ``data`` is too short for the header it announces
    (also when ``data`` is only the first bytes of a message and its frame_id runs past them).
    """
    mv = memoryview(data)
    if encoding == "ros1":
        sec, nsec, n = struct.unpack_from("<III", mv, 4)
        end = 16 + n
    else:
        order = "<" if mv[1] & 1 else ">"  # CDR_LE = 1, PL_CDR_LE = 3, CDR2_LE = 7…; even = big endian
        sec, nsec, n = struct.unpack_from(order + "iII", mv, 4)
        end = 16 + max(0, n - 1)
    if end > len(mv):
        raise IndexError(f"the header's frame_id ({n} bytes) runs past the {len(mv)} bytes given")
    frame = bytes(mv[16:end]).decode("utf-8", "replace")
    return int(sec) * 1_000_000_000 + int(nsec), frame


def corrupt(path: Path, topics: Iterable[str], n: int, err: BaseException, also: Iterable[str] = ()) -> SourceError:
    """One line: reading ``topics`` (with ``also``, read in the same pass) of ``path`` failed after ``n``
    messages with ``err``; the file is corrupt."""
    what = ", ".join(sorted(topics)) or "all topics"
    others = sorted(set(also) - set(topics))
    with_others = f", in one pass with {', '.join(others)}" if others else ""
    detail = str(err).strip().rstrip(".") or type(err).__name__
    return SourceError(
        f"{path}: reading {what} failed after {n} messages{with_others} ({type(err).__name__}: {detail}); the "
        "file is corrupt — re-export it, or for a ROS1 bag try `rosbag reindex` / `rosbag fix`"
    )


def guarded(
    items: Iterator[T],
    errors: tuple[type[BaseException], ...],
    path: Path,
    topics: Iterable[str],
    also: Iterable[str] = (),
) -> Iterator[T]:
    """``items`` as they come, with what a library raises while producing one (``errors``) turned into
    :func:`corrupt`'s SourceError. Only the library's ``next`` is guarded: an error raised by the code
    consuming the items passes through untouched."""
    topics, also = list(topics), list(also)
    n = 0
    while True:
        try:
            item = next(items)
        except StopIteration:
            return
        except errors as e:
            raise corrupt(path, topics, n, e, also) from e
        n += 1
        yield item


class Backend(ABC):
    """Raw messages of one recording, with what it holds: topics, time span, notes; see :mod:`.open`.

    Attributes:
        path: the recording (file or bag folder) as given.
        kind: "rosbag1", "rosbag2-sqlite3", "rosbag2-mcap", "mcap-ros2", "mcap-ros1", …
        encoding: "ros1" or "cdr": how raw message bytes are laid out.
        files: the files read (a bag folder's storage and metadata).
        topics: topic → :class:`TopicInfo`.
        notes: what was repaired, noted or salvaged while opening (into ``RecordingInfo.notes``).
        start_ns, end_ns: log times of the first and last message (None without messages).
    """

    interleaved = True
    """Whether topics share storage units (chunks) so that reading one topic costs as much as reading all:
    then one pass should collect every topic needed. False for sqlite3 bags (one query per topic)."""
    cheap_seek = True
    """Whether :meth:`messages` with a ``start_ns`` skips to it without reading what comes before."""

    def __init__(self, path: Path, kind: str, encoding: str, files: list[Path]) -> None:
        self.path, self.kind, self.encoding, self.files = path, kind, encoding, files
        self.topics: dict[str, TopicInfo] = {}
        self.notes: dict = {}
        self.start_ns: int | None = None
        self.end_ns: int | None = None

    @abstractmethod
    def reopen(self) -> Backend:
        """A fresh reader of the same kind over the same file (no rescans)."""

    def messages(
        self,
        topics: Iterable[str],
        start_ns: int | None = None,
        stop_ns: int | None = None,
        *,
        blame: tuple[Iterable[str], Iterable[str]] | None = None,
    ) -> Iterator[RawMessage]:
        """Messages on ``topics`` with ``start_ns <= log time < stop_ns``, in log-time order where indexed.

        ``blame`` = (topics, others): what a corrupt-file error names, when not ``topics``.
        """
        wanted = list(dict.fromkeys(topics))
        named, others = blame or (wanted, ())
        return guarded(self._messages(wanted, start_ns, stop_ns), self._read_errors(), self.path, named, others)

    @abstractmethod
    def _messages(self, topics: list[str], start_ns: int | None, stop_ns: int | None) -> Iterator[RawMessage]:
        """:meth:`messages` as the library gives them (a generator: nothing is read before the first ``next``)."""

    @abstractmethod
    def _read_errors(self) -> tuple[type[BaseException], ...]:
        """What the library raises while reading messages of a corrupt file (:mod:`.lib_errors`)."""

    @abstractmethod
    def decode(self, msg: RawMessage) -> Any:
        """The message object (attributes as the ROS message) of ``msg``; SourceError where it does not decode."""

    def raw_encoding(self, msg: RawMessage) -> str:
        """ "ros1" or "cdr": the byte layout of ``msg.data``."""
        return self.encoding

    @abstractmethod
    def close(self) -> None:
        """Close every file the backend holds open."""

    # -- one pass for several topics; reading messages back by location ------------------------
    @abstractmethod
    def _mcap_chunks(self) -> McapChunks | None:
        """Direct chunk access where the file is an indexed MCAP whose channels map to this backend, else None."""

    @abstractmethod
    def _chunk_ref(self, channel_id: int) -> Any:
        """The ``RawMessage.ref`` of a message of ``channel_id`` read through :meth:`_mcap_chunks`."""

    @property
    def pass_order(self) -> str:
        """ "log": :meth:`pass_messages` yields each topic in log-time order (as :meth:`messages`);
        "file": in file order, which a stable sort by log time turns into the order of :meth:`messages`."""
        return "file" if self._mcap_chunks() is not None else "log"

    def pass_messages(
        self, topics: Iterable[str], head_topics: Iterable[str] = ()
    ) -> Iterator[tuple[RawMessage, Location | None, bool]]:
        """One pass over ``topics`` and ``head_topics``: (message, location, partial) in :attr:`pass_order`.

        For ``head_topics`` the message data may be only its first bytes (``partial``), enough for a
        std_msgs/Header; ``location`` (None where the backend cannot seek to single messages) is what
        :meth:`read_located` takes to read the whole message later.
        """
        topics, head = set(topics), set(head_topics)
        primary = head or topics  # the topics an error names first (the LiDAR in the metadata pass)
        chunks = self._mcap_chunks()
        if chunks is None:
            for raw in self.messages(topics | head, blame=(primary, topics)):
                yield raw, None, False
            return
        ids = {cid for cid, ch in chunks.channels.items() if ch.topic in topics}
        head_ids = {cid for cid, ch in chunks.channels.items() if ch.topic in head}
        m: ChunkMessage
        for m in guarded(chunks.messages(ids, head_ids), CHUNK_ERRORS, self.path, primary, topics):
            ch = chunks.channels[m.channel_id]
            yield RawMessage(ch.topic, int(m.log_time), m.data, self._chunk_ref(m.channel_id)), m.location, m.partial

    def read_located(self, loc: Location, log_ns: int) -> RawMessage:
        """The whole message at ``loc`` (from :meth:`pass_messages` of this file)."""
        chunks = self._mcap_chunks()
        if chunks is None:
            raise SourceError(f"{self.path}: messages of this {self.kind} recording cannot be read by location")
        ch = chunks.channels[loc.channel]
        try:
            data = chunks.read(loc, log_ns)
        except CHUNK_ERRORS as e:
            raise SourceError(
                f"{self.path}: reading a {ch.topic} message at log time {log_ns} ns failed ({type(e).__name__}: "
                f"{str(e).strip() or 'no detail'}); the file is corrupt or changed since it was indexed — re-export it"
            ) from e
        return RawMessage(ch.topic, int(log_ns), data, self._chunk_ref(loc.channel))

    def __enter__(self) -> Backend:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
