"""The shard store layout: one zarr v3 group per recording. The single source of truth for array
names, dtypes, shapes and chunking, used by the writer, the reader, ``inspect`` and docs/formats.md.

Three kinds of arrays (first axis):
- ``track/*``: every pose frame of the recording (T), times strictly increasing — lets ``topotraj label``
  recompute labels; with a LiDAR also the frames whose scan is missing (a gap-free track);
- ``keyframes/*`` and ``bev``: every keyframe (K) — the BEV is per keyframe so label changes that keep
  the keyframes never need the LiDAR again. ``keyframes/scan_index`` −1 marks a keyframe without a
  scan (missing or refused): its ``bev`` row is all zero and it is never a sample, only the past or
  future of others;
- everything at the root: one row per sample (N); ``sample_keyframe`` points into the keyframes.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from ..grid import BevGrid

if TYPE_CHECKING:
    from ..labels.samples import LabelParams

SCHEMA_NAME = "topotraj.shard"
SCHEMA_VERSION = 1
STORE_SUFFIX = ".zarr"
PARTIAL_SUFFIX = ".zarr.partial"

SAMPLES_PER_SHARD = 64
"""Large per-sample arrays: one sample per inner chunk, this many per shard file."""

LARGE_ROW_BYTES = 4 * 1024
"""Arrays whose row is at least this big get per-sample chunks inside shards; smaller ones one chunk."""


@dataclass(frozen=True)
class ArraySpec:
    """One array of the store: name (path in the group), dtype, trailing shape, axis, meaning."""

    name: str
    dtype: str
    tail: tuple[int, ...]
    axis: str  # "T" track frames, "K" keyframes, "N" samples
    doc: str
    optional: bool = False


def array_specs(grid: BevGrid, num_future: int, num_past: int, route_points: int, target_scale: float) -> list[ArraySpec]:
    """All arrays of a store for the given grid and label sizes."""
    h, w = grid.shape
    th, tw = grid.scaled_shape(target_scale)
    f, p, r = num_future, num_past, route_points
    return [
        ArraySpec("track/t_ns", "int64", (), "T", "pose time, ns, strictly increasing (KITTI: local time read as UTC)"),
        ArraySpec("track/pose", "float64", (3,), "T", "UTM easting, northing (m), yaw (rad, 0 = east, CCW)"),
        ArraySpec("track/latlon", "float64", (2,), "T", "WGS84 latitude, longitude (deg)"),
        ArraySpec(
            "track/frame_index",
            "int64",
            (),
            "T",
            "index of the pose in its source: oxts file number; MCAP/bag with LiDAR: the scan (-1: interpolated in a "
            "gap of the LiDAR); else the pose message number",
        ),
        ArraySpec("keyframes/track_index", "int64", (), "K", "row of track/* of each keyframe"),
        ArraySpec("keyframes/t_ns", "int64", (), "K", "keyframe time, ns"),
        ArraySpec("keyframes/pose", "float64", (3,), "K", "keyframe UTM x, y (m), yaw (rad)"),
        ArraySpec(
            "keyframes/scan_index",
            "int64",
            (),
            "K",
            "scan of the source rasterised for this keyframe; -1: no scan (missing or refused): all-zero bev row, no sample",
            optional=True,
        ),
        ArraySpec("keyframes/scan_dt_ns", "int64", (), "K", "scan time minus keyframe time, ns (0 where no scan)", optional=True),
        ArraySpec(
            "bev",
            "uint8",
            (3, h, w),
            "K",
            "LiDAR BEV: intensity, height, density, quantised v·255 (all zero where keyframes/scan_index is -1)",
            optional=True,
        ),
        ArraySpec("sample_keyframe", "int64", (), "N", "row of keyframes/* (and bev) of each sample; always one with a scan"),
        ArraySpec("t_ns", "int64", (), "N", "sample time, ns"),
        ArraySpec("pose", "float64", (3,), "N", "sample UTM x, y (m), yaw (rad)"),
        ArraySpec("future", "float32", (f, 2), "N", "future ground truth, ego metres (x right, y forward), near → far"),
        ArraySpec("past", "float32", (p, 2), "N", "past keyframes, ego metres, nearest first, NaN-padded"),
        ArraySpec("route", "float32", (r, 2), "N", "local route ahead from the matched vertex, ego metres, NaN-padded"),
        ArraySpec("route_past", "float32", (r, 2), "N", "local route behind, ego metres, nearest first, NaN-padded"),
        ArraySpec("route_index", "int64", (), "N", "matched map vertex"),
        ArraySpec("route_distance_m", "float32", (), "N", "distance vehicle → matched map vertex, m"),
        ArraySpec("route_mask", "uint8", (h, w), "N", "route drawn 0/1 on the full grid (input channel 4)"),
        ArraySpec("traj_mask", "uint8", (th, tw), "N", "past + future ground truth drawn 0/1 at target scale"),
        ArraySpec("heatmap", "float16", (f, th, tw), "N", "one Gaussian per future waypoint at target scale"),
    ]


def specs_by_name(grid: BevGrid, params: LabelParams) -> dict[str, ArraySpec]:
    """:func:`array_specs` for ``grid`` and the label sizes of ``params``, by array name."""
    specs = array_specs(grid, params.num_future, params.num_past, params.route.points, params.target_scale)
    return {s.name: s for s in specs}


def chunking(spec: ArraySpec, n: int) -> tuple[tuple[int, ...], tuple[int, ...] | None]:
    """(chunks, shards) for an array of ``n`` rows."""
    row_bytes = int(np.prod(spec.tail, dtype=np.int64)) * np.dtype(spec.dtype).itemsize
    n = max(n, 1)
    if row_bytes >= LARGE_ROW_BYTES:
        return (1, *spec.tail), (min(SAMPLES_PER_SHARD, n), *spec.tail)
    return (n, *spec.tail), None


LABEL_ARRAYS = (
    "sample_keyframe t_ns pose future past route route_past route_index route_distance_m route_mask traj_mask heatmap".split()
)
"""The arrays ``topotraj label`` rewrites."""
