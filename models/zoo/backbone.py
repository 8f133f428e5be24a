"""PIXOR-style backbone: a two-conv stem, four ResNet bottleneck stages and a top-down FPN (SPEC §5).

On the paper grid (input 4 × 300 × 400, stem stride 1) the stages give c2 96×150×200, c3 192×75×100,
c4 256×38×50, c5 384×19×25, and the FPN merges c5 → c4 → c3 into **p4: 96 × 75 × 100** (stride 4).
The `lite` profile uses a stride-4 stem (space-to-depth ×2, a stride-2 conv) and a five-level FPN that reaches down to
the stem, so its head level sits at the same stride 4 of the BEV grid (what the 1/4-scale targets
need) while nothing but one 16-channel conv runs above 1/4 resolution.
"""

from __future__ import annotations

from typing import Sequence

import torch
from torch import nn
from torch.nn import functional as F

from topotraj.models.config import Config
from topotraj.toolkit.errors import ConfigError

EXPANSION = 4


def conv_bn(cin: int, cout: int, k: int = 3, stride: int = 1, relu: bool = True) -> nn.Sequential:
    """k×k conv (no bias) + BN (+ ReLU)."""
    layers: list[nn.Module] = [nn.Conv2d(cin, cout, k, stride, k // 2, bias=False), nn.BatchNorm2d(cout)]
    if relu:
        layers.append(nn.ReLU(inplace=True))
    return nn.Sequential(*layers)


class Bottleneck(nn.Module):
    """ResNet bottleneck: 1×1 (planes) → 3×3 stride s (planes) → 1×1 (4·planes), projection shortcut when needed."""

    def __init__(self, cin: int, planes: int, stride: int = 1):
        super().__init__()
        cout = planes * EXPANSION
        self.conv1 = nn.Conv2d(cin, planes, 1, bias=False)
        self.bn1 = nn.BatchNorm2d(planes)
        self.conv2 = nn.Conv2d(planes, planes, 3, stride, 1, bias=False)
        self.bn2 = nn.BatchNorm2d(planes)
        self.conv3 = nn.Conv2d(planes, cout, 1, bias=False)
        self.bn3 = nn.BatchNorm2d(cout)
        self.shortcut: nn.Module = nn.Identity()
        if stride != 1 or cin != cout:
            self.shortcut = nn.Sequential(nn.Conv2d(cin, cout, 1, stride, bias=False), nn.BatchNorm2d(cout))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = F.relu(self.bn1(self.conv1(x)), inplace=True)
        y = F.relu(self.bn2(self.conv2(y)), inplace=True)
        y = self.bn3(self.conv3(y))
        return F.relu(y + self.shortcut(x), inplace=True)


def stage(cin: int, planes: int, blocks: int) -> nn.Sequential:
    """``blocks`` bottlenecks, the first with stride 2 and a 1×1 stride-2 projection."""
    layers = [Bottleneck(cin, planes, stride=2)]
    layers += [Bottleneck(planes * EXPANSION, planes) for _ in range(blocks - 1)]
    return nn.Sequential(*layers)


class PixorFPN(nn.Module):
    """Stem + bottleneck stages c2..c5 + FPN; ``forward`` returns (p, c5).

    Args:
        in_channels: input planes (4: BEV ⊕ route mask; + 1 with the past channel, + 3 per history frame).
        stem_channels: width of the two 3×3 stem convs (paper 32).
        stem_stride: 1 (paper), 2 (first stem conv stride 2) or 4 (space-to-depth ×2, then a stride-2 conv; `lite`).
        blocks: bottlenecks per stage (paper [3, 6, 6, 3]).
        planes: bottleneck planes per stage (paper [24, 48, 64, 96]; outputs are 4× these).
        fpn_channels: FPN widths from the top (c5) down; its length picks how far down the FPN goes
            (paper [196, 128, 96]: c5, c4, c3 → p4 at c3's resolution; 5 levels reach the stem).
    """

    def __init__(
        self,
        in_channels: int = 4,
        stem_channels: int = 32,
        stem_stride: int = 1,
        blocks: Sequence[int] = (3, 6, 6, 3),
        planes: Sequence[int] = (24, 48, 64, 96),
        fpn_channels: Sequence[int] = (196, 128, 96),
    ):
        super().__init__()
        if len(blocks) != 4 or len(planes) != 4:
            raise ConfigError(f"model.blocks and model.planes need 4 stages each (got {list(blocks)}, {list(planes)})")
        if not 2 <= len(fpn_channels) <= 5:
            raise ConfigError(f"model.fpn_channels needs 2 to 5 levels from c5 down (got {list(fpn_channels)})")
        if stem_stride not in (1, 2, 4):
            raise ConfigError(f"model.stem_stride must be 1, 2 or 4 (got {stem_stride})")
        self.stem_stride = stem_stride
        if stem_stride == 4:
            # space-to-depth ×2 (lossless: each 2×2 block of cells becomes 4·C channels), then a stride-2
            # conv: nothing is computed or stored at 1/2 resolution, where a CPU is bound by memory traffic
            first: nn.Module = nn.Sequential(nn.PixelUnshuffle(2), conv_bn(4 * in_channels, stem_channels, stride=2))
        else:
            first = conv_bn(in_channels, stem_channels, stride=stem_stride)
        self.stem = nn.Sequential(first, conv_bn(stem_channels, stem_channels))
        stages, cin = [], stem_channels
        for b, p in zip(blocks, planes):
            stages.append(stage(cin, p, b))
            cin = p * EXPANSION
        self.stages = nn.ModuleList(stages)
        widths = [stem_channels] + [p * EXPANSION for p in planes]  # stem, c2..c5
        self.c5_channels = widths[-1]
        levels = len(fpn_channels)
        used = widths[::-1][:levels]  # c5, c4, (c3, (c2, (stem)))
        self.lateral = nn.ModuleList(nn.Conv2d(c, f, 1) for c, f in zip(used, fpn_channels))
        self.up = nn.ModuleList(
            nn.ConvTranspose2d(fpn_channels[i], fpn_channels[i + 1], 3, stride=2, padding=1) for i in range(levels - 1)
        )
        self.out_channels = fpn_channels[-1]
        self.levels = levels

    @property
    def stride(self) -> int:
        """Stride of the FPN output relative to the input raster."""
        return self.stem_stride * 2 ** (5 - self.levels)  # lowest level used: stem (5 levels) … c3 (3 levels)

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        x = self.stem(x)  # (B, stem, H/s, W/s)
        feats = [x]
        for st in self.stages:
            x = st(x)
            feats.append(x)  # stem (stride s), c2 (2s) … c5 (16s)
        top_down = feats[::-1][: self.levels]
        p = self.lateral[0](top_down[0])
        for i in range(1, self.levels):
            lat = self.lateral[i](top_down[i])
            # transposed conv ×2 sized to the lateral (the paper's output padding (0, 1) on its grid)
            p = self.up[i - 1](p, output_size=lat.shape[-2:]) + lat
        return p, feats[-1]  # p: (B, fpn[-1], H/4, W/4) at the target stride; c5: (B, 4·planes[3], ·, ·)


def check_stride(backbone: PixorFPN, target_scale: float, where: str = "the model config") -> None:
    """The head level must sit at the label rasters' resolution (1 / target_scale of the BEV grid)."""
    want = round(1.0 / target_scale)
    if backbone.stride != want:
        raise ConfigError(
            f"{where}: the FPN output has stride {backbone.stride} (stem_stride {backbone.stem_stride}, "
            f"{backbone.levels} FPN levels) but the stores' targets are at 1/{want} scale (target_scale {target_scale}); "
            f"use stem_stride 1, 2 or 4 with 3, 4 or 5 FPN levels"
        )


def input_channels(cfg: Config) -> int:
    """4 (BEV ⊕ route mask), one more with the past channel, 3 more per history frame (``models.data.to_model_input``)."""
    return 4 + int(cfg.model.past_channel) + 3 * cfg.model.history_frames


def backbone_from_config(cfg: Config, target_scale: float) -> PixorFPN:
    """The config's backbone, checked to land on the stores' target scale (what every builder starts from)."""
    m = cfg.model
    backbone = PixorFPN(input_channels(cfg), m.stem_channels, m.stem_stride, m.blocks, m.planes, m.fpn_channels)
    check_stride(backbone, target_scale, f"model {m.name} ({cfg.profile} profile)")
    return backbone
