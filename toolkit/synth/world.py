"""The synthetic world a virtual LiDAR looks at: ground height/material field plus solid primitives.

A :class:`World` holds, in a local metric frame (x east, y north, z up, metres; ``origin_xy`` gives the UTM
position of (0, 0)):

- ``roads``: road sections (centreline + :class:`~topotraj.toolkit.synth.roads.RoadStyle`), rendered lazily
  into 0.1 m ground tiles of height and material (asphalt, markings, curbs, sidewalks, grass, gravel…);
- a smooth terrain (gentle relief; a few metres in the rural profile) under everything;
- primitives: yaw-oriented boxes (buildings, cars, fences, hedges, signs), vertical cylinders (trunks,
  poles, pedestrians), vertical-axis ellipsoids (tree crowns, bushes);
- movers: cars driving along roads, instantiated as boxes at a scan's time.

Two builders: :func:`world_from_track` (roads laid under a recorded drive, e.g. real KITTI OXTS) and
:func:`world_from_network` (a generated network plus a drive routed through it). Both are deterministic
for a seed; every random choice comes from ``np.random.default_rng`` keyed by the seed and a purpose.
"""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass, field
from enum import IntEnum

import cv2
import numpy as np

from ..geo import arc_length, densify, interpolate_at, resample
from ..track import PoseTrack
from .roads import Drive, Road, RoadNetwork, RoadStyle, _offset_polyline, random_style

GROUND_CELL_M = 0.1
"""Resolution of the ground height/material field (curbs and markings need ≤ 0.1 m)."""
TILE_CELLS = 256
TILE_M = GROUND_CELL_M * TILE_CELLS
CAMBER = 0.02
"""Cross slope of urban asphalt from the crown to the gutter (2 %)."""


# -- materials ------------------------------------------------------------------------------------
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
    vegetation stands above the ground surface (rays stop up to this much early); porosity: default share
    of rays that pass straight through (foliage, fences).
    """

    reflectance: np.ndarray
    spread: np.ndarray
    incidence_exp: np.ndarray
    roughness_m: np.ndarray


def _material_table() -> MaterialTable:
    rows = {
        # mat: (reflectance, spread, incidence exponent, roughness). Reflectance on KITTI's scale (the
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


# -- terrain ---------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Terrain:
    """Smooth relief: a sum of plane waves, z = Σ a_i sin(k_i · p + φ_i) metres.

    Attributes: wave vectors ``k`` (W, 2) in rad/m, amplitudes ``amp`` (W,) m, phases ``phase`` (W,) rad.
    """

    k: np.ndarray
    amp: np.ndarray
    phase: np.ndarray

    @staticmethod
    def random(rng: np.random.Generator, relief_m: float, wavelength_m: tuple[float, float]) -> Terrain:
        n = 6
        lam = rng.uniform(*wavelength_m, n)
        ang = rng.uniform(0, 2 * np.pi, n)
        k = (2 * np.pi / lam)[:, None] * np.stack([np.cos(ang), np.sin(ang)], axis=1)
        amp = rng.uniform(0.3, 1.0, n)
        amp *= relief_m / np.sqrt(0.5 * np.sum(amp**2))  # overall std ≈ relief_m
        return Terrain(k=k, amp=amp, phase=rng.uniform(0, 2 * np.pi, n))

    def height(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Terrain height (m) at local (x, y) (any matching shapes)."""
        x = np.asarray(x, np.float64)
        y = np.asarray(y, np.float64)
        z = np.zeros(np.broadcast(x, y).shape)
        for (kx, ky), a, p in zip(self.k, self.amp, self.phase):
            z += a * np.sin(kx * x + ky * y + p)
        return z

    def height_grid(self, xs: np.ndarray, ys: np.ndarray) -> np.ndarray:
        """Terrain on the grid ``ys`` (rows) × ``xs`` (columns) as float32, by sin(a + b) = sin a cos b + cos a sin b."""
        z = np.zeros((len(ys), len(xs)))
        for (kx, ky), a, p in zip(self.k, self.amp, self.phase):
            ax, ay = kx * np.asarray(xs) + p, ky * np.asarray(ys)
            z += a * (np.outer(np.cos(ay), np.sin(ax)) + np.outer(np.sin(ay), np.cos(ax)))
        return z.astype(np.float32)

    def gradient(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(dz/dx, dz/dy) at local (x, y)."""
        x = np.asarray(x, np.float64)
        y = np.asarray(y, np.float64)
        gx = np.zeros(np.broadcast(x, y).shape)
        gy = np.zeros_like(gx)
        for (kx, ky), a, p in zip(self.k, self.amp, self.phase):
            c = a * np.cos(kx * x + ky * y + p)
            gx += kx * c
            gy += ky * c
        return gx, gy


# -- primitives ------------------------------------------------------------------------------------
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


class _Builder:
    """Accumulates primitives as Python lists, then freezes them into arrays."""

    def __init__(self) -> None:
        self.boxes: list[tuple] = []
        self.cyl: list[tuple] = []
        self.ell: list[tuple] = []

    def box(self, cx, cy, cz, hx, hy, hz, yaw, mat, porosity=0.0, volumetric=False) -> None:
        self.boxes.append((cx, cy, cz, hx, hy, hz, yaw, int(mat), porosity, volumetric))

    def cylinder(self, x, y, z0, z1, r, mat) -> None:
        self.cyl.append((x, y, z0, z1, r, int(mat)))

    def ellipsoid(self, cx, cy, cz, rxy, rz, mat, porosity=0.0) -> None:
        self.ell.append((cx, cy, cz, rxy, rz, int(mat), porosity))

    def freeze(self) -> tuple[Boxes, Cylinders, Ellipsoids]:
        b = np.array(self.boxes, np.float64).reshape(-1, 10)
        c = np.array(self.cyl, np.float64).reshape(-1, 6)
        e = np.array(self.ell, np.float64).reshape(-1, 7)
        return (
            Boxes(b[:, 0:3].copy(), b[:, 3:6].copy(), b[:, 6].copy(), b[:, 7].astype(np.uint8),
                  b[:, 8].astype(np.float32), b[:, 9].astype(bool)),
            Cylinders(c[:, 0:2].copy(), c[:, 2].copy(), c[:, 3].copy(), c[:, 4].copy(), c[:, 5].astype(np.uint8)),
            Ellipsoids(e[:, 0:3].copy(), e[:, 3].copy(), e[:, 4].copy(), e[:, 5].astype(np.uint8), e[:, 6].astype(np.float32)),
        )


@dataclass
class Movers:
    """Cars driving along polylines at constant speed: position s(t) = s0 + v·t along ``paths[i]``."""

    paths: list[np.ndarray] = field(default_factory=list)
    s0: np.ndarray = field(default_factory=lambda: np.zeros(0))
    speed: np.ndarray = field(default_factory=lambda: np.zeros(0))
    half: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    material: np.ndarray = field(default_factory=lambda: np.zeros(0, np.uint8))

    def __len__(self) -> int:
        return len(self.paths)


# -- the world -------------------------------------------------------------------------------------
@dataclass
class World:
    """A seeded synthetic scene; see the module docstring. Geometry is in local metres (see ``origin_xy``).

    Attributes:
        profile: "urban" or "rural".
        seed: the seed everything was drawn from.
        origin_xy: (2,) UTM easting/northing of local (0, 0); ``crs`` its CRS.
        roads: road sections; ``junctions`` (J, 3) x, y, radius of intersection areas.
        crossings: (C, 5) zebra crossings: x, y, direction (rad, along the road), road width, depth (m).
        terrain: the relief under everything.
        boxes / cylinders / ellipsoids: static primitives (z is absolute, terrain included).
        movers: moving cars.
        drive_path: (N, 2) the drive the world was built around (local), ``drive_centreline`` (M, 2) the
            road centre under it in drive order (what the clicker simplifies).
    """

    profile: str
    seed: int
    origin_xy: np.ndarray
    crs: str
    roads: list[Road]
    junctions: np.ndarray
    crossings: np.ndarray
    terrain: Terrain
    boxes: Boxes
    cylinders: Cylinders
    ellipsoids: Ellipsoids
    movers: Movers
    drive_path: np.ndarray
    drive_centreline: np.ndarray
    meta: dict = field(default_factory=dict)
    _tiles: OrderedDict[tuple[int, int], tuple[np.ndarray, np.ndarray]] = field(default_factory=OrderedDict, repr=False)
    _road_cache: list | None = field(default=None, repr=False)
    max_tiles: int = 400

    # -- ground ------------------------------------------------------------------------------
    def to_local(self, utm_xy: np.ndarray) -> np.ndarray:
        return np.asarray(utm_xy, np.float64) - self.origin_xy

    def ground_tile(self, tx: int, ty: int) -> tuple[np.ndarray, np.ndarray]:
        """(height (T, T) float32 m, material (T, T) uint8) of tile (tx, ty); row = y, column = x.

        Tile (tx, ty) covers x ∈ [tx·T, (tx+1)·T), y likewise, T = TILE_M. Content depends only on the world
        and the tile index (not on the order tiles are asked for), so renders are reproducible.
        """
        key = (tx, ty)
        hit = self._tiles.get(key)
        if hit is not None:
            self._tiles.move_to_end(key)
            return hit
        tile = _render_tile(self, tx, ty)
        self._tiles[key] = tile
        if len(self._tiles) > self.max_tiles:
            self._tiles.popitem(last=False)
        return tile

    def ground_at(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Ground height (N,) m and material (N,) at local points (N, 2), via the tiles (slow path, any points)."""
        xy = np.asarray(xy, np.float64).reshape(-1, 2)
        ix = np.floor(xy[:, 0] / GROUND_CELL_M).astype(np.int64)
        iy = np.floor(xy[:, 1] / GROUND_CELL_M).astype(np.int64)
        tx, ty = ix // TILE_CELLS, iy // TILE_CELLS
        h = np.empty(len(xy), np.float32)
        m = np.empty(len(xy), np.uint8)
        keys = np.stack([tx, ty], axis=1)
        for k in np.unique(keys, axis=0):
            sel = (tx == k[0]) & (ty == k[1])
            th, tm = self.ground_tile(int(k[0]), int(k[1]))
            h[sel] = th[iy[sel] - k[1] * TILE_CELLS, ix[sel] - k[0] * TILE_CELLS]
            m[sel] = tm[iy[sel] - k[1] * TILE_CELLS, ix[sel] - k[0] * TILE_CELLS]
        return h, m

    # -- vehicle ------------------------------------------------------------------------------
    def vehicle_states(self, track: PoseTrack, wheelbase_m: float = 2.7, track_m: float = 1.6,
                       body_motion_deg: float = 0.25) -> VehicleStates:
        """Height of the road under each pose and the body's roll/pitch, signed like KITTI OXTS.

        The four wheels stand on the ground field (terrain, road camber, ruts), the body follows their plane
        (pitch > 0 nose down, roll > 0 left side up), plus a smooth suspension sway of about
        ``body_motion_deg`` (1-σ, 0.4–2 Hz; KITTI's OXTS shows ≈ 0.3° after removing the slow part).
        """
        xy = self.to_local(track.xy)
        yaw = track.yaw_rad
        f = np.stack([np.cos(yaw), np.sin(yaw)], axis=1) * (wheelbase_m / 2)
        left = np.stack([-np.sin(yaw), np.cos(yaw)], axis=1) * (track_m / 2)
        wheels = np.concatenate([xy + f + left, xy + f - left, xy - f + left, xy - f - left])
        h, _ = self.ground_at(wheels)
        fl, fr, rl, rr = h.astype(np.float64).reshape(4, -1)
        z = (fl + fr + rl + rr) / 4
        pitch = -np.arctan2((fl + fr - rl - rr) / 2, wheelbase_m)
        roll = np.arctan2((fl + rl - fr - rr) / 2, track_m)
        if body_motion_deg > 0 and len(track):
            rng = np.random.default_rng([self.seed, 31])
            t = (track.t_ns - track.t_ns[0]) * 1e-9
            amp = np.radians(body_motion_deg) / np.sqrt(3 / 2)
            for angle in (pitch, roll):
                for fq, ph in zip(rng.uniform(0.4, 2.0, 3), rng.uniform(0, 2 * np.pi, 3)):
                    angle += amp * np.sin(2 * np.pi * fq * t + ph)
        return VehicleStates(z_m=z, roll_rad=roll, pitch_rad=pitch)

    # -- movers -----------------------------------------------------------------------------
    def movers_at(self, t_s: float) -> Boxes:
        """The moving cars at time ``t_s`` (seconds since the drive started) as boxes (two per car)."""
        mv = self.movers
        if len(mv) == 0:
            return Boxes()
        b = _Builder()
        for i, path in enumerate(mv.paths):
            s = mv.s0[i] + mv.speed[i] * t_s
            total = arc_length(path)[-1]
            if not (2.0 < s < total - 2.0):
                continue
            p = interpolate_at(path, np.array([s - 1.0, s, s + 1.0]))
            d = p[2] - p[0]
            yaw = float(np.arctan2(d[1], d[0]))
            z = float(self.terrain.height(p[1, 0], p[1, 1]))
            _car(b, p[1, 0], p[1, 1], z, yaw, mv.half[i], int(mv.material[i]))
        boxes, _, _ = b.freeze()
        return boxes


@dataclass
class VehicleStates:
    """Per-pose body state from the world: ground height z (m, local), roll and pitch (rad, OXTS signs)."""

    z_m: np.ndarray
    roll_rad: np.ndarray
    pitch_rad: np.ndarray


# -- ground rendering ------------------------------------------------------------------------------
@dataclass
class _RoadDraw:
    """Pre-computed drawing of one road: offset polylines and marking pieces, all local metres."""

    style: RoadStyle
    centre: np.ndarray
    bbox: np.ndarray  # (4,) xmin, ymin, xmax, ymax incl. the cross-section
    sidewalks: list[tuple[np.ndarray, float]]  # (polyline, width)
    lines: list[tuple[np.ndarray, float]]  # solid markings (polyline, width)
    dashes: np.ndarray  # (K, 4) x1, y1, x2, y2 of dash pieces
    dash_width: float
    ditches: list[tuple[np.ndarray, float]]
    ruts: list[np.ndarray]


def _dash_pieces(poly: np.ndarray, dash_m: float, gap_m: float, phase_m: float) -> np.ndarray:
    """Straight pieces (K, 4) of a dashed line along ``poly``: ``dash_m`` on, ``gap_m`` off."""
    total = arc_length(poly)[-1]
    starts = np.arange(phase_m, total - dash_m, dash_m + gap_m)
    if len(starts) == 0:
        return np.zeros((0, 4))
    a = interpolate_at(poly, starts)
    b = interpolate_at(poly, starts + dash_m)
    return np.hstack([a, b])


def _prepare_roads(world: World) -> list[_RoadDraw]:
    out = []
    for k, road in enumerate(world.roads):
        st = road.style
        c = road.xy
        w2 = st.width_m / 2
        sidewalks, lines, ditches, ruts = [], [], [], []
        dashes = np.zeros((0, 4))
        if st.kind == "urban":
            if st.sidewalk_left_m > 0:
                sidewalks.append((_offset_polyline(c, w2 + st.sidewalk_left_m / 2), st.sidewalk_left_m))
            if st.sidewalk_right_m > 0:
                sidewalks.append((_offset_polyline(c, -(w2 + st.sidewalk_right_m / 2)), st.sidewalk_right_m))
            mid = _offset_polyline(c, st.driving_centre_m)
            if st.centre_line == 2:
                lines.append((mid, 0.12))
            elif st.centre_line == 1:
                dashes = _dash_pieces(mid, 3.0, 6.0, phase_m=(k * 2.3) % 9.0)
            if st.edge_lines:
                lines.append((_offset_polyline(c, w2 - st.parking_left_m - 0.25), 0.12))
                lines.append((_offset_polyline(c, -(w2 - st.parking_right_m - 0.25)), 0.12))
        else:
            reach = w2 + st.verge_m
            if st.ditch_left_m > 0:
                ditches.append((_offset_polyline(c, reach + st.ditch_left_m / 2), st.ditch_left_m))
            if st.ditch_right_m > 0:
                ditches.append((_offset_polyline(c, -(reach + st.ditch_right_m / 2)), st.ditch_right_m))
            if st.width_m >= 3.0:
                ruts = [_offset_polyline(c, 0.78), _offset_polyline(c, -0.78)]
        ext = st.half_extent_m + 1.0
        bbox = np.array([c[:, 0].min() - ext, c[:, 1].min() - ext, c[:, 0].max() + ext, c[:, 1].max() + ext])
        out.append(_RoadDraw(st, c, bbox, sidewalks, lines, dashes, 0.12, ditches, ruts))
    return out


def _lattice_hash(i: np.ndarray, j: np.ndarray, seed: int) -> np.ndarray:
    """Deterministic pseudo-random values in [−1, 1] at integer lattice points (any shapes)."""
    v = (i.astype(np.int64) * 73856093) ^ (j.astype(np.int64) * 19349663) ^ (seed * 83492791)
    v = (v ^ (v >> 13)) * 1274126177
    return ((v ^ (v >> 16)) & 0xFFFF) / 32767.5 - 1.0


def _value_noise(xs: np.ndarray, ys: np.ndarray, cell_m: float, seed: int, smooth: bool = True) -> np.ndarray:
    """Smooth deterministic noise ≈ [−1, 1] on the grid ``ys`` (rows) × ``xs`` (columns), local metres.

    Values live on a global lattice of ``cell_m`` spacing (so neighbouring tiles join seamlessly) and are
    interpolated by ``cv2.remap`` (bicubic when ``smooth``, else bilinear) — far cheaper than hashing every
    pixel.
    """
    gx = np.asarray(xs, np.float64) / cell_m
    gy = np.asarray(ys, np.float64) / cell_m
    ix0, iy0 = int(np.floor(gx.min())) - 2, int(np.floor(gy.min())) - 2
    nx, ny = int(np.floor(gx.max())) - ix0 + 4, int(np.floor(gy.max())) - iy0 + 4
    jj, ii = np.meshgrid(np.arange(ny) + iy0, np.arange(nx) + ix0, indexing="ij")
    lattice = _lattice_hash(ii, jj, seed).astype(np.float32)
    mx = np.ascontiguousarray(np.broadcast_to((gx - ix0).astype(np.float32)[None, :], (len(gy), len(gx))))
    my = np.ascontiguousarray(np.broadcast_to((gy - iy0).astype(np.float32)[:, None], (len(gy), len(gx))))
    return cv2.remap(lattice, mx, my, cv2.INTER_CUBIC if smooth else cv2.INTER_LINEAR)


def _render_tile(world: World, tx: int, ty: int) -> tuple[np.ndarray, np.ndarray]:
    """Draw the roads, markings, curbs, verges and ditches that touch tile (tx, ty); add the terrain."""
    if world._road_cache is None:
        world._road_cache = _prepare_roads(world)
    cell = GROUND_CELL_M
    margin = 48  # px drawn around the tile so blurs, thick lines and the camber are seamless across tiles
    n = TILE_CELLS + 2 * margin
    x0, y0 = tx * TILE_M - margin * cell, ty * TILE_M - margin * cell
    box = np.array([x0, y0, x0 + n * cell, y0 + n * cell])
    # canvas coordinates of a local point: u = (x − x0)/cell − 0.5 (pixel centres on integers), ×8 for shift=3
    def px(p: np.ndarray) -> np.ndarray:
        q = (p - np.array([x0, y0])) / cell - 0.5
        return np.round(q * 8).astype(np.int32)

    def near(poly: np.ndarray, pad: float) -> list[np.ndarray]:
        """The runs of ``poly`` inside the canvas box (+pad), as cv2 point arrays."""
        inside = ((poly[:, 0] > box[0] - pad) & (poly[:, 0] < box[2] + pad)
                  & (poly[:, 1] > box[1] - pad) & (poly[:, 1] < box[3] + pad))
        if not inside.any():
            return []
        inside = inside | np.r_[inside[1:], False] | np.r_[False, inside[:-1]]
        idx = np.flatnonzero(inside)
        runs = np.split(idx, np.flatnonzero(np.diff(idx) > 1) + 1)
        return [px(poly[r]).reshape(-1, 1, 2) for r in runs if len(r) >= 2]

    def thick(img: np.ndarray, poly: np.ndarray, width_m: float, value) -> None:
        w = max(1, round(width_m / cell))
        runs = near(poly, width_m)
        if runs:
            cv2.polylines(img, runs, False, value, thickness=w, lineType=cv2.LINE_8, shift=3)

    rng_key = world.seed & 0x7FFFFFFF
    gx = x0 + (np.arange(n) + 0.5) * cell  # (n,) column centres
    gy = y0 + (np.arange(n) + 0.5) * cell  # (n,) row centres
    roads = [r for r in world._road_cache
             if r.bbox[0] < box[2] and r.bbox[2] > box[0] and r.bbox[1] < box[3] and r.bbox[3] > box[1]]
    urban = world.profile == "urban"
    if world.profile == "flat":
        mat = np.full((TILE_CELLS, TILE_CELLS), int(world.meta.get("material", Mat.ASPHALT)), np.uint8)
        return np.zeros((TILE_CELLS, TILE_CELLS), np.float32), mat
    if urban:
        # Beyond the sidewalks: front yards and paved areas at about sidewalk level.
        patch = _value_noise(gx, gy, 9.0, rng_key + 11)
        mat = np.where(patch > 0.1, Mat.GRASS, Mat.SIDEWALK).astype(np.uint8)
        height = np.full((n, n), 0.10, np.float32)
    else:
        patch = _value_noise(gx, gy, 35.0, rng_key + 12)
        mat = np.where(patch > 0.2, Mat.FIELD, Mat.GRASS).astype(np.uint8)
        height = np.zeros((n, n), np.float32)
    if roads:
        asphalt = np.zeros((n, n), np.uint8)
        if urban:
            for r in roads:
                for poly, w in r.sidewalks:
                    thick(mat, poly, w + 0.05, int(Mat.SIDEWALK))
                    # the curb height is measured from the gutter, which the camber puts below the crown
                    thick(height, poly, w + 0.05, float(r.style.curb_height_m - CAMBER * r.style.width_m / 2))
            for r in roads:
                thick(asphalt, r.centre, r.style.width_m, 1)
            road_px = asphalt > 0
            mat[road_px] = Mat.ASPHALT
            # Camber: the asphalt falls off from the centre line by CAMBER per metre, with slight unevenness.
            crown = np.full((n, n), 255, np.uint8)
            for r in roads:
                thick(crown, r.centre, cell, 0)
            dist = cv2.distanceTransform(crown, cv2.DIST_L2, 5) * cell
            bumps = 0.012 * _value_noise(gx, gy, 2.5, rng_key + 21, False) + 0.005 * _value_noise(gx, gy, 0.7, rng_key + 22, False)
            height[road_px] = (-CAMBER * dist + bumps)[road_px]
            side_px = ~road_px
            height[side_px] += 0.5 * bumps[side_px]
            # Curb stones: the ring of non-road pixels touching the road.
            ring = (cv2.dilate(asphalt, np.ones((3, 3), np.uint8)) > 0) & ~road_px
            mat[ring] = Mat.CURB
            marks = np.zeros((n, n), np.uint8)
            for r in roads:
                for poly, w in r.lines:
                    thick(marks, poly, w, 1)
                d = r.dashes
                if len(d):
                    sel = ((np.minimum(d[:, 0], d[:, 2]) < box[2]) & (np.maximum(d[:, 0], d[:, 2]) > box[0])
                           & (np.minimum(d[:, 1], d[:, 3]) < box[3]) & (np.maximum(d[:, 1], d[:, 3]) > box[1]))
                    for a in d[sel]:
                        p = px(a.reshape(2, 2))
                        cv2.line(marks, tuple(p[0]), tuple(p[1]), 1, max(1, round(r.dash_width / cell)),
                                 cv2.LINE_8, 3)
            # No lane markings inside intersections.
            if len(world.junctions):
                j = world.junctions
                sel = (j[:, 0] + j[:, 2] > box[0]) & (j[:, 0] - j[:, 2] < box[2]) & (j[:, 1] + j[:, 2] > box[1]) & (j[:, 1] - j[:, 2] < box[3])
                for cx, cy, rad in j[sel]:
                    c = px(np.array([[cx, cy]]))[0]
                    cv2.circle(marks, (int(c[0]), int(c[1])), int(rad / cell * 8), 0, -1, cv2.LINE_8, 3)
            # Zebra crossings: bars along the road direction, 0.5 m wide, 0.5 m apart, across the road.
            if len(world.crossings):
                for cx, cy, ang, width, depth in world.crossings:
                    if not (box[0] - 10 < cx < box[2] + 10 and box[1] - 10 < cy < box[3] + 10):
                        continue
                    f = np.array([np.cos(ang), np.sin(ang)])
                    lft = np.array([-f[1], f[0]])
                    for off in np.arange(-width / 2 + 0.5, width / 2 - 0.25, 1.0):
                        q = np.array([cx, cy]) + lft * off
                        quad = np.array([q - f * depth / 2 - lft * 0.25, q + f * depth / 2 - lft * 0.25,
                                         q + f * depth / 2 + lft * 0.25, q - f * depth / 2 + lft * 0.25])
                        cv2.fillPoly(marks, [px(quad).reshape(-1, 1, 2)], 1, cv2.LINE_8, 3)
            mat[(marks > 0) & road_px] = Mat.MARKING
        else:
            dig = np.zeros((n, n), np.float32)
            for r in roads:
                for poly, w in r.ditches:
                    thick(dig, poly, w, float(r.style.ditch_depth_m))
            if dig.any():
                dig = cv2.GaussianBlur(dig, (0, 0), sigmaX=4.0)
                height -= dig
            for r in roads:
                thick(mat, r.centre, r.style.width_m + 2 * r.style.verge_m, int(Mat.GRASS))
            for r in roads:
                surf = Mat.DIRT if r.style.grass_strip else Mat.GRAVEL
                thick(asphalt, r.centre, r.style.width_m, int(surf))
            road_px = asphalt > 0
            mat[road_px] = asphalt[road_px]
            # Cambered, compacted track slightly above the verge; ruts a little lower.
            height[road_px] = np.maximum(height[road_px], 0.0) + 0.03
            ruts = np.zeros((n, n), np.uint8)
            strip = np.zeros((n, n), np.uint8)
            for r in roads:
                for poly in r.ruts:
                    thick(ruts, poly, 0.45, 1)
                if r.style.grass_strip:
                    thick(strip, r.centre, 0.7, 1)
            rut_px = (ruts > 0) & road_px
            height[rut_px] -= 0.04
            mat[rut_px] = Mat.DIRT
            strip_px = (strip > 0) & road_px
            mat[strip_px] = Mat.GRASS
            height[strip_px] += 0.03
    height += world.terrain.height_grid(gx, gy)
    s = slice(margin, margin + TILE_CELLS)
    return np.ascontiguousarray(height[s, s]), np.ascontiguousarray(mat[s, s])


# -- placing things along roads --------------------------------------------------------------------
class _Occupancy:
    """Coarse raster (0.5 m) of what is where, to keep objects off roads and out of each other.

    Bits: 1 asphalt, 2 sidewalk/verge, 4 the ego vehicle's corridor, 8 buildings/solid objects, 16 trees/poles.
    """

    CELL = 0.5

    def __init__(self, lo: np.ndarray, hi: np.ndarray) -> None:
        self.lo = lo - 20.0
        size = np.ceil((hi + 20.0 - self.lo) / self.CELL).astype(int)
        self.grid = np.zeros((size[1], size[0]), np.uint8)

    def _draw(self, pts: np.ndarray, pad_m: float, bit: int, draw) -> None:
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
        win = self.grid[lo[1]:hi[1], lo[0]:hi[0]]
        win |= layer * np.uint8(bit)

    def line(self, poly: np.ndarray, width_m: float, bit: int) -> None:
        w = max(1, round(width_m / self.CELL))
        self._draw(np.asarray(poly, np.float64), width_m, bit,
                   lambda img, q: cv2.polylines(img, [q], False, 1, thickness=w, lineType=cv2.LINE_8, shift=3))

    def polygon(self, quad: np.ndarray, bit: int) -> None:
        self._draw(np.asarray(quad, np.float64), 0.0, bit, lambda img, q: cv2.fillPoly(img, [q], 1, cv2.LINE_8, 3))

    def query(self, pts: np.ndarray) -> np.ndarray:
        """Bitwise OR of the cells under each of the points (N, 2) → (N,) uint8 (outside = 0)."""
        ij = np.floor((np.asarray(pts) - self.lo) / self.CELL).astype(int)
        ok = (ij[:, 0] >= 0) & (ij[:, 1] >= 0) & (ij[:, 0] < self.grid.shape[1]) & (ij[:, 1] < self.grid.shape[0])
        out = np.zeros(len(pts), np.uint8)
        out[ok] = self.grid[ij[ok, 1], ij[ok, 0]]
        return out


def _rect(cx: float, cy: float, hl: float, hw: float, yaw: float) -> np.ndarray:
    """Corners (4, 2) of a rectangle centred at (cx, cy), half length ``hl`` along ``yaw``, half width ``hw``."""
    c, s = np.cos(yaw), np.sin(yaw)
    f, l = np.array([c, s]), np.array([-s, c])
    ctr = np.array([cx, cy])
    return np.array([ctr + f * hl + l * hw, ctr - f * hl + l * hw, ctr - f * hl - l * hw, ctr + f * hl - l * hw])


def _rect_samples(cx: float, cy: float, hl: float, hw: float, yaw: float, step: float = 0.8) -> np.ndarray:
    """Points covering a rectangle (edges and interior, ≤ ``step`` apart) for occupancy tests."""
    u = np.linspace(-hl, hl, max(2, int(np.ceil(2 * hl / step)) + 1))
    v = np.linspace(-hw, hw, max(2, int(np.ceil(2 * hw / step)) + 1))
    uu, vv = np.meshgrid(u, v)
    c, s = np.cos(yaw), np.sin(yaw)
    return np.stack([cx + uu.ravel() * c - vv.ravel() * s, cy + uu.ravel() * s + vv.ravel() * c], axis=1)


def _frames(poly: np.ndarray, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Points (N, 2) and unit tangents (N, 2) of ``poly`` at arc lengths ``s``."""
    p = interpolate_at(poly, s)
    d = interpolate_at(poly, s + 1.0) - interpolate_at(poly, s - 1.0)
    d /= np.maximum(np.hypot(d[:, 0], d[:, 1]), 1e-9)[:, None]
    return p, d


def _car(b: _Builder, x: float, y: float, z: float, yaw: float, half: np.ndarray, mat: int) -> None:
    """A car as two boxes: body (wheels to the belt line) and a narrower, shorter cabin."""
    hl, hw, hh = half
    body_top = 0.55 * 2 * hh + 0.15
    b.box(x, y, z + (0.18 + body_top) / 2, hl, hw, (body_top - 0.18) / 2, yaw, mat)
    cab_h = 2 * hh + 0.15 - body_top
    f = np.array([np.cos(yaw), np.sin(yaw)])
    c = np.array([x, y]) - f * 0.12 * hl
    b.box(c[0], c[1], z + body_top + cab_h / 2, 0.55 * hl, 0.9 * hw, cab_h / 2, yaw, Mat.CAR if mat != Mat.CAR_DARK else Mat.CAR_DARK)


def _car_dims(rng: np.random.Generator) -> np.ndarray:
    kind = rng.random()
    if kind < 0.12:  # vans
        return np.array([rng.uniform(2.4, 2.8), rng.uniform(0.95, 1.05), rng.uniform(0.95, 1.1)])
    return np.array([rng.uniform(1.9, 2.4), rng.uniform(0.85, 0.95), rng.uniform(0.7, 0.78)])


def _car_mat(rng: np.random.Generator) -> int:
    return int(Mat.CAR_DARK if rng.random() < 0.3 else Mat.CAR)


def _tree(b: _Builder, x: float, y: float, z: float, rng: np.random.Generator, scale: float = 1.0) -> None:
    trunk_h = rng.uniform(1.8, 3.2) * scale
    r_trunk = rng.uniform(0.12, 0.28) * scale
    b.cylinder(x, y, z, z + trunk_h + 0.8, r_trunk, Mat.BARK)
    rxy = rng.uniform(1.6, 3.4) * scale
    rz = rxy * rng.uniform(0.8, 1.3)
    b.ellipsoid(x + rng.normal(0, 0.2), y + rng.normal(0, 0.2), z + trunk_h + 0.75 * rz, rxy, rz, Mat.FOLIAGE,
                porosity=rng.uniform(0.15, 0.4))


def _place_urban_side(b: _Builder, occ: _Occupancy, road: Road, side: int, rng: np.random.Generator,
                      terrain: Terrain, section: dict) -> None:
    """Buildings, trees, poles, signs, fences, pedestrians and parked cars along one side of an urban road."""
    st = road.style
    poly = road.xy
    total = arc_length(poly)[-1]
    w2 = st.width_m / 2
    sw = st.sidewalk_left_m if side > 0 else st.sidewalk_right_m
    park = st.parking_left_m if side > 0 else st.parking_right_m
    zt = lambda x, y: float(terrain.height(x, y))

    line = w2 + sw  # the property line behind the sidewalk

    def place_box(s_c: float, off: float, length: float, depth: float, height: float, mat: int, z_lift: float = 0.0,
                  blockers: int = 1 | 2 | 4 | 8, porosity: float = 0.0, volumetric: bool = False) -> bool:
        """A box along the road at arc length s_c, ``off`` m from the centre line; False if it would collide."""
        p, t = _frames(poly, np.array([s_c]))
        p, t = p[0], t[0]
        c = p + np.array([-t[1], t[0]]) * side * off
        yaw = float(np.arctan2(t[1], t[0]))
        if (occ.query(_rect_samples(c[0], c[1], length / 2, depth / 2, yaw, 0.5)) & blockers).any():
            return False
        z0 = zt(c[0], c[1]) + z_lift
        b.box(c[0], c[1], z0 + height / 2, length / 2, depth / 2, height / 2, yaw, mat, porosity, volumetric)
        occ.polygon(_rect(c[0], c[1], length / 2, depth / 2, yaw), 8)
        return True

    def garden_clutter(s_lo: float, s_hi: float, d_lo: float, d_hi: float, density: float) -> None:
        """Bushes, small trees, bins and garden walls between the property line and the houses."""
        for s_c in rng.uniform(s_lo, s_hi, rng.poisson(max(s_hi - s_lo, 0) / 6.0 * density)):
            p, t = _frames(poly, np.array([s_c]))
            q = p[0] + np.array([-t[0, 1], t[0, 0]]) * side * rng.uniform(d_lo, d_hi)
            if occ.query(q[None])[0] & (1 | 2 | 4 | 8 | 16):
                continue
            z0 = zt(q[0], q[1]) + 0.1
            u = rng.random()
            if u < 0.55:
                r = rng.uniform(0.5, 1.4)
                b.ellipsoid(q[0], q[1], z0 + 0.7 * r, r * rng.uniform(1.0, 1.5), r, Mat.HEDGE, 0.2)
            elif u < 0.8:
                _tree(b, q[0], q[1], z0, rng, scale=rng.uniform(0.6, 1.0))
            else:
                yaw = float(np.arctan2(t[0, 1], t[0, 0]))
                b.box(q[0], q[1], z0 + 0.5, 0.35, 0.35, 0.5, yaw, Mat.WALL if rng.random() < 0.5 else Mat.CAR_DARK)
            occ.line(np.array([q, q + 0.01]), 1.2, 16)

    style = section["frontage"] if side > 0 else section["frontage_right"]
    if style == "facade":
        # City block: a continuous building front at (or just behind) the property line, few gaps.
        h_mean = rng.uniform(9.0, 20.0)
        setback = rng.uniform(0.0, 1.5)
        s = rng.uniform(0, 4)
        while s < total - 4:
            length = rng.uniform(10.0, 30.0)
            depth = rng.uniform(10.0, 16.0)
            # place_box refuses a spot blocked by a side street or another road: that leaves a gap
            place_box(min(s + length / 2, total - 2), line + setback + rng.uniform(0, 0.6) + depth / 2, length,
                      depth, max(5.0, h_mean + rng.normal(0, 2.5)), Mat.FACADE if rng.random() < 0.85 else Mat.WALL,
                      -0.5)
            s += length + (rng.uniform(4.0, 12.0) if rng.random() < 0.15 else rng.uniform(0.0, 0.5))
    elif style == "garden":
        # Houses behind front gardens: hedge / fence / low wall on the property line, gates and driveways.
        kind = rng.choice(["hedge", "fence", "wall"], p=[0.45, 0.35, 0.2])
        s = rng.uniform(0, 3)
        while s < total - 3:
            length = rng.uniform(5.0, 22.0)
            s_c = min(s + length / 2, total - 1.5)
            if kind == "hedge":
                thick_m = rng.uniform(0.6, 1.2)
                place_box(s_c, line + 0.2 + thick_m / 2, length, thick_m, rng.uniform(1.0, 2.2), Mat.HEDGE, 0.1,
                          1 | 4 | 8, 0.1, True)
            elif kind == "fence":
                place_box(s_c, line + 0.25, length, 0.06, rng.uniform(0.9, 1.8), Mat.FENCE, 0.1, 1 | 4 | 8,
                          float(rng.choice([0.0, 0.3, 0.6])))
            else:
                place_box(s_c, line + 0.3, length, 0.25, rng.uniform(0.5, 1.2), Mat.WALL, 0.1, 1 | 4 | 8)
            s += length + rng.uniform(2.5, 5.0)  # gate / driveway
        h_mean = rng.uniform(6.0, 11.0)
        garden = rng.uniform(3.0, 8.0)
        s = rng.uniform(0, 6)
        while s < total - 4:
            length = rng.uniform(8.0, 15.0)
            depth = rng.uniform(8.0, 13.0)
            place_box(min(s + length / 2, total - 2), line + garden + rng.uniform(0, 2.0) + depth / 2, length, depth,
                      max(4.0, h_mean + rng.normal(0, 1.5)), Mat.FACADE if rng.random() < 0.8 else Mat.WALL, -0.5)
            gap = rng.uniform(3.0, 9.0)
            garden_clutter(s + length, s + length + gap, line + 1.0, line + garden + depth, 1.5)
            s += length + gap
        garden_clutter(0, total, line + 0.8, line + garden, 1.0)
    else:
        # Park or car park: trees and bushes, no buildings.
        garden_clutter(0, total, line + 0.5, line + 25.0, 2.5)

    # Trees in the sidewalk (tree pits near the curb).
    if rng.random() < section["trees"]:
        spacing = rng.uniform(6.0, 13.0)
        for s in np.arange(rng.uniform(0, spacing), total, spacing):
            s = s + rng.normal(0, 1.0)
            p, t = _frames(poly, np.array([s]))
            n = np.array([-t[0, 1], t[0, 0]]) * side
            q = p[0] + n * (w2 + min(0.9, sw / 2))
            if occ.query(q[None])[0] & (1 | 4 | 8 | 16):
                continue
            _tree(b, q[0], q[1], zt(q[0], q[1]) + st.curb_height_m, rng)
            occ.line(np.array([q, q + 0.01]), 1.0, 16)

    # Street lights and signs at the curb.
    spacing = rng.uniform(22.0, 40.0)
    for s in np.arange(rng.uniform(0, spacing), total, spacing):
        p, t = _frames(poly, np.array([s]))
        n = np.array([-t[0, 1], t[0, 0]]) * side
        q = p[0] + n * (w2 + 0.45)
        if occ.query(q[None])[0] & (1 | 4 | 8 | 16):
            continue
        z0 = zt(q[0], q[1]) + st.curb_height_m
        h = rng.uniform(5.5, 9.0)
        b.cylinder(q[0], q[1], z0, z0 + h, rng.uniform(0.07, 0.12), Mat.METAL)
        head = q - n * 1.0
        b.box(head[0], head[1], z0 + h - 0.1, 0.25, 0.6, 0.1, float(np.arctan2(n[1], n[0])) + np.pi / 2, Mat.METAL)
        occ.line(np.array([q, q + 0.01]), 0.6, 16)
    if rng.random() < 0.7:
        for s in rng.uniform(0, total, max(1, int(total / 60))):
            p, t = _frames(poly, np.array([s]))
            n = np.array([-t[0, 1], t[0, 0]]) * side
            q = p[0] + n * (w2 + 0.35)
            if occ.query(q[None])[0] & (1 | 4 | 8 | 16):
                continue
            z0 = zt(q[0], q[1]) + st.curb_height_m
            b.cylinder(q[0], q[1], z0, z0 + 2.6, 0.035, Mat.METAL)
            yaw = float(np.arctan2(t[0, 1], t[0, 0]))
            b.box(q[0], q[1], z0 + 2.3, 0.02, 0.32, 0.32, yaw, Mat.SIGN)
            occ.line(np.array([q, q + 0.01]), 0.5, 16)

    # Pedestrians on the sidewalk.
    for s in rng.uniform(0, total, rng.poisson(total / 120.0 * section["people"])):
        p, t = _frames(poly, np.array([s]))
        n = np.array([-t[0, 1], t[0, 0]]) * side
        q = p[0] + n * (w2 + rng.uniform(0.5, max(0.6, sw - 0.4)))
        if occ.query(q[None])[0] & (1 | 4 | 8 | 16):
            continue
        z0 = zt(q[0], q[1]) + st.curb_height_m
        b.cylinder(q[0], q[1], z0, z0 + rng.uniform(1.55, 1.9), rng.uniform(0.2, 0.28), Mat.PERSON)

    # Parked cars in the parking lane.
    if park > 0 and rng.random() < 0.9:
        fill = rng.uniform(0.6, 1.0)
        s = rng.uniform(0, 8)
        while s < total - 3:
            half = _car_dims(rng)
            sc = s + half[0]
            if rng.random() < fill:
                p, t = _frames(poly, np.array([sc]))
                n = np.array([-t[0, 1], t[0, 0]]) * side
                q = p[0] + n * (w2 - park / 2 + rng.normal(0, 0.12))
                yaw = float(np.arctan2(t[0, 1], t[0, 0])) + rng.normal(0, 0.03) + (np.pi if rng.random() < 0.5 and side > 0 else 0.0)
                if not (occ.query(_rect_samples(q[0], q[1], half[0], half[1], yaw, 0.5)) & (4 | 8)).any():
                    _car(b, q[0], q[1], zt(q[0], q[1]), yaw, half, _car_mat(rng))
                    occ.polygon(_rect(q[0], q[1], half[0], half[1], yaw), 8)
            s += 2 * half[0] + rng.uniform(0.4, 3.0)


def _place_rural_side(b: _Builder, occ: _Occupancy, road: Road, side: int, rng: np.random.Generator,
                      terrain: Terrain, section: dict) -> None:
    """Hedgerows, bushes, trees, forest edges, power-line poles and wire fences along one side of a track."""
    st = road.style
    poly = road.xy
    total = arc_length(poly)[-1]
    ditch = st.ditch_left_m if side > 0 else st.ditch_right_m
    edge = st.width_m / 2 + st.verge_m + ditch
    zt = lambda x, y: float(terrain.height(x, y))
    kind = section["rural_side"]
    if kind == "hedge":
        s = rng.uniform(0, 10)
        off = edge + rng.uniform(0.8, 3.0)
        while s < total - 5:
            length = rng.uniform(20.0, 120.0)
            chunk_s = s
            h_mean = rng.uniform(1.6, 4.0)
            thick_m = rng.uniform(1.2, 3.0)
            while chunk_s < min(s + length, total - 2):
                cl = rng.uniform(1.5, 3.0)
                p, t = _frames(poly, np.array([chunk_s + cl / 2]))
                n = np.array([-t[0, 1], t[0, 0]]) * side
                c = p[0] + n * (off + thick_m / 2 + rng.normal(0, 0.1))
                yaw = float(np.arctan2(t[0, 1], t[0, 0]))
                if not (occ.query(_rect_samples(c[0], c[1], cl / 2, thick_m / 2, yaw, 0.6)) & (1 | 4)).any():
                    h = max(0.8, h_mean + rng.normal(0, 0.25))
                    z0 = zt(c[0], c[1])
                    b.box(c[0], c[1], z0 + h / 2, cl / 2 + 0.4, thick_m / 2, h / 2, yaw, Mat.HEDGE, 0.12, True)
                    if rng.random() < 0.5:  # a rounded bush bulging out of the hedge keeps the outline organic
                        q = c - n * thick_m * rng.uniform(0.2, 0.5)
                        r = rng.uniform(0.6, 1.2) * min(h, 2.0) / 1.6
                        b.ellipsoid(q[0], q[1], z0 + r * 0.8, r * 1.3, r, Mat.HEDGE, 0.15)
                    if rng.random() < 0.08:
                        _tree(b, c[0], c[1], z0, rng, scale=rng.uniform(1.0, 1.6))
                chunk_s += cl
            s += length + rng.uniform(5.0, 60.0)
    elif kind == "forest":
        for s in np.arange(rng.uniform(0, 4), total, rng.uniform(3.0, 6.0)):
            for _ in range(rng.integers(1, 4)):
                p, t = _frames(poly, np.array([s + rng.uniform(-2, 2)]))
                n = np.array([-t[0, 1], t[0, 0]]) * side
                q = p[0] + n * (edge + rng.uniform(1.0, 25.0))
                if occ.query(q[None])[0] & (1 | 4 | 16):
                    continue
                _tree(b, q[0], q[1], zt(q[0], q[1]), rng, scale=rng.uniform(1.1, 1.8))
                occ.line(np.array([q, q + 0.01]), 1.5, 16)
    elif kind == "open" and rng.random() < 0.4:  # wire fence with posts along a pasture
        off = edge + rng.uniform(0.5, 2.0)
        posts = np.arange(rng.uniform(0, 3), total, 3.0)
        p, t = _frames(poly, posts)
        n = np.stack([-t[:, 1], t[:, 0]], axis=1) * side
        q = p + n * off
        for k in range(len(q)):
            z0 = zt(q[k, 0], q[k, 1])
            b.cylinder(q[k, 0], q[k, 1], z0, z0 + 1.2, 0.06, Mat.BARK)
            if k + 1 < len(q):
                m = (q[k] + q[k + 1]) / 2
                d = q[k + 1] - q[k]
                b.box(m[0], m[1], z0 + 0.75, np.hypot(*d) / 2, 0.01, 0.4, float(np.arctan2(d[1], d[0])), Mat.FENCE, 0.85)
    # Scattered bushes and single trees in the verge / field edge.
    for s in rng.uniform(0, total, rng.poisson(total / 25.0 * section["bushes"])):
        p, t = _frames(poly, np.array([s]))
        n = np.array([-t[0, 1], t[0, 0]]) * side
        q = p[0] + n * (edge + rng.uniform(0.3, 12.0))
        if occ.query(q[None])[0] & (1 | 4 | 16):
            continue
        z0 = zt(q[0], q[1])
        if rng.random() < 0.3:
            _tree(b, q[0], q[1], z0, rng, scale=rng.uniform(1.0, 1.6))
        else:
            r = rng.uniform(0.5, 1.6)
            b.ellipsoid(q[0], q[1], z0 + 0.6 * r, r * rng.uniform(1.0, 1.6), r, Mat.HEDGE, 0.15)
        occ.line(np.array([q, q + 0.01]), 1.0, 16)
    # Power-line poles.
    if section["poles"] and side > 0:
        off = edge + rng.uniform(1.0, 4.0)
        for s in np.arange(rng.uniform(0, 40), total, rng.uniform(40.0, 60.0)):
            p, t = _frames(poly, np.array([s]))
            n = np.array([-t[0, 1], t[0, 0]]) * side
            q = p[0] + n * off
            if occ.query(q[None])[0] & (1 | 4):
                continue
            z0 = zt(q[0], q[1])
            b.cylinder(q[0], q[1], z0, z0 + rng.uniform(7.5, 10.0), 0.13, Mat.BARK)


def _sections(total_m: float, rng: np.random.Generator, lo: float = 80.0, hi: float = 300.0) -> np.ndarray:
    """Boundaries (K+1,) of sections of random length in [lo, hi] m covering [0, total]."""
    cuts = [0.0]
    while cuts[-1] < total_m:
        cuts.append(cuts[-1] + rng.uniform(lo, hi))
    cuts[-1] = total_m
    if len(cuts) > 2 and cuts[-1] - cuts[-2] < lo / 2:
        cuts.pop(-2)
    return np.array(cuts)


def _section_params(profile: str, rng: np.random.Generator) -> dict:
    """How densely one stretch of road is built up / planted, so scenes vary along the drive."""
    if profile == "urban":
        kinds, p = ["facade", "garden", "open"], [0.4, 0.5, 0.1]
        left = str(rng.choice(kinds, p=p))
        return {
            "frontage": left,
            "frontage_right": left if rng.random() < 0.7 else str(rng.choice(kinds, p=p)),
            "trees": rng.uniform(0.7, 1.0),
            "people": rng.uniform(0.0, 1.5),
            "movers": rng.uniform(0.3, 1.0),
        }
    return {
        "rural_side": str(rng.choice(["hedge", "open", "forest"], p=[0.45, 0.35, 0.2])),
        "bushes": rng.uniform(0.2, 1.0),
        "poles": bool(rng.random() < 0.4),
        "movers": rng.uniform(0.0, 0.3),
    }


# -- building worlds -------------------------------------------------------------------------------
def _populate(profile: str, seed: int, roads: list[Road], junctions: np.ndarray, drive_path: np.ndarray,
              terrain: Terrain) -> tuple[Boxes, Cylinders, Ellipsoids, Movers, np.ndarray]:
    """Place every object along every road; returns the primitives, the movers and zebra crossings."""
    allpts = np.vstack([r.xy for r in roads] + [drive_path])
    occ = _Occupancy(allpts.min(axis=0), allpts.max(axis=0))
    for r in roads:
        occ.line(r.xy, r.style.width_m, 1)
        side = 2 * max(r.style.sidewalk_left_m, r.style.sidewalk_right_m) + 2 * r.style.verge_m
        occ.line(r.xy, r.style.width_m + side, 2)
    occ.line(drive_path, 3.4, 4)
    for x, y, rad in junctions:
        occ.line(np.array([[x, y], [x + 0.01, y]]), 2 * rad, 1)
    b = _Builder()
    movers = Movers()
    mv_paths, mv_s0, mv_v, mv_half, mv_mat = [], [], [], [], []
    crossings = []
    for k, road in enumerate(roads):
        rr = np.random.default_rng([seed, 8, k])
        sec = _section_params(profile, rr)
        for side in (1, -1):
            if profile == "urban":
                _place_urban_side(b, occ, road, side, rr, terrain, sec)
            else:
                _place_rural_side(b, occ, road, side, rr, terrain, sec)
        # Oncoming traffic on the other lane.
        total = arc_length(road.xy)[-1]
        for _ in range(rr.poisson(total / 200.0 * sec["movers"])):
            lane = _offset_polyline(road.xy, road.style.lane_offset_m(False))[::-1]
            v = rr.uniform(6.0, 13.0)
            mv_paths.append(lane)
            mv_s0.append(rr.uniform(-300.0, total))
            mv_v.append(v)
            mv_half.append(_car_dims(rr))
            mv_mat.append(_car_mat(rr))
        # Zebra crossings at some intersection arms and mid-block.
        if profile == "urban":
            for x, y, rad in junctions:
                d = np.hypot(road.xy[:, 0] - x, road.xy[:, 1] - y)
                if d.min() > rad:
                    continue
                s_road = arc_length(road.xy)
                s_j = s_road[int(np.argmin(d))]
                for s_c in (s_j - rad - 2.5, s_j + rad + 2.5):
                    if 0 < s_c < total and rr.random() < 0.3:
                        p, t = _frames(road.xy, np.array([s_c]))
                        crossings.append((p[0, 0], p[0, 1], float(np.arctan2(t[0, 1], t[0, 0])),
                                          road.style.driving_width_m, 3.0))
            if total > 150 and rr.random() < 0.3:
                s_c = rr.uniform(30, total - 30)
                p, t = _frames(road.xy, np.array([s_c]))
                crossings.append((p[0, 0], p[0, 1], float(np.arctan2(t[0, 1], t[0, 0])), road.style.driving_width_m, 3.0))
    if mv_paths:
        movers = Movers(mv_paths, np.array(mv_s0), np.array(mv_v), np.array(mv_half), np.array(mv_mat, np.uint8))
    boxes, cyl, ell = b.freeze()
    return boxes, cyl, ell, movers, np.array(crossings, np.float64).reshape(-1, 5)


def _terrain_for(profile: str, seed: int) -> Terrain:
    rng = np.random.default_rng([seed, 5])
    if profile == "urban":
        return Terrain.random(rng, relief_m=0.6, wavelength_m=(250.0, 900.0))
    return Terrain.random(rng, relief_m=1.6, wavelength_m=(150.0, 700.0))


def world_from_network(net: RoadNetwork, drive: Drive, seed: int, extent_m: float = 200.0) -> World:
    """A world on a generated network: edges become roads, ≥ 3-way nodes intersections.

    Only edges that come within ``extent_m`` of the drive are built and populated (the LiDAR sees ≤ 120 m),
    so a big network with a short drive stays cheap.
    """
    origin, crs = net.origin_utm()
    path = drive.path
    lo, hi = path.min(axis=0) - extent_m, path.max(axis=0) + extent_m
    near_drive = np.zeros(len(net.edges), bool)
    probe = path[:: max(1, len(path) // 400)]
    for e, poly in enumerate(net.polylines):
        if np.any((poly[:, 0] > lo[0]) & (poly[:, 0] < hi[0]) & (poly[:, 1] > lo[1]) & (poly[:, 1] < hi[1])):
            sub = poly[:: max(1, len(poly) // 50)]
            d2 = ((sub[:, None, :] - probe[None, :, :]) ** 2).sum(-1)
            near_drive[e] = d2.min() < extent_m**2
    roads = [Road(xy=net.polylines[e], style=net.styles[e], name=f"edge{e}") for e in np.flatnonzero(near_drive)]
    used = {i for e in np.flatnonzero(near_drive) for i in net.edges[e]}
    deg = np.zeros(len(net.nodes), int)
    for i, j in net.edges:
        deg[i] += 1
        deg[j] += 1
    junctions = []
    for i in sorted(used):
        if deg[i] >= 3:
            widths = [net.styles[e].width_m for e, (a, b) in enumerate(net.edges) if i in (a, b)]
            junctions.append((net.nodes[i, 0], net.nodes[i, 1], 0.5 * max(widths) + 1.5))
    junc = np.array(junctions, np.float64).reshape(-1, 3)
    terrain = _terrain_for(net.kind, seed)
    boxes, cyl, ell, movers, crossings = _populate(net.kind, seed, roads, junc, drive.path, terrain)
    return World(
        profile=net.kind, seed=seed, origin_xy=origin, crs=crs, roads=roads, junctions=junc,
        crossings=crossings, terrain=terrain, boxes=boxes, cylinders=cyl, ellipsoids=ell, movers=movers,
        drive_path=drive.path, drive_centreline=drive.centreline,
        meta={"source": "network", "edges": int(near_drive.sum())},
    )


def empty_world(origin_xy: tuple[float, float] = (456000.0, 5427000.0), crs: str = "EPSG:32632",
                material: Mat = Mat.ASPHALT, seed: int = 0) -> World:
    """A flat, empty plane of one material at z = 0 (no roads, no relief, no objects), for sensor checks.

    Add primitives by assigning ``world.boxes`` / ``cylinders`` / ``ellipsoids`` before creating a
    :class:`~topotraj.toolkit.synth.lidar.LidarSimulator`.
    """
    flat = Terrain(k=np.zeros((0, 2)), amp=np.zeros(0), phase=np.zeros(0))
    return World(
        profile="flat", seed=seed, origin_xy=np.asarray(origin_xy, np.float64), crs=crs, roads=[],
        junctions=np.zeros((0, 3)), crossings=np.zeros((0, 5)), terrain=flat, boxes=Boxes(),
        cylinders=Cylinders(), ellipsoids=Ellipsoids(), movers=Movers(), drive_path=np.zeros((0, 2)),
        drive_centreline=np.zeros((0, 2)), meta={"source": "empty", "material": int(material)},
    )


def _heading(poly: np.ndarray) -> np.ndarray:
    d = np.gradient(poly, axis=0)
    return np.arctan2(d[:, 1], d[:, 0])


def _smooth(v: np.ndarray, n: int) -> np.ndarray:
    if n <= 1 or len(v) < 3:
        return v
    k = np.ones(n) / n
    pad = np.pad(v, (n // 2, n - 1 - n // 2), mode="edge")
    return np.convolve(pad, k, mode="valid")


def world_from_track(track: PoseTrack, profile: str = "urban", seed: int = 0, side_streets: bool = True) -> World:
    """Lay roads under a recorded drive (any :class:`PoseTrack`, e.g. real KITTI OXTS) and populate them.

    The drive is resampled every 2 m. Stretches that revisit an earlier stretch (same street, either
    direction) reuse its road; the others get new road sections whose centre is offset so the vehicle is
    in its lane. Urban: intersections where the drive crosses itself or turns, plus side streets; rural:
    tracks only. The world's local origin is the first pose rounded to whole metres.
    """
    if profile not in ("urban", "rural"):
        raise ValueError(f"profile {profile!r} is not 'urban' or 'rural'")
    if len(track) < 2:
        raise ValueError("the pose track needs at least two poses to lay a road under it")
    origin = np.round(track.xy[0])
    path_all = track.xy - origin
    total = arc_length(path_all)[-1]
    if total < 10.0:
        raise ValueError(f"the drive is only {total:.1f} m long; a world needs at least 10 m of driving")
    # A drive that only stands still has no direction; resample by distance and drop GNSS jitter.
    path = resample(path_all, 2.0)
    path = np.column_stack([_smooth(path[:, 0], 3), _smooth(path[:, 1], 3)])
    path[0], path[-1] = resample(path_all, 2.0)[[0, -1]]
    drive_path = path.copy()
    # The roads go on before the drive starts and after it ends (straight on), so first and last scans
    # look like any other.
    lead_m = 60.0
    d0 = path[0] - path[min(5, len(path) - 1)]
    d1 = path[-1] - path[max(0, len(path) - 6)]
    d0, d1 = d0 / max(np.hypot(*d0), 1e-9), d1 / max(np.hypot(*d1), 1e-9)
    steps = np.arange(2.0, lead_m + 1e-9, 2.0)
    pre = path[0] + d0[None, :] * steps[::-1, None]
    post = path[-1] + d1[None, :] * steps[:, None]
    n_pre, n_drive = len(pre), len(path)
    path = np.vstack([pre, path, post])
    n = len(path)
    s = arc_length(path)
    total = float(s[-1])
    head = _heading(path)
    rng = np.random.default_rng([seed, 1])

    # Which stretches revisit an earlier road? Spatial hash of road-owning points, 8 m cells.
    cell = 8.0
    owners: dict[tuple[int, int], list[int]] = {}
    covered = np.zeros(n, bool)
    owner_of = np.arange(n)
    for i in range(n):
        key = (int(path[i, 0] // cell), int(path[i, 1] // cell))
        best, best_d = -1, 6.0
        for dx in (-1, 0, 1):
            for dy in (-1, 0, 1):
                for j in owners.get((key[0] + dx, key[1] + dy), ()):
                    if s[i] - s[j] < 40.0:
                        continue
                    d = float(np.hypot(*(path[i] - path[j])))
                    if d < best_d and abs(np.cos(head[i] - head[j])) > 0.8:
                        best, best_d = j, d
        if best >= 0:
            covered[i] = True
            owner_of[i] = owner_of[best]
        else:
            owners.setdefault(key, []).append(i)
    # Runs shorter than 5 points (10 m) flip to their surroundings, so no slivers.
    for flag in (True, False):
        run_start = 0
        for i in range(1, n + 1):
            if i == n or covered[i] != covered[run_start]:
                if covered[run_start] == flag and i - run_start < 5 and run_start > 0 and i < n:
                    covered[run_start:i] = not flag
                    if flag:
                        owner_of[run_start:i] = np.arange(run_start, i)
                run_start = i

    # Road sections along the uncovered runs, with one style per section and a smooth lane offset.
    kind = profile
    cuts = _sections(total, rng)
    sec_idx = np.clip(np.searchsorted(cuts, s, side="right") - 1, 0, len(cuts) - 2)
    styles = [random_style(kind, np.random.default_rng([seed, 2, k])) for k in range(len(cuts) - 1)]
    lane = np.array([styles[k].lane_offset_m(True) for k in sec_idx])
    lane = _smooth(lane, 11)
    centre = _offset_polyline(path, 0.0) - lane[:, None] * np.stack([-np.sin(head), np.cos(head)], axis=1)
    centre = np.column_stack([_smooth(centre[:, 0], 5), _smooth(centre[:, 1], 5)])
    roads: list[Road] = []
    i = 0
    while i < n:
        if covered[i]:
            i += 1
            continue
        j = i
        while j < n and not covered[j]:
            j += 1
        a, z = max(0, i - 3), min(n, j + 3)
        # split the run at section boundaries
        k0 = a
        while k0 < z - 1:
            k1 = k0 + 1
            while k1 < z and sec_idx[k1] == sec_idx[k0]:
                k1 += 1
            lo, hi = max(a, k0 - 2), min(z, k1 + 2)
            if hi - lo >= 2:
                roads.append(Road(xy=densify(centre[lo:hi], 2.0), style=styles[sec_idx[k0]], name=f"drive{len(roads)}"))
            k0 = k1
        i = j
    drive_centre = centre[owner_of][n_pre:n_pre + n_drive]

    junctions: list[tuple[float, float, float]] = []
    if kind == "urban":
        w_of = np.array([styles[k].width_m for k in sec_idx])
        # Crossings of the drive with itself.
        step = 3
        for i in range(0, n, step):
            d = np.hypot(*(path - path[i]).T)
            far = np.abs(s - s[i]) > 30.0
            cand = np.flatnonzero(far & (d < 5.0) & (np.abs(np.cos(head - head[i])) < 0.6))
            if len(cand):
                junctions.append((centre[i, 0], centre[i, 1], 0.5 * max(w_of[i], w_of[cand].max()) + 1.5))
        # Turns: an intersection at the apex, and the streets the drive did not take.
        extra: list[tuple[np.ndarray, np.ndarray]] = []
        for i in range(6, n - 6):
            turn = np.angle(np.exp(1j * (head[i + 6] - head[i - 6])))
            if abs(turn) > np.radians(50) and abs(np.angle(np.exp(1j * (head[i + 1] - head[i - 1])))) >= abs(
                np.angle(np.exp(1j * (head[min(n - 1, i + 2)] - head[i])))
            ):
                if any(np.hypot(junc[0] - centre[i, 0], junc[1] - centre[i, 1]) < 25 for junc in junctions):
                    continue
                apex = centre[i]
                junctions.append((apex[0], apex[1], 0.5 * w_of[i] + 2.0))
                d_in = np.array([np.cos(head[i - 6]), np.sin(head[i - 6])])
                d_out = np.array([np.cos(head[i + 6]), np.sin(head[i + 6])])
                if rng.random() < 0.7:
                    extra.append((apex, d_in))  # straight on
                if rng.random() < 0.5:
                    extra.append((apex, -d_out))  # the other way at the junction
        # Side streets along the way.
        if side_streets:
            pos = rng.uniform(40, 120)
            while pos < total - 40:
                i = int(np.searchsorted(s, pos))
                if i < 6 or i >= n - 6:
                    break
                straight = abs(np.angle(np.exp(1j * (head[i + 5] - head[i - 5])))) < np.radians(12)
                near_j = any(np.hypot(junc[0] - centre[i, 0], junc[1] - centre[i, 1]) < 30 for junc in junctions)
                if straight and not near_j and not covered[i] and rng.random() < 0.65:
                    t = np.array([np.cos(head[i]), np.sin(head[i])])
                    left = np.array([-t[1], t[0]])
                    ang = rng.normal(0, np.radians(10))
                    rot = np.array([[np.cos(ang), -np.sin(ang)], [np.sin(ang), np.cos(ang)]])
                    sides = [1, -1] if rng.random() < 0.4 else [int(rng.choice([1, -1]))]
                    for sd in sides:
                        extra.append((centre[i], rot @ (left * sd)))
                    junctions.append((centre[i, 0], centre[i, 1], 0.5 * w_of[i] + 2.0))
                pos += rng.uniform(60, 200)
        # Lay the extra streets, cut short before they run into the drive's corridor elsewhere.
        drive_corridor = _Occupancy(path.min(axis=0), path.max(axis=0))
        drive_corridor.line(path, 14.0, 1)
        for start, direction in extra:
            length = rng.uniform(35.0, 100.0)
            pts = start + direction[None, :] * np.arange(0.0, length, 2.0)[:, None]
            hit = drive_corridor.query(pts)
            beyond = np.flatnonzero((np.arange(len(pts)) * 2.0 > 14.0) & (hit > 0))
            if len(beyond):
                pts = pts[: max(0, beyond[0] - 4)]
            if len(pts) < 8:
                continue
            st = random_style("urban", np.random.default_rng([seed, 3, len(roads)]))
            roads.append(Road(xy=densify(pts, 2.0), style=st, name=f"side{len(roads)}"))
        # Merge junction discs closer than 12 m.
        merged: list[tuple[float, float, float]] = []
        for jx, jy, jr in junctions:
            for m, (mx, my, mr) in enumerate(merged):
                if np.hypot(jx - mx, jy - my) < 12.0:
                    merged[m] = ((mx + jx) / 2, (my + jy) / 2, max(mr, jr))
                    break
            else:
                merged.append((jx, jy, jr))
        junctions = merged
    junc = np.array(junctions, np.float64).reshape(-1, 3)
    terrain = _terrain_for(profile, seed)
    boxes, cyl, ell, movers, crossings = _populate(profile, seed, roads, junc, path, terrain)
    return World(
        profile=profile, seed=seed, origin_xy=origin, crs=track.crs, roads=roads, junctions=junc,
        crossings=crossings, terrain=terrain, boxes=boxes, cylinders=cyl, ellipsoids=ell, movers=movers,
        drive_path=drive_path, drive_centreline=drive_centre,
        meta={"source": track.source or "pose track", "revisited_share": float(covered.mean())},
    )
