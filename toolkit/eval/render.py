"""Pictures of samples and predictions on the BEV grid (PNG via OpenCV)."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from ..files import atomic_write_bytes
from ..grid import BevGrid
from ..labels.rasters import join_past_future

# BGR colours
ROUTE = (255, 120, 0)  # blue
GT = (40, 40, 230)  # red
PAST = (160, 160, 160)
PRED_COLOURS = ((60, 200, 60), (0, 210, 255), (255, 0, 200), (255, 255, 0))  # green, yellow, magenta, cyan


def _pts(grid: BevGrid, xy: np.ndarray) -> np.ndarray:
    xy = np.asarray(xy, np.float64)
    xy = xy[~np.isnan(xy).any(axis=1)]
    return np.round(grid.to_pixel(xy)).astype(np.int32)


def bev_background(grid: BevGrid, bev: np.ndarray | None) -> np.ndarray:
    """uint8 (H, W, 3) BGR picture of a BEV (3, H, W) (uint8 or [0, 1] floats): density blue,
    height green, intensity red; dark grey when there is none."""
    h, w = grid.shape
    if bev is None:
        return np.full((h, w, 3), 24, np.uint8)
    b = np.asarray(bev)
    if b.dtype != np.uint8:
        b = np.clip(b * 255, 0, 255).astype(np.uint8)
    return np.ascontiguousarray(np.stack([b[2], b[1], b[0]], axis=-1))


def _scene(
    img: np.ndarray, grid: BevGrid, route: np.ndarray, route_past: np.ndarray, past: np.ndarray, future: np.ndarray | None
) -> None:
    """Route (blue), past (grey) and ground truth (red, with its waypoints) onto ``img``, in place."""
    route_all = join_past_future(route_past, route)
    cv2.polylines(img, [_pts(grid, route_all).reshape(-1, 1, 2)], False, ROUTE, 3, cv2.LINE_AA)
    cv2.polylines(img, [_pts(grid, past).reshape(-1, 1, 2)], False, PAST, 2, cv2.LINE_AA)
    if future is not None:
        cv2.polylines(img, [_pts(grid, future).reshape(-1, 1, 2)], False, GT, 2, cv2.LINE_AA)
        for p in _pts(grid, future):
            cv2.circle(img, tuple(int(v) for v in p), 3, GT, -1, cv2.LINE_AA)


def _finish(img: np.ndarray, grid: BevGrid, title: str) -> np.ndarray:
    r, c = grid.ego_pixel
    cv2.drawMarker(img, (c, r), (255, 255, 255), cv2.MARKER_TRIANGLE_UP, 10, 2)
    if title:
        cv2.putText(img, title, (8, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1, cv2.LINE_AA)
    return img


def sample_panel(
    grid: BevGrid,
    route: np.ndarray,
    route_past: np.ndarray,
    future: np.ndarray,
    past: np.ndarray,
    bev: np.ndarray | None = None,
    predictions: dict[str, np.ndarray] | None = None,
    title: str = "",
) -> np.ndarray:
    """uint8 (H, W, 3) picture of one sample: BEV (grey, if any), route (blue), past (grey),
    ground truth (red) and each prediction (T, 2) in its own colour (green, yellow, magenta, cyan)."""
    img = bev_background(grid, bev)
    _scene(img, grid, route, route_past, past, future)
    for k, (name, traj) in enumerate((predictions or {}).items()):
        colour = PRED_COLOURS[k % len(PRED_COLOURS)]
        pts = _pts(grid, traj)
        cv2.polylines(img, [pts.reshape(-1, 1, 2)], False, colour, 2, cv2.LINE_AA)
        for p in pts:
            cv2.circle(img, tuple(int(v) for v in p), 2, colour, -1, cv2.LINE_AA)
        cv2.putText(img, name, (8, grid.shape[0] - 12 - 18 * k), cv2.FONT_HERSHEY_SIMPLEX, 0.5, colour, 1, cv2.LINE_AA)
    return _finish(img, grid, title)


HEAT = np.array((255, 60, 255), np.float32)  # magenta: predicted waypoint heatmaps
ROAD = np.array((200, 200, 0), np.float32)  # teal: predicted road mask


def _tint(img: np.ndarray, weight: np.ndarray, colour: np.ndarray, strength: float) -> None:
    """Blend ``colour`` into ``img`` by ``weight`` (h, w) in [0, 1], resized to the picture, in place."""
    h, w = img.shape[:2]
    a = cv2.resize(np.asarray(weight, np.float32), (w, h), interpolation=cv2.INTER_LINEAR)[..., None]
    a = np.clip(a, 0.0, 1.0) * strength
    img[:] = np.clip(img * (1 - a) + colour * a, 0, 255).astype(np.uint8)


def prediction_panel(
    grid: BevGrid,
    route: np.ndarray,
    route_past: np.ndarray,
    past: np.ndarray,
    modes: np.ndarray,
    probs: np.ndarray,
    future: np.ndarray | None = None,
    bev: np.ndarray | None = None,
    heatmap: np.ndarray | None = None,
    road: np.ndarray | None = None,
    title: str = "",
) -> np.ndarray:
    """The paper's figure for one prediction: uint8 (H, W, 3) BGR.

    BEV underneath, then the predicted road mask (teal) and waypoint heatmaps (magenta) when the model
    has them, the route (blue), the past (grey), the ground truth (red) and the predicted modes (green;
    line width and brightness grow with the mode's probability, most likely drawn last).

    Args:
        modes: (K, T, 2) ego metres; probs: (K,) in [0, 1].
        heatmap, road: (h, w) in [0, 1] at any scale (resized to the grid).
    """
    img = bev_background(grid, bev)
    if road is not None:
        _tint(img, road, ROAD, 0.45)
    if heatmap is not None:
        _tint(img, heatmap / max(float(np.max(heatmap)), 1e-6), HEAT, 0.8)
    _scene(img, grid, route, route_past, past, future)
    for k in np.argsort(probs):  # least likely first, so the best mode is on top
        p = float(probs[k])
        colour = tuple(int(v) for v in (np.array((60, 200, 60)) * (0.45 + 0.55 * p)))
        pts = _pts(grid, modes[k])
        cv2.polylines(img, [pts.reshape(-1, 1, 2)], False, colour, 1 + int(round(5 * p)), cv2.LINE_AA)
        if len(pts) and len(probs) > 1:
            end = tuple(int(v) for v in pts[-1])
            cv2.putText(img, f"{p:.2f}", (end[0] + 4, end[1]), cv2.FONT_HERSHEY_SIMPLEX, 0.4, colour, 1, cv2.LINE_AA)
    return _finish(img, grid, title)


def caption(img: np.ndarray, lines: list[str]) -> np.ndarray:
    """``img`` with white text lines written bottom-left (e.g. the model name and its errors)."""
    h = img.shape[0]
    for i, line in enumerate(reversed(lines)):
        cv2.putText(img, line, (8, h - 10 - 18 * i), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1, cv2.LINE_AA)
    return img


def mosaic(panels: list[np.ndarray], columns: int = 3, gap: int = 4) -> np.ndarray:
    """Panels of equal size tiled row by row on a dark background."""
    h, w = panels[0].shape[:2]
    rows = (len(panels) + columns - 1) // columns
    out = np.full((rows * h + (rows - 1) * gap, columns * w + (columns - 1) * gap, 3), 8, np.uint8)
    for i, p in enumerate(panels):
        r, c = divmod(i, columns)
        out[r * (h + gap) : r * (h + gap) + h, c * (w + gap) : c * (w + gap) + w] = p
    return out


def write_png(path: Path | str, img: np.ndarray, option: str = "") -> Path:
    """``img`` (H, W, 3) BGR uint8 as a PNG, written atomically (encoded in memory first: OpenCV's own
    writer reports a full disk only as False and leaves half a file). Errors: :class:`OutputError`."""
    ok, png = cv2.imencode(".png", img)
    if not ok:
        raise ValueError(f"OpenCV could not encode a {img.shape} {img.dtype} image as PNG")
    return atomic_write_bytes(path, png.tobytes(), option)
