"""Objects along the roads of a synthetic world: buildings, gardens, trees, poles, signs, people, cars.

Every choice comes from the generator passed in, in a fixed order, so a seed always gives the same scene.
An :class:`~topotraj.toolkit.synth.occupancy.Occupancy` grid keeps objects off roads and out of each other.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from ..geo import arc_length, interpolate_at
from .materials import Mat
from .occupancy import Occupancy, Occupied, rect, rect_samples
from .primitives import Boxes, Cylinders, Ellipsoids, Movers, PrimitiveBuilder
from .roads import Road, offset_polyline
from .terrain import Terrain


# -- shapes ----------------------------------------------------------------------------------------
def add_car(b: PrimitiveBuilder, x: float, y: float, z: float, yaw: float, half: np.ndarray, mat: int) -> None:
    """A car standing at (x, y, z) m, heading ``yaw`` rad, as two boxes: body (wheels to the belt line) and a
    narrower, shorter cabin. ``half``: half length, width, height (m)."""
    hl, hw, hh = half
    body_top = 0.55 * 2 * hh + 0.15
    b.box(x, y, z + (0.18 + body_top) / 2, hl, hw, (body_top - 0.18) / 2, yaw, mat)
    cab_h = 2 * hh + 0.15 - body_top
    f = np.array([np.cos(yaw), np.sin(yaw)])
    c = np.array([x, y]) - f * 0.12 * hl
    b.box(
        c[0],
        c[1],
        z + body_top + cab_h / 2,
        0.55 * hl,
        0.9 * hw,
        cab_h / 2,
        yaw,
        Mat.CAR if mat != Mat.CAR_DARK else Mat.CAR_DARK,
    )


def car_dims(rng: np.random.Generator) -> np.ndarray:
    """Half length, width, height (3,) m of a random car (12 % vans)."""
    kind = rng.random()
    if kind < 0.12:  # vans
        return np.array([rng.uniform(2.4, 2.8), rng.uniform(0.95, 1.05), rng.uniform(0.95, 1.1)])
    return np.array([rng.uniform(1.9, 2.4), rng.uniform(0.85, 0.95), rng.uniform(0.7, 0.78)])


def car_material(rng: np.random.Generator) -> int:
    """:class:`Mat` value of a random car's paint (30 % dark)."""
    return int(Mat.CAR_DARK if rng.random() < 0.3 else Mat.CAR)


def add_tree(b: PrimitiveBuilder, x: float, y: float, z: float, rng: np.random.Generator, scale: float = 1.0) -> None:
    """A tree standing at (x, y, z) m: a trunk (≈ 2–4 m) and a porous crown of ≈ 1.6–3.4 m radius × ``scale``."""
    trunk_h = rng.uniform(1.8, 3.2) * scale
    r_trunk = rng.uniform(0.12, 0.28) * scale
    b.cylinder(x, y, z, z + trunk_h + 0.8, r_trunk, Mat.BARK)
    rxy = rng.uniform(1.6, 3.4) * scale
    rz = rxy * rng.uniform(0.8, 1.3)
    b.ellipsoid(
        x + rng.normal(0, 0.2),
        y + rng.normal(0, 0.2),
        z + trunk_h + 0.75 * rz,
        rxy,
        rz,
        Mat.FOLIAGE,
        porosity=rng.uniform(0.15, 0.4),
    )


def _frames(poly: np.ndarray, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Points (N, 2) and unit tangents (N, 2) of ``poly`` at arc lengths ``s`` (m)."""
    p = interpolate_at(poly, s)
    d = interpolate_at(poly, s + 1.0) - interpolate_at(poly, s - 1.0)
    d /= np.maximum(np.hypot(d[:, 0], d[:, 1]), 1e-9)[:, None]
    return p, d


# -- one side of one road --------------------------------------------------------------------------
@dataclass(frozen=True)
class RoadSide:
    """One side of one road being populated: where objects go, and what is already there.

    ``side``: +1 left of the road's direction, −1 right; ``length_m``: the road's length.
    """

    b: PrimitiveBuilder
    occ: Occupancy
    road: Road
    side: int
    terrain: Terrain
    length_m: float

    @staticmethod
    def of(b: PrimitiveBuilder, occ: Occupancy, road: Road, side: int, terrain: Terrain) -> RoadSide:
        return RoadSide(b, occ, road, side, terrain, float(arc_length(road.xy)[-1]))

    def at(self, s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Centre point (2,), unit tangent (2,) and unit normal towards this side (2,) at arc length ``s`` m."""
        p, t = _frames(self.road.xy, np.array([s]))
        return p[0], t[0], np.array([-t[0, 1], t[0, 0]]) * self.side

    def z(self, x: float, y: float) -> float:
        """Terrain height (m) at (x, y)."""
        return float(self.terrain.height(x, y))


def place_box(
    rs: RoadSide,
    s_c: float,
    off: float,
    length: float,
    depth: float,
    height: float,
    mat: int,
    z_lift: float = 0.0,
    blockers: Occupied = Occupied.ROAD | Occupied.ROADSIDE | Occupied.EGO_PATH | Occupied.SOLID,
    porosity: float = 0.0,
    volumetric: bool = False,
) -> bool:
    """A box along the road at arc length ``s_c``, ``off`` m from the centre line (size in m, base ``z_lift`` m
    above the terrain); False (and nothing placed) if its footprint touches any of ``blockers``."""
    p, t, n = rs.at(s_c)
    c = p + n * off
    yaw = float(np.arctan2(t[1], t[0]))
    if rs.occ.any_blocked(rect_samples(c[0], c[1], length / 2, depth / 2, yaw, 0.5), blockers):
        return False
    z0 = rs.z(c[0], c[1]) + z_lift
    rs.b.box(c[0], c[1], z0 + height / 2, length / 2, depth / 2, height / 2, yaw, mat, porosity, volumetric)
    rs.occ.polygon(rect(c[0], c[1], length / 2, depth / 2, yaw), Occupied.SOLID)
    return True


def garden_clutter(
    rs: RoadSide, rng: np.random.Generator, s_lo: float, s_hi: float, d_lo: float, d_hi: float, density: float
) -> None:
    """Bushes, small trees, bins and garden walls between arc lengths ``s_lo``–``s_hi`` and ``d_lo``–``d_hi``
    m from the centre line; ``density`` per 6 m of road."""
    blockers = Occupied.ROAD | Occupied.ROADSIDE | Occupied.EGO_PATH | Occupied.SOLID | Occupied.SMALL_OBJECT
    for s_c in rng.uniform(s_lo, s_hi, rng.poisson(max(s_hi - s_lo, 0) / 6.0 * density)):
        p, t, n = rs.at(s_c)
        q = p + n * rng.uniform(d_lo, d_hi)
        if rs.occ.blocked(q, blockers):
            continue
        z0 = rs.z(q[0], q[1]) + 0.1
        u = rng.random()
        if u < 0.55:
            r = rng.uniform(0.5, 1.4)
            rs.b.ellipsoid(q[0], q[1], z0 + 0.7 * r, r * rng.uniform(1.0, 1.5), r, Mat.HEDGE, 0.2)
        elif u < 0.8:
            add_tree(rs.b, q[0], q[1], z0, rng, scale=rng.uniform(0.6, 1.0))
        else:
            yaw = float(np.arctan2(t[1], t[0]))
            rs.b.box(q[0], q[1], z0 + 0.5, 0.35, 0.35, 0.5, yaw, Mat.WALL if rng.random() < 0.5 else Mat.CAR_DARK)
        rs.occ.mark_point(q, 1.2, Occupied.SMALL_OBJECT)


# -- town ------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class BuildingRow:
    """How a row of buildings is drawn (metres): each building ``length`` × ``depth`` (uniform ranges), its front
    U(0, ``jitter``) behind the row's front line, height N(mean, ``height_sd``) but at least ``min_height``, a
    façade with probability ``facade_p`` (else a plain wall)."""

    length: tuple[float, float]
    depth: tuple[float, float]
    jitter: float
    height_sd: float
    min_height: float
    facade_p: float


def building_row(
    rs: RoadSide,
    rng: np.random.Generator,
    row: BuildingRow,
    s: float,
    front_m: float,
    height_m: float,
    gap: Callable[[float, float, float], float],
) -> None:
    """Buildings one after another from arc length ``s`` to 4 m before the end, fronts ``front_m`` off centre;
    ``gap(s, length, depth)`` gives (and may fill) the space after each. place_box refuses a spot blocked by a
    side street or another road: that leaves a gap."""
    total = rs.length_m
    while s < total - 4:
        length = rng.uniform(*row.length)
        depth = rng.uniform(*row.depth)
        place_box(
            rs,
            min(s + length / 2, total - 2),
            front_m + rng.uniform(0, row.jitter) + depth / 2,
            length,
            depth,
            max(row.min_height, height_m + rng.normal(0, row.height_sd)),
            Mat.FACADE if rng.random() < row.facade_p else Mat.WALL,
            -0.5,
        )
        s += length + gap(s, length, depth)


CITY_ROW = BuildingRow(length=(10.0, 30.0), depth=(10.0, 16.0), jitter=0.6, height_sd=2.5, min_height=5.0, facade_p=0.85)
HOUSE_ROW = BuildingRow(length=(8.0, 15.0), depth=(8.0, 13.0), jitter=2.0, height_sd=1.5, min_height=4.0, facade_p=0.8)


def city_block(rs: RoadSide, rng: np.random.Generator, line_m: float) -> None:
    """A continuous building front at (or just behind) the property line ``line_m`` (m off centre), few gaps."""
    h_mean = rng.uniform(9.0, 20.0)
    setback = rng.uniform(0.0, 1.5)
    s = rng.uniform(0, 4)

    def gap(s: float, length: float, depth: float) -> float:
        return rng.uniform(4.0, 12.0) if rng.random() < 0.15 else rng.uniform(0.0, 0.5)

    building_row(rs, rng, CITY_ROW, s, line_m + setback, h_mean, gap)


def front_gardens(rs: RoadSide, rng: np.random.Generator, line_m: float) -> None:
    """Houses behind front gardens: hedge / fence / low wall on the property line ``line_m`` (m off centre),
    gates and driveways, garden clutter."""
    total = rs.length_m
    boundary = Occupied.ROAD | Occupied.EGO_PATH | Occupied.SOLID
    kind = rng.choice(["hedge", "fence", "wall"], p=[0.45, 0.35, 0.2])
    s = rng.uniform(0, 3)
    while s < total - 3:
        length = rng.uniform(5.0, 22.0)
        s_c = min(s + length / 2, total - 1.5)
        if kind == "hedge":
            thick_m = rng.uniform(0.6, 1.2)
            place_box(
                rs, s_c, line_m + 0.2 + thick_m / 2, length, thick_m, rng.uniform(1.0, 2.2), Mat.HEDGE, 0.1, boundary, 0.1, True
            )
        elif kind == "fence":
            place_box(
                rs,
                s_c,
                line_m + 0.25,
                length,
                0.06,
                rng.uniform(0.9, 1.8),
                Mat.FENCE,
                0.1,
                boundary,
                float(rng.choice([0.0, 0.3, 0.6])),
            )
        else:
            place_box(rs, s_c, line_m + 0.3, length, 0.25, rng.uniform(0.5, 1.2), Mat.WALL, 0.1, boundary)
        s += length + rng.uniform(2.5, 5.0)  # gate / driveway
    h_mean = rng.uniform(6.0, 11.0)
    garden = rng.uniform(3.0, 8.0)

    def gap(s: float, length: float, depth: float) -> float:  # a garden with its clutter between two houses
        g = rng.uniform(3.0, 9.0)
        garden_clutter(rs, rng, s + length, s + length + g, line_m + 1.0, line_m + garden + depth, 1.5)
        return g

    building_row(rs, rng, HOUSE_ROW, rng.uniform(0, 6), line_m + garden, h_mean, gap)
    garden_clutter(rs, rng, 0, total, line_m + 0.8, line_m + garden, 1.0)


_CURBSIDE_BLOCKERS = Occupied.ROAD | Occupied.EGO_PATH | Occupied.SOLID | Occupied.SMALL_OBJECT
"""What keeps sidewalk trees, lights, signs and pedestrians away."""


def sidewalk_trees(rs: RoadSide, rng: np.random.Generator, curb_m: float, sidewalk_m: float) -> None:
    """Trees in tree pits near the curb, every 6–13 m; ``curb_m`` curb height, ``sidewalk_m`` its width."""
    w2 = rs.road.style.width_m / 2
    spacing = rng.uniform(6.0, 13.0)
    for s in np.arange(rng.uniform(0, spacing), rs.length_m, spacing):
        s = s + rng.normal(0, 1.0)
        p, _, n = rs.at(s)
        q = p + n * (w2 + min(0.9, sidewalk_m / 2))
        if rs.occ.blocked(q, _CURBSIDE_BLOCKERS):
            continue
        add_tree(rs.b, q[0], q[1], rs.z(q[0], q[1]) + curb_m, rng)
        rs.occ.mark_point(q, 1.0, Occupied.SMALL_OBJECT)


def street_lights(rs: RoadSide, rng: np.random.Generator, curb_m: float) -> None:
    """Street lights (5.5–9 m poles with a head over the road) at the curb every 22–40 m."""
    w2 = rs.road.style.width_m / 2
    spacing = rng.uniform(22.0, 40.0)
    for s in np.arange(rng.uniform(0, spacing), rs.length_m, spacing):
        p, _, n = rs.at(s)
        q = p + n * (w2 + 0.45)
        if rs.occ.blocked(q, _CURBSIDE_BLOCKERS):
            continue
        z0 = rs.z(q[0], q[1]) + curb_m
        h = rng.uniform(5.5, 9.0)
        rs.b.cylinder(q[0], q[1], z0, z0 + h, rng.uniform(0.07, 0.12), Mat.METAL)
        head = q - n * 1.0
        rs.b.box(head[0], head[1], z0 + h - 0.1, 0.25, 0.6, 0.1, float(np.arctan2(n[1], n[0])) + np.pi / 2, Mat.METAL)
        rs.occ.mark_point(q, 0.6, Occupied.SMALL_OBJECT)


def traffic_signs(rs: RoadSide, rng: np.random.Generator, curb_m: float) -> None:
    """Retro-reflective signs on thin posts at the curb, about one per 60 m."""
    total = rs.length_m
    w2 = rs.road.style.width_m / 2
    for s in rng.uniform(0, total, max(1, int(total / 60))):
        p, t, n = rs.at(s)
        q = p + n * (w2 + 0.35)
        if rs.occ.blocked(q, _CURBSIDE_BLOCKERS):
            continue
        z0 = rs.z(q[0], q[1]) + curb_m
        rs.b.cylinder(q[0], q[1], z0, z0 + 2.6, 0.035, Mat.METAL)
        yaw = float(np.arctan2(t[1], t[0]))
        rs.b.box(q[0], q[1], z0 + 2.3, 0.02, 0.32, 0.32, yaw, Mat.SIGN)
        rs.occ.mark_point(q, 0.5, Occupied.SMALL_OBJECT)


def pedestrians(rs: RoadSide, rng: np.random.Generator, curb_m: float, sidewalk_m: float, density: float) -> None:
    """People (1.55–1.9 m cylinders) on the sidewalk, ``density`` per 120 m."""
    total = rs.length_m
    w2 = rs.road.style.width_m / 2
    for s in rng.uniform(0, total, rng.poisson(total / 120.0 * density)):
        p, _, n = rs.at(s)
        q = p + n * (w2 + rng.uniform(0.5, max(0.6, sidewalk_m - 0.4)))
        if rs.occ.blocked(q, _CURBSIDE_BLOCKERS):
            continue
        z0 = rs.z(q[0], q[1]) + curb_m
        rs.b.cylinder(q[0], q[1], z0, z0 + rng.uniform(1.55, 1.9), rng.uniform(0.2, 0.28), Mat.PERSON)


def parked_cars(rs: RoadSide, rng: np.random.Generator, parking_m: float) -> None:
    """Cars in the parking lane (``parking_m`` wide), 60–100 % full; on the left some face the other way."""
    total = rs.length_m
    w2 = rs.road.style.width_m / 2
    fill = rng.uniform(0.6, 1.0)
    s = rng.uniform(0, 8)
    while s < total - 3:
        half = car_dims(rng)
        sc = s + half[0]
        if rng.random() < fill:
            p, t, n = rs.at(sc)
            q = p + n * (w2 - parking_m / 2 + rng.normal(0, 0.12))
            yaw = float(np.arctan2(t[1], t[0])) + rng.normal(0, 0.03) + (np.pi if rng.random() < 0.5 and rs.side > 0 else 0.0)
            if not rs.occ.any_blocked(rect_samples(q[0], q[1], half[0], half[1], yaw, 0.5), Occupied.EGO_PATH | Occupied.SOLID):
                add_car(rs.b, q[0], q[1], rs.z(q[0], q[1]), yaw, half, car_material(rng))
                rs.occ.polygon(rect(q[0], q[1], half[0], half[1], yaw), Occupied.SOLID)
        s += 2 * half[0] + rng.uniform(0.4, 3.0)


def place_urban_side(rs: RoadSide, rng: np.random.Generator, section: dict) -> None:
    """Buildings, trees, poles, signs, fences, pedestrians and parked cars along one side of an urban road."""
    st = rs.road.style
    sw = st.sidewalk_left_m if rs.side > 0 else st.sidewalk_right_m
    park = st.parking_left_m if rs.side > 0 else st.parking_right_m
    line = st.width_m / 2 + sw  # the property line behind the sidewalk
    style = section["frontage"] if rs.side > 0 else section["frontage_right"]
    if style == "facade":
        city_block(rs, rng, line)
    elif style == "garden":
        front_gardens(rs, rng, line)
    else:  # park or car park: trees and bushes, no buildings
        garden_clutter(rs, rng, 0, rs.length_m, line + 0.5, line + 25.0, 2.5)
    if rng.random() < section["trees"]:
        sidewalk_trees(rs, rng, st.curb_height_m, sw)
    street_lights(rs, rng, st.curb_height_m)
    if rng.random() < 0.7:
        traffic_signs(rs, rng, st.curb_height_m)
    pedestrians(rs, rng, st.curb_height_m, sw, section["people"])
    if park > 0 and rng.random() < 0.9:
        parked_cars(rs, rng, park)


# -- country ---------------------------------------------------------------------------------------
def hedgerow(rs: RoadSide, rng: np.random.Generator, edge_m: float) -> None:
    """Hedges 20–120 m long (with bulging bushes and the odd tree) beyond ``edge_m`` (m off centre)."""
    total = rs.length_m
    s = rng.uniform(0, 10)
    off = edge_m + rng.uniform(0.8, 3.0)
    while s < total - 5:
        length = rng.uniform(20.0, 120.0)
        chunk_s = s
        h_mean = rng.uniform(1.6, 4.0)
        thick_m = rng.uniform(1.2, 3.0)
        while chunk_s < min(s + length, total - 2):
            cl = rng.uniform(1.5, 3.0)
            p, t, n = rs.at(chunk_s + cl / 2)
            c = p + n * (off + thick_m / 2 + rng.normal(0, 0.1))
            yaw = float(np.arctan2(t[1], t[0]))
            if not rs.occ.any_blocked(rect_samples(c[0], c[1], cl / 2, thick_m / 2, yaw, 0.6), Occupied.ROAD | Occupied.EGO_PATH):
                h = max(0.8, h_mean + rng.normal(0, 0.25))
                z0 = rs.z(c[0], c[1])
                rs.b.box(c[0], c[1], z0 + h / 2, cl / 2 + 0.4, thick_m / 2, h / 2, yaw, Mat.HEDGE, 0.12, True)
                if rng.random() < 0.5:  # a rounded bush bulging out of the hedge keeps the outline organic
                    q = c - n * thick_m * rng.uniform(0.2, 0.5)
                    r = rng.uniform(0.6, 1.2) * min(h, 2.0) / 1.6
                    rs.b.ellipsoid(q[0], q[1], z0 + r * 0.8, r * 1.3, r, Mat.HEDGE, 0.15)
                if rng.random() < 0.08:
                    add_tree(rs.b, c[0], c[1], z0, rng, scale=rng.uniform(1.0, 1.6))
            chunk_s += cl
        s += length + rng.uniform(5.0, 60.0)


def forest_edge(rs: RoadSide, rng: np.random.Generator, edge_m: float) -> None:
    """Big trees 1–25 m beyond ``edge_m`` (m off centre), a few every 3–6 m of road."""
    for s in np.arange(rng.uniform(0, 4), rs.length_m, rng.uniform(3.0, 6.0)):
        for _ in range(rng.integers(1, 4)):
            p, _, n = rs.at(s + rng.uniform(-2, 2))
            q = p + n * (edge_m + rng.uniform(1.0, 25.0))
            if rs.occ.blocked(q, Occupied.ROAD | Occupied.EGO_PATH | Occupied.SMALL_OBJECT):
                continue
            add_tree(rs.b, q[0], q[1], rs.z(q[0], q[1]), rng, scale=rng.uniform(1.1, 1.8))
            rs.occ.mark_point(q, 1.5, Occupied.SMALL_OBJECT)


def wire_fence(rs: RoadSide, rng: np.random.Generator, edge_m: float) -> None:
    """A pasture's wire fence: 1.2 m posts every 3 m and a porous band between them, beyond ``edge_m`` m."""
    off = edge_m + rng.uniform(0.5, 2.0)
    posts = np.arange(rng.uniform(0, 3), rs.length_m, 3.0)
    p, t = _frames(rs.road.xy, posts)
    n = np.stack([-t[:, 1], t[:, 0]], axis=1) * rs.side
    q = p + n * off
    for k in range(len(q)):
        z0 = rs.z(q[k, 0], q[k, 1])
        rs.b.cylinder(q[k, 0], q[k, 1], z0, z0 + 1.2, 0.06, Mat.BARK)
        if k + 1 < len(q):
            m = (q[k] + q[k + 1]) / 2
            d = q[k + 1] - q[k]
            rs.b.box(m[0], m[1], z0 + 0.75, np.hypot(*d) / 2, 0.01, 0.4, float(np.arctan2(d[1], d[0])), Mat.FENCE, 0.85)


def verge_bushes(rs: RoadSide, rng: np.random.Generator, edge_m: float, density: float) -> None:
    """Scattered bushes and single trees in the verge / field edge, ``density`` per 25 m."""
    total = rs.length_m
    for s in rng.uniform(0, total, rng.poisson(total / 25.0 * density)):
        p, _, n = rs.at(s)
        q = p + n * (edge_m + rng.uniform(0.3, 12.0))
        if rs.occ.blocked(q, Occupied.ROAD | Occupied.EGO_PATH | Occupied.SMALL_OBJECT):
            continue
        z0 = rs.z(q[0], q[1])
        if rng.random() < 0.3:
            add_tree(rs.b, q[0], q[1], z0, rng, scale=rng.uniform(1.0, 1.6))
        else:
            r = rng.uniform(0.5, 1.6)
            rs.b.ellipsoid(q[0], q[1], z0 + 0.6 * r, r * rng.uniform(1.0, 1.6), r, Mat.HEDGE, 0.15)
        rs.occ.mark_point(q, 1.0, Occupied.SMALL_OBJECT)


def power_poles(rs: RoadSide, rng: np.random.Generator, edge_m: float) -> None:
    """Wooden power-line poles (7.5–10 m) every 40–60 m, 1–4 m beyond ``edge_m`` (m off centre)."""
    off = edge_m + rng.uniform(1.0, 4.0)
    for s in np.arange(rng.uniform(0, 40), rs.length_m, rng.uniform(40.0, 60.0)):
        p, _, n = rs.at(s)
        q = p + n * off
        if rs.occ.blocked(q, Occupied.ROAD | Occupied.EGO_PATH):
            continue
        z0 = rs.z(q[0], q[1])
        rs.b.cylinder(q[0], q[1], z0, z0 + rng.uniform(7.5, 10.0), 0.13, Mat.BARK)


def place_rural_side(rs: RoadSide, rng: np.random.Generator, section: dict) -> None:
    """Hedgerows, bushes, trees, forest edges, power-line poles and wire fences along one side of a track."""
    st = rs.road.style
    ditch = st.ditch_left_m if rs.side > 0 else st.ditch_right_m
    edge = st.width_m / 2 + st.verge_m + ditch
    kind = section["rural_side"]
    if kind == "hedge":
        hedgerow(rs, rng, edge)
    elif kind == "forest":
        forest_edge(rs, rng, edge)
    elif kind == "open" and rng.random() < 0.4:
        wire_fence(rs, rng, edge)
    verge_bushes(rs, rng, edge, section["bushes"])
    if section["poles"] and rs.side > 0:
        power_poles(rs, rng, edge)


# -- every road ------------------------------------------------------------------------------------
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


def _oncoming_traffic(road: Road, rng: np.random.Generator, density: float) -> list[tuple]:
    """Cars on the road's other lane, ``density`` per 200 m: (path, s0 m, speed m/s, half extents, material)."""
    total = arc_length(road.xy)[-1]
    cars = []
    for _ in range(rng.poisson(total / 200.0 * density)):
        lane = offset_polyline(road.xy, road.style.lane_offset_m(False))[::-1]
        v = rng.uniform(6.0, 13.0)
        s0 = rng.uniform(-300.0, total)
        cars.append((lane, s0, v, car_dims(rng), car_material(rng)))
    return cars


def _zebra_crossings(road: Road, rng: np.random.Generator, junctions: np.ndarray) -> list[tuple]:
    """Zebra crossings at some intersection arms and mid-block: (x, y, direction rad, width m, depth m)."""
    total = arc_length(road.xy)[-1]
    out = []
    for x, y, rad in junctions:
        d = np.hypot(road.xy[:, 0] - x, road.xy[:, 1] - y)
        if d.min() > rad:
            continue
        s_road = arc_length(road.xy)
        s_j = s_road[int(np.argmin(d))]
        for s_c in (s_j - rad - 2.5, s_j + rad + 2.5):
            if 0 < s_c < total and rng.random() < 0.3:
                p, t = _frames(road.xy, np.array([s_c]))
                out.append((p[0, 0], p[0, 1], float(np.arctan2(t[0, 1], t[0, 0])), road.style.driving_width_m, 3.0))
    if total > 150 and rng.random() < 0.3:
        s_c = rng.uniform(30, total - 30)
        p, t = _frames(road.xy, np.array([s_c]))
        out.append((p[0, 0], p[0, 1], float(np.arctan2(t[0, 1], t[0, 0])), road.style.driving_width_m, 3.0))
    return out


def populate(
    profile: str, seed: int, roads: list[Road], junctions: np.ndarray, drive_path: np.ndarray, terrain: Terrain
) -> tuple[Boxes, Cylinders, Ellipsoids, Movers, np.ndarray]:
    """Place every object along every road; returns the primitives, the movers and zebra crossings (C, 5).

    ``junctions`` (J, 3): x, y, radius (m); ``drive_path`` (N, 2) local m, kept clear of objects.
    """
    allpts = np.vstack([r.xy for r in roads] + [drive_path])
    occ = Occupancy(allpts.min(axis=0), allpts.max(axis=0))
    for r in roads:
        occ.line(r.xy, r.style.width_m, Occupied.ROAD)
        side = 2 * max(r.style.sidewalk_left_m, r.style.sidewalk_right_m) + 2 * r.style.verge_m
        occ.line(r.xy, r.style.width_m + side, Occupied.ROADSIDE)
    occ.line(drive_path, 3.4, Occupied.EGO_PATH)
    for x, y, rad in junctions:
        occ.line(np.array([[x, y], [x + 0.01, y]]), 2 * rad, Occupied.ROAD)
    b = PrimitiveBuilder()
    movers = Movers()
    cars: list[tuple] = []
    crossings: list[tuple] = []
    for k, road in enumerate(roads):
        rr = np.random.default_rng([seed, 8, k])
        sec = _section_params(profile, rr)
        for side in (1, -1):
            rs = RoadSide.of(b, occ, road, side, terrain)
            if profile == "urban":
                place_urban_side(rs, rr, sec)
            else:
                place_rural_side(rs, rr, sec)
        cars += _oncoming_traffic(road, rr, sec["movers"])
        if profile == "urban":
            crossings += _zebra_crossings(road, rr, junctions)
    if cars:
        paths, s0, v, half, mat = zip(*cars)
        movers = Movers(list(paths), np.array(s0), np.array(v), np.array(half), np.array(mat, np.uint8))
    boxes, cyl, ell = b.freeze()
    return boxes, cyl, ell, movers, np.array(crossings, np.float64).reshape(-1, 5)
