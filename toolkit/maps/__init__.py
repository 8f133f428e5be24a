"""Topometric maps: import clicked routes (CSV, GeoJSON, KML/KMZ, GPX, OSM XML), densify, read and write.

from topotraj.toolkit.maps import build_map, write_map, read_map
m = build_map(["clicks.kml"], spacing_m=2.0)   # TopoMap in UTM
write_map(m, "map.geojson"); read_map("map.geojson")
"""

from .build import build_map, detect_format, parse_latlon
from .io import SCHEMA_VERSION, map_from_geojson, map_to_geojson, read_map, write_map
from .topomap import TopoMap

__all__ = [
    "SCHEMA_VERSION",
    "TopoMap",
    "build_map",
    "detect_format",
    "map_from_geojson",
    "map_to_geojson",
    "parse_latlon",
    "read_map",
    "write_map",
]
