"""A LiDAR mosaic of a drive: the store's per-keyframe BEVs laid into one image in the map CRS.

Each BEV (3 × H × W uint8: intensity, height, density; ego x right, y forward, row 0 at ``y_max``) is warped
by its keyframe pose into a north-up raster of the drive's UTM CRS (column = east, row = south) with one
affine transform, and the rasters are combined by the per-pixel maximum, so a kerb or a lane marking seen
from any keyframe shows. Only keyframes with a scan, at least ``every_m`` metres apart, are used (a BEV spans
64 × 48 m, so 8 m apart still covers the drive many times over). The pixel size is the BEV's cell, coarsened
until the mosaic's longer side is at most ``max_side`` pixels.

Colours: red = intensity, green = height, blue = density (the BEV channels as they are stored); alpha is
opaque where any channel is non-zero, so the background shows through where the LiDAR saw nothing.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from ..grid import BevGrid
from ..labels.keyframes import select_keyframes


@dataclass
class Mosaic:
    """An RGBA image of a drive in its UTM CRS.

    Attributes:
        rgba: (H, W, 4) uint8, row 0 at the north edge.
        west, south, east, north: the image's outer edges, metres in the CRS.
        pixel_m: metres per pixel (square pixels).
        keyframes: how many BEVs were laid in.
    """

    rgba: np.ndarray
    west: float
    south: float
    east: float
    north: float
    pixel_m: float
    keyframes: int

    def png(self) -> bytes:
        """The image as PNG bytes (OpenCV writes BGRA)."""
        ok, buf = cv2.imencode(".png", cv2.cvtColor(self.rgba, cv2.COLOR_RGBA2BGRA))
        assert ok
        return buf.tobytes()


def bev_to_world_affine(grid: BevGrid, pose: np.ndarray) -> np.ndarray:
    """(2, 3) affine: BEV pixel (col, row), pixel centres at +0.5, → world (x, y) metres for ``pose`` (x, y, yaw)."""
    c, s = np.cos(pose[2]), np.sin(pose[2])
    cell = grid.cell_m
    # ego x = x_min + (col + 0.5) cell, ego y = y_max − (row + 0.5) cell; world = pose + x·(s, −c) + y·(c, s)
    ex = np.array([cell, 0.0, grid.x_min_m + 0.5 * cell])
    ey = np.array([0.0, -cell, grid.y_max_m - 0.5 * cell])
    wx = s * ex + c * ey + np.array([0, 0, pose[0]])
    wy = -c * ex + s * ey + np.array([0, 0, pose[1]])
    return np.stack([wx, wy])


def build_mosaic(bev_rows, poses: np.ndarray, grid: BevGrid, every_m: float = 8.0, max_side: int = 4096) -> Mosaic | None:
    """Lay the BEVs into one image.

    Args:
        bev_rows: a callable ``rows (k,) int → (k, 3, H, W) uint8`` (the store's ``bev`` reader).
        poses: (K, 3) keyframe poses x, y (m), yaw (rad) of the rows that have a scan; row i of ``bev_rows`` is pose i.
        grid: the store's BEV grid.

    Returns:
        the mosaic, or None when there are no poses.
    """
    if len(poses) == 0:
        return None
    use = select_keyframes(poses[:, :2], every_m)
    half = float(np.hypot(max(-grid.x_min_m, grid.x_max_m), max(-grid.y_min_m, grid.y_max_m)))
    west, south = poses[:, :2].min(axis=0) - half
    east, north = poses[:, :2].max(axis=0) + half
    pixel = max(grid.cell_m, max(east - west, north - south) / max_side)
    w = int(np.ceil((east - west) / pixel))
    h = int(np.ceil((north - south) / pixel))
    east, south = west + w * pixel, north - h * pixel
    out = np.zeros((h, w, 3), np.uint8)
    # world (x, y) → mosaic pixel (col, row): col = (x − west)/pixel − 0.5, row = (north − y)/pixel − 0.5
    to_px = np.array([[1 / pixel, 0, -west / pixel - 0.5], [0, -1 / pixel, north / pixel - 0.5], [0, 0, 1]])
    hb, wb = grid.shape
    corners = np.array([[0, 0, 1], [wb, 0, 1], [0, hb, 1], [wb, hb, 1]], np.float64).T
    for start in range(0, len(use), 32):
        rows = use[start : start + 32]
        bevs = bev_rows(rows)
        for bev, pose in zip(bevs, poses[rows]):
            m = to_px @ np.vstack([bev_to_world_affine(grid, pose), [0, 0, 1]])
            pc = m[:2] @ corners
            c0, r0 = np.floor(pc.min(axis=1)).astype(int)
            c1, r1 = np.ceil(pc.max(axis=1)).astype(int)
            c0, r0, c1, r1 = max(c0, 0), max(r0, 0), min(c1, w), min(r1, h)
            if c1 <= c0 or r1 <= r0:
                continue
            local = m[:2].copy()
            local[:, 2] -= [c0, r0]
            img = np.ascontiguousarray(np.transpose(bev, (1, 2, 0)))
            warped = cv2.warpAffine(img, local, (c1 - c0, r1 - r0), flags=cv2.INTER_LINEAR, borderValue=(0, 0, 0))
            np.maximum(out[r0:r1, c0:c1], warped, out=out[r0:r1, c0:c1])
    alpha = np.where(out.max(axis=2) > 0, 255, 0).astype(np.uint8)
    # brighten: stored channels are mostly dark (intensity and density rarely reach 255)
    lut = np.clip(np.sqrt(np.arange(256) / 255.0) * 255.0 * 1.2, 0, 255).astype(np.uint8)
    return Mosaic(np.dstack([lut[out], alpha]), float(west), float(south), float(east), float(north), float(pixel), len(use))


def store_mosaic(store_path, every_m: float = 8.0, max_side: int = 4096) -> Mosaic | None:
    """The mosaic of a shard store's ``bev``; None when it has none or no keyframe has a scan."""
    from ..shards.store import ShardStore

    store = ShardStore(store_path)
    if not store.has_bev:
        return None
    poses = store.read("keyframes/pose")
    has_scan = store.read("keyframes/scan_index") >= 0 if "keyframes/scan_index" in store.names() else np.ones(len(poses), bool)
    rows = np.flatnonzero(has_scan)
    bev = store.array("bev")
    grid = BevGrid.from_dict(store.attrs["grid"])

    def read(r: np.ndarray) -> np.ndarray:
        # one keyframe per read: zarr's integer-array selection would check every chunk of the array
        return np.stack([np.asarray(bev[int(i)]) for i in rows[r]])

    return build_mosaic(read, poses[rows], grid, every_m, max_side)
