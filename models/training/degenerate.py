"""After training: is the model degenerate? Two symptoms a loss curve does not show.

- **The same prediction for every sample.** A model that has learned only the mean path (or a constant) has a
  falling loss, and an FDE that can even look fair on straight roads. Measured by the spread of the predicted
  endpoints (top mode) across a subsample — the RMS distance to their centroid, in metres — against the spread of
  the ground-truth endpoints of the same samples: a ratio below :data:`MIN_SPREAD_RATIO` is flagged.
- **A heatmap spread over the whole grid.** For models with waypoint heatmaps (spatial softmaxes), the mean
  entropy of each waypoint's heatmap as a fraction of the uniform distribution's ``log(h·w)``: above
  :data:`MAX_HEATMAP_ENTROPY` the heatmaps say nothing about where the waypoints are.

``train`` runs :func:`check_model` at the end of a run (on the validation stores, else the training stores),
prints the verdict and records it in run.json as ``degenerate``.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

from topotraj.models.predictor import LearnedPredictor
from topotraj.toolkit.eval.evaluate import EvalBatch, load_batch
from topotraj.toolkit.shards.remote import RemotePath
from topotraj.toolkit.shards.store import ShardStore

MIN_SPREAD_RATIO = 0.2
"""Predicted endpoint spread / ground-truth endpoint spread below this: nearly the same prediction everywhere."""
MAX_HEATMAP_ENTROPY = 0.95
"""Mean heatmap entropy / log(cells) above this: heatmaps close to uniform over the grid."""
MIN_TRUTH_SPREAD_M = 1.0
"""Ground-truth endpoints closer together than this (m, RMS): the samples are too alike to judge the spread."""
MAX_SAMPLES = 256


def endpoint_spread(xy: np.ndarray) -> float:
    """RMS distance (m) of points (N, 2) to their centroid; NaN rows are left out (0 for fewer than 2 points)."""
    xy = np.asarray(xy, np.float64)
    xy = xy[np.isfinite(xy).all(axis=1)]
    if len(xy) < 2:
        return 0.0
    return float(np.sqrt(((xy - xy.mean(axis=0)) ** 2).sum(axis=1).mean()))


def normalised_entropy(prob: np.ndarray) -> np.ndarray:
    """Entropy of each distribution (..., h, w) over its last two axes, divided by log(h·w): 1 = uniform, 0 = one cell."""
    p = np.asarray(prob, np.float64)
    cells = p.shape[-1] * p.shape[-2]
    p = p / np.maximum(p.sum(axis=(-2, -1), keepdims=True), 1e-300)
    h = -(p * np.log(np.where(p > 0, p, 1.0))).sum(axis=(-2, -1))
    return h / np.log(cells)


def verdict(pred_end: np.ndarray, truth_end: np.ndarray, heatmap_entropy: float | None) -> dict[str, Any]:
    """The check's record from the top modes' endpoints (N, 2), the ground truth's (N, 2) and the mean
    normalised heatmap entropy (None for models without heatmaps); ``flagged`` and one reason per symptom."""
    spread, truth = endpoint_spread(pred_end), endpoint_spread(truth_end)
    reasons = []
    ratio = spread / truth if truth >= MIN_TRUTH_SPREAD_M else None
    if ratio is not None and ratio < MIN_SPREAD_RATIO:
        reasons.append(
            f"nearly the same prediction for every sample: the predicted endpoints spread {spread:.2f} m "
            f"against the ground truth's {truth:.2f} m (ratio {ratio:.2f} < {MIN_SPREAD_RATIO})"
        )
    if heatmap_entropy is not None and heatmap_entropy > MAX_HEATMAP_ENTROPY:
        reasons.append(f"heatmaps spread over the whole grid: entropy {heatmap_entropy:.3f} of uniform (> {MAX_HEATMAP_ENTROPY})")
    return {
        "flagged": bool(reasons),
        "reasons": reasons,
        "samples": int(len(pred_end)),
        "endpoint_spread_m": round(spread, 4),
        "truth_endpoint_spread_m": round(truth, 4),
        "spread_ratio": None if ratio is None else round(ratio, 4),
        "heatmap_entropy": None if heatmap_entropy is None else round(float(heatmap_entropy), 4),
        "thresholds": {
            "min_spread_ratio": MIN_SPREAD_RATIO,
            "max_heatmap_entropy": MAX_HEATMAP_ENTROPY,
            "min_truth_spread_m": MIN_TRUTH_SPREAD_M,
        },
    }


def _subsample(batches: list[EvalBatch], limit: int) -> list[EvalBatch]:
    """At most ``limit`` rows over all batches, evenly spaced within each (in proportion to its size)."""
    total = sum(len(b) for b in batches)
    out = []
    for b in batches:
        n = len(b) if total <= limit else max(1, round(limit * len(b) / total))
        out.append(b.take(np.unique(np.linspace(0, len(b) - 1, n).round().astype(np.int64))))
    return out


@torch.no_grad()
def check_model(
    predictor: LearnedPredictor, stores: Sequence[Path | RemotePath], limit: int = MAX_SAMPLES
) -> dict[str, Any] | None:
    """:func:`verdict` over at most ``limit`` labelled samples of ``stores`` (evenly spaced); None without samples."""
    model = predictor.model
    was_training = model.training
    model.eval()
    batches = []
    for path in stores:
        batch = load_batch(ShardStore(path), predictor.params.num_future)
        if len(batch):
            batches.append(batch)
    if not batches:
        return None
    pred_end, truth_end, entropy = [], [], []
    try:
        for batch in _subsample(batches, limit):
            assert batch.future is not None  # load_batch reads the labels
            pred = predictor(batch)
            top = pred.probs.argmax(axis=1)
            pred_end.append(pred.modes[np.arange(len(top)), top, -1])
            truth_end.append(batch.future[:, -1])
            for a in range(0, len(batch), predictor.batch_size):
                heat = predictor.outputs(batch, slice(a, a + predictor.batch_size)).get("heatmap")
                if heat is not None:
                    entropy.append(normalised_entropy(heat.float().cpu().numpy()).ravel())
    finally:
        model.train(was_training)
    heat_mean = float(np.mean(np.concatenate(entropy))) if entropy else None
    return {"stores": [p.name for p in stores], **verdict(np.concatenate(pred_end), np.concatenate(truth_end), heat_mean)}


def summary(record: dict[str, Any] | None) -> str:
    """One line for the end of training."""
    if record is None:
        return "degenerate-model check: no labelled samples to check"
    if record["flagged"]:
        return f"warning: the model looks degenerate ({record['samples']} samples checked): " + "; ".join(record["reasons"])
    ratio = record["spread_ratio"]
    spread = (
        f"predicted endpoints spread {record['endpoint_spread_m']:.2f} m, ground truth {record['truth_endpoint_spread_m']:.2f} m"
        if ratio is not None
        else f"ground-truth endpoints too alike to judge the spread ({record['truth_endpoint_spread_m']:.2f} m)"
    )
    heat = f"; heatmap entropy {record['heatmap_entropy']:.3f} of uniform" if record["heatmap_entropy"] is not None else ""
    return f"degenerate-model check: not degenerate ({record['samples']} samples: {spread}{heat})"
