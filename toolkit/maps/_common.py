"""What every click-file importer shares: the parsed result, number and coordinate checks, XML parsing.

Importers are pure functions ``read_x(path, data) -> Clicks`` over the file's bytes (read once, so the
same bytes are hashed for provenance and parsed); :mod:`.build` picks one and projects the result.
"""

from __future__ import annotations

import json
import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import InputFormatError


@dataclass
class Clicks:
    """The vertices one input file contributes, in route order.

    Attributes:
        latlon: (N, 2) float64 WGS84 latitude, longitude in degrees.
        format: short name of the layout that was read ("csv", "csv-hmi", "geojson", "kml", "gpx", "osm"...).
        meta: format-specific facts worth keeping in the map's provenance (e.g. the OSM route's node ids).
    """

    latlon: np.ndarray
    format: str
    meta: dict = field(default_factory=dict)


def parse_number(text: str, path: Path, where: str, what: str) -> float:
    """``text`` as a finite float, else :class:`InputFormatError` naming the file and ``where`` (a line or point)."""
    try:
        value = float(text.strip())
    except (ValueError, AttributeError):
        value = math.nan
    if not math.isfinite(value):
        raise InputFormatError(f"{path.name} {where}: {what} {text!r} is not a number; fix or delete that entry")
    return value


def check_latlon(lat: float, lon: float, path: Path, where: str) -> None:
    """Refuse a point outside the WGS84 range; the usual cause is swapped columns."""
    if abs(lat) > 90.0 or abs(lon) > 180.0:
        raise InputFormatError(
            f"{path.name} {where}: latitude {lat} / longitude {lon} is out of range; are latitude and longitude swapped?"
        )


def finish(points: list[tuple[float, float]], path: Path, fmt: str, what: str, meta: dict | None = None) -> Clicks:
    """Wrap parsed (lat, lon) points; a file that yields none gets a message saying what was looked for."""
    if not points:
        raise InputFormatError(f"{path.name} contains no {what}; export the route again or check the file")
    return Clicks(np.asarray(points, dtype=np.float64).reshape(-1, 2), fmt, meta or {})


def parse_json(data: bytes, path: Path, remedy: str) -> object:
    """JSON text (UTF-8, BOM allowed) → object; a decoding or syntax error names the file, where, and ``remedy``."""
    try:
        return json.loads(data.decode("utf-8-sig"))
    except UnicodeDecodeError as e:
        raise InputFormatError(f"{path.name} is not UTF-8 text (byte {e.start}); {remedy}") from None
    except json.JSONDecodeError as e:
        raise InputFormatError(
            f"{path.name} is not readable JSON (line {e.lineno}, column {e.colno}: {e.msg}); {remedy}"
        ) from None


def parse_xml(data: bytes, path: Path, kind: str) -> ET.Element:
    """Root element of an XML document, with namespaces stripped from every tag.

    The stdlib parser is enough here: it fetches no external entities, and the expat it ships with
    (≥ 2.4.1) refuses entity-expansion bombs.
    """
    try:
        root = ET.fromstring(data)
    except ET.ParseError as e:
        line, col = e.position
        reason = str(e).split(":")[0]
        raise InputFormatError(
            f"{path.name} is not readable {kind} (line {line}, column {col + 1}: {reason}); export it again or repair the file"
        ) from None
    for el in root.iter():
        if isinstance(el.tag, str) and "}" in el.tag:
            el.tag = el.tag.rsplit("}", 1)[1]
    return root
