"""One training step, one epoch of them, and one validation pass (the shape of DETR's ``engine.py``).

The epoch keeps its loss terms as tensors on the device and synchronises once per ``log_every``
steps (and at its end): that is when the running means reach the progress callback and when a
non-finite loss term or weight stops training. A stop request (a signal, see ``stop.py``) is looked at
between steps only, so an epoch ends either after a whole step or before it — never inside one.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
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

from .checkpoint import nonfinite_tensors

StepCallback = Callable[[int, int, dict[str, float]], None]
"""``on_step(batches_done, batches_total, info)`` with ``loss`` (the running mean at the last
synchronisation) and ``samples_per_s``; called after every step."""

TARGETS = ("heatmap", "target_uv", "future", "traj_mask")


@dataclass(frozen=True)
class StepSettings:
    """How a step runs: where, clipping, mixed precision, memory layout, how often to synchronise."""

    device: torch.device
    grad_clip: float
    amp_dtype: torch.dtype | None = None  # autocast dtype; float16 also turns the GradScaler on
    channels_last: bool = False
    log_every: int = 10  # steps between synchronisations (running means, non-finite checks)


class NonFinite(Exception):
    """A loss term or weight became NaN / inf; ``step`` counts from 1 within the epoch."""

    def __init__(self, step: int, what: str):
        super().__init__(f"step {step}: {what}")
        self.step, self.what = step, what


@dataclass
class EpochSums:
    """Running sums of an epoch's loss terms (each weighted by its batch size), kept on the device,
    and what a mid-epoch checkpoint needs to carry them over a resume."""

    names: list[str] = field(default_factory=list)
    sums: torch.Tensor | None = None  # float64 (len(names),)
    seen: int = 0
    seconds: float = 0.0

    def to_state(self) -> dict:
        return {
            "names": list(self.names),
            "sums": self.sums.cpu() if self.sums is not None else None,
            "seen": self.seen,
            "seconds": self.seconds,
        }

    @classmethod
    def from_state(cls, d: dict | None, device: torch.device) -> EpochSums:
        if not d:
            return cls()
        sums = d.get("sums")
        return cls(list(d["names"]), sums.to(device) if sums is not None else None, int(d["seen"]), float(d["seconds"]))

    def means(self) -> dict[str, float]:
        if self.sums is None:
            return {}
        return {n: v / max(self.seen, 1) for n, v in zip(self.names, self.sums.tolist())}


@dataclass
class EpochOutcome:
    stats: dict[str, float]  # loss terms, samples_per_s, seconds, samples (only when the epoch is complete)
    batches_done: int
    stopped: bool
    carry: EpochSums


def train_step(
    model: nn.Module,
    criterion: Callable,
    batch: dict[str, torch.Tensor],
    optimizer: torch.optim.Optimizer,
    scaler: torch.amp.GradScaler,
    s: StepSettings,
) -> dict[str, torch.Tensor]:
    """Forward, loss, backward, clip, optimiser step; one path whether the scaler is enabled or not."""
    x = to_model_input(batch, s.device)
    if s.channels_last:
        x = x.contiguous(memory_format=torch.channels_last)
    targets = {k: batch[k].to(s.device, non_blocking=True) for k in TARGETS}
    with torch.autocast(s.device.type, dtype=s.amp_dtype or torch.bfloat16, enabled=s.amp_dtype is not None):
        out = model(x)
    terms = criterion(out, targets)
    optimizer.zero_grad(set_to_none=True)
    scaler.scale(terms["total"]).backward()
    scaler.unscale_(optimizer)
    nn.utils.clip_grad_norm_(model.parameters(), s.grad_clip)
    scaler.step(optimizer)
    scaler.update()
    return terms


def _all_finite(model: nn.Module) -> bool:
    """Every floating-point weight and buffer finite (one synchronisation)."""
    flags = [t.detach().isfinite().all() for t in model.state_dict().values() if t.is_floating_point()]
    return bool(torch.stack(flags).all()) if flags else True


def _first_nonfinite(rows: torch.Tensor, names: list[str], first_step: int) -> NonFinite | None:
    """The earliest (step, term) of ``rows`` (steps × terms, on the CPU) that is not finite."""
    bad = (~torch.isfinite(rows)).nonzero()
    if not len(bad):
        return None
    i, j = (int(v) for v in bad[0])
    name = "loss" if names[j] == "total" else f"loss term {names[j]!r}"
    return NonFinite(first_step + i, f"{name} is {float(rows[i, j])}")


def train_one_epoch(
    model: nn.Module,
    criterion: Callable,
    loader: Iterable,
    optimizer: torch.optim.Optimizer,
    scheduler: torch.optim.lr_scheduler.LRScheduler,
    scaler: torch.amp.GradScaler,
    settings: StepSettings,
    *,
    batches_total: int,
    start: int = 0,
    carry: EpochSums | None = None,
    on_step: StepCallback | None = None,
    should_stop: Callable[[], bool] = lambda: False,
) -> EpochOutcome:
    """Steps ``start + 1 … batches_total`` of an epoch (``loader`` yields exactly those), or fewer when
    ``should_stop()`` turns true between steps (or ``on_step`` raises KeyboardInterrupt after one).

    Raises :class:`NonFinite` at the synchronisation after a non-finite loss term or weight.
    """
    model.train()
    acc = carry or EpochSums()
    done, t0, seconds_before = start, time.perf_counter(), acc.seconds
    pending: list[torch.Tensor] = []  # loss-term rows since the last synchronisation
    info = {"loss": float("nan"), "samples_per_s": 0.0}
    stopped = False
    seen_here = 0

    def synchronise() -> None:
        nonlocal pending
        if pending:
            rows = torch.stack(pending).cpu()  # the one device → host transfer of the interval
            problem = _first_nonfinite(rows, acc.names, done - len(pending) + 1)
            if problem:
                raise problem
            pending = []
        if not _all_finite(model):
            bad = nonfinite_tensors(model.state_dict())
            raise NonFinite(done, f"weight {bad[0]} is not finite" + (f" (and {len(bad) - 1} more)" if len(bad) > 1 else ""))
        info["loss"] = acc.means().get("total", float("nan"))

    batches = iter(loader)
    while done < batches_total:
        if should_stop():
            stopped = True
            break
        batch = next(batches, None)
        if batch is None:
            break
        terms = train_step(model, criterion, batch, optimizer, scaler, settings)
        scheduler.step()
        if not acc.names:
            acc.names = list(terms)
        row = torch.stack([terms[k].detach().double() for k in acc.names])
        n = len(batch[TARGETS[0]])
        acc.sums = row * n if acc.sums is None else acc.sums + row * n
        pending.append(row)
        acc.seen += n
        seen_here += n
        done += 1
        if done % settings.log_every == 0:
            synchronise()
        if on_step:
            info["samples_per_s"] = seen_here / max(time.perf_counter() - t0, 1e-9)
            try:
                on_step(done, batches_total, dict(info))
            except KeyboardInterrupt:  # a caller's stop after a whole step
                stopped = True
                break
    synchronise()
    acc.seconds = seconds_before + time.perf_counter() - t0
    stats: dict[str, float] = {}
    if not stopped:
        stats = {f"loss_{k}" if k != "total" else "loss": v for k, v in acc.means().items()}
        stats.update(samples_per_s=acc.seen / max(acc.seconds, 1e-9), seconds=acc.seconds, samples=float(acc.seen))
    return EpochOutcome(stats, done, stopped, acc)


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
