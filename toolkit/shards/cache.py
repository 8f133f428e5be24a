"""A local, size-bounded read-through cache for remote shard stores (``--cache-dir``), and the
whole-object reads every remote store is opened with.

Reads of a remote store's objects (shard files, ``zarr.json``) go to the cache first; a miss fetches
the whole object once (a BEV shard file is 64 keyframes, ~3 MB, which a :class:`BlockShuffleSampler`
reads whole anyway), keeps it under ``<cache_dir>/<bucket>/<key>`` and serves the byte range asked for,
so a second epoch downloads nothing. Complete stores never change, except by ``ingest --overwrite``:
each opening compares the store's root ``zarr.json`` with the cached one and drops the store's
cached objects when it changed. When the cache holds more than its bound, the objects least
recently used are removed (their access time, kept by touching each file on a hit).

Without a cache folder the same store keeps the objects it fetched in memory (at most
:data:`MEMORY_BYTES`, least recently used out): zarr reads a sharded array one inner chunk at a time, a
ranged GET each, and fetching the shard file whole instead turns ~64 requests into one.
"""

from __future__ import annotations

import os
import shutil
import threading
from collections import OrderedDict
from pathlib import Path
from typing import Any

from zarr.abc.store import ByteRequest, OffsetByteRequest, RangeByteRequest, SuffixByteRequest
from zarr.core.buffer import Buffer, BufferPrototype
from zarr.storage import WrapperStore

from .remote import DEFAULT_CACHE_BYTES  # defined zarr-free there, for the CLI flags

MEMORY_BYTES = 128 * 1024**2
"""Objects a remote store keeps in memory per process (a BEV shard file is ~3 MB)."""

STATS = {"hits": 0, "misses": 0, "evicted": 0}
"""Counts of this process (for tests and the benchmark): cache hits, misses (object downloads), evictions."""

_lock = threading.Lock()


def _slice(data: bytes, byte_range: ByteRequest | None) -> bytes:
    if byte_range is None:
        return data
    if isinstance(byte_range, RangeByteRequest):
        return data[byte_range.start : byte_range.end]
    if isinstance(byte_range, OffsetByteRequest):
        return data[byte_range.offset :]
    if isinstance(byte_range, SuffixByteRequest):
        return data[-byte_range.suffix :] if byte_range.suffix else b""
    raise TypeError(f"unknown byte range {byte_range!r}")


def _tree_bytes(root: Path) -> list[tuple[float, int, Path]]:
    """(access time, size, path) of every cached object under ``root``."""
    out = []
    for dirpath, _, files in os.walk(root):
        for f in files:
            p = Path(dirpath) / f
            try:
                st = p.stat()
            except FileNotFoundError:
                continue
            out.append((max(st.st_atime, st.st_mtime), st.st_size, p))
    return out


def evict(root: Path, bound: int) -> int:
    """Remove least recently used objects under ``root`` until it holds at most 90 % of ``bound``
    bytes (when it holds more than ``bound``); returns the objects removed."""
    files = _tree_bytes(root)
    total = sum(s for _, s, _ in files)
    if total <= bound:
        return 0
    removed = 0
    for _, size, p in sorted(files):
        if total <= 0.9 * bound:
            break
        p.unlink(missing_ok=True)
        total -= size
        removed += 1
    return removed


class CachedStore(WrapperStore):
    """A read-only zarr store that serves ``store``'s objects from ``cache_dir`` (see the module)."""

    def __init__(self, store: Any, path: Any, cache_dir: str | None, cache_bytes: int = 0):
        super().__init__(store)
        self._mem: OrderedDict[str, bytes] = OrderedDict()
        self._mem_bytes = 0
        self._root = Path(cache_dir) if cache_dir else None
        self._dir = self._root / path.bucket / path.key if self._root else None
        self._bound = int(cache_bytes or DEFAULT_CACHE_BYTES)
        self._added = 0
        if self._dir is not None:
            self._check_fresh(path)

    def _check_fresh(self, path: Any) -> None:
        """Drop this store's cached objects when its root ``zarr.json`` is not the cached one."""
        from . import remote

        assert self._dir is not None
        cached = self._dir / "zarr.json"
        if not cached.is_file():
            return
        if remote.read_bytes(path, "zarr.json") != cached.read_bytes():
            shutil.rmtree(self._dir, ignore_errors=True)

    def _remember(self, key: str, data: bytes) -> None:
        """Keep ``data`` in memory, least recently used out past :data:`MEMORY_BYTES`."""
        with _lock:
            if key in self._mem:
                self._mem.move_to_end(key)
                return
            self._mem[key] = data
            self._mem_bytes += len(data)
            while self._mem_bytes > MEMORY_BYTES and len(self._mem) > 1:
                _, old = self._mem.popitem(last=False)
                self._mem_bytes -= len(old)

    def _keep(self, key: str, data: bytes) -> None:
        assert self._dir is not None and self._root is not None
        f = self._dir / key
        f.parent.mkdir(parents=True, exist_ok=True)
        tmp = f.with_name(f"{f.name}.tmp-{os.getpid()}-{threading.get_ident()}")
        tmp.write_bytes(data)
        os.replace(tmp, f)
        with _lock:
            self._added += len(data)
            if self._added > self._bound // 10:  # rescan now and then, not on every object
                self._added = 0
                STATS["evicted"] += evict(self._root, self._bound)

    async def get(self, key: str, prototype: BufferPrototype, byte_range: ByteRequest | None = None) -> Buffer | None:
        data = self._mem.get(key)
        if data is None and self._dir is not None:
            f = self._dir / key
            try:
                data = f.read_bytes()
                os.utime(f)  # least-recently-used order for eviction
                STATS["hits"] += 1
            except FileNotFoundError:
                pass
        if data is None:
            whole = await self._store.get(key, prototype)
            if whole is None:
                return None
            data = whole.to_bytes()
            STATS["misses"] += 1
            if self._dir is not None:
                self._keep(key, data)
        self._remember(key, data)
        return prototype.buffer.from_bytes(_slice(data, byte_range))

    async def get_partial_values(self, prototype: BufferPrototype, key_ranges: Any) -> list[Buffer | None]:
        return [await self.get(k, prototype, r) for k, r in key_ranges]
