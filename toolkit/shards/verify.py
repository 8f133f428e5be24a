"""Integrity checks of a shard store: layout (names, dtypes, shapes against :mod:`.layout`), attribute
consistency, chunk presence and checksums. Pure functions returning one line per problem.

:func:`layout_problems` reads metadata only (cheap; every :class:`~.store.ShardStore` open runs it);
:func:`verify_store` also reads every chunk of every array (``topotraj inspect --verify``).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import zarr

from ..errors import reason
from ..grid import BevGrid
from ..labels.samples import LabelParams
from .layout import LABEL_ARRAYS, ArraySpec, specs_by_name

INTEGRITY: dict[str, Any] = {"checksums": "crc32c", "all_chunks": True}
"""Group attribute ``integrity`` of stores written with checksums and every chunk stored (even empty ones)."""

_COUNT_AXES = {"frames": "T", "keyframes": "K", "samples": "N"}


def has_checksums(arr: zarr.Array) -> bool:
    """True when every chunk of ``arr`` carries a crc32c (the codec chain, or inside the shards)."""
    meta: dict[str, Any] = dict(arr.metadata.to_dict())  # JSON metadata
    codecs: list[dict[str, Any]] = meta.get("codecs", [])
    if any(c.get("name") == "crc32c" for c in codecs):
        return True
    for c in codecs:
        if c.get("name") == "sharding_indexed":
            return any(i.get("name") == "crc32c" for i in c.get("configuration", {}).get("codecs", []))
    return False


def expected_chunk_keys(arr: zarr.Array) -> list[str]:
    """Store keys (``c/i/j/...``) of every chunk file (shard files for sharded arrays) of ``arr``."""
    outer = arr.shards or arr.chunks
    grid = [math.ceil(s / c) if s else 0 for s, c in zip(arr.shape, outer)]
    if any(g == 0 for g in grid):
        return []
    keys = ["c"]
    for g in grid:
        keys = [f"{k}/{i}" for k in keys for i in range(g)]
    return keys


def missing_chunks(path: Any, arr: zarr.Array, rows: range | None = None, present: set[str] | None = None) -> list[str]:
    """Keys of the chunk files of ``arr`` (stored at ``path``) that do not exist; only those holding
    ``rows`` (first axis) when given. ``present``: the keys that exist, where they were listed already
    (a remote store: one LIST instead of a request per chunk)."""
    keys = expected_chunk_keys(arr)
    if rows is not None and keys and arr.ndim:
        step = (arr.shards or arr.chunks)[0]
        wanted = {str(i) for i in range(rows.start // step, (max(rows.stop, rows.start + 1) - 1) // step + 1)}
        keys = [k for k in keys if k.split("/")[1] in wanted]
    if present is None and not isinstance(path, Path):
        from .remote import list_keys

        present = list_keys(path)
    if present is not None:
        return [k for k in keys if k not in present]
    return [k for k in keys if not (path / k).is_file()]


def expected_specs(attrs: dict[str, Any]) -> tuple[dict[str, ArraySpec], list[str]]:
    """(array specs, problems) from a store's ``grid`` and ``label_params`` attributes."""
    try:
        grid = BevGrid.from_dict(attrs["grid"])
    except Exception as e:  # any malformed JSON value
        return {}, [f"attribute grid does not parse ({reason(e, 200)})"]
    try:
        params = LabelParams.from_dict(attrs["label_params"])
    except Exception as e:
        return {}, [f"attribute label_params does not parse ({reason(e, 200)})"]
    return specs_by_name(grid, params), []


def open_arrays(group: zarr.Group, names: list[str]) -> tuple[dict[str, zarr.Array], list[str]]:
    """The arrays of ``names`` that open, and one problem per array that does not."""
    out: dict[str, zarr.Array] = {}
    problems = []
    for name in names:
        try:
            node = group[name]
        except KeyError:
            continue
        except Exception as e:  # broken zarr.json: JSON, codec or metadata errors
            problems.append(f"array {name}: metadata cannot be read ({reason(e, 200)})")
            continue
        if isinstance(node, zarr.Array):
            out[name] = node
        else:
            problems.append(f"array {name}: is a group, not an array")
    return out, problems


def layout_problems(group: zarr.Group, attrs: dict[str, Any]) -> list[str]:
    """Metadata-only checks: every expected array is there, with the layout's dtype and row shape,
    arrays of one axis agree in length, and the counts in ``stats`` match."""
    specs, problems = expected_specs(attrs)
    if problems:
        return problems
    arrays, problems = open_arrays(group, list(specs))
    labelled = bool(attrs.get("labelled"))
    lengths: dict[str, dict[str, int]] = {"T": {}, "K": {}, "N": {}}
    for name, spec in specs.items():
        arr = arrays.get(name)
        if arr is None:
            needed = not spec.optional and (labelled or name not in LABEL_ARRAYS)
            if needed and not any(p.startswith(f"array {name}:") for p in problems):
                problems.append(f"array {name}: missing")
            continue
        if str(arr.dtype) != spec.dtype:
            problems.append(f"array {name}: dtype {arr.dtype}, expected {spec.dtype}")
        if tuple(arr.shape[1:]) != spec.tail:
            problems.append(f"array {name}: row shape {tuple(arr.shape[1:])}, expected {spec.tail}")
        lengths[spec.axis][name] = int(arr.shape[0]) if arr.ndim else -1
    for axis, by_name in lengths.items():
        if len(set(by_name.values())) > 1:
            problems.append(f"axis {axis}: arrays disagree in length ({', '.join(f'{n} {k}' for n, k in by_name.items())})")
    stats = attrs.get("stats") or {}
    for key, axis in _COUNT_AXES.items():
        if key in stats and lengths[axis] and stats[key] not in set(lengths[axis].values()):
            name, n = next(iter(lengths[axis].items()))
            problems.append(f"attribute stats.{key} is {stats[key]} but array {name} has {n} rows")
    return problems


def _chunk_problems(path: Any, name: str, arr: zarr.Array, all_chunks: bool) -> list[str]:
    """Missing chunk files and chunks that fail to decode (checksum, decompression) of one array."""
    problems = []
    missing = missing_chunks(path / name, arr)
    if missing:
        note = "" if all_chunks else " (or never written: this store predates chunk checks)"
        shown = ", ".join(missing[:3]) + (f" and {len(missing) - 3} more" if len(missing) > 3 else "")
        problems.append(f"array {name}: {len(missing)} chunk file(s) missing{note}: {shown}")
    step = (arr.shards or arr.chunks)[0] if arr.ndim else 1
    n = int(arr.shape[0]) if arr.ndim else 1
    for a in range(0, n, step):
        try:
            arr[a : a + step] if arr.ndim else arr[...]
        except Exception as e:  # blosc, crc32c, short reads: all mean a corrupt chunk
            problems.append(f"array {name}: rows {a}–{min(a + step, n) - 1} cannot be read ({reason(e, 200)})")
    return problems


def _index_problems(group_arrays: dict[str, zarr.Array]) -> list[str]:
    """Row pointers within range: ``sample_keyframe`` into the keyframes, ``keyframes/track_index`` into the track;
    no sample at a keyframe without a scan."""
    problems = []
    read: dict[str, np.ndarray] = {}
    for name, target in (("sample_keyframe", "keyframes/t_ns"), ("keyframes/track_index", "track/t_ns")):
        if name not in group_arrays or target not in group_arrays:
            continue
        try:
            rows = read[name] = np.asarray(group_arrays[name][...])
        except Exception:
            continue  # already reported by the chunk check
        n = int(group_arrays[target].shape[0])
        bad = (rows < 0) | (rows >= n)
        if bad.any():
            problems.append(
                f"array {name}: {int(bad.sum())} row(s) outside 0…{n - 1} of {target} (first at row {int(np.argmax(bad))})"
            )
    if problems or "sample_keyframe" not in read or "keyframes/scan_index" not in group_arrays:
        return problems
    try:  # a keyframe without a LiDAR scan (scan_index -1, zero BEV) is never a sample
        scanless = np.asarray(group_arrays["keyframes/scan_index"][...])[read["sample_keyframe"]] < 0
    except Exception:
        return problems  # already reported by the chunk check
    if scanless.any():
        problems.append(
            f"array sample_keyframe: {int(scanless.sum())} sample(s) at keyframes without a LiDAR scan "
            f"(first at row {int(np.argmax(scanless))})"
        )
    return problems


def verify_store(path: Any) -> list[str]:
    """Every problem of the store at ``path`` (local or remote), one line each (empty: the store is intact)."""
    from .remote import parse_location
    from .store import open_group

    path = parse_location(path)
    try:
        group = open_group(path, mode="r")
        attrs: dict[str, Any] = dict(group.attrs)
    except Exception as e:
        return [f"zarr.json: cannot be read ({reason(e, 200)})"]
    problems = layout_problems(group, attrs)
    names = sorted(k for k, node in group.members(max_depth=None) if isinstance(node, zarr.Array)) if not problems else []
    if problems:  # a broken layout may hide arrays from members(): open what the layout names
        specs, _ = expected_specs(attrs)
        names = list(specs)
    arrays, open_errors = open_arrays(group, names)
    problems += [p for p in open_errors if p not in problems]
    all_chunks = attrs.get("integrity", {}).get("all_chunks", False) if isinstance(attrs.get("integrity"), dict) else False
    for name, arr in arrays.items():
        problems += _chunk_problems(path, name, arr, all_chunks)
    problems += _index_problems(arrays)
    return problems
