"""Writing and reading shard stores (zarr v3), atomically and checksummed.

A store is built under ``<name>.zarr.partial`` and renamed to ``<name>.zarr`` only once every array
and the completion marker are written, so an interrupted run never leaves a store that looks
finished. Unchanged arrays are hard-linked when a store is rewritten (``topotraj label``). Every chunk
carries a crc32c and every chunk is written, even an empty one, so corruption and lost files are
detected (:mod:`.verify`); reads that fail become one-line :class:`StoreError` messages.
"""

from __future__ import annotations

import asyncio
import os
import shutil
import time
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Iterable, Iterator

import numpy as np
import zarr
from zarr.codecs import BloscCodec, Crc32cCodec
from zarr.core.array_spec import ArrayConfig

from ..errors import StoreError, reason
from ..files import exclusive_lock
from . import remote
from .layout import PARTIAL_SUFFIX, SCHEMA_NAME, SCHEMA_VERSION, STORE_SUFFIX, ArraySpec, chunking
from .remote import RemotePath, is_remote
from .verify import INTEGRITY, layout_problems, missing_chunks

Location = Path | RemotePath
"""Where a store lives: a local folder, or a prefix on object storage (:mod:`.remote`)."""

LOCK_SUFFIX = ".lock"

WRITE_CONFIG = ArrayConfig(order="C", write_empty_chunks=True)
"""Array config of every write: empty chunks are stored too, so a missing chunk always means a lost file."""


def compressor(dtype: str) -> BloscCodec:
    """Blosc zstd, byte-shuffled for multi-byte types at level 3. uint8 rasters (the BEV, masks, heatmaps) are
    unshuffled — shuffling only hurts them (a real KITTI BEV: 49 KB/sample unshuffled vs 85 KB bit-shuffled, and
    faster to decode) — at level 1: it writes a real BEV shard in half the time of level 3 for the same size
    (bench/bench_bev_codec.py: 65.8 vs 65.6 kB per keyframe, docs/scaling.md). Each array's ``zarr.json`` records
    its codec, so stores written at either level read back identically."""
    if np.dtype(dtype).itemsize == 1:
        return BloscCodec(cname="zstd", clevel=1, shuffle="noshuffle")
    return BloscCodec(cname="zstd", clevel=3, shuffle="shuffle")


def compressors(dtype: str) -> tuple[BloscCodec, Crc32cCodec]:
    """The bytes-to-bytes chain of every chunk: :func:`compressor`, then a crc32c of the compressed
    bytes (shard indexes carry their own crc32c, zarr's default)."""
    return compressor(dtype), Crc32cCodec()


def store_path(out_dir: Path | str | RemotePath, name: str) -> Any:
    if isinstance(out_dir, RemotePath):
        return out_dir / f"{name}{STORE_SUFFIX}"
    return Path(out_dir) / f"{name}{STORE_SUFFIX}"


def partial_path(final: Any) -> Any:
    """Where the store ``final`` is built: ``<name>.zarr.partial`` beside it; a remote store is built in
    place (object storage has no rename; its completion marker alone makes it complete)."""
    if is_remote(final):
        return final
    return final.with_name(final.name[: -len(STORE_SUFFIX)] + PARTIAL_SUFFIX)


def open_group(path: Any, mode: str = "r") -> zarr.Group:
    """The zarr group of a local or remote store (``mode`` as zarr's: r, r+, w)."""
    if is_remote(path):  # only v3, never consolidated: no probing for v2 keys, one request less per open
        store = remote.zarr_store(path, read_only=mode == "r")
        return zarr.open_group(store=store, mode=mode, zarr_format=3, use_consolidated=False)  # type: ignore[arg-type]
    return zarr.open_group(str(path), mode=mode, **({"zarr_format": 3} if mode == "w" else {}))  # type: ignore[arg-type]


def has_metadata(path: Any) -> bool:
    """True when ``path`` holds a root ``zarr.json``."""
    if is_remote(path):
        return remote.exists(path, "zarr.json")
    return (Path(path) / "zarr.json").is_file()


def metadata_bytes(path: Any) -> bytes:
    """The bytes of a store's root ``zarr.json`` (what defines its content: sources, map, labels)."""
    if is_remote(path):
        data = remote.read_bytes(path, "zarr.json")
        if data is None:
            raise StoreError(f"{path} is not a topotraj shard store (no zarr.json); run topotraj ingest to make one")
        return data
    return (Path(path) / "zarr.json").read_bytes()


def is_complete(path: Any) -> bool:
    """True when ``path`` is a finished store (final name and completion marker)."""
    if not path.name.endswith(STORE_SUFFIX) or not has_metadata(path):
        return False
    try:
        return bool(open_group(path, mode="r").attrs.get("complete", False))
    except Exception:
        return False


def create_array(group: zarr.Group, spec: ArraySpec, n: int) -> zarr.Array:
    """An empty array for ``spec`` with ``n`` rows, chunked per the layout, written with :data:`WRITE_CONFIG`."""
    chunks, shards = chunking(spec, n)
    fill = np.nan if np.dtype(spec.dtype).kind == "f" else 0
    return group.create_array(
        spec.name,
        shape=(n, *spec.tail),
        dtype=spec.dtype,
        chunks=chunks,
        shards=shards,
        compressors=compressors(spec.dtype),
        fill_value=fill,
        dimension_names=None,
        config=WRITE_CONFIG,
    )


def array_for_write(group: zarr.Group, name: str) -> zarr.Array:
    """The existing array ``name`` of ``group`` reopened with :data:`WRITE_CONFIG` (a resumed write)."""
    arr = group[name]
    assert isinstance(arr, zarr.Array), name
    return arr.with_config(WRITE_CONFIG)


def write_arrays(group: zarr.Group, specs: dict[str, ArraySpec], arrays: dict[str, np.ndarray]) -> None:
    """Create and fill one array per entry of ``arrays`` (names must be in ``specs``)."""
    for name, data in arrays.items():
        spec = specs[name]
        arr = create_array(group, spec, len(data))
        if len(data):
            arr[...] = np.asarray(data, dtype=spec.dtype)


def begin_store(final: Any, overwrite: bool = False) -> zarr.Group:
    """Open a fresh partial store for ``final`` (a stale partial of an earlier run is discarded).

    Remote: the objects under ``final`` are deleted (its ``zarr.json`` first, so an overwritten store
    stops looking complete at once) and the store is written in place.
    """
    if is_remote(final):
        if not overwrite and is_complete(final):
            raise StoreError(f"{final} already exists and is complete; pass --overwrite to rebuild it")
        remote.delete_tree(final, first="zarr.json")
        return open_group(final, mode="w")
    final = Path(final)
    recover_store(final)
    if final.exists() and not overwrite and is_complete(final):
        raise StoreError(f"{final} already exists and is complete; pass --overwrite to rebuild it")
    part = partial_path(final)
    if part.exists():
        shutil.rmtree(part)
    final.parent.mkdir(parents=True, exist_ok=True)
    return zarr.open_group(str(part), mode="w", zarr_format=3)


def _trash_path(final: Path) -> Path:
    return final.with_name(f".{final.name}.old-{os.getpid()}-{time.time_ns()}")


def finish_store(group: zarr.Group, final: Any, attrs: dict) -> Any:
    """Write the attributes with the completion marker and move the partial store into place.

    A kill between the two renames leaves no ``final`` but a complete partial: :func:`recover_store`
    (run by every open) finishes the swap.
    """
    marker: dict[str, Any] = {
        "schema": {"name": SCHEMA_NAME, "version": SCHEMA_VERSION},
        "integrity": INTEGRITY,
        "complete": True,
    }
    group.attrs.update({**attrs, **marker})  # remote: this PUT of zarr.json is the completion marker
    if is_remote(final):
        return final
    part = partial_path(final)
    if final.exists():
        trash = _trash_path(final)
        os.replace(final, trash)
        os.replace(part, final)
        shutil.rmtree(trash, ignore_errors=True)
    else:
        os.replace(part, final)
    return final


def _partial_is_finished(part: Any) -> bool:
    """True when ``part`` got its completion marker (finish_store ran up to the renames)."""
    try:
        return bool(open_group(part, mode="r").attrs.get("complete", False))
    except Exception:
        return False


def discard_partial(final: Any) -> None:
    """Remove the partial store of ``final`` that a failed or interrupted write left, unless it is
    finished (then :func:`recover_store` completes the swap instead)."""
    if is_remote(final):
        if not _partial_is_finished(final):
            remote.delete_tree(final, first="zarr.json")
        return
    part = partial_path(Path(final))
    if part.exists() and not _partial_is_finished(part):
        shutil.rmtree(part, ignore_errors=True)


def recover_store(final: Any) -> str | None:
    """Finish a swap that a kill interrupted: when ``final`` is missing and its partial is complete,
    rename the partial into place and drop old versions left aside. Returns a note, or None (always
    for a remote store: it is written in place, there is no swap)."""
    if is_remote(final):
        return None
    final = Path(final)
    if not final.name.endswith(STORE_SUFFIX):
        return None
    part = partial_path(final)
    if final.exists() or not _partial_is_finished(part):
        return None
    os.replace(part, final)
    for old in final.parent.glob(f".{final.name}.old-*"):
        shutil.rmtree(old, ignore_errors=True)
    return f"{final}: finished a store swap interrupted by a kill ({part.name} renamed to {final.name})"


@contextmanager
def store_lock(final: Any) -> Iterator[Any]:
    """Hold an exclusive lock on the store ``final`` while it is written (``fcntl.flock`` of the file
    ``<name>.zarr.lock`` beside it, removed on exit); a second writer gets a :class:`StoreError` at
    once. The kernel releases the lock of a killed process; its file is reused by the next run.
    A remote store's lock is a lease object (:func:`.remote.store_lease`)."""
    if is_remote(final):
        with remote.store_lease(final) as lease:
            yield lease
        return
    final = Path(final)
    final.parent.mkdir(parents=True, exist_ok=True)
    lock = final.with_name(final.name + LOCK_SUFFIX)
    busy = StoreError(
        f"{final} is being written by another topotraj ingest or label (lock {lock.name} is held); "
        "wait for it to finish or write to another -o folder"
    )
    with exclusive_lock(lock, lambda: busy) as held:
        yield held


def clone_store_for_rewrite(src: Path, keep: Iterable[str]) -> zarr.Group:
    """A partial copy of complete store ``src`` holding only the arrays in ``keep``, hard-linked.

    Hard links make the copy cost nothing for large arrays (the BEV) while the new label arrays are
    written; the original store stays valid until :func:`finish_store` swaps them.
    """
    src = Path(src)
    part = partial_path(src)
    if part.exists():
        shutil.rmtree(part)
    part.mkdir(parents=True)
    shutil.copy2(src / "zarr.json", part / "zarr.json")
    for name in keep:
        s = src / name
        if not s.exists():
            continue
        d = part / name
        d.parent.mkdir(parents=True, exist_ok=True)
        for parent in list(Path(name).parents)[:-1]:  # sub-group metadata (e.g. track/zarr.json)
            meta = src / parent / "zarr.json"
            if meta.is_file() and not (part / parent / "zarr.json").exists():
                shutil.copy2(meta, part / parent / "zarr.json")
        try:
            shutil.copytree(s, d, copy_function=os.link)
        except OSError:  # another file system: copy instead
            shutil.copytree(s, d)
    group = zarr.open_group(str(part), mode="r+")
    group.attrs["complete"] = False
    return group


def describe_partial(part: Any) -> str:
    """One line on an unfinished ``<name>.zarr.partial``: what left it and what to run or delete."""
    part = Path(part)
    final = part.with_name(part.name[: -len(PARTIAL_SUFFIX)] + STORE_SUFFIX)
    if _partial_is_finished(part):
        return f"{part} is a finished store whose final rename was interrupted; topotraj inspect {final} completes it"
    try:
        resume = open_group(part, mode="r").attrs.get("resume")
    except Exception:
        resume = None
    if isinstance(resume, dict) and resume.get("key"):
        return f"{part} is an unfinished store (an ingest was interrupted); rerun the same topotraj ingest command to resume it, or delete {part}"
    kept = f"{final} is unchanged" if final.exists() else f"{final} does not exist"
    return f"{part} is an unfinished store (a topotraj label or ingest was interrupted; {kept}); rerun that command, or delete {part}"


_KEYS: dict[str, set[str]] = {}
"""Object keys of the remote stores this process opened, by URL (one LIST per store: complete stores do not change)."""


def _remote_keys(store: RemotePath, name: str) -> set[str]:
    """The keys under array ``name`` of the remote store ``store``, relative to the array."""
    if store.url not in _KEYS:
        _KEYS[store.url] = remote.list_keys(store)
    prefix = f"{name}/"
    return {k[len(prefix) :] for k in _KEYS[store.url] if k.startswith(prefix)}


def _unreadable(store: Any, name: str, e: BaseException | str) -> StoreError:
    why = e if isinstance(e, str) else reason(e, 200)
    return StoreError(f"{store}: array {name} cannot be read ({why}); run topotraj inspect --verify {store} and re-ingest")


SETTLE_TIMEOUT_S = 10.0
"""At most this long to let the chunk reads of a failed selection finish (one shard's worth takes milliseconds)."""


def settle_pending_io(timeout_s: float = SETTLE_TIMEOUT_S) -> None:
    """Wait until the tasks on zarr's I/O event loop that were in flight have finished.

    zarr reads a selection's chunks as concurrent tasks on its own event loop thread (at most
    ``async.concurrency`` at once, behind a semaphore) and gathers them; the first chunk that fails
    to decode ends the read at once while its sibling tasks are still queued at the semaphore or
    decoding. When the error then ends the program, zarr's exit hook closes the loop under them and
    each one prints an "Event loop is closed" traceback as it is collected. Letting them finish
    here (their results and errors are discarded: the gather already failed) makes a corrupt chunk
    one line and nothing else. Nothing is cancelled, so another thread's zarr work is never cut short.
    """
    from zarr.core import sync as zsync

    loop = zsync.loop[0]
    if loop is None or loop.is_closed() or not loop.is_running():
        return

    async def settle() -> None:
        me = asyncio.current_task()
        pending = [t for t in asyncio.all_tasks() if t is not me and not t.done()]
        if pending:
            await asyncio.wait(pending, timeout=timeout_s)

    try:
        zsync.sync(settle(), loop=loop)
    except Exception:  # the loop went away meanwhile: nothing left to wait for
        pass


def _rows(key: Any, n: int) -> range | None:
    """The first-axis rows a selection touches when it is an int or a slice there, else None (all)."""
    first = key[0] if isinstance(key, tuple) and key else key
    if isinstance(first, (int, np.integer)):
        i = int(first) + (n if first < 0 else 0)
        return range(i, i + 1)
    if isinstance(first, slice):
        r = range(n)[first]
        return range(min(r), max(r) + 1) if len(r) else range(0, 0)
    return None


class CheckedArray:
    """A zarr array whose reads fail with a one-line :class:`StoreError`: a chunk that does not decode
    (checksum, decompression) or, in stores that write every chunk, a chunk file that is missing."""

    def __init__(self, store: Any, name: str, arr: zarr.Array, all_chunks: bool):
        self._store, self._name, self._arr, self._all_chunks = store, name, arr, all_chunks
        self._present: set[str] | None = None  # remote: the chunk keys (see ShardStore.keys)

    def __getattr__(self, attr: str) -> Any:
        return getattr(self._arr, attr)

    @property
    def zarr_array(self) -> zarr.Array:
        """The wrapped zarr array (metadata; its reads are unchecked)."""
        return self._arr

    def __len__(self) -> int:
        return int(self._arr.shape[0])

    def __getitem__(self, key: Any) -> Any:
        if self._all_chunks:
            rows = _rows(key, int(self._arr.shape[0])) if self._arr.ndim else None
            if rows is None or len(rows):
                if is_remote(self._store) and self._present is None:
                    self._present = _remote_keys(self._store, self._name)
                missing = missing_chunks(self._store / self._name, self._arr, rows, self._present)
                if missing:
                    raise _unreadable(self._store, self._name, f"chunk file {missing[0]} is missing")
        try:
            return self._arr[key]
        except (IndexError, TypeError):
            raise  # the caller's selection, not the store
        except Exception as e:  # blosc, crc32c, truncated files: the store is corrupt
            settle_pending_io()
            raise _unreadable(self._store, self._name, e) from None
        except BaseException:  # Ctrl-C while the chunks were read
            settle_pending_io()
            raise


class ShardStore:
    """A finished shard store opened for reading.

    Raises :class:`StoreError` for a missing, unfinished, unknown-version or unreadable store (broken
    metadata, arrays of the wrong dtype or shape, corrupt or missing chunks), with what to run.
    """

    def __init__(self, path: Path | str | RemotePath):
        self.path: Any = remote.parse_location(path)
        note = recover_store(self.path)
        self.notes = [note] if note else []
        """What opening repaired (a store swap a kill interrupted)."""
        if isinstance(self.path, RemotePath):
            _KEYS.pop(self.path.url, None)  # listed afresh by the first checked read
        elif not has_metadata(self.path):
            raise StoreError(f"{self.path} is not a topotraj shard store (no zarr.json); run topotraj ingest to make one")
        try:
            self.group = open_group(self.path, mode="r")
            attrs: dict[str, Any] = dict(self.group.attrs)  # JSON; the shard schema says what is there
        except Exception as e:  # JSONDecodeError, metadata errors
            if isinstance(self.path, RemotePath) and not has_metadata(self.path):
                raise StoreError(
                    f"{self.path} is not a topotraj shard store (no zarr.json); run topotraj ingest to make one"
                ) from None
            raise _unreadable(self.path, "/ (zarr.json)", e) from None
        if isinstance(self.path, RemotePath) and not attrs.get("complete"):  # written in place: no marker yet
            raise StoreError(
                f"{self.path} is incomplete (an ingest was interrupted or is running); rerun the same topotraj ingest command"
            )
        schema = attrs.get("schema", {})
        if not isinstance(schema, dict) or schema.get("name") != SCHEMA_NAME:
            raise StoreError(f"{self.path} is a zarr group but not a topotraj shard store; run topotraj ingest to make one")
        if schema.get("version") != SCHEMA_VERSION:
            raise StoreError(
                f"{self.path} has shard schema version {schema.get('version')}, this topotraj reads version "
                f"{SCHEMA_VERSION}; rerun topotraj ingest --overwrite on its recording"
            )
        if not attrs.get("complete") or self.path.name.endswith(PARTIAL_SUFFIX):
            raise StoreError(f"{self.path} is incomplete (an ingest was interrupted); rerun the same topotraj ingest command")
        problems = layout_problems(self.group, attrs)
        if problems:
            more = f" and {len(problems) - 1} more problem(s)" if len(problems) > 1 else ""
            raise StoreError(f"{self.path}: {problems[0]}{more}; run topotraj inspect --verify {self.path} and re-ingest")
        self.attrs = attrs
        integrity = attrs.get("integrity")
        self.checked = isinstance(integrity, dict) and bool(integrity.get("all_chunks"))
        """True for stores written with checksums and every chunk (older stores still open)."""

    @property
    def name(self) -> str:
        return self.path.name[: -len(STORE_SUFFIX)] if self.path.name.endswith(STORE_SUFFIX) else self.path.name

    def __len__(self) -> int:
        return int(self.array("t_ns").shape[0])

    @property
    def has_bev(self) -> bool:
        return "bev" in self.group

    def array(self, name: str) -> Any:
        """The array ``name`` (typed loosely: zarr types its reads as a union of scalars and arrays);
        its reads raise :class:`StoreError` on a corrupt or missing chunk. Opened once per store
        (a finished store does not change; on object storage each opening is a request)."""
        cached = self.__dict__.setdefault("_arrays", {})
        if name in cached:
            return cached[name]
        try:
            arr = self.group[name]
        except Exception as e:  # KeyError for a missing array, JSON or codec errors for broken metadata
            raise _unreadable(self.path, name, e) from None
        if not isinstance(arr, zarr.Array):
            raise _unreadable(self.path, name, "a group, not an array")
        cached[name] = CheckedArray(self.path, name, arr, self.checked)
        return cached[name]

    def read(self, name: str) -> np.ndarray:
        return np.asarray(self.array(name)[...])

    def names(self) -> list[str]:
        """Paths of every array in the store, sorted."""
        return sorted(key for key, node in self.group.members(max_depth=None) if isinstance(node, zarr.Array))


def find_stores(path: Path | str | RemotePath) -> list[Any]:
    """The complete stores at ``path``: the store itself, or every ``*.zarr`` directly inside it
    (finishing swaps a kill interrupted, see :func:`recover_store`); a remote prefix likewise."""
    loc = remote.parse_location(path)
    if isinstance(loc, RemotePath):
        return _find_remote_stores(loc)
    path = Path(loc)
    if path.name.endswith(STORE_SUFFIX):
        recover_store(path)
    if path.name.endswith(STORE_SUFFIX) and (path / "zarr.json").is_file():
        return [path]
    if path.is_file():
        raise StoreError(f"{path} is a file, not a shard store; pass a <name>.zarr store or the output folder of topotraj ingest")
    if not path.is_dir():
        raise StoreError(f"{path} does not exist; pass the output folder of topotraj ingest")
    for part in path.glob(f"*{PARTIAL_SUFFIX}"):
        recover_store(part.with_name(part.name[: -len(PARTIAL_SUFFIX)] + STORE_SUFFIX))
    return sorted(p for p in path.iterdir() if p.name.endswith(STORE_SUFFIX) and (p / "zarr.json").is_file())


def _find_remote_stores(path: RemotePath) -> list[RemotePath]:
    """:func:`find_stores` of a prefix on object storage."""
    remote.check_bucket(path)
    if path.name.endswith(STORE_SUFFIX) and remote.exists(path, "zarr.json"):
        return [path]
    names = remote.list_children(path)
    if not names:
        raise StoreError(f"{path} holds nothing; pass the -o prefix of topotraj ingest")
    return [path / n for n in names if n.endswith(STORE_SUFFIX) and remote.exists(path / n, "zarr.json")]
