"""Click files as GeoJSON (RFC 7946: WGS84 ``[lon, lat(, alt)]`` positions).

Accepted: a FeatureCollection, a Feature, or a bare geometry. The route is every LineString and
MultiLineString (its parts concatenated in order) in document order; a file without lines gives its
Point / MultiPoint geometries in document order instead (ordered clicks). Points next to lines are taken
as annotations (start/end markers) and ignored. A topotraj map file is read the same way.
"""

from __future__ import annotations

from pathlib import Path

from ..errors import InputFormatError
from ._common import Clicks, check_latlon, finish, parse_json, parse_number
from .io import is_map_document

_WGS84_NAMES = ("CRS84", "EPSG:4326", "EPSG::4326")


def _geometries(obj, path: Path):
    """Yield every geometry object in document order."""
    if not isinstance(obj, dict):
        return
    kind = obj.get("type")
    if kind == "FeatureCollection":
        features = obj.get("features")
        if not isinstance(features, list):
            raise InputFormatError(f"{path.name} is a FeatureCollection without a 'features' list; export it again")
        for f in features:
            yield from _geometries(f, path)
    elif kind == "Feature":
        yield from _geometries(obj.get("geometry"), path)
    elif kind == "GeometryCollection":
        for g in obj.get("geometries") or []:
            yield from _geometries(g, path)
    elif isinstance(kind, str):
        yield obj


def _position(pos, path: Path, where: str) -> tuple[float, float]:
    if not isinstance(pos, (list, tuple)) or len(pos) < 2:
        raise InputFormatError(f"{path.name} {where}: position {pos!r} is not a longitude, latitude pair; fix it")
    lon = parse_number(str(pos[0]), path, where, "longitude")
    lat = parse_number(str(pos[1]), path, where, "latitude")
    check_latlon(lat, lon, path, where)
    return lat, lon


def read_geojson(path: Path, data: bytes) -> Clicks:
    """Parse a GeoJSON click file (bytes of ``path``) into WGS84 vertices in route order."""
    obj = parse_json(data, path, "export it again as UTF-8 GeoJSON or repair the file")
    if not isinstance(obj, dict) or not isinstance(obj.get("type"), str):
        raise InputFormatError(f"{path.name} is JSON but not GeoJSON (no top-level 'type'); export it as GeoJSON")

    crs = obj.get("crs")  # the pre-RFC 7946 "crs" member; anything but WGS84 would be misread as lon/lat
    if isinstance(crs, dict):
        name = str((crs.get("properties") or {}).get("name", ""))
        if name and not name.upper().endswith(_WGS84_NAMES):
            raise InputFormatError(
                f"{path.name} declares coordinates in {name}; export it in WGS84 longitude/latitude (RFC 7946)"
            )

    lines, points = [], []
    for geom in _geometries(obj, path):
        kind, coords = geom.get("type"), geom.get("coordinates")
        if kind == "LineString":
            lines.append(coords)
        elif kind == "MultiLineString":
            lines.extend(coords or [])
        elif kind == "Point":
            points.append([coords])
        elif kind == "MultiPoint":
            points.append(coords)

    parts, what = (lines, "line") if lines else (points, "point")
    out: list[tuple[float, float]] = []
    for i, part in enumerate(parts):
        if not isinstance(part, list):
            raise InputFormatError(f"{path.name} {what} {i}: 'coordinates' is not a list of positions; fix it")
        for j, pos in enumerate(part):
            where = f"{what} {i} position {j}" if what == "line" else f"point {len(out)}"
            out.append(_position(pos, path, where))
    fmt = "topotraj-map" if is_map_document(obj) else "geojson"
    return finish(out, path, fmt, "LineString, MultiLineString or Point geometry")
