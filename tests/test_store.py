"""Shard stores: atomic writing, resuming, refusing what they cannot read, relabelling."""

import json

import numpy as np
import pytest
import zarr

from topotraj.schemas import errors as schema_errors
from topotraj.toolkit.errors import MapError, StoreError
from topotraj.toolkit.ingest import IngestOptions, ingest_recording, load_map
from topotraj.toolkit.relabel import relabel_store
from topotraj.toolkit.shards.store import ShardStore, find_stores, is_complete, partial_path
from topotraj.toolkit.synth.plain_drive import write_plain_drive


@pytest.fixture(scope="module")
def drive(tmp_path_factory):
    root = tmp_path_factory.mktemp("plain")
    return write_plain_drive(root, seed=3, length_m=500)


def test_ingest_writes_a_valid_complete_store(drive, tmp_path):
    d, clicks = drive
    res = ingest_recording(d, tmp_path, load_map(clicks))
    store = ShardStore(res.store)
    assert is_complete(res.store) and not partial_path(res.store).exists()
    assert schema_errors("shard", store.attrs) == []
    n = len(store)
    assert n == res.samples > 100
    assert store.read("route_mask").shape == (n, 300, 400)
    assert store.read("traj_mask").shape == (n, 75, 100)
    assert store.read("heatmap").shape == (n, 10, 75, 100) and store.array("heatmap").dtype == np.float16
    assert store.array("route_mask").shards == (64, 300, 400) and store.array("route_mask").chunks == (1, 300, 400)
    k = store.read("sample_keyframe")
    np.testing.assert_array_equal(store.read("keyframes/t_ns")[k], store.read("t_ns"))
    # the map's provenance and the source's hashes are recorded
    assert store.attrs["map"]["sha256"] and store.attrs["source"]["files"][0]["sha256"]
    # the stored labels equal the rasters drawn again from the stored geometry
    from topotraj.toolkit.labels.rasters import route_mask

    i = n // 2
    np.testing.assert_array_equal(
        store.read("route_mask")[i], route_mask(store.read("route_past")[i], store.read("route")[i], store_grid(store))
    )


def store_grid(store):
    from topotraj.toolkit.grid import BevGrid

    return BevGrid.from_dict(store.attrs["grid"])


def test_rerun_skips_and_overwrite_rebuilds(drive, tmp_path):
    d, clicks = drive
    m = load_map(clicks)
    first = ingest_recording(d, tmp_path, m)
    again = ingest_recording(d, tmp_path, m)
    assert again.skipped and again.samples == first.samples
    redo = ingest_recording(d, tmp_path, m, IngestOptions(overwrite=True))
    assert not redo.skipped


def test_interrupted_store_never_looks_complete(drive, tmp_path):
    d, clicks = drive
    res = ingest_recording(d, tmp_path, load_map(clicks))
    # simulate a kill halfway through a rebuild: a partial store next to nothing
    res.store.rename(partial_path(res.store))
    g = zarr.open_group(str(partial_path(res.store)), mode="r+")
    g.attrs["complete"] = False
    assert find_stores(tmp_path) == []
    with pytest.raises(StoreError, match="incomplete"):
        ShardStore(partial_path(res.store))
    # the rerun replaces the stale partial store
    res2 = ingest_recording(d, tmp_path, load_map(clicks))
    assert not res2.skipped and is_complete(res2.store) and not partial_path(res2.store).exists()


def test_unknown_schema_version_says_what_to_run(drive, tmp_path):
    d, clicks = drive
    res = ingest_recording(d, tmp_path, load_map(clicks))
    meta = json.loads((res.store / "zarr.json").read_text())
    meta["attributes"]["schema"]["version"] = 99
    (res.store / "zarr.json").write_text(json.dumps(meta))
    with pytest.raises(StoreError, match="version 99.*rerun topotraj ingest --overwrite"):
        ShardStore(res.store)


def test_relabel_with_another_map_keeps_the_track(drive, tmp_path):
    d, clicks = drive
    res = ingest_recording(d, tmp_path, load_map(clicks))
    before = ShardStore(res.store)
    route_before = before.read("route")
    track_before = before.read("track/pose")
    # another map: the same clicks shifted 3 m east
    lines = [l.split(",") for l in clicks.read_text().splitlines()]
    shifted = tmp_path / "east.csv"
    shifted.write_text("".join(f"0.0,{l[1]},{float(l[2]) + 3 / 73_000:.10f},0.0,0.0\n" for l in lines))
    n = relabel_store(res.store, load_map(shifted))
    after = ShardStore(res.store)
    assert n == len(after) == len(before)
    np.testing.assert_array_equal(after.read("track/pose"), track_before)
    assert after.attrs["map"]["path"].endswith("east.csv")
    assert np.nanmean(np.abs(after.read("route") - route_before)) > 1.0
    # relabelling with include_current=False shifts the ground truth by one keyframe
    relabel_store(res.store, load_map(clicks), include_current=False)
    assert not ShardStore(res.store).attrs["label_params"]["include_current"]


def test_a_map_of_another_place_is_refused(drive, tmp_path):
    d, _ = drive
    far = tmp_path / "far.csv"
    far.write_text("0.0,48.10,11.50,0.0,0.0\n0.0,48.11,11.51,0.0,0.0\n")  # Munich
    with pytest.raises(MapError, match="from the drive"):
        ingest_recording(d, tmp_path, load_map(far))


def test_formats_doc_lists_every_array():
    from pathlib import Path

    from topotraj.toolkit.grid import PAPER_GRID
    from topotraj.toolkit.shards.layout import array_specs

    doc = (Path(__file__).resolve().parents[1] / "docs" / "formats.md").read_text()
    for spec in array_specs(PAPER_GRID, 10, 10, 50, 0.25):
        assert f"`{spec.name}`" in doc, spec.name


def test_crs_override_reprojects_track_and_map(drive, tmp_path):
    from topotraj.toolkit.ingest import IngestOptions

    d, clicks = drive
    utm32 = ShardStore(ingest_recording(d, tmp_path / "a", load_map(clicks)).store)
    utm33 = ShardStore(
        ingest_recording(d, tmp_path / "b", load_map(clicks), IngestOptions(source_options={"crs": "EPSG:32633"})).store
    )
    assert utm32.attrs["crs"] == "EPSG:32632" and utm33.attrs["crs"] == "EPSG:32633"
    # zone 33 is far from this drive (8.4°E): its scale (≈ 1.004) moves a few near-tie keyframes
    assert abs(len(utm32) - len(utm33)) <= 2
    # but ego-frame labels do not depend on the projection: grid convergence (≈ 5° here) is applied
    np.testing.assert_allclose(utm33.read("future")[:5], utm32.read("future")[:5], atol=0.1)


def test_scans_without_any_pose_say_so(tmp_path):
    from conftest import make_lidar_drive

    drive, clicks = make_lidar_drive(tmp_path / "rec", length_m=200)
    # renumber the scans so none shares a frame number with an OXTS packet
    velo = drive / "velodyne_points" / "data"
    for p in sorted(velo.glob("*.bin"), reverse=True):
        p.rename(velo / f"{int(p.stem) + 100000:010d}.bin")
    with pytest.raises(StoreError, match="only 0 scans with a pose"):
        ingest_recording(drive, tmp_path / "s", load_map(clicks))
    assert not list((tmp_path / "s").glob("*.zarr*")) if (tmp_path / "s").exists() else True
