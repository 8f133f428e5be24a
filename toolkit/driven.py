"""The driven path of a recording, a shard store or a track file, as one type for export, matching and clicking.

``track``, ``build-map --along`` and ``click`` take whatever a user has: a recording ingest reads
(:func:`~topotraj.toolkit.sources.open_recording`), a store ingest wrote (``track/*``, ``keyframes/*``, and
``bev`` when the recording had a LiDAR), or a track file made elsewhere (GPX, GeoJSON, KML, CSV of lat/lon:
the click-file importers of :mod:`topotraj.toolkit.maps`). :func:`load_driven` picks by what the path is.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .errors import SourceError
from .geo import track_heading, utm_crs_for, utm_to_wgs84, wgs84_to_utm
from .labels.keyframes import select_keyframes

TRACK_SUFFIXES = (".gpx", ".geojson", ".json", ".kml", ".kmz", ".csv", ".txt")
"""Extensions read as a track file (a ``.csv`` that is a reference keyframe CSV is a recording instead)."""


@dataclass
class DrivenPath:
    """Where a vehicle drove, in one UTM CRS, with its keyframes.

    Attributes:
        name: a short human name (the recording or store name, or the file name).
        kind: "recording", "store" or "track-file".
        xy: (N, 2) float64 UTM easting, northing, metres, in time order.
        latlon: (N, 2) float64 WGS84 latitude, longitude, degrees (the same points).
        crs: the UTM CRS of ``xy``, e.g. "EPSG:32632".
        t_ns: (N,) int64 pose times in ns, or None for a track file without times.
        yaw_rad: (N,) float64 heading, 0 = east, CCW (from the recording; a track file's from its direction).
        alt_m: (N,) float64 altitude in metres, or None where unknown.
        keyframes: (K,) int64 rows of ``xy`` that are keyframes (a store's own; else every ≥ 2 m, as ingest picks).
        store: the shard store path for a store (its ``bev`` rows are per keyframe), else None.
    """

    name: str
    kind: str
    xy: np.ndarray
    latlon: np.ndarray
    crs: str
    t_ns: np.ndarray | None
    yaw_rad: np.ndarray
    alt_m: np.ndarray | None
    keyframes: np.ndarray
    store: Path | None = None

    def __len__(self) -> int:
        return len(self.xy)

    @property
    def length_m(self) -> float:
        """Length of the driven path in metres (UTM)."""
        return float(np.hypot(*np.diff(self.xy, axis=0).T).sum()) if len(self.xy) > 1 else 0.0


def is_store(path: Path) -> bool:
    """A zarr group folder (``<name>.zarr``, or any folder holding ``zarr.json``)."""
    return path.name.endswith(".zarr") or (path.is_dir() and (path / "zarr.json").is_file())


def is_track_file(path: Path) -> bool:
    """A file a click-file importer reads (and not a reference keyframe CSV, which is a recording)."""
    from .sources.keyframe_csv import looks_like_reference_csv

    return path.is_file() and path.suffix.lower() in TRACK_SUFFIXES and not looks_like_reference_csv(path)


def _from_store(path: Path) -> DrivenPath:
    from .shards.store import ShardStore

    store = ShardStore(path)
    pose = store.read("track/pose")
    latlon = store.read("track/latlon")
    crs = str(store.attrs["crs"])
    if not np.isfinite(latlon).all():
        latlon = utm_to_wgs84(pose[:, :2], crs)
    return DrivenPath(
        name=store.name,
        kind="store",
        xy=pose[:, :2].copy(),
        latlon=latlon,
        crs=crs,
        t_ns=store.read("track/t_ns"),
        yaw_rad=pose[:, 2].copy(),
        alt_m=None,
        keyframes=store.read("keyframes/track_index").astype(np.int64),
        store=path if store.has_bev else None,
    )


def _from_recording(path: Path, crs: str | None, keyframe_spacing_m: float) -> DrivenPath:
    from .sources import SourceOptions, open_recording

    rec = open_recording(path, SourceOptions(crs=crs))
    try:
        track = rec.pose_track()
        name = rec.info.name
    finally:
        close = getattr(rec, "close", None)
        if close is not None:
            close()
    latlon = track.latlon if track.latlon is not None else utm_to_wgs84(track.xy, track.crs)
    return DrivenPath(
        name=name,
        kind="recording",
        xy=track.xy,
        latlon=np.asarray(latlon, np.float64),
        crs=track.crs,
        t_ns=track.t_ns,
        yaw_rad=track.yaw_rad,
        alt_m=track.alt_m,
        keyframes=select_keyframes(track.xy, keyframe_spacing_m),
    )


def _from_track_file(path: Path, crs: str | None, keyframe_spacing_m: float) -> DrivenPath:
    from .errors import read_bytes
    from .maps.build import IMPORTERS, _drop_repeats, detect_format, resolve_crs

    data = read_bytes(path, "a track file (GPX, GeoJSON, KML or CSV of lat/lon)")
    clicks = IMPORTERS[detect_format(path, data)](path, data)
    lat, lon = clicks.latlon[:, 0], clicks.latlon[:, 1]
    crs = resolve_crs(crs) if crs is not None else utm_crs_for(lat, lon)
    xy = _drop_repeats(wgs84_to_utm(lat, lon, crs))
    if len(xy) < 2:
        raise SourceError(f"{path.name} holds fewer than 2 distinct points; a track needs the drive's path")
    return DrivenPath(
        name=path.stem,
        kind="track-file",
        xy=xy,
        latlon=utm_to_wgs84(xy, crs),
        crs=crs,
        t_ns=None,
        yaw_rad=track_heading(xy),
        alt_m=None,
        keyframes=select_keyframes(xy, keyframe_spacing_m),
    )


def load_driven(
    path: Path | str, crs: str | None = None, keyframe_spacing_m: float = 2.0, track_files: bool = True
) -> DrivenPath:
    """The driven path at ``path``: a shard store, a track file (when ``track_files``), or any recording ingest reads.

    ``crs`` (a projected CRS in metres) applies to recordings and track files; a store keeps its own.
    ``keyframe_spacing_m`` picks keyframes where the source has none (ingest's default: 2 m).
    """
    p = Path(path)
    if not p.exists():
        raise SourceError(f"{p} does not exist; pass a recording, a store made by topotraj ingest, or a track file")
    if is_store(p):
        return _from_store(p)
    if track_files and is_track_file(p):
        return _from_track_file(p, crs, keyframe_spacing_m)
    return _from_recording(p, crs, keyframe_spacing_m)
