"""Normalised (u, v) ↔ ego metres in torch, through the store's grid (the torch twin of ``BevGrid.denormalise``)."""

from __future__ import annotations

import torch

from topotraj.toolkit.grid import BevGrid


def uv_to_metres(uv: torch.Tensor, grid: BevGrid) -> torch.Tensor:
    """(..., 2) normalised (u, v) → (..., 2) ego metres: x = u·Wm + xmin, y = ymax − v·Hm (SPEC §4)."""
    x = uv[..., 0] * (grid.x_max_m - grid.x_min_m) + grid.x_min_m
    y = grid.y_max_m - uv[..., 1] * (grid.y_max_m - grid.y_min_m)
    return torch.stack([x, y], dim=-1)


def heatmap_argmax_uv(heat: torch.Tensor) -> torch.Tensor:
    """(B, T, h, w) heatmaps → (B, T, 2) normalised (u, v) of each channel's most probable cell centre."""
    b, t, h, w = heat.shape
    idx = heat.flatten(2).argmax(dim=-1)  # (B, T)
    row = torch.div(idx, w, rounding_mode="floor").float()
    col = (idx % w).float()
    return torch.stack([(col + 0.5) / w, (row + 0.5) / h], dim=-1)
