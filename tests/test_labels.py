"""Keyframes, route tracking, ground truth and the label rasters, against hand computations."""

import numpy as np
import pytest

from topotraj.toolkit.geo import densify
from topotraj.toolkit.grid import PAPER_GRID
from topotraj.toolkit.labels.keyframes import select_keyframes
from topotraj.toolkit.labels.rasters import (
    draw_polyline_mask,
    gaussian_patch,
    heatmap_sigma,
    heatmaps,
    route_mask,
    thickness_px,
    trajectory_mask,
)
from topotraj.toolkit.labels.route import (
    RouteParams,
    local_route,
    shift_route_perpendicular,
    shift_route_x,
    track_along_route,
)
from topotraj.toolkit.labels.samples import LabelParams, build_labels
from topotraj.toolkit.track import PoseTrack


def _straight_track(n=200, step=0.5, yaw=np.pi / 2):
    xy = np.column_stack([np.zeros(n), np.arange(n) * step])
    return PoseTrack(t_ns=np.arange(n) * 100_000_000, xy=xy, yaw_rad=np.full(n, yaw), crs="EPSG:32632")


def test_keyframes_every_two_metres_and_none_while_stopped():
    s = np.concatenate([np.arange(0, 10, 0.7), np.full(20, 9.8), np.arange(9.8, 20, 0.7)])
    xy = np.column_stack([s, np.zeros_like(s)])
    kf = select_keyframes(xy, 2.0)
    # brute force: the same rule written plainly
    kept, last = [0], xy[0]
    for i in range(1, len(xy)):
        if np.hypot(*(xy[i] - last)) >= 2.0:
            kept.append(i)
            last = xy[i]
    assert kf.tolist() == kept
    assert not set(kf.tolist()) & set(range(15, 34))  # the stop (rows 14..34 sit at 9.8 m) adds none past its first


def test_route_tracking_keeps_to_the_current_pass_of_a_loop():
    # a figure that drives the same street twice: north, loop around, north again on the same line
    up = np.column_stack([np.zeros(50), np.arange(50) * 2.0])
    loop_t = np.linspace(0, 2 * np.pi, 80)[1:-1]
    loop = np.column_stack([20 - 20 * np.cos(loop_t), 98 + 20 * np.sin(loop_t)])
    back = np.column_stack([np.full(50, 0.5), 98 - np.arange(50) * 2.0])
    route = densify(np.vstack([up, loop, back]), 2.0)
    # drive along the route itself, 1 m to the side
    positions = route + np.array([0.8, 0.0])
    rt = track_along_route(positions, route, RouteParams())
    assert np.all(np.diff(rt.index) >= 0)  # monotonic
    assert np.all(rt.distance_m < 2.5)
    # the plain nearest vertex would jump between the two passes of x ≈ 0
    nearest = np.argmin(np.hypot(positions[:, None, 0] - route[None, :, 0], positions[:, None, 1] - route[None, :, 1]), axis=1)
    assert np.any(np.abs(nearest - np.arange(len(route))) > 30)
    assert np.all(np.abs(rt.index - np.arange(len(route))) <= 2)


def test_route_tracking_recovers_when_the_map_starts_elsewhere():
    route = densify(np.array([[0.0, -300.0], [0.0, 300.0]]), 2.0)
    positions = np.column_stack([np.full(10, 1.0), np.arange(10) * 2.0])
    rt = track_along_route(positions, route)
    np.testing.assert_allclose(route[rt.index, 1], positions[:, 1], atol=1.01)


def test_local_route_in_ego_frame():
    route = np.column_stack([np.zeros(200), np.arange(200) * 2.0 - 100])
    ahead, behind = local_route(route, 60, np.array([1.0, 20.0, np.pi / 2]), points=5)
    np.testing.assert_allclose(ahead, [[-1, 0], [-1, 2], [-1, 4], [-1, 6], [-1, 8]], atol=1e-9)
    np.testing.assert_allclose(behind[:2], [[-1, -2], [-1, -4]], atol=1e-9)


def test_labels_of_a_straight_drive():
    track = _straight_track()
    route = np.column_stack([np.full(100, 1.0), np.arange(100) * 1.5 - 10])
    lab = build_labels(track, route, LabelParams())
    # keyframes every 2 m (0.5 m steps); 2 past needed, 10 future including the current
    assert len(lab) == len(select_keyframes(track.xy)) - 2 - 9
    np.testing.assert_allclose(lab.future[0, :, 0], 0, atol=1e-6)
    np.testing.assert_allclose(lab.future[0, :, 1], np.arange(10) * 2.0, atol=1e-5)
    np.testing.assert_allclose(lab.past[0, :2], [[0, -2], [0, -4]], atol=1e-5)
    assert np.isnan(lab.past[0, 2:]).all()  # NaN-padded
    np.testing.assert_allclose(lab.route[0, :3, 0], 1.0, atol=1e-6)  # map 1 m to the right
    lab2 = build_labels(track, route, LabelParams(include_current=False))
    np.testing.assert_allclose(lab2.future[0, 0], [0, 2.0], atol=1e-5)


def test_route_mask_is_an_8_connected_12px_band():
    assert thickness_px(2.0, PAPER_GRID) == 12 and thickness_px(2.0, PAPER_GRID, 0.25) == 3
    ahead = np.column_stack([np.zeros(11), np.arange(11) * 2.0])
    m = route_mask(np.zeros((0, 2)), ahead, PAPER_GRID)
    assert m.dtype == np.uint8 and set(np.unique(m)) == {0, 1}
    # the line x = 0 m is column 200; at thickness 12 OpenCV fills columns 194..206 around it
    row = m[150]
    cols = np.flatnonzero(row)
    assert cols.min() >= 193 and cols.max() <= 207 and 200 in cols
    assert 11 <= len(cols) <= 14
    # nothing behind the ego origin (row 200) beyond the round cap
    assert m[200 + 8 :].sum() == 0
    # from 0 to 20 m ahead: rows 200 → 75
    assert m[75 - 7].sum() == 0 and m[80].sum() > 0


def test_masks_follow_reference_truncation():
    # a point at x = -0.1 m: (x + 32)/0.16 = 199.375 → 199; at 1/4 scale trunc(199 · 0.25) = 49
    m = draw_polyline_mask(np.array([[-0.1, 10.0], [-0.1, 10.0]]), PAPER_GRID, 0.25, 1)
    r, c = np.argwhere(m)[0]
    assert c == 49 and r == int(int((32 - 10.0) / 0.16) * 0.25)
    t = trajectory_mask(np.zeros((0, 2)), np.array([[0.0, 0.0], [0.0, 20.0]]), PAPER_GRID)
    assert t.shape == (75, 100) and t[:, 50].sum() > 0


def test_heatmaps_match_the_reference_gaussian():
    sigma = heatmap_sigma(PAPER_GRID)
    assert sigma == 75 / 64
    g = gaussian_patch(sigma)
    assert g.shape == (11, 11)
    hm = heatmaps(np.array([[0.0, 0.0], [3.3, 12.7], [-31.9, 31.9], [200.0, 0.0], [np.nan, 0.0]]), PAPER_GRID)
    assert hm.shape == (5, 75, 100) and hm.dtype == np.float32
    # peak ≈ 0.843 at the waypoint's truncated cell
    assert hm[0].max() == pytest.approx(0.8429, abs=1e-4)
    assert np.unravel_index(hm[0].argmax(), hm[0].shape) == (50, 50)
    u, v = (3.3 + 32) / 64, (32 - 12.7) / 48
    assert np.unravel_index(hm[1].argmax(), hm[1].shape) == (int(v * 75), int(u * 100))
    # a direct evaluation of the same Gaussian at one cell
    x, y = int(u * 100), int(v * 75)
    x0, y0 = int(x - 3 * sigma - 1), int(y - 3 * sigma - 1)
    c = 3 * sigma + 1
    expect = np.exp(-(((x + 2 - x0) - c) ** 2 + ((y - 1 - y0) - c) ** 2) / (2 * sigma**2))
    assert hm[1, y - 1, x + 2] == pytest.approx(expect, rel=1e-6)
    assert hm[2].max() > 0.5  # clipped at the corner, still drawn
    assert hm[3].max() == 0 and hm[4].max() == 0  # wholly off-grid / NaN: empty


def test_route_shifts():
    route = np.column_stack([np.zeros(5), np.arange(5.0)])
    np.testing.assert_allclose(shift_route_x(route, 1.5)[:, 0], 1.5)
    batch = np.stack([route, route])
    out = shift_route_x(batch, np.array([1.0, -2.0]))
    np.testing.assert_allclose(out[:, :, 0], [[1.0] * 5, [-2.0] * 5])
    # a route heading east (+x): its right is −y
    east = np.column_stack([np.arange(5.0), np.zeros(5)])
    np.testing.assert_allclose(shift_route_perpendicular(east, 2.0)[:, 1], -2.0)
