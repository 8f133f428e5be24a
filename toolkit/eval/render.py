"""Pictures of samples and predictions on the BEV grid (PNG via OpenCV).

Panels are drawn at ``scale`` × the grid (:data:`PANEL_SCALE`: 2, so a paper-grid panel is 800 × 600 and its
text and lines are readable), each with a scale bar in metres; :func:`legend` draws the strip that says which
colour is what (route, ground truth, past, predictions, the model's road mask and heatmaps)."""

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
PRED = PRED_COLOURS[0]
WHITE = (255, 255, 255)
PANEL_SCALE = 2
"""Pixels per grid cell in pictures: the paper grid's 400 × 300 cells become an 800 × 600 panel."""
FONT = cv2.FONT_HERSHEY_SIMPLEX


def _pts(grid: BevGrid, xy: np.ndarray, scale: int = 1) -> np.ndarray:
    xy = np.asarray(xy, np.float64)
    xy = xy[~np.isnan(xy).any(axis=1)]
    return np.round(grid.to_pixel(xy) * scale).astype(np.int32)


def bev_background(grid: BevGrid, bev: np.ndarray | None, scale: int = 1) -> np.ndarray:
    """uint8 (H·scale, W·scale, 3) BGR picture of a BEV (3, H, W) (uint8 or [0, 1] floats): density blue,
    height green, intensity red (each cell a scale × scale block); dark grey when there is none."""
    h, w = grid.shape
    if bev is None:
        return np.full((h * scale, w * scale, 3), 24, np.uint8)
    b = np.asarray(bev)
    if b.dtype != np.uint8:
        b = np.clip(b * 255, 0, 255).astype(np.uint8)
    img = np.stack([b[2], b[1], b[0]], axis=-1)
    return np.ascontiguousarray(np.repeat(np.repeat(img, scale, axis=0), scale, axis=1) if scale > 1 else img)


def scale_bar_metres(grid: BevGrid) -> float:
    """A round length (1, 2, 5 × 10^k m) near a fifth of the grid's width, for the scale bar."""
    target = (grid.x_max_m - grid.x_min_m) / 5
    k = 10 ** np.floor(np.log10(target))
    return float(max(m * k for m in (1, 2, 5) if m * k <= target))


def draw_scale_bar(img: np.ndarray, grid: BevGrid, scale: int = 1) -> tuple[int, int, int, int]:
    """A white bar of :func:`scale_bar_metres` bottom-right of a panel, labelled in metres, in place;
    returns its box (x0, y0, x1, y1) in pixels."""
    metres = scale_bar_metres(grid)
    length = int(round(metres / grid.cell_m * scale))
    h, w = img.shape[:2]
    x1, y = w - 12, h - 14
    x0 = x1 - length
    cv2.rectangle(img, (x0 - 6, y - 26), (x1 + 6, y + 8), (0, 0, 0), -1)
    cv2.line(img, (x0, y), (x1, y), WHITE, 3)
    for x in (x0, x1):
        cv2.line(img, (x, y - 6), (x, y + 4), WHITE, 2)
    text = f"{metres:g} m"
    (tw, _), _ = cv2.getTextSize(text, FONT, 0.55, 1)
    cv2.putText(img, text, ((x0 + x1 - tw) // 2, y - 9), FONT, 0.55, WHITE, 1, cv2.LINE_AA)
    return x0 - 6, y - 26, x1 + 6, y + 8


def _scene(
    img: np.ndarray,
    grid: BevGrid,
    route: np.ndarray,
    route_past: np.ndarray,
    past: np.ndarray,
    future: np.ndarray | None,
    scale: int = 1,
) -> None:
    """Route (blue), past (grey) and ground truth (red, with its waypoints) onto ``img``, in place."""
    route_all = join_past_future(route_past, route)
    cv2.polylines(img, [_pts(grid, route_all, scale).reshape(-1, 1, 2)], False, ROUTE, 3, cv2.LINE_AA)
    cv2.polylines(img, [_pts(grid, past, scale).reshape(-1, 1, 2)], False, PAST, 2, cv2.LINE_AA)
    if future is not None:
        cv2.polylines(img, [_pts(grid, future, scale).reshape(-1, 1, 2)], False, GT, 2, cv2.LINE_AA)
        for p in _pts(grid, future, scale):
            cv2.circle(img, tuple(int(v) for v in p), 2 + scale, GT, -1, cv2.LINE_AA)


def _finish(img: np.ndarray, grid: BevGrid, title: str, scale: int = 1) -> np.ndarray:
    r, c = grid.ego_pixel
    cv2.drawMarker(img, (c * scale + scale // 2, r * scale + scale // 2), WHITE, cv2.MARKER_TRIANGLE_UP, 8 + 4 * scale, 2)
    draw_scale_bar(img, grid, scale)
    if title:
        cv2.putText(img, title, (8, 22), FONT, 0.6, WHITE, 1, cv2.LINE_AA)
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
    scale: int = PANEL_SCALE,
) -> np.ndarray:
    """uint8 (H·scale, W·scale, 3) picture of one sample: BEV (if any), route (blue), past (grey),
    ground truth (red) and each prediction (T, 2) in its own colour (green, yellow, magenta, cyan), named
    bottom-left in that colour; a scale bar bottom-right."""
    img = bev_background(grid, bev, scale)
    _scene(img, grid, route, route_past, past, future, scale)
    for k, (name, traj) in enumerate((predictions or {}).items()):
        colour = PRED_COLOURS[k % len(PRED_COLOURS)]
        pts = _pts(grid, traj, scale)
        cv2.polylines(img, [pts.reshape(-1, 1, 2)], False, colour, 2, cv2.LINE_AA)
        for p in pts:
            cv2.circle(img, tuple(int(v) for v in p), 1 + scale, colour, -1, cv2.LINE_AA)
        cv2.putText(img, name, (8, img.shape[0] - 14 - 22 * k), FONT, 0.6, colour, 1, cv2.LINE_AA)
    return _finish(img, grid, title, scale)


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
    scale: int = PANEL_SCALE,
) -> np.ndarray:
    """The paper's figure for one prediction: uint8 (H·scale, W·scale, 3) BGR, with a scale bar.

    BEV underneath, then the predicted road mask (teal) and waypoint heatmaps (magenta) when the model
    has them, the route (blue), the past (grey), the ground truth (red) and the predicted modes (green;
    line width and brightness grow with the mode's probability, most likely drawn last).

    Args:
        modes: (K, T, 2) ego metres; probs: (K,) in [0, 1].
        heatmap, road: (h, w) in [0, 1] at any scale (resized to the grid).
    """
    img = bev_background(grid, bev, scale)
    if road is not None:
        _tint(img, road, ROAD, 0.45)
    if heatmap is not None:
        _tint(img, heatmap / max(float(np.max(heatmap)), 1e-6), HEAT, 0.8)
    _scene(img, grid, route, route_past, past, future, scale)
    for k in np.argsort(probs):  # least likely first, so the best mode is on top
        p = float(probs[k])
        colour = tuple(int(v) for v in (np.array(PRED) * (0.45 + 0.55 * p)))
        pts = _pts(grid, modes[k], scale)
        cv2.polylines(img, [pts.reshape(-1, 1, 2)], False, colour, 1 + int(round(5 * p)), cv2.LINE_AA)
        if len(pts) and len(probs) > 1:
            end = tuple(int(v) for v in pts[-1])
            cv2.putText(img, f"{p:.2f}", (end[0] + 4, end[1]), FONT, 0.5, colour, 1, cv2.LINE_AA)
    return _finish(img, grid, title, scale)


def caption(img: np.ndarray, lines: list[str]) -> np.ndarray:
    """``img`` with white text lines on a dark band bottom-left (e.g. the model name and its errors)."""
    h = img.shape[0]
    for i, line in enumerate(reversed(lines)):
        y = h - 12 - 24 * i
        (tw, th), _ = cv2.getTextSize(line, FONT, 0.6, 1)
        cv2.rectangle(img, (4, y - th - 5), (12 + tw, y + 6), (0, 0, 0), -1)
        cv2.putText(img, line, (8, y), FONT, 0.6, WHITE, 1, cv2.LINE_AA)
    return img


def _bgr(colour: np.ndarray) -> tuple[int, int, int]:
    return int(colour[0]), int(colour[1]), int(colour[2])


LegendItem = tuple[str, tuple[int, int, int], str]
"""(text, BGR colour, "line" | "patch")."""


def legend_items(overlays: bool, modes: bool = False) -> list[LegendItem]:
    """What the eval pictures draw: ``overlays``: a model's road mask and heatmaps are shown too; ``modes``:
    several modes (width and brightness by probability)."""
    items: list[LegendItem] = [
        ("route (map)", ROUTE, "line"),
        ("ground truth", GT, "line"),
        ("past", PAST, "line"),
        ("prediction of the panel's predictor" + (" (wider = more probable)" if modes else ""), PRED, "line"),
    ]
    if overlays:
        items += [
            ("road mask (model)", _bgr(ROAD), "patch"),
            ("waypoint heatmaps (model)", _bgr(HEAT), "patch"),
        ]
    return items


def legend(width: int, items: list[LegendItem]) -> np.ndarray:
    """A strip (h, ``width``, 3) that says which colour is what: a swatch and its text per item, wrapped into rows."""
    row_h, pad = 30, 12
    placed: list[tuple[int, int, LegendItem]] = []
    x, row = pad, 0
    for item in items:
        (tw, _), _ = cv2.getTextSize(item[0], FONT, 0.6, 1)
        need = 36 + tw + 24
        if x + need > width and x > pad:
            x, row = pad, row + 1
        placed.append((x, row, item))
        x += need
    img = np.full(((row + 1) * row_h + 8, width, 3), 16, np.uint8)
    for x, r, (text, colour, kind) in placed:
        y = 4 + r * row_h + row_h // 2
        if kind == "patch":
            cv2.rectangle(img, (x, y - 8), (x + 28, y + 8), colour, -1)
        else:
            cv2.line(img, (x, y), (x + 28, y), colour, 4, cv2.LINE_AA)
        cv2.putText(img, text, (x + 36, y + 6), FONT, 0.6, WHITE, 1, cv2.LINE_AA)
    return img


def with_legend(img: np.ndarray, items: list[LegendItem]) -> np.ndarray:
    """``img`` with :func:`legend` below it."""
    return np.concatenate([img, legend(img.shape[1], items)], axis=0)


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
