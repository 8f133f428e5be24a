"""``topotraj label``: new labels for an existing store from its stored pose track, no source reading."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np

from .errors import StoreError
from .grid import BevGrid
from .labels.keyframes import select_keyframes
from .labels.labelling import keyframe_arrays, label_track
from .labels.samples import LabelParams
from .maps.io import map_attrs
from .maps.topomap import TopoMap
from .progress import Progress
from .shards import layout
from .shards.label_writer import write_labels
from .shards.remote import is_remote
from .shards.store import ShardStore, clone_store_for_rewrite, discard_partial, finish_store, store_lock, write_arrays
from .track import PoseTrack


def stored_track(store: ShardStore) -> PoseTrack:
    """The full pose track kept in a store's ``track/*`` arrays."""
    pose = store.read("track/pose")
    return PoseTrack(
        t_ns=store.read("track/t_ns"),
        xy=pose[:, :2],
        yaw_rad=pose[:, 2],
        crs=store.attrs["crs"],
        heading_source=store.attrs.get("heading_source", "ins"),
        latlon=store.read("track/latlon"),
        frame_index=store.read("track/frame_index"),
        source=store.name,
    )


def relabel_store(
    path: Path,
    topomap: TopoMap,
    keyframe_spacing_m: float | None = None,
    include_current: bool | None = None,
    progress: Progress | None = None,
) -> int:
    """Rewrite the label arrays of the store at ``path``; returns the new sample count.

    Arrays that do not change (track, keyframes, BEV) are hard-linked into the new version, which
    replaces the old one only when complete. Holds the store's lock, like ingest.
    """
    if is_remote(path):
        raise StoreError(
            f"{path}: topotraj label rewrites stores on a local disk (object storage has no rename to swap the new "
            "labels in atomically); re-ingest with --map --overwrite, or label a local copy"
        )
    with store_lock(path):
        return _relabel_locked(path, topomap, keyframe_spacing_m, include_current, progress)


def _relabel_locked(
    path: Path,
    topomap: TopoMap,
    keyframe_spacing_m: float | None,
    include_current: bool | None,
    progress: Progress | None,
) -> int:
    """:func:`relabel_store` with the lock held."""
    store = ShardStore(path)
    grid = BevGrid.from_dict(store.attrs["grid"])
    params = LabelParams.from_dict(store.attrs["label_params"])
    if keyframe_spacing_m is not None:
        params = replace(params, keyframe_spacing_m=keyframe_spacing_m)
    if include_current is not None:
        params = replace(params, include_current=include_current)
    track = stored_track(store)
    keyframes = select_keyframes(track.xy, params.keyframe_spacing_m)
    if not np.array_equal(keyframes, store.read("keyframes/track_index")):
        if store.has_bev:
            raise StoreError(
                f"{path}: keyframe spacing {params.keyframe_spacing_m} m selects other keyframes than the stored "
                "LiDAR BEV; rerun topotraj ingest --overwrite with that spacing instead"
            )
    has_scan = store.read("keyframes/scan_index") >= 0 if store.has_bev else None  # keyframes without a scan are no sample
    labels = label_track(track, topomap, params, str(path), keyframe_ok=has_scan)
    keep = [n for n in store.names() if n not in layout.LABEL_ARRAYS and not n.startswith("keyframes/")]
    if store.has_bev:
        keep += [n for n in store.names() if n.startswith("keyframes/")]
    specs = layout.specs_by_name(grid, params)
    group = clone_store_for_rewrite(path, keep)
    try:
        if not store.has_bev:
            write_arrays(group, specs, keyframe_arrays(track, keyframes))
        write_labels(group, specs, labels, grid, params, progress)
        attrs = dict(store.attrs)
        stats = dict(attrs.get("stats", {}))
        stats.update(labels.stats)
        attrs.update(label_params=params.to_dict(), labelled=True, stats=stats, map=map_attrs(topomap))
        finish_store(group, path, attrs)
    except BaseException:
        discard_partial(path)  # nothing in it to resume; the store at ``path`` is unchanged
        raise
    return int(labels.stats["samples"])
