"""Per-sample label arrays for the store: the geometric labels plus the rasters drawn from them."""

from __future__ import annotations

from typing import Callable

import numpy as np

from ..grid import BevGrid
from .rasters import heatmaps, route_mask, trajectory_mask
from .samples import LabelParams, SampleLabels


def draw_targets(
    labels: SampleLabels, grid: BevGrid, params: LabelParams, progress: Callable[[int], None] | None = None
) -> dict[str, np.ndarray]:
    """route_mask (N, H, W) uint8, traj_mask (N, h, w) uint8, heatmap (N, F, h, w) float16."""
    n = len(labels)
    h, w = grid.shape
    th, tw = grid.scaled_shape(params.target_scale)
    rm = np.zeros((n, h, w), np.uint8)
    tm = np.zeros((n, th, tw), np.uint8)
    hm = np.zeros((n, params.num_future, th, tw), np.float16)
    scratch = np.zeros((params.num_future, th, tw), np.float32)
    for i in range(n):
        route_mask(labels.route_past[i], labels.route[i], grid, params.road_width_m, out=rm[i])
        trajectory_mask(labels.past[i], labels.future[i], grid, params.road_width_m, params.target_scale, out=tm[i])
        hm[i] = heatmaps(labels.future[i], grid, params.target_scale, out=scratch)
        if progress is not None:
            progress(1)
    return {"route_mask": rm, "traj_mask": tm, "heatmap": hm}


def label_arrays(
    labels: SampleLabels, grid: BevGrid, params: LabelParams, progress: Callable[[int], None] | None = None
) -> dict[str, np.ndarray]:
    """Every per-sample array of the store layout (see ``shards.layout``), keyed by array name."""
    out = {
        "sample_keyframe": labels.keyframe_rank.astype(np.int64),
        "t_ns": labels.t_ns.astype(np.int64),
        "pose": labels.pose.astype(np.float64),
        "future": labels.future,
        "past": labels.past,
        "route": labels.route,
        "route_past": labels.route_past,
        "route_index": labels.route_index.astype(np.int64),
        "route_distance_m": labels.route_distance_m,
    }
    out.update(draw_targets(labels, grid, params, progress))
    return out
