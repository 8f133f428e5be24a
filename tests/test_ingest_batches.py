"""Batches of recordings: one bad recording fails alone, failed ingests leave only resumable partials, and label
rasters are written a shard at a time."""

from __future__ import annotations

import shutil
import tracemalloc
from pathlib import Path

import numpy as np
import pytest
import zarr
from conftest import make_lidar_drive
from typer.testing import CliRunner

from topotraj.cli.app import app
from topotraj.toolkit.errors import InputFormatError
from topotraj.toolkit.grid import BevGrid
from topotraj.toolkit.ingest import IngestFailure, IngestOptions, IngestResult, ingest_many, ingest_recording, load_map
from topotraj.toolkit.labels.labelling import map_in_crs
from topotraj.toolkit.labels.rasters import heatmaps, route_mask, trajectory_mask
from topotraj.toolkit.labels.samples import LabelParams, build_labels
from topotraj.toolkit.relabel import relabel_store, stored_track
from topotraj.toolkit.shards.layout import SAMPLES_PER_SHARD, specs_by_name
from topotraj.toolkit.shards.store import ShardStore, begin_store, is_complete, partial_path, write_arrays
from topotraj.toolkit.shards.verify import verify_store
from topotraj.toolkit.synth.plain_drive import write_plain_drive

RASTER_BYTES_PER_SAMPLE = 300 * 400 + 75 * 100 + 10 * 75 * 100 * 2
"""route_mask + traj_mask + heatmap of one sample on the paper grid: 0.28 MB."""


@pytest.fixture(scope="module")
def drives(tmp_path_factory):
    """Two plain drives (poses only), a file of random bytes named .mcap and an empty folder."""
    root = tmp_path_factory.mktemp("batch")
    g1, _ = write_plain_drive(root / "g1", seed=1, length_m=200, drive=1)
    g2, _ = write_plain_drive(root / "g2", seed=2, length_m=200, drive=2)
    bad = root / "random-bytes.mcap"
    bad.write_bytes(np.random.default_rng(0).bytes(5000))
    (root / "empty-folder").mkdir()
    return g1, bad, root / "empty-folder", g2


def test_unopenable_recordings_fail_alone_and_are_listed_one_line_each(drives, tmp_path):
    g1, bad, empty, g2 = drives
    res = CliRunner().invoke(app, ["ingest", str(g1), str(bad), str(empty), str(g2), "-o", str(tmp_path)])
    assert res.exit_code == 1
    assert is_complete(tmp_path / f"{g1.name}.zarr") and is_complete(tmp_path / f"{g2.name}.zarr")
    failed = [line for line in res.stderr.splitlines() if line.startswith("failed:")]
    assert len(failed) == 2, res.stderr
    assert "random-bytes.mcap" in failed[0] and "neither an MCAP file nor a ROS1 bag" in failed[0]
    assert "empty-folder" in failed[1] and "not a recording" in failed[1]
    assert res.stderr.strip().splitlines()[-1] == "error: 2 of 4 recording(s) failed (listed above); 2 ingested into " + str(
        tmp_path
    )
    assert "Traceback" not in res.output


@pytest.mark.parametrize("workers", [1, 2])
def test_a_batch_goes_on_past_bad_recordings_and_name_clashes(drives, tmp_path, workers):
    g1, bad, empty, g2 = drives
    out = ingest_many([g1, bad, g1, empty, g2], tmp_path, [None] * 5, IngestOptions(), workers=workers)
    assert [type(r) for r in out] == [IngestResult, IngestFailure, IngestFailure, IngestFailure, IngestResult]
    assert [r.source for r in out] == [str(p) for p in (g1, bad, g1, empty, g2)]
    assert "would both be stored as" in out[2].message and "different -o" in out[2].message
    assert all(verify_store(r.store) == [] for r in out if isinstance(r, IngestResult))


def _truncate(bin_path: Path) -> bytes:
    data = bin_path.read_bytes()
    bin_path.write_bytes(data[:-5])
    return data


def test_failure_before_any_bev_shard_leaves_no_partial(tmp_path):
    drive, clicks = make_lidar_drive(tmp_path / "rec", length_m=200)
    first = sorted((drive / "velodyne_points" / "data").glob("*.bin"))[0]
    data = _truncate(first)
    with pytest.raises(InputFormatError, match="not a multiple of 16"):
        ingest_recording(drive, tmp_path / "s", load_map(clicks))
    assert list((tmp_path / "s").iterdir()) == []  # no partial store, no lock file
    first.write_bytes(data)
    assert verify_store(ingest_recording(drive, tmp_path / "s", load_map(clicks)).store) == []


def test_failure_after_a_bev_shard_keeps_the_partial_and_says_so(tmp_path):
    drive, clicks = make_lidar_drive(tmp_path / "rec", length_m=300)
    topomap = load_map(clicks)
    fresh = ingest_recording(drive, tmp_path / "fresh", topomap)
    scan = int(ShardStore(fresh.store).read("keyframes/scan_index")[100])  # in the second 64-keyframe shard
    path = drive / "velodyne_points" / "data" / f"{scan:010d}.bin"
    data = _truncate(path)
    with pytest.raises(
        InputFormatError, match=r"not a multiple of 16.*the 64 keyframes of BEV rasterised so far are kept in .*\.zarr\.partial"
    ):
        ingest_recording(drive, tmp_path / "s", topomap)
    part = partial_path(tmp_path / "s" / fresh.store.name)
    assert zarr.open_group(str(part), mode="r").attrs["resume"]["bev_done"] == 64
    path.write_bytes(data)
    res = ingest_recording(drive, tmp_path / "s", topomap)
    assert res.stats["resumed_at_keyframe"] == 64 and not part.exists()
    np.testing.assert_array_equal(ShardStore(res.store).read("bev"), ShardStore(fresh.store).read("bev"))


def test_interrupt_while_labelling_leaves_no_partial(tmp_path):
    drive, clicks = write_plain_drive(tmp_path / "rec", seed=4, length_m=400)

    def interrupt(stage, done, total):
        if stage == "labels" and done >= 64:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        ingest_recording(drive, tmp_path / "s", load_map(clicks), progress=interrupt)
    assert list((tmp_path / "s").iterdir()) == []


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


def test_interrupted_relabel_keeps_the_store_and_leaves_no_partial(labelled, tmp_path):
    res, topomap = labelled
    path = tmp_path / res.store.name
    shutil.copytree(res.store, path)

    def interrupt(stage, done, total):
        if stage == "labels" and done >= SAMPLES_PER_SHARD:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        relabel_store(path, topomap, include_current=False, progress=interrupt)
    assert not partial_path(path).exists() and verify_store(path) == []
    assert ShardStore(path).attrs["label_params"]["include_current"]  # the old labels, untouched
