"""The local route: where the map says to go, around the vehicle, in its ego frame (SPEC §3).

The vehicle's position is tracked along the map polyline with a windowed, monotonic nearest-vertex
search, so loops and revisits of a street never make the match jump to another pass. Around the match,
up to ``points`` vertices ahead and behind form the local route.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..geo import world_to_ego


@dataclass(frozen=True)
class RouteParams:
    """Route tracking parameters (reference values)."""

    window: int = 30  # search ± this many map vertices around the last match
    first_window: int = 60  # the first search covers the first this-many vertices
    warn_distance_m: float = 5.0  # matches farther than this from the vehicle are counted as warnings
    reacquire_m: float = 25.0  # farther than this, the window has lost the vehicle: search ahead of it
    points: int = 50  # vertices kept ahead (including the match) and behind


@dataclass
class RouteTrack:
    """Result of tracking a pose sequence along a map.

    Attributes:
        index: (K,) int64 matched map vertex per pose.
        distance_m: (K,) distance from each pose to its matched vertex.
        far: (K,) bool, ``distance_m > warn_distance_m``.
    """

    index: np.ndarray
    distance_m: np.ndarray
    far: np.ndarray


def track_along_route(positions: np.ndarray, route_xy: np.ndarray, params: RouteParams = RouteParams()) -> RouteTrack:
    """Match each position (K, 2) to a map vertex of ``route_xy`` (M, 2), both UTM metres.

    The first search covers vertices [0, first_window] (the whole map if nothing there is within
    ``warn_distance_m``); each later search covers [last, last + window] (the reference searches
    ±window; matching only forward is what keeps loops apart). When the best match in the window is
    farther than ``reacquire_m`` the search extends to the rest of the map ahead.
    """
    positions = np.asarray(positions, np.float64)
    route_xy = np.asarray(route_xy, np.float64)
    m = len(route_xy)
    k = len(positions)
    index = np.zeros(k, dtype=np.int64)
    dist = np.zeros(k)
    last = -1
    for i in range(k):
        p = positions[i]
        if last < 0:
            # The map normally starts where the drive does; if it does not, fall back to the
            # nearest vertex anywhere (the only search that may pick any pass of a loop).
            lo, hi = 0, min(params.first_window, m - 1)
            j, dj = _nearest(route_xy, p, lo, hi)
            if dj > params.warn_distance_m:
                j, dj = _nearest(route_xy, p, 0, m - 1)
        else:
            # Monotonic: the match only moves forward along the map, so a second pass of a street
            # is never confused with the first.
            j, dj = _nearest(route_xy, p, last, min(last + params.window, m - 1))
            if dj > params.reacquire_m:
                j, dj = _nearest(route_xy, p, last, m - 1)
        last = j
        index[i] = j
        dist[i] = dj
    return RouteTrack(index=index, distance_m=dist, far=dist > params.warn_distance_m)


def _nearest(route_xy: np.ndarray, p: np.ndarray, lo: int, hi: int) -> tuple[int, float]:
    """Index and distance of the vertex of ``route_xy[lo:hi+1]`` nearest to ``p``."""
    d = np.hypot(route_xy[lo : hi + 1, 0] - p[0], route_xy[lo : hi + 1, 1] - p[1])
    j = int(np.argmin(d))
    return lo + j, float(d[j])


def local_route(route_xy: np.ndarray, match: int, pose: np.ndarray, points: int = 50) -> tuple[np.ndarray, np.ndarray]:
    """(ahead (A, 2), behind (B, 2)) in the ego frame of ``pose``.

    ``ahead`` starts at the matched vertex and runs forward (near → far), at most ``points`` long;
    ``behind`` holds the vertices before it, nearest first, at most ``points`` long.
    """
    ahead = route_xy[match : match + points]
    behind = route_xy[max(match - points, 0) : match][::-1]
    return world_to_ego(ahead, pose), world_to_ego(behind, pose)


def shift_route_x(route: np.ndarray, offset_m: np.ndarray | float) -> np.ndarray:
    """Shift ego-frame route points (..., R, 2) by a constant ``offset_m`` (...,) along ego x (lateral)."""
    out = np.array(route, dtype=np.float64, copy=True)
    out[..., 0] += np.asarray(offset_m)[..., None] if np.ndim(offset_m) else offset_m
    return out


def shift_route_perpendicular(route: np.ndarray, offset_m: float) -> np.ndarray:
    """Shift a route polyline (R, 2) by ``offset_m`` along its own left-normal at each vertex.

    Positive offsets move the route to its right (the ego's +x when driving along it). NaN rows
    (padding) stay NaN.
    """
    route = np.asarray(route, np.float64)
    ok = ~np.isnan(route).any(axis=1)
    pts = route[ok]
    out = route.copy()
    if len(pts) < 2:
        out[ok, 0] += offset_m
        return out
    tangent = np.gradient(pts, axis=0)
    norm = np.hypot(tangent[:, 0], tangent[:, 1])
    norm[norm == 0] = 1.0
    tangent /= norm[:, None]
    right = np.column_stack([tangent[:, 1], -tangent[:, 0]])
    out[ok] = pts + offset_m * right
    return out
