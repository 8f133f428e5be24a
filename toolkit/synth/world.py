"""The synthetic world a virtual LiDAR looks at, and the builders that lay it out around a drive.

:func:`world_from_track` lays roads under a recorded drive (e.g. real KITTI OXTS), :func:`world_from_network`
builds a generated network around a drive routed through it; both then populate the roads
(:mod:`.scenery`). Deterministic for a seed: every random choice comes from ``np.random.default_rng``
keyed by the seed and a purpose.
"""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass, field

import numpy as np

from ..geo import arc_length, densify, interpolate_at, resample
from ..track import PoseTrack
from .ground import GROUND_CELL_M, TILE_CELLS, RoadDraw, prepare_roads, render_tile
from .materials import Mat
from .occupancy import Occupancy, Occupied
from .primitives import Boxes, Cylinders, Ellipsoids, Movers, PrimitiveBuilder
from .roads import Drive, Road, RoadNetwork, offset_polyline, random_style
from .scenery import add_car, populate
from .terrain import Terrain, flat_terrain, terrain_for


# -- the world -------------------------------------------------------------------------------------
@dataclass
class World:
    """A seeded synthetic scene, in a local metric frame (x east, y north, z up, metres; see ``origin_xy``).

    Roads are rendered lazily into 0.1 m ground tiles of height and material (:mod:`.ground`) over a smooth
    terrain; solid primitives (buildings, cars, fences, trunks, poles, crowns…) stand on it, and movers
    (cars driving along roads) become boxes at a scan's time.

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
    _road_cache: list[RoadDraw] | None = field(default=None, repr=False)
    max_tiles: int = 400

    # -- ground ------------------------------------------------------------------------------
    def to_local(self, utm_xy: np.ndarray) -> np.ndarray:
        """UTM points (..., 2) → local metres."""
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
        if self._road_cache is None:
            self._road_cache = prepare_roads(self.roads)
        tile = render_tile(self, self._road_cache, tx, ty)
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
    def vehicle_states(
        self, track: PoseTrack, wheelbase_m: float = 2.7, track_m: float = 1.6, body_motion_deg: float = 0.25
    ) -> VehicleStates:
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
        b = PrimitiveBuilder()
        for i, path in enumerate(mv.paths):
            s = mv.s0[i] + mv.speed[i] * t_s
            total = arc_length(path)[-1]
            if not (2.0 < s < total - 2.0):
                continue
            p = interpolate_at(path, np.array([s - 1.0, s, s + 1.0]))
            d = p[2] - p[0]
            yaw = float(np.arctan2(d[1], d[0]))
            z = float(self.terrain.height(p[1, 0], p[1, 1]))
            add_car(b, p[1, 0], p[1, 1], z, yaw, mv.half[i], int(mv.material[i]))
        boxes, _, _ = b.freeze()
        return boxes


@dataclass
class VehicleStates:
    """Per-pose body state from the world: ground height z (m, local), roll and pitch (rad, OXTS signs)."""

    z_m: np.ndarray
    roll_rad: np.ndarray
    pitch_rad: np.ndarray


# -- building worlds -------------------------------------------------------------------------------
def _sections(total_m: float, rng: np.random.Generator, lo: float = 80.0, hi: float = 300.0) -> np.ndarray:
    """Boundaries (K+1,) of sections of random length in [lo, hi] m covering [0, total]."""
    cuts = [0.0]
    while cuts[-1] < total_m:
        cuts.append(cuts[-1] + rng.uniform(lo, hi))
    cuts[-1] = total_m
    if len(cuts) > 2 and cuts[-1] - cuts[-2] < lo / 2:
        cuts.pop(-2)
    return np.array(cuts)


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
    return _populated_world(
        net.kind,
        seed,
        origin,
        crs,
        roads,
        junc,
        drive.path,
        drive.path,
        drive.centreline,
        {"source": "network", "edges": int(near_drive.sum())},
    )


def _populated_world(profile, seed, origin, crs, roads, junc, scenery_path, drive_path, drive_centreline, meta) -> World:
    """The world both builders end with: its terrain, the scenery placed along ``scenery_path``, and the drive."""
    terrain = terrain_for(profile, seed)
    boxes, cyl, ell, movers, crossings = populate(profile, seed, roads, junc, scenery_path, terrain)
    return World(
        profile=profile,
        seed=seed,
        origin_xy=origin,
        crs=crs,
        roads=roads,
        junctions=junc,
        crossings=crossings,
        terrain=terrain,
        boxes=boxes,
        cylinders=cyl,
        ellipsoids=ell,
        movers=movers,
        drive_path=drive_path,
        drive_centreline=drive_centreline,
        meta=meta,
    )


def empty_world(
    origin_xy: tuple[float, float] = (456000.0, 5427000.0), crs: str = "EPSG:32632", material: Mat = Mat.ASPHALT, seed: int = 0
) -> World:
    """A flat, empty plane of one material at z = 0 (no roads, no relief, no objects), for sensor checks.

    Add primitives by assigning ``world.boxes`` / ``cylinders`` / ``ellipsoids`` before creating a
    :class:`~topotraj.toolkit.synth.lidar.LidarSimulator`.
    """
    return World(
        profile="flat",
        seed=seed,
        origin_xy=np.asarray(origin_xy, np.float64),
        crs=crs,
        roads=[],
        junctions=np.zeros((0, 3)),
        crossings=np.zeros((0, 5)),
        terrain=flat_terrain(),
        boxes=Boxes(),
        cylinders=Cylinders(),
        ellipsoids=Ellipsoids(),
        movers=Movers(),
        drive_path=np.zeros((0, 2)),
        drive_centreline=np.zeros((0, 2)),
        meta={"source": "empty", "material": int(material)},
    )


def _heading(poly: np.ndarray) -> np.ndarray:
    """Heading (rad, 0 = east, CCW) at each vertex of ``poly`` (N, 2)."""
    d = np.gradient(poly, axis=0)
    return np.arctan2(d[:, 1], d[:, 0])


def _smooth(v: np.ndarray, n: int) -> np.ndarray:
    """Moving average of ``v`` over ``n`` samples, ends padded with the edge values."""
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
    centre = offset_polyline(path, 0.0) - lane[:, None] * np.stack([-np.sin(head), np.cos(head)], axis=1)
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
    drive_centre = centre[owner_of][n_pre : n_pre + n_drive]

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
        drive_corridor = Occupancy(path.min(axis=0), path.max(axis=0))
        drive_corridor.line(path, 14.0, Occupied.ROAD)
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
    return _populated_world(
        profile,
        seed,
        origin,
        track.crs,
        roads,
        junc,
        path,
        drive_path,
        drive_centre,
        {"source": track.source or "pose track", "revisited_share": float(covered.mean())},
    )
