"""LiDAR BEV raster (SPEC §4): the kernels against the plain reference, hand-computed cells, real KITTI scans."""

from __future__ import annotations

import math

import numpy as np
import pytest

from topotraj.toolkit import bev
from topotraj.toolkit.errors import ConfigError
from topotraj.toolkit.grid import PAPER_GRID, BevGrid

KITTI_SCANS = (
    "realdata",
    "kitti_raw_2011_10_03_drive_0027_f0-5",
    "2011_10_03",
    "2011_10_03_drive_0027_sync",
    "velodyne_points",
    "data",
)
KITTI_SENSOR_HEIGHT_M = 1.73

# Every implementation rasterize() can dispatch to: the compiled kernel and the numpy fallback.
IMPLEMENTATIONS = {"rasterize": bev.rasterize, "rasterize_numpy": bev.rasterize_numpy}

# A grid whose bounds and cell size are not exact in float32 (and a cell that is not a power of 2):
# catches any float32 shortcut in the range test or the cell index.
ODD_GRID = BevGrid(x_min_m=-10.2, y_min_m=-4.6, z_min_m=-2.3, x_max_m=10.2, y_max_m=15.4, z_max_m=3.3, cell_m=0.2)


def velodyne_to_ego(velo: np.ndarray) -> np.ndarray:
    """KITTI Velodyne (x fwd, y left, z up) → ego (x right, y fwd, z up + sensor height), SPEC §2."""
    ego = np.empty_like(velo)
    ego[:, 0] = -velo[:, 1]
    ego[:, 1] = velo[:, 0]
    ego[:, 2] = velo[:, 2] + np.float32(KITTI_SENSOR_HEIGHT_M)
    ego[:, 3] = velo[:, 3]
    return ego


def random_points(grid: BevGrid, n: int, seed: int, dtype=np.float32) -> np.ndarray:
    """Points meant to break rasterisers: inside, outside, exactly on the range bounds and on cell
    edges, one tight cluster (more than 63 points in one cell), and NaN/inf in every column."""
    rng = np.random.default_rng(seed)
    lo = np.array([grid.x_min_m, grid.y_min_m, grid.z_min_m])
    hi = np.array([grid.x_max_m, grid.y_max_m, grid.z_max_m])
    pad = 0.1 * (hi - lo)
    xyz = rng.uniform(lo - pad, hi + pad, size=(n, 3))
    intensity = rng.uniform(0.0, 1.0, size=(n, 1))
    pts = np.hstack([xyz, intensity])
    k = n // 8
    # Exactly on a bound, per axis, in the target dtype (a float32 point is exactly the float32 bound).
    for axis in range(3):
        rows = rng.choice(n, size=k, replace=False)
        pts[rows, axis] = rng.choice([lo[axis], hi[axis]], size=k)
    # On interior cell edges.
    rows = rng.choice(n, size=k, replace=False)
    pts[rows, 0] = grid.x_min_m + grid.cell_m * rng.integers(0, grid.width + 1, size=k)
    pts[rows, 1] = grid.y_max_m - grid.cell_m * rng.integers(0, grid.height + 1, size=k)
    # One tight cluster, so that the density saturates in a cell.
    pts[:100, :3] = (lo + hi) / 2 + rng.uniform(-0.01, 0.01, size=(100, 3))
    # NaN, +inf and -inf in random columns of random rows.
    for bad in (np.nan, np.inf, -np.inf):
        rows = rng.choice(n, size=k // 4, replace=False)
        cols = rng.integers(0, 4, size=k // 4)
        pts[rows, cols] = bad
    return pts.astype(dtype)


def hand_points(rows: list[tuple[float, float, float, float]]) -> np.ndarray:
    return np.array(rows, dtype=np.float32).reshape(-1, 4)


# -- against the reference implementation ----------------------------------------------------------


def test_compiled_kernel_is_active():
    assert bev.KERNEL == "c", (
        "the C kernel topotraj.toolkit.bev._kernel was not built, so rasterize() runs the slower numpy "
        "fallback; install a C compiler and the Python headers, then rerun `pip install -e .`"
    )


@pytest.mark.parametrize("name", IMPLEMENTATIONS)
@pytest.mark.parametrize("dtype", [np.float32, np.float64])
@pytest.mark.parametrize("grid", [PAPER_GRID, ODD_GRID], ids=["paper", "odd"])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_matches_reference_on_random_points(name, dtype, grid, seed):
    pts = random_points(grid, 30_000, seed, dtype)
    expected = bev.rasterize_reference(pts, grid)
    got = IMPLEMENTATIONS[name](pts, grid)
    assert got.dtype == np.float32 and got.shape == (3, grid.height, grid.width)
    np.testing.assert_array_equal(got, expected)
    # The points do reach every channel's corner cases.
    assert expected[2].max() == 1.0
    assert expected[1].max() == 1.0  # a point sits exactly on z_max


@pytest.mark.parametrize("name", IMPLEMENTATIONS)
def test_intensity_max_matches_reference(name):
    pts = random_points(PAPER_GRID, 5_000, seed=3)
    pts[:, 3] *= 255.0
    np.testing.assert_array_equal(
        IMPLEMENTATIONS[name](pts, intensity_max=255.0), bev.rasterize_reference(pts, intensity_max=255.0)
    )


@pytest.mark.parametrize("name", IMPLEMENTATIONS)
@pytest.mark.parametrize(
    "pts",
    [
        np.zeros((0, 4), np.float32),
        np.full((10, 4), np.nan, np.float32),
        hand_points([(40.0, 0.0, 0.0, 1.0), (0.0, -20.0, 0.0, 1.0), (0.0, 0.0, 3.6, 1.0), (0.0, 0.0, -2.6, 1.0)]),
    ],
    ids=["empty", "all-nan", "all-outside"],
)
def test_no_usable_point_gives_zeros(name, pts):
    out = IMPLEMENTATIONS[name](pts)
    assert out.shape == (3, 300, 400) and out.dtype == np.float32
    assert not out.any()


def test_other_dtypes_and_layouts_match_reference():
    pts64 = random_points(PAPER_GRID, 5_000, seed=4, dtype=np.float64)
    expected = bev.rasterize_reference(pts64)
    np.testing.assert_array_equal(bev.rasterize(np.asfortranarray(pts64)), expected)
    np.testing.assert_array_equal(bev.rasterize(np.hstack([pts64, pts64])[:, :4]), expected)
    np.testing.assert_array_equal(bev.rasterize(pts64.astype(">f8")), expected)  # big-endian PointCloud2
    ints = np.nan_to_num(pts64, nan=0.0, posinf=0.0, neginf=0.0).round().astype(np.int32)
    np.testing.assert_array_equal(bev.rasterize(ints), bev.rasterize_reference(ints))


def test_falls_back_to_numpy_without_the_kernel(monkeypatch):
    pts = random_points(PAPER_GRID, 5_000, seed=5)
    monkeypatch.setattr(bev, "_kernel", None)
    np.testing.assert_array_equal(bev.rasterize(pts), bev.rasterize_reference(pts))


# -- hand-computed values --------------------------------------------------------------------------


def test_hand_computed_raster():
    g = PAPER_GRID
    pts = hand_points(
        [
            # Two points in the ego cell: row = floor((32 - y) / 0.16) = 200, col = floor((x + 32) / 0.16) = 200.
            (0.05, -0.05, 0.5, 0.2),
            (0.10, -0.10, 1.0, 0.6),
            # The far corner, exactly on x_max, y_min, z_max: kept, clamped into the last row and column.
            (32.0, -16.0, 3.5, 1.0),
            # The near corner, exactly on x_min, y_max, z_min: row 0, col 0, height 0.
            (-32.0, 32.0, -2.5, 0.3),
            # Dropped: NaN intensity, inf coordinate, just beyond a bound.
            (1.0, 1.0, 0.0, np.nan),
            (np.inf, 1.0, 0.0, 0.5),
            (1.0, 1.0, 3.5001, 0.5),
        ]
    )
    out = bev.rasterize(pts, g)
    one_point, two_points = math.log(2) / math.log(64), math.log(3) / math.log(64)
    expected = {
        (200, 200): (0.4, (1.0 + 2.5) / 6.0, two_points),
        (299, 399): (1.0, 1.0, one_point),
        (0, 0): (0.3, 0.0, one_point),
    }
    for (row, col), values in expected.items():
        np.testing.assert_allclose(out[:, row, col], values, rtol=0, atol=1e-6)
    occupied = {(int(r), int(c)) for r, c in zip(*np.nonzero(out[2]))}
    assert occupied == set(expected)
    assert out[0].sum() == pytest.approx(0.4 + 1.0 + 0.3, abs=1e-6)
    assert g.ego_pixel == (200, 200)


def test_channel_order():
    assert bev.CHANNELS == ("intensity", "height", "density")
    # intensity 0.9, height (1.0 + 2.5) / 6 = 0.5833, one point → density ln 2 / ln 64 = 1/6
    out = bev.rasterize(hand_points([(5.0, 10.0, 1.0, 0.9)]))
    row, col = PAPER_GRID.cell_index(np.array([[5.0, 10.0]]))
    np.testing.assert_allclose(out[:, row[0], col[0]], [0.9, 3.5 / 6.0, 1.0 / 6.0], atol=1e-6)


def test_bounds_are_inclusive_and_one_ulp_beyond_is_dropped():
    g = PAPER_GRID
    inside = hand_points([(g.x_min_m, 0, 0, 1), (g.x_max_m, 0, 0, 1), (0, g.y_min_m, 0, 1), (0, g.y_max_m, 0, 1)])
    assert bev.rasterize(inside)[2].astype(bool).sum() == 4
    assert bev.rasterize(inside)[2, 200, 399] > 0  # x == x_max → last column
    assert bev.rasterize(inside)[2, 299, 200] > 0  # y == y_min → last row
    up, down = np.float32(np.inf), np.float32(-np.inf)
    beyond = hand_points(
        [
            (np.nextafter(np.float32(g.x_min_m), down), 0, 0, 1),
            (np.nextafter(np.float32(g.x_max_m), up), 0, 0, 1),
            (0, np.nextafter(np.float32(g.y_min_m), down), 0, 1),
            (0, np.nextafter(np.float32(g.y_max_m), up), 0, 1),
            (0, 0, np.nextafter(np.float32(g.z_min_m), down), 1),
            (0, 0, np.nextafter(np.float32(g.z_max_m), up), 1),
        ]
    )
    assert not bev.rasterize(beyond).any()


def test_density_and_intensity_normalisation():
    # 7 points → ln 8 / ln 64 = 0.5; 63 points → exactly 1; 200 points → still 1.
    for n, density in ((7, 0.5), (63, 1.0), (200, 1.0)):
        out = bev.rasterize(np.tile(hand_points([(0.05, -0.05, 0.0, 0.5)]), (n, 1)))
        assert out[2, 200, 200] == pytest.approx(density, abs=1e-6)
    out = bev.rasterize(hand_points([(0.05, -0.05, 0.0, 102.0), (0.05, -0.05, 0.0, 153.0)]), intensity_max=255.0)
    assert out[0, 200, 200] == pytest.approx(0.5, abs=1e-6)


# -- errors -----------------------------------------------------------------------------------------


def test_bad_input_is_rejected_with_a_clear_message():
    with pytest.raises(ValueError, match=r"\(N, 4\)"):
        bev.rasterize(np.zeros((10, 3), np.float32))
    with pytest.raises(ConfigError, match="intensity_max"):
        bev.rasterize(np.zeros((1, 4), np.float32), intensity_max=0.0)
    with pytest.raises(ValueError, match="uint8"):
        bev.dequantize(np.zeros((3, 2, 2), np.float32))


# -- quantisation -----------------------------------------------------------------------------------


def test_quantize_round_trip():
    values = np.array([0.0, 0.5, 1.0 / 255, 0.999, 1.0, 1.7, -0.2, np.nan], np.float32).reshape(1, 1, -1)
    q = bev.quantize(values)
    assert q.dtype == np.uint8
    assert q.ravel().tolist() == [0, 128, 1, 255, 255, 255, 0, 0]
    back = bev.dequantize(q)
    assert back.dtype == np.float32
    assert back.ravel()[4] == 1.0 and back.ravel()[0] == 0.0
    raster = bev.rasterize(random_points(PAPER_GRID, 5_000, seed=6))
    assert np.abs(bev.dequantize(bev.quantize(raster)) - raster).max() <= 0.5 / 255 + 1e-7


# -- real data --------------------------------------------------------------------------------------


def test_real_kitti_scans(shared_data):
    folder = shared_data.joinpath(*KITTI_SCANS)
    if not folder.is_dir():
        pytest.skip(f"needs the 6 real KITTI scans in {folder}, which are absent")
    files = sorted(folder.glob("*.bin"))
    assert len(files) == 6
    for f in files:
        ego = velodyne_to_ego(np.fromfile(f, dtype=np.float32).reshape(-1, 4))
        assert len(ego) > 120_000
        out = bev.rasterize(ego)
        np.testing.assert_array_equal(out, bev.rasterize_reference(ego))
        intensity, height, density = out
        occupied = density > 0
        # A town street seen by an HDL-64E: ~15k of the 120k cells have returns...
        assert 10_000 < occupied.sum() < 25_000
        # ...most of them ground, at z ≈ 0, i.e. height ≈ 2.5 / 6 ≈ 0.42.
        assert abs(np.median(height[occupied]) - 2.5 / 6.0) < 0.05
        # KITTI reflectance is in [0, 1), and the near field is dense enough to saturate.
        assert 0.0 <= intensity.min() and intensity.max() <= 1.0
        assert density.max() == 1.0
        # The car itself shadows the cells around the ego position (row 200, col 200).
        assert not occupied[195:205, 195:205].any()
