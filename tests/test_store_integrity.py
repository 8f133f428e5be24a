"""Stores detect corruption: checksums, ``inspect --verify``, one-line read errors, interrupted swaps, locks."""

import json
import shutil

import pytest
import zarr
from conftest import run_cli

from topotraj.toolkit.errors import StoreError
from topotraj.toolkit.ingest import IngestOptions, ingest_recording, load_map
from topotraj.toolkit.shards import store as store_mod
from topotraj.toolkit.shards.store import (
    ShardStore,
    clone_store_for_rewrite,
    find_stores,
    partial_path,
    store_lock,
)
from topotraj.toolkit.shards.verify import has_checksums, verify_store
from topotraj.toolkit.synth.plain_drive import write_plain_drive


@pytest.fixture(scope="module")
def drive(tmp_path_factory):
    return write_plain_drive(tmp_path_factory.mktemp("plain"), seed=3, length_m=300)


@pytest.fixture(scope="module")
def pristine(drive, tmp_path_factory):
    d, clicks = drive
    return ingest_recording(d, tmp_path_factory.mktemp("pristine"), load_map(clicks)).store


@pytest.fixture
def store(pristine, tmp_path):
    """A fresh copy of one ingested store for each test to damage (a copy is quicker than an ingest)."""
    out = tmp_path / "out" / pristine.name
    shutil.copytree(pristine, out)
    return out


def inspect(*args):
    """``topotraj inspect ARGS`` in this process: its exit code and output."""
    run = run_cli("inspect", *args)
    return run.returncode, run.stdout + run.stderr


def edit_meta(path, fn):
    meta = json.loads((path / "zarr.json").read_text())
    fn(meta)
    (path / "zarr.json").write_text(json.dumps(meta))


def test_every_array_has_checksums_and_an_intact_store_verifies(store):
    s = ShardStore(store)
    assert s.checked and all(has_checksums(s.group[n]) for n in s.names())
    assert verify_store(store) == []
    rc, out = inspect("--verify", store)
    assert rc == 0 and "intact" in out


def test_deleted_chunk_is_named_not_read_as_nan(store):
    (store / "future" / "c" / "0" / "0" / "0").unlink()
    problems = verify_store(store)
    assert len(problems) == 1 and problems[0].startswith("array future:") and "missing" in problems[0]
    with pytest.raises(StoreError, match=r"array future cannot be read \(chunk file .* is missing\).*inspect --verify"):
        ShardStore(store).read("future")
    rc, out = inspect("--verify", store)
    assert rc == 1 and "array future" in out and "Traceback" not in out


def test_flipped_bytes_fail_the_checksum(store):
    shard = store / "route_mask" / "c" / "1" / "0" / "0"
    data = bytearray(shard.read_bytes())
    data[100:110] = bytes(b ^ 0xFF for b in data[100:110])
    shard.write_bytes(bytes(data))
    problems = verify_store(store)
    assert problems and all(p.startswith("array route_mask: rows 64–127 cannot be read") for p in problems)
    s = ShardStore(store)
    s.array("route_mask")[:10]  # other shards still read
    with pytest.raises(StoreError, match="array route_mask cannot be read"):
        s.array("route_mask")[64:70]


@pytest.mark.parametrize(
    "edit, match",
    [
        (lambda m: m.update(data_type="float64"), "array future: dtype float64, expected float32"),
        (lambda m: m["shape"].__setitem__(1, 7), r"array future: row shape \(7, 2\), expected \(10, 2\)"),
    ],
)
def test_changed_dtype_or_shape_is_refused(store, edit, match):
    edit_meta(store / "future", edit)
    with pytest.raises(StoreError, match=match):
        ShardStore(store)
    assert any(p.startswith("array future:") for p in verify_store(store))
    rc, out = inspect(store)
    assert rc == 1 and "Traceback" not in out


def test_edited_attributes_are_found(store):
    edit_meta(store, lambda m: m["attributes"]["stats"].update(samples=10**9))
    assert any("stats.samples" in p for p in verify_store(store))
    edit_meta(store, lambda m: m["attributes"]["stats"].pop("samples"))
    zarr.open_array(str(store / "sample_keyframe"), mode="r+")[3] = 10**6
    assert any(p.startswith("array sample_keyframe: 1 row(s) outside") for p in verify_store(store))
    edit_meta(store, lambda m: m["attributes"].update(grid={"cell_m": "x"}))
    with pytest.raises(StoreError, match="grid does not parse"):
        ShardStore(store)


@pytest.mark.parametrize(
    "break_it",
    [
        lambda p: (p / "zarr.json").write_text("{not json"),
        lambda p: (p / "heatmap" / "zarr.json").write_text("{not json"),
        lambda p: __import__("shutil").rmtree(p / "route"),
    ],
)
def test_unreadable_metadata_is_one_line(store, break_it):
    break_it(store)
    with pytest.raises(StoreError, match="inspect --verify|not a topotraj"):
        ShardStore(store)
    assert verify_store(store)


def test_stores_without_checksums_still_open(drive, tmp_path, monkeypatch):
    d, clicks = drive
    monkeypatch.setattr(store_mod, "compressors", lambda dtype: (store_mod.compressor(dtype),))
    res = ingest_recording(d, tmp_path, load_map(clicks))
    edit_meta(res.store, lambda m: m["attributes"].pop("integrity"))
    s = ShardStore(res.store)
    assert not s.checked and not has_checksums(s.group["future"]) and len(s.read("future"))
    assert verify_store(res.store) == []
    rc, out = inspect(res.store)
    assert rc == 0 and "no chunk checksums" in out


def test_partial_left_by_label_neither_breaks_ingest_nor_inspect(drive, store):
    d, clicks = drive
    clone_store_for_rewrite(store, ["track/t_ns"])  # a killed label leaves this
    rc, out = inspect(partial_path(store))
    assert rc == 1 and "unfinished store" in out and "delete" in out
    res = ingest_recording(d, store.parent, load_map(clicks), IngestOptions(overwrite=True))
    assert not res.skipped and verify_store(res.store) == []


def test_kill_between_the_renames_is_recovered_on_open(store):
    group = clone_store_for_rewrite(store, ShardStore(store).names())
    group.attrs.update({**ShardStore(store).attrs, "complete": True})  # finish_store's first step
    store.rename(store.with_name(f".{store.name}.old-1-2"))  # its first rename; killed before the second
    assert find_stores(store.parent) == [store]
    s = ShardStore(store)
    assert len(s.read("future")) and verify_store(store) == []
    assert not list(store.parent.glob(".*.old-*")) and not partial_path(store).exists()


def test_a_second_ingest_into_the_same_store_stops(drive, tmp_path):
    d, clicks = drive
    from topotraj.toolkit.sources import open_recording

    final = tmp_path / f"{open_recording(d).info.name}.zarr"
    with store_lock(final):
        with pytest.raises(StoreError, match="another topotraj ingest"):
            ingest_recording(d, tmp_path, load_map(clicks))
    res = ingest_recording(d, tmp_path, load_map(clicks))
    assert verify_store(res.store) == [] and not list(tmp_path.glob("*.lock"))


def test_chunks_of_fill_values_are_stored_too(tmp_path):
    """A chunk holding only the fill value is written, fresh or resumed, so a missing file always means loss."""
    from topotraj.toolkit.shards.layout import ArraySpec
    from topotraj.toolkit.shards.store import array_for_write, begin_store, create_array
    from topotraj.toolkit.shards.verify import expected_chunk_keys

    group = begin_store(tmp_path / "x.zarr")
    spec = ArraySpec("bev", "uint8", (64, 64), "K", "test")  # large rows: one shard per 64 keyframes
    arr = create_array(group, spec, 200)
    arr[:64] = 0
    array_for_write(group, "bev")[64:] = 0
    keys = expected_chunk_keys(arr)
    assert len(keys) > 1 and all((tmp_path / "x.zarr.partial" / "bev" / k).is_file() for k in keys)


@pytest.fixture(scope="module")
def lidar_store(tmp_path_factory):
    from conftest import make_lidar_drive

    root = tmp_path_factory.mktemp("lidar")
    drive, clicks = make_lidar_drive(root / "rec", length_m=300, points=500)
    return ingest_recording(drive, root / "out", load_map(clicks)).store, clicks


@pytest.mark.parametrize("damage", ["bev", "future", "track/pose"])
def test_eval_label_and_train_refuse_a_damaged_store_in_one_line(lidar_store, damage, tmp_path):
    """Each command that reads the damaged array stops with one line naming it (const-vel never reads the BEV,
    label rewrites the labels from track/*, so those runs are not expected to fail)."""
    import shutil

    from typer.testing import CliRunner

    from topotraj.cli.app import app

    src, clicks = lidar_store
    store = tmp_path / src.name
    shutil.copytree(src, store)
    if damage == "bev":
        shard = store / "bev" / "c" / "1" / "0" / "0" / "0"
        data = bytearray(shard.read_bytes())
        data[200:220] = bytes(b ^ 0xFF for b in data[200:220])
        shard.write_bytes(bytes(data))
    else:
        next(p for p in (store / damage / "c").rglob("*") if p.is_file()).unlink()
    train = ["train", "--data", store, "--out", tmp_path / "run", "--epochs", "1", "--set", "train.batch_size=8"]
    runs = {
        "bev": {"train": train},
        "future": {"eval": ["eval", "--model", "const-vel", "--data", store], "train": train},
        "track/pose": {"label": ["label", store, "--map", clicks]},
    }[damage]
    for command, args in runs.items():
        result = CliRunner().invoke(app, [str(a) for a in args])
        assert result.exit_code == 1, (command, result.exception, result.stdout)
        errors = [line for line in result.stderr.splitlines() if line.startswith("error:")]  # progress bars aside
        assert len(errors) == 1 and f"array {damage} cannot be read" in errors[0], (command, result.stderr)
        assert "Traceback" not in result.stderr
