"""A virtual person clicking a drive's route on satellite imagery: sparse, noisy vertices, written as files.

The clicks follow the road centre under the drive (``World.drive_centreline`` or ``Drive.centreline``):

1. vertices where the road bends (Douglas–Peucker, ``bend_tolerance_m``) and at intersections;
2. extra vertices every 50–150 m on long straights;
3. each vertex moved by metres-level noise: one map-wide offset (imagery misregistration) plus a
   per-click error.

Writers: the reference ``*_hmi.csv`` layout (``0.0,lat,lon,0.0,0.0``, densified to ≤ 2 m with equal
parts per edge, exactly as the reference files in ``shared/data/kitti-topometric``), GeoJSON (one WGS84
``LineString`` of the clicked vertices) and KML (a ``Placemark`` with a ``LineString``), which
``topotraj build-map`` reads back.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from itertools import pairwise
from pathlib import Path
from xml.sax.saxutils import escape

import numpy as np

from ..geo import arc_length, densify, douglas_peucker, interpolate_at, utm_to_wgs84


@dataclass
class Clicks:
    """Clicked vertices of a route.

    Attributes:
        xy: (K, 2) UTM easting, northing (m), in drive order.
        latlon: (K, 2) WGS84 degrees of the same vertices.
        crs: the UTM CRS of ``xy``.
    """

    xy: np.ndarray
    latlon: np.ndarray
    crs: str


def click_route(
    centreline: np.ndarray,
    seed: int,
    junctions: np.ndarray | None = None,
    bend_tolerance_m: float = 0.8,
    straight_spacing_m: tuple[float, float] = (50.0, 150.0),
    offset_sigma_m: float = 0.8,
    click_sigma_m: float = 1.0,
) -> np.ndarray:
    """Sparse noisy clicks (K, 2) along ``centreline`` (M, 2), same frame, in order.

    ``junctions`` (J, 2+) intersections (x, y, …): the point of the route nearest to each one within 10 m
    becomes a vertex. Noise: a map-wide offset ~ N(0, offset_sigma²) per axis plus N(0, click_sigma²) per
    click.
    """
    rng = np.random.default_rng([seed, 505])
    c = np.asarray(centreline, np.float64)
    keep = np.concatenate([[True], np.hypot(*np.diff(c, axis=0).T) > 1e-6])
    c = c[keep]
    s_c = arc_length(c)
    # Smooth small jumps (where the drive joins a road laid earlier) before looking for bends.
    s = np.arange(0.0, s_c[-1], 1.0)
    s = np.append(s, s_c[-1])
    line = interpolate_at(c, s)
    k = 7
    if len(line) > 2 * k:
        pad = np.pad(line, ((k, k), (0, 0)), mode="edge")
        ker = np.ones(2 * k + 1) / (2 * k + 1)
        sm = np.column_stack([np.convolve(pad[:, 0], ker, "valid"), np.convolve(pad[:, 1], ker, "valid")])
        sm[0], sm[-1] = line[0], line[-1]
        line = sm
    picked: set[int] = set(douglas_peucker(line, bend_tolerance_m).tolist())
    if junctions is not None and len(junctions):
        for j in np.asarray(junctions)[:, :2]:
            d = np.hypot(*(line - j).T)
            near = np.flatnonzero(d < 10.0)
            if len(near):
                # every separate pass by this junction gets a click
                runs = np.split(near, np.flatnonzero(np.diff(near) > 20) + 1)
                for r in runs:
                    picked.add(int(r[np.argmin(d[r])]))
    idx = sorted(picked)
    # Drop clicks closer than 4 m to the previous one (a person would not click twice there).
    pruned = [idx[0]]
    for i in idx[1:]:
        if s[i] - s[pruned[-1]] >= 4.0 or i == idx[-1]:
            pruned.append(i)
    idx = pruned
    # Long straights get a click every 50–150 m.
    out_s = [s[idx[0]]]
    for a, b in pairwise(idx):
        pos = s[a]
        while s[b] - pos > straight_spacing_m[1]:
            pos += rng.uniform(*straight_spacing_m)
            if s[b] - pos < 20.0:
                break
            out_s.append(pos)
        out_s.append(s[b])
    verts = interpolate_at(line, np.array(out_s))
    noise = rng.normal(0, offset_sigma_m, 2)[None, :] + rng.normal(0, click_sigma_m, verts.shape)
    return verts + noise


def clicks_for_world(world, seed: int | None = None, **kwargs) -> Clicks:
    """Clicks along a world's drive (its road centre in drive order), in UTM and WGS84."""
    local = click_route(world.drive_centreline, world.seed if seed is None else seed, world.junctions, **kwargs)
    xy = local + world.origin_xy
    return Clicks(xy=xy, latlon=utm_to_wgs84(xy, world.crs), crs=world.crs)


def write_hmi_csv(path: Path | str, clicks: Clicks, max_step_m: float = 2.0) -> Path:
    """The reference ``*_hmi.csv``: ``0.0,lat,lon,0.0,0.0`` per line, edges cut into equal parts ≤ ``max_step_m``."""
    path = Path(path)
    dense = densify(clicks.xy, max_step_m)
    ll = utm_to_wgs84(dense, clicks.crs)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("".join(f"0.0,{lat:.10f},{lon:.10f},0.0,0.0\n" for lat, lon in ll))
    return path


def write_geojson(path: Path | str, clicks: Clicks, name: str = "clicked route") -> Path:
    """A GeoJSON FeatureCollection with one LineString of the clicked vertices ([lon, lat], WGS84)."""
    path = Path(path)
    doc = {
        "type": "FeatureCollection",
        "features": [
            {
                "type": "Feature",
                "properties": {"name": name, "source": "topotraj synthetic clicker"},
                "geometry": {"type": "LineString", "coordinates": [[round(lon, 9), round(lat, 9)] for lat, lon in clicks.latlon]},
            }
        ],
    }
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(doc, indent=1) + "\n")
    return path


def write_kml(path: Path | str, clicks: Clicks, name: str = "clicked route") -> Path:
    """A KML document with one Placemark/LineString (``lon,lat,0`` tuples), as Google Earth / My Maps export."""
    path = Path(path)
    coords = " ".join(f"{lon:.9f},{lat:.9f},0" for lat, lon in clicks.latlon)
    doc = (
        '<?xml version="1.0" encoding="UTF-8"?>\n'
        '<kml xmlns="http://www.opengis.net/kml/2.2">\n<Document>\n'
        f"<name>{escape(name)}</name>\n<Placemark>\n<name>{escape(name)}</name>\n"
        f"<LineString>\n<tessellate>1</tessellate>\n<coordinates>{coords}</coordinates>\n</LineString>\n"
        "</Placemark>\n</Document>\n</kml>\n"
    )
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(doc)
    return path
