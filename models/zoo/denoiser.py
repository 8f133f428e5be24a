"""The conditional trajectory denoiser of the generative models and the BEV condition it reads.

    p4 (B, C, h, w) ⊕ sigmoid(road) ⊕ route mask ─ 3×3 s2 conv ─ pool 12×16 ─ + pos(cell centre) → memory (B, L, d)
    c5 ─ RegressionPath ─ Linear → global (B, d)
    x_t (B, K, T, 2), τ (B, K) ─ Linear(x_t ⊕ Fourier(uv_t)) + waypoint index ─ N × [self-attn within a sample,
        cross-attn to the memory, MLP], each adaLN-modulated by global + sinusoidal(τ) ─ Linear → (B, K, T, 2)

The K samples of one input share its memory: their T·K waypoint tokens attend to it as one query sequence (cross-
attention treats queries independently), so the memory is never copied K times; self-attention stays within a sample.
"""

from __future__ import annotations

import math
from typing import Sequence

import torch
from torch import nn
from torch.nn import functional as F

from .backbone import conv_bn
from .heads import RegressionPath

TOKEN_GRID = (12, 16)
"""Memory tokens (rows, cols) over the BEV: 4 × 4 m cells on the 48 × 64 m grid."""

FOURIER_BANDS = 6
"""Position features sin/cos(2^k·π·p), k < 6, of normalised grid coordinates p ∈ [0, 1]: down to ~1 m on 64 m."""


def sinusoidal(tau: torch.Tensor, dim: int) -> torch.Tensor:
    """Transformer-style embedding of a step τ ∈ [0, 1] (scaled by 1000 as DDPM's integer steps): (...) → (..., dim)."""
    half = dim // 2
    freqs = torch.exp(-math.log(10000.0) * torch.arange(half, device=tau.device, dtype=torch.float32) / half)
    args = tau.float()[..., None] * 1000.0 * freqs
    emb = torch.cat([torch.sin(args), torch.cos(args)], dim=-1)
    return F.pad(emb, (0, dim - 2 * half))


def fourier(p: torch.Tensor, bands: int = FOURIER_BANDS) -> torch.Tensor:
    """(..., 2) normalised positions → (..., 4·bands) sin/cos features."""
    freqs = (2.0 ** torch.arange(bands, device=p.device, dtype=torch.float32)) * math.pi
    args = (p.float()[..., None] * freqs).flatten(-2)  # (..., 2·bands)
    return torch.cat([torch.sin(args), torch.cos(args)], dim=-1)


def _zero_linear(cin: int, cout: int) -> nn.Linear:
    """A linear layer that starts at zero (adaLN-Zero's modulation)."""
    layer = nn.Linear(cin, cout)
    nn.init.zeros_(layer.weight)
    nn.init.zeros_(layer.bias)
    return layer


def modulate(x: torch.Tensor, shift: torch.Tensor, scale: torch.Tensor) -> torch.Tensor:
    return x * (1 + scale) + shift


class BevCondition(nn.Module):
    """Backbone outputs → memory tokens (B, L, d) (with their positions added) and a global vector (B, d)."""

    cells: torch.Tensor  # registered buffer (L, 2): the tokens' cell centres in grid coordinates (u, v)

    def __init__(self, channels: int, c5_channels: int, regression_widths: Sequence[int], d_model: int):
        super().__init__()
        self.proj = conv_bn(channels + 2, d_model, stride=2)
        self.pos = nn.Linear(4 * FOURIER_BANDS, d_model)
        self.global_path = RegressionPath(c5_channels, regression_widths)
        self.global_fc = nn.Linear(self.global_path.out_channels, d_model)
        gh, gw = TOKEN_GRID
        v, u = torch.meshgrid((torch.arange(gh) + 0.5) / gh, (torch.arange(gw) + 0.5) / gw, indexing="ij")
        self.register_buffer("cells", torch.stack([u, v], -1).reshape(-1, 2), persistent=False)  # (L, 2) (u, v)

    def forward(
        self, p4: torch.Tensor, road_logits: torch.Tensor, route: torch.Tensor, c5: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """p4 (B, C, h, w), road logits (B, 1, h, w), route mask (B, 1, H, W), c5 → memory (B, L, d), global (B, d)."""
        h, w = p4.shape[-2:]
        route_small = F.adaptive_avg_pool2d(route.to(p4.dtype), (h, w))
        f = self.proj(torch.cat([p4, torch.sigmoid(road_logits).to(p4.dtype), route_small], 1))
        f = F.adaptive_avg_pool2d(f, TOKEN_GRID).flatten(2).transpose(1, 2)  # (B, L, d)
        memory = f + self.pos(fourier(self.cells)).to(f.dtype)
        return memory, self.global_fc(self.global_path(c5))


class DenoiserLayer(nn.Module):
    """adaLN-Zero block (DiT): self-attention within a sample, cross-attention to the memory, MLP; each pre-normed,
    shifted/scaled by the condition and gated (gates start at zero, so each block starts as the identity)."""

    def __init__(self, d_model: int, heads: int, ff: int, dropout: float):
        super().__init__()
        self.norms = nn.ModuleList(nn.LayerNorm(d_model, elementwise_affine=False) for _ in range(3))
        self.self_attn = nn.MultiheadAttention(d_model, heads, dropout=dropout, batch_first=True)
        self.cross_attn = nn.MultiheadAttention(d_model, heads, dropout=dropout, batch_first=True)
        self.ff = nn.Sequential(nn.Linear(d_model, ff), nn.GELU(), nn.Linear(ff, d_model))
        self.mod = nn.Sequential(nn.SiLU(), _zero_linear(d_model, 9 * d_model))

    def forward(self, h: torch.Tensor, c: torch.Tensor, memory: torch.Tensor) -> torch.Tensor:
        """h (B, K, T, d), c (B, K, d), memory (B, L, d) → (B, K, T, d)."""
        b, k, t, d = h.shape
        s1, c1, g1, s2, c2, g2, s3, c3, g3 = self.mod(c)[:, :, None].chunk(9, dim=-1)
        y = modulate(self.norms[0](h), s1, c1).reshape(b * k, t, d)
        h = h + g1 * self.self_attn(y, y, y, need_weights=False)[0].view(b, k, t, d)
        y = modulate(self.norms[1](h), s2, c2).reshape(b, k * t, d)
        h = h + g2 * self.cross_attn(y, memory, memory, need_weights=False)[0].view(b, k, t, d)
        return h + g3 * self.ff(modulate(self.norms[2](h), s3, c3))


class TrajectoryDenoiser(nn.Module):
    """(x_t, τ, positions, memory, global) → ε or velocity (B, K, T, 2); see the module docstring."""

    def __init__(self, waypoints: int, d_model: int = 64, heads: int = 8, ff: int = 128, dropout: float = 0.0, layers: int = 2):
        super().__init__()
        self.d_model = d_model
        self.inp = nn.Linear(2 + 4 * FOURIER_BANDS, d_model)
        self.index = nn.Parameter(torch.randn(waypoints, d_model) * 0.02)
        self.time = nn.Sequential(nn.Linear(d_model, d_model), nn.SiLU(), nn.Linear(d_model, d_model))
        self.layers = nn.ModuleList(DenoiserLayer(d_model, heads, ff, dropout) for _ in range(layers))
        self.norm = nn.LayerNorm(d_model, elementwise_affine=False)
        self.final_mod = nn.Sequential(nn.SiLU(), _zero_linear(d_model, 2 * d_model))
        self.out = nn.Linear(d_model, 2)

    def forward(
        self, x: torch.Tensor, tau: torch.Tensor, uv: torch.Tensor, memory: torch.Tensor, global_: torch.Tensor
    ) -> torch.Tensor:
        """x (B, K, T, 2) whitened, τ (B, K), uv (B, K, T, 2) the same points in grid coordinates,
        memory (B, L, d), global (B, d) → (B, K, T, 2)."""
        memory, global_ = memory.float(), global_.float()
        h = self.inp(torch.cat([x.float(), fourier(uv)], -1)) + self.index
        c = global_[:, None] + self.time(sinusoidal(tau, self.d_model))  # (B, K, d)
        for layer in self.layers:
            h = layer(h, c, memory)
        shift, scale = self.final_mod(c)[:, :, None].chunk(2, dim=-1)
        return self.out(modulate(self.norm(h), shift, scale))
