"""Waypoint tokens (SPEC §5): the position encoder (heatmaps by spatial softmax), the feature encoder
(p4 and the road mask), and the pointwise token MLPs that bring 1900-value tokens down to d_model."""

from __future__ import annotations

from typing import Sequence

import torch
from torch import nn


def token_grid(h: int, w: int) -> tuple[int, int]:
    """Size of a 3×3 stride-2 conv's output over an (h, w) map: 75×100 → 38×50 (tokens of 1900 values)."""
    return (h + 1) // 2, (w + 1) // 2


def spatial_softmax(logits: torch.Tensor) -> torch.Tensor:
    """Softmax over the cells of each channel: (B, T, h, w) → (B, T, h, w), each map sums to 1."""
    b, t, h, w = logits.shape
    return torch.softmax(logits.float().flatten(2), dim=-1).view(b, t, h, w)


class PositionEncoder(nn.Module):
    """3×3 conv C→T on the trunk, spatial softmax → heatmaps; a depthwise 3×3 stride-2 conv → T tokens."""

    def __init__(self, channels: int, waypoints: int = 10):
        super().__init__()
        self.heatmap = nn.Conv2d(channels, waypoints, 3, padding=1)
        self.down = nn.Conv2d(waypoints, waypoints, 3, stride=2, padding=1, groups=waypoints)

    def forward(self, trunk: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        heat = spatial_softmax(self.heatmap(trunk))  # (B, T, h, w)
        tokens = self.down(heat.to(trunk.dtype)).flatten(2)  # (B, T, h2·w2)
        return heat, tokens


class FeatureEncoder(nn.Module):
    """Branch 1: 3×3 stride-2 conv C→T on p4. Branch 2 (with the road head): 3×3 stride-2 conv 1→T on
    the sigmoid road mask. The branches are summed into T tokens of h2·w2 values."""

    def __init__(self, channels: int, waypoints: int = 10, road: bool = True):
        super().__init__()
        self.from_p4 = nn.Conv2d(channels, waypoints, 3, stride=2, padding=1)
        self.from_road = nn.Conv2d(1, waypoints, 3, stride=2, padding=1) if road else None

    def forward(self, p4: torch.Tensor, road_logits: torch.Tensor | None) -> torch.Tensor:
        x = self.from_p4(p4)  # (B, T, h2, w2)
        if self.from_road is not None and road_logits is not None:
            x = x + self.from_road(torch.sigmoid(road_logits))
        return x.flatten(2)  # (B, T, h2·w2)


class TokenMLP(nn.Module):
    """Pointwise (per token) MLP L → hidden… → d_model with BN + ReLU between (paper 1900 → 256 → 128 → 64)."""

    def __init__(self, in_features: int, hidden: Sequence[int] = (256, 128), out_features: int = 64):
        super().__init__()
        sizes = [in_features, *hidden, out_features]
        layers: list[nn.Module] = []
        for i in range(len(sizes) - 1):
            layers.append(nn.Conv1d(sizes[i], sizes[i + 1], 1))
            if i < len(sizes) - 2:
                layers += [nn.BatchNorm1d(sizes[i + 1]), nn.ReLU(inplace=True)]
        self.body = nn.Sequential(*layers)

    def forward(self, tokens: torch.Tensor) -> torch.Tensor:
        # (B, T, L) → channels-first (B, L, T) for the pointwise convs → (B, T, d_model)
        return self.body(tokens.transpose(1, 2)).transpose(1, 2)
