"""Generative trajectory decoders on the paper's backbone: ``topotraj-diffusion`` and ``topotraj-flow``.

    x ─ PixorFPN ─┬─ p4 ─ Trunk ─ RoadHead → road logits (auxiliary loss, and part of the condition)
                  ├─ p4 ⊕ road ⊕ route ─ BevCondition → memory tokens ┐
                  └─ c5 ──────────────── BevCondition → global vector ┴→ TrajectoryDenoiser (K samples × steps)

Training: one noised copy of each ground truth per step; ``topotraj-diffusion`` learns the noise (DDPM's loss,
cosine or linear schedule), ``topotraj-flow`` the velocity of rectified flow. The road BCE stays as the auxiliary
loss. Prediction (``modes``): K samples drawn by DDIM / Euler from noise — or, with ``sample_start = "anchors"``,
from k-means anchors noised to level ``truncate`` (DiffusionDrive's truncation, here on the standard-trained
denoiser) — are clustered into ranked modes (:func:`.diffusion.cluster_modes`).

Waypoints are whitened: ``(xy − mean) / std``, the mean trajectory (T, 2) and one std per axis (2,) fit on the
training ground truth (an affine map of the heads' normalised grid coordinates, scaled so that the unit noise of
the samplers matches the data). They, and the anchors, are buffers: they travel in the checkpoint.

Sampling is deterministic: each input's noise comes from its own ``torch.Generator`` seeded from ``sample_seeds``
(which the predictor derives from ``--seed`` and the keyframe), on the CPU, so it does not depend on the batch,
the batch size or the device.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

from topotraj.models.config import Config, LossConfig, ModelConfig
from topotraj.toolkit.errors import ConfigError
from topotraj.toolkit.grid import BevGrid
from topotraj.toolkit.labels.samples import LabelParams

from .anchors import FitData, kmeans_anchors
from .backbone import PixorFPN, backbone_from_config
from .denoiser import BevCondition, TrajectoryDenoiser
from .diffusion import (
    TRAIN_STEPS,
    alpha_bar,
    cluster_modes,
    ddim_sample,
    diffusion_loss,
    euler_sample,
    flow_loss,
    noise_start,
)
from .heads import RoadHead, Trunk
from .losses import road_bce

GENERATIVE = {"topotraj-diffusion": "diffusion", "topotraj-flow": "flow"}
"""Model name → how its denoiser is trained and sampled."""

SAMPLING_KEYS = ("num_samples", "sample_steps", "sample_start", "truncate", "cluster_m", "sample_modes")
"""``model.*`` settings that only change how a trained generative model samples: ``--set`` may change them at eval."""

MIN_STD_M = 0.05
"""Floor of the fitted per-axis std (metres), so a degenerate training set cannot blow up the whitening."""


@dataclass(frozen=True)
class Sampling:
    """How ``modes`` draws: K samples, steps per sample, where they start, how they become modes."""

    num_samples: int = 20
    steps: int = 4
    start: str = "noise"  # "noise" | "anchors"
    truncate: float = 0.5  # with anchors: the noise level started from (fraction of the schedule; flow: 1 − t)
    cluster_m: float = 1.0
    modes: int = 5

    @classmethod
    def from_config(cls, m: ModelConfig) -> Sampling:
        return cls(m.num_samples, m.sample_steps, m.sample_start, m.truncate, m.cluster_m, m.sample_modes)


def fit_generative(future: np.ndarray, anchors: int, seed: int) -> dict[str, np.ndarray]:
    """Buffers fit on the training ground truth (N, T, 2) metres: k-means ``anchors`` (A, T, 2), the mean
    trajectory ``traj_mean`` (T, 2) and the per-axis ``traj_std`` (2,) of the deviations from it."""
    future = np.asarray(future, np.float64)
    future = future[np.isfinite(future).all(axis=(1, 2))]
    mean = future.mean(axis=0)
    std = np.maximum((future - mean).reshape(-1, 2).std(axis=0), MIN_STD_M)
    return {"anchors": kmeans_anchors(future, anchors, seed), "traj_mean": mean, "traj_std": std}


def sample_generators(seeds: torch.Tensor | None, n: int) -> list[torch.Generator]:
    """One CPU generator per input, seeded from ``seeds`` (n,) int64 (or 0 … n−1 when None)."""
    values = seeds.tolist() if seeds is not None else list(range(n))
    return [torch.Generator().manual_seed(int(s)) for s in values]


class GenerativeTrajNet(nn.Module):
    """Forward: ``memory`` (B, L, d), ``global`` (B, d), ``road_logits`` (B, 1, h, w), ``heatmap`` None.
    ``modes(out)``: K samples → modes (B, M, T, 2) ego metres, probabilities (B, M)."""

    anchors: torch.Tensor  # registered buffers
    traj_mean: torch.Tensor
    traj_std: torch.Tensor
    alpha_bar: torch.Tensor

    def __init__(
        self,
        backbone: PixorFPN,
        grid: BevGrid,
        waypoints: int,
        kind: str,
        buffers: dict[str, np.ndarray],
        m: ModelConfig,
    ):
        super().__init__()
        if kind not in ("diffusion", "flow"):
            raise ValueError(f"kind must be diffusion or flow, got {kind!r}")
        self.grid, self.kind, self.waypoints = grid, kind, waypoints
        self.sampling = Sampling.from_config(m)
        c = backbone.out_channels
        self.backbone = backbone
        self.trunk = Trunk(c, m.trunk_depth, m.trunk_relu)
        self.road_head = RoadHead(c)
        self.condition = BevCondition(c, backbone.c5_channels, tuple(m.regression_widths), m.d_model)
        self.denoiser = TrajectoryDenoiser(waypoints, m.d_model, m.heads, m.ff, m.dropout, m.denoiser_layers)
        for name in ("anchors", "traj_mean", "traj_std"):
            self.register_buffer(name, torch.as_tensor(np.asarray(buffers[name], np.float32)))
        if self.anchors.shape[1:] != (waypoints, 2) or self.traj_mean.shape != (waypoints, 2):
            raise ValueError(
                f"anchors {tuple(self.anchors.shape)} / mean {tuple(self.traj_mean.shape)} do not fit {waypoints} waypoints"
            )
        self.register_buffer("alpha_bar", alpha_bar(m.diffusion_schedule).float(), persistent=False)

    # -- coordinates ----------------------------------------------------------------------------------
    def whiten(self, xy: torch.Tensor) -> torch.Tensor:
        return (xy - self.traj_mean) / self.traj_std

    def unwhiten(self, x: torch.Tensor) -> torch.Tensor:
        return x * self.traj_std + self.traj_mean

    def _uv(self, xy: torch.Tensor) -> torch.Tensor:
        g = self.grid
        u = (xy[..., 0] - g.x_min_m) / (g.x_max_m - g.x_min_m)
        v = (g.y_max_m - xy[..., 1]) / (g.y_max_m - g.y_min_m)
        return torch.stack([u, v], -1)

    def clip(self, x: torch.Tensor) -> torch.Tensor:
        """Whitened trajectories clamped to the BEV grid's box."""
        g = self.grid
        xy = self.unwhiten(x)
        xy = torch.stack([xy[..., 0].clamp(g.x_min_m, g.x_max_m), xy[..., 1].clamp(g.y_min_m, g.y_max_m)], -1)
        return self.whiten(xy)

    # -- network --------------------------------------------------------------------------------------
    def forward(self, x: torch.Tensor) -> dict[str, torch.Tensor | None]:
        p4, c5 = self.backbone(x)
        road = self.road_head(self.trunk(p4))
        memory, global_ = self.condition(p4, road, x[:, 3:4], c5)
        return {"memory": memory, "global": global_, "road_logits": road, "heatmap": None}

    def denoise(self, x: torch.Tensor, tau: torch.Tensor, out: dict) -> torch.Tensor:
        """The network on whitened x (B, K, T, 2) at steps τ (B, K), conditioned on ``out`` of :meth:`forward`."""
        uv = self._uv(self.unwhiten(x.float()))
        return self.denoiser(x, tau, uv, out["memory"], out["global"]).float()

    # -- sampling -------------------------------------------------------------------------------------
    def draw_noise(self, seeds: torch.Tensor | None, n: int, device: torch.device) -> torch.Tensor:
        """Unit Gaussian noise (n, K, T, 2), each input's from its own seeded CPU generator."""
        k, t = self.sampling.num_samples, self.waypoints
        return torch.stack([torch.randn(k, t, 2, generator=g) for g in sample_generators(seeds, n)]).to(device)

    def sample(self, out: dict, seeds: torch.Tensor | None = None) -> torch.Tensor:
        """K samples per input (B, K, T, 2) in ego metres."""
        s = self.sampling
        memory = out["memory"]
        b, device = memory.shape[0], memory.device
        noise = self.draw_noise(seeds, b, device)

        def net(x: torch.Tensor, tau: torch.Tensor) -> torch.Tensor:
            return self.denoise(x, tau, out)

        anchors = None
        if s.start == "anchors":
            a = len(self.anchors)
            idx = (torch.arange(s.num_samples) * a) // s.num_samples  # spread K samples over the A anchors
            anchors = self.whiten(self.anchors[idx.to(self.anchors.device)])[None].expand(b, -1, -1, -1)
        if self.kind == "diffusion":
            if anchors is None:
                x = ddim_sample(net, noise, self.alpha_bar, s.steps, None, self.clip)
            else:
                step = max(0, min(noise_start(self.alpha_bar), round(s.truncate * (TRAIN_STEPS - 1))))
                a0 = self.alpha_bar[step]
                x = ddim_sample(net, a0.sqrt() * anchors + (1 - a0).sqrt() * noise, self.alpha_bar, s.steps, step, self.clip)
        else:
            if anchors is None:
                x = euler_sample(net, noise, s.steps)
            else:
                t0 = 1.0 - s.truncate
                x = euler_sample(net, (1 - t0) * noise + t0 * anchors, s.steps, t0)
            x = self.clip(x)
        return self.unwhiten(x)

    def modes(self, out: dict) -> tuple[torch.Tensor, torch.Tensor]:
        samples = self.sample(out, out.get("sample_seeds"))
        return cluster_modes(samples, self.sampling.cluster_m, self.sampling.modes)


class GenerativeCriterion:
    """The denoising loss (noise prediction or flow matching) on one noised copy of each ground truth + road BCE.

    Noise and steps come from torch's global generator, which a checkpoint saves: a resumed run draws the same.
    """

    def __init__(self, model: GenerativeTrajNet, weights: LossConfig = LossConfig()):
        self.model, self.w = model, weights

    def __call__(self, out: dict, batch: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        model = self.model
        x1 = model.whiten(batch["future"].float())[:, None]  # (B, 1, T, 2)
        noise = torch.randn_like(x1)

        def net(x: torch.Tensor, tau: torch.Tensor) -> torch.Tensor:
            return model.denoise(x, tau, out)

        if model.kind == "diffusion":
            t = torch.randint(0, TRAIN_STEPS, x1.shape[:2], device=x1.device)
            loss = diffusion_loss(net, x1, t, noise, model.alpha_bar)
        else:
            loss = flow_loss(net, x1, torch.rand(x1.shape[:2], device=x1.device), noise)
        terms = {"denoise": self.w.denoise * loss, "road": self.w.road * road_bce(out["road_logits"], batch["traj_mask"])}
        terms["total"] = sum(terms.values())  # type: ignore[assignment]
        return terms


def fit_buffers(cfg: Config, params: LabelParams, fit: FitData | None) -> tuple[dict[str, np.ndarray], str]:
    """The registry's fit of ``topotraj-diffusion`` / ``topotraj-flow``: :func:`fit_generative` on the training
    ground truth."""
    if fit is None:
        raise ConfigError(
            f"{cfg.model.name} fits its anchors and waypoint scale on the training ground truth; pass training data"
        )
    return fit_generative(fit.future, cfg.model.anchors, fit.seed), ""


def build_generative(
    cfg: Config, grid: BevGrid, params: LabelParams, buffers: dict, **_: object
) -> tuple[GenerativeTrajNet, GenerativeCriterion]:
    """The registry's builder of ``topotraj-diffusion`` and ``topotraj-flow`` (which one: :data:`GENERATIVE`)."""
    name = cfg.model.name
    missing = [k for k in ("anchors", "traj_mean", "traj_std") if k not in buffers]
    if missing:
        raise ConfigError(f"{name} needs its fitted {', '.join(missing)} (fit_buffers) or a checkpoint that holds them")
    backbone = backbone_from_config(cfg, params.target_scale)
    gen = GenerativeTrajNet(backbone, grid, params.num_future, GENERATIVE[name], buffers, cfg.model)
    return gen, GenerativeCriterion(gen, cfg.loss)
