"""Solid primitives of a synthetic world (boxes, cylinders, ellipsoids) and the cars that move through it.

All coordinates are local metres (x east, y north, z up); z is absolute, terrain included.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class Boxes:
    """Yaw-oriented boxes: centre (N, 3) m, half extents (N, 3) m along (length, width, height), yaw (N,) rad.

    ``volumetric``: hits land at a random depth ≤ 0.4 m inside (hedges), ``porosity``: share of rays passing.
    """

    centre: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    half: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    yaw: np.ndarray = field(default_factory=lambda: np.zeros(0))
    material: np.ndarray = field(default_factory=lambda: np.zeros(0, np.uint8))
    porosity: np.ndarray = field(default_factory=lambda: np.zeros(0, np.float32))
    volumetric: np.ndarray = field(default_factory=lambda: np.zeros(0, bool))

    def __len__(self) -> int:
        return len(self.yaw)


@dataclass
class Cylinders:
    """Vertical cylinders: axis (N, 2) m, bottom/top z (N,) m, radius (N,) m."""

    xy: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    z0: np.ndarray = field(default_factory=lambda: np.zeros(0))
    z1: np.ndarray = field(default_factory=lambda: np.zeros(0))
    radius: np.ndarray = field(default_factory=lambda: np.zeros(0))
    material: np.ndarray = field(default_factory=lambda: np.zeros(0, np.uint8))

    def __len__(self) -> int:
        return len(self.radius)


@dataclass
class Ellipsoids:
    """Vertical-axis ellipsoids: centre (N, 3) m, horizontal / vertical radii (N,) m.

    Crowns and bushes are ``volumetric`` (hits scatter up to a third of the way in) and porous.
    """

    centre: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    r_xy: np.ndarray = field(default_factory=lambda: np.zeros(0))
    r_z: np.ndarray = field(default_factory=lambda: np.zeros(0))
    material: np.ndarray = field(default_factory=lambda: np.zeros(0, np.uint8))
    porosity: np.ndarray = field(default_factory=lambda: np.zeros(0, np.float32))

    def __len__(self) -> int:
        return len(self.r_xy)


class PrimitiveBuilder:
    """Accumulates primitives as Python lists, then freezes them into arrays (local metres, radians)."""

    def __init__(self) -> None:
        self.boxes: list[tuple] = []
        self.cyl: list[tuple] = []
        self.ell: list[tuple] = []

    def box(
        self,
        cx: float,
        cy: float,
        cz: float,
        hx: float,
        hy: float,
        hz: float,
        yaw: float,
        mat: int,
        porosity: float = 0.0,
        volumetric: bool = False,
    ) -> None:
        """A box centred at (cx, cy, cz) with half extents (hx, hy, hz) m, turned ``yaw`` rad about z."""
        self.boxes.append((cx, cy, cz, hx, hy, hz, yaw, int(mat), porosity, volumetric))

    def cylinder(self, x: float, y: float, z0: float, z1: float, r: float, mat: int) -> None:
        """A vertical cylinder on axis (x, y) from z0 to z1 m, radius ``r`` m."""
        self.cyl.append((x, y, z0, z1, r, int(mat)))

    def ellipsoid(self, cx: float, cy: float, cz: float, rxy: float, rz: float, mat: int, porosity: float = 0.0) -> None:
        """A vertical-axis ellipsoid centred at (cx, cy, cz), radii ``rxy`` across and ``rz`` up (m)."""
        self.ell.append((cx, cy, cz, rxy, rz, int(mat), porosity))

    def freeze(self) -> tuple[Boxes, Cylinders, Ellipsoids]:
        """Everything added so far, as primitive arrays."""
        b = np.array(self.boxes, np.float64).reshape(-1, 10)
        c = np.array(self.cyl, np.float64).reshape(-1, 6)
        e = np.array(self.ell, np.float64).reshape(-1, 7)
        return (
            Boxes(
                b[:, 0:3].copy(),
                b[:, 3:6].copy(),
                b[:, 6].copy(),
                b[:, 7].astype(np.uint8),
                b[:, 8].astype(np.float32),
                b[:, 9].astype(bool),
            ),
            Cylinders(c[:, 0:2].copy(), c[:, 2].copy(), c[:, 3].copy(), c[:, 4].copy(), c[:, 5].astype(np.uint8)),
            Ellipsoids(e[:, 0:3].copy(), e[:, 3].copy(), e[:, 4].copy(), e[:, 5].astype(np.uint8), e[:, 6].astype(np.float32)),
        )


@dataclass
class Movers:
    """Cars driving along polylines at constant speed: position s(t) = s0 + v·t along ``paths[i]``.

    ``s0`` (N,) m, ``speed`` (N,) m/s, ``half`` (N, 3) half extents m, ``material`` (N,) :class:`Mat` values.
    """

    paths: list[np.ndarray] = field(default_factory=list)
    s0: np.ndarray = field(default_factory=lambda: np.zeros(0))
    speed: np.ndarray = field(default_factory=lambda: np.zeros(0))
    half: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    material: np.ndarray = field(default_factory=lambda: np.zeros(0, np.uint8))

    def __len__(self) -> int:
        return len(self.paths)
