"""A spinning LiDAR ray-cast against a :class:`~topotraj.toolkit.synth.world.World`, vectorised with numpy.

One scan = every (beam, azimuth column) ray at once (HDL-64E: 64 × 2000 = 128 000 rays):

1. Ground: each ray's hit on the 0.1 m height field by fixed-point steps t ← (z_sensor − g(p(t))) / sin(−el),
   bracketed; rays that do not settle (curb faces, ditch walls) finish by bisection in their bracket.
2. Objects: only primitives within range are considered; for each, the block of (beam, column) rays its
   angular footprint can reach is enumerated (beams sorted by elevation make that block contiguous), rays
   already stopped by the ground in front of it are dropped, and analytic ray–box / cylinder / ellipsoid
   intersections run over all remaining (ray, primitive) pairs at once. The nearest hit per ray wins, which
   is the occlusion.
3. Sensor model: the vehicle's own body blocks some low rays (a mask measured on real KITTI scans); range
   noise and quantisation; vegetation stops grazing rays early; per-point texture of reflectance; intensity
   by material × incidence × range; returns are dropped when the received signal (reflectance · cos θ / r²)
   is weak, plus a small random loss.

Points come out in the sensor frame (x forward, y left, z up), ring by ring from the top beam, each ring
starting straight ahead and turning counter-clockwise — the layout of a KITTI ``.bin``.

One module of ~750 lines on purpose: the three stages run over the same per-scan ray arrays (directions, beam
order, the ground's stopping distance) that the simulator keeps between scans; cut apart they would pass a dozen
arrays through every call. Each stage is its own method.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..track import PoseTrack
from .beams import HDL64E, PANDAR64, BeamTable
from .ground import GROUND_CELL_M, TILE_CELLS, TILE_M
from .materials import MATERIALS, Mat
from .primitives import Boxes
from .world import VehicleStates, World

# Rays the KITTI car's own body and roof rack block, measured on the real HDL-64E scans in
# shared/data/realdata (azimuth sectors without returns, per elevation band): (max elevation°, az from°, az to°).
KITTI_EGO_MASK = (
    (-23.0, -180.0, -150.0),
    (-23.0, -25.0, 15.0),
    (-23.0, 130.0, 180.0),
    (-20.0, -180.0, -155.0),
    (-20.0, -75.0, -65.0),
    (-20.0, -12.0, 8.0),
    (-20.0, 155.0, 180.0),
    (-17.0, -70.0, -60.0),
    (-17.0, 160.0, 180.0),
)
GENERIC_EGO_MASK = ((-17.0, -180.0, -155.0), (-17.0, 155.0, 180.0))
"""A car body behind the sensor: the lowest beams looking back hit the roof and boot."""


@dataclass(frozen=True)
class SensorRig:
    """Where the LiDAR sits on the vehicle.

    Attributes:
        beams: the device.
        lidar_height_m: LiDAR origin above the road surface (KITTI: 1.73 m).
        lidar_in_imu_m: LiDAR origin in the IMU/body frame (x forward, y left, z up), metres; the pose track
            is the IMU's path. KITTI's calibration puts the Velodyne 0.81 m ahead of, 0.32 m right of and
            0.80 m above the OXTS unit.
        ego_mask: rays the vehicle's own body blocks, (max elevation°, azimuth from°, to°) sensor frame.
        intensity_scale: sensor units per unit reflectance (KITTI writes reflectance in [0, 1] → 1).
    """

    beams: BeamTable
    lidar_height_m: float
    lidar_in_imu_m: tuple[float, float, float]
    ego_mask: tuple[tuple[float, float, float], ...] = GENERIC_EGO_MASK
    intensity_scale: float = 1.0

    @property
    def imu_height_m(self) -> float:
        return self.lidar_height_m - self.lidar_in_imu_m[2]

    def blocked_rays(self) -> np.ndarray:
        """(B·A,) bool: rays the vehicle body blocks (ring-major order of :meth:`BeamTable.ray_directions`)."""
        d = self.beams.ray_directions().reshape(-1, 3)
        el = np.degrees(np.arcsin(np.clip(d[:, 2], -1, 1)))
        az = np.degrees(np.arctan2(d[:, 1], d[:, 0]))
        out = np.zeros(len(d), bool)
        for el_max, a0, a1 in self.ego_mask:
            out |= (el < el_max) & (az >= a0) & (az <= a1)
        return out


KITTI_RIG = SensorRig(HDL64E, 1.73, (0.81, -0.32, 0.80), KITTI_EGO_MASK)
"""KITTI-like: HDL-64E S2 on the roof at 1.73 m, OXTS lever arm as in KITTI's calib_imu_to_velo."""
RURAL_RIG = SensorRig(PANDAR64, 1.90, (0.60, 0.0, 0.95), GENERIC_EGO_MASK)
"""Rural profile: Hesai Pandar64 at 1.9 m on a taller vehicle."""


@dataclass(frozen=True)
class SensorModel:
    """Knobs of the intensity and dropout model (defaults tuned against real KITTI scans, see docs/synthetic.md).

    Received signal S = reflectance · cos θ / max(r, 1 m)²; a return is kept with probability
    (1 − exp(−S / signal_ref)) · (1 − random_loss). Reported intensity =
    reflectance · cos(θ)^k_material / (1 + (r / range_half_m)^range_exp), quantised to ``intensity_quant``;
    a share ``zero_share`` of returns reports 0 (the HDL-64E does that; KITTI scans show it).
    """

    signal_ref: float = 6e-6
    range_half_m: float = 36.0
    range_exp: float = 4.0
    random_loss: float = 0.004
    zero_share: float = 0.05
    intensity_quant: float = 0.01


@dataclass
class LidarScan:
    """One simulated sweep.

    Attributes:
        points: (N, 4) float32 x, y, z (sensor frame: x forward, y left, z up, metres), intensity.
        ring: (N,) uint8 beam index, 0 = top beam.
        column: (N,) uint16 azimuth column (0 = straight ahead, counter-clockwise).
        material: (N,) uint8 :class:`~topotraj.toolkit.synth.materials.Mat` of what each point hit (for tests
            and statistics; real sensors do not report it).
    """

    points: np.ndarray
    ring: np.ndarray
    column: np.ndarray
    material: np.ndarray


def _rot_zyx(yaw: float, pitch: float, roll: float) -> np.ndarray:
    """R = Rz(yaw) · Ry(pitch) · Rx(roll), the OXTS / pykitti body-to-world rotation."""
    cy, sy, cp, sp, cr, sr = np.cos(yaw), np.sin(yaw), np.cos(pitch), np.sin(pitch), np.cos(roll), np.sin(roll)
    rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    return rz @ ry @ rx


def lidar_poses(
    world: World, track: PoseTrack, rig: SensorRig, states: VehicleStates | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """LiDAR origins (N, 3) in world-local metres and rotations (N, 3, 3) sensor → world for every pose.

    The pose track is the IMU's path; the IMU rides ``rig.imu_height_m`` above the road with the body's
    roll/pitch from :meth:`World.vehicle_states`; the LiDAR sits at ``rig.lidar_in_imu_m`` in the body frame.
    """
    st = states if states is not None else world.vehicle_states(track)
    xy = world.to_local(track.xy)
    lever = np.asarray(rig.lidar_in_imu_m)
    origins = np.zeros((len(track), 3))
    rots = np.zeros((len(track), 3, 3))
    for i in range(len(track)):
        r = _rot_zyx(track.yaw_rad[i], st.pitch_rad[i], st.roll_rad[i])
        imu = np.array([xy[i, 0], xy[i, 1], st.z_m[i] + rig.imu_height_m])
        origins[i] = imu + r @ lever
        rots[i] = r
    return origins, rots


def _expand(counts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """For counts (P,): owner index (sum,) and position within its owner (sum,)."""
    total = int(counts.sum())
    owner = np.repeat(np.arange(len(counts)), counts)
    start = np.cumsum(counts) - counts
    return owner, np.arange(total) - np.repeat(start, counts)


class LidarSimulator:
    """Renders scans of one world with one rig; keeps the ground mosaic around the sensor between scans.

    Args:
        world: the scene.
        rig: sensor and mounting.
        model: intensity/dropout knobs.
        ground_range_m: the ground is ray-cast up to this distance (further ground returns are too weak
            to be reported anyway).

    ``render`` is the whole pipeline for one pose; ``render_track`` renders a drive (or every k-th frame).
    """

    def __init__(
        self, world: World, rig: SensorRig = KITTI_RIG, model: SensorModel = SensorModel(), ground_range_m: float = 90.0
    ) -> None:
        self.world = world
        self.rig = rig
        self.model = model
        self.beams = rig.beams
        self.ground_range_m = float(ground_range_m)
        dirs = rig.beams.ray_directions().reshape(-1, 3)
        self.n_rays = len(dirs)
        # Blocked rays are dropped once here; every later array is over the free rays only.
        self.free = np.flatnonzero(~rig.blocked_rays())
        self.dirs = np.ascontiguousarray(dirs[self.free])  # (F, 3) sensor frame
        self._dirs_t = np.ascontiguousarray(self.dirs.T)  # (3, F): a 3×3 rotation as 9 axpys beats matmul
        # position in the full ray grid → position among the free rays (−1 = blocked)
        self._slot = np.full(self.n_rays, -1, np.int64)
        self._slot[self.free] = np.arange(len(self.free))
        el, off = rig.beams.sorted_angles_rad()
        # Each laser's vertical offset from the sensor origin (HDL-64E: the upper block sits higher).
        zoff = np.repeat(rig.beams.sorted_vertical_offsets(), rig.beams.n_azimuth).astype(np.float32)
        self._zoff = np.ascontiguousarray(zoff[self.free])  # (F,)
        self.el = el  # (B,) descending
        self.off = off
        self.n_az = rig.beams.n_azimuth
        self.step = rig.beams.azimuth_step_rad
        # (tx0, ty0, tiles per side, height, material, filled)
        self._mosaic: tuple[int, int, int, np.ndarray, np.ndarray, np.ndarray] | None = None
        self._static = _StaticPrims.from_world(world)

    # -- ground mosaic ----------------------------------------------------------------------------
    def _mosaic_for(self, x: float, y: float) -> tuple[float, float, int, np.ndarray, np.ndarray]:
        """The ground tiles around (x, y) as one contiguous raster.

        The raster spans ``ground_range_m`` plus a margin on every side and is re-centred only when the sensor
        nears its edge; within it, only tiles that come within ``ground_range_m`` of the sensor are rendered
        (lazily, as the sensor moves), so a drive renders a corridor of tiles, not squares.
        """
        r = self.ground_range_m
        m = self._mosaic
        if m is None or not (
            m[0] * TILE_M + r <= x <= (m[0] + m[2]) * TILE_M - r and m[1] * TILE_M + r <= y <= (m[1] + m[2]) * TILE_M - r
        ):
            nt = int(np.ceil(2 * (r + TILE_M) / TILE_M))
            tx0 = int(np.floor(x / TILE_M)) - nt // 2
            ty0 = int(np.floor(y / TILE_M)) - nt // 2
            size = nt * TILE_CELLS
            h = np.zeros((size, size), np.float32)
            mat = np.zeros((size, size), np.uint8)
            filled = np.zeros((nt, nt), bool)
            if m is not None:  # keep what the old raster already has
                otx, oty, _, oh, omat, ofilled = m
                for j, i in zip(*np.nonzero(ofilled)):
                    a, b = otx + i - tx0, oty + j - ty0
                    if 0 <= a < nt and 0 <= b < nt:
                        src = (slice(j * TILE_CELLS, (j + 1) * TILE_CELLS), slice(i * TILE_CELLS, (i + 1) * TILE_CELLS))
                        dst = (slice(b * TILE_CELLS, (b + 1) * TILE_CELLS), slice(a * TILE_CELLS, (a + 1) * TILE_CELLS))
                        h[dst], mat[dst] = oh[src], omat[src]
                        filled[b, a] = True
            m = self._mosaic = (tx0, ty0, nt, h, mat, filled)
        tx0, ty0, nt, h, mat, filled = m
        # tiles whose square comes within r (+ a cell) of the sensor
        lo_x = (tx0 + np.arange(nt)) * TILE_M
        lo_y = (ty0 + np.arange(nt)) * TILE_M
        dx = np.maximum(np.maximum(lo_x - x, x - (lo_x + TILE_M)), 0.0)
        dy = np.maximum(np.maximum(lo_y - y, y - (lo_y + TILE_M)), 0.0)
        need = (dy[:, None] ** 2 + dx[None, :] ** 2 <= (r + GROUND_CELL_M) ** 2) & ~filled
        for j, i in zip(*np.nonzero(need)):
            th, tm = self.world.ground_tile(tx0 + i, ty0 + j)
            h[j * TILE_CELLS : (j + 1) * TILE_CELLS, i * TILE_CELLS : (i + 1) * TILE_CELLS] = th
            mat[j * TILE_CELLS : (j + 1) * TILE_CELLS, i * TILE_CELLS : (i + 1) * TILE_CELLS] = tm
            filled[j, i] = True
        return tx0 * TILE_M, ty0 * TILE_M, nt * TILE_CELLS, h, mat

    # -- one scan ---------------------------------------------------------------------------------
    def render(self, origin: np.ndarray, rot: np.ndarray, t_s: float = 0.0, seed=0) -> LidarScan:
        """Cast every ray from ``origin`` (3,) local metres with sensor→world rotation ``rot`` (3, 3).

        ``t_s`` places the moving cars; ``seed`` (anything ``np.random.default_rng`` takes) drives noise
        and dropouts: same seed, same scan.
        """
        rng = np.random.default_rng(seed)
        origin = np.asarray(origin, np.float64)
        r32 = np.asarray(rot, np.float32)
        x, y, z = self._dirs_t
        dx = r32[0, 0] * x + r32[0, 1] * y + r32[0, 2] * z  # (F,) ray directions, world axes
        dy = r32[1, 0] * x + r32[1, 1] * y + r32[1, 2] * z
        dz = r32[2, 0] * x + r32[2, 1] * y + r32[2, 2] * z
        t_best, cell = self._ground(origin, dx, dy, dz)
        n = len(dx)
        kind = np.zeros(n, np.int8)  # 0 ground, 1 box, 2 cylinder, 3 ellipsoid
        index = np.full(n, -1, np.int64)
        prims = self._static.select(origin, self.beams.max_range_m, self.world.movers_at(t_s))
        hits = _cast_objects(
            prims, origin, rot, (dx, dy, dz), t_best, self._slot, self.el, self.off, self.n_az, self.step, rng, self._zoff
        )
        for ray, t, _ in hits:
            if len(ray):
                np.minimum.at(t_best, ray, t)
        for k, (ray, t, owner) in enumerate(hits, start=1):
            if len(ray):
                win = t == t_best[ray]
                kind[ray[win]] = k
                index[ray[win]] = owner[win]
        return self._sensor_model(origin, (dx, dy, dz), t_best, cell, kind, index, prims, rng)

    def _ground(self, origin: np.ndarray, dx: np.ndarray, dy: np.ndarray, dz: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Distance (F,) float32 along each ray to the ground height field (inf where none within range),
        and the flat mosaic cell (F,) int32 each ray hit. Each ray starts at its laser's height
        (sensor origin + the laser's vertical offset)."""
        x0, y0, size, hmap, _ = self._mosaic_for(origin[0], origin[1])
        self._last_mosaic = (x0, y0, size)
        hflat = hmap.ravel()
        f32 = np.float32
        inv_cell = f32(1.0 / GROUND_CELL_M)
        ox, oy = f32(origin[0] - x0), f32(origin[1] - y0)
        oz = f32(origin[2]) + self._zoff  # (F,) laser heights
        t_max = f32(self.ground_range_m)
        s = -dz  # downward component
        down = s > f32(0.004)
        inv_s = np.where(down, f32(1.0) / np.where(down, s, f32(1.0)), f32(0.0))
        g0 = hflat[int(oy * inv_cell) * size + int(ox * inv_cell)]
        t = (oz - g0) * inv_s
        active = down & (t < f32(1.5) * t_max)
        reach = active.copy()  # rays that can meet the ground within range at all
        t = np.where(active, t, t_max)
        lo = np.zeros_like(t)
        hi = np.full_like(t, np.inf)
        cell = np.zeros(len(t), np.int32)
        tol = f32(0.01)
        lim = size - 1

        def lookup(tt, ddx, ddy):
            tt = np.minimum(tt, t_max)
            ix = ((ox + tt * ddx) * inv_cell).astype(np.int32)
            iy = ((oy + tt * ddy) * inv_cell).astype(np.int32)
            np.clip(ix, 0, lim, out=ix)
            np.clip(iy, 0, lim, out=iy)
            c = iy * size + ix
            return hflat[c], c

        # Two fixed-point steps over all rays (no gathers), then the unsettled rays on their own.
        for _ in range(2):
            g, c = lookup(t, dx, dy)
            f = oz - t * s - g  # ray height above the ground at t
            above = f > 0
            lo = np.where(above, np.maximum(lo, t), lo)
            hi = np.where(above, hi, np.minimum(hi, t))
            cell = np.where(active, c, cell)
            ok = np.abs(f) < tol
            tn = (oz - g) * inv_s
            tn = np.where(((tn <= lo) | (tn >= hi)) & (hi < np.inf), f32(0.5) * (lo + hi), tn)
            t = np.where(active & ~ok, tn, t)
            active &= ~ok
        act = np.flatnonzero(active)
        for _ in range(4):
            if len(act) == 0:
                break
            ta, sa = t[act], s[act]
            g, c = lookup(ta, dx[act], dy[act])
            oza = oz[act]
            f = oza - ta * sa - g
            above = f > 0
            la = np.where(above, np.maximum(lo[act], ta), lo[act])
            ha = np.where(above, hi[act], np.minimum(hi[act], ta))
            lo[act], hi[act], cell[act] = la, ha, c
            ok = np.abs(f) < tol
            tn = (oza - g) * inv_s[act]
            tn = np.where(((tn <= la) | (tn >= ha)) & (ha < np.inf), f32(0.5) * (la + ha), tn)
            t[act] = np.where(ok, ta, tn)
            act = act[~ok]
        if len(act):  # curb faces, ditch walls: bisect in the bracket, or no hit without one
            has = hi[act] < np.inf
            t[act[~has]] = np.inf
            act = act[has]
            a, b = lo[act], hi[act]
            sa, ddx, ddy, oza = s[act], dx[act], dy[act], oz[act]
            for _ in range(7):
                mid = f32(0.5) * (a + b)
                g, _c = lookup(mid, ddx, ddy)
                above = oza - mid * sa - g > 0
                a = np.where(above, mid, a)
                b = np.where(above, b, mid)
            t[act] = b
            cell[act] = lookup(b, ddx, ddy)[1]
        t = np.where(reach & (t <= t_max), t, f32(np.inf))
        return t, cell

    def _sensor_model(
        self,
        origin: np.ndarray,
        d: tuple,
        t: np.ndarray,
        cell: np.ndarray,
        kind: np.ndarray,
        index: np.ndarray,
        prims: _Prims,
        rng: np.random.Generator,
    ) -> LidarScan:
        """Materials, incidence, vegetation, intensity, dropouts, noise → the reported points.

        Works on all free rays at once (misses have t = inf and drop out at the end), which is cheaper
        than compacting the ~95 % that hit something.
        """
        bt, m = self.beams, self.model
        f32 = np.float32
        n = len(t)
        ground = kind == 0
        assert self._mosaic is not None  # set by _ground (via _mosaic_for) before the sensor model runs
        mat = np.where(ground, self._mosaic[4].ravel()[cell], np.uint8(0))
        cosi = -d[2]  # ground: incidence from the vertical
        th = t.copy()
        rough = MATERIALS.roughness_m[mat]
        veg = np.flatnonzero(rough > 0)
        if len(veg):  # grazing rays stop on the grass or crop above the soil
            lift = rng.random(len(veg), dtype=f32) * rough[veg]
            th[veg] = np.maximum(th[veg] - lift / np.maximum(cosi[veg], f32(0.02)), f32(0.5) * th[veg])
        glass = None
        for k in (1, 2, 3):
            sel = np.flatnonzero(kind == k)
            if len(sel):
                mk, ck, drop = prims.surface(k, index[sel], origin, d[0][sel], d[1][sel], d[2][sel], th[sel], self._zoff[sel])
                mat[sel] = mk
                cosi[sel] = ck
                if drop is not None and drop.any():
                    glass = sel[drop]
        np.clip(cosi, f32(0.02), f32(1.0), out=cosi)
        u = rng.random(3 * n, dtype=f32)
        # Reflectance texture: triangular noise of unit variance (cheaper than Gaussian, looks the same).
        tri = (u[:n] + u[n : 2 * n] - f32(1.0)) * f32(2.449)
        refl = MATERIALS.reflectance[mat] * (f32(1.0) + MATERIALS.spread[mat] * tri)
        np.clip(refl, f32(0.005), f32(1.0), out=refl)
        r = np.maximum(th, f32(1.0))
        p_det = -np.expm1(-(refl * cosi) / (r * r * f32(m.signal_ref)))
        keep = u[2 * n :] < p_det * f32(1.0 - m.random_loss)
        keep &= (th >= bt.min_range_m) & (th <= bt.max_range_m)  # inf fails here
        if glass is not None:
            keep[glass] &= rng.random(len(glass), dtype=f32) < f32(0.25)  # most window hits return nothing
        sel = np.flatnonzero(keep)
        ths, mats, cs = th[sel], mat[sel], cosi[sel]
        v = rng.random(len(sel), dtype=f32)
        inten = refl[sel] * cs ** MATERIALS.incidence_exp[mats] / (f32(1.0) + (ths / f32(m.range_half_m)) ** f32(m.range_exp))
        inten[v < m.zero_share] = 0.0
        q = f32(m.intensity_quant)
        inten = np.clip(np.round(inten / q) * q, 0.0, 0.99) * f32(self.rig.intensity_scale)
        rn = ths + rng.standard_normal(len(sel), dtype=f32) * f32(bt.range_noise_m)
        res = f32(bt.range_resolution_m)
        rn = np.round(rn / res) * res
        pts = np.empty((len(sel), 4), f32)
        pts[:, 0] = self._dirs_t[0][sel] * rn
        pts[:, 1] = self._dirs_t[1][sel] * rn
        pts[:, 2] = self._dirs_t[2][sel] * rn + self._zoff[sel]
        pts[:, 3] = inten
        full = self.free[sel]
        return LidarScan(
            points=pts, ring=(full // self.n_az).astype(np.uint8), column=(full % self.n_az).astype(np.uint16), material=mats
        )

    # -- a drive ----------------------------------------------------------------------------------
    def render_track(
        self, track: PoseTrack, indices: np.ndarray | None = None, seed: int | None = None, states: VehicleStates | None = None
    ):
        """Yield (index, LidarScan) for the poses at ``indices`` (default: all) of ``track``.

        Scan i is seeded with (world seed or ``seed``, i), so rendering a subset (every k-th frame, only
        keyframes) gives exactly the scans a full render would give at those frames.
        """
        origins, rots = lidar_poses(self.world, track, self.rig, states)
        idx = np.arange(len(track)) if indices is None else np.asarray(indices, np.int64)
        base = self.world.seed if seed is None else seed
        t0 = track.t_ns[0]
        for i in idx:
            yield int(i), self.render(origins[i], rots[i], t_s=(track.t_ns[i] - t0) * 1e-9, seed=(base, 97, int(i)))


# -- primitives near the sensor --------------------------------------------------------------------
@dataclass
class _Prims:
    """Primitives selected for one scan (absolute local coordinates)."""

    boxes: Boxes
    cyl_xy: np.ndarray
    cyl_z: np.ndarray  # (N, 2) z0, z1
    cyl_r: np.ndarray
    cyl_mat: np.ndarray
    ell_c: np.ndarray
    ell_r: np.ndarray  # (N, 2) r_xy, r_z
    ell_mat: np.ndarray
    ell_por: np.ndarray

    def surface(
        self,
        k: int,
        idx: np.ndarray,
        origin: np.ndarray,
        dx: np.ndarray,
        dy: np.ndarray,
        dz: np.ndarray,
        t: np.ndarray,
        zoff: np.ndarray,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
        """Material, |cos incidence| and a no-return mask (window glass, or None) of hits on primitives of kind
        ``k`` (1 box, 2 cylinder, 3 ellipsoid)."""
        f32 = np.float32
        if k == 1:
            b = self.boxes
            yaw = b.yaw[idx]
            c, s = np.cos(yaw).astype(f32), np.sin(yaw).astype(f32)
            cen = (b.centre[idx] - origin).astype(f32)
            hx, hy, hz = (b.half[idx, i].astype(f32) for i in range(3))
            rx, ry, rz = dx * t - cen[:, 0], dy * t - cen[:, 1], zoff + dz * t - cen[:, 2]
            ux, uy = rx * c + ry * s, -rx * s + ry * c  # hit point in box coordinates
            lx, ly, lz = np.abs(ux) / hx, np.abs(uy) / hy, np.abs(rz) / hz
            cx = np.abs(dx * c + dy * s)
            cy = np.abs(-dx * s + dy * c)
            on_x = (lx >= ly) & (lx >= lz)
            cos = np.where(on_x, cx, np.where(ly >= lz, cy, np.abs(dz)))
            mat = b.material[idx]
            # Facades have windows: glass gives no return most of the time. Floors every 3 m, windows
            # 0.9–2.3 m above each floor, 1.4 m wide every 2.6 m, the grid shifted per building.
            along = np.where(on_x, uy, ux) + (cen[:, 0] * f32(0.37) + cen[:, 1] * f32(0.61)) % f32(2.6)
            up = rz + hz
            win = (mat == Mat.FACADE) & (up > 2.5) & (lz < 0.999)
            win &= (np.mod(up, f32(3.0)) > 0.9) & (np.mod(up, f32(3.0)) < 2.3) & (np.mod(along, f32(2.6)) < 1.4)
            return mat, cos, win
        if k == 2:
            cen = (self.cyl_xy[idx] - origin[:2]).astype(f32)
            nx, ny = dx * t - cen[:, 0], dy * t - cen[:, 1]
            nn = np.maximum(np.sqrt(nx * nx + ny * ny), f32(1e-6))
            return self.cyl_mat[idx], np.abs(dx * nx + dy * ny) / nn, None
        cen = (self.ell_c[idx] - origin).astype(f32)
        rxy2 = (self.ell_r[idx, 0] ** 2).astype(f32)
        rz2 = (self.ell_r[idx, 1] ** 2).astype(f32)
        nx, ny, nz = (dx * t - cen[:, 0]) / rxy2, (dy * t - cen[:, 1]) / rxy2, (zoff + dz * t - cen[:, 2]) / rz2
        nn = np.maximum(np.sqrt(nx * nx + ny * ny + nz * nz), f32(1e-9))
        return self.ell_mat[idx], np.abs(dx * nx + dy * ny + dz * nz) / nn, None


@dataclass
class _StaticPrims:
    """The world's static primitives with their footprint circles, for fast range culling."""

    world: World
    box_xy: np.ndarray
    box_rad: np.ndarray

    @staticmethod
    def from_world(world: World) -> _StaticPrims:
        b = world.boxes
        return _StaticPrims(world, b.centre[:, :2], np.hypot(b.half[:, 0], b.half[:, 1]))

    def select(self, origin: np.ndarray, range_m: float, movers: Boxes) -> _Prims:
        w = self.world
        o = origin[:2]
        bsel = np.flatnonzero(np.hypot(*(self.box_xy - o).T) < range_m + self.box_rad)
        csel = np.flatnonzero(np.hypot(*(w.cylinders.xy - o).T) < range_m + w.cylinders.radius)
        esel = np.flatnonzero(np.hypot(*(w.ellipsoids.centre[:, :2] - o).T) < range_m + w.ellipsoids.r_xy)
        b = w.boxes
        boxes = Boxes(
            np.vstack([b.centre[bsel], movers.centre]),
            np.vstack([b.half[bsel], movers.half]),
            np.concatenate([b.yaw[bsel], movers.yaw]),
            np.concatenate([b.material[bsel], movers.material]),
            np.concatenate([b.porosity[bsel], movers.porosity]),
            np.concatenate([b.volumetric[bsel], movers.volumetric]),
        )
        c, e = w.cylinders, w.ellipsoids
        return _Prims(
            boxes=boxes,
            cyl_xy=c.xy[csel],
            cyl_z=np.column_stack([c.z0[csel], c.z1[csel]]),
            cyl_r=c.radius[csel],
            cyl_mat=c.material[csel],
            ell_c=e.centre[esel],
            ell_r=np.column_stack([e.r_xy[esel], e.r_z[esel]]),
            ell_mat=e.material[esel],
            ell_por=e.porosity[esel],
        )


# -- object intersection ---------------------------------------------------------------------------
def _candidates(
    az_lo: np.ndarray,
    az_hi: np.ndarray,
    full: np.ndarray,
    el_lo: np.ndarray,
    el_hi: np.ndarray,
    el: np.ndarray,
    off: np.ndarray,
    n_az: int,
    step: float,
) -> tuple[np.ndarray, np.ndarray]:
    """(ray index, primitive index) pairs whose ray can reach each primitive's angular footprint.

    az_lo/az_hi: (P,) sensor-frame azimuth interval (rad, az_lo ≤ az_hi, may exceed ±π); ``full``: (P,) the
    footprint surrounds the sensor; el_lo/el_hi: (P,) sensor-frame elevation interval; el (B,) descending.
    """
    neg = -el
    b0 = np.searchsorted(neg, -el_hi, side="left")
    b1 = np.searchsorted(neg, -el_lo, side="right")
    nb = np.maximum(b1 - b0, 0)
    pp, k = _expand(nb)
    beam = b0[pp] + k
    c_lo = np.ceil((az_lo[pp] - off[beam]) / step).astype(np.int64)
    c_hi = np.floor((az_hi[pp] - off[beam]) / step).astype(np.int64)
    nc = np.clip(c_hi - c_lo + 1, 0, n_az)
    f = full[pp]
    c_lo = np.where(f, 0, c_lo)
    nc = np.where(f, n_az, nc)
    q, kc = _expand(nc)
    col = (c_lo[q] + kc) % n_az
    return beam[q] * n_az + col, pp[q]


def _circle_footprint(rel_xy: np.ndarray, radius: np.ndarray):
    """Azimuth interval (W-frame), nearest/farthest horizontal distance, and 'surrounds the sensor' of circles."""
    rho = np.hypot(rel_xy[:, 0], rel_xy[:, 1])
    a_c = np.arctan2(rel_xy[:, 1], rel_xy[:, 0])
    half = np.arcsin(np.clip(radius / np.maximum(rho, 1e-9), 0, 1))
    return a_c - half, a_c + half, np.maximum(rho - radius, 0.0), rho + radius, rho <= radius * 1.0001


def _box_footprint(rel_xy: np.ndarray, corners: np.ndarray, d_min: np.ndarray, inside: np.ndarray):
    """As :func:`_circle_footprint` for rectangles given by their corners (P, 4, 2) relative to the sensor."""
    a_c = np.arctan2(rel_xy[:, 1], rel_xy[:, 0])
    ca = np.arctan2(corners[..., 1], corners[..., 0])
    rel = np.angle(np.exp(1j * (ca - a_c[:, None])))
    d_max = np.hypot(corners[..., 0], corners[..., 1]).max(axis=1)
    return a_c + rel.min(axis=1), a_c + rel.max(axis=1), d_min, d_max, inside


def _angular_bounds(footprint, z_lo: np.ndarray, z_hi: np.ndarray, yaw_s: float, tilt: float):
    """Sensor-frame azimuth/elevation intervals of footprints with relative heights [z_lo, z_hi] (P,).

    ``footprint`` is what :func:`_circle_footprint` / :func:`_box_footprint` return; yaw_s is the sensor
    heading and ``tilt`` its tilt from level (rad), which widen the intervals so no ray is missed.
    Returns (az_lo, az_hi, full, el_lo, el_hi, d_min).
    """
    a_lo, a_hi, d_min, d_max, inside = footprint
    el_hi = np.arctan2(z_hi, np.where(z_hi > 0, d_min, d_max))
    el_lo = np.arctan2(z_lo, np.where(z_lo < 0, d_min, d_max))
    margin = tilt * np.maximum(np.abs(np.tan(np.clip(el_lo, -1.4, 1.4))), np.abs(np.tan(np.clip(el_hi, -1.4, 1.4)))) + 0.004
    a_lo = a_lo - yaw_s - margin
    a_hi = a_hi - yaw_s + margin
    full = inside | (a_hi - a_lo >= 2 * np.pi) | (el_hi > 1.3)
    return a_lo, a_hi, full, el_lo - tilt - 0.002, el_hi + tilt + 0.002, d_min


def _cast_objects(
    prims: _Prims,
    origin: np.ndarray,
    rot: np.ndarray,
    d: tuple,
    t_ground: np.ndarray,
    slot: np.ndarray,
    el: np.ndarray,
    off: np.ndarray,
    n_az: int,
    step: float,
    rng: np.random.Generator,
    zoff: np.ndarray,
) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """Hits on boxes, cylinders and ellipsoids: [(free-ray index, distance, primitive index)] per kind.

    ``slot`` maps a full-grid ray to its position among the free (unblocked) rays, −1 if blocked; ``zoff``
    (F,) is each ray's laser height above the sensor origin (taken as vertical: the body tilts ≤ a few °).
    """
    zmax = float(zoff.max()) if len(zoff) else 0.0
    yaw_s = float(np.arctan2(rot[1, 0], rot[0, 0]))
    tilt = float(np.arccos(np.clip(rot[2, 2], -1, 1)))
    dx, dy, dz = d
    f32 = np.float32
    empty = (np.zeros(0, np.int64), np.zeros(0, f32), np.zeros(0, np.int64))
    out = []

    def rays_for(bounds):
        a_lo, a_hi, full, e_lo, e_hi, dmin = bounds
        ray, p = _candidates(a_lo, a_hi, full, e_lo, e_hi, el, off, n_az, step)
        ray = slot[ray]
        keep = ray >= 0
        ray, p = ray[keep], p[keep]
        keep = t_ground[ray] > dmin[p].astype(f32)  # the ground stops the ray before it gets there
        return ray[keep], p[keep]

    # boxes (slab test in each box's frame)
    b = prims.boxes
    if len(b):
        rel = b.centre - origin  # (P, 3)
        c, s = np.cos(b.yaw), np.sin(b.yaw)
        fwd = np.stack([c, s], axis=1) * b.half[:, :1]
        lft = np.stack([-s, c], axis=1) * b.half[:, 1:2]
        corners = rel[:, None, :2] + np.stack([fwd + lft, fwd - lft, -fwd - lft, -fwd + lft], axis=1)
        ox_l = -(rel[:, 0] * c + rel[:, 1] * s)  # the sensor in box coordinates
        oy_l = -(-rel[:, 0] * s + rel[:, 1] * c)
        ex = np.maximum(np.abs(ox_l) - b.half[:, 0], 0)
        ey = np.maximum(np.abs(oy_l) - b.half[:, 1], 0)
        ray, p = rays_for(
            _angular_bounds(
                _box_footprint(rel[:, :2], corners, np.hypot(ex, ey), (ex == 0) & (ey == 0)),
                rel[:, 2] - b.half[:, 2] - zmax,
                rel[:, 2] + b.half[:, 2],
                yaw_s,
                tilt,
            )
        )
        rdx, rdy, rdz = dx[ray], dy[ray], dz[ray]
        cp, sp = c.astype(f32)[p], s.astype(f32)[p]
        dl = (rdx * cp + rdy * sp, -rdx * sp + rdy * cp, rdz)
        ol = (ox_l.astype(f32)[p], oy_l.astype(f32)[p], (-rel[:, 2]).astype(f32)[p] + zoff[ray])
        tn = np.full(len(ray), -np.inf, f32)
        tf = np.full(len(ray), np.inf, f32)
        with np.errstate(divide="ignore", invalid="ignore"):
            for a in range(3):
                h = b.half[:, a].astype(f32)[p]
                inv = f32(1.0) / dl[a]
                t1 = (-h - ol[a]) * inv
                t2 = (h - ol[a]) * inv
                tn = np.maximum(tn, np.minimum(t1, t2))
                tf = np.minimum(tf, np.maximum(t1, t2))
        ok = (tn <= tf) & (tn > 0)
        por = b.porosity[p]
        ok &= ~((por > 0) & (rng.random(len(p), dtype=f32) < por))
        vol = np.flatnonzero(b.volumetric[p] & ok)
        if len(vol):  # hedges: returns from up to 0.5 m inside
            tn[vol] += rng.random(len(vol), dtype=f32) * np.minimum(tf[vol] - tn[vol], f32(0.5))
        out.append((ray[ok], tn[ok], p[ok]))
    else:
        out.append(empty)

    # vertical cylinders (side surface)
    if len(prims.cyl_r):
        rel = prims.cyl_xy - origin[:2]
        zlo, zhi = prims.cyl_z[:, 0] - origin[2], prims.cyl_z[:, 1] - origin[2]
        ray, p = rays_for(_angular_bounds(_circle_footprint(rel, prims.cyl_r), zlo - zmax, zhi, yaw_s, tilt))
        rdx, rdy = dx[ray], dy[ray]
        ox, oy = (-rel[:, 0]).astype(f32)[p], (-rel[:, 1]).astype(f32)[p]
        r = prims.cyl_r.astype(f32)[p]
        a = rdx * rdx + rdy * rdy
        bq = ox * rdx + oy * rdy
        cq = ox * ox + oy * oy - r * r
        disc = bq * bq - a * cq
        with np.errstate(invalid="ignore", divide="ignore"):
            t = (-bq - np.sqrt(disc)) / a
        z = zoff[ray] + t * dz[ray]
        ok = (disc > 0) & (cq > 0) & (t > 0) & (z >= zlo.astype(f32)[p]) & (z <= zhi.astype(f32)[p])
        out.append((ray[ok], t[ok], p[ok]))
    else:
        out.append(empty)

    # vertical-axis ellipsoids (scaled to spheres)
    if len(prims.ell_mat):
        rel = prims.ell_c - origin
        rxy, rz = prims.ell_r[:, 0], prims.ell_r[:, 1]
        ray, p = rays_for(_angular_bounds(_circle_footprint(rel[:, :2], rxy), rel[:, 2] - rz - zmax, rel[:, 2] + rz, yaw_s, tilt))
        rdx, rdy = dx[ray], dy[ray]
        k = (rxy / rz).astype(f32)[p]
        ox, oy = (-rel[:, 0]).astype(f32)[p], (-rel[:, 1]).astype(f32)[p]
        oz = ((-rel[:, 2]).astype(f32)[p] + zoff[ray]) * k
        rdz = dz[ray] * k
        r = rxy.astype(f32)[p]
        a = rdx * rdx + rdy * rdy + rdz * rdz
        bq = ox * rdx + oy * rdy + oz * rdz
        cq = ox * ox + oy * oy + oz * oz - r * r
        disc = bq * bq - a * cq
        with np.errstate(invalid="ignore"):
            sq = np.sqrt(disc)
        t_in = (-bq - sq) / a
        t_out = (-bq + sq) / a
        ok = (disc > 0) & (cq > 0) & (t_in > 0)
        por = prims.ell_por[p]
        ok &= ~((por > 0) & (rng.random(len(p), dtype=f32) < por))
        # Foliage is not a shell: returns come from up to a third of the way into the crown.
        t = t_in + rng.random(len(p), dtype=f32) * np.minimum(t_out - t_in, f32(2.0) * r) * f32(0.33)
        out.append((ray[ok], t[ok], p[ok]))
    else:
        out.append(empty)
    return out
