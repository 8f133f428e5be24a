"""CoverNet (SPEC §6): classification over a fixed trajectory set on the shared baseline head.

The set (S, T, 2) — built greedily from the training ground truth or loaded from a file — is a buffer
saved with the model. The prediction is the set itself ranked by the class probabilities; the
``top`` most probable members are returned as modes.
"""

from __future__ import annotations

import torch
from torch import nn

from .heads import mlp
from .mtp import BaselineBody


class CoverNet(nn.Module):
    trajset: torch.Tensor  # registered buffer (S, T, 2) metres

    def __init__(self, body: BaselineBody, trajset: torch.Tensor, hidden: int = 4096, top: int = 5):
        super().__init__()
        self.body = body
        self.register_buffer("trajset", trajset.float())  # (S, T, 2) metres
        self.head = mlp([body.regression.out_channels, hidden, len(trajset)])
        self.top = min(top, len(trajset))

    def forward(self, x: torch.Tensor) -> dict[str, torch.Tensor]:
        feat, road = self.body(x)
        return {"logits": self.head(feat).float(), "road_logits": road}  # (B, S), (B, 1, h, w)

    def modes(self, out: dict) -> tuple[torch.Tensor, torch.Tensor]:
        probs = torch.softmax(out["logits"], dim=-1)
        p, idx = probs.topk(self.top, dim=-1)  # (B, top)
        return self.trajset[idx], p  # (B, top, T, 2), (B, top)
