"""Fixed trajectory sets fit on training ground truth: k-means anchors (MultiPath) and the greedy
ε-cover (CoverNet). Plain numpy over (N, T, 2) ego-metre trajectories; deterministic for a seed."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from topotraj.toolkit.eval.metrics import Variant, aligned_distance


@dataclass
class FitData:
    """What a model may be fit on before training: the training ground truth (N, T, 2) ego metres."""

    future: np.ndarray
    seed: int = 0


def kmeans_anchors(trajs: np.ndarray, k: int = 3, seed: int = 0, iterations: int = 100) -> np.ndarray:
    """k-means (k-means++ start, Lloyd steps) on flattened trajectories (N, T, 2) → anchors (k, T, 2), metres.

    Anchors are sorted by their end-point x (left to right) so a run's anchors read the same every time.
    """
    x = np.asarray(trajs, np.float64).reshape(len(trajs), -1)
    if len(x) < k:
        raise ValueError(f"k-means needs at least k = {k} trajectories, got {len(x)}")
    rng = np.random.default_rng(seed)
    centres = [x[rng.integers(len(x))]]
    for _ in range(1, k):
        d2 = np.min(((x[:, None] - np.asarray(centres)[None]) ** 2).sum(-1), axis=1)
        centres.append(x[rng.choice(len(x), p=d2 / d2.sum())] if d2.sum() > 0 else x[rng.integers(len(x))])
    c = np.asarray(centres)
    for _ in range(iterations):
        label = ((x[:, None] - c[None]) ** 2).sum(-1).argmin(axis=1)
        new = np.array([x[label == j].mean(axis=0) if (label == j).any() else c[j] for j in range(k)])
        if np.allclose(new, c):
            break
        c = new
    anchors = c.reshape(k, *np.asarray(trajs).shape[1:])
    return anchors[np.argsort(anchors[:, -1, 0])]


def greedy_trajectory_set(trajs: np.ndarray, epsilon_m: float, variant: Variant = "aligned") -> np.ndarray:
    """CoverNet's fixed set: walk the trajectories in order and keep one when its aligned ADE to every
    member kept so far exceeds ``epsilon_m`` (SPEC §6). (N, T, 2) → (S, T, 2), metres."""
    trajs = np.asarray(trajs, np.float64)
    trajs = trajs[np.isfinite(trajs).all(axis=(1, 2))]
    if not len(trajs):
        raise ValueError("no finite trajectories to build a trajectory set from")
    kept = [trajs[0]]
    for t in trajs[1:]:
        members = np.asarray(kept)[None]  # (1, S, T, 2): the candidate is the ground truth of each pair
        ade = aligned_distance(members, t[None], variant).ade[0]
        if np.all(ade > epsilon_m):
            kept.append(t)
    return np.asarray(kept)


def match_waypoint_convention(trajset: np.ndarray, include_current: bool, num_points: int) -> tuple[np.ndarray, str]:
    """A loaded set in the stores' convention: with ``include_current`` the ground truth starts at the
    vehicle (≈ (0, 0)); the reference ``trajset.npy`` starts at the next keyframe (≈ 2.4 m ahead). Returns
    the set (S, num_points, 2) and a note of what was changed ('' when nothing)."""
    s = np.asarray(trajset, np.float64)
    if s.ndim != 3 or s.shape[-1] != 2:
        raise ValueError(f"a trajectory set must be (S, T, 2), got {s.shape}")
    starts_at_vehicle = float(np.median(np.hypot(*s[:, 0].T))) < 0.5
    note = ""
    if include_current and not starts_at_vehicle:
        s = np.concatenate([np.zeros((len(s), 1, 2)), s], axis=1)
        note = "prepended the vehicle position (0, 0) to every member (the stores' ground truth includes the current keyframe)"
    elif not include_current and starts_at_vehicle:
        s = s[:, 1:]
        note = "dropped each member's first point (0, 0) (the stores' ground truth starts at the next keyframe)"
    if s.shape[1] < num_points:
        raise ValueError(f"the trajectory set has {s.shape[1]} points per member, the stores need {num_points}")
    if s.shape[1] > num_points:
        note = (note + "; " if note else "") + f"kept the first {num_points} of {s.shape[1]} points"
    return s[:, :num_points], note
