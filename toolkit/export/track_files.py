"""A driven path as a file map tools open: GPX 1.1, GeoJSON (RFC 7946), KML 2.2 or CSV.

Each file holds the path (every pose, in time order) and the keyframes, so a person can click a route over it
in Google My Maps, JOSM, QGIS or a satellite viewer. The layouts are the plain ones those tools read, and the
ones topotraj's own click importers read back (the path, not the keyframes, is what they take as the route):

- GPX 1.1: one ``trk``/``trkseg`` of ``trkpt`` (with ``ele`` and ``time`` where known); keyframes as ``wpt``,
  which GPX puts before tracks.
- GeoJSON: a FeatureCollection of a ``LineString`` (the path) and a ``MultiPoint`` (keyframes); positions are
  ``[lon, lat]`` WGS84, as RFC 7946 demands.
- KML 2.2: a Placemark with the path's ``LineString`` and one with a ``MultiGeometry`` of keyframe ``Point``.
- CSV: ``t_s,lat,lon,alt_m,keyframe`` per pose (``t_s`` empty where the source has no times).

Times are written as recorded (KITTI's are local wall-clock time read as UTC). Degrees have 9 decimals (≈ 0.1 mm).
Files are written atomically (a temporary file in the same folder, then a rename).
"""

from __future__ import annotations

import json
import os
import tempfile
from datetime import datetime, timezone
from pathlib import Path
from xml.sax.saxutils import escape, quoteattr

import numpy as np

from ..driven import DrivenPath
from ..errors import InputFormatError
from ..version import TOOL_VERSION

FORMATS = {".gpx": "gpx", ".geojson": "geojson", ".json": "geojson", ".kml": "kml", ".csv": "csv"}
DECIMALS = 9
GPX_NS = "http://www.topografix.com/GPX/1/1"
KML_NS = "http://www.opengis.net/kml/2.2"


def track_format(path: Path) -> str:
    """The format an output path's extension names; one line naming the choices otherwise."""
    fmt = FORMATS.get(path.suffix.lower())
    if fmt is None:
        raise InputFormatError(f"{path.name}: unknown track format {path.suffix or '(none)'!r}; use .gpx, .geojson, .kml or .csv")
    return fmt


def _deg(v: float) -> str:
    return f"{v:.{DECIMALS}f}"


def _iso(t_ns: int) -> str:
    t = datetime.fromtimestamp(t_ns // 1_000_000_000, tz=timezone.utc)
    return t.strftime("%Y-%m-%dT%H:%M:%S") + f".{(t_ns % 1_000_000_000) // 1_000_000:03d}Z"


def _alt(d: DrivenPath, i: int) -> float | None:
    if d.alt_m is None or not np.isfinite(d.alt_m[i]):
        return None
    return float(d.alt_m[i])


def to_gpx(d: DrivenPath) -> str:
    """GPX 1.1 text: keyframes as ``wpt``, the path as one track segment."""
    out = [
        '<?xml version="1.0" encoding="UTF-8"?>',
        f'<gpx version="1.1" creator={quoteattr("topotraj " + TOOL_VERSION)} xmlns="{GPX_NS}">',
        f"  <metadata><name>{escape(d.name)}</name><desc>{escape(f'driven path, {len(d)} poses, {d.crs}')}</desc></metadata>",
    ]

    def point(tag: str, i: int, name: str | None = None) -> str:
        lat, lon = d.latlon[i]
        inner = ""
        alt = _alt(d, i)
        if alt is not None:
            inner += f"<ele>{alt:.3f}</ele>"
        if d.t_ns is not None:
            inner += f"<time>{_iso(int(d.t_ns[i]))}</time>"
        if name is not None:
            inner += f"<name>{escape(name)}</name>"
        return f'<{tag} lat="{_deg(lat)}" lon="{_deg(lon)}">{inner}</{tag}>'

    out += ["  " + point("wpt", int(i), f"keyframe {k}") for k, i in enumerate(d.keyframes)]
    out.append(f"  <trk><name>{escape(d.name)}</name><trkseg>")
    out += ["    " + point("trkpt", i) for i in range(len(d))]
    out += ["  </trkseg></trk>", "</gpx>", ""]
    return "\n".join(out)


def to_geojson(d: DrivenPath) -> dict:
    """GeoJSON FeatureCollection (RFC 7946: WGS84, ``[lon, lat]``): the path and the keyframes."""

    def pos(i: int) -> list[float]:
        lat, lon = d.latlon[i]
        return [round(float(lon), DECIMALS), round(float(lat), DECIMALS)]

    lon, lat = d.latlon[:, 1], d.latlon[:, 0]
    props = {"name": d.name, "kind": "topotraj-track", "source": d.kind, "crs": d.crs, "poses": len(d)}
    if d.t_ns is not None:
        props["start_time"] = _iso(int(d.t_ns[0]))
        props["end_time"] = _iso(int(d.t_ns[-1]))
    return {
        "type": "FeatureCollection",
        "bbox": [round(float(v), DECIMALS) for v in (lon.min(), lat.min(), lon.max(), lat.max())],
        "features": [
            {
                "type": "Feature",
                "properties": props,
                "geometry": {"type": "LineString", "coordinates": [pos(i) for i in range(len(d))]},
            },
            {
                "type": "Feature",
                "properties": {"name": "keyframes", "kind": "topotraj-keyframes", "count": len(d.keyframes)},
                "geometry": {"type": "MultiPoint", "coordinates": [pos(int(i)) for i in d.keyframes]},
            },
        ],
    }


def to_kml(d: DrivenPath) -> str:
    """KML 2.2 text: the path as a LineString placemark, the keyframes as a MultiGeometry of points."""

    def tup(i: int) -> str:
        lat, lon = d.latlon[i]
        return f"{_deg(lon)},{_deg(lat)}"

    line = " ".join(tup(i) for i in range(len(d)))
    points = "".join(f"<Point><coordinates>{tup(int(i))}</coordinates></Point>" for i in d.keyframes)
    return "\n".join(
        [
            '<?xml version="1.0" encoding="UTF-8"?>',
            f'<kml xmlns="{KML_NS}">',
            f"<Document><name>{escape(d.name)}</name>",
            '<Style id="path"><LineStyle><color>ff0000ff</color><width>3</width></LineStyle></Style>',
            f"<Placemark><name>{escape(d.name)}</name><styleUrl>#path</styleUrl>"
            f"<LineString><tessellate>1</tessellate><coordinates>{line}</coordinates></LineString></Placemark>",
            f"<Placemark><name>keyframes</name><MultiGeometry>{points}</MultiGeometry></Placemark>",
            "</Document>",
            "</kml>",
            "",
        ]
    )


def to_csv(d: DrivenPath) -> str:
    """CSV text ``t_s,lat,lon,alt_m,keyframe``, one row per pose."""
    is_kf = np.zeros(len(d), bool)
    is_kf[d.keyframes] = True
    rows = ["t_s,lat,lon,alt_m,keyframe"]
    for i in range(len(d)):
        lat, lon = d.latlon[i]
        t = f"{int(d.t_ns[i]) / 1e9:.6f}" if d.t_ns is not None else ""
        alt = _alt(d, i)
        rows.append(f"{t},{_deg(lat)},{_deg(lon)},{'' if alt is None else f'{alt:.3f}'},{int(is_kf[i])}")
    return "\n".join(rows) + "\n"


def write_atomic(path: Path, text: str) -> Path:
    """Write ``text`` to ``path`` through a temporary file in the same folder and a rename."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(text)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def write_track(d: DrivenPath, path: Path | str) -> Path:
    """Write the driven path ``d`` to ``path`` in the format its extension names (.gpx, .geojson, .kml, .csv)."""
    path = Path(path)
    fmt = track_format(path)
    if fmt == "gpx":
        text = to_gpx(d)
    elif fmt == "geojson":
        text = json.dumps(to_geojson(d), indent=1) + "\n"
    elif fmt == "kml":
        text = to_kml(d)
    else:
        text = to_csv(d)
    return write_atomic(path, text)
