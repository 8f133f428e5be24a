"""Surface materials of the synthetic world and the optics the LiDAR gives each of them."""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum

import numpy as np


class Mat(IntEnum):
    """Surface materials; the LiDAR's intensity and dropout model is keyed by these."""

    NONE = 0
    ASPHALT = 1
    MARKING = 2
    CURB = 3
    SIDEWALK = 4
    GRASS = 5
    GRAVEL = 6
    DIRT = 7
    FIELD = 8
    FACADE = 9
    CAR = 10
    CAR_DARK = 11
    METAL = 12
    BARK = 13
    FOLIAGE = 14
    HEDGE = 15
    FENCE = 16
    SIGN = 17
    PERSON = 18
    WALL = 19


@dataclass(frozen=True)
class MaterialTable:
    """Per-material optics, indexed by :class:`Mat` value.

    reflectance: KITTI-scale reflectance at normal incidence and short range; spread: relative 1-σ of the
    per-point variation (texture, dirt); incidence_exp: intensity ∝ cos(θ)^exp; roughness_m: how high
    vegetation stands above the ground surface (rays stop up to this much early, metres).
    """

    reflectance: np.ndarray
    spread: np.ndarray
    incidence_exp: np.ndarray
    roughness_m: np.ndarray


def _material_table() -> MaterialTable:
    """The optics of every :class:`Mat` (float32 arrays indexed by the material's value)."""
    rows = {
        # mat: (reflectance, spread, incidence exponent, roughness m). Reflectance on KITTI's scale (the
        # HDL-64E's 0–1 reflectance): asphalt ≈ 0.27–0.3 at 5–15 m, markings and plates far brighter.
        Mat.NONE: (0.0, 0.0, 1.0, 0.0),
        Mat.ASPHALT: (0.30, 0.3, 0.05, 0.0),
        Mat.MARKING: (0.55, 0.2, 0.05, 0.0),
        Mat.CURB: (0.36, 0.25, 0.1, 0.0),
        Mat.SIDEWALK: (0.31, 0.3, 0.05, 0.0),
        Mat.GRASS: (0.36, 0.35, 0.05, 0.04),
        Mat.GRAVEL: (0.32, 0.3, 0.05, 0.0),
        Mat.DIRT: (0.27, 0.3, 0.05, 0.0),
        Mat.FIELD: (0.38, 0.35, 0.05, 0.12),
        Mat.FACADE: (0.48, 0.35, 0.2, 0.0),
        Mat.CAR: (0.40, 0.45, 0.4, 0.0),
        Mat.CAR_DARK: (0.14, 0.5, 0.4, 0.0),
        Mat.METAL: (0.38, 0.4, 0.3, 0.0),
        Mat.BARK: (0.36, 0.3, 0.2, 0.0),
        Mat.FOLIAGE: (0.50, 0.4, 0.1, 0.0),
        Mat.HEDGE: (0.50, 0.4, 0.1, 0.0),
        Mat.FENCE: (0.36, 0.4, 0.3, 0.0),
        Mat.SIGN: (0.95, 0.05, 0.0, 0.0),
        Mat.PERSON: (0.30, 0.4, 0.3, 0.0),
        Mat.WALL: (0.48, 0.3, 0.2, 0.0),
    }
    n = max(int(m) for m in rows) + 1
    arr = np.zeros((n, 4), np.float32)
    for m, v in rows.items():
        arr[int(m)] = v
    return MaterialTable(arr[:, 0].copy(), arr[:, 1].copy(), arr[:, 2].copy(), arr[:, 3].copy())


MATERIALS = _material_table()
"""The table the LiDAR simulator uses."""
