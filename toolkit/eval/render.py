"""Pictures of samples and predictions on the BEV grid (PNG via OpenCV)."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from ..grid import BevGrid

# BGR colours
ROUTE = (255, 120, 0)  # blue
GT = (40, 40, 230)  # red
PAST = (160, 160, 160)
PRED_COLOURS = ((60, 200, 60), (0, 210, 255), (255, 0, 200), (255, 255, 0))  # green, yellow, magenta, cyan


def _pts(grid: BevGrid, xy: np.ndarray) -> np.ndarray:
    xy = np.asarray(xy, np.float64)
    xy = xy[~np.isnan(xy).any(axis=1)]
    return np.round(grid.to_pixel(xy)).astype(np.int32)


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
    h, w = grid.shape
    if bev is not None:
        b = np.asarray(bev)
        if b.dtype != np.uint8:
            b = np.clip(b * 255, 0, 255).astype(np.uint8)
        img = np.ascontiguousarray(np.stack([b[2], b[1], b[0]], axis=-1))  # density, height, intensity
    else:
        img = np.full((h, w, 3), 24, np.uint8)
    route_all = np.vstack([np.asarray(route_past)[::-1], route])
    cv2.polylines(img, [_pts(grid, route_all).reshape(-1, 1, 2)], False, ROUTE, 3, cv2.LINE_AA)
    cv2.polylines(img, [_pts(grid, past).reshape(-1, 1, 2)], False, PAST, 2, cv2.LINE_AA)
    cv2.polylines(img, [_pts(grid, future).reshape(-1, 1, 2)], False, GT, 2, cv2.LINE_AA)
    for p in _pts(grid, future):
        cv2.circle(img, tuple(int(v) for v in p), 3, GT, -1, cv2.LINE_AA)
    for k, (name, traj) in enumerate((predictions or {}).items()):
        colour = PRED_COLOURS[k % len(PRED_COLOURS)]
        pts = _pts(grid, traj)
        cv2.polylines(img, [pts.reshape(-1, 1, 2)], False, colour, 2, cv2.LINE_AA)
        for p in pts:
            cv2.circle(img, tuple(int(v) for v in p), 2, colour, -1, cv2.LINE_AA)
        cv2.putText(img, name, (8, h - 12 - 18 * k), cv2.FONT_HERSHEY_SIMPLEX, 0.5, colour, 1, cv2.LINE_AA)
    r, c = grid.ego_pixel
    cv2.drawMarker(img, (c, r), (255, 255, 255), cv2.MARKER_TRIANGLE_UP, 10, 2)
    if title:
        cv2.putText(img, title, (8, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1, cv2.LINE_AA)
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


def write_png(path: Path | str, img: np.ndarray) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(path), img):
        raise OSError(f"could not write {path}")
    return path
