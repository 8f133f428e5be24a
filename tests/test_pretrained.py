"""The model shipped in the package (issue 22): ``--model pretrained:kitti-sim-lite`` loads with its checksums
checked, reproduces the numbers of its card on a small deterministic synthetic drive, and works in eval, predict
and demo. The kitti-sim stores it was scored on are not in CI: its card says how those numbers were made."""

from __future__ import annotations

import json
import shutil

import pytest
import torch
from conftest import topotraj

from topotraj.models.predictor import LearnedPredictor, load_model
from topotraj.models.shipped import CHECKPOINT, pretrained_checkpoint, pretrained_names, pretrained_root
from topotraj.models.training.checkpoint import load_checkpoint
from topotraj.models.training.degenerate import check_model
from topotraj.toolkit.errors import StoreError

NAME = "kitti-sim-lite"
FOLDER = pretrained_root() / NAME
CARD = json.loads((FOLDER / "card.json").read_text())


def check_store(root):
    """The card's check drive: a short synthetic drive (ray-cast HDL-64E) with its clicked map, as the card says."""
    from topotraj.toolkit.ingest import IngestOptions, ingest_recording
    from topotraj.toolkit.maps.build import build_map
    from topotraj.toolkit.synth.synthesise import SynthRequest, synthesise

    spec = CARD["check_store"]
    paths = synthesise(
        SynthRequest(
            out=root / "rec",
            formats=("kitti",),
            length_m=spec["length_m"],
            seed=spec["seed"],
            keyframes_only=True,
            name=spec["name"],
        )
    )
    res = ingest_recording(paths["kitti"], root / "store", build_map([paths["hmi_csv"]], spacing_m=2.0), IngestOptions())
    assert res.samples == spec["samples"]
    return res.store, paths


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    store, paths = check_store(tmp_path_factory.mktemp("card"))
    return {"store": store, "drive": paths["kitti"], "clicks": paths["hmi_csv"]}


def test_the_package_ships_it_small_with_its_card_and_run():
    assert NAME in pretrained_names() and pretrained_checkpoint(f"pretrained:{NAME}") == FOLDER / CHECKPOINT
    assert (FOLDER / CHECKPOINT).stat().st_size < 5_000_000  # weights only: no optimiser state, no log
    for f in ("MODEL_CARD.md", "run.json", "config.toml"):
        assert (FOLDER / f).is_file(), f
    state = load_checkpoint(FOLDER / CHECKPOINT)  # format, keys, every checksum, finite weights
    assert "optimizer" not in state and state["checksums"]
    run = json.loads((FOLDER / "run.json").read_text())
    assert [s["name"] for s in run["stores"]] == CARD["train_stores"]  # KITTI 00/02/05/07 only
    assert run["config"] == state["config"] and state["epoch"] == CARD["epochs"]
    card = (FOLDER / "MODEL_CARD.md").read_text()
    assert f"{CARD['check_store']['FDE']:.3f}" in card and "synthetic" in card.lower()
    with pytest.raises(StoreError, match="no such shipped model; this topotraj ships pretrained:kitti-sim-lite"):
        load_model("pretrained:nope")


def test_a_changed_byte_of_the_shipped_file_is_refused(tmp_path):
    raw = bytearray((FOLDER / CHECKPOINT).read_bytes())
    copy = tmp_path / "m.pt"
    shutil.copyfile(FOLDER / CHECKPOINT, copy)
    state = load_checkpoint(copy)
    name = next(k for k in state["model"] if state["model"][k].numel() > 100)
    state["model"][name] = state["model"][name] + 1.0
    torch.save(state, copy)  # the old checksums, one weight changed
    with pytest.raises(StoreError, match=f"tensor model/{name} fails its checksum"):
        load_model(copy)
    assert bytes(raw) == (FOLDER / CHECKPOINT).read_bytes()


@pytest.mark.integration
def test_it_reproduces_its_cards_numbers_through_eval(world, tmp_path):
    report = tmp_path / "r.json"
    out = topotraj("eval", "--model", f"pretrained:{NAME}", "--model", "const-vel", "--data", world["store"], "--report", report)
    assert f"topotraj (pretrained:{NAME})" in out.stdout
    reports = json.loads(report.read_text())["reports"]
    got = {r["model"]: r["metrics"] for r in reports}
    want = CARD["check_store"]
    for key in ("FDE", "minADE_1"):
        assert got["topotraj"][key] == pytest.approx(want[key], abs=0.02), (key, got["topotraj"][key], want[key])
        assert got["const-vel"][key] == pytest.approx(want["const_vel"][key], abs=1e-6)
    assert reports[0]["model_run"]["train_stores"][0]["name"] == CARD["train_stores"][0]


@pytest.mark.integration
def test_it_predicts_a_recording_with_no_training_and_is_not_degenerate(world, tmp_path):
    target = tmp_path / "p.csv"
    topotraj("predict", world["drive"], "--model", f"pretrained:{NAME}", "--map", world["clicks"], "-o", target)
    assert target.read_text().count("\n") > CARD["check_store"]["samples"]
    rec = check_model(LearnedPredictor.from_loaded(load_model(f"pretrained:{NAME}")), [world["store"]])
    assert rec is not None and not rec["flagged"], rec


@pytest.mark.integration
def test_demo_evaluates_the_shipped_model_without_training(tmp_path):
    demo = tmp_path / "demo"
    out = topotraj("demo", "--out", demo, "--model", f"pretrained:{NAME}", "--test-length-m", "60", "--pictures", "1").stdout
    assert "no training: the trained model is pretrained:kitti-sim-lite" in out and "verdict on the test drive" in out
    assert not (demo / "train-recording").exists() and not (demo / "run").exists()
    assert (demo / "report-topotraj.json").is_file() and (demo / "pictures" / "overview.png").is_file()
