"""The rosbags backend: ``rosbags.highlevel.AnyReader`` over a ROS1 ``.bag`` (any chunk compression), a ROS2
bag folder (sqlite3 or mcap storage), a ROS2 ``.db3`` or a ROS2-profile ``.mcap``; and a ROS1 bag without
a usable index, read from a copy whose index was rebuilt (:class:`SalvagedBagBackend`, ``--salvage``)."""

from __future__ import annotations

import atexit
import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any, Literal

from ...errors import SourceError, reason
from .bag1_index import RebuiltIndex, chunk_sizes, rebuild_index
from .base import Backend, RawMessage, TopicInfo, normalize_msgtype
from .counts import count_mismatch, storage_counts
from .lib_errors import SUMMARY_ERRORS, rosbags_errors
from .mcap_chunks import McapChunks
from .rosbags_inflate import Unplaced, bound_ros1_chunks, install


class RosbagsBackend(Backend):
    """``rosbags`` AnyReader over a ROS1 bag, a ROS2 bag folder, a ROS2 ``.db3`` or a ROS2-profile MCAP."""

    def __init__(self, path: Path, fmt: str, summary: Any = None):
        """``fmt``: "rosbag1", "rosbag2" (a folder), "db3" or "mcap" (:func:`.open.sniff_format`);
        ``summary``: an ``.mcap`` file's summary section where the caller has read it already."""
        from rosbags.typesys import Stores, get_typestore

        from .typedefs import SkippingAnyReader

        if fmt == "rosbag2":
            files = sorted(p for p in path.iterdir() if p.suffix in (".db3", ".mcap", ".zstd", ".yaml"))
            kind = "rosbag2-" + ("mcap" if any(p.suffix == ".mcap" for p in files) else "sqlite3")
        else:
            files = [path]
            kind = {"rosbag1": "rosbag1", "mcap": "mcap-ros2", "db3": "rosbag2-sqlite3"}.get(fmt, "rosbag2")
        super().__init__(path, kind, "ros1" if fmt == "rosbag1" else "cdr", files)
        self._fmt = fmt
        self._summary = summary
        # Bags written before ROS2 Iron carry no type definitions; Humble's are the common ones.
        # A topic whose definition rosbags cannot read (a ROS 2 service-event topic) is skipped, not the bag.
        self._reader = SkippingAnyReader([path], default_typestore=get_typestore(Stores.ROS2_HUMBLE))
        self._chunks: McapChunks | None | Literal[False] = False  # False: not looked at yet
        self._refs: dict[int, Any] = {}
        self.interleaved = self.kind != "rosbag2-sqlite3"
        install()  # rosbags' ROS 2 decompression bounded (a ROS 1 bag's chunks: in _describe)
        try:
            self._reader.open()
        except Unplaced as e:
            raise e.at(path) from None
        try:
            self._describe()
        except BaseException:  # a bag that opens but cannot be described keeps no file open
            self.close()
            raise

    def _describe(self) -> None:
        """Topics, counts and time span from the open reader (and, for ROS 2 bags, their storage)."""
        self._by_topic: dict[str, list[Any]] = {}
        if self._reader.skipped:
            self.notes["skipped_topics"] = skipped_topics(self._reader.skipped)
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
        elif self._fmt == "rosbag1":  # rosbags decompresses a chunk whole: bounded by what its header declares
            for r in self._reader.readers:
                infos = getattr(r, "chunk_infos", ())
                bound_ros1_chunks(self.path, r, chunk_sizes(self.path, [c.pos for c in infos]))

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
        return RosbagsBackend(self.path, self._fmt, self._summary)

    def _mcap_chunks(self) -> McapChunks | None:
        """Direct chunk access for a ROS2 ``.mcap`` file, or a ROS2 bag folder stored as one uncompressed-mode
        ``.mcap`` file (rosbags reads a folder's files one after the other, so one file keeps its order)."""
        if self._chunks is False:
            self._chunks = None
            path, summary = None, None
            if self._fmt == "mcap":
                path, summary = self.path, self._summary
            elif self.kind == "rosbag2-mcap":
                mcaps = [p for p in self.files if p.suffix == ".mcap"]
                reader = self._reader.readers[0]
                if len(mcaps) == 1 and getattr(reader, "compression_mode", "unknown") in (None, ""):
                    path = mcaps[0]
            try:
                chunks = McapChunks(path, summary) if path is not None else None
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

    def _messages(self, topics: list[str], start_ns: int | None, stop_ns: int | None) -> Iterator[RawMessage]:
        conns = [c for t in topics for c in self._by_topic.get(t, [])]
        if conns:
            try:
                for conn, t, raw in self._reader.messages(connections=conns, start=start_ns, stop=stop_ns):
                    yield RawMessage(conn.topic, int(t), raw, conn)
            except Unplaced as e:  # a zstd message or MCAP chunk that rosbags decompresses
                raise e.at(self.path) from None

    def _read_errors(self) -> tuple[type[BaseException], ...]:
        return rosbags_errors().read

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


def skipped_topics(skipped: dict[str, tuple[str, int, str]]) -> dict[str, dict[str, Any]]:
    """The notes on topics left out because their message definitions cannot be read: type, count, and a
    sentence naming the topic, its type and why (ingest reads none of them)."""
    return {
        topic: {
            "type": normalize_msgtype(typ),
            "count": count,
            "reason": f"{topic} ({typ}): an unsupported message definition, {why}; the topic is skipped",
        }
        for topic, (typ, count, why) in sorted(skipped.items())
    }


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
