"""Recordings on object storage (``topotraj ingest s3://bucket/drive.mcap``; gs://, az:// alike): an MCAP is
read in place through ranged GETs, anything else is staged to a local temporary copy first.

- :class:`RemoteFile`: a seekable, read-only file object over one object version. Every read is a ranged
  GET, conditional on the ETag seen when the recording was opened (``If-Match``), so a recording replaced
  while it is read fails in one line instead of mixing two files. Small reads (the header, the footer and
  summary, a chunk's message index, a zstd stream's 32 KiB steps through the first bytes of a chunk) fetch
  at least :data:`MIN_FETCH` bytes (more, up to :data:`MAX_AHEAD`, while a handle reads on sequentially), kept in
  one per-process LRU (:data:`CACHE_BYTES`) that every handle on
  the same object version shares — the summary is read by several readers of one recording and fetched once;
  a large read (a whole chunk, for a scan) fetches exactly the bytes it lacks. :data:`STATS` counts the
  requests and bytes of this process.
- :class:`RemoteRecordingFile`: what the MCAP readers (:mod:`.ros.open`, :mod:`.ros.mcap_backend`,
  :mod:`.ros.mcap_chunks`) take where they take a ``Path``: ``name``, ``suffix``, ``open``, ``stat``,
  ``exists``. Its ``__fspath__`` raises, so nothing can mistake it for a local file.
- :func:`open_remote_recording`: an MCAP (by its magic bytes) read in place; a ROS1 bag, a ``.db3``, a CSV
  or a prefix (a ROS 2 bag folder, a KITTI drive) downloaded to a temporary folder of this process first
  (deleted when it exits), with a note saying so: rosbags and the KITTI reader read local files only.

An MCAP with a summary section is never downloaded whole by ingest: the header, the summary, each chunk's
message index and chunk header, the first bytes of every chunk that holds a needed topic (as far as the last
needed message in it) and the whole chunks of the scans rasterised. One without a summary is streamed
through once, as locally.
"""

from __future__ import annotations

import atexit
import bisect
import os
import shutil
import tempfile
import threading
from collections import OrderedDict
from pathlib import Path
from types import SimpleNamespace
from typing import TYPE_CHECKING, Any, cast

from ..errors import SourceError
from ..shards import remote
from ..shards.remote import RemotePath

if TYPE_CHECKING:
    from . import Recording, SourceOptions

MIN_FETCH = 32 * 1024
"""Bytes fetched at least by a small read (the rest read ahead and kept): a zstd stream's read step, and what
follows a chunk's message index — the next chunk's header and first bytes, read next when it is needed too."""

MAX_AHEAD = 2 * 1024 * 1024
"""Read-ahead of a handle read sequentially: it doubles from :data:`MIN_FETCH` with each small read that starts
where the last one ended (a stream through an interleaved chunk), up to this, and falls back on a seek elsewhere."""

LARGE = 256 * 1024
"""A gap in the cache longer than this is fetched exactly and not kept (a whole chunk read for one scan)."""

CACHE_BYTES = 64 * 1024**2
"""Fetched bytes kept per process (in the segments they were fetched in), least recently used out."""

MCAP_MAGIC = b"\x89MCAP0\r\n"

STATS = {"requests": 0, "bytes": 0, "staged_bytes": 0}
"""This process's ranged GETs, bytes they fetched, and bytes downloaded to stage recordings (tests, benchmark)."""


class _Segments:
    """Byte ranges fetched from object versions, kept per process: ``(object id, start) → bytes``, sorted
    starts per object for lookup, least recently used out past :data:`CACHE_BYTES`."""

    def __init__(self) -> None:
        self.data: OrderedDict[tuple[tuple[str, str], int], bytes] = OrderedDict()
        self.starts: dict[tuple[str, str], list[int]] = {}
        self.size = 0
        self.lock = threading.Lock()

    def find(self, oid: tuple[str, str], pos: int) -> tuple[int, bytes | None, int]:
        """(start, bytes) of a kept segment holding byte ``pos``, else (pos, None, start of the next kept one
        or -1)."""
        with self.lock:
            starts = self.starts.get(oid, [])
            i = bisect.bisect_right(starts, pos)
            if i:
                s = starts[i - 1]
                data = self.data[(oid, s)]
                if pos < s + len(data):
                    self.data.move_to_end((oid, s))
                    return s, data, -1
            return pos, None, starts[i] if i < len(starts) else -1

    def keep(self, oid: tuple[str, str], start: int, data: bytes) -> None:
        with self.lock:
            if (oid, start) in self.data:
                return
            self.data[(oid, start)] = data
            bisect.insort(self.starts.setdefault(oid, []), start)
            self.size += len(data)
            while self.size > CACHE_BYTES and len(self.data) > 1:
                (old, s), gone = self.data.popitem(last=False)
                self.starts[old].remove(s)
                self.size -= len(gone)


_segments = _Segments()


class RemoteRecordingFile:
    """One object (a recording file) on object storage, as the MCAP readers use a ``Path``.

    ``size`` and ``e_tag`` come from one HEAD request on first use; :class:`SourceError` where the object
    does not exist, :class:`~topotraj.toolkit.errors.StorageError` where the storage cannot be used.
    """

    def __init__(self, location: RemotePath):
        self.location = location
        self._meta: dict[str, Any] | None = None

    # -- what Path gives ----------------------------------------------------------------------
    @property
    def name(self) -> str:
        return self.location.name

    @property
    def suffix(self) -> str:
        return Path(self.name).suffix

    @property
    def stem(self) -> str:
        return Path(self.name).stem

    def __str__(self) -> str:
        return self.location.url

    def __repr__(self) -> str:
        return f"RemoteRecordingFile({self.location.url!r})"

    def __fspath__(self) -> str:
        raise TypeError(f"{self.location.url} is on object storage, not a local file")

    def _head(self) -> dict[str, Any] | None:
        if self._meta is None:
            import obstore
            from obstore.exceptions import NotFoundError

            loc = self.location
            try:
                meta = remote._call(loc, obstore.head, remote.bucket_store(loc), loc.key)
            except (NotFoundError, FileNotFoundError):
                return None
            self._meta = {"size": int(meta["size"]), "e_tag": meta.get("e_tag")}
        return self._meta

    def exists(self) -> bool:
        return self._head() is not None

    def is_file(self) -> bool:
        return self.exists()

    def is_dir(self) -> bool:
        return False

    def resolve(self) -> RemoteRecordingFile:
        return self

    def _meta_or_fail(self) -> dict[str, Any]:
        meta = self._head()
        if meta is None:
            raise SourceError(f"{self} does not exist; check the URL (s3://BUCKET/KEY of an .mcap file)")
        return meta

    @property
    def size(self) -> int:
        return int(self._meta_or_fail()["size"])

    def stat(self) -> SimpleNamespace:
        return SimpleNamespace(st_size=self.size)

    def open(self, mode: str = "rb") -> RemoteFile:
        if mode != "rb":
            raise ValueError(f"{self} is opened for reading only ('rb'), not {mode!r}")
        meta = self._meta_or_fail()
        return RemoteFile(self.location, int(meta["size"]), meta.get("e_tag"))

    def provenance(self) -> dict[str, Any]:
        """The store's record of this file: URL, size and ETag (a SHA-256 would need the whole file)."""
        meta = self._meta_or_fail()
        return {"path": str(self), "bytes": int(meta["size"]), "etag": meta.get("e_tag")}


def as_path(p: Any) -> Any:
    """``p`` as the readers keep it: a :class:`RemoteRecordingFile` as it is, anything else as a ``Path``."""
    return p if isinstance(p, RemoteRecordingFile) else Path(p)


def file_record(p: Any) -> dict[str, Any]:
    """What a store records of one file a recording was read from: path, SHA-256 and size; for a file on
    object storage its URL, size and ETag."""
    if isinstance(p, RemoteRecordingFile):
        return p.provenance()
    from ..files import sha256_file

    return {"path": str(p), "sha256": sha256_file(p), "bytes": p.stat().st_size}


class RemoteFile:
    """A read-only, seekable binary file over the object at ``location`` (``size`` bytes, version
    ``e_tag``); reads are ranged GETs through the shared block cache (see the module)."""

    def __init__(self, location: RemotePath, size: int, e_tag: str | None):
        self.location, self.size, self.e_tag = location, int(size), e_tag
        self.pos = 0
        self.closed = False
        self._id = (location.url, str(e_tag))
        self._ahead = MIN_FETCH  # the next small miss's fetch size (see MAX_AHEAD)
        self._last_end = -1  # where the last read ended

    # -- file protocol ------------------------------------------------------------------------
    def readable(self) -> bool:
        return True

    def seekable(self) -> bool:
        return True

    def writable(self) -> bool:
        return False

    def tell(self) -> int:
        return self.pos

    def seek(self, offset: int, whence: int = os.SEEK_SET) -> int:
        base = {os.SEEK_SET: 0, os.SEEK_CUR: self.pos, os.SEEK_END: self.size}[whence]
        pos = base + int(offset)
        if pos < 0:
            raise ValueError(f"negative seek position {pos}")
        self.pos = pos
        return pos

    def read(self, n: int | None = -1) -> bytes:
        end = self.size if n is None or n < 0 else min(self.size, self.pos + int(n))
        if end <= self.pos:
            return b""
        if self.pos == self._last_end:
            self._ahead = min(MAX_AHEAD, self._ahead * 2)
        else:
            self._ahead = MIN_FETCH
        data = self._range(self.pos, end)
        self.pos = self._last_end = end
        return data

    def readinto(self, b: Any) -> int:
        data = self.read(len(b))
        b[: len(data)] = data
        return len(data)

    def close(self) -> None:
        self.closed = True

    def __enter__(self) -> RemoteFile:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- ranged reads -------------------------------------------------------------------------
    def _get(self, start: int, end: int) -> bytes:
        """Bytes [start, end) of the object version this file was opened on: one ranged GET."""
        import obstore
        from obstore.exceptions import NotFoundError, PreconditionError

        loc = self.location
        options: dict[str, Any] = {"range": (start, end)}
        if self.e_tag:
            options["if_match"] = self.e_tag
        try:
            got = remote._call(loc, lambda: obstore.get(remote.bucket_store(loc), loc.key, options=cast(Any, options)).bytes())
        except (PreconditionError, NotFoundError, FileNotFoundError):
            raise SourceError(f"{loc}: the recording was replaced or deleted while it was read; ingest it again") from None
        data = bytes(got)
        if len(data) != end - start:
            raise SourceError(f"{loc}: a read of bytes {start}–{end} returned {len(data)} bytes; the object changed")
        STATS["requests"] += 1
        STATS["bytes"] += len(data)
        return data

    def _range(self, start: int, end: int) -> bytes:
        """Bytes [start, end): kept segments as they are, each gap fetched in one request — at least the
        read-ahead (:data:`MIN_FETCH` up to :data:`MAX_AHEAD`) and kept when it is small, exactly and not kept when
        it is large."""
        out = bytearray()
        pos = start
        while pos < end:
            s, data, nxt = _segments.find(self._id, pos)
            if data is not None:
                stop = min(end, s + len(data))
                out += data[pos - s : stop - s]
                pos = stop
                continue
            limit = self.size if nxt < 0 else nxt
            gap_end = min(end, limit)
            if gap_end - pos > LARGE:
                out += self._get(pos, gap_end)
            else:
                got = self._get(pos, min(limit, max(gap_end, pos + self._ahead)))
                _segments.keep(self._id, pos, got)
                out += got[: gap_end - pos]
            pos = gap_end
        return bytes(out)


# ---- staging: recordings that are read from local files only ------------------------------------------

_staged: dict[tuple[str, str], Path] = {}
_staging_root: Path | None = None


def _root() -> Path:
    """This process's staging folder, removed when the process exits."""
    global _staging_root
    if _staging_root is None:
        _staging_root = Path(tempfile.mkdtemp(prefix="topotraj-staged-"))
        atexit.register(shutil.rmtree, _staging_root, True)
    return _staging_root


def _download(loc: RemotePath, key: str, dest: Path) -> int:
    """The object ``key`` of ``loc``'s bucket into ``dest`` (written under a temporary name, then renamed)."""
    import obstore

    dest.parent.mkdir(parents=True, exist_ok=True)
    tmp = dest.with_name(f".{dest.name}.partial")
    n = 0
    got = remote._call(loc, obstore.get, remote.bucket_store(loc), key)
    with open(tmp, "wb") as f:
        for piece in got.stream(min_chunk_size=8 * 1024**2):
            f.write(piece)
            n += len(piece)
    os.replace(tmp, dest)
    STATS["staged_bytes"] += n
    return n


def stage(loc: RemotePath, as_object: bool) -> tuple[Path, int]:
    """A local copy of the object (``as_object``) or of every object under the prefix ``loc``, kept for
    this process (a second open of the same recording reuses it); (path, bytes downloaded)."""
    version = RemoteRecordingFile(loc).provenance()["etag"] if as_object else "prefix"
    if (loc.url, str(version)) in _staged:
        return _staged[(loc.url, str(version))], 0
    dest = _root() / f"{len(_staged)}" / loc.name
    if as_object:
        n = _download(loc, loc.key, dest)
    else:
        keys = sorted(remote.list_keys(loc))
        if not keys:
            raise SourceError(f"{loc} does not exist (no object or prefix of that name); check the URL")
        n = sum(_download(loc, f"{loc.key}/{k}" if loc.key else k, dest / k) for k in keys)
    _staged[(loc.url, str(version))] = dest
    return dest, n


def open_remote_recording(loc: RemotePath, options: SourceOptions) -> Recording:
    """The recording at ``loc``: an MCAP read in place (ranged reads), anything else from a staged copy
    (noted in ``info.notes["staged"]``, its files recorded under their URLs)."""
    from . import open_recording
    from .ros.reader import RosRecording

    f = RemoteRecordingFile(loc)
    if f.exists():
        with f.open() as fh:
            magic = fh.read(len(MCAP_MAGIC))
        if magic == MCAP_MAGIC:
            return RosRecording(cast(Path, f), **options.to_dict())  # read like a Path (see RemoteRecordingFile)
    local, n = stage(loc, as_object=f.exists())
    rec = open_recording(local, options)
    what = "a ROS 2 bag folder or drive folder" if local.is_dir() else f"a {local.suffix or 'non-MCAP'} file"
    rec.info.notes["staged"] = (
        f"read from a local temporary copy ({n / 1e6:.1f} MB downloaded): {what} on object storage is not read in "
        "place (only MCAP files are, through ranged reads)"
    )
    for rec_file in rec.info.files:  # the store names the recording's files by their URLs, not the copy
        p = Path(str(rec_file.get("path", "")))
        if p.is_absolute() and (p == local or local in p.parents):
            rec_file["path"] = loc.url + ("/" + str(p.relative_to(local)) if p != local else "")
    return rec
