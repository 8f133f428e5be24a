"""Direct chunk access to an indexed MCAP file: each chunk is decompressed at most once per pass, and only
as far as the messages asked for reach.

The generic readers (rosbags' MCAP storage, ``mcap.reader.SeekingReader``) read whole chunks, one
topic set and one time window at a time. For ingest that meant several full passes over a file whose
chunks each hold one ~2.5 MB PointCloud2 plus the GNSS/IMU messages logged next to it. Here:

- :meth:`McapChunks.messages` makes one pass in file order over the chunks that hold any wanted
  channel (from the chunk index). With message indexes it knows each wanted message's offset in the
  uncompressed chunk and decompresses only up to the last byte it needs; for "head" channels (the
  LiDAR, whose header stamp is all the first pass needs) that is the first :data:`HEAD_BYTES` of the
  message, so the point data itself is not decompressed. Every head message comes with its
  :class:`Location`;
- :meth:`McapChunks.read` returns the full message at a :class:`Location`, decompressing its chunk
  in one call (the last chunk is kept, so messages sharing a chunk cost one decompression).

Integrity: every chunk that is decompressed in full is checked against its CRC (when the writer
stored one) and its size. A chunk read only in part cannot be CRC-checked; there every message
record is checked against the message index instead (opcode, length within the chunk, channel and
log time), and the decompressor fails on corrupt compressed data it reads. Messages outside chunks,
which no MCAP index covers, are not read (as by the indexed readers this replaces).
"""

from __future__ import annotations

import struct
import zlib
from collections.abc import Collection, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, BinaryIO, NamedTuple

from ..remote_file import as_path
from .inflate import ChunkTooLarge, check_declared, inflate, open_stream, read_at_most, too_much

OP_CHUNK = 0x06
OP_MESSAGE = 0x05
OP_MESSAGE_INDEX = 0x07

HEAD_BYTES = 256
"""Bytes of a head message read in the first pass: a std_msgs/Header with a frame_id of up to ~230 bytes."""

READ_STEP = 1 << 15
"""Compressed bytes read and fed to the decompressor at a time when a chunk is read in part."""

_MSG = struct.Struct("<BQHIQQ")  # opcode, record length, channel id, sequence, log time, publish time
_U64 = struct.Struct("<Q")
_CHUNK_HEAD = struct.Struct("<BQQQQI")  # opcode, record length, start, end, uncompressed size, uncompressed crc


class McapChunkError(Exception):
    """A chunk does not match its index, fails its CRC or cannot be decompressed."""


class Location(NamedTuple):
    """Where a message's bytes are: chunk number (in file order), offset and size of the data, channel id."""

    chunk: int
    start: int
    size: int
    channel: int


class ChunkMessage(NamedTuple):
    channel_id: int
    log_time: int
    data: bytes  # a copy; for a head message possibly only its first HEAD_BYTES bytes
    location: Location
    partial: bool  # True when ``data`` is a prefix of the message


@dataclass(frozen=True)
class _Chunk:
    start: int  # file offset of the chunk record (its opcode)
    length: int  # the chunk record's length including opcode and length prefix
    index_start: int  # file offset of the message index records after it
    index_length: int
    index_offsets: dict[int, int]  # channel id → file offset of its message index record
    compression: str
    compressed_size: int
    uncompressed_size: int
    message_start_time: int
    message_end_time: int

    @property
    def data_offset(self) -> int:
        return self.start + 37 + 4 + len(self.compression.encode()) + 8


class _Inflater:
    """One chunk's records, decompressed on demand from the file as far as they are asked for, never past
    the size the chunk declares (:mod:`.inflate`)."""

    def __init__(self, path: Path, f: BinaryIO, chunk: _Chunk, crc: int):
        self.path, self.chunk, self.crc = path, chunk, crc
        self.buf = bytearray()
        self.stream = open_stream(f, chunk.data_offset, chunk.compressed_size, chunk.compression)
        self.ended = self.checked = False
        self.step = READ_STEP

    def ensure(self, n: int) -> None:
        """Decompress until at least ``n`` bytes (or the whole chunk) are available."""
        c = self.chunk
        while len(self.buf) < n and not self.ended:
            want = min(max(n - len(self.buf), self.step), c.uncompressed_size + 1 - len(self.buf))
            self.step *= 2  # few reads whether a little or all of the chunk is needed
            piece = read_at_most(self.stream, want)
            self.buf += piece
            if len(self.buf) > c.uncompressed_size:
                raise ChunkTooLarge(too_much(self.path, f"the chunk at byte {c.start}", c.uncompressed_size))
            if len(piece) < want:
                self.ended = True
        if len(self.buf) < n:
            raise McapChunkError(f"a record reaches past the end of the chunk ({n} > {len(self.buf)} bytes)")
        if not self.ended and len(self.buf) == c.uncompressed_size:
            if read_at_most(self.stream, 1):
                raise ChunkTooLarge(too_much(self.path, f"the chunk at byte {c.start}", c.uncompressed_size))
            self.ended = True
        if self.ended and not self.checked:
            self._check_complete()

    def _check_complete(self) -> None:
        if len(self.buf) != self.chunk.uncompressed_size:
            raise McapChunkError(
                f"the chunk decompresses to {len(self.buf)} bytes, its header says {self.chunk.uncompressed_size}"
            )
        if self.crc and zlib.crc32(self.buf) != self.crc:
            raise McapChunkError("chunk CRC mismatch")
        self.checked = True


class McapChunks:
    """The chunks of one indexed MCAP file (from its summary), read directly.

    Args:
        path: the MCAP file.
        summary: its ``mcap.summary.Summary`` (with ``chunk_indexes``); read from the file when None.
    """

    def __init__(self, path: Path, summary: Any = None):
        self.path = as_path(path)  # a Path, or a RemoteRecordingFile (ranged GETs)
        self._f: BinaryIO | None = None
        if summary is None:
            from mcap.reader import SeekingReader

            with self.path.open("rb") as f:
                summary = SeekingReader(f).get_summary()
        if summary is None or not summary.chunk_indexes:
            raise McapChunkError("no chunk index")
        self.channels = dict(summary.channels)  # id → mcap Channel
        self.schemas = dict(summary.schemas)
        self.chunks = [
            _Chunk(
                start=ci.chunk_start_offset,
                length=ci.chunk_length,
                index_start=ci.chunk_start_offset + ci.chunk_length,
                index_length=ci.message_index_length,
                index_offsets=dict(ci.message_index_offsets),
                compression=ci.compression,
                compressed_size=ci.compressed_size,
                uncompressed_size=ci.uncompressed_size,
                message_start_time=ci.message_start_time,
                message_end_time=ci.message_end_time,
            )
            for ci in sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset)
        ]
        check_chunk_indexes(self.path, summary.chunk_indexes)
        self._cached: tuple[int, bytes] | None = None
        self.stats = {"chunks_read_in_part": 0, "chunks_read_whole": 0, "bytes_decompressed": 0}
        """How often a chunk was decompressed in part (:meth:`messages`) or whole (:meth:`read` and chunks
        without message indexes), and how many uncompressed bytes that gave."""

    # -- file ---------------------------------------------------------------------------------
    def _file(self) -> BinaryIO:
        if self._f is None:
            self._f = self.path.open("rb")
        return self._f

    def close(self) -> None:
        self._cached = None
        if self._f is not None:
            self._f.close()
            self._f = None

    def _crc(self, chunk: _Chunk) -> int:
        """The chunk record's stored CRC, after checking its header against the chunk index."""
        f = self._file()
        f.seek(chunk.start)
        head = f.read(_CHUNK_HEAD.size + 4)
        if len(head) < _CHUNK_HEAD.size + 4:
            raise McapChunkError("the file ends inside a chunk header")
        op, length, _, _, size, crc = _CHUNK_HEAD.unpack_from(head)
        if op != OP_CHUNK or length != chunk.length - 9 or size != chunk.uncompressed_size:
            raise McapChunkError(f"the record at byte {chunk.start} is not the chunk the index describes")
        return crc

    # -- first pass ---------------------------------------------------------------------------
    def _index_entries(self, chunk: _Chunk, wanted: Collection[int]) -> list[tuple[int, int, int]]:
        """(offset in the uncompressed chunk, channel id, log time) of the wanted messages, by offset."""
        ids = [c for c in wanted if c in chunk.index_offsets]
        if not ids:
            return []
        f = self._file()
        f.seek(chunk.index_start)
        block = f.read(chunk.index_length)
        out: list[tuple[int, int, int]] = []
        for cid in ids:
            at = chunk.index_offsets[cid] - chunk.index_start
            if at < 0 or at + 15 > len(block) or block[at] != OP_MESSAGE_INDEX:
                raise McapChunkError(f"the message index of channel {cid} is not where the chunk index says")
            (length,) = _U64.unpack_from(block, at + 1)
            channel, n = struct.unpack_from("<HI", block, at + 9)
            if channel != cid or n % 16 or 6 + n > length or at + 15 + n > len(block):
                raise McapChunkError(f"the message index of channel {cid} is malformed")
            pairs = struct.unpack_from(f"<{n // 8}Q", block, at + 15)
            out.extend((pairs[k + 1], cid, pairs[k]) for k in range(0, len(pairs), 2))
        out.sort()
        return out

    def messages(self, channel_ids: Collection[int], head_ids: Collection[int] = ()) -> Iterator[ChunkMessage]:
        """Every message on ``channel_ids`` (full) and ``head_ids`` (the first HEAD_BYTES bytes), in file order.

        Raises :class:`McapChunkError` for a chunk that does not match the index or cannot be decompressed.
        """
        head = set(head_ids)
        wanted = set(channel_ids) | head
        for k, chunk in enumerate(self.chunks):
            if chunk.index_offsets:
                if not wanted.intersection(chunk.index_offsets):
                    continue
                entries = self._index_entries(chunk, wanted)
                if not entries:
                    continue
                self.stats["chunks_read_in_part"] += 1
                yield from self._messages_indexed(k, chunk, entries, head)
            else:  # a chunk index without message indexes: decompress it and walk its records
                buf = self._whole(k)
                for _off, cid, log, start, size in _walk(buf):
                    if cid in wanted:
                        part = cid in head and size > HEAD_BYTES
                        data = bytes(buf[start : start + (HEAD_BYTES if part else size)])
                        yield ChunkMessage(cid, log, data, Location(k, start, size, cid), part)

    def _messages_indexed(
        self, k: int, chunk: _Chunk, entries: list[tuple[int, int, int]], head: set[int]
    ) -> Iterator[ChunkMessage]:
        inf = _Inflater(self.path, self._file(), chunk, self._crc(chunk))
        try:
            for off, cid, log in entries:
                inf.ensure(off + _MSG.size)
                op, length, channel, _, log_time, _ = _MSG.unpack_from(inf.buf, off)
                if op != OP_MESSAGE or channel != cid or log_time != log or length < 22:
                    raise McapChunkError(
                        f"the message index points at byte {off} of the chunk at {chunk.start}, which is not a "
                        f"message of channel {cid} at {log}"
                    )
                start, size = off + _MSG.size, length - 22
                if off + 9 + length > chunk.uncompressed_size:
                    raise McapChunkError(f"a message record at byte {off} reaches past the end of its chunk")
                part = cid in head and size > HEAD_BYTES
                n = HEAD_BYTES if part else size
                inf.ensure(start + n)
                yield ChunkMessage(cid, log, bytes(inf.buf[start : start + n]), Location(k, start, size, cid), part)
        finally:
            self.stats["bytes_decompressed"] += len(inf.buf)

    # -- reading back -------------------------------------------------------------------------
    def _whole(self, k: int) -> bytes:
        """Chunk ``k`` decompressed, size- and CRC-checked; the last one is kept."""
        if self._cached is not None and self._cached[0] == k:
            return self._cached[1]
        chunk = self.chunks[k]
        crc = self._crc(chunk)
        f = self._file()
        f.seek(chunk.data_offset)
        data = f.read(chunk.compressed_size)
        if len(data) != chunk.compressed_size:
            raise McapChunkError("the file ends inside a chunk")
        where = f"the chunk at byte {chunk.start}"
        try:
            buf = inflate(self.path, where, data, chunk.uncompressed_size, chunk.compression)
        except ChunkTooLarge:
            raise
        except Exception as e:
            raise McapChunkError(f"{where} cannot be decompressed ({e})") from e
        if len(buf) != chunk.uncompressed_size:
            raise McapChunkError(
                f"the chunk at byte {chunk.start} decompresses to {len(buf)} bytes, its header says {chunk.uncompressed_size}"
            )
        if crc and zlib.crc32(buf) != crc:
            raise McapChunkError(f"the chunk at byte {chunk.start} fails its CRC check")
        self.stats["chunks_read_whole"] += 1
        self.stats["bytes_decompressed"] += len(buf)
        self._cached = (k, buf)
        return buf

    def read(self, loc: Location, log_time: int | None = None) -> memoryview:
        """The full data of the message at ``loc`` (a view into the kept chunk), after checking that the
        record there is that message (channel, size and, when given, log time)."""
        buf = self._whole(loc.chunk)
        off = loc.start - _MSG.size
        if off < 0 or loc.start + loc.size > len(buf):
            raise McapChunkError(f"a message at byte {loc.start} reaches past the end of its chunk")
        op, length, channel, _, log, _ = _MSG.unpack_from(buf, off)
        if op != OP_MESSAGE or channel != loc.channel or length != loc.size + 22 or (log_time is not None and log != log_time):
            raise McapChunkError(f"byte {off} of chunk {loc.chunk} is not the message indexed there")
        return memoryview(buf)[loc.start : loc.start + loc.size]


def check_chunk_indexes(path: Path, chunk_indexes: Any) -> None:
    """Refuse (:class:`~.inflate.ChunkTooLarge`) an MCAP file one of whose chunks declares an implausible
    uncompressed size (:func:`~.inflate.check_declared`), before any chunk is decompressed."""
    for k, ci in enumerate(sorted(chunk_indexes, key=lambda c: c.chunk_start_offset)):
        what = f"chunk {k} at byte {ci.chunk_start_offset}"
        check_declared(path, what, ci.uncompressed_size, ci.compressed_size, ci.compression)


def _walk(buf: bytes) -> Iterator[tuple[int, int, int, int, int]]:
    """(record offset, channel id, log time, data offset, data size) of each message record in a chunk."""
    pos, n = 0, len(buf)
    while pos < n:
        if pos + 9 > n:
            raise McapChunkError(f"a record header at byte {pos} is cut off by the end of the chunk")
        op = buf[pos]
        (length,) = _U64.unpack_from(buf, pos + 1)
        end = pos + 9 + length
        if end > n:
            raise McapChunkError(f"a record at byte {pos} reaches past the end of its chunk")
        if op == OP_MESSAGE:
            if length < 22:
                raise McapChunkError(f"a message record at byte {pos} is too short")
            _, _, cid, _, log, _ = _MSG.unpack_from(buf, pos)
            yield pos, cid, log, pos + _MSG.size, length - 22
        pos = end
