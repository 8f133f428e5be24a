"""A coarse raster of what already stands where, so placed objects keep off roads and out of each other."""

from __future__ import annotations

from enum import IntFlag
from typing import Callable

import cv2
import numpy as np


class Occupied(IntFlag):
    """What covers a cell of an :class:`Occupancy` grid (bits, OR-ed together)."""

    ROAD = 1
    """Carriageway (asphalt or track surface) and intersection discs."""
    ROADSIDE = 2
    """The road's whole cross-section including sidewalks and verges (buildings and gardens stay behind it)."""
    EGO_PATH = 4
    """The corridor the ego vehicle drives through (3.4 m wide); nothing may be placed on it."""
    SOLID = 8
    """Footprints of placed boxes: buildings, walls, hedges, fences and parked cars."""
    SMALL_OBJECT = 16
    """Trees, bushes, street lights, signs, bins: small round objects kept apart from each other."""


class Occupancy:
    """Coarse raster (``CELL`` = 0.5 m) of :class:`Occupied` bits over a box of local metres (+20 m margin)."""

    CELL = 0.5

    def __init__(self, lo: np.ndarray, hi: np.ndarray) -> None:
        self.lo = lo - 20.0
        size = np.ceil((hi + 20.0 - self.lo) / self.CELL).astype(int)
        self.grid = np.zeros((size[1], size[0]), np.uint8)

    def _draw(self, pts: np.ndarray, pad_m: float, bit: Occupied, draw: Callable[[np.ndarray, np.ndarray], object]) -> None:
        """Run ``draw(layer, pixel_points)`` on a small window around ``pts`` and OR ``bit`` into the grid."""
        lo = np.floor((pts.min(axis=0) - pad_m - self.lo) / self.CELL).astype(int) - 1
        hi = np.ceil((pts.max(axis=0) + pad_m - self.lo) / self.CELL).astype(int) + 2
        lo = np.maximum(lo, 0)
        hi = np.minimum(hi, [self.grid.shape[1], self.grid.shape[0]])
        if np.any(hi <= lo):
            return
        layer = np.zeros((hi[1] - lo[1], hi[0] - lo[0]), np.uint8)
        q = np.round(((pts - self.lo) / self.CELL - 0.5 - lo) * 8).astype(np.int32).reshape(-1, 1, 2)
        draw(layer, q)
        win = self.grid[lo[1] : hi[1], lo[0] : hi[0]]
        win |= layer * np.uint8(int(bit))

    def line(self, poly: np.ndarray, width_m: float, bit: Occupied) -> None:
        """Mark a band ``width_m`` (m) wide along the polyline ``poly`` (N, 2)."""
        w = max(1, round(width_m / self.CELL))
        self._draw(
            np.asarray(poly, np.float64),
            width_m,
            bit,
            lambda img, q: cv2.polylines(img, [q], False, 1, thickness=w, lineType=cv2.LINE_8, shift=3),
        )

    def polygon(self, quad: np.ndarray, bit: Occupied) -> None:
        """Mark the filled polygon ``quad`` (K, 2)."""
        self._draw(np.asarray(quad, np.float64), 0.0, bit, lambda img, q: cv2.fillPoly(img, [q], 1, cv2.LINE_8, 3))

    def mark_point(self, q: np.ndarray, diameter_m: float, bit: Occupied) -> None:
        """Mark a round spot ``diameter_m`` (m) across at ``q`` (2,)."""
        self.line(np.array([q, q + 0.01]), diameter_m, bit)

    def query(self, pts: np.ndarray) -> np.ndarray:
        """Bitwise OR of the cells under each of the points (N, 2) → (N,) uint8 (outside = 0)."""
        ij = np.floor((np.asarray(pts) - self.lo) / self.CELL).astype(int)
        ok = (ij[:, 0] >= 0) & (ij[:, 1] >= 0) & (ij[:, 0] < self.grid.shape[1]) & (ij[:, 1] < self.grid.shape[0])
        out = np.zeros(len(pts), np.uint8)
        out[ok] = self.grid[ij[ok, 1], ij[ok, 0]]
        return out

    def blocked(self, q: np.ndarray, by: Occupied) -> bool:
        """Whether the cell under the point ``q`` (2,) carries any of the bits ``by``."""
        return bool(self.query(q[None])[0] & int(by))

    def any_blocked(self, pts: np.ndarray, by: Occupied) -> bool:
        """Whether any cell under the points (N, 2) carries any of the bits ``by``."""
        return bool((self.query(pts) & int(by)).any())


def rect(cx: float, cy: float, hl: float, hw: float, yaw: float) -> np.ndarray:
    """Corners (4, 2) of a rectangle centred at (cx, cy), half length ``hl`` along ``yaw``, half width ``hw``."""
    c, s = np.cos(yaw), np.sin(yaw)
    f, l = np.array([c, s]), np.array([-s, c])
    ctr = np.array([cx, cy])
    return np.array([ctr + f * hl + l * hw, ctr - f * hl + l * hw, ctr - f * hl - l * hw, ctr + f * hl - l * hw])


def rect_samples(cx: float, cy: float, hl: float, hw: float, yaw: float, step: float = 0.8) -> np.ndarray:
    """Points covering a rectangle (edges and interior, ≤ ``step`` m apart) for occupancy tests."""
    u = np.linspace(-hl, hl, max(2, int(np.ceil(2 * hl / step)) + 1))
    v = np.linspace(-hw, hw, max(2, int(np.ceil(2 * hw / step)) + 1))
    uu, vv = np.meshgrid(u, v)
    c, s = np.cos(yaw), np.sin(yaw)
    return np.stack([cx + uu.ravel() * c - vv.ravel() * s, cy + uu.ravel() * s + vv.ravel() * c], axis=1)
