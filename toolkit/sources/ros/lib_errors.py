"""What mcap, rosbags and the chunk decompressors raise on a corrupt, truncated or odd recording.

The backends (:mod:`.base`, :mod:`.bag_backend`, :mod:`.mcap_backend`, :mod:`.open`) catch exactly these
(and turn them into :class:`~topotraj.toolkit.errors.SourceError` or a fallback); anything else is a bug and
propagates. rosbags' types are imported on first use.
"""

from __future__ import annotations

import functools
import importlib
import struct
from dataclasses import dataclass

from mcap.exceptions import McapError

from .mcap_chunks import McapChunkError


def _zstd_errors() -> tuple[type[Exception], ...]:
    """ZstdError of each zstd binding present: ``zstandard`` (mcap, :mod:`.mcap_chunks`), ``backports.zstd``
    or ``compression.zstd`` (rosbags)."""
    found = []
    for module in ("zstandard", "backports.zstd", "compression.zstd"):
        try:
            found.append(importlib.import_module(module).ZstdError)
        except (ImportError, AttributeError):
            pass
    return tuple(found)


ZSTD_ERRORS = _zstd_errors()
LZ4_ERRORS: tuple[type[Exception], ...] = (RuntimeError,)
"""``lz4.frame`` reports a corrupt frame as RuntimeError ("LZ4F_decompress failed …")."""

MCAP_ERRORS: tuple[type[Exception], ...] = (
    McapError,
    struct.error,
    ValueError,
    KeyError,
    OSError,
    EOFError,
    *LZ4_ERRORS,
    *ZSTD_ERRORS,
)
"""What the ``mcap`` reader raises on a cut-short or garbled file: McapError and its subclasses (EndOfFile,
InvalidMagic, RecordLengthLimitExceeded…), struct.error (a record shorter than its fields), ValueError
(CRCValidationError, UnicodeDecodeError of a name), KeyError (a message of a channel or schema the summary
lacks), OSError (a seek before the start of a tiny file), EOFError (a cut-off compressed stream) and the chunk
decompressors' errors."""

CHUNK_ERRORS: tuple[type[Exception], ...] = (
    McapChunkError,
    struct.error,
    OSError,
    EOFError,
    ValueError,
    *LZ4_ERRORS,
    *ZSTD_ERRORS,
)
"""What :class:`McapChunks` raises reading chunks: McapChunkError (index mismatch, CRC, size), struct.error
(a malformed message index), OSError and EOFError (a short read), ValueError (an unknown compression) and the
decompressing streams' errors."""

SUMMARY_ERRORS: tuple[type[Exception], ...] = (McapChunkError, *MCAP_ERRORS)
"""What opening :class:`McapChunks` raises: McapChunkError ("no chunk index") and the summary's :data:`MCAP_ERRORS`."""


@dataclass(frozen=True)
class RosbagsErrors:
    """The rosbags error types, by what was being done when they were raised."""

    read: tuple[type[Exception], ...]  # opening or reading a corrupt bag or MCAP file
    decode: tuple[type[Exception], ...]  # deserialising one message
    close: tuple[type[Exception], ...]  # closing the reader


@functools.cache
def rosbags_errors() -> RosbagsErrors:
    """The rosbags error types (imported on first use, like rosbags itself, which is slow to import).

    AnyReader wraps the readers' ReaderError and TypesysError in AnyReaderError while opening, but lets
    everything else through unwrapped, and its ``messages`` raises the readers' errors as they are:
    ReaderError (rosbag1, rosbag2), OSError and ValueError (bz2: "Invalid data stream", "Compressed data
    ended …"; UnicodeDecodeError of a name), RuntimeError (lz4), ZstdError, struct.error and KeyError (garbled
    records and indexes), AssertionError (rosbag1 asserts that a record's time is its index entry's) and
    the sqlite3 driver's errors (a corrupt ``.db3``). ``deserialize`` raises AnyReaderError (wrapping
    SerdeError) and KeyError for a type the typestore lacks.
    """
    import sqlite3

    from rosbags.highlevel import AnyReaderError
    from rosbags.rosbag1 import ReaderError as Reader1Error
    from rosbags.rosbag2 import ReaderError as Reader2Error
    from rosbags.serde import SerdeError
    from rosbags.typesys import TypesysError

    sql: tuple[type[Exception], ...] = (sqlite3.Error,)
    try:
        import apsw  # the sqlite3 driver of recent rosbags

        sql += (apsw.Error,)
    except ImportError:  # pragma: no cover - rosbags without apsw reads .db3 with the standard sqlite3
        pass
    read: tuple[type[Exception], ...] = (
        AnyReaderError,
        Reader1Error,
        Reader2Error,
        TypesysError,
        SerdeError,
        OSError,
        ValueError,
        KeyError,
        struct.error,
        AssertionError,
        *LZ4_ERRORS,
        *ZSTD_ERRORS,
        *sql,
    )
    return RosbagsErrors(read=read, decode=(AnyReaderError, SerdeError, KeyError), close=(AnyReaderError, OSError, *sql))
