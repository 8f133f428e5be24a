"""``topotraj label``: new labels for an existing store from its stored pose track, no source reading."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np

from .errors import StoreError
from .grid import BevGrid
from .ingest import Progress, check_map_near, map_in_crs, specs_for, IngestOptions
from .labels.arrays import label_arrays
from .labels.keyframes import select_keyframes
from .labels.samples import LabelParams, build_labels
from .maps.topomap import TopoMap
from .shards import layout
from .shards.store import ShardStore, clone_store_for_rewrite, finish_store, write_arrays
from .track import PoseTrack


def stored_track(store: ShardStore) -> PoseTrack:
    """The full pose track kept in a store's ``track/*`` arrays."""
    pose = store.read("track/pose")
    return PoseTrack(
        t_ns=store.read("track/t_ns"), xy=pose[:, :2], yaw_rad=pose[:, 2], crs=store.attrs["crs"],
        heading_source=store.attrs.get("heading_source", "ins"), latlon=store.read("track/latlon"),
        frame_index=store.read("track/frame_index"), source=store.name,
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
    replaces the old one only when complete.
    """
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
    route_xy = map_in_crs(topomap, track.crs)
    check_map_near(track.xy, route_xy, str(path), topomap.meta.get("path", "the map"))
    labels = build_labels(track, route_xy, params)
    total = len(labels)
    done = [0]

    def tick(k: int) -> None:
        done[0] += k
        if progress is not None:
            progress("labels", done[0], total)

    arrays = label_arrays(labels, grid, params, tick)
    keep = [n for n in store.names() if n not in layout.LABEL_ARRAYS and not n.startswith("keyframes/")]
    if store.has_bev:
        keep += [n for n in store.names() if n.startswith("keyframes/")]
    else:
        arrays.update(
            {
                "keyframes/track_index": keyframes,
                "keyframes/t_ns": track.t_ns[keyframes],
                "keyframes/pose": track.poses[keyframes],
            }
        )
    group = clone_store_for_rewrite(path, keep)
    write_arrays(group, specs_for(IngestOptions(grid=grid, labels=params)), arrays)
    attrs = dict(store.attrs)
    stats = dict(attrs.get("stats", {}))
    stats.update(labels.stats)
    attrs.update(
        label_params=params.to_dict(), labelled=True, stats=stats,
        map={"path": topomap.meta.get("path", ""), "sha256": topomap.meta.get("sha256", ""), "crs": topomap.crs,
             "spacing_m": topomap.spacing_m, "vertices": len(topomap), "sources": topomap.sources},
    )
    finish_store(group, path, attrs)
    return total
