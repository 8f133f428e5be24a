"""Training losses (SPEC §5–6), each a mean as in the reference, and the label rules of the baselines.

Every criterion maps (model output, batch) to a dict of named terms plus ``total``; the batch holds
``heatmap`` (B, T, h, w), ``target_uv`` (B, T, 2), ``future`` (B, T, 2) metres and ``traj_mask`` (B, h, w).
"""

from __future__ import annotations

import math

import torch
from torch.nn import functional as F

from topotraj.models.config import LossConfig as LossWeights


def heatmap_mse(heat: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Mean squared error of the spatially softmaxed heatmaps (B, T, h, w) against the Gaussians."""
    return F.mse_loss(heat.float(), target.float())


def waypoint_mse(uv: torch.Tensor, target_uv: torch.Tensor) -> torch.Tensor:
    """Mean squared error of the normalised waypoints (B, T, 2)."""
    return F.mse_loss(uv.float(), target_uv.float())


def road_bce(road_logits: torch.Tensor, traj_mask: torch.Tensor) -> torch.Tensor:
    """Binary cross-entropy of sigmoid(road logits) (B, 1, h, w) against the 0/1 trajectory mask (B, h, w)."""
    return F.binary_cross_entropy_with_logits(road_logits[:, 0].float(), traj_mask.float())


def endpoint_angles_deg(traj: torch.Tensor, gt: torch.Tensor) -> torch.Tensor:
    """Angle (degrees) between the ground truth's last point and each mode's last point, as vectors
    from the vehicle; 0 where either has zero length (nuScenes ``_angle_between``). (B, M, T, 2), (B, T, 2) → (B, M)."""
    a, b = traj[:, :, -1], gt[:, None, -1]
    norms = a.norm(dim=-1) * b.norm(dim=-1)
    cos = (a * b).sum(-1) / norms.clamp_min(1e-12)
    ang = torch.rad2deg(torch.acos(cos.clamp(-1.0, 1.0)))
    return torch.where(norms > 1e-12, ang, torch.zeros_like(ang))


def mtp_best_mode(
    traj: torch.Tensor, gt: torch.Tensor, angle_threshold_deg: float = 5.0, generator: torch.Generator | None = None
) -> torch.Tensor:
    """nuScenes MTP rule: among the modes whose end point lies within ``angle_threshold_deg`` of the
    ground truth's, the one with the lowest mean L2 distance; a random mode when none does. → (B,) long."""
    ave_l2 = (traj - gt[:, None]).norm(dim=-1).mean(-1)  # (B, M)
    ok = endpoint_angles_deg(traj, gt) <= angle_threshold_deg
    best = torch.where(ok, ave_l2, torch.full_like(ave_l2, math.inf)).argmin(dim=1)
    rand = torch.randint(traj.shape[1], (len(traj),), generator=generator, device="cpu").to(traj.device)
    return torch.where(ok.any(dim=1), best, rand)


def nearest_anchor(anchors: torch.Tensor, gt: torch.Tensor) -> torch.Tensor:
    """MultiPath's assignment: the anchor (K, T, 2) with the lowest mean L2 distance to each GT (B, T, 2) → (B,)."""
    return (anchors[None] - gt[:, None]).norm(dim=-1).mean(-1).argmin(dim=1)


def covernet_label(trajset: torch.Tensor, gt: torch.Tensor) -> torch.Tensor:
    """The set member (S, T, 2) with the smallest mean point angle to each GT (B, T, 2) → (B,) long.

    The angle at each waypoint is between the two points as vectors from the vehicle (0 where either
    point is at the vehicle, e.g. the current keyframe)."""
    a, b = trajset[None], gt[:, None]  # (1, S, T, 2), (B, 1, T, 2)
    norms = a.norm(dim=-1) * b.norm(dim=-1)  # (B, S, T)
    cos = (a * b).sum(-1) / norms.clamp_min(1e-12)
    ang = torch.where(norms > 1e-12, torch.acos(cos.clamp(-1.0, 1.0)), torch.zeros_like(cos))
    return ang.mean(-1).argmin(dim=1)


class TopoTrajCriterion:
    """Heatmap MSE + waypoint MSE + road BCE, each present when the model has that part."""

    def __init__(self, weights: LossWeights = LossWeights(), waypoint: bool = True):
        self.w, self.waypoint = weights, waypoint

    def __call__(self, out: dict, batch: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        terms: dict[str, torch.Tensor] = {}
        if out.get("heatmap") is not None:
            terms["heatmap"] = self.w.heatmap * heatmap_mse(out["heatmap"], batch["heatmap"])
        if self.waypoint:
            terms["waypoint"] = self.w.waypoint * waypoint_mse(out["uv"], batch["target_uv"])
        if out.get("road_logits") is not None:
            terms["road"] = self.w.road * road_bce(out["road_logits"], batch["traj_mask"])
        terms["total"] = sum(terms.values())  # type: ignore[assignment]
        return terms


class MTPCriterion:
    """Cross-entropy on the modes + smooth-L1 (metres) on the best mode (nuScenes form) + road BCE.

    ``assign``: "angle" (MTP's 5° rule, also the reference MultiPath) or "anchor" (nearest anchor,
    original MultiPath, used with ``nll``). ``nll``: Gaussian NLL with the predicted log σ instead of smooth-L1.
    """

    def __init__(
        self,
        weights: LossWeights = LossWeights(),
        angle_threshold_deg: float = 5.0,
        assign: str = "angle",
        nll: bool = False,
        anchors: torch.Tensor | None = None,
    ):
        self.w, self.threshold, self.assign, self.nll, self.anchors = weights, angle_threshold_deg, assign, nll, anchors

    def __call__(self, out: dict, batch: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        traj, gt = out["traj"], batch["future"].float()
        with torch.no_grad():
            if self.assign == "anchor" and self.anchors is not None:
                best = nearest_anchor(self.anchors.to(gt.device), gt)
            else:
                best = mtp_best_mode(traj.detach(), gt, self.threshold)
        rows = torch.arange(len(traj), device=traj.device)
        chosen = traj[rows, best]  # (B, T, 2)
        terms = {"classification": self.w.classification * F.cross_entropy(out["logits"], best)}
        if self.nll:
            ls = out["log_sigma"][rows, best]
            terms["regression"] = self.w.regression * (0.5 * ((gt - chosen) * torch.exp(-ls)) ** 2 + ls).mean()
        else:
            terms["regression"] = self.w.regression * F.smooth_l1_loss(chosen, gt)
        terms["road"] = self.w.road * road_bce(out["road_logits"], batch["traj_mask"])
        terms["total"] = sum(terms.values())  # type: ignore[assignment]
        return terms


class CoverNetCriterion:
    """Cross-entropy on the set member nearest in angle to the ground truth + road BCE."""

    def __init__(self, trajset: torch.Tensor, weights: LossWeights = LossWeights()):
        self.trajset, self.w = trajset, weights

    def __call__(self, out: dict, batch: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        gt = batch["future"].float()
        label = covernet_label(self.trajset.to(gt.device), gt)
        terms = {
            "classification": self.w.classification * F.cross_entropy(out["logits"], label),
            "road": self.w.road * road_bce(out["road_logits"], batch["traj_mask"]),
        }
        terms["total"] = sum(terms.values())  # type: ignore[assignment]
        return terms
