"""Training: configs, an overfit run, resume equality (after an epoch and after Ctrl-C), DDP on gloo,
every model through the real CLI (train → eval --model, in-process), and bad input refused in one line."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys

import numpy as np
import pytest
import torch
from conftest import make_lidar_drive, topotraj  # topotraj: the CLI run in this process

from topotraj.models.config import check_grid, load_config
from topotraj.models.data import NO_AUGMENT, TrajectoryDataset, collate, to_model_input
from topotraj.models.training.run import TrainingInterrupted, TrainRequest, train
from topotraj.models.zoo import build_model
from topotraj.models.zoo.registry import MODEL_NAMES
from topotraj.schemas import errors as schema_errors
from topotraj.toolkit.errors import ConfigError
from topotraj.toolkit.grid import BevGrid
from topotraj.toolkit.ingest import IngestOptions, ingest_recording, load_map

FAST = ["train.batch_size=16", "train.val_batch_size=32"]
# The stores here are rasterised on a smaller grid than the paper's (51.2 m × 38.4 m at 0.32 m: 160 × 120 cells, a
# sixth of its 400 × 300, and of the compute), which the config states in TRAIN; nothing asserted here depends on it.
GRID = BevGrid(x_min_m=-25.6, y_min_m=-12.8, x_max_m=25.6, y_max_m=25.6, cell_m=0.32)
TRAIN = [*FAST, "grid.x_min_m=-25.6", "grid.y_min_m=-12.8", "grid.x_max_m=25.6", "grid.y_max_m=25.6", "grid.cell_m=0.32"]


@pytest.fixture(scope="module")
def stores(tmp_path_factory):
    """Two small labelled LiDAR stores (train, val) and one without labels, on GRID; the train drive on the paper grid."""
    root = tmp_path_factory.mktemp("train")
    out = {}
    for name, seed, length in (("train", 3, 190), ("val", 4, 160)):
        drive, clicks = make_lidar_drive(root / f"rec_{name}", length_m=length, seed=seed, drive=9100 + seed)
        out[name] = ingest_recording(drive, root / name, load_map(clicks), IngestOptions(grid=GRID)).store
        out[f"{name}_drive"], out[f"{name}_clicks"] = drive, clicks
    out["unlabelled"] = ingest_recording(out["val_drive"], root / "unlabelled", None, IngestOptions(grid=GRID)).store
    # the train drive on the paper grid too, for the overfit test (its numbers were taken there)
    out["train_paper"] = ingest_recording(out["train_drive"], root / "paper", load_map(out["train_clicks"])).store
    return out


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def states_equal(a: dict, b: dict) -> bool:
    return a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


# -- configs ---------------------------------------------------------------------------------------


def test_profiles_validate_and_overrides_apply():
    paper, lite = load_config("paper"), load_config("lite")
    assert paper.train.batch_size == 64 and paper.train.epochs == 120 and paper.model.blocks == (3, 6, 6, 3)
    assert lite.profile == "lite" and lite.model.stem_stride == 4
    cfg = load_config("lite", ["train.epochs=3", "model.token_hidden=[64, 32]", "model.name=mtp", "train.amp=off"])
    assert cfg.train.epochs == 3 and cfg.model.token_hidden == (64, 32) and cfg.model.name == "mtp"
    assert schema_errors("train-config", cfg.to_dict()) == []


@pytest.mark.parametrize(
    "override, words",
    [
        ("model.widht=3", ["model", "widht"]),
        ("train.epochs=ten", ["train.epochs", "ten"]),
        ("model.name=resnet", ["model.name", "resnet"]),
        ("optim.lr=1", ["optim"]),
    ],
)
def test_config_mistakes_are_one_line_naming_the_key(override, words):
    with pytest.raises(ConfigError) as e:
        load_config("lite", [override])
    msg = str(e.value)
    assert "\n" not in msg and all(w in msg for w in words), msg


def test_config_file_and_grid_check(tmp_path):
    f = tmp_path / "c.toml"
    f.write_text('profile = "mine"\n[model]\nname = "topotraj-t3"\n[grid]\ncell_m = 0.2\n')
    cfg = load_config(f)
    assert cfg.model.name == "topotraj-t3" and cfg.model.blocks == (3, 6, 6, 3)
    with pytest.raises(ConfigError, match=r"cell_m 0.2 \(config\) vs 0.16"):
        check_grid(cfg, BevGrid(), "the training stores")
    f.write_text("[model\nname=")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_config(f)


# -- learning --------------------------------------------------------------------------------------


def test_lite_overfits_a_few_samples(stores):
    torch.manual_seed(0)
    ds = TrajectoryDataset([stores["train_paper"]], NO_AUGMENT)
    batch = collate(ds.__getitems__(list(range(0, 40, 10))))  # 4 samples
    cfg = load_config("lite", ["model.dropout=0.0", "loss.waypoint=20"])
    model, crit = build_model(cfg, ds.grid, ds.params)
    opt = torch.optim.AdamW(model.parameters(), 2e-3)
    x = to_model_input(batch)
    targets = {k: batch[k] for k in ("heatmap", "target_uv", "future", "traj_mask")}

    def error_m():
        model.eval()
        with torch.no_grad():
            modes, _ = model.modes(model(x))
        model.train()
        return float((modes[:, 0] - batch["future"]).norm(dim=-1).mean())

    before, losses = error_m(), []
    for _ in range(50):
        terms = crit(model(x), targets)
        opt.zero_grad()
        terms["total"].backward()
        opt.step()
        losses.append(float(terms["total"].detach()))
    after = error_m()
    assert np.mean(losses[-5:]) < 0.3 * np.mean(losses[:3])
    assert after < 0.15 * before, (before, after)  # 59 m → 6.4 m here: from the initial output to the samples' mean path


def _request(stores, out, cfg_overrides=(), **kw):
    cfg = load_config("lite", [*TRAIN, *cfg_overrides])
    return TrainRequest(data=[stores["train"]], out=out, cfg=cfg, command=["test"], **kw)


def test_resume_continues_the_same_curve(stores, tmp_path):
    train(_request(stores, tmp_path / "whole", ["train.epochs=2"]))
    train(_request(stores, tmp_path / "split", ["train.epochs=2"], until_epoch=1))
    log_csv = (tmp_path / "split" / "log.csv").read_text().splitlines()
    assert len(log_csv) == 2
    train(_request(stores, tmp_path / "split", ["train.epochs=2"], resume=True))
    a = torch.load(tmp_path / "whole/checkpoints/last.pt", weights_only=True)
    b = torch.load(tmp_path / "split/checkpoints/last.pt", weights_only=True)
    assert a["epoch"] == b["epoch"] == 2 and states_equal(a["model"], b["model"])
    assert len((tmp_path / "split" / "log.csv").read_text().splitlines()) == 3
    run = json.loads((tmp_path / "whole" / "run.json").read_text())
    for key in ("tool_version", "command", "stores", "grid", "label_params", "model", "world_size", "device", "seed"):
        assert key in run
    assert run["stores"][0]["sha256"] and run["world_size"] == 1


def test_ctrl_c_saves_and_resume_matches(stores, tmp_path):
    def interrupt(epoch, done, total, info):
        if done == 2:
            raise KeyboardInterrupt

    with pytest.raises(TrainingInterrupted, match="--resume"):
        train(_request(stores, tmp_path / "cut", ["train.epochs=1"]), on_step=interrupt)
    state = torch.load(tmp_path / "cut/checkpoints/last.pt", weights_only=True)
    assert state["epoch"] == 0 and state["batches_done"] == 2
    train(_request(stores, tmp_path / "cut", ["train.epochs=1"], resume=True))
    train(_request(stores, tmp_path / "whole", ["train.epochs=1"]))
    a = torch.load(tmp_path / "whole/checkpoints/last.pt", weights_only=True)
    b = torch.load(tmp_path / "cut/checkpoints/last.pt", weights_only=True)
    assert states_equal(a["model"], b["model"])


def test_two_process_ddp_on_gloo(stores, tmp_path):
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "torch.distributed.run",
            "--nproc-per-node",
            "2",
            "--master-port",
            str(free_port()),  # another worker (pytest -n 2) or another checkout's suite may be training at once
            "-m",
            "topotraj.cli.app",
            "train",
            "--data",
            stores["train"],
            "--val",
            stores["val"],
            "--out",
            tmp_path / "ddp",
            "--epochs",
            "1",
            *sum((["--set", s] for s in TRAIN), []),
        ],
        capture_output=True,
        text=True,
        env=env,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    run = json.loads((tmp_path / "ddp" / "run.json").read_text())
    assert run["world_size"] == 2
    assert (tmp_path / "ddp/checkpoints/last.pt").exists() and (tmp_path / "ddp/checkpoints/best.pt").exists()
    rows = (tmp_path / "ddp" / "log.csv").read_text().splitlines()
    assert len(rows) == 2 and "val_FDE" in rows[0]
    assert proc.stdout.count("done:") == 1  # rank 0 alone reports


# -- the CLI, every model --------------------------------------------------------------------------


@pytest.mark.parametrize("name", MODEL_NAMES)
def test_every_model_trains_and_evaluates_through_the_cli(stores, tmp_path, name):
    run = tmp_path / name
    sets = sum((["--set", s] for s in TRAIN), [])
    out = topotraj(
        "train", "--data", stores["train"], "--val", stores["val"], "--out", run, "--model", name, "--epochs", "1", *sets
    ).stdout
    assert "done: 1 epochs" in out
    assert (run / "config.toml").exists() and (run / "checkpoints/best.pt").exists()
    header = (run / "log.csv").read_text().splitlines()[0].split(",")
    assert {"epoch", "loss", "val_FDE", "val_minADE_1", "val_HitRate_1", "lr", "samples_per_s", "seconds"} <= set(header)
    topotraj(
        "eval",
        "--model",
        run,
        "--data",
        stores["val"].parent,
        "--perturb",
        "0,1",
        "--repeats",
        "2",
        "--report",
        tmp_path / "r.json",
    )
    rep = json.loads((tmp_path / "r.json").read_text())
    assert schema_errors("eval-report", rep) == []
    assert rep["model"] == name and rep["model_run"]["checkpoint"].endswith("best.pt")
    assert np.isfinite(rep["metrics"]["FDE"]) and [p["offset_m"] for p in rep["perturbation"]] == [0, 1]
    if name in ("mtp", "multipath", "covernet"):
        assert "minADE_3" in rep["metrics"]


def test_covernet_loads_a_trajectory_set_file(stores, tmp_path):
    members = np.stack(
        [
            np.stack([np.sin(a) * np.arange(1, 11) * 2.4, np.cos(a) * np.arange(1, 11) * 2.4], -1)
            for a in np.linspace(-0.5, 0.5, 7)
        ]
    )
    np.save(tmp_path / "set.npy", members)
    out = topotraj(
        "train",
        "--data",
        stores["train"],
        "--out",
        tmp_path / "run",
        "--model",
        "covernet",
        "--epochs",
        "1",
        "--set",
        f"model.covernet_trajset={json.dumps(str(tmp_path / 'set.npy'))}",
        *sum((["--set", s] for s in TRAIN), []),
    )
    assert "prepended the vehicle position" in out.stdout + out.stderr
    state = torch.load(tmp_path / "run/checkpoints/last.pt", weights_only=True)
    assert tuple(state["buffers"]["trajset"].shape) == (7, 10, 2)


# -- bad input -------------------------------------------------------------------------------------


def _one_line_failure(proc, *words):
    assert proc.returncode != 0
    err = proc.stderr.strip()
    assert "Traceback" not in err and err.startswith("error:") and len(err.splitlines()) == 1, err
    for w in words:
        assert w in err, err


def test_bad_training_input_is_refused_in_one_line(stores, tmp_path):
    (tmp_path / "empty").mkdir()
    _one_line_failure(topotraj("train", "--data", tmp_path / "empty", "--out", tmp_path / "r1", check=False), "no shard stores")
    _one_line_failure(topotraj("train", "--data", stores["unlabelled"], "--out", tmp_path / "r2", check=False), "lacks labels")
    _one_line_failure(
        topotraj("train", "--data", stores["train"], "--out", tmp_path / "r3", "--model", "pixor", check=False), "pixor"
    )
    _one_line_failure(
        topotraj("train", "--data", stores["train"], "--out", tmp_path / "r4", "--set", "train.lr=fast", check=False), "train.lr"
    )
    # a folder that holds another run: nothing is overwritten
    run = tmp_path / "run"
    topotraj("train", "--data", stores["train"], "--out", run, "--epochs", "1", *sum((["--set", s] for s in TRAIN), []))
    before = (run / "checkpoints/last.pt").stat().st_mtime_ns
    sets = sum((["--set", s] for s in TRAIN), [])
    _one_line_failure(topotraj("train", "--data", stores["train"], "--out", run, "--epochs", "1", *sets, check=False), "--resume")
    _one_line_failure(
        topotraj(
            "train",
            "--data",
            stores["train"],
            "--out",
            run,
            "--epochs",
            "3",
            "--resume",
            *sum((["--set", s] for s in TRAIN), []),
            check=False,
        ),
        "train.epochs: 1 → 3",
    )
    _one_line_failure(
        topotraj(
            "train",
            "--data",
            stores["val"],
            "--out",
            run,
            "--epochs",
            "1",
            "--resume",
            *sum((["--set", s] for s in TRAIN), []),
            check=False,
        ),
        "training stores",
    )
    assert (run / "checkpoints/last.pt").stat().st_mtime_ns == before
    # corrupt and foreign checkpoints
    bad = tmp_path / "bad.pt"
    bad.write_bytes((run / "checkpoints/last.pt").read_bytes()[:5000])
    _one_line_failure(topotraj("eval", "--model", bad, "--data", stores["val"], check=False), "not a readable checkpoint")
    torch.save({"state_dict": {}}, tmp_path / "foreign.pt")
    _one_line_failure(
        topotraj("eval", "--model", tmp_path / "foreign.pt", "--data", stores["val"], check=False), "not a topotraj checkpoint"
    )
    _one_line_failure(topotraj("eval", "--model", tmp_path / "nothing", "--data", stores["val"], check=False), "neither")
