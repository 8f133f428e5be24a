"""Click files → one :class:`TopoMap`: pick the importer, project to UTM, concatenate, densify.

Steps (the order matters for the guarantees):
1. each input is read once; its bytes are hashed for provenance and parsed by the importer its extension
   names (``.xml`` is decided by its root element);
2. with ``route_from``/``route_to``, all OSM inputs form one road graph and give one shortest-path route,
   placed where the first OSM input stands in the list;
3. one CRS for everything: ``crs`` when given, else the UTM zone of the points (all in one zone, or an error
   that suggests ``--crs``);
4. inputs are concatenated in the order given; zero-length steps (repeated clicks, a file ending where the
   next starts) are dropped;
5. every segment is split into equal parts of ≤ ``spacing_m`` (linear in UTM), keeping every input vertex,
   so an already dense map such as the reference ``*_hmi.csv`` keeps all its points.
"""

from __future__ import annotations

import hashlib
import re
from pathlib import Path
from typing import Callable, Sequence

import numpy as np
from pyproj import CRS
from pyproj.exceptions import CRSError

from ..errors import InputFormatError, MapError, read_bytes
from ..geo import check_metric_scale, densify, utm_crs_for, utm_to_wgs84, wgs84_to_utm
from ..version import TOOL_VERSION
from ._common import Clicks
from .csv_clicks import read_csv_clicks
from .geojson import read_geojson
from .gpx import read_gpx
from .kml import read_kml
from .osm import OsmGraph, merge_graphs, parse_osm, read_osm, route_between
from .topomap import TopoMap

MIN_STEP_M = 1e-3
"""Consecutive vertices closer than this (metres) are one vertex."""

Importer = Callable[[Path, bytes], Clicks]
IMPORTERS: dict[str, Importer] = {
    "csv": read_csv_clicks,
    "geojson": read_geojson,
    "kml": read_kml,
    "gpx": read_gpx,
    "osm": read_osm,
}
EXTENSIONS = {
    ".csv": "csv",
    ".txt": "csv",
    ".geojson": "geojson",
    ".json": "geojson",
    ".kml": "kml",
    ".kmz": "kml",
    ".gpx": "gpx",
    ".osm": "osm",
}
_ROOT_TAG = re.compile(rb"<(?![?!])(?:[\w.-]+:)?([\w.-]+)")


def detect_format(path: Path, data: bytes) -> str:
    """Importer name for ``path``: from the extension, or for ``.xml`` from the document's root element."""
    ext = path.suffix.lower()
    if ext in EXTENSIONS:
        return EXTENSIONS[ext]
    if ext == ".xml":
        m = _ROOT_TAG.search(data[:4096])
        root = m.group(1).decode("ascii", "replace").lower() if m else ""
        if root in ("gpx", "kml", "osm"):
            return root
        raise InputFormatError(
            f"{path.name} is XML with root <{root or '?'}>, which is none of GPX, KML or OSM; export the route in one of those"
        )
    raise InputFormatError(
        f"{path.name} has an unknown extension {ext or '(none)'!r}; use .csv, .geojson/.json, .kml/.kmz, .gpx "
        "or .osm (or .xml holding GPX, KML or OSM)"
    )


def parse_latlon(text: str, flag: str) -> tuple[float, float]:
    """``"LAT,LON"`` in degrees → (lat, lon); ``flag`` names the option in the message."""
    parts = text.replace(";", ",").split(",")
    try:
        lat, lon = (float(p) for p in parts)
    except ValueError:
        raise MapError(f"{flag} {text!r} is not LAT,LON in degrees; write it like {flag} 48.9725,8.4786") from None
    if not (abs(lat) <= 90.0 and abs(lon) <= 180.0):
        raise MapError(f"{flag} {text!r} is out of range; are latitude and longitude swapped?")
    return lat, lon


def resolve_crs(crs: str) -> str:
    """A user's ``--crs`` as "EPSG:n"; it must be a projected CRS in metres."""
    try:
        c = CRS.from_user_input(crs)
    except CRSError:
        raise MapError(f"--crs {crs!r} is not a coordinate reference system pyproj knows; pass e.g. EPSG:32632") from None
    unit = c.axis_info[0].unit_name if c.axis_info else ""
    if not c.is_projected or unit not in ("metre", "meter"):
        raise MapError(f"--crs {crs!r} is not a projected CRS in metres; pass the UTM zone, e.g. EPSG:32632")
    epsg = c.to_epsg()
    return f"EPSG:{epsg}" if epsg else c.to_string()


def _common_crs(names: list[str], parts: list[np.ndarray]) -> str:
    zones = {}
    for name, latlon in zip(names, parts):
        try:
            zones[name] = utm_crs_for(latlon[:, 0], latlon[:, 1])
        except MapError as e:
            raise MapError(f"{name}: {e}") from None
    if len(set(zones.values())) > 1:
        which = ", ".join(f"{n}: {z}" for n, z in zones.items())
        raise MapError(f"the inputs lie in different UTM zones ({which}); pass --crs EPSG:... to project them into one")
    return next(iter(zones.values()))


def _drop_repeats(xy: np.ndarray) -> np.ndarray:
    keep = np.concatenate([[True], np.hypot(*np.diff(xy, axis=0).T) >= MIN_STEP_M])
    return xy[keep]


def build_map(
    paths: Sequence[str | Path],
    spacing_m: float = 2.0,
    crs: str | None = None,
    route_from: tuple[float, float] | None = None,
    route_to: tuple[float, float] | None = None,
) -> TopoMap:
    """Import click files, project them to one UTM CRS and densify the polyline to ≤ ``spacing_m``.

    Args:
        paths: click files (CSV, GeoJSON, KML/KMZ, GPX, OSM XML), concatenated in this order.
        spacing_m: maximum distance in metres between consecutive vertices of the result.
        crs: projected CRS in metres for the map (e.g. "EPSG:32632"); default: the UTM zone of the points.
        route_from, route_to: (lat, lon) in degrees; for OSM inputs, route the shortest path between the
            graph nodes nearest to them.

    Returns:
        the map: (M, 2) UTM vertices, their WGS84 lat/lon, the CRS and per-file provenance.
    """
    files = [Path(p) for p in paths]
    if not files:
        raise MapError("no click files given; pass at least one CSV, GeoJSON, KML, GPX or OSM file")
    if not (np.isfinite(spacing_m) and spacing_m > 0):
        raise MapError(f"--spacing must be a positive number of metres (got {spacing_m})")
    if (route_from is None) != (route_to is None):
        raise MapError("--from and --to go together; pass both LAT,LON points or neither")
    routed = route_from is not None

    sources, kinds, datas = [], [], []
    for p in files:
        data = read_bytes(p, "a click file (CSV, GeoJSON, KML, GPX or OSM)")
        kinds.append(detect_format(p, data))
        datas.append(data)
        sources.append({"path": p.name, "sha256": hashlib.sha256(data).hexdigest(), "format": kinds[-1]})
    if routed and "osm" not in kinds:
        inputs = ", ".join(p.name for p in files)
        raise MapError(
            f"--from/--to pick a route through OSM ways, but none of the inputs ({inputs}) is an OSM XML file; "
            "drop them or add the .osm export"
        )

    # (name, clicks) in the order the parts are concatenated; routed OSM inputs collapse into one part.
    parts: list[tuple[str, Clicks]] = []
    meta: dict = {}
    osm_graphs: list[OsmGraph] = []
    route_at = 0  # where the route goes in ``parts``: at the first OSM input
    for p, kind, data, src in zip(files, kinds, datas, sources):
        if routed and kind == "osm":
            if not osm_graphs:
                route_at = len(parts)
            osm_graphs.append(parse_osm(p, data))
            continue
        clicks = IMPORTERS[kind](p, data)
        src["format"] = clicks.format
        parts.append((p.name, clicks))
    if routed:
        assert route_from is not None and route_to is not None  # checked above: both or neither
        graph = merge_graphs(osm_graphs)
        clicks = route_between(graph, route_from, route_to)
        parts.insert(route_at, (graph.label, clicks))
        meta.update({"from": list(route_from), "to": list(route_to), "osm_route": clicks.meta})

    names = [n for n, _ in parts]
    if crs is not None:
        crs = resolve_crs(crs)
        latlon = np.concatenate([c.latlon for _, c in parts])
        check_metric_scale(latlon[:, 0], latlon[:, 1], crs, "--crs")
    else:
        crs = _common_crs(names, [c.latlon for _, c in parts])

    pieces = []
    for name, clicks in parts:
        xy = _drop_repeats(wgs84_to_utm(clicks.latlon[:, 0], clicks.latlon[:, 1], crs))
        if len(xy) < 2:
            raise MapError(f"{name} gives only {len(xy)} distinct point; a map needs at least 2, so click more of the route")
        pieces.append(xy)
    xy = densify(_drop_repeats(np.concatenate(pieces)), spacing_m)

    meta = {"tool_version": TOOL_VERSION, **meta}
    return TopoMap(xy=xy, crs=crs, latlon=utm_to_wgs84(xy, crs), spacing_m=float(spacing_m), sources=sources, meta=meta)
