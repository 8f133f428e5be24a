"""Writing and reading shard stores (zarr v3), atomically.

A store is built under ``<name>.zarr.partial`` and renamed to ``<name>.zarr`` only once every array
and the completion marker are written, so an interrupted run never leaves a store that looks
finished. Unchanged arrays are hard-linked when a store is rewritten (``topotraj label``).
"""

from __future__ import annotations

import os
import shutil
import time
from pathlib import Path
from typing import Any, Iterable

import numpy as np
import zarr
from zarr.codecs import BloscCodec

from ..errors import StoreError
from .layout import PARTIAL_SUFFIX, SCHEMA_NAME, SCHEMA_VERSION, STORE_SUFFIX, ArraySpec, chunking


def compressor(dtype: str) -> BloscCodec:
    """Blosc zstd level 3; byte-shuffle for multi-byte types. For uint8 rasters shuffling only hurts
    (a real KITTI BEV: 49 KB/sample unshuffled vs 85 KB bit-shuffled, and faster to decode)."""
    return BloscCodec(cname="zstd", clevel=3, shuffle="noshuffle" if np.dtype(dtype).itemsize == 1 else "shuffle")


def store_path(out_dir: Path | str, name: str) -> Path:
    return Path(out_dir) / f"{name}{STORE_SUFFIX}"


def partial_path(final: Path) -> Path:
    return final.with_name(final.name[: -len(STORE_SUFFIX)] + PARTIAL_SUFFIX)


def is_complete(path: Path) -> bool:
    """True when ``path`` is a finished store (final name and completion marker)."""
    if not path.name.endswith(STORE_SUFFIX) or not (path / "zarr.json").is_file():
        return False
    try:
        return bool(zarr.open_group(str(path), mode="r").attrs.get("complete", False))
    except Exception:
        return False


def create_array(group: zarr.Group, spec: ArraySpec, n: int) -> zarr.Array:
    """An empty array for ``spec`` with ``n`` rows, chunked per the layout."""
    chunks, shards = chunking(spec, n)
    fill = np.nan if np.dtype(spec.dtype).kind == "f" else 0
    return group.create_array(
        spec.name,
        shape=(n, *spec.tail),
        dtype=spec.dtype,
        chunks=chunks,
        shards=shards,
        compressors=compressor(spec.dtype),
        fill_value=fill,
        dimension_names=None,
    )


def write_arrays(group: zarr.Group, specs: dict[str, ArraySpec], arrays: dict[str, np.ndarray]) -> None:
    """Create and fill one array per entry of ``arrays`` (names must be in ``specs``)."""
    for name, data in arrays.items():
        spec = specs[name]
        arr = create_array(group, spec, len(data))
        if len(data):
            arr[...] = np.asarray(data, dtype=spec.dtype)


def begin_store(final: Path, overwrite: bool = False) -> zarr.Group:
    """Open a fresh partial store for ``final`` (a stale partial of an earlier run is discarded)."""
    final = Path(final)
    if final.exists() and not overwrite and is_complete(final):
        raise StoreError(f"{final} already exists and is complete; pass --overwrite to rebuild it")
    part = partial_path(final)
    if part.exists():
        shutil.rmtree(part)
    final.parent.mkdir(parents=True, exist_ok=True)
    return zarr.open_group(str(part), mode="w", zarr_format=3)


def finish_store(group: zarr.Group, final: Path, attrs: dict) -> Path:
    """Write the attributes with the completion marker and move the partial store into place."""
    final = Path(final)
    group.attrs.update({**attrs, "schema": {"name": SCHEMA_NAME, "version": SCHEMA_VERSION}, "complete": True})
    part = partial_path(final)
    if final.exists():
        trash = final.with_name(f".{final.name}.old-{os.getpid()}-{time.time_ns()}")
        os.replace(final, trash)
        os.replace(part, final)
        shutil.rmtree(trash, ignore_errors=True)
    else:
        os.replace(part, final)
    return final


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


class ShardStore:
    """A finished shard store opened for reading.

    Raises :class:`StoreError` for a missing, unfinished or unknown-version store, with what to run.
    """

    def __init__(self, path: Path | str):
        self.path = Path(path)
        if not (self.path / "zarr.json").is_file():
            raise StoreError(f"{self.path} is not a topotraj shard store (no zarr.json); run topotraj ingest to make one")
        self.group = zarr.open_group(str(self.path), mode="r")
        attrs: dict[str, Any] = dict(self.group.attrs)  # JSON; the shard schema says what is there
        schema = attrs.get("schema", {})
        if schema.get("name") != SCHEMA_NAME:
            raise StoreError(f"{self.path} is a zarr group but not a topotraj shard store; run topotraj ingest to make one")
        if schema.get("version") != SCHEMA_VERSION:
            raise StoreError(
                f"{self.path} has shard schema version {schema.get('version')}, this topotraj reads version "
                f"{SCHEMA_VERSION}; rerun topotraj ingest --overwrite on its recording"
            )
        if not attrs.get("complete") or self.path.name.endswith(PARTIAL_SUFFIX):
            raise StoreError(f"{self.path} is incomplete (an ingest was interrupted); rerun the same topotraj ingest command")
        self.attrs = attrs

    @property
    def name(self) -> str:
        return self.path.name[: -len(STORE_SUFFIX)] if self.path.name.endswith(STORE_SUFFIX) else self.path.name

    def __len__(self) -> int:
        return int(self.array("t_ns").shape[0])

    @property
    def has_bev(self) -> bool:
        return "bev" in self.group

    def array(self, name: str) -> Any:
        """The zarr array ``name`` (typed loosely: zarr types its reads as a union of scalars and arrays)."""
        return self.group[name]

    def read(self, name: str) -> np.ndarray:
        return np.asarray(self.array(name)[...])

    def names(self) -> list[str]:
        """Paths of every array in the store, sorted."""
        return sorted(key for key, node in self.group.members(max_depth=None) if isinstance(node, zarr.Array))


def find_stores(path: Path | str) -> list[Path]:
    """The complete stores at ``path``: the store itself, or every ``*.zarr`` directly inside it."""
    path = Path(path)
    if path.name.endswith(STORE_SUFFIX) and (path / "zarr.json").is_file():
        return [path]
    if path.is_file():
        raise StoreError(f"{path} is a file, not a shard store; pass a <name>.zarr store or the output folder of topotraj ingest")
    if not path.is_dir():
        raise StoreError(f"{path} does not exist; pass the output folder of topotraj ingest")
    return sorted(p for p in path.iterdir() if p.name.endswith(STORE_SUFFIX) and (p / "zarr.json").is_file())
