"""Geography and frames: WGS84 ↔ UTM (pyproj), world ↔ ego, polyline tools.

Conventions (SPEC §2):
- world: UTM easting/northing, metres; the zone comes from the data unless an EPSG code is given;
- yaw ``yaw_rad``: INS heading, 0 = east, counter-clockwise positive (KITTI oxts ``yaw``);
- ego: origin at the vehicle, x = right, y = forward, metres.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np
from pyproj import CRS, Transformer

from .errors import MapError

WGS84 = "EPSG:4326"


# -- UTM ---------------------------------------------------------------------------------------
def utm_epsg_for(lat_deg: float, lon_deg: float) -> int:
    """EPSG code of the WGS84 / UTM zone that contains (lat, lon): 326zz north, 327zz south."""
    if not (-90.0 <= lat_deg <= 90.0 and -180.0 <= lon_deg <= 180.0):
        raise MapError(f"latitude {lat_deg} / longitude {lon_deg} is outside the valid range")
    zone = int((lon_deg + 180.0) // 6.0) % 60 + 1
    # Norway and Svalbard exceptions of the UTM grid.
    if 56.0 <= lat_deg < 64.0 and 3.0 <= lon_deg < 12.0:
        zone = 32
    elif 72.0 <= lat_deg < 84.0 and lon_deg >= 0.0:
        if lon_deg < 9.0:
            zone = 31
        elif lon_deg < 21.0:
            zone = 33
        elif lon_deg < 33.0:
            zone = 35
        elif lon_deg < 42.0:
            zone = 37
    return (32600 if lat_deg >= 0 else 32700) + zone


def utm_crs_for(lat_deg: np.ndarray, lon_deg: np.ndarray) -> str:
    """ "EPSG:326zz" for a set of points; all must fall in one zone, else :class:`MapError`."""
    lat = np.atleast_1d(np.asarray(lat_deg, dtype=np.float64))
    lon = np.atleast_1d(np.asarray(lon_deg, dtype=np.float64))
    bad = ~((np.abs(lat) <= 90.0) & (np.abs(lon) <= 180.0))
    if bad.any():
        i = int(np.argmax(bad))
        raise MapError(
            f"point {i} has latitude {lat[i]} / longitude {lon[i]}, outside the valid range; are latitude and longitude swapped?"
        )
    # Zone borders (incl. the Norway/Svalbard exceptions) lie on whole degrees, so one point per
    # 1°×1° cell decides the zone of every point in that cell.
    cells, first = np.unique(np.stack([np.floor(lat), np.floor(lon)], axis=1), axis=0, return_index=True)
    codes = {utm_epsg_for(float(lat[i]), float(lon[i])) for i in first}
    if len(codes) > 1:
        zones = ", ".join(f"EPSG:{c}" for c in sorted(codes))
        raise MapError(f"points span several UTM zones ({zones}); pass --crs EPSG:... to project them into one")
    return f"EPSG:{codes.pop()}"


@lru_cache(maxsize=32)
def _transformer(src: str, dst: str) -> Transformer:
    return Transformer.from_crs(CRS.from_user_input(src), CRS.from_user_input(dst), always_xy=True)


MAX_SCALE_ERROR = 0.005
"""Largest accepted deviation of a CRS's point scale factor from 1 where the data lies. Every distance in
topotraj (map spacing, keyframe spacing, horizons, the BEV's metres) is taken in the CRS's plane units as
metres on the ground, so a CRS that stretches them changes every label: Web Mercator (EPSG:3857) by
1/cos(latitude), 1.52 at KITTI's 49° N. 0.5 % is 0.1 m over a 20 m horizon, under one 0.16 m BEV cell;
UTM stays within 0.1 % inside its zone and is 0.25 % off one zone over at 49° N."""

SCALE_SAMPLES = 64
"""Points of the data at which the scale factor is evaluated (evenly spaced, plus the extreme ones)."""


@lru_cache(maxsize=32)
def _proj(crs: str):
    from pyproj import Proj

    return Proj(CRS.from_user_input(crs))


def check_metric_scale(lat_deg: np.ndarray, lon_deg: np.ndarray, crs: str, what: str = "CRS") -> None:
    """Refuse ``crs`` (:class:`MapError`, one line starting with ``what``, e.g. "--crs") where its scale
    factor (pyproj ``Factors``: along the meridian and the parallel) is farther than
    :data:`MAX_SCALE_ERROR` from 1 at the given points, or where it is not a projected CRS in metres.

    Refusing, rather than measuring lengths on the ellipsoid (pyproj ``Geod``), because a true length
    would fix only the number printed: the map's vertices, the keyframes and every label would still be
    spaced in the CRS's stretched units."""
    c = CRS.from_user_input(crs)
    unit = c.axis_info[0].unit_name if c.axis_info else ""
    if not c.is_projected or unit not in ("metre", "meter"):
        raise MapError(f"{what} {crs} is not a projected CRS in metres; pass the UTM zone of the data, e.g. EPSG:32632")
    lat, lon = np.ravel(np.asarray(lat_deg, np.float64)), np.ravel(np.asarray(lon_deg, np.float64))
    ok = np.isfinite(lat) & np.isfinite(lon)
    lat, lon = lat[ok], lon[ok]
    if len(lat) == 0:
        return
    pick = np.unique(
        np.r_[
            np.linspace(0, len(lat) - 1, min(SCALE_SAMPLES, len(lat))).astype(int),
            [np.argmin(lat), np.argmax(lat), np.argmin(lon), np.argmax(lon)],
        ]
    )
    f = _proj(crs).get_factors(lon[pick], lat[pick], errcheck=False)
    k = np.stack([np.asarray(f.meridional_scale, np.float64), np.asarray(f.parallel_scale, np.float64)], axis=1)
    err = np.where(np.isfinite(k), np.abs(k - 1.0), np.inf).max(axis=1)
    worst = int(np.argmax(err))
    if err[worst] > MAX_SCALE_ERROR:
        i = pick[worst]
        scale = k[worst][np.argmax(np.abs(k[worst] - 1.0))]
        utm = utm_epsg_for(float(lat[i]), float(lon[i]))
        raise MapError(
            f"{what} {crs} scales distances by {scale:.3f} at lat {lat[i]:.4f}, lon {lon[i]:.4f} (more than "
            f"{100 * MAX_SCALE_ERROR:g} % off true metres), and topotraj measures every distance in its units; "
            f"pass a CRS true to scale there, e.g. the UTM zone EPSG:{utm}"
        )


def wgs84_to_utm(lat_deg: np.ndarray, lon_deg: np.ndarray, crs: str) -> np.ndarray:
    """(N,) lat, lon in degrees → (N, 2) easting, northing in metres of ``crs``; a CRS that is not true
    to scale at these points is refused (:func:`check_metric_scale`)."""
    check_metric_scale(lat_deg, lon_deg, crs)
    x, y = _transformer(WGS84, crs).transform(np.asarray(lon_deg, np.float64), np.asarray(lat_deg, np.float64))
    return np.stack([np.asarray(x, np.float64), np.asarray(y, np.float64)], axis=-1)


def utm_to_wgs84(xy: np.ndarray, crs: str) -> np.ndarray:
    """(N, 2) easting, northing of ``crs`` → (N, 2) lat, lon in degrees."""
    xy = np.asarray(xy, np.float64)
    lon, lat = _transformer(crs, WGS84).transform(xy[..., 0], xy[..., 1])
    return np.stack([np.asarray(lat, np.float64), np.asarray(lon, np.float64)], axis=-1)


# -- world <-> ego ----------------------------------------------------------------------------
def world_to_ego(xy: np.ndarray, pose: np.ndarray) -> np.ndarray:
    """World points (..., 2) → ego frame (..., 2) of ``pose`` = (x, y, yaw_rad).

    Forward f = (cos ψ, sin ψ), right r = (sin ψ, −cos ψ); ego = (d·r, d·f) with d = p − pose.
    """
    xy = np.asarray(xy, np.float64)
    dx = xy[..., 0] - pose[0]
    dy = xy[..., 1] - pose[1]
    c, s = np.cos(pose[2]), np.sin(pose[2])
    return np.stack([dx * s - dy * c, dx * c + dy * s], axis=-1)


def ego_to_world(ego: np.ndarray, pose: np.ndarray) -> np.ndarray:
    """Inverse of :func:`world_to_ego`: ego points (..., 2) → world (..., 2)."""
    ego = np.asarray(ego, np.float64)
    c, s = np.cos(pose[2]), np.sin(pose[2])
    x = pose[0] + ego[..., 0] * s + ego[..., 1] * c
    y = pose[1] - ego[..., 0] * c + ego[..., 1] * s
    return np.stack([x, y], axis=-1)


def track_heading(xy: np.ndarray) -> np.ndarray:
    """Heading (N,) in rad (0 = east, CCW) from a track (N, 2): direction to the next point, last repeated.

    Used where a recording has no INS yaw. Stationary steps inherit the previous heading.
    """
    xy = np.asarray(xy, np.float64)
    n = len(xy)
    if n < 2:
        return np.zeros(n)
    d = np.diff(xy, axis=0)
    yaw = np.arctan2(d[:, 1], d[:, 0])
    moving = np.hypot(d[:, 0], d[:, 1]) > 1e-6
    if moving.any():
        idx = np.where(moving, np.arange(len(d)), -1)
        idx = np.maximum.accumulate(idx)
        first = int(np.argmax(moving))
        idx[idx < 0] = first
        yaw = yaw[idx]
    return np.append(yaw, yaw[-1])


def wrap_angle(a: np.ndarray) -> np.ndarray:
    """Angles wrapped to (−π, π]."""
    return np.angle(np.exp(1j * np.asarray(a)))


# -- polylines --------------------------------------------------------------------------------
def arc_length(poly: np.ndarray) -> np.ndarray:
    """Cumulative arc length (N,) in metres of a polyline (N, 2); starts at 0."""
    poly = np.asarray(poly, np.float64)
    if len(poly) == 0:
        return np.zeros(0)
    seg = np.hypot(*np.diff(poly, axis=0).T)
    return np.concatenate([[0.0], np.cumsum(seg)])


def interpolate_at(poly: np.ndarray, s: np.ndarray) -> np.ndarray:
    """Points (M, 2) at arc lengths ``s`` (M,) along ``poly`` (N, 2); ``s`` outside [0, L] clamps to the ends."""
    poly = np.asarray(poly, np.float64)
    cum = arc_length(poly)
    keep = np.concatenate([[True], np.diff(cum) > 0])  # drop repeated vertices so np.interp sees increasing s
    cum, poly = cum[keep], poly[keep]
    return np.stack([np.interp(s, cum, poly[:, 0]), np.interp(s, cum, poly[:, 1])], axis=-1)


def resample(poly: np.ndarray, step_m: float, start_m: float = 0.0, count: int | None = None) -> np.ndarray:
    """Points every ``step_m`` along ``poly`` from arc length ``start_m``: to the end, or ``count`` of them."""
    total = arc_length(poly)[-1] if len(poly) else 0.0
    if count is None:
        count = int(np.floor((total - start_m) / step_m + 1e-9)) + 1 if total >= start_m else 0
    return interpolate_at(poly, start_m + step_m * np.arange(count))


def densify(poly: np.ndarray, max_step_m: float) -> np.ndarray:
    """Insert points by linear interpolation so no segment is longer than ``max_step_m``.

    Every original vertex is kept; each segment of length L gets ceil(L / max_step_m) equal parts.
    """
    poly = np.asarray(poly, np.float64)
    if len(poly) < 2:
        return poly.copy()
    seg = np.diff(poly, axis=0)
    parts = np.maximum(1, np.ceil(np.hypot(seg[:, 0], seg[:, 1]) / max_step_m - 1e-9).astype(np.int64))
    seg_idx = np.repeat(np.arange(len(seg)), parts)
    frac = (np.arange(parts.sum()) - np.repeat(np.cumsum(parts) - parts, parts)) / np.repeat(parts, parts)
    out = poly[seg_idx] + seg[seg_idx] * frac[:, None]
    return np.vstack([out, poly[-1:]])


def meridian_convergence(lat_deg: np.ndarray, lon_deg: np.ndarray, crs: str) -> np.ndarray:
    """Angle (N,) in rad to add to a true-east heading to get a heading in ``crs`` grid terms.

    UTM grid north is rotated from true north by the meridian convergence γ (about −0.4° for KITTI,
    which lies west of zone 32's central meridian); ignoring it tilts every ego frame by that much.
    """
    from pyproj import Proj

    factors = Proj(CRS.from_user_input(crs)).get_factors(np.asarray(lon_deg, np.float64), np.asarray(lat_deg, np.float64))
    # pyproj reports the convergence in degrees, positive when grid north is east of true north;
    # a CCW-from-east heading then grows by the same angle.
    return np.deg2rad(np.asarray(factors.meridian_convergence, np.float64))


def douglas_peucker(poly: np.ndarray, tol: float) -> np.ndarray:
    """Indices (sorted) of the vertices of the polyline ``poly`` (N, 2) metres that Douglas–Peucker keeps at
    tolerance ``tol`` (m): the first and last always, then every vertex farther than ``tol`` from its chord."""
    keep = np.zeros(len(poly), bool)
    keep[[0, -1]] = True
    stack = [(0, len(poly) - 1)]
    while stack:
        a, b = stack.pop()
        if b <= a + 1:
            continue
        seg = poly[b] - poly[a]
        length = np.hypot(*seg)
        rel = poly[a + 1 : b] - poly[a]
        if length < 1e-9:
            dist = np.hypot(rel[:, 0], rel[:, 1])
        else:
            dist = np.abs(rel[:, 0] * seg[1] - rel[:, 1] * seg[0]) / length
        k = int(np.argmax(dist))
        if dist[k] > tol:
            m = a + 1 + k
            keep[m] = True
            stack += [(a, m), (m, b)]
    return np.flatnonzero(keep)
