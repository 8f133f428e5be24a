"""Click files as KML / KMZ, as Google Earth and Google My Maps export them.

The route is every ``LineString`` (also inside ``MultiGeometry``) and ``gx:Track`` in document order; a file
without lines gives its ``Point`` placemarks in document order instead (ordered clicks). Points next to lines
are taken as markers and ignored; polygons are ignored. Namespaces (KML 2.2, the Google ``gx`` extension,
or none) do not matter. A ``.kmz`` is the zip Google Earth saves; its first ``.kml`` member is read.
"""

from __future__ import annotations

import io
import re
import zipfile
from pathlib import Path

from ..errors import InputFormatError
from ._common import Clicks, check_latlon, finish, parse_number, parse_xml

_COMMA = re.compile(r"\s*,\s*")


def _tuples(text: str, path: Path, where: str) -> list[tuple[float, float]]:
    """KML ``<coordinates>``: whitespace-separated ``lon,lat[,alt]`` tuples."""
    out = []
    for k, tup in enumerate(_COMMA.sub(",", (text or "").strip()).split()):
        fields = tup.split(",")
        if len(fields) < 2:
            raise InputFormatError(f"{path.name} {where} tuple {k}: {tup!r} is not lon,lat[,alt]; fix it")
        lon = parse_number(fields[0], path, f"{where} tuple {k}", "longitude")
        lat = parse_number(fields[1], path, f"{where} tuple {k}", "latitude")
        check_latlon(lat, lon, path, f"{where} tuple {k}")
        out.append((lat, lon))
    return out


def kmz_document(path: Path, data: bytes) -> bytes:
    """The KML bytes inside a KMZ archive (``doc.kml`` by convention, else the first ``.kml`` member)."""
    try:
        with zipfile.ZipFile(io.BytesIO(data)) as z:
            names = [n for n in z.namelist() if n.lower().endswith(".kml")]
            if not names:
                raise InputFormatError(f"{path.name} is a zip without a .kml inside; export the route as KML or KMZ")
            return z.read("doc.kml" if "doc.kml" in names else names[0])
    except zipfile.BadZipFile:
        raise InputFormatError(f"{path.name} is not a readable KMZ (zip) archive; export it again") from None


def read_kml(path: Path, data: bytes) -> Clicks:
    """Parse a KML or KMZ click file (bytes of ``path``) into WGS84 vertices in route order."""
    fmt = "kml"
    if data[:2] == b"PK":
        data, fmt = kmz_document(path, data), "kmz"
    root = parse_xml(data, path, "KML")
    if root.tag != "kml" and root.find(".//Placemark") is None:
        raise InputFormatError(f"{path.name} is XML but not KML (root <{root.tag}>); export the route as KML")

    lines: list[list[tuple[float, float]]] = []
    points: list[tuple[float, float]] = []
    for el in root.iter():
        if el.tag == "LineString":
            lines.append(_tuples(el.findtext("coordinates", ""), path, f"LineString {len(lines)}"))
        elif el.tag == "Track":  # gx:Track: one "lon lat alt" per <gx:coord>
            coords = " ".join(",".join((c.text or "").split()) for c in el.iter("coord"))
            lines.append(_tuples(coords, path, f"gx:Track {len(lines)}"))
        elif el.tag == "Point":
            points.extend(_tuples(el.findtext("coordinates", ""), path, f"Point {len(points)}"))

    route = [p for line in lines for p in line] if lines else points
    return finish(route, path, fmt, "LineString, gx:Track or Point placemark")
