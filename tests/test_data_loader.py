"""The training loader: shapes, augmentations against independent computations, determinism, workers."""

import numpy as np
import pytest
import torch
from conftest import make_lidar_drive
from torch.utils.data import DataLoader

from topotraj.models.data import Augment, BlockShuffleSampler, TrajectoryDataset, collate, to_model_input
from topotraj.toolkit.errors import StoreError
from topotraj.toolkit.ingest import IngestOptions, ingest_recording, load_map
from topotraj.toolkit.labels.rasters import heatmaps, route_mask


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    root = tmp_path_factory.mktemp("loader")
    drive, clicks = make_lidar_drive(root / "rec", length_m=350)
    return ingest_recording(drive, root / "s", load_map(clicks)).store


def test_items_have_the_documented_shapes(store):
    ds = TrajectoryDataset([store])
    it = ds[3]
    assert it["bev"].shape == (3, 300, 400) and it["bev"].dtype == np.uint8
    assert it["route_mask"].shape == (300, 400) and it["traj_mask"].shape == (75, 100)
    assert it["heatmap"].shape == (10, 75, 100) and it["heatmap"].dtype == np.float32
    np.testing.assert_allclose(ds.grid.denormalise(it["target_uv"]), it["future"], atol=1e-4)
    batch = collate([ds[i] for i in range(4)])
    x = to_model_input(batch)
    assert x.shape == (4, 4, 300, 400) and x.dtype == torch.float32
    assert float(x[:, :3].max()) <= 1.0 and set(torch.unique(x[:, 3]).tolist()) <= {0.0, 1.0}


def test_flip_mirrors_everything(store):
    plain = TrajectoryDataset([store])[5]
    ds = TrajectoryDataset([store], augment=Augment(flip_p=1.0, route_shift_m=0.0))
    f = ds[5]
    assert f["flipped"]
    np.testing.assert_array_equal(f["bev"], plain["bev"][:, :, ::-1])
    np.testing.assert_allclose(f["future"][:, 0], -plain["future"][:, 0])
    np.testing.assert_allclose(f["future"][:, 1], plain["future"][:, 1])
    # masks and heatmaps are redrawn from the mirrored geometry (not pixel-flipped: truncation is asymmetric)
    np.testing.assert_array_equal(f["heatmap"], heatmaps(f["future"], ds.grid))
    assert abs(int(f["route_mask"].sum()) - int(plain["route_mask"].sum())) < 0.05 * plain["route_mask"].sum()


def test_route_shift_redraws_the_route_only(store):
    ds = TrajectoryDataset([store], augment=Augment(flip_p=0.0, route_shift_m=1.5625), seed=7)
    it = ds[10]
    off = float(it["route_offset"])
    assert 0 < abs(off) <= 1.5625
    raw = ds.handles[0].get()
    expect = route_mask(raw.read("route_past")[10] + [off, 0], raw.read("route")[10] + [off, 0], ds.grid)
    np.testing.assert_array_equal(it["route_mask"], expect)
    np.testing.assert_array_equal(it["traj_mask"], raw.read("traj_mask")[10])  # targets untouched


def test_same_seed_same_epoch_same_items(store):
    a = TrajectoryDataset([store], augment=Augment(), seed=3)
    b = TrajectoryDataset([store], augment=Augment(), seed=3)
    for i in (0, 7, 40):
        assert a[i]["route_offset"] == b[i]["route_offset"] and a[i]["flipped"] == b[i]["flipped"]
    a.set_epoch(1)
    assert any(a[i]["route_offset"] != b[i]["route_offset"] for i in range(10))


def test_block_sampler_visits_every_sample_once(store):
    ds = TrajectoryDataset([store, store.parent])  # the folder expands to the same store: two copies
    s = BlockShuffleSampler(ds, seed=1)
    order = list(s)
    assert sorted(order) == list(range(len(ds)))
    s.set_epoch(1)
    assert list(s) != order


def test_workers_after_fork_give_the_same_batches(store):
    ds = TrajectoryDataset([store], augment=Augment(), seed=0)
    kw = dict(batch_size=8, sampler=BlockShuffleSampler(ds, seed=0), collate_fn=collate)
    one = [b["index"] for b in DataLoader(ds, num_workers=0, **kw)]
    two = [b["index"] for b in DataLoader(ds, num_workers=2, **kw)]
    assert all(torch.equal(x, y) for x, y in zip(one, two))
    b0 = next(iter(DataLoader(ds, num_workers=2, **kw)))
    assert b0["bev"].shape == (8, 3, 300, 400)


def test_stores_without_bev_are_refused_with_the_reason(tmp_path):
    from topotraj.toolkit.synth.plain_drive import write_plain_drive

    drive, clicks = write_plain_drive(tmp_path / "rec", seed=2, length_m=300)
    res = ingest_recording(drive, tmp_path / "s", load_map(clicks), IngestOptions())
    with pytest.raises(StoreError, match="lacks a LiDAR BEV"):
        TrajectoryDataset([res.store])
