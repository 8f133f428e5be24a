"""BEV statistics and preview images of scans, to compare synthetic scans with real ones.

Both work on Velodyne-frame points (x forward, y left, z up, reflectance in [0, 1]) and move them into the
ego frame the way ingest does for KITTI without calibration (ego x = −y_velo, ego y = x_velo,
z + sensor height), then use the paper grid (SPEC §4).
"""

from __future__ import annotations

from itertools import pairwise

import numpy as np

from ..grid import PAPER_GRID, BevGrid

KITTI_SENSOR_HEIGHT_M = 1.73


def velo_to_ego(points: np.ndarray, sensor_height_m: float = KITTI_SENSOR_HEIGHT_M) -> np.ndarray:
    """(N, 4) Velodyne-frame points → (N, 4) ego frame (x right, y forward, z up with ground ≈ 0)."""
    p = np.asarray(points, np.float32)
    out = np.empty_like(p)
    out[:, 0] = -p[:, 1]
    out[:, 1] = p[:, 0]
    out[:, 2] = p[:, 2] + sensor_height_m
    out[:, 3] = p[:, 3]
    return out


def bev_channels(ego_points: np.ndarray, grid: BevGrid = PAPER_GRID) -> tuple[np.ndarray, np.ndarray]:
    """(3, H, W) intensity / height / density raster (SPEC §4) and the (H, W) point counts.

    Uses :func:`topotraj.toolkit.bev.rasterize` when it is available; the counts come from a histogram.
    """
    p = np.asarray(ego_points, np.float64)
    keep = np.all(np.isfinite(p), axis=1)
    keep &= (p[:, 0] >= grid.x_min_m) & (p[:, 0] <= grid.x_max_m)
    keep &= (p[:, 1] >= grid.y_min_m) & (p[:, 1] <= grid.y_max_m)
    keep &= (p[:, 2] >= grid.z_min_m) & (p[:, 2] <= grid.z_max_m)
    p = p[keep]
    row, col = grid.cell_index(p[:, :2])
    flat = row * grid.width + col
    size = grid.height * grid.width
    count = np.bincount(flat, minlength=size).astype(np.float64)
    try:
        from ..bev import rasterize

        bev = np.asarray(rasterize(np.asarray(ego_points, np.float32), grid), np.float32)
    except ImportError:  # the rasteriser is another module; fall back to the same semantics here
        isum = np.bincount(flat, weights=p[:, 3], minlength=size)
        hmax = np.zeros(size)
        np.maximum.at(hmax, flat, (p[:, 2] - grid.z_min_m) / (grid.z_max_m - grid.z_min_m))
        inten = np.divide(isum, count, out=np.zeros(size), where=count > 0)
        dens = np.minimum(1.0, np.log(count + 1) / np.log(64))
        bev = np.stack([inten, hmax, dens]).reshape(3, grid.height, grid.width).astype(np.float32)
    return bev, count.reshape(grid.shape)


def bev_statistics(
    velo_points: np.ndarray, sensor_height_m: float = KITTI_SENSOR_HEIGHT_M, grid: BevGrid = PAPER_GRID
) -> dict[str, float]:
    """Scalar statistics of one scan, in the grid the model sees.

    Keys: occupied share of cells, mean points per occupied cell, mean intensity of occupied cells, ground
    share (points with z < 0.3 m), height histogram (share of points with z in [−0.5, 0.3), [0.3, 1), [1, 2),
    [2, 3.5] m), points per m² in rings 4–8, 8–16, 16–32 m (density fall-off) and the points in the grid.
    """
    ego = velo_to_ego(velo_points, sensor_height_m)
    bev, count = bev_channels(ego, grid)
    occ = count > 0
    z = ego[:, 2]
    inside = (
        (ego[:, 0] >= grid.x_min_m)
        & (ego[:, 0] <= grid.x_max_m)
        & (ego[:, 1] >= grid.y_min_m)
        & (ego[:, 1] <= grid.y_max_m)
        & (z >= grid.z_min_m)
        & (z <= grid.z_max_m)
    )
    zi = z[inside]
    r = np.hypot(ego[inside, 0], ego[inside, 1])
    out = {
        "points_in_grid": float(inside.sum()),
        "occupied_share": float(occ.mean()),
        "points_per_occupied_cell": float(count[occ].mean()) if occ.any() else 0.0,
        "mean_intensity": float(bev[0][occ].mean()) if occ.any() else 0.0,
        "ground_share": float((zi < 0.3).mean()) if len(zi) else 0.0,
    }
    for lo, hi in ((-0.5, 0.3), (0.3, 1.0), (1.0, 2.0), (2.0, 3.5)):
        out[f"height_{lo:g}_{hi:g}"] = float(((zi >= lo) & (zi < hi)).mean()) if len(zi) else 0.0
    # Density fall-off: points per m² of the grid area in each ring (area measured on the grid cells).
    rr = np.hypot(
        *grid.to_metres(np.stack(np.meshgrid(np.arange(grid.width) + 0.5, np.arange(grid.height) + 0.5), -1)).transpose(2, 0, 1)
    )
    for lo, hi in ((4, 8), (8, 16), (16, 32)):
        area = ((rr >= lo) & (rr < hi)).sum() * grid.cell_m**2
        out[f"density_{lo}_{hi}m"] = float(((r >= lo) & (r < hi)).sum() / area)
    return out


def bev_image(
    velo_points: np.ndarray, sensor_height_m: float = KITTI_SENSOR_HEIGHT_M, grid: BevGrid = PAPER_GRID, scale: int = 2
) -> np.ndarray:
    """A BGR uint8 preview (H·scale, W·scale, 3): red = height, green = intensity, blue = density; ego marked."""
    import cv2

    bev, _ = bev_channels(velo_to_ego(velo_points, sensor_height_m), grid)
    inten = np.clip(bev[0] * 1.6, 0, 1)
    img = np.stack([bev[2], inten, bev[1]], axis=-1)  # B, G, R
    img = (np.clip(img, 0, 1) * 255).astype(np.uint8)
    img = cv2.resize(img, (grid.width * scale, grid.height * scale), interpolation=cv2.INTER_NEAREST)
    r, c = grid.ego_pixel
    cv2.rectangle(img, ((c - 6) * scale, (r - 14) * scale), ((c + 6) * scale, (r + 14) * scale), (255, 255, 255), 1)
    return img


RANGE_BINS_M = (0.0, 10.0, 20.0, 30.0, 40.0, 60.0, 80.0)


def range_profile(velo_points: np.ndarray, sensor_height_m: float = KITTI_SENSOR_HEIGHT_M) -> dict[str, float]:
    """Share of points and mean intensity per horizontal range bin (whole scan), split ground / above ground.

    Ground = z < 0.3 m above the ground plane (z_velo + sensor height). Keys like ``share_10_20``,
    ``int_ground_10_20``, ``int_object_10_20``, ``share_beyond_80`` and ``points``.
    """
    p = np.asarray(velo_points, np.float64)
    r = np.hypot(p[:, 0], p[:, 1])
    ground = p[:, 2] + sensor_height_m < 0.3
    out = {"points": float(len(p)), "share_beyond_80": float((r >= RANGE_BINS_M[-1]).mean()) if len(p) else 0.0}
    for lo, hi in pairwise(RANGE_BINS_M):
        m = (r >= lo) & (r < hi)
        key = f"{lo:g}_{hi:g}"
        out[f"share_{key}"] = float(m.mean()) if len(p) else 0.0
        out[f"int_ground_{key}"] = float(p[m & ground, 3].mean()) if (m & ground).any() else float("nan")
        out[f"int_object_{key}"] = float(p[m & ~ground, 3].mean()) if (m & ~ground).any() else float("nan")
    return out
