"""Motion history: the BEVs of the previous keyframes, motion-compensated into the current keyframe's ego frame.

    kf, m = history_sources(poses, ranks, frames=2, grid=grid, spacing_m=2.0)   # which rows, which warp
    planes = warp_history(bev_rows, m[i], kf[i] >= 0)                          # (3·N, H, W) uint8

A stored BEV is a raster of its own keyframe's ego frame (x right, y forward; ``BevGrid``). The BEV of keyframe
j seen from keyframe k is a rigid 2-D transform of that raster: each cell centre of k's grid → ego metres of k →
UTM (k's pose) → ego metres of j (j's pose) → a position in j's raster, read there (nearest cell by default).
Cells that fall outside j's raster are 0, as are whole planes for which there is no previous keyframe: the first
keyframes of a drive, and those right after a gap in the pose track (the history stops at the gap as the past
does, :func:`topotraj.toolkit.labels.samples.keyframe_context`). A previous keyframe without a scan has an
all-zero stored BEV and so gives zero planes too.

The warp is ``cv2.warpAffine`` with the composed 2×3 matrix (destination → source, ``WARP_INVERSE_MAP``);
``tests/test_history.py`` checks it against a plain per-cell numpy version.
"""

from __future__ import annotations

import cv2
import numpy as np

from ..grid import BevGrid
from ..labels.samples import segment_start

INTERPOLATIONS = {"nearest": cv2.INTER_NEAREST, "bilinear": cv2.INTER_LINEAR}


def _pixel_to_ego(grid: BevGrid) -> np.ndarray:
    """(3, 3) homogeneous: pixel-centre coordinates (col, row) as cv2 counts them (centre of cell 0 = 0) → ego metres."""
    c = grid.cell_m
    return np.array([[c, 0.0, grid.x_min_m + 0.5 * c], [0.0, -c, grid.y_max_m - 0.5 * c], [0.0, 0.0, 1.0]])


def _ego_to_world(pose: np.ndarray) -> np.ndarray:
    """(3, 3) homogeneous form of :func:`topotraj.toolkit.geo.ego_to_world` for ``pose`` = (x, y, yaw_rad)."""
    c, s = np.cos(pose[2]), np.sin(pose[2])
    return np.array([[s, c, pose[0]], [-c, s, pose[1]], [0.0, 0.0, 1.0]])


def relative_warp(current: np.ndarray, previous: np.ndarray, grid: BevGrid) -> np.ndarray:
    """(2, 3) float64: a pixel of the ``current`` keyframe's raster → where it lies in the ``previous`` keyframe's
    raster (cv2 pixel-centre coordinates, col then row), for poses (x, y, yaw_rad) in UTM metres / rad."""
    pix = _pixel_to_ego(grid)
    full = np.linalg.inv(pix) @ np.linalg.inv(_ego_to_world(previous)) @ _ego_to_world(current) @ pix
    return full[:2]


def history_sources(
    poses: np.ndarray, ranks: np.ndarray, frames: int, grid: BevGrid, spacing_m: float
) -> tuple[np.ndarray, np.ndarray]:
    """Which previous keyframes each of ``ranks`` sees, and how.

    Args:
        poses: (K, 3) every keyframe's UTM x, y (m), yaw (rad) (``keyframes/pose``).
        ranks: (n,) the current keyframes.
        frames: N, how many previous keyframes (nearest first).
        spacing_m: the keyframe spacing, to find gaps in the pose track (:func:`segment_start`).

    Returns:
        keyframes (n, N) int64, the previous keyframe of each plane group, −1 where there is none (before the
        drive's start or across a gap); warps (n, N, 2, 3) float64 (:func:`relative_warp`; zero where −1).
    """
    ranks = np.asarray(ranks, np.int64)
    n = len(ranks)
    kf = np.full((n, frames), -1, np.int64)
    warps = np.zeros((n, frames, 2, 3))
    since = segment_start(poses[:, :2], spacing_m) if len(poses) else np.zeros(0, np.int64)
    for i, rank in enumerate(ranks):
        for d in range(1, frames + 1):
            j = rank - d
            if j < since[rank]:
                break
            kf[i, d - 1] = j
            warps[i, d - 1] = relative_warp(poses[rank], poses[j], grid)
    return kf, warps


def warp_history(
    previous: np.ndarray,
    warps: np.ndarray,
    present: np.ndarray,
    out: np.ndarray | None = None,
    interpolation: str = "nearest",
) -> np.ndarray:
    """The history planes of one sample: (3·N, H, W) uint8, plane group d (channels 3d … 3d + 2) the previous
    BEV ``previous[d]`` (N, 3, H, W) uint8 warped by ``warps[d]`` (N, 2, 3); zero where ``present[d]`` (N,) bool
    is False and where a cell falls outside the previous raster. ``out``: write there instead of a new array."""
    frames, ch, h, w = previous.shape
    if out is None:
        out = np.empty((frames * ch, h, w), np.uint8)
    flags = INTERPOLATIONS[interpolation] | cv2.WARP_INVERSE_MAP
    for d in range(frames):
        for c in range(ch):
            dst = out[d * ch + c]
            if not present[d]:
                dst[:] = 0
                continue
            # one plane at a time, straight into ``out``: 5x faster than a (H, W, 3) image and its transposes
            got = cv2.warpAffine(
                previous[d, c], warps[d], (w, h), dst=dst, flags=flags, borderMode=cv2.BORDER_CONSTANT, borderValue=0
            )
            if not np.shares_memory(got, dst):  # cv2 made a new array after all
                dst[:] = got
    return out
