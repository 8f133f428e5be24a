"""Beam tables of the simulated spinning LiDARs: per-laser elevation and azimuth offsets, range limits.

Angles come from published per-laser calibrations, not from an idealised even spread, because the uneven
spacing (dense near the horizon, sparse at the bottom) is what gives a real scan its ring pattern on the
ground and its density fall-off with range.

- Velodyne HDL-64E S2 (the KITTI sensor): ``vert_correction`` / ``rot_correction`` of the HDL-64E S2.1
  calibration ``64e_utexas.yaml`` shipped with the ROS velodyne driver (github.com/ros-drivers/velodyne,
  velodyne_pointcloud/params/, BSD-3-Clause; values from Velodyne's db.xml for that unit), rounded to
  0.001°. Velodyne's HDL-64E S2 manual gives the same envelope: +2.0° … −24.8°, 0.09° … 0.35° azimuth.
  Azimuth step 0.18° (2000 columns per turn at 10 Hz), which is what the real KITTI scans in
  ``shared/data/realdata`` show (median step between neighbours of one ring: 0.18°).
- Hesai Pandar64: the nominal elevation / azimuth-offset table of the Pandar64 user manual (also the
  defaults ``pandar64_elev_angle_map`` / ``pandar64_horizatal_azimuth_offset_map`` of Hesai's Apache-2.0
  SDK), +14.882° … −24.897°, 0.167° steps between −6° and +2°; 0.2° azimuth at 10 Hz (1800 columns).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

# fmt: off
_HDL64E_S2_ELEVATION_DEG = (  # laser id 0..63
    -7.158, -6.818, 0.318, 0.658, -6.478, -6.138, -8.521, -8.180,
    -5.798, -5.458, -7.839, -7.499, -3.080, -2.741, -5.118, -4.778,
    -2.401, -2.061, -4.439, -4.099, -1.722, -1.382, -3.759, -3.420,
    0.999, 1.339, -1.042, -0.702, 1.680, 2.021, -0.362, -0.022,
    -22.738, -22.226, -11.514, -11.002, -21.715, -21.204, -24.711, -24.276,
    -20.693, -20.183, -23.763, -23.250, -16.615, -16.106, -19.673, -19.163,
    -15.596, -15.087, -18.558, -18.144, -14.577, -14.067, -17.634, -17.125,
    -10.490, -9.977, -13.557, -13.047, -9.464, -8.950, -12.536, -12.025,
)
_HDL64E_S2_AZIMUTH_OFFSET_DEG = (
    -4.000, -2.250, 4.000, 6.000, 0.800, 2.250, 0.000, 1.300,
    4.700, 6.500, 4.000, 6.000, -3.900, -2.000, -4.800, -2.750,
    0.500, 2.250, 0.000, 1.750, 4.900, 6.250, 4.000, 6.000,
    -3.500, -2.000, -4.500, -2.700, 0.600, 2.000, -0.250, 1.700,
    -7.000, -3.500, 5.500, 8.500, -0.500, 3.500, -1.000, 2.000,
    7.000, 10.000, 6.000, 9.500, -6.500, -3.250, -8.000, -5.000,
    0.000, 3.200, -1.000, 2.000, 7.000, 9.500, 6.000, 9.000,
    -6.000, -3.500, -8.000, -4.500, 0.000, 2.500, -1.000, 1.800,
)
_PANDAR64_ELEVATION_DEG = (  # channel 1..64
    14.882, 11.032, 8.059, 5.057, 3.040, 2.028, 1.860, 1.688, 1.522, 1.351,
    1.184, 1.013, 0.846, 0.675, 0.508, 0.337, 0.169, 0.000, -0.169, -0.337,
    -0.508, -0.675, -0.845, -1.013, -1.184, -1.351, -1.522, -1.688, -1.860, -2.028,
    -2.198, -2.365, -2.536, -2.700, -2.873, -3.040, -3.210, -3.375, -3.548, -3.712,
    -3.884, -4.050, -4.221, -4.385, -4.558, -4.720, -4.892, -5.057, -5.229, -5.391,
    -5.565, -5.726, -5.898, -6.061, -7.063, -8.059, -9.060, -9.885, -11.032, -12.006,
    -12.974, -13.930, -18.889, -24.897,
)
_PANDAR64_AZIMUTH_OFFSET_DEG = (
    -1.042, -1.042, -1.042, -1.042, -1.042, -1.042, 1.042, 3.125, 5.208, -5.208,
    -3.125, -1.042, 1.042, 3.125, 5.208, -5.208, -3.125, -1.042, 1.042, 3.125,
    5.208, -5.208, -3.125, -1.042, 1.042, 3.125, 5.208, -5.208, -3.125, -1.042,
    1.042, 3.125, 5.208, -5.208, -3.125, -1.042, 1.042, 3.125, 5.208, -5.208,
    -3.125, -1.042, 1.042, 3.125, 5.208, -5.208, -3.125, -1.042, 1.042, 3.125,
    5.208, -5.208, -3.125, -1.042, -1.042, -1.042, -1.042, -1.042, -1.042, -1.042,
    -1.042, -1.042, -1.042, -1.042,
)
# fmt: on


@dataclass(frozen=True)
class BeamTable:
    """A spinning multi-beam LiDAR: laser angles, resolution and the limits of its range measurement.

    Attributes:
        name: device name, e.g. "Velodyne HDL-64E S2".
        elevation_deg: (B,) elevation of each laser above the sensor's xy plane, degrees, in laser-id order.
        azimuth_offset_deg: (B,) per-laser azimuth offset (the lasers sit at different angles on the head).
        n_azimuth: firings per laser per turn; the azimuth step is 360° / ``n_azimuth``.
        min_range_m / max_range_m: returns closer / farther than this are not reported.
        range_noise_m: 1-σ Gaussian range noise.
        range_resolution_m: the range is quantised to this step (HDL-64E: 2 mm).
        rate_hz: turns per second (scan rate).
        vertical_offset_m: (B,) height of each laser's origin above the sensor origin (laser-id order);
            empty = all 0. Points are reported from the sensor origin, so near objects seen by a raised laser
            appear at a larger elevation than the laser's angle.
    """

    name: str
    elevation_deg: tuple[float, ...]
    azimuth_offset_deg: tuple[float, ...]
    n_azimuth: int
    min_range_m: float
    max_range_m: float
    range_noise_m: float
    range_resolution_m: float
    rate_hz: float = 10.0
    vertical_offset_m: tuple[float, ...] = ()

    @property
    def n_beams(self) -> int:
        return len(self.elevation_deg)

    @property
    def n_rays(self) -> int:
        return self.n_beams * self.n_azimuth

    @property
    def azimuth_step_rad(self) -> float:
        return 2.0 * np.pi / self.n_azimuth

    @property
    def order(self) -> np.ndarray:
        """(B,) laser ids sorted by elevation, top beam first (the ring order of a KITTI .bin)."""
        return np.argsort(-np.asarray(self.elevation_deg), kind="stable")

    def sorted_angles_rad(self) -> tuple[np.ndarray, np.ndarray]:
        """(B,) elevation and (B,) azimuth offset in radians, top beam first."""
        o = self.order
        return (np.radians(np.asarray(self.elevation_deg))[o], np.radians(np.asarray(self.azimuth_offset_deg))[o])

    def sorted_vertical_offsets(self) -> np.ndarray:
        """(B,) laser origin heights above the sensor origin (m), top beam first."""
        v = np.asarray(self.vertical_offset_m, np.float64) if self.vertical_offset_m else np.zeros(self.n_beams)
        return v[self.order]

    def ray_directions(self) -> np.ndarray:
        """(B, A, 3) float32 unit ray directions in the sensor frame (x forward, y left, z up).

        Beam b is the b-th highest laser; column a fires at azimuth a·step + offset_b, counter-clockwise from
        straight ahead, so a row read left to right starts ahead and turns left like a KITTI ring.
        """
        el, off = self.sorted_angles_rad()
        az = np.arange(self.n_azimuth) * self.azimuth_step_rad  # (A,)
        azb = az[None, :] + off[:, None]  # (B, A)
        ce = np.cos(el)[:, None]
        d = np.stack([ce * np.cos(azb), ce * np.sin(azb), np.broadcast_to(np.sin(el)[:, None], azb.shape)], axis=-1)
        return d.astype(np.float32)


HDL64E = BeamTable(
    name="Velodyne HDL-64E S2",
    elevation_deg=_HDL64E_S2_ELEVATION_DEG,
    azimuth_offset_deg=_HDL64E_S2_AZIMUTH_OFFSET_DEG,
    n_azimuth=2000,
    min_range_m=0.9,
    # The data sheet says 120 m, but KITTI's scans hold nothing beyond 80 m (the six real scans in
    # shared/data: 0.7 % of points at 60–80 m, the farthest at 79.8 m, none further) — KITTI's cut.
    max_range_m=80.0,
    range_noise_m=0.02,  # manual: < 2 cm 1-σ
    range_resolution_m=0.002,
    # The upper block (laser ids 0–31) sits above the sensor origin. Fitted on the real KITTI scans: the top
    # ring's apparent elevation follows 1.93° + atan(0.21 m / range) (4.4° at 3–6 m, 2.2° at 40–80 m). The
    # lower block shows no offset (the innermost ground ring starts at 3.7 m = 1.73 m / tan 24.7°).
    vertical_offset_m=(0.21,) * 32 + (0.0,) * 32,
)
"""The KITTI LiDAR: 64 lasers +2.0° … −24.7°, 0.18° azimuth, returns up to 80 m as in KITTI."""

PANDAR64 = BeamTable(
    name="Hesai Pandar64",
    elevation_deg=_PANDAR64_ELEVATION_DEG,
    azimuth_offset_deg=_PANDAR64_AZIMUTH_OFFSET_DEG,
    n_azimuth=1800,
    min_range_m=0.3,
    max_range_m=200.0,
    range_noise_m=0.02,  # manual: ±2 cm typical
    range_resolution_m=0.004,
)
"""The rural-profile LiDAR: 64 channels +14.9° … −24.9°, 0.2° azimuth, 200 m."""
