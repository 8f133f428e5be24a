"""A ROS1 bag's index rebuilt from its complete chunks, as ``rosbag reindex`` does, without ROS1 installed.

A ROS1 bag (format 2.0) is a 4096-byte bag header, then chunks — each a chunk record (its connection and
message records, compressed ``none``, ``bz2`` or ``lz4``) followed by one index-data record per connection —
then the index: every connection record and one chunk-info record per chunk. The bag header says where
the index starts (``index_pos``); ``rosbag record`` writes it last, so a recording that was never closed
(``index_pos = 0``, often a ``.bag.active`` file) or that was cut off has none, and readers (rosbags
among them) refuse it.

:func:`rebuild_index` walks the file from its first chunk, keeps every chunk that is complete and reads
cleanly, and writes their connections and messages, unchanged, to a new bag with the rosbags writer
(uncompressed, so reading it back costs no decompression). Reading stops at the first record that is cut
off or does not parse; what follows it is lost, and the result says how many bytes that is.
"""

from __future__ import annotations

import struct
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import BinaryIO, Iterable, Iterator

from .damage import ROSBAG1_MAGIC
from .inflate import check_declared, inflate

BAG_HEADER_BYTES = 4096
"""The bag header record and its padding, from the end of the magic line (what rosbag and rosbags write)."""
MAX_HEADER_BYTES = 1 << 20
"""Longer record headers than this are taken as damage (real ones are a few hundred bytes)."""
OP_MSG, OP_BAG, OP_INDEX, OP_CHUNK, OP_CHUNK_INFO, OP_CONNECTION = 0x02, 0x03, 0x04, 0x05, 0x06, 0x07


class RecordError(Exception):
    """A record that is cut off (``cut``) or does not parse."""

    def __init__(self, text: str, cut: bool = False):
        super().__init__(text)
        self.cut = cut


@dataclass(frozen=True)
class Connection:
    """A connection record: its id in the bag and its header fields (topic, type, md5sum, message_definition,
    callerid, latching)."""

    id: int
    fields: dict[str, bytes]

    def text(self, name: str) -> str | None:
        value = self.fields.get(name)
        return None if value is None else value.decode("utf-8", "replace")


@dataclass(frozen=True)
class Message:
    conn: int
    time_ns: int
    data: bytes


@dataclass
class RebuiltIndex:
    """What :func:`rebuild_index` kept of a ROS1 bag.

    Attributes:
        path: the new bag, complete with its index.
        chunks: complete chunks read.
        counts: messages kept per topic.
        good_bytes: bytes of the original read without error (the end of its last complete chunk, or of the
            index records after it).
        size: the original's size in bytes.
        cut: reading stopped because the file ends inside a record (else a record there did not parse).
        error: why reading stopped before the end of the file, "" where it reached the end.
        orphans: messages dropped because no connection record for them was read.
        index_pos: where the bag header puts the index (0: nowhere, the recording was not closed).
    """

    path: Path
    chunks: int = 0
    counts: Counter = field(default_factory=Counter)
    good_bytes: int = 0
    size: int = 0
    cut: bool = False
    error: str = ""
    orphans: int = 0
    index_pos: int = 0

    @property
    def messages(self) -> int:
        return sum(self.counts.values())

    def note(self) -> str:
        """One line on what was kept and what is lost (``notes["salvaged"]``)."""
        kept = ", ".join(f"{t} {n}" for t, n in sorted(self.counts.items())) or "no topic"
        lost = self.size - self.good_bytes
        if lost == 0:
            tail = "the whole file was read, so no message is lost"
        elif 0 < self.index_pos <= self.good_bytes:
            tail = f"only the index from byte {self.index_pos} on was unreadable ({self.error}), so no message is lost"
        else:
            tail = f"the {lost} bytes from byte {self.good_bytes} on are lost ({self.error})"
        orphans = f"; {self.orphans} messages without a connection record were dropped" if self.orphans else ""
        return (
            f"salvaged: rebuilt the index from the {self.chunks} complete chunks, keeping their {self.messages} "
            f"messages ({kept}); {tail}{orphans}"
        )


def parse_fields(header: bytes) -> dict[str, bytes]:
    """A record header (``uint32 len, "name=value"`` …) as {name: value}."""
    out: dict[str, bytes] = {}
    pos = 0
    while pos < len(header):
        if pos + 4 > len(header):
            raise RecordError("a header field is cut off")
        (n,) = struct.unpack_from("<I", header, pos)
        item = header[pos + 4 : pos + 4 + n]
        if len(item) != n or b"=" not in item:
            raise RecordError("a header field does not parse")
        name, _, value = item.partition(b"=")
        out[name.decode("ascii", "replace")] = value
        pos += 4 + n
    return out


def read_data_length(src: BinaryIO) -> int:
    """The uint32 data length that follows a record's header."""
    size = src.read(4)
    if len(size) < 4:
        raise RecordError("cut off in a record's data length", cut=True)
    return int(struct.unpack("<I", size)[0])


def read_header(src: BinaryIO) -> dict[str, bytes]:
    """The header fields of the record at ``src``'s position (``src`` is left at its data length)."""
    head = src.read(4)
    if len(head) < 4:
        raise RecordError("cut off in a record header's length", cut=True)
    (n,) = struct.unpack("<I", head)
    if n > MAX_HEADER_BYTES:
        raise RecordError(f"a record header claims {n} bytes")
    header = src.read(n)
    if len(header) < n:
        raise RecordError("cut off in a record header", cut=True)
    fields = parse_fields(header)
    if "op" not in fields or len(fields["op"]) != 1:
        raise RecordError("a record without an op code")
    return fields


def read_record(src: BinaryIO, data_limit: int) -> tuple[dict[str, bytes], bytes]:
    """(header fields, data) of the record at ``src``'s position; RecordError where it is cut off or malformed.
    ``data_limit``: the most data bytes the record may have (the rest of the file or chunk)."""
    fields = read_header(src)
    m = read_data_length(src)
    if m > data_limit:
        raise RecordError(f"a record claims {m} data bytes, more than are left", cut=True)
    data = src.read(m)
    if len(data) < m:
        raise RecordError("cut off in a record's data", cut=True)
    return fields, data


def uint32(fields: dict[str, bytes], name: str) -> int:
    value = fields.get(name, b"")
    if len(value) != 4:
        raise RecordError(f"a record without a 4-byte {name!r} field")
    return int(struct.unpack("<I", value)[0])


def decompress(kind: bytes, data: bytes, size: int, path: object = "", where: str = "a chunk") -> bytes:
    """A chunk's records from its data; RecordError where they do not decompress to ``size`` bytes,
    :class:`~.inflate.ChunkTooLarge` where ``size`` is implausible or the data decompresses to more (never
    more than ``size`` + 1 bytes are produced: :func:`~.inflate.inflate`)."""
    if kind not in (b"none", b"bz2", b"lz4"):
        raise RecordError(f"a chunk compressed as {kind.decode('ascii', 'replace')!r}")
    try:
        out = data if kind == b"none" else inflate(path, where, data, size, kind.decode())
    except (OSError, ValueError, RuntimeError, EOFError) as e:  # bz2, lz4: a damaged stream
        raise RecordError(f"a chunk that does not decompress ({type(e).__name__})") from e
    if len(out) != size:
        raise RecordError(f"a chunk of {len(out)} bytes where its header says {size}")
    return out


def chunk_sizes(path: Path, positions: Iterable[int]) -> dict[int, tuple[int, str]]:
    """Position → (declared uncompressed size, compression) of the ROS1 bag's chunks at ``positions`` (from
    its index), each checked by :func:`~.inflate.check_declared` (refused: :class:`~.inflate.ChunkTooLarge`)
    before rosbags decompresses any: one read of each chunk's header. A header that does not parse is left
    out (and to rosbags)."""
    found: dict[int, tuple[int, str]] = {}
    with path.open("rb") as f:
        for pos in sorted(positions):
            f.seek(pos)
            try:
                fields = read_header(f)
                if fields["op"][0] != OP_CHUNK:
                    continue
                stored, size = read_data_length(f), uint32(fields, "size")
            except RecordError:
                continue
            kind = fields.get("compression", b"").decode("ascii", "replace")
            check_declared(path, f"the chunk at byte {pos}", size, stored, kind)
            found[pos] = (size, kind)
    return found


def chunk_records(records: bytes) -> Iterator[Connection | Message]:
    """The connection and message records of one decompressed chunk."""
    import io

    src = io.BytesIO(records)
    while src.tell() < len(records):
        fields, data = read_record(src, len(records) - src.tell())
        op = fields["op"][0]
        if op == OP_CONNECTION:
            yield Connection(uint32(fields, "conn"), parse_fields(data))
        elif op == OP_MSG:
            t = fields.get("time", b"")
            if len(t) != 8:
                raise RecordError("a message record without an 8-byte time")
            sec, nsec = struct.unpack("<II", t)
            yield Message(uint32(fields, "conn"), sec * 1_000_000_000 + nsec, data)
        else:
            raise RecordError(f"a record of op {op:#04x} inside a chunk")


def read_chunks(path: Path, result: RebuiltIndex) -> Iterator[list[Connection | Message]]:
    """The records of each complete chunk of the bag at ``path``, in file order; stops at the first damage
    and records in ``result`` how far it got."""
    result.size = path.stat().st_size
    with path.open("rb") as f:
        if f.read(len(ROSBAG1_MAGIC)) != ROSBAG1_MAGIC:
            result.error = "not a ROS1 bag (format 2.0)"
            return
        try:
            fields, _ = read_record(f, result.size)
            if fields["op"][0] != OP_BAG:
                raise RecordError("the first record is not the bag header")
            index_pos = fields.get("index_pos", b"")
            result.index_pos = int(struct.unpack("<Q", index_pos)[0]) if len(index_pos) == 8 else 0
        except RecordError as e:
            result.cut, result.error = e.cut, f"the bag header: {e}"
            return
        result.good_bytes = f.tell()
        while result.good_bytes < result.size:
            try:
                fields, data = read_record(f, result.size - result.good_bytes)
                op = fields["op"][0]
                records = None
                if op == OP_CHUNK:
                    kind, size = fields.get("compression", b""), uint32(fields, "size")
                    where = f"the chunk at byte {result.good_bytes}"
                    records = list(chunk_records(decompress(kind, data, size, path, where)))
                elif op == OP_CONNECTION:  # the index's copy of a connection
                    records = [Connection(uint32(fields, "conn"), parse_fields(data))]
                elif op not in (OP_INDEX, OP_CHUNK_INFO):
                    raise RecordError(f"a record of op {op:#04x} between chunks")
            except RecordError as e:
                result.cut, result.error = e.cut, f"{'cut off' if e.cut else 'damaged'}: {e}"
                return
            result.good_bytes = f.tell()
            if records is not None:
                result.chunks += op == OP_CHUNK
                yield records


def connection_args(c: Connection | None) -> tuple | None:
    """(topic, ROS2-style type, message definition, md5sum, callerid, latching) for the rosbags writer, or None
    where the record lacks its topic, type or md5sum."""
    from rosbags.typesys.msg import normalize_msgtype

    if c is None or not all(c.fields.get(k) for k in ("topic", "type", "md5sum")):
        return None
    latching = c.text("latching")
    return (
        c.text("topic"),
        normalize_msgtype(c.text("type") or ""),
        c.text("message_definition") or "",
        c.text("md5sum"),
        c.text("callerid"),
        int(latching) if latching and latching.isdigit() else None,
    )


def rebuild_index(path: Path, out: Path) -> RebuiltIndex:
    """Write to ``out`` a bag with the connections and messages of every complete chunk of the ROS1 bag at
    ``path``, and its index; see the module docstring."""
    from rosbags.rosbag1 import Writer

    result = RebuiltIndex(out)
    conns: dict[int, Connection] = {}
    written: dict[int, object] = {}  # original connection id → the writer's connection
    by_args: dict[tuple, object] = {}  # identical connections (e.g. repeated in the index) share one
    pending: dict[int, int] = {}
    writer = Writer(out)
    with writer:
        for records in read_chunks(path, result):
            chunk_conns = {r.id: r for r in records if isinstance(r, Connection)}
            conns.update(chunk_conns)
            for r in records:
                if isinstance(r, Connection):
                    continue
                if r.conn not in written:
                    args = connection_args(conns.get(r.conn))
                    if args is None:  # no (usable) connection record for it was read
                        pending[r.conn] = pending.get(r.conn, 0) + 1
                        continue
                    if args not in by_args:
                        topic, msgtype, msgdef, md5sum, callerid, latching = args
                        by_args[args] = writer.add_connection(
                            topic, msgtype, msgdef=msgdef, md5sum=md5sum, callerid=callerid, latching=latching
                        )
                    written[r.conn] = by_args[args]
                conn = written[r.conn]
                writer.write(conn, r.time_ns, r.data)  # type: ignore[arg-type]
                result.counts[conn.topic] += 1  # type: ignore[attr-defined]
    result.orphans = sum(pending.values())
    return result
