"""Losses against direct computations; the MTP and CoverNet label rules on hand-made cases; the fitted sets."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from topotraj.models.zoo.anchors import greedy_trajectory_set, kmeans_anchors, match_waypoint_convention
from topotraj.models.zoo.losses import (
    CoverNetCriterion,
    MTPCriterion,
    TopoTrajCriterion,
    covernet_label,
    endpoint_angles_deg,
    heatmap_mse,
    mtp_best_mode,
    nearest_anchor,
    road_bce,
    waypoint_mse,
)
from topotraj.toolkit.eval.metrics import aligned_distance


def straight(n=10, step=2.0, angle_deg=0.0):
    """n points from the vehicle along a heading ``angle_deg`` from +y (to the right positive)."""
    a = math.radians(angle_deg)
    s = np.arange(n) * step
    return np.stack([np.sin(a) * s, np.cos(a) * s], axis=-1)


def test_simple_losses_match_direct_formulas():
    g = torch.Generator().manual_seed(0)
    heat, target = torch.rand(2, 10, 5, 6, generator=g), torch.rand(2, 10, 5, 6, generator=g)
    assert torch.isclose(heatmap_mse(heat, target), ((heat - target) ** 2).sum() / heat.numel())
    uv, tuv = torch.rand(2, 10, 2, generator=g), torch.rand(2, 10, 2, generator=g)
    assert torch.isclose(waypoint_mse(uv, tuv), ((uv - tuv) ** 2).mean())
    logits, mask = torch.randn(2, 1, 5, 6, generator=g), (torch.rand(2, 5, 6, generator=g) > 0.5).to(torch.uint8)
    p, y = torch.sigmoid(logits[:, 0]), mask.float()
    assert torch.isclose(road_bce(logits, mask), -(y * torch.log(p) + (1 - y) * torch.log(1 - p)).mean(), atol=1e-6)
    terms = TopoTrajCriterion()(
        {"uv": uv, "heatmap": heat, "road_logits": logits}, {"target_uv": tuv, "heatmap": target, "traj_mask": mask}
    )
    assert set(terms) == {"heatmap", "waypoint", "road", "total"}
    assert torch.isclose(terms["total"], terms["heatmap"] + terms["waypoint"] + terms["road"])
    # an ablation without road seg and heatmaps has only the waypoint term
    assert set(TopoTrajCriterion()({"uv": uv, "heatmap": None, "road_logits": None}, {"target_uv": tuv})) == {"waypoint", "total"}


def test_endpoint_angle_is_zero_for_a_zero_vector():
    traj = torch.tensor(np.stack([straight(angle_deg=0), np.zeros((10, 2))])[None], dtype=torch.float32)
    gt = torch.tensor(straight(angle_deg=30)[None], dtype=torch.float32)
    ang = endpoint_angles_deg(traj, gt)
    assert ang[0, 0].item() == pytest.approx(30.0, abs=1e-3) and ang[0, 1].item() == 0.0


def test_mtp_best_mode_follows_the_5_degree_rule():
    gt = straight(angle_deg=0)
    # mode 0: right direction but far (scaled ×1.5, 0° off); mode 1: closest in L2 but 8° off; mode 2: 4° off, close
    modes = np.stack([gt * 1.5, straight(angle_deg=8), straight(angle_deg=4) * 1.02])
    traj = torch.tensor(modes[None], dtype=torch.float32)
    g = torch.tensor(gt[None], dtype=torch.float32)
    l2 = np.linalg.norm(modes - gt, axis=-1).mean(-1)
    assert l2.argmin() != 0  # the rule matters here
    assert mtp_best_mode(traj, g).item() == 2  # lowest L2 among those within 5°
    assert mtp_best_mode(traj, g, angle_threshold_deg=10).item() == int(l2.argmin())
    # none within the threshold: a random mode, drawn from the generator
    far = torch.tensor(np.stack([straight(angle_deg=a) for a in (40, 60, 80)])[None], dtype=torch.float32)
    draws = {mtp_best_mode(far, g, generator=torch.Generator().manual_seed(s)).item() for s in range(30)}
    assert draws == {0, 1, 2}


def test_mtp_loss_is_cross_entropy_plus_smooth_l1_on_the_best_mode():
    gt = torch.tensor(straight()[None], dtype=torch.float32)
    traj = torch.tensor(np.stack([straight(angle_deg=30), straight() + 0.3, straight(angle_deg=-30)])[None], dtype=torch.float32)
    logits = torch.tensor([[0.2, -0.1, 0.4]])
    mask = torch.zeros(1, 4, 4, dtype=torch.uint8)
    out = {"traj": traj, "logits": logits, "road_logits": torch.zeros(1, 1, 4, 4)}
    terms = MTPCriterion()(out, {"future": gt, "traj_mask": mask})
    ce = -torch.log_softmax(logits, -1)[0, 1]
    d = (traj[0, 1] - gt[0]).abs()
    sl1 = torch.where(d < 1, 0.5 * d**2, d - 0.5).mean()
    assert torch.isclose(terms["classification"], ce) and torch.isclose(terms["regression"], sl1)
    assert torch.isclose(terms["road"], torch.tensor(math.log(2.0)))


def test_multipath_gmm_uses_the_nearest_anchor_and_a_gaussian_nll():
    anchors = torch.tensor(np.stack([straight(angle_deg=-20), straight(), straight(angle_deg=20)]), dtype=torch.float32)
    gt = torch.tensor(straight(angle_deg=18)[None], dtype=torch.float32)
    assert nearest_anchor(anchors, gt).item() == 2
    traj = anchors[None].clone()
    ls = torch.full((1, 3, 10, 2), 0.5)
    out = {"traj": traj, "logits": torch.zeros(1, 3), "road_logits": torch.zeros(1, 1, 2, 2), "log_sigma": ls}
    terms = MTPCriterion(assign="anchor", nll=True, anchors=anchors)(
        out, {"future": gt, "traj_mask": torch.zeros(1, 2, 2, dtype=torch.uint8)}
    )
    r = gt[0] - anchors[2]
    assert torch.isclose(terms["regression"], (0.5 * (r / math.exp(0.5)) ** 2 + 0.5).mean())
    assert torch.isclose(terms["classification"], torch.tensor(math.log(3.0)))


def test_covernet_label_is_the_member_nearest_in_mean_point_angle():
    members = np.stack([straight(angle_deg=-10), straight(angle_deg=3), straight(angle_deg=12)])
    # a GT that is long (far in L2 from all) but 2° off member 1 in every point
    gt = straight(step=3.0, angle_deg=5)
    label = covernet_label(torch.tensor(members, dtype=torch.float32), torch.tensor(gt[None], dtype=torch.float32))
    assert label.item() == 1
    crit = CoverNetCriterion(torch.tensor(members, dtype=torch.float32))
    logits = torch.tensor([[0.0, 1.0, 0.0]])
    terms = crit(
        {"logits": logits, "road_logits": torch.zeros(1, 1, 2, 2)},
        {"future": torch.tensor(gt[None], dtype=torch.float32), "traj_mask": torch.zeros(1, 2, 2, dtype=torch.uint8)},
    )
    assert torch.isclose(terms["classification"], -torch.log_softmax(logits, -1)[0, 1])


def test_kmeans_finds_three_clusters_of_turns():
    rng = np.random.default_rng(0)
    trajs = np.concatenate([straight(angle_deg=a)[None] + rng.normal(0, 0.1, (40, 10, 2)) for a in (-25, 0, 25)])
    anchors = kmeans_anchors(trajs, 3, seed=1)
    ends = anchors[:, -1]
    for a, end in zip((-25, 0, 25), ends):  # sorted left → right
        assert np.allclose(end, straight(angle_deg=a)[-1], atol=0.2)
    assert np.array_equal(anchors, kmeans_anchors(trajs, 3, seed=1))


def test_greedy_set_covers_every_trajectory_within_epsilon():
    trajs = np.stack([straight(angle_deg=a) for a in np.linspace(-30, 30, 121)])
    eps = 0.5
    s = greedy_trajectory_set(trajs, eps)
    assert 2 < len(s) < len(trajs)
    # every input is within ε of some member; members are pairwise more than ε apart
    ade = aligned_distance(np.repeat(s[None], len(trajs), 0), trajs, "aligned").ade
    assert (ade.min(axis=1) <= eps + 1e-9).all()
    pair = aligned_distance(np.repeat(s[None], len(s), 0), s, "aligned").ade
    np.fill_diagonal(pair, np.inf)
    assert (pair > eps).all() or len(s) == 1


def test_reference_trajset_gets_the_vehicle_point_prepended():
    ref = np.stack([straight(step=2.4)[1:11] for _ in range(3)])  # starts 2.4 m ahead, like trajset.npy
    ref = np.concatenate([ref, ref[:, -1:] + [0, 2.4]], axis=1)[:, :10]
    s, note = match_waypoint_convention(ref, include_current=True, num_points=10)
    assert s.shape == (3, 10, 2) and np.allclose(s[:, 0], 0) and "prepended" in note
    s2, note2 = match_waypoint_convention(s, include_current=True, num_points=10)
    assert np.array_equal(s2, s) and note2 == ""
