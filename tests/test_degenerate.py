"""The degenerate-model check after training (issue 22): nearly the same prediction for every sample, or heatmaps
spread over the whole grid, said at the end of training and recorded in run.json."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from conftest import make_lidar_drive
from test_train_trust import GRID, RUNNER, tiny_config

from topotraj.cli.app import app
from topotraj.models.config import dumps_toml
from topotraj.models.nonlearned import predict
from topotraj.models.predictor import LearnedPredictor, load_model
from topotraj.models.training.degenerate import MIN_SPREAD_RATIO, check_model, endpoint_spread, normalised_entropy, verdict
from topotraj.models.training.run import TrainRequest, train
from topotraj.toolkit.eval.evaluate import load_batch
from topotraj.toolkit.ingest import IngestOptions, ingest_recording, load_map
from topotraj.toolkit.shards.store import ShardStore


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    root = tmp_path_factory.mktemp("degenerate")
    drive, clicks = make_lidar_drive(root / "rec", length_m=48, seed=3, drive=9203, points=500)
    return ingest_recording(drive, root / "s", load_map(clicks), IngestOptions(grid=GRID)).store


def test_spread_and_entropy_against_plain_computations():
    rng = np.random.default_rng(0)
    xy = rng.normal(size=(50, 2)) * [3.0, 1.0]
    centroid = xy.mean(axis=0)
    assert endpoint_spread(xy) == pytest.approx(np.sqrt(np.mean([np.sum((p - centroid) ** 2) for p in xy])))
    assert endpoint_spread(np.tile([[1.0, 2.0]], (9, 1))) == 0.0
    assert endpoint_spread(np.array([[np.nan, 0.0], [1.0, 1.0]])) == 0.0  # one finite point
    uniform, peak = np.full((2, 3, 5, 4), 1 / 20), np.zeros((5, 4))
    peak[2, 1] = 1.0
    assert np.allclose(normalised_entropy(uniform), 1.0) and normalised_entropy(peak) == pytest.approx(0.0)
    two = np.zeros((5, 4))
    two[0, 0] = two[4, 3] = 0.5
    assert normalised_entropy(two) == pytest.approx(np.log(2) / np.log(20))


def test_verdict_flags_the_same_prediction_everywhere_and_passes_varied_ones():
    rng = np.random.default_rng(1)
    truth = rng.normal(size=(100, 2)) * 4 + [0, 20]
    same = verdict(np.tile([[0.0, 20.0]], (100, 1)) + rng.normal(size=(100, 2)) * 0.05, truth, 0.5)
    assert same["flagged"] and "nearly the same prediction for every sample" in same["reasons"][0]
    assert same["spread_ratio"] < MIN_SPREAD_RATIO
    good = verdict(truth + rng.normal(size=(100, 2)) * 0.5, truth, 0.4)
    assert not good["flagged"] and good["reasons"] == [] and good["spread_ratio"] == pytest.approx(1.0, abs=0.1)
    flat = verdict(truth, truth, 0.99)
    assert flat["flagged"] and flat["reasons"] == ["heatmaps spread over the whole grid: entropy 0.990 of uniform (> 0.95)"]
    alike = verdict(np.zeros((10, 2)), np.zeros((10, 2)) + rng.normal(size=(10, 2)) * 0.1, None)
    assert not alike["flagged"] and alike["spread_ratio"] is None  # ground truth too alike to judge


def test_the_route_follower_is_not_degenerate_on_the_store(store):
    batch = load_batch(ShardStore(store), 10)
    pred = predict("route", batch.past, batch.route_past, batch.route)
    assert batch.future is not None
    rec = verdict(pred.modes[:, 0, -1], batch.future[:, -1], None)
    assert not rec["flagged"], rec


def test_training_says_and_records_the_check_and_a_zeroed_model_is_flagged(store, tmp_path):
    res = train(TrainRequest(data=[store], out=tmp_path / "run", cfg=tiny_config(epochs=1), command=["test"]))
    meta = json.loads((tmp_path / "run" / "run.json").read_text())
    assert meta["degenerate"] == res.degenerate and res.degenerate is not None
    assert meta["degenerate"]["samples"] == len(ShardStore(store)) and meta["degenerate"]["stores"] == [store.name]
    assert {"endpoint_spread_m", "truth_endpoint_spread_m", "spread_ratio", "heatmap_entropy"} <= set(meta["degenerate"])
    # a deliberately degenerate model: every weight zeroed → one output for every input, uniform heatmaps
    loaded = load_model(tmp_path / "run")
    with torch.no_grad():
        for p in loaded.model.parameters():
            p.zero_()
    rec = check_model(LearnedPredictor.from_loaded(loaded), [store])
    assert rec is not None and rec["flagged"] and rec["endpoint_spread_m"] == 0.0 and rec["heatmap_entropy"] == 1.0
    assert len(rec["reasons"]) == 2 and "heatmaps spread over the whole grid" in rec["reasons"][1]


def test_the_cli_prints_the_verdict_at_the_end(store, tmp_path):
    (tmp_path / "tiny.toml").write_text(dumps_toml(tiny_config(epochs=1).to_dict()))
    res = RUNNER.invoke(
        app, ["train", "--data", str(store), "--out", str(tmp_path / "r"), "--config", str(tmp_path / "tiny.toml")]
    )
    assert res.exit_code == 0, res.output
    flagged = json.loads((tmp_path / "r" / "run.json").read_text())["degenerate"]["flagged"]
    line = next(s for s in res.output.splitlines() if "degenerate" in s)
    assert line.startswith("warning: the model looks degenerate" if flagged else "degenerate-model check: not degenerate"), line
