"""Raw message access to MCAP files, ROS1 bags and ROS2 bag folders behind one small interface.

Two implementations:
- :class:`RosbagsBackend` — ``rosbags.highlevel.AnyReader`` for ROS1 ``.bag`` files (any chunk
  compression), ROS2 bag folders (sqlite3 or mcap storage) and ROS2-profile ``.mcap`` files;
- :class:`McapBackend` — the ``mcap`` reader with the mcap-ros1-support / mcap-ros2-support decoders, for
  ROS1-profile MCAP (which AnyReader does not read) and for MCAP files AnyReader refuses (no summary
  section, or a damaged one): those are read by streaming through the data section (:mod:`.damage` says
  what a damaged file loses and when it is refused).

Both yield messages as :class:`RawMessage` (bytes, not decoded) in log-time order where the file has an
index, so callers can skip what they do not need without paying for deserialisation.

For indexed MCAP files (either backend) :meth:`Backend.pass_messages` reads the chunks directly
(:mod:`.mcap_chunks`): one pass in file order that decompresses each chunk at most once and, for the
LiDAR, only as far as its header, and hands back where each scan is so that
:meth:`Backend.read_located` can decompress exactly the chunks of the scans asked for later.
"""

from __future__ import annotations

import atexit
import shutil
import struct
import tempfile
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal, NamedTuple

from mcap.exceptions import McapError

from ...errors import SourceError, reason
from .. import ROS_STORAGE
from .bag1_index import RebuiltIndex, rebuild_index
from .counts import count_mismatch, storage_counts
from .damage import (
    ROSBAG1_MAGIC,
    DataSection,
    data_damage,
    read_footer,
    refusal,
    rosbag1_damage,
    rosbag1_refusal,
    salvage_note,
    summary_damage,
)
from .lib_errors import CHUNK_ERRORS, MCAP_ERRORS, SUMMARY_ERRORS, rosbags_errors
from .mcap_chunks import ChunkMessage, Location, McapChunks

if TYPE_CHECKING:
    from mcap.decoder import DecoderFactory

MCAP_MAGIC = b"\x89MCAP0\r\n"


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


NO_STATISTICS = "no statistics record"


def summary_gaps(summary: Any) -> list[str]:
    """What an MCAP summary section lacks to describe the data section in full ([] where it is complete).

    Complete: a statistics record whose channel and schema counts are those the summary lists, and every
    channel that the statistics or the chunk indexes name, and every schema of a listed channel (id 0:
    schemaless), listed. Writers may leave channels and schemas in the data section only
    (``repeat_channels`` / ``repeat_schemas`` off): then only a scan finds them.
    """
    if summary is None:
        return ["no summary section"]
    gaps = []
    stats = summary.statistics
    if stats is None:
        gaps.append(NO_STATISTICS)
    else:
        if stats.channel_count != len(summary.channels):
            gaps.append(f"it lists {len(summary.channels)} of {stats.channel_count} channels")
        if stats.schema_count != len(summary.schemas):
            gaps.append(f"it lists {len(summary.schemas)} of {stats.schema_count} schemas")
    named = set(stats.channel_message_counts if stats else ()) | {
        c for ci in summary.chunk_indexes for c in ci.message_index_offsets
    }
    if named - set(summary.channels):
        gaps.append(f"channels {sorted(named - set(summary.channels))} are not listed")
    schemas = {ch.schema_id for ch in summary.channels.values() if ch.schema_id} - set(summary.schemas)
    if schemas:
        gaps.append(f"schemas {sorted(schemas)} of its channels are not listed")
    return gaps


def _corrupt(path: Path, topics: Iterable[str], n: int, err: BaseException, also: Iterable[str] = ()) -> SourceError:
    what = ", ".join(sorted(topics)) or "all topics"
    others = sorted(set(also) - set(topics))
    with_others = f", in one pass with {', '.join(others)}" if others else ""
    detail = str(err).strip().rstrip(".") or type(err).__name__
    return SourceError(
        f"{path}: reading {what} failed after {n} messages{with_others} ({type(err).__name__}: {detail}); the "
        "file is corrupt — re-export it, or for a ROS1 bag try `rosbag reindex` / `rosbag fix`"
    )


@dataclass
class Backend:
    """What a reader over one recording provides; see the two subclasses."""

    path: Path
    kind: str = ""
    encoding: str = "cdr"  # "ros1" or "cdr": how raw message bytes are laid out
    topics: dict[str, TopicInfo] = field(default_factory=dict)
    notes: dict = field(default_factory=dict)
    files: list[Path] = field(default_factory=list)
    start_ns: int | None = None
    end_ns: int | None = None

    def reopen(self) -> Backend:
        """A fresh reader of the same kind over the same file (no rescans)."""
        raise NotImplementedError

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
        raise NotImplementedError

    def decode(self, msg: RawMessage) -> Any:
        raise NotImplementedError

    def raw_encoding(self, msg: RawMessage) -> str:
        """ "ros1" or "cdr": the byte layout of ``msg.data``."""
        return self.encoding

    # -- one pass for several topics; reading messages back by location ------------------------
    interleaved = True
    """Whether topics share storage units (chunks) so that reading one topic costs as much as reading all:
    then one pass should collect every topic needed. False for sqlite3 bags (one query per topic)."""
    cheap_seek = True
    """Whether :meth:`messages` with a ``start_ns`` skips to it without reading what comes before."""

    def _mcap_chunks(self) -> McapChunks | None:
        """Direct chunk access where the file is an indexed MCAP whose channels map to this backend."""
        return None

    def _chunk_ref(self, channel_id: int) -> Any:
        raise NotImplementedError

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
        n = 0
        it = chunks.messages(ids, head_ids)
        while True:
            try:
                m: ChunkMessage = next(it)
            except StopIteration:
                return
            except CHUNK_ERRORS as e:
                raise _corrupt(self.path, primary, n, e, topics) from e
            n += 1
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

    def close(self) -> None:
        pass

    def __enter__(self) -> Backend:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class RosbagsBackend(Backend):
    """``rosbags`` AnyReader over a ROS1 bag, a ROS2 bag folder, a ROS2 ``.db3`` or a ROS2-profile MCAP."""

    def __init__(self, path: Path, fmt: str):
        from rosbags.highlevel import AnyReader
        from rosbags.typesys import Stores, get_typestore

        super().__init__(path=path)
        self._fmt = fmt
        self.kind = {"rosbag1": "rosbag1", "mcap": "mcap-ros2", "db3": "rosbag2-sqlite3"}.get(fmt, "rosbag2")
        self.encoding = "ros1" if fmt == "rosbag1" else "cdr"
        if fmt == "rosbag2":
            self.files = sorted(p for p in path.iterdir() if p.suffix in (".db3", ".mcap", ".zstd", ".yaml"))
            storage = "mcap" if any(p.suffix == ".mcap" for p in self.files) else "sqlite3"
            self.kind = f"rosbag2-{storage}"
        else:
            self.files = [path]
        # Bags written before ROS2 Iron carry no type definitions; Humble's are the common ones.
        self._reader = AnyReader([path], default_typestore=get_typestore(Stores.ROS2_HUMBLE))
        self._chunks: McapChunks | None | Literal[False] = False  # False: not looked at yet
        self._refs: dict[int, Any] = {}
        self.interleaved = self.kind != "rosbag2-sqlite3"
        self._reader.open()
        try:
            self._describe()
        except BaseException:  # a bag that opens but cannot be described keeps no file open
            self.close()
            raise

    def _describe(self) -> None:
        """Topics, counts and time span from the open reader (and, for ROS 2 bags, their storage)."""
        self._by_topic: dict[str, list[Any]] = {}
        for c in self._reader.connections:
            self._by_topic.setdefault(c.topic, []).append(c)
        for topic, conns in self._by_topic.items():
            self.topics[topic] = TopicInfo(
                topic, normalize_msgtype(conns[0].msgtype), int(sum(max(c.msgcount, 0) for c in conns))
            )
        if self._reader.message_count:
            self.start_ns = int(self._reader.start_time)
            self.end_ns = int(self._reader.end_time) - 1
        if self._fmt in ("rosbag2", "db3"):
            self._count_storage()

    def _count_storage(self) -> None:
        """Counts and time span of a ROS 2 bag from its storage (sqlite3 rows, MCAP statistics) instead of
        metadata.yaml, which rosbags reports; where they differ, ``notes["counts"]`` says so."""
        found = storage_counts(self.files if self._fmt == "rosbag2" else [self.path])
        if found is None:
            return
        bad = count_mismatch(self.topics, found.counts)
        if bad is not None:
            self.notes["counts"] = (
                f"metadata.yaml's message counts differ from the bag's storage: {bad}; topics are picked and "
                "counted by what the storage holds"
            )
        self.topics = {t: TopicInfo(t, i.msgtype, found.counts.get(t, 0)) for t, i in self.topics.items()}
        self.start_ns, self.end_ns = found.start_ns, found.end_ns

    def reopen(self) -> RosbagsBackend:
        return RosbagsBackend(self.path, self._fmt)

    def _mcap_chunks(self) -> McapChunks | None:
        """Direct chunk access for a ROS2 ``.mcap`` file, or a ROS2 bag folder stored as one uncompressed-mode
        ``.mcap`` file (rosbags reads a folder's files one after the other, so one file keeps its order)."""
        if self._chunks is False:
            self._chunks = None
            path = None
            if self._fmt == "mcap":
                path = self.path
            elif self.kind == "rosbag2-mcap":
                mcaps = [p for p in self.files if p.suffix == ".mcap"]
                reader = self._reader.readers[0]
                if len(mcaps) == 1 and getattr(reader, "compression_mode", "unknown") in (None, ""):
                    path = mcaps[0]
            try:
                chunks = McapChunks(path) if path is not None else None
            except SUMMARY_ERRORS:  # no chunk index (or an unreadable summary): rosbags reads it by scanning
                chunks = None
            if chunks is not None:
                refs = self._connections_for(chunks)
                if refs is not None:
                    self._chunks, self._refs = chunks, refs
                else:
                    chunks.close()
        return self._chunks or None

    def _connections_for(self, chunks: McapChunks) -> dict[int, Any] | None:
        """The rosbags connection of each MCAP channel (same id and topic in an .mcap file; in a bag folder,
        whose connections are numbered from metadata.yaml, the one connection of that topic and type)."""
        by_id = {c.id: c for c in self._reader.connections}
        refs: dict[int, Any] = {}
        for cid, ch in chunks.channels.items():
            conn = by_id.get(cid) if self._fmt == "mcap" else None
            if conn is None or conn.topic != ch.topic:
                schema = chunks.schemas.get(ch.schema_id)
                typ = normalize_msgtype(schema.name) if schema is not None else None
                cands = [c for c in self._by_topic.get(ch.topic, []) if normalize_msgtype(c.msgtype) == typ]
                if len(cands) != 1:
                    return None
                conn = cands[0]
            refs[cid] = conn
        return refs

    def _chunk_ref(self, channel_id: int) -> Any:
        return self._refs[channel_id]

    def messages(
        self,
        topics: Iterable[str],
        start_ns: int | None = None,
        stop_ns: int | None = None,
        *,
        blame: tuple[Iterable[str], Iterable[str]] | None = None,
    ) -> Iterator[RawMessage]:
        topics = list(topics)
        named, others = blame or (topics, ())
        conns = [c for t in topics for c in self._by_topic.get(t, [])]
        if not conns:
            return
        n = 0
        it = self._reader.messages(connections=conns, start=start_ns, stop=stop_ns)
        while True:
            try:
                conn, t, raw = next(it)
            except StopIteration:
                return
            except rosbags_errors().read as e:
                raise _corrupt(self.path, named, n, e, others) from e
            n += 1
            yield RawMessage(conn.topic, int(t), raw, conn)

    def decode(self, msg: RawMessage) -> Any:
        typ = msg.ref.msgtype
        if typ not in self._reader.typestore.types:  # e.g. a ROS2 MCAP schema named "tf2_msgs/TFMessage"
            typ = normalize_msgtype(typ)
        try:
            # AnyReader.deserialize is annotated bytes-only, but it hands the data to the typestore's
            # deserialize_cdr/deserialize_ros1, which take bytes | memoryview (read_located gives a memoryview).
            return self._reader.deserialize(msg.data, typ)  # type: ignore[arg-type]
        except rosbags_errors().decode as e:
            raise SourceError(
                f"{self.path}: a {msg.ref.msgtype} message on {msg.topic} at log time {msg.log_ns} ns could not "
                f"be decoded ({reason(e)}); the message is corrupt or its type definition does not match"
            ) from e

    def close(self) -> None:
        if self._chunks:
            self._chunks.close()
        try:
            self._reader.close()
        except rosbags_errors().close:  # already closed, or a file that fails to close: nothing to keep
            pass


class SalvagedBagBackend(RosbagsBackend):
    """A ROS1 bag without a usable index, read by rosbags from a copy whose index was rebuilt from its
    complete chunks (:mod:`.bag1_index`); errors and notes name the original."""

    def __init__(self, path: Path, damage: str, rebuilt: RebuiltIndex):
        super().__init__(rebuilt.path, "rosbag1")
        self.path, self.files = path, [path]
        self._damage, self._rebuilt = damage, rebuilt
        self.notes["damage"] = damage
        self.notes["salvaged"] = rebuilt.note()

    def reopen(self) -> SalvagedBagBackend:
        return SalvagedBagBackend(self.path, self._damage, self._rebuilt)


_REBUILT: dict[tuple[str, int, int], RebuiltIndex] = {}


def rebuilt_bag(path: Path) -> RebuiltIndex:
    """The ROS1 bag at ``path`` with its index rebuilt, in a temporary folder (under ``TMPDIR``) removed when
    the process exits; rebuilt once per file and process (inspect, ingest's passes and workers share it)."""
    st = path.stat()
    key = (str(path.resolve()), st.st_size, st.st_mtime_ns)
    if key not in _REBUILT:
        folder = Path(tempfile.mkdtemp(prefix="topotraj-reindex-"))
        atexit.register(shutil.rmtree, folder, True)
        _REBUILT[key] = rebuild_index(path, folder / "reindexed.bag")
    return _REBUILT[key]


class McapBackend(Backend):
    """The ``mcap`` reader with ROS1 and ROS2 decoders; streams through files without a usable index.

    A file whose summary section or footer is damaged but whose data section is complete is read by
    streaming and noted (``notes["damage"]``); one whose data section is cut off or corrupt is refused
    (:class:`SourceError`) unless ``salvage``, which keeps its complete messages (``notes["salvaged"]``).
    See :mod:`.damage`.
    """

    def __init__(self, path: Path, *, salvage: bool = False, catalog: McapCatalog | None = None):
        from mcap.reader import SeekingReader

        super().__init__(path=path, files=[path])
        self.salvage = salvage
        self._f = path.open("rb")
        try:
            self._reader = SeekingReader(self._f)
            header = self._reader.get_header()
        except MCAP_ERRORS as e:
            self._f.close()
            raise SourceError(f"{path}: the MCAP header cannot be read ({reason(e)}); the file is corrupt") from e
        self.profile = header.profile
        self.encoding = "ros1" if header.profile == "ros1" else "cdr"
        self.kind = f"mcap-{header.profile or 'unknown'}"
        self._decoders: dict[int, Any] = {}
        self.catalog: McapCatalog | None = None
        try:
            self._summary = self._reader.get_summary()
            self._summary_error = None
        except MCAP_ERRORS as e:  # a cut-off, zeroed or overwritten summary section or footer
            self._summary = None
            self._summary_error = type(e).__name__
        gaps = summary_gaps(self._summary)
        if self._summary_error is not None:
            gaps = ["no readable summary section"]
        summary = self._summary if all(g == NO_STATISTICS for g in gaps) else None  # lists every channel
        self._chunks: McapChunks | None = None
        if summary is not None and summary.statistics is not None:
            counts = summary.statistics.channel_message_counts
            stats = summary.statistics
            if stats.message_count:
                self.start_ns, self.end_ns = int(stats.message_start_time), int(stats.message_end_time)
            for ch in summary.channels.values():
                sc = summary.schemas.get(ch.schema_id)
                self._add_topic(ch.topic, sc.name if sc else "", counts.get(ch.id, 0))
        else:
            try:
                self.catalog = catalog or self._scan(gaps)
            except SourceError:
                self._f.close()
                raise
            for topic, (msgtype, count) in self.catalog.topics.items():
                self._add_topic(topic, msgtype, count)
            self.start_ns, self.end_ns = self.catalog.start_ns, self.catalog.end_ns
            self.notes.update(self.catalog.notes)
            if summary is not None:
                unlisted = sorted(set(self.catalog.topics) - {ch.topic for ch in summary.channels.values()})
                if unlisted:  # the scan found channels that the summary does not list after all
                    summary = None
                    self.notes["index"] = f"the summary section does not list {', '.join(unlisted)}; read by streaming"
                else:
                    self._add_unread_channels(summary)
        self._indexed_summary = summary if summary is not None and summary.chunk_indexes else None
        self.indexed = self._indexed_summary is not None
        self.cheap_seek = self.indexed  # without an index, every read streams from the start of the file

    def _add_unread_channels(self, summary: Any) -> None:
        """The summary's channels that a scan found no message of, with 0 messages."""
        for ch in summary.channels.values():
            if ch.topic not in self.topics:
                sc = summary.schemas.get(ch.schema_id)
                self._add_topic(ch.topic, sc.name if sc else "", 0)

    def _add_topic(self, topic: str, msgtype: str, count: int) -> None:
        old = self.topics.get(topic)
        total = count + (old.count if old else 0)
        self.topics[topic] = TopicInfo(topic, normalize_msgtype(msgtype), int(total))

    def _stream(self, end: list[DataSection] | None = None) -> Iterator[tuple[Any, Any, Any]]:
        """(schema, channel, message) of the data section in file order, up to its Data End record or to
        where a cut-off or corrupt data section stops being readable; ``end`` gets how it ended.

        Every complete message before the damage is yielded; chunk and data-section CRCs are checked.
        """
        from mcap.records import Channel, DataEnd, Footer, Message, Schema
        from mcap.stream_reader import StreamReader

        self._f.seek(0)
        records = StreamReader(self._f, validate_crcs=True).records
        size = self.path.stat().st_size
        schemas: dict[int, Any] = {}
        channels: dict[int, Any] = {}
        n = good = 0
        while True:
            try:
                record = next(records)
                if isinstance(record, Message) and record.channel_id not in channels:
                    raise McapError(f"a message of channel {record.channel_id}, which no channel record announces")
            except StopIteration:  # a footer without a Data End record before it: the data section ended there
                section = DataSection(True, n, good, size)
                break
            except MCAP_ERRORS as e:
                cut = self._f.tell() >= size  # the reader ran into the end of the file
                section = DataSection(False, n, good, size, cut, reason(e))
                break
            if isinstance(record, (DataEnd, Footer)):
                section = DataSection(True, n, self._f.tell(), size)
                break
            good = self._f.tell()  # the end of the last record read whole (of its chunk, for a chunk's records)
            if isinstance(record, Schema):
                schemas[record.id] = record
            elif isinstance(record, Channel):
                channels[record.id] = record
            elif isinstance(record, Message):
                n += 1
                channel = channels[record.channel_id]
                yield schemas.get(channel.schema_id) if channel.schema_id else None, channel, record
        if end is not None:
            end.append(section)

    def _scan(self, gaps: list[str]) -> McapCatalog:
        """One pass over a file without a usable summary (``gaps``: why): topics, types, counts, time span,
        and what is damaged (SourceError for an incomplete data section unless :attr:`salvage`)."""
        topics: dict[str, list] = {}
        t0 = t1 = None
        ended: list[DataSection] = []
        for schema, channel, message in self._stream(ended):
            entry = topics.setdefault(channel.topic, [schema.name if schema else "", 0])
            entry[1] += 1
            t0 = message.log_time if t0 is None else min(t0, message.log_time)
            t1 = message.log_time if t1 is None else max(t1, message.log_time)
        section = ended[0]
        notes = dict(self.notes)
        if not section.complete:
            if not self.salvage:
                raise SourceError(refusal(self.path, section))
            notes["damage"] = data_damage(section)
            notes["salvaged"] = salvage_note(section, {t: v[1] for t, v in topics.items()})
        elif self._summary_error is not None:
            notes["damage"] = summary_damage(section, read_footer(self.path), self._summary_error)
        if gaps == [NO_STATISTICS]:
            notes["index"] = "no statistics record: topics counted by a scan"
        elif self._summary_error is not None or not section.complete:
            notes["index"] = "no readable summary section; read by streaming"
        elif self._summary is None:
            notes["index"] = "no summary section (unindexed MCAP); read by streaming"
        else:
            notes["index"] = f"the summary section is incomplete ({'; '.join(gaps)}); read by streaming"
        return McapCatalog({k: (v[0], v[1]) for k, v in topics.items()}, t0, t1, notes)

    def reopen(self) -> McapBackend:
        return McapBackend(self.path, salvage=self.salvage, catalog=self.catalog)

    def _mcap_chunks(self) -> McapChunks | None:
        if self._chunks is None and self._indexed_summary is not None:
            self._chunks = McapChunks(self.path, self._indexed_summary)
        return self._chunks

    def _chunk_ref(self, channel_id: int) -> Any:
        summary = self._indexed_summary
        assert summary is not None  # only called once _mcap_chunks() is not None, i.e. with an indexed summary
        channel = summary.channels[channel_id]
        return (summary.schemas.get(channel.schema_id) if channel.schema_id else None, channel)

    def messages(
        self,
        topics: Iterable[str],
        start_ns: int | None = None,
        stop_ns: int | None = None,
        *,
        blame: tuple[Iterable[str], Iterable[str]] | None = None,
    ) -> Iterator[RawMessage]:
        topics = set(topics)
        named, others = blame or (topics, ())
        if not topics:
            return
        if self.indexed:
            it = self._reader.iter_messages(
                topics=sorted(topics), starting_at=start_ns, ending_before=stop_ns, log_time_order=True
            )
        else:
            it = (
                m
                for m in self._stream()
                if m[1].topic in topics
                and (start_ns is None or m[2].log_time >= start_ns)
                and (stop_ns is None or m[2].log_time < stop_ns)
            )
        n = 0
        while True:
            try:
                schema, channel, message = next(it)
            except StopIteration:
                return
            except MCAP_ERRORS as e:
                raise _corrupt(self.path, named, n, e, others) from e
            n += 1
            yield RawMessage(channel.topic, int(message.log_time), message.data, (schema, channel))

    def raw_encoding(self, msg: RawMessage) -> str:
        return "ros1" if msg.ref[1].message_encoding == "ros1" else "cdr"

    def decode(self, msg: RawMessage) -> Any:
        schema, channel = msg.ref
        key = channel.id
        dec = self._decoders.get(key)
        if dec is None:
            factory: DecoderFactory
            if channel.message_encoding == "ros1":
                from mcap_ros1.decoder import DecoderFactory as Ros1DecoderFactory

                factory = Ros1DecoderFactory()
            else:
                from mcap_ros2.decoder import DecoderFactory as Ros2DecoderFactory

                factory = Ros2DecoderFactory()
            dec = factory.decoder_for(channel.message_encoding, schema)
            if dec is None:
                raise SourceError(
                    f"{self.path}: topic {channel.topic} has message encoding {channel.message_encoding!r} "
                    f"and schema {getattr(schema, 'encoding', None)!r}, which no ROS decoder reads"
                )
            self._decoders[key] = dec
        try:
            return dec(bytes(msg.data))
        except Exception as e:
            # Deliberately broad: mcap-ros1 (genpy-generated code) and mcap-ros2 (its dynamic CDR reader)
            # decode garbage with whatever that code hits (struct.error, IndexError, UnicodeDecodeError,
            # ValueError, RuntimeError, NotImplementedError, genpy.DeserializationError…), no common type.
            raise SourceError(
                f"{self.path}: a {schema.name if schema else 'schemaless'} message on {msg.topic} at log time "
                f"{msg.log_ns} ns could not be decoded ({reason(e)}); the message is corrupt"
            ) from e

    def close(self) -> None:
        if self._chunks is not None:
            self._chunks.close()
        self._f.close()


@dataclass
class McapCatalog:
    """What a streaming scan of an MCAP without summary found (kept so later opens need not rescan)."""

    topics: dict[str, tuple[str, int]]
    start_ns: int | None
    end_ns: int | None
    notes: dict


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
        with path.open("rb") as f:
            from mcap.reader import SeekingReader

            reader = SeekingReader(f)
            try:
                profile = reader.get_header().profile
            except MCAP_ERRORS as e:
                raise SourceError(f"{path}: the MCAP header cannot be read ({reason(e)}); the file is corrupt") from e
            try:
                summary = reader.get_summary()
            except MCAP_ERRORS:
                summary = None
        # rosbags trusts the summary and reads unindexed files only in log-time order: give it only
        # indexed files whose summary is complete; the mcap reader scans the others.
        if profile == "ros2" and summary is not None and summary.chunk_indexes and not summary_gaps(summary):
            try:
                return RosbagsBackend(path, fmt)
            except rosbags_errors().read:  # an unreadable index, an odd schema: stream it
                pass
        return McapBackend(path, salvage=salvage)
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
