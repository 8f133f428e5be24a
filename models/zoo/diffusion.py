"""Diffusion and flow matching over trajectories: noise schedules, the two training losses, the DDIM and
Euler samplers, and the clustering that turns K samples into ranked modes. Pure tensor functions: the
network is passed in as a callable, so the same code trains and samples a toy denoiser in the tests.

Shapes: trajectories are ``x`` (B, K, T, 2) in the model's whitened coordinates (K samples per input);
``tau`` (B, K) is the step as a float in [0, 1] that the network embeds.

Conventions (the two families' usual ones):
- diffusion: discrete steps t = 0 … N−1 (N = :data:`TRAIN_STEPS`), ᾱ_t falls with t, ``x_t = √ᾱ_t·x0 + √(1−ᾱ_t)·ε``;
  the network predicts ε from (x_t, τ = t / N). t = N−1 is (almost) pure noise.
- flow matching (rectified flow): t ∈ [0, 1], ``x_t = (1−t)·ε + t·x1`` (noise at 0, data at 1); the network
  predicts the velocity ``x1 − ε`` from (x_t, τ = t).
"""

from __future__ import annotations

import math
from typing import Callable

import torch
from torch.nn import functional as F

TRAIN_STEPS = 1000
"""Diffusion steps of the training schedule (DDPM's 1000; sampling uses a few of them, DDIM)."""

SCHEDULES = ("cosine", "linear")

ALPHA_BAR_FLOOR = 1e-2
"""Sampling from noise starts at the last step with ᾱ ≥ this (t = 934 of the cosine schedule), not at N−1: there
ᾱ ≈ 2e-9 and an ε error δ becomes δ/√ᾱ in the x0 estimate. On whitened data (mean 0, variance 1) x_t at ᾱ = 0.01 is
0.1·x0 + 0.995·ε, which unit noise stands in for closely."""

Denoise = Callable[[torch.Tensor, torch.Tensor], torch.Tensor]
"""``f(x (B, K, T, 2), tau (B, K)) -> (B, K, T, 2)``: ε (diffusion) or the velocity (flow)."""


def alpha_bar(schedule: str = "cosine", steps: int = TRAIN_STEPS) -> torch.Tensor:
    """ᾱ_t for t = 0 … steps−1, float64 (steps,), decreasing from ≈ 1 to ≈ 0.

    ``cosine``: Nichol & Dhariwal (2021), ᾱ(t) = cos²(((t+1)/N + s)/(1 + s)·π/2) / cos²(s/(1 + s)·π/2), s = 0.008,
    with each β clipped at 0.999. ``linear``: DDPM's β from 1e-4 to 0.02 (for N = 1000; scaled for other N).
    """
    if schedule == "cosine":
        s = 0.008
        t = torch.arange(steps + 1, dtype=torch.float64) / steps
        f = torch.cos((t + s) / (1 + s) * math.pi / 2) ** 2
        betas = (1 - f[1:] / f[:-1]).clamp(max=0.999)
    elif schedule == "linear":
        scale = 1000 / steps
        betas = torch.linspace(scale * 1e-4, scale * 0.02, steps, dtype=torch.float64)
    else:
        raise ValueError(f"unknown noise schedule {schedule!r}; choose one of {', '.join(SCHEDULES)}")
    return torch.cumprod(1 - betas, dim=0)


def _at(ab: torch.Tensor, t: torch.Tensor, like: torch.Tensor) -> torch.Tensor:
    """ᾱ at integer steps ``t`` (B, K), shaped to broadcast against ``like`` (B, K, T, 2)."""
    return ab.to(like.device)[t].to(like.dtype)[..., None, None]


def q_sample(x0: torch.Tensor, t: torch.Tensor, noise: torch.Tensor, ab: torch.Tensor) -> torch.Tensor:
    """The forward process: ``√ᾱ_t·x0 + √(1−ᾱ_t)·noise``; x0, noise (B, K, T, 2), t (B, K) long."""
    a = _at(ab, t, x0)
    return a.sqrt() * x0 + (1 - a).sqrt() * noise


def diffusion_loss(eps_fn: Denoise, x0: torch.Tensor, t: torch.Tensor, noise: torch.Tensor, ab: torch.Tensor) -> torch.Tensor:
    """DDPM's simple loss: mean squared error of the predicted noise at x_t = q_sample(x0, t, noise)."""
    xt = q_sample(x0, t, noise, ab)
    return F.mse_loss(eps_fn(xt, t.to(x0.dtype) / len(ab)).float(), noise.float())


def flow_interpolate(noise: torch.Tensor, x1: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
    """Rectified flow's straight path ``(1−t)·noise + t·x1``; t (B, K) in [0, 1]."""
    tt = t.to(x1.dtype)[..., None, None]
    return (1 - tt) * noise + tt * x1


def flow_loss(v_fn: Denoise, x1: torch.Tensor, t: torch.Tensor, noise: torch.Tensor) -> torch.Tensor:
    """Flow matching: mean squared error of the predicted velocity against ``x1 − noise`` at x_t."""
    return F.mse_loss(v_fn(flow_interpolate(noise, x1, t), t.to(x1.dtype)).float(), (x1 - noise).float())


def ddim_timesteps(steps: int, t_start: int) -> list[int]:
    """The ``steps`` diffusion steps DDIM visits, from ``t_start`` down, evenly spaced (the last one > 0
    jumps straight to the clean trajectory)."""
    if steps < 1:
        raise ValueError(f"sampling needs at least one step (got {steps})")
    ts = torch.linspace(float(t_start), 0.0, steps + 1)[:-1].round().long().tolist()
    return sorted(set(ts), reverse=True)


def noise_start(ab: torch.Tensor) -> int:
    """The step sampling from pure noise starts at (see :data:`ALPHA_BAR_FLOOR`)."""
    return int((ab >= ALPHA_BAR_FLOOR).nonzero().max())


def ddim_sample(
    eps_fn: Denoise,
    x: torch.Tensor,
    ab: torch.Tensor,
    steps: int,
    t_start: int | None = None,
    clip: Callable[[torch.Tensor], torch.Tensor] | None = None,
) -> torch.Tensor:
    """Deterministic DDIM (η = 0) from x at step ``t_start`` (default :func:`noise_start`: x is pure noise) to
    the clean trajectory.

    ``clip``: applied to each x0 estimate (e.g. to keep it inside the grid); ε is re-derived from the clipped x0,
    as the reference implementations do.
    """
    n = len(ab)
    ts = ddim_timesteps(steps, noise_start(ab) if t_start is None else t_start)
    ab = ab.to(x.device)
    for i, t in enumerate(ts):
        a = ab[t].to(x.dtype)
        a_prev = ab[ts[i + 1]].to(x.dtype) if i + 1 < len(ts) else torch.ones((), dtype=x.dtype, device=x.device)
        tau = torch.full(x.shape[:2], t / n, dtype=x.dtype, device=x.device)
        eps = eps_fn(x, tau)
        x0 = (x - (1 - a).sqrt() * eps) / a.sqrt()
        if clip is not None:
            x0 = clip(x0)
            eps = (x - a.sqrt() * x0) / (1 - a).sqrt()
        x = a_prev.sqrt() * x0 + (1 - a_prev).sqrt() * eps
    return x


def euler_sample(v_fn: Denoise, x: torch.Tensor, steps: int, t_start: float = 0.0) -> torch.Tensor:
    """Euler integration of the learned velocity from t = ``t_start`` (0: pure noise) to 1 in ``steps`` equal steps."""
    if steps < 1:
        raise ValueError(f"sampling needs at least one step (got {steps})")
    ts = torch.linspace(t_start, 1.0, steps + 1).tolist()
    for t, t_next in zip(ts[:-1], ts[1:]):
        tau = torch.full(x.shape[:2], t, dtype=x.dtype, device=x.device)
        x = x + (t_next - t) * v_fn(x, tau)
    return x


def cluster_modes(samples: torch.Tensor, radius_m: float, max_modes: int) -> tuple[torch.Tensor, torch.Tensor]:
    """K samples per input → up to ``max_modes`` ranked modes with probabilities, by greedy density clustering.

    Repeatedly: the sample with the most not-yet-taken samples within ``radius_m`` (mean point distance, metres)
    founds a cluster of those samples; the mode is their mean and its weight their count. Probabilities are the
    counts normalised over the returned modes (rows sum to 1), highest first; when the samples form fewer clusters
    than ``max_modes`` the rest repeat the first mode with probability 0. Ties go to the lowest sample index, so the
    result is a deterministic function of the samples.

    samples (B, K, T, 2) metres → modes (B, M, T, 2), probs (B, M), M = min(max_modes, K).
    """
    b, k = samples.shape[:2]
    m = min(max_modes, k)
    dist = (samples[:, :, None] - samples[:, None]).norm(dim=-1).mean(-1)  # (B, K, K)
    near = dist <= radius_m
    alive = torch.ones(b, k, dtype=torch.bool, device=samples.device)
    rows = torch.arange(b, device=samples.device)
    modes, counts = [], []
    for _ in range(m):
        within = near & alive[:, None, :]  # neighbours not yet taken
        density = torch.where(alive, within.sum(-1), torch.full_like(alive, -1, dtype=torch.long))
        centre = density.argmax(dim=1)  # first maximum: the lowest index
        members = within[rows, centre] & alive  # (B, K)
        count = members.sum(-1)
        w = members.to(samples.dtype)[..., None, None]
        mean = (samples * w).sum(1) / count.clamp_min(1).to(samples.dtype)[:, None, None]
        modes.append(mean)
        counts.append(count)
        alive = alive & ~members
    out = torch.stack(modes, 1)  # (B, M, T, 2)
    c = torch.stack(counts, 1).to(samples.dtype)  # (B, M), non-increasing
    empty = c == 0
    out = torch.where(empty[..., None, None], out[:, :1].expand_as(out), out)
    return out, c / c.sum(1, keepdim=True)
