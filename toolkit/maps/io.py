"""The map file: one GeoJSON FeatureCollection holding one LineString (contract: schemas/map.schema.json).

Coordinates are WGS84 ``[lon, lat]`` rounded to 10 decimals (≈ 11 µm), so a file read back reprojects to
the same UTM vertices within 1 mm and any GIS tool can open it. The UTM CRS, spacing and provenance live in
the feature's properties; reading checks the structure the schema describes, in code, so the toolkit needs
no JSON Schema library at run time.
"""

from __future__ import annotations

import json
import math
import os
import tempfile
from pathlib import Path
from typing import TypeGuard

import numpy as np
from pyproj import CRS
from pyproj.exceptions import CRSError

from ..errors import InputFormatError, MapError, output_error
from ..files import discard, make_parents, remove_made, sha256_file
from ..geo import wgs84_to_utm
from ..version import TOOL_VERSION
from ._common import parse_json
from .topomap import TopoMap

SCHEMA_VERSION = 1
"""Version of the map file layout; bump it when an older reader would misread the new files."""

KIND = "topotraj-map"
COORD_DECIMALS = 10
_DERIVED = ("kind", "schema_version", "crs", "spacing_m", "sources", "points", "length_m")
"""Properties that come from the map's fields; every other property round-trips through ``TopoMap.meta``."""


def map_to_geojson(topomap: TopoMap) -> dict:
    """The map as a GeoJSON FeatureCollection (a plain dict, ready for ``json.dumps``)."""
    south, west, north, east = topomap.bbox_latlon()
    coords = [
        [round(float(lon), COORD_DECIMALS), round(float(lat), COORD_DECIMALS)]
        for lat, lon in np.asarray(topomap.latlon, np.float64)
    ]
    props = {
        "kind": KIND,
        "schema_version": SCHEMA_VERSION,
        "tool_version": TOOL_VERSION,
        **{k: v for k, v in topomap.meta.items() if k not in _DERIVED},
        "crs": topomap.crs,
        "spacing_m": float(topomap.spacing_m),
        "points": len(topomap),
        "length_m": round(topomap.length_m, 3),
        "sources": [dict(s) for s in topomap.sources],
    }
    return {
        "type": "FeatureCollection",
        "bbox": [round(v, COORD_DECIMALS) for v in (west, south, east, north)],
        "features": [{"type": "Feature", "properties": props, "geometry": {"type": "LineString", "coordinates": coords}}],
    }


def _dumps(doc: dict) -> str:
    """Pretty JSON with one position per line: readable, and a small edit gives a small diff."""
    feature = doc["features"][0]
    coords = feature["geometry"]["coordinates"]
    feature["geometry"]["coordinates"] = "@COORDS@"
    text = json.dumps(doc, indent=2, ensure_ascii=False)
    feature["geometry"]["coordinates"] = coords
    pad = " " * 10
    body = ",\n".join(f"{pad}[{lon!r}, {lat!r}]" for lon, lat in coords)
    return text.replace('"@COORDS@"', "[\n" + body + "\n" + " " * 8 + "]") + "\n"


def write_map(topomap: TopoMap, path: str | Path) -> Path:
    """Write ``topomap`` to ``path`` atomically (a temporary file in the same folder, then a rename)."""
    path = Path(path)
    text = _dumps(map_to_geojson(topomap))
    tmp = None
    made: list[Path] = []
    try:
        made = make_parents(path)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)  # mkstemp makes it private; a map is an ordinary file
        os.replace(tmp, path)
    except BaseException as e:
        if tmp is not None:
            discard(tmp)
        remove_made(made)
        if isinstance(e, OSError):
            raise output_error(path, e, "-o") from None
        raise
    return path


def _bad(name: str, what: str) -> InputFormatError:
    return InputFormatError(f"{name} is not a valid topotraj map: {what}; rebuild it with topotraj build-map")


def _is_number(v: object) -> TypeGuard[float]:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def map_from_geojson(doc, name: str = "map") -> TopoMap:
    """A :class:`TopoMap` from a parsed map file; ``name`` is used in messages. Checks what the schema requires."""
    features = doc.get("features") if isinstance(doc, dict) else None
    first = features[0] if isinstance(features, list) and features and isinstance(features[0], dict) else {}
    props = first.get("properties")
    if not isinstance(props, dict) or props.get("kind") != KIND:
        raise InputFormatError(
            f"{name} is not a topotraj map (its feature's properties.kind is not {KIND!r}); "
            "turn it into one with topotraj build-map"
        )
    assert isinstance(features, list)  # props came from features[0]
    if doc.get("type") != "FeatureCollection" or len(features) != 1:
        raise _bad(name, "it must be a FeatureCollection of exactly one Feature")
    version = props.get("schema_version")
    if not isinstance(version, int) or isinstance(version, bool) or version < 1:
        raise _bad(name, f"schema_version {version!r} is not a positive integer")
    if version > SCHEMA_VERSION:
        raise InputFormatError(
            f"{name} has map schema_version {version}, newer than the {SCHEMA_VERSION} this topotraj reads; upgrade topotraj"
        )

    geom = first.get("geometry")
    coords = geom.get("coordinates") if isinstance(geom, dict) and geom.get("type") == "LineString" else None
    if not isinstance(coords, list) or len(coords) < 2:
        raise _bad(name, "its geometry is not a LineString of at least 2 positions")
    for i, pos in enumerate(coords):
        if not (isinstance(pos, list) and len(pos) in (2, 3) and all(_is_number(v) for v in pos)):
            raise _bad(name, f"position {i} ({pos!r}) is not a longitude, latitude pair")
        if abs(pos[0]) > 180 or abs(pos[1]) > 90:
            raise _bad(name, f"position {i} ({pos!r}) is out of range")
    lonlat = np.array([pos[:2] for pos in coords], dtype=np.float64)

    crs = props.get("crs")
    try:
        if not isinstance(crs, str) or not CRS.from_user_input(crs).is_projected:
            raise CRSError("not a projected CRS")
    except CRSError:
        raise _bad(name, f"properties.crs {crs!r} is not a projected CRS") from None
    spacing = props.get("spacing_m")
    if not (_is_number(spacing) and spacing > 0):
        raise _bad(name, f"properties.spacing_m {spacing!r} is not a positive number of metres")
    sources = props.get("sources")
    if not isinstance(sources, list) or not all(
        isinstance(s, dict) and all(isinstance(s.get(k), str) for k in ("path", "sha256", "format")) for s in sources
    ):
        raise _bad(name, "properties.sources is not a list of {path, sha256, format}")

    latlon = lonlat[:, ::-1].copy()
    return TopoMap(
        xy=wgs84_to_utm(latlon[:, 0], latlon[:, 1], crs),
        crs=crs,
        latlon=latlon,
        spacing_m=float(spacing),
        sources=[dict(s) for s in sources],
        meta={k: v for k, v in props.items() if k not in _DERIVED},
    )


def is_map_document(doc: object) -> bool:
    """True for a GeoJSON document written by :func:`write_map` (its feature says ``kind`` = ``topotraj-map``)."""
    features = doc.get("features") if isinstance(doc, dict) and doc.get("type") == "FeatureCollection" else None
    if not features:
        return False
    return isinstance(features[0], dict) and (features[0].get("properties") or {}).get("kind") == KIND


def load_map(path: Path | str, spacing_m: float = 2.0) -> TopoMap:
    """A map for labelling: a topotraj map file, or any click file ``build-map`` reads (built on the fly),
    with its path and SHA-256 in ``meta``."""
    from .build import build_map  # build reads every click format, one of which is this module's

    path = Path(path)
    if not path.exists():
        raise MapError(f"map {path} does not exist; make one with topotraj build-map CLICKS -o map.geojson")
    if path.is_dir():
        raise MapError(f"--map {path} is a folder; pass a map file (build-map output) or a click file")
    topomap = read_map(path) if _looks_like_map_file(path) else build_map([path], spacing_m=spacing_m)
    topomap.meta.update(path=str(path), sha256=sha256_file(path))
    return topomap


def _looks_like_map_file(path: Path) -> bool:
    if path.suffix.lower() not in (".geojson", ".json"):
        return False
    try:
        return is_map_document(json.loads(path.read_text()))
    except (ValueError, UnicodeDecodeError):
        return False


def map_attrs(topomap: TopoMap | None) -> dict | None:
    """The ``map`` attribute of a store: which map labelled it."""
    if topomap is None:
        return None
    return {
        "path": topomap.meta.get("path", ""),
        "sha256": topomap.meta.get("sha256", ""),
        "crs": topomap.crs,
        "spacing_m": topomap.spacing_m,
        "vertices": len(topomap),
        "sources": topomap.sources,
    }


def read_map(path: str | Path) -> TopoMap:
    """Read a map file written by :func:`write_map` (or ``topotraj build-map``)."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise InputFormatError(f"{path} does not exist; build a map first with topotraj build-map") from None
    except OSError as e:
        raise InputFormatError(f"{path} cannot be read ({e.strerror}); check the path and its permissions") from None
    doc = parse_json(data, path, "rebuild it with topotraj build-map")
    return map_from_geojson(doc, path.name)
