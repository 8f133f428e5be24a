"""The model zoo: ``build_model(cfg, …) -> (model, criterion)`` with an explicit branch per model name.

Every model's ``forward(x)`` takes (B, C, H, W) input (BEV ⊕ route mask [⊕ past]) and returns a dict;
``model.modes(out)`` turns it into ego-metre modes (B, K, T, 2) and probabilities (B, K), which
``models.predictor`` wraps in the toolkit's ``Prediction``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np
import torch
from torch import nn

from topotraj.models.config import MODEL_NAMES, Config
from topotraj.toolkit.errors import ConfigError
from topotraj.toolkit.grid import BevGrid
from topotraj.toolkit.labels.samples import LabelParams

from .anchors import greedy_trajectory_set, kmeans_anchors, match_waypoint_convention
from .backbone import PixorFPN, check_stride
from .covernet import CoverNet
from .generative import GENERATIVE, GenerativeCriterion, GenerativeTrajNet, fit_generative
from .losses import CoverNetCriterion, MTPCriterion, TopoTrajCriterion
from .mtp import MTP, BaselineBody
from .topotraj_net import ABLATIONS, TopoTrajNet

NEEDS_FIT = ("multipath", "covernet", *GENERATIVE)
"""Models whose fixed trajectories (anchors / set) are fit on the training ground truth before training."""


class ZooModel(Protocol):
    """What every zoo model has besides ``nn.Module``'s interface (torch types other attributes loosely)."""

    def modes(self, out: dict) -> tuple[torch.Tensor, torch.Tensor]:
        """Forward output → modes (B, K, T, 2) ego metres and probabilities (B, K)."""
        ...


@dataclass
class FitData:
    """What a model may be fit on before training: the training ground truth (N, T, 2) ego metres."""

    future: np.ndarray
    seed: int = 0


def input_channels(cfg: Config) -> int:
    return 5 if cfg.model.past_channel else 4


def build_backbone(cfg: Config) -> PixorFPN:
    m = cfg.model
    return PixorFPN(input_channels(cfg), m.stem_channels, m.stem_stride, m.blocks, m.planes, m.fpn_channels)


def fit_buffers(cfg: Config, params: LabelParams, fit: FitData | None) -> tuple[dict[str, np.ndarray], str]:
    """The anchors (MultiPath) or trajectory set (CoverNet) a new model starts from, and a note of what
    was changed in a loaded set ('' when nothing)."""
    name, m, t = cfg.model.name, cfg.model, params.num_future
    if name == "multipath":
        if fit is None:
            raise ConfigError("multipath fits its anchors on the training ground truth; pass training data")
        return {"anchors": kmeans_anchors(fit.future, m.modes, fit.seed)}, ""
    if name == "covernet":
        if m.covernet_trajset:
            try:
                loaded = np.load(m.covernet_trajset)
                trajset, note = match_waypoint_convention(loaded, params.include_current, t)
            except (OSError, ValueError) as e:
                raise ConfigError(f"model.covernet_trajset {m.covernet_trajset}: {e}") from None
            return {"trajset": trajset}, note
        if fit is None:
            raise ConfigError("covernet builds its trajectory set from the training ground truth; pass training data")
        return {"trajset": greedy_trajectory_set(fit.future, m.covernet_epsilon_m)}, ""
    if name in GENERATIVE:
        if fit is None:
            raise ConfigError(f"{name} fits its anchors and waypoint scale on the training ground truth; pass training data")
        return fit_generative(fit.future, m.anchors, fit.seed), ""
    return {}, ""


def build_model(cfg: Config, grid: BevGrid, params: LabelParams, buffers: dict[str, np.ndarray] | None = None):
    """(model, criterion) for ``cfg.model.name`` on the stores' grid and label parameters.

    ``buffers``: the fitted anchors / trajectory set (from :func:`fit_buffers`, or a checkpoint).
    """
    m, name = cfg.model, cfg.model.name
    if name not in MODEL_NAMES:
        raise ConfigError(f"unknown model {name!r}; choose one of {', '.join(MODEL_NAMES)}")
    buffers = buffers or {}
    w = cfg.loss
    backbone = build_backbone(cfg)
    check_stride(backbone, params.target_scale, f"model {name} ({cfg.profile} profile)")
    t = params.num_future
    feature_shape = grid.scaled_shape(params.target_scale)
    model: nn.Module
    if name in ABLATIONS:
        ab = ABLATIONS[name]
        model = TopoTrajNet(
            backbone,
            grid,
            feature_shape,
            t,
            ab,
            m.trunk_depth,
            m.trunk_relu,
            tuple(m.token_hidden),
            m.d_model,
            m.heads,
            m.ff,
            m.dropout,
            m.encoder_layers,
            m.decoder_layers,
        )
        return model, TopoTrajCriterion(w, waypoint=not ab.heatmap_only)
    if name in GENERATIVE:
        missing = [k for k in ("anchors", "traj_mean", "traj_std") if k not in buffers]
        if missing:
            raise ConfigError(f"{name} needs its fitted {', '.join(missing)} (fit_buffers) or a checkpoint that holds them")
        gen = GenerativeTrajNet(backbone, grid, t, GENERATIVE[name], buffers, m)
        return gen, GenerativeCriterion(gen, w)
    body = BaselineBody(backbone, m.trunk_depth, m.trunk_relu, tuple(m.regression_widths))
    if name == "mtp":
        return MTP(body, m.modes, t, m.fc_hidden), MTPCriterion(w, m.mtp_angle_deg)
    if name == "multipath":
        if "anchors" not in buffers:
            raise ConfigError("multipath needs its k-means anchors (fit_buffers) or a checkpoint that holds them")
        anchors = torch.as_tensor(buffers["anchors"], dtype=torch.float32)
        gmm = m.multipath_loss == "gmm"
        model = MTP(body, m.modes, t, m.fc_hidden, anchors=anchors, log_sigma=gmm)
        crit = MTPCriterion(w, m.mtp_angle_deg, assign="anchor" if gmm else "angle", nll=gmm, anchors=model.anchors)
        return model, crit
    if "trajset" not in buffers:
        raise ConfigError("covernet needs its trajectory set (fit_buffers) or a checkpoint that holds it")
    trajset = torch.as_tensor(np.asarray(buffers["trajset"], np.float32))
    model = CoverNet(body, trajset, m.fc_hidden, m.covernet_top)
    return model, CoverNetCriterion(model.trajset, w)


def count_parameters(model: nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())
