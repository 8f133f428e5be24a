"""One training epoch and one validation pass, each returning a dict of floats."""

from __future__ import annotations

import contextlib
import time
from pathlib import Path
from typing import Callable, Iterable

import numpy as np
import torch
from torch import nn

from topotraj.models.data import to_model_input
from topotraj.models.predictor import LearnedPredictor
from topotraj.toolkit.eval import metrics
from topotraj.toolkit.eval.evaluate import load_batch
from topotraj.toolkit.shards.store import ShardStore

StepCallback = Callable[[int, int, dict[str, float]], None]
"""``on_step(batches_done, batches_total, info)`` with running ``loss`` and ``samples_per_s``."""

TARGETS = ("heatmap", "target_uv", "future", "traj_mask")


class EpochInterrupted(Exception):
    """Ctrl-C inside an epoch; carries how many batches were finished."""

    def __init__(self, batches_done: int):
        super().__init__(f"interrupted after {batches_done} batches")
        self.batches_done = batches_done


def train_one_epoch(
    model: nn.Module,
    criterion: Callable,
    loader: Iterable,
    optimizer: torch.optim.Optimizer,
    scheduler,
    device: torch.device,
    grad_clip: float,
    amp_dtype: torch.dtype | None,
    scaler: torch.amp.GradScaler | None,
    channels_last: bool,
    batches_total: int,
    batches_before: int = 0,
    on_step: StepCallback | None = None,
) -> dict[str, float]:
    """Mean loss terms over the epoch's batches, plus ``samples_per_s`` and ``seconds``."""
    model.train()
    sums: dict[str, float] = {}
    seen, done, t0 = 0, batches_before, time.perf_counter()
    try:
        for batch in loader:
            x = to_model_input(batch, device)
            if channels_last:
                x = x.contiguous(memory_format=torch.channels_last)
            targets = {k: batch[k].to(device, non_blocking=True) for k in TARGETS}
            autocast = torch.autocast(device.type, dtype=amp_dtype) if amp_dtype else contextlib.nullcontext()
            with autocast:
                out = model(x)
            terms = criterion(out, targets)
            optimizer.zero_grad(set_to_none=True)
            if scaler is not None:
                scaler.scale(terms["total"]).backward()
                scaler.unscale_(optimizer)
                nn.utils.clip_grad_norm_(model.parameters(), grad_clip)
                scaler.step(optimizer)
                scaler.update()
            else:
                terms["total"].backward()
                nn.utils.clip_grad_norm_(model.parameters(), grad_clip)
                optimizer.step()
            scheduler.step()
            n = len(x)
            seen += n
            done += 1
            for k, v in terms.items():
                sums[k] = sums.get(k, 0.0) + float(v.detach()) * n
            if on_step:
                dt = time.perf_counter() - t0
                on_step(done, batches_total, {"loss": sums["total"] / seen, "samples_per_s": seen / max(dt, 1e-9)})
    except KeyboardInterrupt:
        raise EpochInterrupted(done) from None
    dt = time.perf_counter() - t0
    out = {f"loss_{k}" if k != "total" else "loss": v / max(seen, 1) for k, v in sums.items()}
    out.update(samples_per_s=seen / max(dt, 1e-9), seconds=dt, samples=float(seen))
    return out


def validate(predictor: LearnedPredictor, stores: list[Path], variant: metrics.Variant = "paper") -> dict[str, float]:
    """FDE, minADE₁ and HitRate₁ (aligned distance, ``variant``) over every labelled sample of ``stores``."""
    model = predictor.model
    was_training = model.training
    model.eval()
    rows: dict[str, list[np.ndarray]] = {"FDE": [], "minADE_1": [], "HitRate_1": []}
    try:
        for path in stores:
            store = ShardStore(path)
            batch = load_batch(store, predictor.params.num_future)
            if not len(batch):
                continue
            assert batch.future is not None  # load_batch reads the labels
            pred = predictor(batch)
            per = metrics.per_sample(pred.modes, pred.probs, batch.future, variant, ks=(1,))
            for k in rows:
                rows[k].append(per[k])
    finally:
        model.train(was_training)
    if not rows["FDE"]:
        return {}
    return {f"val_{k}": float(np.mean(np.concatenate(v))) for k, v in rows.items()}
