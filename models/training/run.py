"""``train(request)``: what ``topotraj train`` calls. Builds data, model and optimiser, resumes, runs
epochs with validation, writes the run folder (see ``checkpoint.py``), and under torchrun runs
DistributedDataParallel with rank 0 alone writing."""

from __future__ import annotations

import csv
import json
import platform
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np
import torch
from torch.utils.data import DataLoader

from topotraj.models.config import Config, dumps_toml
from topotraj.models.config import check_grid as check_config_grid
from topotraj.models.data import Augment, BlockShuffleSampler, TrajectoryDataset, collate
from topotraj.models.predictor import LearnedPredictor
from topotraj.models.zoo import NEEDS_FIT, FitData, build_model, count_parameters, fit_buffers
from topotraj.toolkit.errors import ConfigError, StoreError, TopotrajError
from topotraj.toolkit.shards.store import find_stores
from topotraj.toolkit.version import TOOL_VERSION

from . import distributed as dist_env
from .checkpoint import checkpoint_dir, load_checkpoint, save_checkpoint, store_identity, write_json
from .engine import EpochInterrupted, train_one_epoch, validate
from .schedule import build_optimizer, build_scheduler


class TrainingInterrupted(TopotrajError):
    """Ctrl-C: the state was saved; the message says how to resume."""


@dataclass
class TrainRequest:
    data: list[Path]
    out: Path
    cfg: Config
    val: list[Path] = field(default_factory=list)
    resume: bool = False
    device: str = "cpu"
    until_epoch: int | None = None  # stop after this epoch (a later --resume continues the same schedule)
    command: list[str] = field(default_factory=lambda: list(sys.argv))


@dataclass
class TrainResult:
    run_dir: Path
    epochs_done: int
    best_fde: float | None
    log: list[dict[str, float]]


EpochCallback = Callable[[int, dict[str, float]], None]
TrainStepCallback = Callable[[int, int, int, dict[str, float]], None]
"""``on_step(epoch, batches_done, batches_total, info)``, epoch counted from 1."""


def _expand(paths: list[Path], flag: str) -> list[Path]:
    out = [p for s in paths for p in find_stores(s)]
    if paths and not out:
        raise StoreError(f"{flag} {', '.join(map(str, paths))} holds no shard stores (*.zarr); run topotraj ingest first")
    return out


def _amp_dtype(cfg: Config, device: torch.device) -> torch.dtype | None:
    amp = cfg.train.amp
    if amp == "auto":
        amp = "bf16" if device.type == "cuda" else "off"
    return {"bf16": torch.bfloat16, "fp16": torch.float16, "off": None}[amp]


def _channels_last(cfg: Config, device: torch.device) -> bool:
    mode = cfg.train.channels_last
    return device.type == "cuda" if mode == "auto" else mode == "on"


def _device(requested: str, env: dist_env.DistEnv) -> torch.device:
    if requested.startswith("cuda"):
        if not torch.cuda.is_available():
            raise ConfigError("--device cuda was asked for, but torch sees no CUDA GPU here; use --device cpu")
        return torch.device("cuda", env.local_rank if requested == "cuda" else torch.device(requested).index or 0)
    if requested != "cpu":
        raise ConfigError(f"--device {requested!r}: use cpu or cuda")
    return torch.device("cpu")


def _check_run_folder(out: Path, resume: bool) -> None:
    holds_run = (out / "run.json").exists()
    if resume:
        if not (checkpoint_dir(out) / "last.pt").exists():
            raise StoreError(f"--resume: {out} holds no checkpoints/last.pt to continue; start without --resume")
        return
    if holds_run:
        raise StoreError(f"{out} already holds a training run; pass --resume to continue it, or choose another --out")
    if out.exists() and any(out.iterdir()):
        raise StoreError(f"{out} exists and is not empty; choose a new --out folder so nothing is overwritten")


def _check_resume(previous: dict, now: dict, out: Path) -> None:
    """Refuse a resume whose config or data differ from the run's, saying what differs."""
    diffs = []
    for sec in sorted(set(previous["config"]) | set(now["config"])):
        a, b = previous["config"].get(sec), now["config"].get(sec)
        if isinstance(a, dict) and isinstance(b, dict):
            diffs += [f"{sec}.{k}: {a.get(k)!r} → {b.get(k)!r}" for k in sorted(set(a) | set(b)) if a.get(k) != b.get(k)]
        elif a != b:
            diffs.append(f"{sec}: {a!r} → {b!r}")
    if [s["sha256"] for s in previous["stores"]] != [s["sha256"] for s in now["stores"]]:
        diffs.append(
            "training stores: "
            + ", ".join(s["name"] for s in previous["stores"])
            + " → "
            + ", ".join(s["name"] for s in now["stores"])
            + " (or their content)"
        )
    if [s["sha256"] for s in previous.get("val_stores", [])] != [s["sha256"] for s in now.get("val_stores", [])]:
        diffs.append("validation stores differ")
    if diffs:
        raise ConfigError(
            f"--resume {out}: the run was started with other settings ({'; '.join(diffs[:6])}); "
            "resume with the original ones or start a new --out"
        )


def _fit_data(ds: TrajectoryDataset, seed: int, flip: bool) -> FitData:
    future = np.concatenate([h.get().read("future")[:, : ds.params.num_future] for h in ds.handles])
    if flip:  # the model sees mirrored drives too: fit the anchors / set on both
        mirrored = future.copy()
        mirrored[..., 0] *= -1
        future = np.concatenate([future, mirrored])
    return FitData(future=future, seed=seed)


def _rng_state(device: torch.device) -> dict:
    state = {"torch": torch.get_rng_state()}
    if device.type == "cuda":
        state["cuda"] = torch.cuda.get_rng_state(device)
    return state


def _append_log(path: Path, row: dict[str, float]) -> None:
    new = not path.exists()
    with open(path, "a", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(row))
        if new:
            w.writeheader()
        w.writerow(row)


def train(
    req: TrainRequest,
    on_step: TrainStepCallback | None = None,
    on_epoch: EpochCallback | None = None,
    on_note: Callable[[str], None] | None = None,
) -> TrainResult:
    cfg, out = req.cfg, Path(req.out)
    env = dist_env.init_from_env(torch.device("cuda") if req.device.startswith("cuda") else torch.device("cpu"))
    device = _device(req.device, env)
    if device.type == "cuda":
        torch.cuda.set_device(device)
    note = on_note if (on_note and env.is_main) else (lambda s: None)
    if cfg.train.threads:
        torch.set_num_threads(cfg.train.threads)
    train_paths, val_paths = _expand(req.data, "--data"), _expand(req.val, "--val")
    if not train_paths:
        raise StoreError("--data names no stores; pass the output folder of topotraj ingest")
    aug = Augment(cfg.augment.flip_p, cfg.augment.route_shift_m)
    ds = TrajectoryDataset(train_paths, aug, seed=cfg.train.seed, past_channel=cfg.model.past_channel)
    if len(ds) == 0:
        raise StoreError(
            f"the training stores {', '.join(p.name for p in train_paths)} hold no samples; "
            "ingest longer drives (samples need 10 future and 2 past keyframes)"
        )
    check_config_grid(cfg, ds.grid, "the training stores")
    if val_paths:  # labels and BEV present, and the training grid (the dataset refuses mixed grids)
        TrajectoryDataset(train_paths + val_paths)
    meta: dict[str, Any] = {
        "tool": "topotraj",
        "tool_version": TOOL_VERSION,
        "command": req.command,
        "config": cfg.to_dict(),
        "model": cfg.model.name,
        "profile": cfg.profile,
        "stores": [store_identity(p) for p in train_paths],
        "val_stores": [store_identity(p) for p in val_paths],
        "samples": len(ds),
        "grid": ds.grid.to_dict(),
        "label_params": ds.params.to_dict(),
        "world_size": env.world_size,
        "device": str(device),
        "seed": cfg.train.seed,
        "torch": torch.__version__,
        "host": {
            "machine": platform.machine(),
            "processor": platform.processor(),
            "cpus": torch.get_num_threads(),
            "python": platform.python_version(),
        },
    }
    if device.type == "cuda":
        meta["host"]["gpu"] = torch.cuda.get_device_name(device)
    if env.is_main:
        _check_run_folder(out, req.resume)
    dist_env.barrier(env)

    state = None
    if req.resume:
        state = load_checkpoint(checkpoint_dir(out) / "last.pt")
        _check_resume(json.loads((out / "run.json").read_text()), meta, out)
        buffers = {k: v.numpy() for k, v in state.get("buffers", {}).items()}
    else:
        buffers, fit_note = fit_buffers(
            cfg, ds.params, _fit_data(ds, cfg.train.seed, aug.flip_p > 0) if cfg.model.name in NEEDS_FIT else None
        )
        if fit_note:
            note(f"trajectory set: {fit_note}")

    torch.manual_seed(cfg.train.seed)
    model, criterion = build_model(cfg, ds.grid, ds.params, buffers)
    model.to(device)
    channels_last = _channels_last(cfg, device)
    if channels_last:
        model = model.to(memory_format=torch.channels_last)
    core = model
    if env.enabled:
        model = torch.nn.parallel.DistributedDataParallel(model, device_ids=[device.index] if device.type == "cuda" else None)
    sampler = BlockShuffleSampler(ds, seed=cfg.train.seed, rank=env.rank, world=env.world_size)
    steps = -(-sampler.per_rank // cfg.train.batch_size)
    optimizer = build_optimizer(model, cfg.train)
    scheduler = build_scheduler(optimizer, cfg.train, steps)
    amp_dtype = _amp_dtype(cfg, device)
    scaler = torch.amp.GradScaler(device.type) if amp_dtype == torch.float16 else None
    start_epoch, batches_before, best = 0, 0, None
    log: list[dict[str, float]] = []
    if state is not None:
        core.load_state_dict(state["model"])
        optimizer.load_state_dict(state["optimizer"])
        scheduler.load_state_dict(state["scheduler"])
        start_epoch, batches_before, best = int(state["epoch"]), int(state.get("batches_done", 0)), state.get("best_fde")
        torch.set_rng_state(state["rng"]["torch"])
        if device.type == "cuda" and "cuda" in state["rng"]:
            torch.cuda.set_rng_state(state["rng"]["cuda"], device)
        note(f"resuming {out} at epoch {start_epoch + 1}" + (f", batch {batches_before + 1}" if batches_before else ""))
    if env.is_main:
        out.mkdir(parents=True, exist_ok=True)
        (out / "config.toml").write_text(dumps_toml(cfg.to_dict()))
        meta["parameters"] = count_parameters(core)
        write_json(out / "run.json", meta)
    predictor = LearnedPredictor(
        core, ds.grid, ds.params, device, cfg.train.val_batch_size, cfg.model.past_channel, amp_dtype, channels_last=channels_last
    )

    def snapshot(epoch_done: int, batches_done: int) -> dict:
        return {
            "model": core.state_dict(),
            "optimizer": optimizer.state_dict(),
            "scheduler": scheduler.state_dict(),
            "epoch": epoch_done,
            "batches_done": batches_done,
            "rng": _rng_state(device),
            "buffers": {k: torch.as_tensor(np.asarray(v, np.float32)) for k, v in buffers.items()},
            "config": cfg.to_dict(),
            "grid": ds.grid.to_dict(),
            "label_params": ds.params.to_dict(),
            "model_name": cfg.model.name,
            "best_fde": best,
            "tool_version": TOOL_VERSION,
        }

    last_epoch = min(cfg.train.epochs, req.until_epoch or cfg.train.epochs)
    best_train_loss = None
    # Denormal floats (below 1.2e-38) make x86 float math many times slower. Ablation T3 made them once its heatmap
    # loss stopped falling (epoch 3 on): its training step took 0.84 s with them and 0.54 s flushed to zero
    # (bench/bench_denormal.py: its epoch-7 checkpoint, batch 32, one thread; two threads 0.60 and 0.35 s).
    # Flushing changes only values below 1.2e-38.
    flush = torch.set_flush_denormal(device.type == "cpu")
    try:
        for epoch in range(start_epoch, last_epoch):
            sampler.set_epoch(epoch, skip=batches_before * cfg.train.batch_size)
            loader = DataLoader(
                ds,
                batch_size=cfg.train.batch_size,
                sampler=sampler,
                num_workers=cfg.train.workers,
                collate_fn=collate,
                pin_memory=device.type == "cuda",
                persistent_workers=False,
                # its own generator: creating a loader must not draw from the global RNG
                # (dropout's), or a mid-epoch resume would see other masks than one run
                generator=torch.Generator().manual_seed(cfg.train.seed * 100_003 + epoch),
            )
            try:
                step_cb = (
                    (lambda done, total, info, e=epoch + 1: on_step(e, done, total, info)) if (on_step and env.is_main) else None
                )
                stats = train_one_epoch(
                    model,
                    criterion,
                    loader,
                    optimizer,
                    scheduler,
                    device,
                    cfg.train.grad_clip,
                    amp_dtype,
                    scaler,
                    channels_last,
                    steps,
                    batches_before,
                    step_cb,
                )
            except EpochInterrupted as e:
                if env.is_main:
                    save_checkpoint(snapshot(epoch, e.batches_done), checkpoint_dir(out) / "last.pt")
                raise TrainingInterrupted(
                    f"stopped in epoch {epoch + 1} after {e.batches_done} of {steps} batches; the state is saved in "
                    f"{checkpoint_dir(out) / 'last.pt'}; continue with: topotraj train --resume --out {out} (same --data/--config)"
                ) from None
            batches_before = 0
            stats = dist_env.mean_over_ranks(stats, env)
            row: dict[str, float] = {"epoch": epoch + 1, **stats, "lr": float(scheduler.get_last_lr()[0])}
            if env.is_main:
                if val_paths:
                    vt = time.perf_counter()
                    row.update(validate(predictor, val_paths, cfg.train.val_metric))
                    row["val_seconds"] = time.perf_counter() - vt
                score = row.get("val_FDE")
                improved = score is not None and (best is None or score < best)
                if score is None:  # no validation data: best = lowest training loss
                    improved = best_train_loss is None or row["loss"] < best_train_loss
                    best_train_loss = row["loss"] if improved else best_train_loss
                if improved and score is not None:
                    best = score
                snap = snapshot(epoch + 1, 0)
                save_checkpoint(snap, checkpoint_dir(out) / "last.pt")
                if improved:
                    save_checkpoint(snap, checkpoint_dir(out) / "best.pt")
                _append_log(out / "log.csv", row)
                _tensorboard(out, row)
                log.append(row)
                if on_epoch:
                    on_epoch(epoch + 1, row)
            dist_env.barrier(env)
    finally:
        if flush:
            torch.set_flush_denormal(False)  # the process's default again: it is global state
        dist_env.shutdown(env)
    return TrainResult(out, last_epoch, best, log)


_TB: dict[Path, object] = {}


def _tensorboard(out: Path, row: dict[str, float]) -> None:
    """TensorBoard scalars when the optional ``tensorboard`` package is installed."""
    try:
        from torch.utils.tensorboard import SummaryWriter
    except ImportError:
        return
    w = _TB.setdefault(out, SummaryWriter(str(out / "tensorboard")))
    for k, v in row.items():
        if k != "epoch":
            w.add_scalar(k, v, int(row["epoch"]))  # type: ignore[attr-defined]
    w.flush()  # type: ignore[attr-defined]
