"""Heads on the backbone's outputs: the shared trunk, the road head, the baselines' regression path (SPEC §5–6)."""

from __future__ import annotations

from typing import Sequence

import torch
from torch import nn

from .backbone import conv_bn


class Trunk(nn.Module):
    """``depth`` 3×3 convs C→C with BN on p4. The reference has no ReLU between them; ``relu`` adds them."""

    def __init__(self, channels: int, depth: int = 4, relu: bool = False):
        super().__init__()
        self.body = nn.Sequential(*[conv_bn(channels, channels, relu=relu) for _ in range(depth)])

    def forward(self, p: torch.Tensor) -> torch.Tensor:
        return self.body(p)  # (B, C, h, w)


class RoadHead(nn.Module):
    """3×3 conv C→1 on the trunk: road-mask logits (B, 1, h, w); sigmoid gives the mask."""

    def __init__(self, channels: int):
        super().__init__()
        self.conv = nn.Conv2d(channels, 1, 3, padding=1)

    def forward(self, trunk: torch.Tensor) -> torch.Tensor:
        return self.conv(trunk)


class RegressionPath(nn.Module):
    """The baselines' global feature from c5: two 3×3 stride-2 convs with BN (and ReLU), then a spatial mean.

    Paper widths 512 and 1024 → a (B, 1024) vector.
    """

    def __init__(self, c5_channels: int, widths: Sequence[int] = (512, 1024)):
        super().__init__()
        layers, cin = [], c5_channels
        for w in widths:
            layers.append(conv_bn(cin, w, stride=2))
            cin = w
        self.body = nn.Sequential(*layers)
        self.out_channels = cin

    def forward(self, c5: torch.Tensor) -> torch.Tensor:
        return self.body(c5).mean(dim=(2, 3))  # (B, widths[-1])


def mlp(sizes: Sequence[int]) -> nn.Sequential:
    """Fully connected layers with ReLU between (none after the last)."""
    layers: list[nn.Module] = []
    for i in range(len(sizes) - 1):
        layers.append(nn.Linear(sizes[i], sizes[i + 1]))
        if i < len(sizes) - 2:
            layers.append(nn.ReLU(inplace=True))
    return nn.Sequential(*layers)
