"""Bounded decompression where rosbags decompresses in its own code, put in at the seams it reads through
(its reader is not rewritten): a chunk or message that decompresses to more than it declares, or to more
than is plausible, is refused in one line (:class:`~.inflate.ChunkTooLarge`) before memory or disk grows.

rosbags decompresses in four places, each one call on bytes it has read whole:

- a ROS1 bag's chunk (bz2, lz4), when a message of it is read: ``Chunk.decompressor`` of each chunk of an
  open ``rosbag1.Reader`` (``reader.chunks``). :func:`bound_ros1_chunks` replaces it, per reader, by
  :func:`~.inflate.inflate` with the size the chunk's header declares (:func:`~.bag1_index.chunk_sizes`), so
  that a chunk naming its byte offset is refused at its declared size plus one byte.
- a ROS 2 bag in ``compression_mode: message``: ``zstd.decompress`` of each message
  (``rosbags.rosbag2.reader.zstd``), and
- in ``compression_mode: file``: ``zstd.open`` of each storage file, streamed to a temporary file while the bag
  opens (``rosbags.rosbag2.reader.zstd`` as well);
- a chunk of an MCAP storage file that rosbags reads itself (``rosbags.rosbag2.storage_mcap.DECOMPRESSORS``,
  given the chunk's declared size).

The last three are module attributes of rosbags, so :func:`install` replaces them once per process (the same
functions, bounded; everything else of the zstd module is passed through). Those seams do not know which file
they read: a refusal there is an :class:`Unplaced` error, which :mod:`.bag_backend` names with the bag
(:meth:`Unplaced.at`); where rosbags hands over an open file, the file is named at once.
"""

from __future__ import annotations

import functools
import os
from typing import Any, BinaryIO

from .inflate import ChunkTooLarge, check_declared, inflate, inflate_unsized, open_stream, plausible_limit

NOWHERE = "a ROS 2 bag"
"""What an :class:`Unplaced` refusal names until :mod:`.bag_backend` names the bag."""


class Unplaced(ChunkTooLarge):
    """A refusal at a seam that does not know its file (its text names :data:`NOWHERE`)."""

    def __init__(self, detail: str):
        super().__init__(f"{NOWHERE}: {detail}")
        self.detail = detail

    def at(self, path: object) -> ChunkTooLarge:
        """The same refusal naming ``path``."""
        return ChunkTooLarge(f"{path}: {self.detail}")


def _unplaced(fn: Any, *args: Any) -> bytes:
    try:
        out: bytes = fn(NOWHERE, *args)
        return out
    except ChunkTooLarge as e:
        raise Unplaced(str(e).removeprefix(f"{NOWHERE}: ")) from None


# -- ROS1: per reader ---------------------------------------------------------------------------------
def _ros1_chunk(path: object, pos: int, declared: int, compression: str, data: bytes) -> bytes:
    return inflate(path, f"the chunk at byte {pos}", data, declared, compression)


def _ros1_unsized(path: object, pos: int, compression: str, data: bytes) -> bytes:
    return inflate_unsized(path, f"the chunk at byte {pos}", data, compression)


def bound_ros1_chunks(path: object, reader: Any, sizes: dict[int, tuple[int, str]]) -> None:
    """Give each compressed chunk of the open rosbags ROS1 ``reader`` a decompressor bounded by the size its
    header declares (``sizes``: chunk position → (declared size, compression), from
    :func:`~.bag1_index.chunk_sizes`), or by :func:`~.inflate.plausible_limit` where its header was not read."""
    from rosbags.rosbag1.reader import decompressors

    kinds = {fn: name for name, fn in decompressors.items()}
    for pos, chunk in list(reader.chunks.items()):
        declared, compression = sizes.get(pos, (-1, ""))
        if declared >= 0 and compression in ("", "none"):
            continue  # read from the file as it is: no more bytes than the file holds
        if declared >= 0:
            bounded = functools.partial(_ros1_chunk, path, pos, declared, compression)
        else:
            compression = kinds.get(chunk.decompressor, "none")
            if compression == "none":  # uncompressed (or already bounded): as it is
                continue
            bounded = functools.partial(_ros1_unsized, path, pos, compression)
        reader.chunks[pos] = chunk._replace(decompressor=bounded)


# -- ROS 2: once per process --------------------------------------------------------------------------
class _BoundedZstdFile:
    """What ``zstd.open(file, "rb")`` gives rosbags for a ``compression_mode: file`` storage file: its
    decompressed bytes, refused past :func:`~.inflate.plausible_limit` of the file's size (and at once where
    the first frame declares more)."""

    def __init__(self, file: BinaryIO):
        import zstandard

        self.name = getattr(file, "name", NOWHERE)
        start = file.tell()
        size = os.fstat(file.fileno()).st_size - start
        self.limit, self.got = plausible_limit(size), 0
        head = file.read(18)
        file.seek(start)
        try:
            declared = zstandard.frame_content_size(head)
        except zstandard.ZstdError:  # not zstd: the stream says so when read
            declared = -1
        check_declared(self.name, "the zstd-compressed storage file", declared, size, "zstd")
        self.stream = open_stream(file, start, size, "zstd")

    def read(self, n: int = -1) -> bytes:
        data: bytes = self.stream.read(n if n >= 0 else self.limit + 1 - self.got)
        self.got += len(data)
        if self.got > self.limit:
            raise ChunkTooLarge(
                f"{self.name}: the zstd-compressed storage file decompresses to more than {self.limit >> 20} MiB, "
                "more than any recording reaches from its size (stopped there); it is a decompression bomb or "
                "corrupt — not read; re-export the bag"
            )
        return data

    def close(self) -> None:
        self.stream.close()

    def __enter__(self) -> _BoundedZstdFile:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class _BoundedZstd:
    """rosbags' zstd module with ``decompress`` (one message) and ``open`` (reading a file) bounded."""

    def __init__(self, real: Any):
        self._real = real

    def __getattr__(self, name: str) -> Any:
        return getattr(self._real, name)

    def decompress(self, data: bytes) -> bytes:
        return _unplaced(inflate_unsized, "a zstd-compressed message", bytes(data), "zstd")

    def open(self, file: Any, mode: str = "rb", **kwargs: Any) -> Any:
        if mode in ("r", "rb") and not kwargs and hasattr(file, "fileno"):
            return _BoundedZstdFile(file)
        return self._real.open(file, mode, **kwargs)


def _mcap_chunk(compression: str, data: bytes, size: int) -> bytes:
    return _unplaced(inflate, "a chunk of its MCAP storage", data, size, compression)


@functools.cache
def install() -> None:
    """Bound rosbags' ROS 2 decompression (see the module's text); once per process."""
    import rosbags.rosbag2.reader as reader2
    import rosbags.rosbag2.storage_mcap as storage_mcap

    reader2.zstd = _BoundedZstd(reader2.zstd)  # type: ignore[assignment]
    for compression in ("zstd", "lz4"):
        storage_mcap.DECOMPRESSORS[compression] = functools.partial(_mcap_chunk, compression)
