"""The topometric map type: a route polyline in UTM with its provenance."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class TopoMap:
    """A rough, human-made route: ordered vertices along the drive, densified to ≤ ``spacing_m``.

    Attributes:
        xy: (M, 2) float64 UTM easting, northing in metres, in drive order.
        crs: UTM CRS of ``xy``, e.g. "EPSG:32632".
        latlon: (M, 2) WGS84 degrees of the same vertices.
        spacing_m: the maximum vertex spacing the map was densified to.
        sources: provenance, one dict per input file: {"path", "sha256", "format"}.
        meta: anything else worth keeping (tool version, OSM from/to, created time).
    """

    xy: np.ndarray
    crs: str
    latlon: np.ndarray
    spacing_m: float
    sources: list[dict] = field(default_factory=list)
    meta: dict = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.xy)

    @property
    def length_m(self) -> float:
        """Length of the route polyline in metres (in the map's CRS)."""
        return float(np.hypot(*np.diff(self.xy, axis=0).T).sum()) if len(self.xy) > 1 else 0.0

    def bbox_latlon(self) -> tuple[float, float, float, float]:
        """(south, west, north, east) WGS84 bounds in degrees: min lat, min lon, max lat, max lon."""
        lat, lon = self.latlon[:, 0], self.latlon[:, 1]
        return float(lat.min()), float(lon.min()), float(lat.max()), float(lon.max())
