"""Labelling a pose track against a map: the one path ingest (a new store) and ``label`` (an existing
store) share. Map in the track's CRS → keyframes and per-sample geometry (:func:`label_track`); the
store's label arrays are written from it by ``toolkit.shards.label_writer.write_labels`` (rasters drawn
and written a shard at a time), so labels never import the store."""

from __future__ import annotations

import numpy as np

from ..errors import MapError
from ..geo import wgs84_to_utm
from ..maps.topomap import TopoMap
from ..track import PoseTrack
from .samples import LabelParams, SampleLabels, build_labels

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
    track: PoseTrack, topomap: TopoMap, params: LabelParams, where: str, keyframe_ok: np.ndarray | None = None
) -> SampleLabels:
    """The samples of ``track`` against ``topomap``: their geometry (a few KB per sample) and, in
    ``.stats``, the label statistics. Rasters are drawn from it while writing (:func:`write_labels`),
    so whatever selects samples does it here, before any raster exists.

    ``keyframe_ok``: (K,) bool per keyframe of ``track``, False where the keyframe may not be a sample
    (no LiDAR scan); see :func:`build_labels`.
    """
    route_xy = map_in_crs(topomap, track.crs)
    check_map_near(track.xy, route_xy, where, topomap.meta.get("path", "the map"))
    return build_labels(track, route_xy, params, keyframe_ok)


def keyframe_arrays(track: PoseTrack, keyframes: np.ndarray) -> dict[str, np.ndarray]:
    """The store's ``keyframes/*`` arrays: track row, time and pose of each keyframe."""
    return {
        "keyframes/track_index": keyframes,
        "keyframes/t_ns": track.t_ns[keyframes],
        "keyframes/pose": track.poses[keyframes],
    }
