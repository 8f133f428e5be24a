"""The one definition of the bird's-eye-view grid that every stage uses.

Ego frame: x = right, y = forward, metres (SPEC §2). Image frame: column grows with x, row grows
backwards (row 0 is ``y_max`` ahead of the vehicle). With the paper grid the ego sits at row 200,
column 200 of a 300 × 400 raster.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from .errors import ConfigError


@dataclass(frozen=True)
class BevGrid:
    """Axis-aligned ego-frame box and square cell size.

    Attributes are metres; ``z_*`` apply after the sensor-height shift (ground ≈ z = 0).
    """

    x_min_m: float = -32.0
    y_min_m: float = -16.0
    z_min_m: float = -2.5
    x_max_m: float = 32.0
    y_max_m: float = 32.0
    z_max_m: float = 3.5
    cell_m: float = 0.16

    def __post_init__(self) -> None:
        for lo, hi, axis in (
            (self.x_min_m, self.x_max_m, "x"),
            (self.y_min_m, self.y_max_m, "y"),
            (self.z_min_m, self.z_max_m, "z"),
        ):
            if not hi > lo:
                raise ConfigError(f"grid {axis} range [{lo}, {hi}] is empty: the maximum must exceed the minimum")
        if self.cell_m <= 0:
            raise ConfigError(f"grid cell size {self.cell_m} m must be positive")
        for extent, axis in ((self.x_max_m - self.x_min_m, "x"), (self.y_max_m - self.y_min_m, "y")):
            cells = extent / self.cell_m
            if abs(cells - round(cells)) > 1e-6:
                raise ConfigError(
                    f"grid {axis} extent {extent} m is not a whole number of {self.cell_m} m cells "
                    f"({cells:.3f}); change the range or the cell size"
                )

    # -- derived sizes -------------------------------------------------------------------------
    @property
    def height(self) -> int:
        """Rows H (along y)."""
        return int(round((self.y_max_m - self.y_min_m) / self.cell_m))

    @property
    def width(self) -> int:
        """Columns W (along x)."""
        return int(round((self.x_max_m - self.x_min_m) / self.cell_m))

    @property
    def shape(self) -> tuple[int, int]:
        """(H, W)."""
        return (self.height, self.width)

    def scaled_shape(self, scale: float) -> tuple[int, int]:
        """(H, W) of a raster at ``scale`` × resolution, as the reference computes it (truncation)."""
        return (int(self.height * scale), int(self.width * scale))

    @property
    def point_cloud_range(self) -> list[float]:
        """[xmin, ymin, zmin, xmax, ymax, zmax] as in the reference configs."""
        return [self.x_min_m, self.y_min_m, self.z_min_m, self.x_max_m, self.y_max_m, self.z_max_m]

    # -- metre <-> pixel ------------------------------------------------------------------------
    def to_pixel(self, xy: np.ndarray) -> np.ndarray:
        """Ego metres (..., 2) → continuous image coordinates (..., 2) as (col, row), full resolution."""
        xy = np.asarray(xy, dtype=np.float64)
        col = (xy[..., 0] - self.x_min_m) / self.cell_m
        row = (self.y_max_m - xy[..., 1]) / self.cell_m
        return np.stack([col, row], axis=-1)

    def to_metres(self, colrow: np.ndarray) -> np.ndarray:
        """Continuous image coordinates (..., 2) as (col, row) → ego metres (..., 2)."""
        colrow = np.asarray(colrow, dtype=np.float64)
        x = colrow[..., 0] * self.cell_m + self.x_min_m
        y = self.y_max_m - colrow[..., 1] * self.cell_m
        return np.stack([x, y], axis=-1)

    def cell_index(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Ego metres (N, 2) → integer (row, col) of the containing cell, clamped to the raster (SPEC §4)."""
        xy = np.asarray(xy, dtype=np.float64)
        col = np.floor((xy[..., 0] - self.x_min_m) / self.cell_m).astype(np.int64)
        row = np.floor((self.y_max_m - xy[..., 1]) / self.cell_m).astype(np.int64)
        return np.clip(row, 0, self.height - 1), np.clip(col, 0, self.width - 1)

    @property
    def ego_pixel(self) -> tuple[int, int]:
        """(row, col) of the cell that holds the ego origin."""
        row, col = self.cell_index(np.zeros((1, 2)))
        return int(row[0]), int(col[0])

    # -- normalised regression targets ------------------------------------------------------------
    def normalise(self, xy: np.ndarray) -> np.ndarray:
        """Ego metres (..., 2) → (u, v) in [0, 1] over the grid: u = (x - xmin)/Wm, v = (ymax - y)/Hm."""
        xy = np.asarray(xy)
        u = (xy[..., 0] - self.x_min_m) / (self.x_max_m - self.x_min_m)
        v = (self.y_max_m - xy[..., 1]) / (self.y_max_m - self.y_min_m)
        return np.stack([u, v], axis=-1)

    def denormalise(self, uv: np.ndarray) -> np.ndarray:
        """(u, v) (..., 2) → ego metres (..., 2); inverse of :meth:`normalise`."""
        uv = np.asarray(uv)
        x = uv[..., 0] * (self.x_max_m - self.x_min_m) + self.x_min_m
        y = self.y_max_m - uv[..., 1] * (self.y_max_m - self.y_min_m)
        return np.stack([x, y], axis=-1)

    # -- (de)serialisation ----------------------------------------------------------------------
    def to_dict(self) -> dict[str, float]:
        return asdict(self)

    def differences(self, stated: dict) -> list[tuple[str, float, float]]:
        """(field, stated value, this grid's value) for every field of ``stated`` that disagrees with this grid."""
        mine = self.to_dict()
        return [(k, float(v), mine[k]) for k, v in stated.items() if k in mine and float(v) != mine[k]]

    @classmethod
    def from_dict(cls, d: dict) -> BevGrid:
        return cls(**{k: float(d[k]) for k in cls.__dataclass_fields__})


PAPER_GRID = BevGrid()
"""The reference grid: [-32, -16, -2.5, 32, 32, 3.5] m, 0.16 m cells → 300 × 400."""
