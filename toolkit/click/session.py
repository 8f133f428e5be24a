"""What ``topotraj click`` shows and saves, without the web server: the scene of a drive and the save of a route.

Coordinates on the page ("display coordinates", Leaflet's ``[lat, lng]`` order):

- offline (no tiles): Leaflet's ``L.CRS.Simple`` in metres of the drive's UTM CRS relative to ``origin`` (the
  first pose rounded to 100 m, so browsers never handle 7-digit pixel offsets): ``[y − y0, x − x0]``;
- with ``--tiles``: WGS84 ``[lat, lon]`` on Web Mercator (EPSG:3857), as tile servers expect; the LiDAR mosaic
  is then placed by its corners' latitude/longitude (the UTM grid is rotated by the meridian convergence, under
  a degree, so its edges may be off by a few pixels at the far side).

Saving goes through the existing map code: the waypoints are written as a clicks CSV (``lat,lon`` rows, the
layout :mod:`topotraj.toolkit.maps.csv_clicks` reads) and :func:`~topotraj.toolkit.maps.build_map` builds the
map from it in the drive's CRS, densified to ``spacing_m``, exactly as ``build-map clicks.csv`` would.
"""

from __future__ import annotations

import shutil
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..driven import DrivenPath
from ..errors import MapError
from ..geo import douglas_peucker, utm_to_wgs84, wgs84_to_utm
from ..labels.keyframes import select_keyframes
from ..maps import TopoMap, build_map, read_map, write_map
from .mosaic import Mosaic

EDIT_TOLERANCE_M = 0.25
"""An existing map opened for editing keeps the vertices Douglas–Peucker needs at this tolerance (m): the
clicks a person would have placed; saving densifies them again, so the route moves by at most this much."""

TRACK_STEP_M = 1.0
"""The drive is shown with one vertex per metre of travel (a long drive's every pose would be slow to draw)."""


@dataclass
class ClickSession:
    """One run of ``topotraj click``: the drive, the optional mosaic and map, where to save.

    Attributes:
        driven: the drive (its CRS is the map's).
        output: the map file Save writes.
        spacing_m: densification of the saved map (build-map's ``--spacing``).
        clicks_csv: where Save also writes the clicks, or None.
        mosaic: the LiDAR mosaic, or None (a recording that is not a store, or a store without LiDAR).
        start: (W, 2) UTM waypoints to start from (an existing map's, thinned), or None.
        tiles: (URL template, attribution) of background tiles, or None (offline).
    """

    driven: DrivenPath
    output: Path
    spacing_m: float = 2.0
    clicks_csv: Path | None = None
    mosaic: Mosaic | None = None
    start: np.ndarray | None = None
    tiles: tuple[str, str] | None = None
    saves: list[dict] = field(default_factory=list)

    @property
    def crs(self) -> str:
        return self.driven.crs

    @property
    def origin(self) -> np.ndarray:
        return np.round(self.driven.xy[0] / 100.0) * 100.0

    # -- coordinates ---------------------------------------------------------------------------------
    def to_display(self, xy: np.ndarray) -> np.ndarray:
        """UTM (N, 2) → display ``[a, b]`` (N, 2): ``[y − y0, x − x0]`` offline, ``[lat, lon]`` with tiles."""
        xy = np.asarray(xy, np.float64).reshape(-1, 2)
        if self.tiles is not None:
            return utm_to_wgs84(xy, self.crs)
        return (xy - self.origin)[:, ::-1]

    def from_display(self, ab: np.ndarray) -> np.ndarray:
        """Display ``[a, b]`` (N, 2) → UTM (N, 2); the inverse of :meth:`to_display`."""
        ab = np.asarray(ab, np.float64).reshape(-1, 2)
        if self.tiles is not None:
            return wgs84_to_utm(ab[:, 0], ab[:, 1], self.crs)
        return ab[:, ::-1] + self.origin

    # -- what the page gets -----------------------------------------------------------------------------
    def scene(self, mosaic_url: str | None) -> dict:
        """The page's data (JSON): drive, keyframes, starting waypoints, mosaic bounds, tiles, names."""
        d = self.driven
        shown = select_keyframes(d.xy, TRACK_STEP_M)
        if shown[-1] != len(d) - 1:
            shown = np.append(shown, len(d) - 1)

        def r(a: np.ndarray) -> list:
            return np.round(a, 8 if self.tiles is not None else 3).tolist()

        mosaic = None
        if self.mosaic is not None and mosaic_url is not None:
            m = self.mosaic
            sw, ne = self.to_display(np.array([[m.west, m.south], [m.east, m.north]]))
            mosaic = {"url": mosaic_url, "bounds": [r(sw), r(ne)], "pixel_m": m.pixel_m, "keyframes": m.keyframes}
        return {
            "name": d.name,
            "kind": d.kind,
            "crs": self.crs,
            "mode": "tiles" if self.tiles is not None else "simple",
            "origin": self.origin.tolist(),
            "track": r(self.to_display(d.xy[shown])),
            "keyframes": r(self.to_display(d.xy[d.keyframes])),
            "waypoints": [] if self.start is None else r(self.to_display(self.start)),
            "mosaic": mosaic,
            "tiles": None if self.tiles is None else {"url": self.tiles[0], "attribution": self.tiles[1]},
            "spacing_m": self.spacing_m,
            "output": self.output.name,
            "clicks_csv": None if self.clicks_csv is None else self.clicks_csv.name,
        }

    # -- saving --------------------------------------------------------------------------------------------
    def save(self, waypoints_display: list) -> dict:
        """Write the map (and the clicks CSV when asked) from the page's waypoints; a summary for the page."""
        try:
            ab = np.asarray(waypoints_display, np.float64).reshape(-1, 2)
        except (TypeError, ValueError):
            raise MapError("the page sent waypoints that are not [a, b] number pairs; reload it") from None
        if len(ab) < 2 or not np.isfinite(ab).all():
            raise MapError(f"a map needs at least 2 waypoints (the route has {len(ab)}); click more of the route")
        latlon = utm_to_wgs84(self.from_display(ab), self.crs)
        text = "lat,lon\n" + "".join(f"{lat:.10f},{lon:.10f}\n" for lat, lon in latlon)
        self.output.parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=".topotraj-click-", dir=self.output.parent))
        try:
            csv = tmp / (self.clicks_csv.name if self.clicks_csv is not None else f"{self.output.stem}.clicks.csv")
            csv.write_text(text, encoding="utf-8")
            topomap: TopoMap = build_map([csv], spacing_m=self.spacing_m, crs=self.crs)
            topomap.meta["clicked_over"] = {"drive": self.driven.name, "kind": self.driven.kind, "waypoints": len(ab)}
            write_map(topomap, self.output)
            if self.clicks_csv is not None:
                self.clicks_csv.parent.mkdir(parents=True, exist_ok=True)
                shutil.move(str(csv), self.clicks_csv)
        finally:
            shutil.rmtree(tmp, ignore_errors=True)
        summary = {
            "output": str(self.output),
            "clicks_csv": None if self.clicks_csv is None else str(self.clicks_csv),
            "waypoints": len(ab),
            "points": len(topomap),
            "length_m": round(topomap.length_m, 2),
        }
        self.saves.append(summary)
        return summary


def start_waypoints(map_path: Path, crs: str) -> np.ndarray:
    """An existing map's vertices in ``crs``, thinned by Douglas–Peucker at :data:`EDIT_TOLERANCE_M`."""
    m = read_map(map_path)
    xy = m.xy if m.crs == crs else wgs84_to_utm(m.latlon[:, 0], m.latlon[:, 1], crs)
    return xy[douglas_peucker(xy, EDIT_TOLERANCE_M)]
