"""Label rasters drawn on the BEV grid (SPEC §4): route mask, trajectory mask, waypoint heatmaps.

Pixel positions follow the reference exactly: a metre point becomes ``(trunc((x − xmin)/cell),
trunc((ymax − y)/cell))``, then, on a down-scaled raster, ``trunc(p · scale)``; polylines are drawn
8-connected with OpenCV at ``int(scale · road_width / cell)`` pixels thickness.
"""

from __future__ import annotations

from functools import lru_cache

import cv2
import numpy as np

from ..grid import BevGrid

_COORD_LIMIT = 1 << 20  # OpenCV needs int32 coordinates; farther points are clipped (lines stay straight enough)


def polyline_pixels(points: np.ndarray, grid: BevGrid, scale: float = 1.0) -> np.ndarray:
    """Ego metres (P, 2) → int32 (P, 2) pixel (col, row) on a raster at ``scale``; NaN rows dropped."""
    points = np.asarray(points, np.float64)
    points = points[~np.isnan(points).any(axis=1)]
    colrow = np.trunc(grid.to_pixel(points))
    if scale != 1.0:
        colrow = np.trunc(colrow * scale)
    return np.clip(colrow, -_COORD_LIMIT, _COORD_LIMIT).astype(np.int32)


def draw_polyline_mask(
    points: np.ndarray, grid: BevGrid, scale: float, thickness_px: int, out: np.ndarray | None = None
) -> np.ndarray:
    """uint8 (h, w) raster at ``scale`` with the polyline ``points`` (P, 2, ego metres) drawn as 1s.

    ``out``: a C-contiguous uint8 (h, w) array to draw into (it is cleared first), e.g. a row of a batch.
    """
    h, w = grid.scaled_shape(scale)
    if out is None:
        img = np.zeros((h, w), dtype=np.uint8)
    else:
        img = out
        img.fill(0)
    px = polyline_pixels(points, grid, scale)
    if len(px) >= 2:
        cv2.polylines(img, [px.reshape(-1, 1, 2)], isClosed=False, color=1, thickness=int(thickness_px), lineType=cv2.LINE_8)
    elif len(px) == 1:  # a single point still marks its cell, as a zero-length line would
        cv2.line(img, tuple(px[0]), tuple(px[0]), color=1, thickness=int(thickness_px), lineType=cv2.LINE_8)
    return img


def thickness_px(road_width_m: float, grid: BevGrid, scale: float = 1.0) -> int:
    """Line thickness in pixels: int(scale · road_width / cell) — 12 px at full scale, 3 px at 1/4."""
    return int(scale * road_width_m / grid.cell_m)


def join_past_future(past_nearest_first: np.ndarray, future: np.ndarray) -> np.ndarray:
    """One polyline oldest → newest: the past reversed to oldest-first, then the future (near → far)."""
    return np.vstack([np.asarray(past_nearest_first)[::-1], np.asarray(future)])


def route_mask(
    route_behind: np.ndarray, route_ahead: np.ndarray, grid: BevGrid, road_width_m: float = 2.0, out: np.ndarray | None = None
) -> np.ndarray:
    """Input channel 4: uint8 (H, W) route polyline (behind nearest-first, ahead near→far)."""
    return draw_polyline_mask(join_past_future(route_behind, route_ahead), grid, 1.0, thickness_px(road_width_m, grid), out)


def trajectory_mask(
    past: np.ndarray,
    future: np.ndarray,
    grid: BevGrid,
    road_width_m: float = 2.0,
    scale: float = 0.25,
    out: np.ndarray | None = None,
) -> np.ndarray:
    """Road-segmentation target: uint8 (H·scale, W·scale) past + future ground truth."""
    return draw_polyline_mask(join_past_future(past, future), grid, scale, thickness_px(road_width_m, grid, scale), out)


def gaussian_patch(sigma: float) -> np.ndarray:
    """The unnormalised Gaussian patch of the reference: size ⌊6σ + 3⌋ rounded up, centred at 3σ + 1."""
    size = 6 * sigma + 3
    x = np.arange(0, size, 1, dtype=float)
    y = x[:, None]
    c = 3 * sigma + 1
    return np.exp(-((x - c) ** 2 + (y - c) ** 2) / (2 * sigma**2))


def heatmap_sigma(grid: BevGrid, scale: float = 0.25) -> float:
    """σ in cells of the scaled raster: min(h, w)/64 (= 75/64 = 1.171875 on the paper grid)."""
    h, w = grid.scaled_shape(scale)
    return min(h, w) / 64.0


@lru_cache(maxsize=8)
def _patch(sigma: float) -> np.ndarray:
    return gaussian_patch(sigma).astype(np.float32)


def heatmaps(waypoints: np.ndarray, grid: BevGrid, scale: float = 0.25, out: np.ndarray | None = None) -> np.ndarray:
    """float32 (T, h, w): one Gaussian per waypoint (T, 2, ego metres) at ``scale``.

    The waypoint's cell is (trunc(u·w), trunc(v·h)) with (u, v) the normalised coordinates; the
    11 × 11 patch (peak ≈ 0.843 there) is cut at the raster border; a waypoint wholly off the raster
    (or NaN) leaves its channel empty. ``out``: a float32 (T, h, w) array to fill (cleared first).
    """
    h, w = grid.scaled_shape(scale)
    sigma = heatmap_sigma(grid, scale)
    g = _patch(sigma)
    if out is None:
        out = np.zeros((len(waypoints), h, w), dtype=np.float32)
    else:
        out.fill(0.0)
    uv = grid.normalise(np.asarray(waypoints, np.float64))
    r = 3 * sigma + 1
    for t, (u, v) in enumerate(uv):
        if not np.isfinite(u) or not np.isfinite(v):
            continue
        x, y = int(u * w), int(v * h)
        x0, y0 = int(x - r), int(y - r)  # upper-left, truncated toward zero as in the reference
        x1, y1 = int(x + r + 1), int(y + r + 1)
        cx0, cy0, cx1, cy1 = max(0, x0), max(0, y0), min(x1, w), min(y1, h)
        if cx0 >= cx1 or cy0 >= cy1:
            continue
        patch = g[cy0 - y0 : cy1 - y0, cx0 - x0 : cx1 - x0]
        np.maximum(out[t, cy0:cy1, cx0:cx1], patch, out=out[t, cy0:cy1, cx0:cx1])
    return out
