"""CoverNet (SPEC §6): classification over a fixed trajectory set on the shared baseline head.

The set (S, T, 2) — built greedily from the training ground truth or loaded from a file — is a buffer
saved with the model. The prediction is the set itself ranked by the class probabilities; the
``top`` most probable members are returned as modes.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from topotraj.models.config import Config
from topotraj.toolkit.errors import ConfigError
from topotraj.toolkit.grid import BevGrid
from topotraj.toolkit.labels.samples import LabelParams

from .anchors import FitData, greedy_trajectory_set, match_waypoint_convention
from .heads import mlp
from .losses import CoverNetCriterion
from .mtp import BaselineBody, baseline_body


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


def fit_trajset(cfg: Config, params: LabelParams, fit: FitData | None) -> tuple[dict[str, np.ndarray], str]:
    """CoverNet's set (S, T, 2): ``model.covernet_trajset`` loaded (with a note when its waypoint convention was
    matched to the stores'), or the greedy ε-cover of the training ground truth."""
    m = cfg.model
    if m.covernet_trajset:
        try:
            loaded = np.load(m.covernet_trajset)
            trajset, note = match_waypoint_convention(loaded, params.include_current, params.num_future)
        except (OSError, ValueError) as e:
            raise ConfigError(f"model.covernet_trajset {m.covernet_trajset}: {e}") from None
        return {"trajset": trajset}, note
    if fit is None:
        raise ConfigError("covernet builds its trajectory set from the training ground truth; pass training data")
    return {"trajset": greedy_trajectory_set(fit.future, m.covernet_epsilon_m)}, ""


def build_covernet(cfg: Config, grid: BevGrid, params: LabelParams, buffers: dict) -> tuple[CoverNet, CoverNetCriterion]:
    """The registry's builder of ``covernet``: the head over the fitted ``trajset`` buffer."""
    if "trajset" not in buffers:
        raise ConfigError("covernet needs its trajectory set (fit_buffers) or a checkpoint that holds it")
    trajset = torch.as_tensor(np.asarray(buffers["trajset"], np.float32))
    model = CoverNet(baseline_body(cfg, params), trajset, cfg.model.fc_hidden, cfg.model.covernet_top)
    return model, CoverNetCriterion(model.trajset, cfg.loss)
