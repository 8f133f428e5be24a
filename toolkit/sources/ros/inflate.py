"""Bounded decompression of recording chunks: never more bytes than a chunk declares, and a declared size only
where it is plausible.

A chunk record states its uncompressed size. A zstd chunk of 49 KB can decompress to 1.5 GiB (a
decompression bomb, by accident or by design: 1.5 GiB of zeros compresses to about that), and zstandard's
one-shot ``decompress`` trusts the frame's own content size over the limit it is given. So every chunk
that topotraj's own code decompresses (:mod:`.mcap_chunks`, the streamed MCAP scan, a ROS1 bag's chunks
rebuilt for ``--salvage``) goes through here:

- :func:`check_declared`: a chunk may declare up to :data:`ALWAYS_PLAUSIBLE` bytes whatever its compressed
  size, and beyond that at most :data:`MAX_RATIO` times its compressed size. The real recordings in
  shared/data/realdata have chunks of up to 8 MiB compressed 1.6–4.0× (zstd MCAP) and 5.9–6.2× (bz2 bag);
  100× over more than 64 MiB only arises from constant bytes.
- :func:`inflate` (whole chunks) and :func:`open_stream` (chunks read in part): at most the declared size
  plus one byte is ever produced, so that more than declared is seen and refused, never held; a zstd
  frame is decompressed in one call only once its header's content size is found within the declared size.
- :func:`inflate_unsized` (data that declares no size outside itself: a ROS 2 bag's zstd-compressed message)
  and :func:`plausible_limit`: at most what :func:`check_declared` would accept for its compressed size.

:mod:`.rosbags_inflate` puts these where rosbags decompresses in its own code.

What is refused raises :class:`ChunkTooLarge`, a :class:`~topotraj.toolkit.errors.SourceError` (one line naming
the file, the chunk and what to do), which no fallback catches.
"""

from __future__ import annotations

import io
from typing import Any, BinaryIO

from ...errors import SourceError

ALWAYS_PLAUSIBLE = 64 << 20
"""Uncompressed bytes a chunk may declare whatever its compressed size (64 MiB: a few dense LiDAR scans)."""
MAX_RATIO = 100
"""Largest uncompressed : compressed ratio accepted for a chunk above :data:`ALWAYS_PLAUSIBLE`. Below lz4's
own limit (~255:1), so that an lz4 chunk of zeros is caught as well as a zstd one (~30000:1)."""

READ_STEP = 1 << 16
"""Compressed bytes a decompressing stream reads from the file at a time."""


class ChunkTooLarge(SourceError):
    """A chunk declares (or decompresses to) more than is plausible or than it declares."""


def _size(n: int) -> str:
    for unit, scale in (("GiB", 1 << 30), ("MiB", 1 << 20), ("KiB", 1 << 10)):
        if n >= scale:
            return f"{n / scale:.1f} {unit}"
    return f"{n} bytes"


def check_declared(path: object, what: str, declared: int, compressed: int, compression: str) -> None:
    """Refuse a chunk (``what``: "chunk 3 at byte 1234") whose declared uncompressed size is implausible:
    above :data:`ALWAYS_PLAUSIBLE` and more than :data:`MAX_RATIO` times its ``compressed`` size; an
    uncompressed chunk must declare exactly its size."""
    if compression in ("", "none"):
        if declared != compressed:
            raise ChunkTooLarge(
                f"{path}: {what} is stored uncompressed in {compressed} bytes but declares {declared}; the file is "
                "corrupt — re-export the recording"
            )
        return
    if declared > ALWAYS_PLAUSIBLE and declared > MAX_RATIO * max(compressed, 1):
        raise ChunkTooLarge(
            f"{path}: {what} declares {_size(declared)} uncompressed from {_size(compressed)} of {compression} "
            f"(ratio {declared // max(compressed, 1)}:1, more than the {MAX_RATIO}:1 any sensor data reaches above "
            f"{_size(ALWAYS_PLAUSIBLE)}); it is a decompression bomb or a corrupt chunk — not read; re-export the "
            "recording from its source"
        )


class _Window(io.RawIOBase):
    """Bytes [start, start + size) of an open file, as a read-only stream (the compressed data of a chunk)."""

    def __init__(self, f: BinaryIO, start: int, size: int):
        self.f, self.start, self.size, self.pos = f, start, size, 0

    def readable(self) -> bool:
        return True

    def readinto(self, b: Any) -> int:
        n = min(len(b), self.size - self.pos)
        if n <= 0:
            return 0
        self.f.seek(self.start + self.pos)
        data = self.f.read(n)
        if not data:
            raise EOFError("the file ends inside a chunk")
        b[: len(data)] = data
        self.pos += len(data)
        return len(data)


def open_stream(f: BinaryIO, start: int, size: int, compression: str) -> Any:
    """A stream with ``read(n)`` (at most ``n`` bytes) of the decompressed data of the ``size`` compressed
    bytes at ``start`` of ``f``. Unsupported compression raises ValueError."""
    raw = _Window(f, start, size)
    if compression in ("", "none"):
        return raw
    if compression == "zstd":
        import zstandard

        return zstandard.ZstdDecompressor().stream_reader(raw, read_size=READ_STEP, read_across_frames=True)
    if compression == "lz4":
        import lz4.frame

        return lz4.frame.LZ4FrameFile(raw, mode="rb")
    if compression == "bz2":
        import bz2

        return bz2.BZ2File(raw, mode="rb")
    raise ValueError(f"unsupported chunk compression {compression!r}")


def read_at_most(stream: Any, n: int) -> bytes:
    """Up to ``n`` bytes of ``stream``, fewer only where it ends (one read, uncopied, where the stream gives
    them at once: the most memory is then ``n`` bytes)."""
    first = stream.read(n)
    if len(first) >= n or not first:
        return bytes(first)
    out = bytearray(first)
    while len(out) < n:
        piece = stream.read(n - len(out))
        if not piece:
            break
        out += piece
    return bytes(out)


def inflate(path: object, what: str, data: bytes, declared: int, compression: str) -> bytes:
    """``data`` (a whole compressed chunk) decompressed, after :func:`check_declared`; refused where it
    decompresses to more than ``declared`` bytes (at most ``declared`` + 1 are ever produced).

    One call where the format allows a bound: a zstd frame whose header gives its content size is checked
    against ``declared`` and then decompressed at once (into exactly that size); lz4 and bz2 decompress with
    ``max_length``; anything else (a zstd frame without a content size) through :func:`open_stream`.
    """
    check_declared(path, what, declared, len(data), compression)
    if compression in ("", "none"):
        return data
    limit = declared + 1
    if compression == "zstd":
        import zstandard

        size = zstandard.frame_content_size(data)
        if size > declared:
            raise ChunkTooLarge(too_much(path, what, declared))
        out = zstandard.ZstdDecompressor().decompress(data) if size >= 0 else _streamed(data, limit, compression)
    elif compression == "lz4":
        import lz4.frame

        out = _bounded(lz4.frame.LZ4FrameDecompressor, data, limit)
    elif compression == "bz2":
        import bz2

        out = _bounded(bz2.BZ2Decompressor, data, limit)
    else:
        out = _streamed(data, limit, compression)
    if len(out) > declared:
        raise ChunkTooLarge(too_much(path, what, declared))
    return out


def plausible_limit(compressed: int) -> int:
    """The most bytes ``compressed`` bytes may decompress to (:data:`ALWAYS_PLAUSIBLE`, or :data:`MAX_RATIO`
    times ``compressed`` above it): what :func:`check_declared` accepts."""
    return max(ALWAYS_PLAUSIBLE, MAX_RATIO * compressed)


def inflate_unsized(path: object, what: str, data: bytes, compression: str) -> bytes:
    """``data`` decompressed where nothing outside it declares its size: refused (:class:`ChunkTooLarge`)
    where it decompresses to more than :func:`plausible_limit` (at most that plus one byte is produced);
    a zstd frame whose header declares more is refused before any is decompressed. Concatenated streams
    (frames) are read as one, as ``zstd.decompress`` and ``bz2.decompress`` do."""
    if compression in ("", "none"):
        return data
    limit = plausible_limit(len(data))
    if compression == "zstd":
        import zstandard

        try:  # a first frame that declares too much is refused before anything is decompressed
            check_declared(path, what, zstandard.frame_content_size(data), len(data), compression)
        except zstandard.ZstdError:  # not a zstd frame: the stream below says so
            pass
        out = _streamed(data, limit + 1, compression)  # every frame, as zstd.decompress reads them
    elif compression == "lz4":
        import lz4.frame

        out = _bounded(lz4.frame.LZ4FrameDecompressor, data, limit + 1)
    elif compression == "bz2":
        import bz2

        out = _bounded(bz2.BZ2Decompressor, data, limit + 1)
    else:
        out = _streamed(data, limit + 1, compression)
    if len(out) > limit:
        raise ChunkTooLarge(
            f"{path}: {what} decompresses to more than {_size(limit)} from {_size(len(data))} of {compression} "
            f"(more than the {MAX_RATIO}:1 any sensor data reaches above {_size(ALWAYS_PLAUSIBLE)}; stopped "
            "there); it is a decompression bomb or corrupt — not read; re-export the recording from its source"
        )
    return out


def _streamed(data: bytes, limit: int, compression: str) -> bytes:
    return read_at_most(open_stream(io.BytesIO(data), 0, len(data), compression), limit)


def _bounded(make: Any, data: bytes, limit: int) -> bytes:
    """At most ``limit`` bytes of ``data``, a sequence of streams each read by a fresh ``make()`` decompressor
    (bz2 and lz4 readers decode concatenated streams as one)."""
    parts: list[bytes] = []
    got = 0
    while data and got < limit:
        d = make()
        part = d.decompress(data, max_length=limit - got)
        parts.append(part)
        got += len(part)
        if not d.eof:  # the limit reached, or the data ends inside the stream
            break
        data = d.unused_data
    return parts[0] if len(parts) == 1 else b"".join(parts)


def too_much(path: object, what: str, declared: int) -> str:
    """The refusal of a chunk that decompresses to more than it declares."""
    return (
        f"{path}: {what} decompresses to more than the {_size(declared)} it declares (stopped there); it is a "
        "decompression bomb or a corrupt chunk — not read; re-export the recording from its source"
    )
