"""Per-sample label arrays for the store: the geometric labels, and the rasters drawn from them a block
of rows at a time (they are 0.28 MB per sample on the paper grid, so a drive's worth is never held)."""

from __future__ import annotations

import numpy as np

from ..grid import BevGrid
from .rasters import heatmaps, route_mask, trajectory_mask
from .samples import LabelParams, SampleLabels

RASTER_ARRAYS = ("route_mask", "traj_mask", "heatmap")
"""The per-sample arrays :func:`draw_targets` draws; every other label array comes from :func:`sample_arrays`."""


def draw_targets(labels: SampleLabels, grid: BevGrid, params: LabelParams, rows: range) -> dict[str, np.ndarray]:
    """The rasters of samples ``rows`` (n of them): route_mask (n, H, W) uint8, traj_mask (n, h, w) uint8,
    heatmap (n, F, h, w) float16."""
    n = len(rows)
    h, w = grid.shape
    th, tw = grid.scaled_shape(params.target_scale)
    rm = np.zeros((n, h, w), np.uint8)
    tm = np.zeros((n, th, tw), np.uint8)
    hm = np.zeros((n, params.num_future, th, tw), np.float16)
    scratch = np.zeros((params.num_future, th, tw), np.float32)
    for j, i in enumerate(rows):
        route_mask(labels.route_past[i], labels.route[i], grid, params.road_width_m, out=rm[j])
        trajectory_mask(labels.past[i], labels.future[i], grid, params.road_width_m, params.target_scale, out=tm[j])
        hm[j] = heatmaps(labels.future[i], grid, params.target_scale, out=scratch)
    return {"route_mask": rm, "traj_mask": tm, "heatmap": hm}


def sample_arrays(labels: SampleLabels) -> dict[str, np.ndarray]:
    """The per-sample arrays of the store layout (see ``shards.layout``) other than the rasters, by name."""
    return {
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
