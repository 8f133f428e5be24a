"""LiDAR bird's-eye-view raster: ego-frame points → 3 × H × W (intensity, height, density), SPEC §4.

    bev = rasterize(points)            # (N, 4) x right, y forward, z up (ground ≈ 0), intensity
    store["bev"][k] = quantize(bev)    # uint8, what the shards keep
    bev = dequantize(store["bev"][k])  # float32 again

:func:`rasterize` runs the compiled kernel ``_kernel.c`` (or :func:`rasterize_numpy` when it was not
built; ``KERNEL`` says which); :func:`rasterize_reference` is the plain version both are tested against.
The exact semantics (range, cell index, channels) and where and why they differ from the authors'
reference are in docs/bev.md.
"""

from __future__ import annotations

import math
from types import ModuleType

import numpy as np

from ..errors import ConfigError
from ..grid import PAPER_GRID, BevGrid

_kernel: ModuleType | None
try:
    from . import _kernel
except ImportError:  # built by setup.py at install; without a compiler we still work, ~5× slower
    _kernel = None

__all__ = [
    "CHANNELS",
    "KERNEL",
    "rasterize",
    "rasterize_numpy",
    "rasterize_reference",
    "quantize",
    "dequantize",
]

CHANNELS: tuple[str, str, str] = ("intensity", "height", "density")
"""Channel names in raster order (the reference order; the paper lists them differently)."""

KERNEL: str = "c" if _kernel is not None else "numpy"
"""Which implementation :func:`rasterize` runs: ``"c"`` (compiled) or ``"numpy"`` (fallback)."""

_DENSITY_SATURATION = 64  # density = ln(n + 1) / ln 64 reaches 1 at n = 63 points


def _density(count: np.ndarray) -> np.ndarray:
    """Point counts → density values in float64, exactly the SPEC formula."""
    return np.minimum(1.0, np.log(count + 1.0) / np.log(float(_DENSITY_SATURATION)))


# _DENSITY_LUT[n] for n = 0..63. A count of 63 or more saturates at 1.0, so the kernel looks up
# min(n, 63). The table comes from _density, so every implementation shares one log.
_DENSITY_LUT = _density(np.arange(_DENSITY_SATURATION, dtype=np.float64)).astype(np.float32)
assert _DENSITY_LUT[-1] == 1.0


def _check(points: np.ndarray, grid: BevGrid, intensity_max: float) -> np.ndarray:
    points = np.asarray(points)
    if points.ndim != 2 or points.shape[1] != 4:
        raise ValueError(f"LiDAR points must be an (N, 4) array of x, y, z, intensity; got shape {points.shape}")
    if not np.issubdtype(points.dtype, np.number) or np.issubdtype(points.dtype, np.complexfloating):
        raise ValueError(f"LiDAR points must be real numbers; got dtype {points.dtype}")
    if not isinstance(grid, BevGrid):
        raise TypeError(f"grid must be a BevGrid, got {type(grid).__name__}")
    if not (math.isfinite(intensity_max) and intensity_max > 0):
        raise ConfigError(
            f"intensity_max = {intensity_max} must be a positive finite number "
            "(the sensor's full-scale intensity: 1.0 for KITTI reflectance, 255 for 8-bit sensors)"
        )
    return points


def rasterize(points: np.ndarray, grid: BevGrid = PAPER_GRID, intensity_max: float = 1.0) -> np.ndarray:
    """Ego-frame LiDAR points → BEV raster.

    Args:
        points: (N, 4) x right, y forward, z up (after the sensor-height shift), intensity. Any real
            dtype. float32 and float64 in C order are read without a copy.
        grid: the raster grid. The range bounds are inclusive.
        intensity_max: the sensor's full-scale intensity. The channel-0 mean is divided by it.

    Returns:
        (3, H, W) float32: intensity, height, density (see the module docstring).
    """
    points = _check(points, grid, intensity_max)
    if _kernel is None:
        return rasterize_numpy(points, grid, intensity_max)
    if points.dtype not in (np.float32, np.float64):
        points = points.astype(np.float64)  # exact for ints ≤ 2**53 and float16
    points = np.ascontiguousarray(points)
    out = np.empty((3, grid.height, grid.width), dtype=np.float32)
    _kernel.rasterize_into(
        points, out, _DENSITY_LUT,
        grid.x_min_m, grid.y_min_m, grid.z_min_m, grid.x_max_m, grid.y_max_m, grid.z_max_m,
        grid.cell_m, float(intensity_max), grid.height, grid.width,
    )  # fmt: skip
    return out


def rasterize_reference(points: np.ndarray, grid: BevGrid = PAPER_GRID, intensity_max: float = 1.0) -> np.ndarray:
    """The plain, obviously correct version of :func:`rasterize`. The tests check the kernels against it.

    Same arguments and result. It follows SPEC §4 line by line; speed is not its job.
    """
    points = _check(points, grid, intensity_max).astype(np.float64)
    x, y, z, intensity = points.T
    keep = np.isfinite(points).all(axis=1)
    keep &= (x >= grid.x_min_m) & (x <= grid.x_max_m)
    keep &= (y >= grid.y_min_m) & (y <= grid.y_max_m)
    keep &= (z >= grid.z_min_m) & (z <= grid.z_max_m)
    x, y, z, intensity = x[keep], y[keep], z[keep], intensity[keep]

    row, col = grid.cell_index(np.stack([x, y], axis=1))
    cell = row * grid.width + col
    n_cells = grid.height * grid.width

    count = np.bincount(cell, minlength=n_cells)
    intensity_sum = np.bincount(cell, weights=intensity, minlength=n_cells)
    height = np.zeros(n_cells)  # every kept point has height ≥ 0, so 0 is also the empty value
    np.maximum.at(height, cell, (z - grid.z_min_m) / (grid.z_max_m - grid.z_min_m))

    occupied = count > 0
    mean_intensity = np.zeros(n_cells)
    mean_intensity[occupied] = intensity_sum[occupied] / count[occupied] / intensity_max

    bev = np.stack([mean_intensity, height, _density(count)]).astype(np.float32)
    return bev.reshape(3, grid.height, grid.width)


def rasterize_numpy(points: np.ndarray, grid: BevGrid = PAPER_GRID, intensity_max: float = 1.0) -> np.ndarray:
    """:func:`rasterize` in vectorised numpy (bincount). The fallback when the C kernel is missing.

    It takes about 4× the kernel's time on a KITTI scan (docs/benchmarks.md). It gives the same bits
    as :func:`rasterize_reference`, with three shortcuts:

    * Only the intensity column gets a finiteness test. A NaN coordinate fails the range
      comparisons, and an infinite one is out of range.
    * Truncation stands in for floor, which is the same for the non-negative offsets of kept points.
    * The height max is taken over z and normalised once per cell. Normalising is monotone, so the
      result does not change.
    """
    points = _check(points, grid, intensity_max)
    g = grid
    # Compare in float64: with NEP 50 a Python-float bound would be rounded to the array's float32.
    x = points[:, 0].astype(np.float64)
    y = points[:, 1].astype(np.float64)
    z = points[:, 2].astype(np.float64)
    intensity = points[:, 3].astype(np.float64)
    keep = (x >= g.x_min_m) & (x <= g.x_max_m) & (y >= g.y_min_m) & (y <= g.y_max_m)
    keep &= (z >= g.z_min_m) & (z <= g.z_max_m) & np.isfinite(intensity)
    x, y, z, intensity = x[keep], y[keep], z[keep], intensity[keep]

    col = ((x - g.x_min_m) / g.cell_m).astype(np.intp)
    row = ((g.y_max_m - y) / g.cell_m).astype(np.intp)
    np.minimum(col, g.width - 1, out=col)
    np.minimum(row, g.height - 1, out=row)
    cell = row * g.width + col
    n_cells = g.height * g.width

    count = np.bincount(cell, minlength=n_cells)
    intensity_sum = np.bincount(cell, weights=intensity, minlength=n_cells)
    z_top = np.full(n_cells, g.z_min_m)
    np.maximum.at(z_top, cell, z)

    bev = np.empty((3, n_cells), dtype=np.float32)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = intensity_sum / count / intensity_max
    bev[0] = np.where(count > 0, mean, 0.0)
    bev[1] = np.where(count > 0, (z_top - g.z_min_m) / (g.z_max_m - g.z_min_m), 0.0)
    bev[2] = _DENSITY_LUT[np.minimum(count, _DENSITY_SATURATION - 1)]
    return bev.reshape(3, g.height, g.width)


def quantize(bev: np.ndarray) -> np.ndarray:
    """Float raster in [0, 1] → uint8 of the same shape: round(v · 255), clipped to 0..255.

    NaN maps to 0. The round trip through :func:`dequantize` is accurate to 1/510.
    """
    bev = np.asarray(bev, dtype=np.float32)
    scaled = np.rint(np.nan_to_num(bev, nan=0.0) * np.float32(255.0))
    return np.clip(scaled, 0, 255).astype(np.uint8)


def dequantize(bev_u8: np.ndarray) -> np.ndarray:
    """uint8 raster → float32 in [0, 1] (v / 255). The inverse of :func:`quantize`, up to rounding."""
    bev_u8 = np.asarray(bev_u8)
    if bev_u8.dtype != np.uint8:
        raise ValueError(f"dequantize expects the uint8 raster that quantize writes; got dtype {bev_u8.dtype}")
    return bev_u8.astype(np.float32) / np.float32(255.0)
