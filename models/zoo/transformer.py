"""The waypoint transformer (SPEC §5): DETR's encoder–decoder with post-norm layers, position
embeddings added to the queries and keys of every attention, learned queries, a zero decoder input
and no final norm. Sequences are short (10 waypoint tokens), so this is cheap at any grid size."""

from __future__ import annotations

import torch
from torch import nn


def _with_pos(x: torch.Tensor, pos: torch.Tensor | None) -> torch.Tensor:
    return x if pos is None else x + pos


class EncoderLayer(nn.Module):
    def __init__(self, d_model: int, heads: int, ff: int, dropout: float):
        super().__init__()
        self.attn = nn.MultiheadAttention(d_model, heads, dropout=dropout, batch_first=True)
        self.ff = nn.Sequential(nn.Linear(d_model, ff), nn.ReLU(inplace=True), nn.Dropout(dropout), nn.Linear(ff, d_model))
        self.norm1, self.norm2 = nn.LayerNorm(d_model), nn.LayerNorm(d_model)
        self.drop1, self.drop2 = nn.Dropout(dropout), nn.Dropout(dropout)

    def forward(self, src: torch.Tensor, pos: torch.Tensor | None) -> torch.Tensor:
        q = k = _with_pos(src, pos)
        src = self.norm1(src + self.drop1(self.attn(q, k, src, need_weights=False)[0]))
        return self.norm2(src + self.drop2(self.ff(src)))


class DecoderLayer(nn.Module):
    def __init__(self, d_model: int, heads: int, ff: int, dropout: float):
        super().__init__()
        self.self_attn = nn.MultiheadAttention(d_model, heads, dropout=dropout, batch_first=True)
        self.cross_attn = nn.MultiheadAttention(d_model, heads, dropout=dropout, batch_first=True)
        self.ff = nn.Sequential(nn.Linear(d_model, ff), nn.ReLU(inplace=True), nn.Dropout(dropout), nn.Linear(ff, d_model))
        self.norm1, self.norm2, self.norm3 = nn.LayerNorm(d_model), nn.LayerNorm(d_model), nn.LayerNorm(d_model)
        self.drop1, self.drop2, self.drop3 = nn.Dropout(dropout), nn.Dropout(dropout), nn.Dropout(dropout)

    def forward(self, tgt: torch.Tensor, memory: torch.Tensor, pos: torch.Tensor | None, query_pos: torch.Tensor) -> torch.Tensor:
        q = k = tgt + query_pos
        tgt = self.norm1(tgt + self.drop1(self.self_attn(q, k, tgt, need_weights=False)[0]))
        attn = self.cross_attn(tgt + query_pos, _with_pos(memory, pos), memory, need_weights=False)[0]
        tgt = self.norm2(tgt + self.drop2(attn))
        return self.norm3(tgt + self.drop3(self.ff(tgt)))


class WaypointTransformer(nn.Module):
    """Tokens (B, T, d) with optional position embeddings (B, T, d) → (B, T, d).

    ``decoder_layers = 0`` is ablation T3: the encoder output is the result.
    """

    def __init__(
        self,
        d_model: int = 64,
        heads: int = 8,
        ff: int = 128,
        dropout: float = 0.1,
        encoder_layers: int = 6,
        decoder_layers: int = 6,
        queries: int = 10,
    ):
        super().__init__()
        self.encoder = nn.ModuleList(EncoderLayer(d_model, heads, ff, dropout) for _ in range(encoder_layers))
        self.decoder = nn.ModuleList(DecoderLayer(d_model, heads, ff, dropout) for _ in range(decoder_layers))
        self.query_embed = nn.Embedding(queries, d_model) if decoder_layers else None
        self._reset_parameters()

    def _reset_parameters(self) -> None:
        for p in self.parameters():  # as DETR: Xavier on every matrix
            if p.dim() > 1:
                nn.init.xavier_uniform_(p)

    def forward(self, src: torch.Tensor, pos: torch.Tensor | None) -> torch.Tensor:
        memory = src
        for layer in self.encoder:
            memory = layer(memory, pos)
        if self.query_embed is None:
            return memory  # (B, T, d)
        query_pos = self.query_embed.weight.unsqueeze(0).expand(src.shape[0], -1, -1)
        tgt = torch.zeros_like(query_pos)
        for layer in self.decoder:
            tgt = layer(tgt, memory, pos, query_pos)
        return tgt  # (B, T, d), no final norm
