"""The paper's model (SPEC §5) with the ablation switches of paper Table 1.

    x (B, 4, H, W) ─ PixorFPN ─ p4 (B, C, h, w) ─ Trunk ─┬─ PositionEncoder → heatmaps (B, T, h, w) → pos tokens
                                 │                        └─ RoadHead → road logits (B, 1, h, w)
                                 └──────────── FeatureEncoder(p4, road) → feature tokens
    TokenMLP(feature), TokenMLP(pos) → WaypointTransformer → Linear(d, 2) → (u, v) per waypoint → metres

Switches: ``road`` (T1/T0 drop it), ``position`` (T2/T0 drop it), ``decoder_layers = 0`` (T3) and
``heatmap_only`` (waypoint = per-channel argmax of the heatmaps, no transformer).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from topotraj.models.config import Config, ModelConfig
from topotraj.toolkit.grid import BevGrid
from topotraj.toolkit.labels.samples import LabelParams

from .backbone import PixorFPN, backbone_from_config
from .grid_decode import heatmap_argmax_uv, uv_to_metres
from .heads import RoadHead, Trunk
from .losses import TopoTrajCriterion
from .transformer import WaypointTransformer
from .waypoint_encoder import FeatureEncoder, PositionEncoder, TokenMLP, token_grid


@dataclass(frozen=True)
class Ablation:
    """Which parts of the paper model are present."""

    road: bool = True
    position: bool = True
    decoder: bool = True
    heatmap_only: bool = False


class TopoTrajNet(nn.Module):
    """Forward returns a dict: ``uv`` (B, T, 2) normalised waypoints; ``heatmap`` (B, T, h, w) softmaxed
    (or None without the position encoder); ``road_logits`` (B, 1, h, w) (or None without road seg)."""

    def __init__(
        self,
        backbone: PixorFPN,
        grid: BevGrid,
        feature_shape: tuple[int, int],
        waypoints: int = 10,
        ablation: Ablation = Ablation(),
        widths: ModelConfig = ModelConfig(),
    ):
        """``widths``: the trunk, token MLP and transformer settings (``trunk_depth``, ``trunk_relu``,
        ``token_hidden``, ``d_model``, ``heads``, ``ff``, ``dropout``, ``encoder_layers``, ``decoder_layers``)."""
        super().__init__()
        self.grid = grid
        self.ablation = ablation
        c = backbone.out_channels
        self.backbone = backbone
        m = widths
        self.trunk = Trunk(c, m.trunk_depth, m.trunk_relu)
        self.road_head = RoadHead(c) if ablation.road else None
        self.position = PositionEncoder(c, waypoints) if (ablation.position or ablation.heatmap_only) else None
        if ablation.heatmap_only:
            self.features = self.feature_mlp = self.position_mlp = self.transformer = self.out = None
            return
        th, tw = token_grid(*feature_shape)
        self.features = FeatureEncoder(c, waypoints, road=ablation.road)
        hidden = tuple(m.token_hidden)
        self.feature_mlp = TokenMLP(th * tw, hidden, m.d_model)
        self.position_mlp = TokenMLP(th * tw, hidden, m.d_model) if ablation.position else None
        self.transformer = WaypointTransformer(
            m.d_model, m.heads, m.ff, m.dropout, m.encoder_layers, m.decoder_layers if ablation.decoder else 0, waypoints
        )
        self.out = nn.Linear(m.d_model, 2)

    def forward(self, x: torch.Tensor) -> dict[str, torch.Tensor | None]:
        p4, _ = self.backbone(x)  # (B, C, h, w)
        trunk = self.trunk(p4)
        road = self.road_head(trunk) if self.road_head is not None else None
        heat, pos_tokens = self.position(trunk) if self.position is not None else (None, None)
        if self.ablation.heatmap_only:
            assert heat is not None  # heatmap_only always has the position encoder
            return {"uv": heatmap_argmax_uv(heat), "heatmap": heat, "road_logits": road}
        # built in __init__ for every ablation but heatmap_only
        assert self.features is not None and self.feature_mlp is not None
        assert self.transformer is not None and self.out is not None
        src = self.feature_mlp(self.features(p4, road))  # (B, T, d)
        pos = self.position_mlp(pos_tokens) if self.position_mlp is not None else None
        uv = self.out(self.transformer(src, pos))  # (B, T, 2)
        return {"uv": uv.float(), "heatmap": heat, "road_logits": road}

    def modes(self, out: dict) -> tuple[torch.Tensor, torch.Tensor]:
        """One mode in ego metres (B, 1, T, 2) with probability 1 (B, 1)."""
        xy = uv_to_metres(out["uv"].float(), self.grid)
        return xy.unsqueeze(1), torch.ones(xy.shape[0], 1, device=xy.device)


def build_topotraj(
    cfg: Config, grid: BevGrid, params: LabelParams, buffers: dict, **parts: bool
) -> tuple[TopoTrajNet, TopoTrajCriterion]:
    """The registry's builder of the paper model and its Table 1 ablations; ``parts``: :class:`Ablation` fields
    (the registry entry's options)."""
    ab = Ablation(**parts)
    model = TopoTrajNet(
        backbone_from_config(cfg, params.target_scale),
        grid,
        grid.scaled_shape(params.target_scale),
        params.num_future,
        ab,
        cfg.model,
    )
    return model, TopoTrajCriterion(cfg.loss, waypoint=not ab.heatmap_only)
