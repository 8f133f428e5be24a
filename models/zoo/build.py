"""``build_model(cfg, grid, params, buffers) -> (model, criterion)`` and ``fit_buffers``, through the registry.

Every model's ``forward(x)`` takes (B, C, H, W) input (BEV ⊕ route mask [⊕ past]) and returns a dict;
``model.modes(out)`` turns it into ego-metre modes (B, K, T, 2) and probabilities (B, K), which
``models.predictor`` wraps in the toolkit's ``Prediction``. Which builder makes which name is
:mod:`.registry`'s table; this module only looks it up.
"""

from __future__ import annotations

from typing import Any, Protocol

import numpy as np
import torch
from torch import nn

from topotraj.models.config import Config
from topotraj.toolkit.grid import BevGrid
from topotraj.toolkit.labels.samples import LabelParams

from .anchors import FitData
from .registry import model_entry

__all__ = ["FitData", "ZooModel", "build_model", "count_parameters", "fit_buffers"]


class ZooModel(Protocol):
    """What every zoo model has besides ``nn.Module``'s interface (torch types other attributes loosely)."""

    def modes(self, out: dict) -> tuple[torch.Tensor, torch.Tensor]:
        """Forward output → modes (B, K, T, 2) ego metres and probabilities (B, K)."""
        ...


def fit_buffers(cfg: Config, params: LabelParams, fit: FitData | None) -> tuple[dict[str, np.ndarray], str]:
    """The fixed trajectories a new model starts from (MultiPath's anchors, CoverNet's set; nothing for the
    others), and a note of what was changed in a loaded set ('' when nothing)."""
    fitter = model_entry(cfg.model.name).load_fit()
    return fitter(cfg, params, fit) if fitter is not None else ({}, "")


def build_model(cfg: Config, grid: BevGrid, params: LabelParams, buffers: dict[str, np.ndarray] | None = None) -> tuple[Any, Any]:
    """(model, criterion) for ``cfg.model.name`` on the stores' grid and label parameters: an ``nn.Module`` with
    :class:`ZooModel`'s ``modes`` (typed loosely, as before, since torch's stubs lack ``.to(memory_format=)``).

    ``buffers``: the fitted anchors / trajectory set (from :func:`fit_buffers`, or a checkpoint). The criterion
    maps (model output, batch) to a dict of named loss terms plus ``total`` (:mod:`.losses`).
    """
    entry = model_entry(cfg.model.name)
    return entry.load_builder()(cfg, grid, params, buffers or {}, **entry.options)


def count_parameters(model: nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())
