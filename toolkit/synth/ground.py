"""The ground of a synthetic world: roads drawn into 0.1 m tiles of height (m) and :class:`Mat`.

Town roads get sidewalks, curbs, camber, lane markings and zebra crossings; country tracks get verges,
ditches, ruts and grass strips. The terrain's relief is added on top.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import cv2
import numpy as np

from ..geo import arc_length, interpolate_at
from .materials import Mat
from .roads import Road, RoadStyle, offset_polyline

if TYPE_CHECKING:
    from .world import World

GROUND_CELL_M = 0.1
"""Resolution of the ground height/material field (curbs and markings need ≤ 0.1 m)."""
TILE_CELLS = 256
TILE_M = GROUND_CELL_M * TILE_CELLS
CAMBER = 0.02
"""Cross slope of urban asphalt from the crown to the gutter (2 %)."""
MARGIN_PX = 48
"""Pixels drawn around a tile so blurs, thick lines and the camber are seamless across tiles."""


# -- roads, prepared once per world ----------------------------------------------------------------
@dataclass
class RoadDraw:
    """Pre-computed drawing of one road: offset polylines and marking pieces, all local metres."""

    style: RoadStyle
    centre: np.ndarray
    bbox: np.ndarray  # (4,) xmin, ymin, xmax, ymax incl. the cross-section
    sidewalks: list[tuple[np.ndarray, float]]  # (polyline, width m)
    lines: list[tuple[np.ndarray, float]]  # solid markings (polyline, width m)
    dashes: np.ndarray  # (K, 4) x1, y1, x2, y2 of dash pieces
    dash_width: float
    ditches: list[tuple[np.ndarray, float]]  # (polyline, width m)
    ruts: list[np.ndarray]


def dash_pieces(poly: np.ndarray, dash_m: float, gap_m: float, phase_m: float) -> np.ndarray:
    """Straight pieces (K, 4) of a dashed line along ``poly``: ``dash_m`` on, ``gap_m`` off (m)."""
    total = arc_length(poly)[-1]
    starts = np.arange(phase_m, total - dash_m, dash_m + gap_m)
    if len(starts) == 0:
        return np.zeros((0, 4))
    a = interpolate_at(poly, starts)
    b = interpolate_at(poly, starts + dash_m)
    return np.hstack([a, b])


def prepare_roads(roads: list[Road]) -> list[RoadDraw]:
    """The sidewalks, markings, ditches and ruts of every road, as polylines to draw into tiles."""
    out = []
    for k, road in enumerate(roads):
        st = road.style
        c = road.xy
        w2 = st.width_m / 2
        sidewalks, lines, ditches, ruts = [], [], [], []
        dashes = np.zeros((0, 4))
        if st.kind == "urban":
            if st.sidewalk_left_m > 0:
                sidewalks.append((offset_polyline(c, w2 + st.sidewalk_left_m / 2), st.sidewalk_left_m))
            if st.sidewalk_right_m > 0:
                sidewalks.append((offset_polyline(c, -(w2 + st.sidewalk_right_m / 2)), st.sidewalk_right_m))
            mid = offset_polyline(c, st.driving_centre_m)
            if st.centre_line == 2:
                lines.append((mid, 0.12))
            elif st.centre_line == 1:
                dashes = dash_pieces(mid, 3.0, 6.0, phase_m=(k * 2.3) % 9.0)
            if st.edge_lines:
                lines.append((offset_polyline(c, w2 - st.parking_left_m - 0.25), 0.12))
                lines.append((offset_polyline(c, -(w2 - st.parking_right_m - 0.25)), 0.12))
        else:
            reach = w2 + st.verge_m
            if st.ditch_left_m > 0:
                ditches.append((offset_polyline(c, reach + st.ditch_left_m / 2), st.ditch_left_m))
            if st.ditch_right_m > 0:
                ditches.append((offset_polyline(c, -(reach + st.ditch_right_m / 2)), st.ditch_right_m))
            if st.width_m >= 3.0:
                ruts = [offset_polyline(c, 0.78), offset_polyline(c, -0.78)]
        ext = st.half_extent_m + 1.0
        bbox = np.array([c[:, 0].min() - ext, c[:, 1].min() - ext, c[:, 0].max() + ext, c[:, 1].max() + ext])
        out.append(RoadDraw(st, c, bbox, sidewalks, lines, dashes, 0.12, ditches, ruts))
    return out


# -- noise -----------------------------------------------------------------------------------------
def _lattice_hash(i: np.ndarray, j: np.ndarray, seed: int) -> np.ndarray:
    """Deterministic pseudo-random values in [−1, 1] at integer lattice points (any shapes)."""
    v = (i.astype(np.int64) * 73856093) ^ (j.astype(np.int64) * 19349663) ^ (seed * 83492791)
    v = (v ^ (v >> 13)) * 1274126177
    return ((v ^ (v >> 16)) & 0xFFFF) / 32767.5 - 1.0


def value_noise(xs: np.ndarray, ys: np.ndarray, cell_m: float, seed: int, smooth: bool = True) -> np.ndarray:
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


# -- the canvas one tile is drawn on ---------------------------------------------------------------
class _Canvas:
    """Tile (tx, ty) plus ``MARGIN_PX`` all round: ``n`` × ``n`` pixels of ``GROUND_CELL_M``, row = y.

    ``box`` (4,) is its extent xmin, ymin, xmax, ymax (m); ``gx`` / ``gy`` (n,) the column / row centres (m).
    """

    def __init__(self, tx: int, ty: int) -> None:
        cell = GROUND_CELL_M
        self.n = TILE_CELLS + 2 * MARGIN_PX
        self.x0, self.y0 = tx * TILE_M - MARGIN_PX * cell, ty * TILE_M - MARGIN_PX * cell
        self.box = np.array([self.x0, self.y0, self.x0 + self.n * cell, self.y0 + self.n * cell])
        self.gx = self.x0 + (np.arange(self.n) + 0.5) * cell
        self.gy = self.y0 + (np.arange(self.n) + 0.5) * cell

    def px(self, p: np.ndarray) -> np.ndarray:
        """Canvas coordinates ×8 (cv2 ``shift=3``) of local points: u = (x − x0)/cell − 0.5, centres on integers."""
        q = (p - np.array([self.x0, self.y0])) / GROUND_CELL_M - 0.5
        return np.round(q * 8).astype(np.int32)

    def near(self, poly: np.ndarray, pad: float) -> list[np.ndarray]:
        """The runs of ``poly`` inside the canvas box (+``pad`` m), as cv2 point arrays."""
        box = self.box
        inside = (
            (poly[:, 0] > box[0] - pad) & (poly[:, 0] < box[2] + pad) & (poly[:, 1] > box[1] - pad) & (poly[:, 1] < box[3] + pad)
        )
        if not inside.any():
            return []
        inside = inside | np.r_[inside[1:], False] | np.r_[False, inside[:-1]]
        idx = np.flatnonzero(inside)
        runs = np.split(idx, np.flatnonzero(np.diff(idx) > 1) + 1)
        return [self.px(poly[r]).reshape(-1, 1, 2) for r in runs if len(r) >= 2]

    def thick(self, img: np.ndarray, poly: np.ndarray, width_m: float, value: float) -> None:
        """Draw ``poly`` into ``img`` as a line ``width_m`` (m) wide of ``value``."""
        w = max(1, round(width_m / GROUND_CELL_M))
        runs = self.near(poly, width_m)
        if runs:
            cv2.polylines(img, runs, False, value, thickness=w, lineType=cv2.LINE_8, shift=3)

    def zeros(self, dtype: type = np.uint8) -> np.ndarray:
        """An empty layer the size of the canvas."""
        return np.zeros((self.n, self.n), dtype)


# -- town ------------------------------------------------------------------------------------------
def _urban_base(cv: _Canvas, rng_key: int) -> tuple[np.ndarray, np.ndarray]:
    """Beyond the sidewalks: front yards and paved areas at about sidewalk level (material, height m)."""
    patch = value_noise(cv.gx, cv.gy, 9.0, rng_key + 11)
    mat = np.where(patch > 0.1, Mat.GRASS, Mat.SIDEWALK).astype(np.uint8)
    height = np.full((cv.n, cv.n), 0.10, np.float32)
    return mat, height


def _draw_sidewalks(cv: _Canvas, roads: list[RoadDraw], mat: np.ndarray, height: np.ndarray) -> None:
    """Sidewalks at curb height; the curb height is measured from the gutter, which the camber puts below the crown."""
    for r in roads:
        for poly, w in r.sidewalks:
            cv.thick(mat, poly, w + 0.05, int(Mat.SIDEWALK))
            cv.thick(height, poly, w + 0.05, float(r.style.curb_height_m - CAMBER * r.style.width_m / 2))


def _draw_camber(cv: _Canvas, roads: list[RoadDraw], road_px: np.ndarray, height: np.ndarray, rng_key: int) -> None:
    """The asphalt falls off from the centre line by ``CAMBER`` per metre, with slight unevenness (also beside it)."""
    crown = np.full((cv.n, cv.n), 255, np.uint8)
    for r in roads:
        cv.thick(crown, r.centre, GROUND_CELL_M, 0)
    dist = cv2.distanceTransform(crown, cv2.DIST_L2, 5) * GROUND_CELL_M
    bumps = 0.012 * value_noise(cv.gx, cv.gy, 2.5, rng_key + 21, False) + 0.005 * value_noise(
        cv.gx, cv.gy, 0.7, rng_key + 22, False
    )
    height[road_px] = (-CAMBER * dist + bumps)[road_px]
    side_px = ~road_px
    height[side_px] += 0.5 * bumps[side_px]


def _draw_lane_lines(cv: _Canvas, roads: list[RoadDraw], marks: np.ndarray) -> None:
    """Solid centre and edge lines, and the dashes of dashed centre lines."""
    box = cv.box
    for r in roads:
        for poly, w in r.lines:
            cv.thick(marks, poly, w, 1)
        d = r.dashes
        if len(d):
            sel = (
                (np.minimum(d[:, 0], d[:, 2]) < box[2])
                & (np.maximum(d[:, 0], d[:, 2]) > box[0])
                & (np.minimum(d[:, 1], d[:, 3]) < box[3])
                & (np.maximum(d[:, 1], d[:, 3]) > box[1])
            )
            for a in d[sel]:
                p = cv.px(a.reshape(2, 2))
                cv2.line(marks, tuple(p[0]), tuple(p[1]), 1, max(1, round(r.dash_width / GROUND_CELL_M)), cv2.LINE_8, 3)


def _clear_junctions(cv: _Canvas, junctions: np.ndarray, marks: np.ndarray) -> None:
    """No lane markings inside intersections (``junctions`` (J, 3): x, y, radius m)."""
    if not len(junctions):
        return
    j, box = junctions, cv.box
    sel = (
        (j[:, 0] + j[:, 2] > box[0]) & (j[:, 0] - j[:, 2] < box[2]) & (j[:, 1] + j[:, 2] > box[1]) & (j[:, 1] - j[:, 2] < box[3])
    )
    for cx, cy, rad in j[sel]:
        c = cv.px(np.array([[cx, cy]]))[0]
        cv2.circle(marks, (int(c[0]), int(c[1])), int(rad / GROUND_CELL_M * 8), 0, -1, cv2.LINE_8, 3)


def _draw_zebras(cv: _Canvas, crossings: np.ndarray, marks: np.ndarray) -> None:
    """Zebra crossings (``crossings`` (C, 5): x, y, direction rad, road width m, depth m): bars along the
    road direction, 0.5 m wide, 0.5 m apart, across the road."""
    box = cv.box
    for cx, cy, ang, width, depth in crossings:
        if not (box[0] - 10 < cx < box[2] + 10 and box[1] - 10 < cy < box[3] + 10):
            continue
        f = np.array([np.cos(ang), np.sin(ang)])
        lft = np.array([-f[1], f[0]])
        for off in np.arange(-width / 2 + 0.5, width / 2 - 0.25, 1.0):
            q = np.array([cx, cy]) + lft * off
            quad = np.array(
                [
                    q - f * depth / 2 - lft * 0.25,
                    q + f * depth / 2 - lft * 0.25,
                    q + f * depth / 2 + lft * 0.25,
                    q - f * depth / 2 + lft * 0.25,
                ]
            )
            cv2.fillPoly(marks, [cv.px(quad).reshape(-1, 1, 2)], 1, cv2.LINE_8, 3)


def _draw_urban_roads(
    cv: _Canvas, roads: list[RoadDraw], world: World, mat: np.ndarray, height: np.ndarray, rng_key: int
) -> None:
    """Sidewalks, cambered asphalt, curb stones and markings of the town roads on the canvas."""
    _draw_sidewalks(cv, roads, mat, height)
    asphalt = cv.zeros()
    for r in roads:
        cv.thick(asphalt, r.centre, r.style.width_m, 1)
    road_px = asphalt > 0
    mat[road_px] = Mat.ASPHALT
    _draw_camber(cv, roads, road_px, height, rng_key)
    # Curb stones: the ring of non-road pixels touching the road.
    ring = (cv2.dilate(asphalt, np.ones((3, 3), np.uint8)) > 0) & ~road_px
    mat[ring] = Mat.CURB
    marks = cv.zeros()
    _draw_lane_lines(cv, roads, marks)
    _clear_junctions(cv, world.junctions, marks)
    if len(world.crossings):
        _draw_zebras(cv, world.crossings, marks)
    mat[(marks > 0) & road_px] = Mat.MARKING


# -- country ---------------------------------------------------------------------------------------
def _rural_base(cv: _Canvas, rng_key: int) -> tuple[np.ndarray, np.ndarray]:
    """Fields and meadows at terrain level (material, height m)."""
    patch = value_noise(cv.gx, cv.gy, 35.0, rng_key + 12)
    mat = np.where(patch > 0.2, Mat.FIELD, Mat.GRASS).astype(np.uint8)
    height = np.zeros((cv.n, cv.n), np.float32)
    return mat, height


def _dig_ditches(cv: _Canvas, roads: list[RoadDraw], height: np.ndarray) -> None:
    """Lower the ground along the ditches by their depth, blurred into smooth troughs."""
    dig = cv.zeros(np.float32)
    for r in roads:
        for poly, w in r.ditches:
            cv.thick(dig, poly, w, float(r.style.ditch_depth_m))
    if dig.any():
        dig = cv2.GaussianBlur(dig, (0, 0), sigmaX=4.0)
        height -= dig


def _draw_ruts_and_strips(cv: _Canvas, roads: list[RoadDraw], road_px: np.ndarray, mat: np.ndarray, height: np.ndarray) -> None:
    """Wheel ruts 4 cm lower (dirt) and a grass strip 3 cm higher along the middle of grass-strip tracks."""
    ruts = cv.zeros()
    strip = cv.zeros()
    for r in roads:
        for poly in r.ruts:
            cv.thick(ruts, poly, 0.45, 1)
        if r.style.grass_strip:
            cv.thick(strip, r.centre, 0.7, 1)
    rut_px = (ruts > 0) & road_px
    height[rut_px] -= 0.04
    mat[rut_px] = Mat.DIRT
    strip_px = (strip > 0) & road_px
    mat[strip_px] = Mat.GRASS
    height[strip_px] += 0.03


def _draw_rural_roads(cv: _Canvas, roads: list[RoadDraw], mat: np.ndarray, height: np.ndarray) -> None:
    """Ditches, grass verges and the gravel or dirt surface (with ruts) of the country tracks on the canvas."""
    _dig_ditches(cv, roads, height)
    for r in roads:
        cv.thick(mat, r.centre, r.style.width_m + 2 * r.style.verge_m, int(Mat.GRASS))
    surface = cv.zeros()
    for r in roads:
        surf = Mat.DIRT if r.style.grass_strip else Mat.GRAVEL
        cv.thick(surface, r.centre, r.style.width_m, int(surf))
    road_px = surface > 0
    mat[road_px] = surface[road_px]
    # Cambered, compacted track slightly above the verge; ruts a little lower.
    height[road_px] = np.maximum(height[road_px], 0.0) + 0.03
    _draw_ruts_and_strips(cv, roads, road_px, mat, height)


# -- one tile --------------------------------------------------------------------------------------
def render_tile(world: World, prepared: list[RoadDraw], tx: int, ty: int) -> tuple[np.ndarray, np.ndarray]:
    """(height (T, T) float32 m, material (T, T) uint8) of tile (tx, ty): the roads, markings, curbs, verges
    and ditches of ``prepared`` (from :func:`prepare_roads`) that touch it, plus the terrain."""
    if world.profile == "flat":
        mat = np.full((TILE_CELLS, TILE_CELLS), int(world.meta.get("material", Mat.ASPHALT)), np.uint8)
        return np.zeros((TILE_CELLS, TILE_CELLS), np.float32), mat
    cv = _Canvas(tx, ty)
    box = cv.box
    rng_key = world.seed & 0x7FFFFFFF
    roads = [r for r in prepared if r.bbox[0] < box[2] and r.bbox[2] > box[0] and r.bbox[1] < box[3] and r.bbox[3] > box[1]]
    if world.profile == "urban":
        mat, height = _urban_base(cv, rng_key)
        if roads:
            _draw_urban_roads(cv, roads, world, mat, height, rng_key)
    else:
        mat, height = _rural_base(cv, rng_key)
        if roads:
            _draw_rural_roads(cv, roads, mat, height)
    height += world.terrain.height_grid(cv.gx, cv.gy)
    s = slice(MARGIN_PX, MARGIN_PX + TILE_CELLS)
    return np.ascontiguousarray(height[s, s]), np.ascontiguousarray(mat[s, s])
