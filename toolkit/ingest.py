"""Ingest: one recording (+ optionally a map) → one shard store. Pure orchestration over the stages.

    recording ──sources──▶ pose track ──labels──▶ keyframes, samples ──shards──▶ <name>.zarr
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from .errors import MapError, StoreError
from .geo import wgs84_to_utm
from .grid import PAPER_GRID, BevGrid
from .labels.arrays import label_arrays
from .labels.keyframes import select_keyframes
from .labels.samples import LabelParams, build_labels
from .maps.topomap import TopoMap
from .shards import layout
from .shards.store import begin_store, finish_store, is_complete, store_path, write_arrays
from .sources import open_recording
from .track import PoseTrack
from .version import TOOL_VERSION

Progress = Callable[[str, int, int], None]
"""progress(stage, done, total): called as work advances; the CLI draws bars from it."""

MAP_FAR_M = 50.0
"""A map whose nearest vertex is farther than this from the median keyframe is the wrong map."""


@dataclass
class IngestOptions:
    grid: BevGrid = PAPER_GRID
    labels: LabelParams = field(default_factory=LabelParams)
    overwrite: bool = False
    source_options: dict = field(default_factory=dict)


@dataclass
class IngestResult:
    source: str
    store: Path
    samples: int
    skipped: bool
    stats: dict


def map_in_crs(topomap: TopoMap, crs: str) -> np.ndarray:
    """The map's vertices (M, 2) in ``crs`` (re-projected from WGS84 when the map used another zone)."""
    if topomap.crs == crs:
        return np.asarray(topomap.xy, np.float64)
    return wgs84_to_utm(topomap.latlon[:, 0], topomap.latlon[:, 1], crs)


def check_map_near(track_xy: np.ndarray, route_xy: np.ndarray, source: str, map_name: str) -> None:
    """Raise :class:`MapError` when the map does not run along the drive at all."""
    probe = track_xy[:: max(1, len(track_xy) // 50)]
    d = np.min(np.hypot(probe[:, None, 0] - route_xy[None, :, 0], probe[:, None, 1] - route_xy[None, :, 1]), axis=1)
    if np.median(d) > MAP_FAR_M:
        raise MapError(
            f"map {map_name} is {np.median(d):.0f} m (median) from the drive {source}; pass the map clicked for this drive"
        )


def _stores_attrs(
    track: PoseTrack, info, options: IngestOptions, topomap: TopoMap | None, stats: dict, source_path: Path
) -> dict:
    return {
        "tool_version": TOOL_VERSION,
        "grid": options.grid.to_dict(),
        "label_params": options.labels.to_dict(),
        "crs": track.crs,
        "heading_source": track.heading_source,
        "source": {"path": str(source_path), "name": info.name, "kind": info.kind, "files": info.files, "notes": info.notes},
        "map": None if topomap is None else {
            "path": topomap.meta.get("path", ""), "sha256": topomap.meta.get("sha256", ""), "crs": topomap.crs,
            "spacing_m": topomap.spacing_m, "vertices": len(topomap), "sources": topomap.sources,
        },
        "labelled": topomap is not None,
        "stats": stats,
    }


def track_arrays(track: PoseTrack, keyframes: np.ndarray) -> dict[str, np.ndarray]:
    latlon = track.latlon if track.latlon is not None else np.full((len(track), 2), np.nan)
    return {
        "track/t_ns": track.t_ns,
        "track/pose": track.poses,
        "track/latlon": latlon,
        "track/frame_index": track.frame_index,
        "keyframes/track_index": keyframes,
        "keyframes/t_ns": track.t_ns[keyframes],
        "keyframes/pose": track.poses[keyframes],
    }


def specs_for(options: IngestOptions) -> dict[str, layout.ArraySpec]:
    p = options.labels
    return {s.name: s for s in layout.array_specs(options.grid, p.num_future, p.num_past, p.route.points, p.target_scale)}


def ingest_recording(
    source_path: Path | str,
    out_dir: Path | str,
    topomap: TopoMap | None = None,
    options: IngestOptions | None = None,
    progress: Progress | None = None,
    name: str | None = None,
) -> IngestResult:
    """Read one recording, label it against ``topomap`` (when given) and write its store.

    A complete store of the same name is skipped unless ``options.overwrite``; the store is written
    under a temporary name and renamed when complete.
    """
    options = options or IngestOptions()
    source_path = Path(source_path)
    rec = open_recording(source_path, **options.source_options)
    name = name or rec.info.name
    final = store_path(out_dir, name)
    if is_complete(final) and not options.overwrite:
        return IngestResult(str(source_path), final, int(_count(final)), True, {})
    track = rec.pose_track()
    if len(track) < 2:
        raise StoreError(f"{source_path}: only {len(track)} usable pose(s); nothing to ingest")
    keyframes = select_keyframes(track.xy, options.labels.keyframe_spacing_m)
    arrays = track_arrays(track, keyframes)
    stats: dict = {"frames": len(track), "keyframes": int(len(keyframes))}
    if topomap is not None:
        route_xy = map_in_crs(topomap, track.crs)
        check_map_near(track.xy, route_xy, str(source_path), topomap.meta.get("path", "the map"))
        labels = build_labels(track, route_xy, options.labels)
        stats.update(labels.stats)
        total = len(labels)

        def tick(k: int, _done=[0]) -> None:
            _done[0] += k
            if progress is not None:
                progress("labels", _done[0], total)

        arrays.update(label_arrays(labels, options.grid, options.labels, tick))
    group = begin_store(final, overwrite=True)
    write_arrays(group, specs_for(options), arrays)
    attrs = _stores_attrs(track, rec.info, options, topomap, stats, source_path)
    finish_store(group, final, attrs)
    return IngestResult(str(source_path), final, int(stats.get("samples", 0)), False, stats)


def _count(path: Path) -> int:
    import zarr

    g = zarr.open_group(str(path), mode="r")
    return int(g["t_ns"].shape[0]) if "t_ns" in g else 0


def load_map(path: Path | str, spacing_m: float = 2.0) -> TopoMap:
    """A map for labelling: a topotraj map file, or any click file ``build-map`` reads (built on the fly)."""
    from .files import sha256_file
    from .maps.build import build_map
    from .maps.io import read_map

    path = Path(path)
    if not path.exists():
        raise MapError(f"map {path} does not exist; make one with topotraj build-map CLICKS -o map.geojson")
    topomap = read_map(path) if _is_topotraj_map(path) else build_map([path], spacing_m=spacing_m)
    topomap.meta.update(path=str(path), sha256=sha256_file(path))
    return topomap


def _is_topotraj_map(path: Path) -> bool:
    """True for a GeoJSON file written by ``build-map`` (its feature says kind "topotraj-map")."""
    import json

    from .maps.io import KIND

    if path.suffix.lower() not in (".geojson", ".json"):
        return False
    try:
        doc = json.loads(path.read_text())
        features = doc.get("features", []) if isinstance(doc, dict) else []
        return any(isinstance(f, dict) and (f.get("properties") or {}).get("kind") == KIND for f in features)
    except (ValueError, UnicodeDecodeError):
        return False
