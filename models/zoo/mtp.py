"""Multimodal regression baselines on the shared baseline head (SPEC §6): MTP and MultiPath.

    x ─ PixorFPN ─┬─ p4 ─ Trunk ─ RoadHead → road logits (B, 1, h, w)
                  └─ c5 ─ RegressionPath → (B, 1024) ─ FC 1024 → 4096 → M·(T·2) + M

MTP regresses M trajectories in metres plus mode logits. MultiPath is MTP whose regressions are
offsets from K k-means anchors fit on the training ground truth (kept as a buffer in the checkpoint);
its ``gmm`` loss adds a per-waypoint log σ (the original paper's Gaussian-mixture NLL).
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from topotraj.models.config import Config
from topotraj.toolkit.errors import ConfigError
from topotraj.toolkit.grid import BevGrid
from topotraj.toolkit.labels.samples import LabelParams

from .anchors import FitData, kmeans_anchors
from .backbone import PixorFPN, backbone_from_config
from .heads import RegressionPath, RoadHead, Trunk, mlp
from .losses import MTPCriterion


class BaselineBody(nn.Module):
    """Backbone + trunk + road head + regression path, shared by MTP, MultiPath and CoverNet."""

    def __init__(self, backbone: PixorFPN, trunk_depth: int, trunk_relu: bool, regression_widths: tuple[int, ...]):
        super().__init__()
        self.backbone = backbone
        self.trunk = Trunk(backbone.out_channels, trunk_depth, trunk_relu)
        self.road_head = RoadHead(backbone.out_channels)
        self.regression = RegressionPath(backbone.c5_channels, regression_widths)

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        p4, c5 = self.backbone(x)
        return self.regression(c5), self.road_head(self.trunk(p4))  # (B, F), (B, 1, h, w)


class MTP(nn.Module):
    """Forward: ``traj`` (B, M, T, 2) metres, ``logits`` (B, M), ``road_logits``; with anchors (MultiPath)
    ``traj`` = anchors + regressed offsets; with ``log_sigma`` also (B, M, T, 2)."""

    def __init__(
        self,
        body: BaselineBody,
        modes: int = 3,
        waypoints: int = 10,
        hidden: int = 4096,
        anchors: torch.Tensor | None = None,
        log_sigma: bool = False,
    ):
        super().__init__()
        self.body = body
        self.num_modes, self.waypoints, self.with_sigma = modes, waypoints, log_sigma
        per_mode = waypoints * 2 * (2 if log_sigma else 1)
        self.head = mlp([body.regression.out_channels, hidden, modes * per_mode + modes])
        if anchors is not None:
            if tuple(anchors.shape) != (modes, waypoints, 2):
                raise ValueError(f"anchors must be ({modes}, {waypoints}, 2), got {tuple(anchors.shape)}")
            self.register_buffer("anchors", anchors.float())
        else:
            self.anchors = None

    def forward(self, x: torch.Tensor) -> dict[str, torch.Tensor]:
        feat, road = self.body(x)
        out = self.head(feat).float()  # (B, M·per_mode + M)
        b, m, t = len(out), self.num_modes, self.waypoints
        logits = out[:, -m:]
        reg = out[:, :-m].view(b, m, -1, t, 2)  # (B, M, 1|2, T, 2)
        traj = reg[:, :, 0]
        if self.anchors is not None:
            traj = traj + self.anchors
        res = {"traj": traj, "logits": logits, "road_logits": road}
        if self.with_sigma:
            res["log_sigma"] = reg[:, :, 1].clamp(-6.0, 6.0)
        return res

    def modes(self, out: dict) -> tuple[torch.Tensor, torch.Tensor]:
        return out["traj"], torch.softmax(out["logits"], dim=-1)


def baseline_body(cfg: Config, params: LabelParams) -> BaselineBody:
    """The config's baseline body (MTP, MultiPath and CoverNet start from it)."""
    m = cfg.model
    return BaselineBody(backbone_from_config(cfg, params.target_scale), m.trunk_depth, m.trunk_relu, tuple(m.regression_widths))


def build_mtp(cfg: Config, grid: BevGrid, params: LabelParams, buffers: dict) -> tuple[MTP, MTPCriterion]:
    """The registry's builder of ``mtp``."""
    m = cfg.model
    return MTP(baseline_body(cfg, params), m.modes, params.num_future, m.fc_hidden), MTPCriterion(cfg.loss, m.mtp_angle_deg)


def fit_anchors(cfg: Config, params: LabelParams, fit: FitData | None) -> tuple[dict[str, np.ndarray], str]:
    """MultiPath's k-means anchors (M, T, 2) of the training ground truth."""
    if fit is None:
        raise ConfigError("multipath fits its anchors on the training ground truth; pass training data")
    return {"anchors": kmeans_anchors(fit.future, cfg.model.modes, fit.seed)}, ""


def build_multipath(cfg: Config, grid: BevGrid, params: LabelParams, buffers: dict) -> tuple[MTP, MTPCriterion]:
    """The registry's builder of ``multipath``: MTP on the fitted ``anchors`` buffer."""
    m = cfg.model
    if "anchors" not in buffers:
        raise ConfigError("multipath needs its k-means anchors (fit_buffers) or a checkpoint that holds them")
    anchors = torch.as_tensor(buffers["anchors"], dtype=torch.float32)
    gmm = m.multipath_loss == "gmm"
    model = MTP(baseline_body(cfg, params), m.modes, params.num_future, m.fc_hidden, anchors=anchors, log_sigma=gmm)
    crit = MTPCriterion(cfg.loss, m.mtp_angle_deg, assign="anchor" if gmm else "angle", nll=gmm, anchors=model.anchors)
    return model, crit
