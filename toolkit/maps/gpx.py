"""Click files as GPX 1.0 / 1.1.

The route is, by the first kind the file has: every track point (``trk/trkseg/trkpt``, all tracks and
segments concatenated in order), else every route point (``rte/rtept``), else the waypoints (``wpt``) in
file order. A route planner's export usually has a ``rte``; a recorded drive has a ``trk``.
"""

from __future__ import annotations

from pathlib import Path

from ..errors import InputFormatError
from ._common import Clicks, check_latlon, finish, parse_number, parse_xml


def read_gpx(path: Path, data: bytes) -> Clicks:
    """Parse a GPX click file (bytes of ``path``) into WGS84 vertices in route order."""
    root = parse_xml(data, path, "GPX")
    if root.tag != "gpx":
        raise InputFormatError(f"{path.name} is XML but not GPX (root <{root.tag}>); export the route as GPX")
    for tag in ("trkpt", "rtept", "wpt"):
        elements = list(root.iter(tag))
        if elements:
            break
    points = []
    for i, el in enumerate(elements):
        where = f"{tag} {i}"
        if "lat" not in el.attrib or "lon" not in el.attrib:
            raise InputFormatError(f"{path.name} {where} has no lat/lon attributes; fix or delete that point")
        lat = parse_number(el.attrib["lat"], path, where, "latitude")
        lon = parse_number(el.attrib["lon"], path, where, "longitude")
        check_latlon(lat, lon, path, where)
        points.append((lat, lon))
    return finish(points, path, "gpx", "trkpt, rtept or wpt points")
