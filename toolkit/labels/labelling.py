"""Labelling a pose track against a map: the one path ingest (a new store) and ``label`` (an existing
store) share. Map in the track's CRS → keyframes, samples and label rasters."""

from __future__ import annotations

import numpy as np

from ..errors import MapError
from ..geo import wgs84_to_utm
from ..grid import BevGrid
from ..maps.topomap import TopoMap
from ..progress import Progress
from ..track import PoseTrack
from .arrays import label_arrays
from .samples import LabelParams, build_labels

MAP_FAR_M = 50.0
"""A map whose nearest vertex is farther than this from the median keyframe is the wrong map."""


def map_in_crs(topomap: TopoMap, crs: str) -> np.ndarray:
    """The map's vertices (M, 2) in ``crs`` (re-projected from WGS84 when the map used another zone)."""
    if topomap.crs == crs:
        return np.asarray(topomap.xy, np.float64)
    if not crs.upper().startswith("EPSG:"):
        raise MapError(
            f"the recording's poses are in a local frame ({crs}: /tf or odometry, no GNSS), so a map in "
            f"{topomap.crs} cannot be placed on them; record NavSatFix or pass --pose-topic with a GNSS topic"
        )
    return wgs84_to_utm(topomap.latlon[:, 0], topomap.latlon[:, 1], crs)


def check_map_near(track_xy: np.ndarray, route_xy: np.ndarray, source: str, map_name: str) -> None:
    """Raise :class:`MapError` when the map does not run along the drive at all."""
    probe = track_xy[:: max(1, len(track_xy) // 50)]
    d = np.min(np.hypot(probe[:, None, 0] - route_xy[None, :, 0], probe[:, None, 1] - route_xy[None, :, 1]), axis=1)
    if np.median(d) > MAP_FAR_M:
        raise MapError(
            f"map {map_name} is {np.median(d):.0f} m (median) from the drive {source}; pass the map clicked for this drive"
        )


def label_track(
    track: PoseTrack,
    topomap: TopoMap,
    params: LabelParams,
    grid: BevGrid,
    where: str,
    progress: Progress | None,
    keyframe_ok: np.ndarray | None = None,
) -> tuple[dict[str, np.ndarray], dict]:
    """(per-sample label arrays, label statistics) of ``track`` against ``topomap``.

    ``keyframe_ok``: (K,) bool per keyframe of ``track``, False where the keyframe may not be a sample
    (no LiDAR scan); see :func:`build_labels`.
    """
    route_xy = map_in_crs(topomap, track.crs)
    check_map_near(track.xy, route_xy, where, topomap.meta.get("path", "the map"))
    labels = build_labels(track, route_xy, params, keyframe_ok)
    done = [0]

    def tick(k: int) -> None:
        done[0] += k
        if progress is not None:
            progress("labels", done[0], len(labels))

    return label_arrays(labels, grid, params, tick), labels.stats


def keyframe_arrays(track: PoseTrack, keyframes: np.ndarray) -> dict[str, np.ndarray]:
    """The store's ``keyframes/*`` arrays: track row, time and pose of each keyframe."""
    return {
        "keyframes/track_index": keyframes,
        "keyframes/t_ns": track.t_ns[keyframes],
        "keyframes/pose": track.poses[keyframes],
    }
