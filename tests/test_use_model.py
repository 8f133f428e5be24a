"""Using a trained model through the real CLI: eval with several predictors, pictures, the offset
plot and the Foxglove export; predict on a store, a KITTI raw drive (generated and real) and a
synthetic ROS 2 MCAP; and bad input refused in one line."""

from __future__ import annotations

import base64
import csv
import json
from pathlib import Path

import cv2
import numpy as np
import pytest
import zarr
from conftest import make_lidar_drive, shared_path
from test_foxglove_export import read_back
from test_training import FAST, _one_line_failure, topotraj

from topotraj.models.config import load_config
from topotraj.models.training.run import TrainRequest, train
from topotraj.schemas import errors as schema_errors
from topotraj.toolkit.grid import PAPER_GRID, BevGrid
from topotraj.toolkit.ingest import IngestOptions, ingest_recording, load_map
from topotraj.toolkit.shards.store import ShardStore


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    """A lite model trained one epoch on one generated drive, a labelled test store, its drive and clicks."""
    root = tmp_path_factory.mktemp("use")
    out: dict[str, Path] = {}
    for name, seed, length in (("train", 21, 150), ("test", 22, 130)):
        drive, clicks = make_lidar_drive(root / f"rec_{name}", length_m=length, seed=seed, drive=9200 + seed)
        out[name] = ingest_recording(drive, root / name, load_map(clicks)).store
        out[f"{name}_drive"], out[f"{name}_clicks"] = drive, clicks
    cfg = load_config("lite", [*FAST, "train.epochs=1"])
    train(TrainRequest(data=[out["train"]], out=root / "run", cfg=cfg))
    out["run"] = root / "run"
    return out


def _not_blank(png: Path) -> None:
    img = cv2.imread(str(png))
    assert img is not None and img.ndim == 3 and img.shape[0] > 100 and float(img.std()) > 10, png


def test_eval_compares_models_with_pictures_plot_and_mcap(world, tmp_path):
    rep_path, pics, mcap = tmp_path / "cmp.json", tmp_path / "pics", tmp_path / "eval.mcap"
    out = topotraj(
        "eval",
        "--model",
        world["run"],
        "--model",
        "const-vel",
        "--model",
        "route",
        "--data",
        world["test"],
        "--perturb",
        "0,1",
        "--repeats",
        "2",
        "--report",
        rep_path,
        "--pictures",
        pics,
        "--samples",
        "3",
        "--export-mcap",
        mcap,
    ).stdout
    assert "const-vel" in out and "route" in out and "topotraj" in out
    doc = json.loads(rep_path.read_text())
    assert schema_errors("eval-comparison", doc) == []
    assert [r["model"] for r in doc["reports"]] == ["topotraj", "const-vel", "route"]
    assert doc["reports"][0]["model_run"]["checkpoint"].endswith(".pt") and "model_run" not in doc["reports"][1]
    # one CSV for all predictors, a model column, one row per sample × (1 + 2 repeats)
    samples = len(ShardStore(world["test"]))
    rows = list(csv.DictReader(open(rep_path.with_suffix(".csv"))))
    assert len(rows) == 3 * samples * 3 and {r["model"] for r in rows} == set(doc["models"])
    _not_blank(tmp_path / "cmp-offsets.png")
    drawn = sorted(pics.glob("*.png"))
    assert len(drawn) == 4 and (pics / "overview.png") in drawn
    for png in drawn:
        _not_blank(png)
    # a picture holds a panel per predictor side by side
    single = cv2.imread(str(next(p for p in drawn if p.name != "overview.png")))
    assert single.shape[1] > 3 * PAPER_GRID.shape[1]
    # the worst sample first: its FDE is the largest of the learned model's at offset 0
    fde = [float(r["FDE"]) for r in rows if r["model"] == doc["models"][0] and r["offset_m"] == "0.0"]
    assert drawn[0].name.endswith(f"-s{int(np.argmax(fde))}.png")
    # the MCAP: every message valid against the schema in the file, one frame per sample
    messages, summary = read_back(mcap)
    topics: dict[str, int] = {}
    for _, channel, _, _ in messages:
        topics[channel.topic] = topics.get(channel.topic, 0) + 1
    for topic in (
        "/tf",
        "/topotraj/bev",
        "/topotraj/route",
        "/topotraj/ground_truth",
        "/topotraj/prediction/topotraj",
        "/topotraj/prediction/const_vel",
        "/topotraj/prediction/route",
    ):
        assert topics[topic] == samples, (topic, topics)
    t_ns = ShardStore(world["test"]).read("t_ns")
    stamps = [m.log_time for _, c, m, _ in messages if c.topic == "/tf"]
    assert stamps == [int(t) for t in t_ns]
    png = next(d for _, c, _, d in messages if c.topic == "/topotraj/bev")
    img = cv2.imdecode(np.frombuffer(base64.b64decode(png["data"]), np.uint8), cv2.IMREAD_COLOR)
    assert img.shape[:2] == PAPER_GRID.shape


def test_predict_on_a_store_every_keyframe_each_format(world, tmp_path):
    store = ShardStore(world["test"])
    keyframes = int(store.array("keyframes/t_ns").shape[0])
    assert keyframes > len(store)  # some keyframes are no sample (no full future, too little past)
    for suffix in (".zarr", ".csv", ".json"):
        target = tmp_path / f"p{suffix}"
        topotraj("predict", world["test"], "--model", world["run"], "-o", target)  # the store's own map
        if suffix == ".zarr":
            g = zarr.open_group(str(target), mode="r")
            assert g.attrs["kind"] == "topotraj-predictions" and g.attrs["complete"]
            assert g["modes"].shape == (keyframes, 1, 10, 2) and np.isfinite(g["modes"][...]).all()
            assert (g["keyframe"][...] == np.arange(keyframes)).all()
            assert (g["t_ns"][...] == store.read("keyframes/t_ns")).all()
            zarr_modes = g["modes"][...]
        elif suffix == ".csv":
            rows = list(csv.DictReader(open(target)))
            assert len(rows) == keyframes and rows[-1]["keyframe"] == str(keyframes - 1)
            assert abs(float(rows[5]["y9"]) - zarr_modes[5, 0, 9, 1]) < 1e-3
        else:
            doc = json.loads(target.read_text())
            assert doc["model_run"]["model"] == "topotraj" and len(doc["predictions"]) == keyframes
    # at a sample's keyframe, predict gives what eval's inputs give (one input builder)
    from topotraj.models.predictor import open_predictor
    from topotraj.toolkit.eval.evaluate import load_batch

    p = open_predictor(str(world["run"]))
    batch = load_batch(store, 10).take(np.arange(3))
    np.testing.assert_allclose(p.predict(batch).modes[:, 0], zarr_modes[batch.keyframe, 0], atol=1e-4)


def test_predict_on_a_kitti_raw_drive_with_mcap_and_lidar(world, tmp_path):
    out = tmp_path / "pred.json"
    topotraj(
        "predict",
        world["test_drive"],
        "--model",
        world["run"],
        "--map",
        world["test_clicks"],
        "-o",
        out,
        "--export-mcap",
        tmp_path / "p.mcap",
        "--with-lidar",
    )
    doc = json.loads(out.read_text())
    messages, _ = read_back(tmp_path / "p.mcap")
    counts: dict[str, int] = {}
    for _, c, _, _ in messages:
        counts[c.topic] = counts.get(c.topic, 0) + 1
    n = len(doc["predictions"])
    assert counts["/tf"] == counts["/topotraj/lidar"] == counts["/topotraj/prediction/topotraj"] == n
    cloud = next(d for _, c, _, d in messages if c.topic == "/topotraj/lidar")
    assert len(base64.b64decode(cloud["data"])) == 16 * 2000  # the drive's scans carry 2000 points each
    # the store was ingested beside the output; a second run reuses it
    again = topotraj("predict", world["test_drive"], "--model", world["run"], "--map", world["test_clicks"], "-o", out).stdout
    assert "reused" in again


def test_predict_on_a_real_kitti_raw_drive(world, tmp_path):
    drive = shared_path("realdata", "kitti_raw_2011_10_03_drive_0027_f0-5")
    hmi = shared_path("kitti-topometric", "kitti_00_hmi.csv")
    sync = next(p for p in drive.rglob("*_sync") if p.is_dir())
    topotraj("predict", sync, "--model", world["run"], "--map", hmi, "-o", tmp_path / "p.csv")
    rows = list(csv.DictReader(open(tmp_path / "p.csv")))
    store = ShardStore(next((tmp_path / "p-store").glob("*.zarr")))
    assert len(rows) == store.array("keyframes/t_ns").shape[0] >= 1  # a 6-frame drive: every keyframe, none a sample


def _mcap_to_rosbag2(mcap: Path, out: Path) -> Path:
    """The same CDR messages in a ROS 2 bag folder (sqlite3), written by rosbags' rosbag2 writer."""
    from mcap.reader import make_reader
    from rosbags.rosbag2 import Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_HUMBLE)
    with open(mcap, "rb") as f, Writer(out, version=9) as w:
        conns = {}
        for schema, channel, message in make_reader(f).iter_messages():
            if channel.topic not in conns:
                conns[channel.topic] = w.add_connection(channel.topic, schema.name, typestore=ts)
            w.write(conns[channel.topic], message.log_time, message.data)
    return out


@pytest.fixture(scope="module")
def ros_recordings(tmp_path_factory):
    """One synthetic drive written as a ROS 2 MCAP and a ROS 1 bag by one synth run (the ray casting done once)."""
    from topotraj.toolkit.synth.synthesise import SynthRequest, synthesise

    out = tmp_path_factory.mktemp("ros") / "rec"
    return synthesise(SynthRequest(out=out, formats=("mcap", "bag"), length_m=90, seed=3, keyframes_only=True, name="m"))


@pytest.mark.parametrize("kind", ["mcap", "bag", "rosbag2"])
def test_predict_on_synthetic_ros_recordings(world, ros_recordings, tmp_path, kind):
    """ROS 2 MCAP and ROS 1 bag (topotraj's synth writers), ROS 2 bag folder (rosbags' writer): a
    prediction for every keyframe of each."""
    paths = ros_recordings
    fmt = "bag" if kind == "bag" else "mcap"
    recording = _mcap_to_rosbag2(paths["mcap"], tmp_path / "ros2bag") if kind == "rosbag2" else paths[fmt]
    topotraj("predict", recording, "--model", world["run"], "--map", paths["hmi_csv"], "-o", tmp_path / "p.zarr")
    g = zarr.open_group(str(tmp_path / "p.zarr"), mode="r")
    store = ShardStore(next((tmp_path / "p-store").glob("*.zarr")))
    assert g["modes"].shape[0] == store.array("keyframes/t_ns").shape[0] > 10 and np.isfinite(g["modes"][...]).all()
    assert store.attrs["source"]["kind"].startswith({"mcap": "mcap", "bag": "rosbag1", "rosbag2": "rosbag2"}[kind])


def test_bad_input_to_predict_and_eval_is_one_line(world, tmp_path):
    empty = tmp_path / "not-a-run"
    empty.mkdir()
    _one_line_failure(topotraj("eval", "--model", empty, "--data", world["test"], check=False), "no checkpoints")
    _one_line_failure(
        topotraj("predict", world["test"], "--model", empty, "-o", tmp_path / "p.csv", check=False), "no checkpoints"
    )
    _one_line_failure(
        topotraj("predict", world["test_drive"], "--model", world["run"], "-o", tmp_path / "p.csv", check=False), "--map"
    )
    _one_line_failure(topotraj("predict", world["test"], "--model", world["run"], "-o", tmp_path / "p.txt", check=False), ".zarr")
    _one_line_failure(topotraj("eval", "--model", "route", "--data", world["test"], "--with-lidar", check=False), "--export-mcap")
    # a store on another grid than the model's
    coarse = BevGrid(cell_m=0.32)
    other = ingest_recording(
        world["test_drive"], tmp_path / "coarse", load_map(world["test_clicks"]), IngestOptions(grid=coarse)
    ).store
    _one_line_failure(topotraj("eval", "--model", world["run"], "--data", other, check=False), "cell_m")
    _one_line_failure(topotraj("predict", other, "--model", world["run"], "-o", tmp_path / "p.csv", check=False), "cell_m")
    # --with-lidar when the recording has moved away
    moved = ingest_recording(world["test_drive"], tmp_path / "moved", load_map(world["test_clicks"])).store
    attrs = zarr.open_group(str(moved), mode="r+")
    attrs.attrs["source"] = {**attrs.attrs["source"], "path": str(tmp_path / "gone")}
    _one_line_failure(
        topotraj("eval", "--model", "route", "--data", moved, "--export-mcap", tmp_path / "x.mcap", "--with-lidar", check=False),
        "--with-lidar",
    )
    assert not (tmp_path / "x.mcap").exists()
