"""SPEC §7 optimiser and schedule: Adam with decoupled weight decay, one-cycle learning rate and β1.

Per iteration: lr rises from peak/div_factor to peak over ``pct_start`` of the steps (cosine), then
falls by cosine to peak/(div_factor·final_div_factor) (= peak/1e5 with the reference values); β1 cycles
0.95 → 0.85 → 0.95 in step. torch's ``OneCycleLR`` implements exactly this (``cycle_momentum`` drives
Adam's β1), so it is used rather than re-derived.
"""

from __future__ import annotations

import torch
from torch import nn

from topotraj.models.config import TrainConfig


def build_optimizer(model: nn.Module, cfg: TrainConfig) -> torch.optim.AdamW:
    return torch.optim.AdamW(
        model.parameters(), lr=cfg.lr / cfg.div_factor, betas=(cfg.beta1_max, cfg.beta2), weight_decay=cfg.weight_decay
    )


def build_scheduler(
    optimizer: torch.optim.Optimizer, cfg: TrainConfig, steps_per_epoch: int
) -> torch.optim.lr_scheduler.OneCycleLR:
    return torch.optim.lr_scheduler.OneCycleLR(
        optimizer,
        max_lr=cfg.lr,
        total_steps=max(1, cfg.epochs * steps_per_epoch),
        pct_start=cfg.pct_start,
        anneal_strategy="cos",
        cycle_momentum=True,
        base_momentum=cfg.beta1_min,
        max_momentum=cfg.beta1_max,
        div_factor=cfg.div_factor,
        final_div_factor=cfg.final_div_factor,
    )
