"""Frames and the grid, against hand computations and an independent projection."""

import numpy as np
import pytest
from pyproj import Geod

from topotraj.toolkit.errors import ConfigError, MapError
from topotraj.toolkit.geo import (
    densify,
    ego_to_world,
    interpolate_at,
    meridian_convergence,
    resample,
    track_heading,
    utm_crs_for,
    utm_epsg_for,
    utm_to_wgs84,
    wgs84_to_utm,
    world_to_ego,
)
from topotraj.toolkit.grid import PAPER_GRID, BevGrid


def test_paper_grid_numbers():
    g = PAPER_GRID
    assert g.shape == (300, 400)
    assert g.ego_pixel == (200, 200)  # SPEC §4
    assert g.scaled_shape(0.25) == (75, 100)
    # row 0 is 32 m ahead, column 0 is 32 m to the left
    r, c = g.cell_index(np.array([[-32.0, 31.99], [31.99, -15.99]]))
    assert (r.tolist(), c.tolist()) == ([0, 299], [0, 399])
    # clamping at the inclusive upper bounds
    r, c = g.cell_index(np.array([[32.0, -16.0]]))
    assert (int(r[0]), int(c[0])) == (299, 399)


def test_normalised_targets_round_trip():
    xy = np.array([[0.0, 0.0], [-32.0, 32.0], [32.0, -16.0], [1.5, 20.0]])
    uv = PAPER_GRID.normalise(xy)
    np.testing.assert_allclose(uv[0], [0.5, 32 / 48])
    np.testing.assert_allclose(uv[1], [0.0, 0.0])
    np.testing.assert_allclose(uv[2], [1.0, 1.0])
    np.testing.assert_allclose(PAPER_GRID.denormalise(uv), xy)
    np.testing.assert_allclose(PAPER_GRID.to_metres(PAPER_GRID.to_pixel(xy)), xy)


def test_inconsistent_grid_says_which_numbers():
    with pytest.raises(ConfigError, match="not a whole number"):
        BevGrid(cell_m=0.15)
    with pytest.raises(ConfigError, match="empty"):
        BevGrid(x_min_m=10, x_max_m=-10)


def test_ego_frame_axes():
    # heading north (yaw = 90°): a point 5 m north is straight ahead, a point 1 m east is to the right
    pose = np.array([100.0, 200.0, np.pi / 2])
    ego = world_to_ego(np.array([[100.0, 205.0], [101.0, 200.0]]), pose)
    np.testing.assert_allclose(ego, [[0.0, 5.0], [1.0, 0.0]], atol=1e-12)
    # heading east: north is to the left
    ego = world_to_ego(np.array([[100.0, 203.0]]), np.array([100.0, 200.0, 0.0]))
    np.testing.assert_allclose(ego, [[-3.0, 0.0]], atol=1e-12)
    rng = np.random.default_rng(0)
    pts = rng.normal(size=(50, 2)) * 30
    pose = np.array([5.0, -3.0, 2.1])
    np.testing.assert_allclose(ego_to_world(world_to_ego(pts, pose), pose), pts, atol=1e-9)


def test_utm_zone_and_projection_agree_with_geodesic_distance():
    assert utm_epsg_for(48.97, 8.47) == 32632  # KITTI, Karlsruhe
    assert utm_epsg_for(-33.9, 151.2) == 32756  # Sydney, south
    assert utm_epsg_for(60.0, 5.0) == 32632  # Norway exception
    lat = np.array([48.9725, 48.9730])
    lon = np.array([8.4786, 8.4800])
    xy = wgs84_to_utm(lat, lon, "EPSG:32632")
    grid_d = np.hypot(*(xy[1] - xy[0]))
    _, _, geo_d = Geod(ellps="WGS84").inv(lon[0], lat[0], lon[1], lat[1])
    # UTM scale factor near 8.5°E is ≈ 0.99963: grid distance = k · true distance
    assert grid_d / geo_d == pytest.approx(0.99963, abs=2e-5)
    np.testing.assert_allclose(utm_to_wgs84(xy, "EPSG:32632"), np.column_stack([lat, lon]), atol=1e-10)


def test_swapped_or_mixed_zones_are_refused_with_a_hint():
    with pytest.raises(MapError, match="swapped"):
        utm_crs_for(np.array([8.47, 200.0]), np.array([48.97, 48.97]))
    with pytest.raises(MapError, match="--crs"):
        utm_crs_for(np.array([48.0, 48.0]), np.array([11.9, 12.1]))  # zones 32 and 33
    assert utm_crs_for(np.array([48.0]), np.array([8.9])) == "EPSG:32632"


def test_meridian_convergence_sign_matches_geometry():
    # West of the central meridian (9°E) grid north points west of true north: γ < 0 in CCW terms.
    lat, lon = np.array([48.97]), np.array([8.47])
    g = meridian_convergence(lat, lon, "EPSG:32632")[0]
    # true north direction expressed in the grid: project two points on the same meridian
    xy = wgs84_to_utm(np.array([48.97, 48.98]), np.array([8.47, 8.47]), "EPSG:32632")
    north_in_grid = np.arctan2(*(xy[1] - xy[0])[::-1])  # CCW-from-east angle of true north
    assert north_in_grid - np.pi / 2 == pytest.approx(g, abs=1e-5)
    assert np.rad2deg(g) == pytest.approx(-0.40, abs=0.03)


def test_polyline_tools():
    poly = np.array([[0.0, 0.0], [5.0, 0.0], [5.0, 1.0]])
    d = densify(poly, 2.0)
    assert np.all(np.hypot(*np.diff(d, axis=0).T) <= 2.0 + 1e-9)
    for v in poly:  # original vertices kept
        assert np.any(np.all(np.isclose(d, v), axis=1))
    np.testing.assert_allclose(interpolate_at(poly, np.array([0.0, 2.5, 5.5, 99.0])), [[0, 0], [2.5, 0], [5, 0.5], [5, 1]])
    assert len(resample(poly, 1.0)) == 7
    yaw = track_heading(np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 0.0], [1.0, 1.0]]))
    np.testing.assert_allclose(yaw, [0.0, 0.0, np.pi / 2, np.pi / 2])
