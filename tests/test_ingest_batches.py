"""Ingest of long drives: label rasters are written a shard at a time."""

from __future__ import annotations

import shutil
import tracemalloc
from pathlib import Path

import numpy as np
import pytest

from topotraj.toolkit.grid import BevGrid
from topotraj.toolkit.ingest import ingest_recording, load_map
from topotraj.toolkit.labels.labelling import map_in_crs
from topotraj.toolkit.labels.rasters import heatmaps, route_mask, trajectory_mask
from topotraj.toolkit.labels.samples import LabelParams, build_labels
from topotraj.toolkit.relabel import relabel_store, stored_track
from topotraj.toolkit.shards.layout import SAMPLES_PER_SHARD, specs_by_name
from topotraj.toolkit.shards.store import ShardStore, begin_store, partial_path, write_arrays
from topotraj.toolkit.synth.plain_drive import write_plain_drive

RASTER_BYTES_PER_SAMPLE = 300 * 400 + 75 * 100 + 10 * 75 * 100 * 2
"""route_mask + traj_mask + heatmap of one sample on the paper grid: 0.28 MB."""


def reference_rasters(labels, grid, params) -> dict[str, np.ndarray]:
    """The label rasters as ingest drew them before they were streamed: every sample into whole arrays."""
    n, (th, tw) = len(labels), grid.scaled_shape(params.target_scale)
    out = {
        "route_mask": np.zeros((n, *grid.shape), np.uint8),
        "traj_mask": np.zeros((n, th, tw), np.uint8),
        "heatmap": np.zeros((n, params.num_future, th, tw), np.float16),
    }
    for i in range(n):
        out["route_mask"][i] = route_mask(labels.route_past[i], labels.route[i], grid, params.road_width_m)
        out["traj_mask"][i] = trajectory_mask(labels.past[i], labels.future[i], grid, params.road_width_m, params.target_scale)
        out["heatmap"][i] = heatmaps(labels.future[i], grid, params.target_scale)
    return out


def _chunk_files(store: Path, name: str) -> dict[str, bytes]:
    return {str(p.relative_to(store)): p.read_bytes() for p in sorted((store / name).rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def labelled(tmp_path_factory):
    """A plain drive of ~270 samples (5 shards, the last one short), ingested with its map."""
    root = tmp_path_factory.mktemp("labelled")
    drive, clicks = write_plain_drive(root / "rec", seed=6, length_m=600)
    topomap = load_map(clicks)
    return ingest_recording(drive, root / "s", topomap), topomap


@pytest.mark.parametrize("relabel", [False, True], ids=["ingest", "label"])
def test_streamed_rasters_are_the_bytes_of_whole_array_writes(labelled, tmp_path, relabel):
    res, topomap = labelled
    path = res.store
    if relabel:
        path = tmp_path / res.store.name
        shutil.copytree(res.store, path)
        relabel_store(path, topomap, include_current=False)
    store = ShardStore(path)
    grid, params = BevGrid.from_dict(store.attrs["grid"]), LabelParams.from_dict(store.attrs["label_params"])
    track = stored_track(store)
    labels = build_labels(track, map_in_crs(topomap, track.crs), params)
    assert len(labels) == len(store) > 4 * SAMPLES_PER_SHARD and len(labels) % SAMPLES_PER_SHARD
    ref = reference_rasters(labels, grid, params)
    written = begin_store(tmp_path / "ref.zarr")
    write_arrays(written, specs_by_name(grid, params), ref)
    for name, expect in ref.items():
        np.testing.assert_array_equal(store.read(name), expect)
        assert _chunk_files(path, name) == _chunk_files(partial_path(tmp_path / "ref.zarr"), name), name


def test_peak_memory_of_labelling_does_not_grow_with_the_drive(labelled, tmp_path):
    res, topomap = labelled
    shard_bytes = SAMPLES_PER_SHARD * RASTER_BYTES_PER_SAMPLE
    assert res.samples * RASTER_BYTES_PER_SAMPLE > 2 * shard_bytes * 1.5  # a drive's rasters would not fit the bound
    tracemalloc.start()
    try:
        again = ingest_recording(res.source, tmp_path, topomap)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert again.samples == res.samples and peak < 2 * shard_bytes, f"{peak / 1e6:.0f} MB"
