"""The MCAP backend: the ``mcap`` reader with the mcap-ros1-support / mcap-ros2-support decoders, for
ROS1-profile MCAP (which rosbags' AnyReader does not read) and for MCAP files AnyReader refuses (no
summary section, or an incomplete or damaged one): those are read by streaming through the data section
(:mod:`.damage` says what a damaged file loses and when it is refused).

:func:`read_head` reads what the file's start and end say (profile, summary) once; :mod:`.open` decides
from it which backend reads the file and hands it on, so no backend reads them again.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from mcap.exceptions import McapError

from ...errors import SourceError, reason
from .base import Backend, RawMessage, TopicInfo, normalize_msgtype
from .damage import DataSection, data_damage, read_footer, refusal, salvage_note, summary_damage
from .inflate import inflate
from .lib_errors import MCAP_ERRORS
from .mcap_chunks import McapChunks

if TYPE_CHECKING:
    from mcap.decoder import DecoderFactory


@dataclass(frozen=True)
class McapHead:
    """What an MCAP file's header and summary section say, read once by :func:`read_head`.

    ``summary``: the ``mcap.summary.Summary``, None where the file has none or it cannot be read (then
    ``summary_error`` names what the reader raised: a cut-off, zeroed or overwritten summary or footer).
    """

    profile: str
    summary: Any
    summary_error: str | None = None


def read_head(path: Path) -> McapHead:
    """The header's profile and the summary section of the MCAP file at ``path``; SourceError where the
    header cannot be read."""
    from mcap.reader import SeekingReader

    with path.open("rb") as f:
        try:
            reader = SeekingReader(f)
            profile = reader.get_header().profile
        except MCAP_ERRORS as e:
            raise SourceError(f"{path}: the MCAP header cannot be read ({reason(e)}); the file is corrupt") from e
        try:
            return McapHead(profile, reader.get_summary())
        except MCAP_ERRORS as e:
            return McapHead(profile, None, type(e).__name__)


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


class McapBackend(Backend):
    """The ``mcap`` reader with ROS1 and ROS2 decoders; streams through files without a usable index.

    A file whose summary section or footer is damaged but whose data section is complete is read by
    streaming and noted (``notes["damage"]``); one whose data section is cut off or corrupt is refused
    (:class:`SourceError`) unless ``salvage``, which keeps its complete messages (``notes["salvaged"]``).
    See :mod:`.damage`.
    """

    def __init__(self, path: Path, head: McapHead, *, salvage: bool = False, catalog: McapCatalog | None = None):
        """``head``: what :func:`read_head` read of ``path``; ``catalog``: what an earlier scan of it found."""
        profile = head.profile
        super().__init__(path, f"mcap-{profile or 'unknown'}", "ros1" if profile == "ros1" else "cdr", [path])
        self.head, self.profile, self.salvage = head, profile, salvage
        self._summary, self._summary_error = head.summary, head.summary_error
        self._decoders: dict[int, Any] = {}
        self.catalog: McapCatalog | None = None
        self._chunks: McapChunks | None = None
        self._seeking: Any = None  # mcap's SeekingReader, made when an indexed file's messages are first read
        self._f = path.open("rb")
        try:
            summary = self._describe(catalog)
        except BaseException:  # a file that cannot be described keeps no file open
            self._f.close()
            raise
        self._indexed_summary = summary if summary is not None and summary.chunk_indexes else None
        self.indexed = self._indexed_summary is not None
        self.cheap_seek = self.indexed  # without an index, every read streams from the start of the file

    def _describe(self, catalog: McapCatalog | None) -> Any:
        """Topics, counts and time span from the summary where it lists every channel, else from ``catalog``
        or a scan (:meth:`_scan`); the summary that describes the file, or None."""
        gaps = summary_gaps(self._summary)
        if self._summary_error is not None:
            gaps = ["no readable summary section"]
        summary = self._summary if all(g == NO_STATISTICS for g in gaps) else None  # lists every channel
        if summary is not None and summary.statistics is not None:
            counts = summary.statistics.channel_message_counts
            stats = summary.statistics
            if stats.message_count:
                self.start_ns, self.end_ns = int(stats.message_start_time), int(stats.message_end_time)
            for ch in summary.channels.values():
                sc = summary.schemas.get(ch.schema_id)
                self._add_topic(ch.topic, sc.name if sc else "", counts.get(ch.id, 0))
        else:
            self.catalog = catalog or self._scan(gaps)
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
        return summary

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
        records = bounded_records(self.path, self._f, StreamReader(self._f, validate_crcs=True, emit_chunks=True).records)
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
        return McapBackend(self.path, self.head, salvage=self.salvage, catalog=self.catalog)

    def _mcap_chunks(self) -> McapChunks | None:
        if self._chunks is None and self._indexed_summary is not None:
            self._chunks = McapChunks(self.path, self._indexed_summary)
        return self._chunks

    def _chunk_ref(self, channel_id: int) -> Any:
        summary = self._indexed_summary
        assert summary is not None  # only called once _mcap_chunks() is not None, i.e. with an indexed summary
        channel = summary.channels[channel_id]
        return (summary.schemas.get(channel.schema_id) if channel.schema_id else None, channel)

    def _messages(self, topics: list[str], start_ns: int | None, stop_ns: int | None) -> Iterator[RawMessage]:
        if not topics:
            return
        if self.indexed:
            if self._seeking is None:
                from mcap.reader import SeekingReader

                self._f.seek(0)  # the reader checks the magic where the file stands
                self._seeking = SeekingReader(self._f)
            it = self._seeking.iter_messages(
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
        for schema, channel, message in it:
            yield RawMessage(channel.topic, int(message.log_time), message.data, (schema, channel))

    def _read_errors(self) -> tuple[type[BaseException], ...]:
        return MCAP_ERRORS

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


def bounded_records(path: Path, f: Any, records: Iterator[Any]) -> Iterator[Any]:
    """The records of an MCAP stream reader made with ``emit_chunks``, each chunk's own records in its place:
    as mcap's reader gives them without ``emit_chunks``, but decompressed within what the chunk declares
    (:func:`.inflate.inflate`), not trusting a zstd frame's own size. ``f``: the file, for where a chunk ends."""
    from dataclasses import replace

    from mcap.records import Chunk
    from mcap.stream_reader import breakup_chunk

    for record in records:
        if isinstance(record, Chunk):
            where = f"the chunk ending at byte {f.tell()}"
            data = inflate(path, where, record.data, record.uncompressed_size, record.compression)
            yield from breakup_chunk(replace(record, compression="", data=data), validate_crc=True)
        else:
            yield record


@dataclass
class McapCatalog:
    """What a streaming scan of an MCAP without summary found (kept so later opens need not rescan)."""

    topics: dict[str, tuple[str, int]]
    start_ns: int | None
    end_ns: int | None
    notes: dict
