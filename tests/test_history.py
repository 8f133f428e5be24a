"""Motion history (``model.history_frames``): the warp of previous BEVs against a plain per-cell computation and a
known shift, which keyframes give history, every zoo family with history planes, the flip, and the same input in
training, evaluation and prediction."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from conftest import make_lidar_drive

from topotraj.models.config import load_config
from topotraj.models.data import NO_AUGMENT, Augment, TrajectoryDataset, collate, to_model_input
from topotraj.models.predictor import LearnedPredictor
from topotraj.models.zoo import FitData, build_model, fit_buffers
from topotraj.models.zoo.backbone import input_channels
from topotraj.models.zoo.registry import MODELS
from topotraj.toolkit.bev.history import history_sources, relative_warp, warp_history
from topotraj.toolkit.eval.evaluate import load_batch
from topotraj.toolkit.geo import ego_to_world, world_to_ego
from topotraj.toolkit.grid import BevGrid
from topotraj.toolkit.ingest import ingest_recording, load_map
from topotraj.toolkit.labels.samples import LabelParams
from topotraj.toolkit.predict import keyframe_batches
from topotraj.toolkit.shards.store import ShardStore

GRID = BevGrid(x_min_m=-8.0, y_min_m=-4.0, x_max_m=8.0, y_max_m=12.0, cell_m=0.16)  # 100 × 100 cells
POSE_PREV = np.array([500_010.0, 4_200_020.0, 0.7])


def reference_warp(prev: np.ndarray, current: np.ndarray, previous: np.ndarray, grid: BevGrid) -> tuple[np.ndarray, np.ndarray]:
    """The plain version: every cell centre of the current raster → ego metres → UTM → the previous keyframe's
    ego metres → the cell holding it there (0 outside). Returns the (C, H, W) raster and (H, W) the distance of
    each source position to the nearest cell edge (in cells), to tell ties apart."""
    h, w = grid.shape
    rows, cols = np.mgrid[0:h, 0:w]
    centres = grid.to_metres(np.stack([cols + 0.5, rows + 0.5], -1))
    src = grid.to_pixel(world_to_ego(ego_to_world(centres, current), previous))  # continuous (col, row)
    col, row = np.floor(src[..., 0]).astype(int), np.floor(src[..., 1]).astype(int)
    inside = (col >= 0) & (col < w) & (row >= 0) & (row < h)
    out = np.zeros_like(prev)
    out[:, inside] = prev[:, row[inside], col[inside]]
    frac = src - np.floor(src)
    return out, np.minimum(frac, 1 - frac).min(-1)


def reference_bilinear(prev: np.ndarray, current: np.ndarray, previous: np.ndarray, grid: BevGrid) -> np.ndarray:
    """The plain bilinear version: (C, H, W) float, each value the four cell centres around the source position,
    weighted by nearness, cells outside the raster counting 0."""
    h, w = grid.shape
    rows, cols = np.mgrid[0:h, 0:w]
    centres = grid.to_metres(np.stack([cols + 0.5, rows + 0.5], -1))
    src = grid.to_pixel(world_to_ego(ego_to_world(centres, current), previous)) - 0.5  # in cell-centre units
    c0, r0 = np.floor(src[..., 0]).astype(int), np.floor(src[..., 1]).astype(int)
    fc, fr = src[..., 0] - c0, src[..., 1] - r0
    out = np.zeros(prev.shape, np.float64)
    for dr, dc, weight in ((0, 0, (1 - fr) * (1 - fc)), (0, 1, (1 - fr) * fc), (1, 0, fr * (1 - fc)), (1, 1, fr * fc)):
        r, c = r0 + dr, c0 + dc
        inside = (r >= 0) & (r < h) & (c >= 0) & (c < w)
        out[:, inside] += prev[:, r[inside], c[inside]] * weight[inside]
    return out


@pytest.mark.parametrize("step", [(1.3, 2.9, 0.21), (-0.7, 4.1, -0.6), (0.0, 0.0, np.pi / 2)])
def test_the_warp_matches_a_plain_per_cell_computation(step):
    rng = np.random.default_rng(1)
    prev = rng.integers(1, 256, (1, 3, *GRID.shape), dtype=np.uint8)
    current = np.array([*ego_to_world(np.array(step[:2]), POSE_PREV), POSE_PREV[2] + step[2]])
    got = warp_history(prev, relative_warp(current, POSE_PREV, GRID)[None], np.array([True]))
    want, edge = reference_warp(prev[0], current, POSE_PREV, GRID)
    clear = edge > 1e-3  # cv2 computes the source position in fixed point: at an exact cell edge it may round the other way
    assert clear.mean() > 0.99
    np.testing.assert_array_equal(got[:, clear], want[:, clear])
    assert (want == 0).any() and (got[:, clear] == 0).sum() == (want[:, clear] == 0).sum()  # outside → 0
    # bilinear: the four cells around each source position, weighted, outside cells 0 (cv2 weighs in 1/32 steps)
    lin = warp_history(prev, relative_warp(current, POSE_PREV, GRID)[None], np.array([True]), interpolation="bilinear")
    want = reference_bilinear(prev[0], current, POSE_PREV, GRID)
    diff = np.abs(lin.astype(int) - np.rint(want).astype(int))
    assert diff.max() <= 8 and diff.mean() < 1.0


def test_a_lit_cell_moves_where_the_pose_says():
    prev = np.zeros((1, 3, *GRID.shape), np.uint8)
    r, c = GRID.cell_index(np.array([[3.2 + 0.08, 6.4 + 0.08]]))  # a cell centre
    prev[0, :, r[0], c[0]] = (10, 20, 30)
    # 1.6 m (10 cells) forward: the cell is 1.6 m nearer, 10 rows lower in the raster
    ahead = np.array([*ego_to_world(np.array([0.0, 1.6]), POSE_PREV), POSE_PREV[2]])
    got = warp_history(prev, relative_warp(ahead, POSE_PREV, GRID)[None], np.array([True]))
    assert list(zip(*np.nonzero(got[0]))) == [(r[0] + 10, c[0])]
    assert tuple(got[:, r[0] + 10, c[0]]) == (10, 20, 30)
    # turned 90° left on the spot: what was 6.48 m ahead and 3.28 m right is now 6.48 m right and 3.28 m behind
    left = np.array([*POSE_PREV[:2], POSE_PREV[2] + np.pi / 2])
    got = warp_history(prev, relative_warp(left, POSE_PREV, GRID)[None], np.array([True]))
    r2, c2 = GRID.cell_index(np.array([[6.48, -3.28]]))
    assert list(zip(*np.nonzero(got[0]))) == [(r2[0], c2[0])]
    # an absent frame is zero planes
    assert not warp_history(prev, relative_warp(left, POSE_PREV, GRID)[None], np.array([False])).any()


def test_history_stops_at_the_drive_start_and_at_a_gap():
    y = np.array([0, 2, 4, 6, 8, 30, 32, 34], float)  # a 22 m jump between keyframes 4 and 5: a gap
    poses = np.stack([np.zeros_like(y), y, np.full_like(y, np.pi / 2)], -1)
    kf, warps = history_sources(poses, np.arange(8), 2, GRID, spacing_m=2.0)
    assert kf.tolist() == [[-1, -1], [0, -1], [1, 0], [2, 1], [3, 2], [-1, -1], [5, -1], [6, 5]]
    assert not warps[kf < 0].any()
    np.testing.assert_allclose(warps[2, 0], relative_warp(poses[2], poses[1], GRID))


FAMILIES = sorted({e.builder: name for name, e in reversed(MODELS.items())}.values())  # one model per builder


@pytest.mark.parametrize("name", FAMILIES)
def test_every_zoo_family_takes_history_planes(name):
    extra = ["model.num_samples=4", "model.sample_steps=1", "model.anchors=3", "model.denoiser_layers=1"]
    cfg = load_config("lite", [f"model.name={name}", "model.history_frames=2", "model.past_channel=true", *extra])
    assert input_channels(cfg) == 4 + 1 + 6
    fut = np.stack([np.zeros((40, 10)), np.broadcast_to(np.arange(10) * 2.0, (40, 10))], -1)
    fut[:, :, 0] += np.random.default_rng(0).normal(0, 0.5, (40, 1)) * np.arange(10) * 0.1
    buffers, _ = fit_buffers(cfg, LabelParams(), FitData(fut) if MODELS[name].needs_fit else None)
    torch.manual_seed(0)
    model, _ = build_model(cfg, GRID, LabelParams(), buffers)
    model.eval()
    with torch.no_grad():
        modes, probs = model.modes(model(torch.rand(1, 11, *GRID.shape)))
    assert modes.shape[-2:] == (10, 2) and torch.isfinite(modes).all() and probs.shape == modes.shape[:2]


@pytest.fixture(scope="module")
def drive(tmp_path_factory):
    root = tmp_path_factory.mktemp("history")
    rec, clicks = make_lidar_drive(root / "rec", length_m=200)
    topomap = load_map(clicks)
    return ingest_recording(rec, root / "s", topomap).store, topomap


def test_the_loader_gives_warped_history_and_zero_planes_before_the_start(drive):
    store, _ = drive
    ds = TrajectoryDataset([store], history_frames=3)
    raw = ds.handles[0].get()
    it = ds[0]
    k = int(raw.read("sample_keyframe")[0])
    assert it["history"].shape == (9, *ds.grid.shape) and it["history"].dtype == np.uint8
    poses, bev = raw.read("keyframes/pose"), raw.array("bev")
    for d in range(3):
        planes = it["history"][3 * d : 3 * d + 3]
        if k - 1 - d < 0:
            assert not planes.any()  # fewer predecessors than frames: zero planes
        else:
            want, edge = reference_warp(bev[k - 1 - d], poses[k], poses[k - 1 - d], ds.grid)
            clear = edge > 1e-3
            np.testing.assert_array_equal(planes[:, clear], want[:, clear])
            assert planes.any()
    x = to_model_input(collate([it]))
    assert x.shape == (1, 4 + 9, *ds.grid.shape) and float(x[:, 4:].max()) <= 1.0


def test_the_flip_mirrors_the_history_with_the_bev(drive):
    store, _ = drive
    plain = TrajectoryDataset([store], history_frames=2)[7]
    f = TrajectoryDataset([store], augment=Augment(flip_p=1.0, route_shift_m=0.0), history_frames=2)[7]
    assert f["flipped"] and plain["history"].any()
    np.testing.assert_array_equal(f["bev"], plain["bev"][:, :, ::-1])
    np.testing.assert_array_equal(f["history"], plain["history"][:, :, ::-1])


def test_eval_and_predict_build_the_training_input(drive):
    path, topomap = drive
    store = ShardStore(path)
    ds = TrajectoryDataset([path], NO_AUGMENT, past_channel=True, history_frames=2)
    rows = [0, 5, 11]
    train_x = to_model_input(collate(ds.__getitems__(rows)))
    predictor = LearnedPredictor(torch.nn.Identity(), ds.grid, ds.params, past_channel=True, history_frames=2)
    batch = load_batch(store, ds.params.num_future).take(np.array(rows))
    eval_x = to_model_input(collate(predictor._inputs(batch, slice(None))))
    torch.testing.assert_close(eval_x, train_x, rtol=0, atol=0)
    keyframes = store.read("sample_keyframe")[rows]
    chunk = next(b for b in keyframe_batches(store, topomap, chunk=10_000))
    pick = np.searchsorted(chunk.keyframe, keyframes)
    assert np.array_equal(chunk.keyframe[pick], keyframes)
    predict_x = to_model_input(collate(predictor._inputs(chunk.take(pick), slice(None))))
    torch.testing.assert_close(predict_x, train_x, rtol=0, atol=0)
