"""From a pose track and a map to per-sample labels: keyframes, future/past ground truth, local route."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field

import numpy as np

from ..errors import ConfigError
from ..geo import world_to_ego
from ..track import PoseTrack
from .keyframes import select_keyframes
from .route import RouteParams, local_route, track_along_route


@dataclass(frozen=True)
class LabelParams:
    """Everything that decides the labels; stored in every shard so a store says how it was made.

    include_current: the ground truth starts at the current keyframe (point 0 ≈ (0, 0)), as in the
        reference; False starts at the next keyframe.
    num_past: how many previous keyframes are stored (nearest first, NaN-padded); samples with fewer
        than ``min_past`` are dropped.
    """

    keyframe_spacing_m: float = 2.0
    num_future: int = 10
    include_current: bool = True
    num_past: int = 10
    min_past: int = 2
    road_width_m: float = 2.0
    target_scale: float = 0.25
    route: RouteParams = field(default_factory=RouteParams)

    def __post_init__(self) -> None:
        for name in ("keyframe_spacing_m", "road_width_m", "target_scale"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ConfigError(f"label parameter {name} must be a positive finite number (got {value})")
        if self.num_future < 1 or self.num_past < 0 or not 0 <= self.min_past <= self.num_past:
            raise ConfigError(
                f"label parameters need num_future ≥ 1 and 0 ≤ min_past ≤ num_past "
                f"(got {self.num_future}, {self.min_past}, {self.num_past})"
            )

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> LabelParams:
        d = dict(d)
        d["route"] = RouteParams(**d.get("route", {}))
        return cls(**d)


@dataclass
class SampleLabels:
    """Labels of N samples (metres, ego frame of each sample's keyframe; NaN pads short rows).

    Attributes:
        track_index: (N,) int64 index into the pose track of each sample's keyframe.
        keyframe_rank: (N,) int64 position of that keyframe among all keyframes of the drive.
        t_ns: (N,) int64 keyframe time.
        pose: (N, 3) float64 UTM x, y, yaw_rad.
        future: (N, F, 2) float32 next keyframes (from the current one when include_current).
        past: (N, P, 2) float32 previous keyframes, nearest first.
        route: (N, R, 2) float32 local route ahead, from the matched vertex, near → far.
        route_past: (N, R, 2) float32 local route behind, nearest first.
        route_index: (N,) int64 matched map vertex.
        route_distance_m: (N,) float32 distance from the vehicle to the matched vertex.
        stats: counts of keyframes, dropped samples and far route matches.
    """

    track_index: np.ndarray
    keyframe_rank: np.ndarray
    t_ns: np.ndarray
    pose: np.ndarray
    future: np.ndarray
    past: np.ndarray
    route: np.ndarray
    route_past: np.ndarray
    route_index: np.ndarray
    route_distance_m: np.ndarray
    stats: dict

    def __len__(self) -> int:
        return len(self.t_ns)


def _pad(rows: np.ndarray, length: int) -> np.ndarray:
    out = np.full((length, 2), np.nan, dtype=np.float32)
    out[: len(rows)] = rows[:length]
    return out


GAP_M = 5.0
"""A step between consecutive keyframes longer than the spacing plus this is a gap in the pose track (a GNSS
dropout, poses missing from the recording): one frame's travel at 10 Hz stays below it up to 180 km/h."""


def gap_after(keyframe_xy: np.ndarray, spacing_m: float) -> np.ndarray:
    """(K,) bool: True where the step from keyframe k to k + 1 is a gap (longer than ``spacing_m`` + :data:`GAP_M`)."""
    steps = np.hypot(*np.diff(keyframe_xy, axis=0).T) if len(keyframe_xy) > 1 else np.zeros(0)
    return np.append(steps > spacing_m + GAP_M, False)


def segment_start(keyframe_xy: np.ndarray, spacing_m: float) -> np.ndarray:
    """(K,) int64: the first keyframe after the last gap (:func:`gap_after`) at or before each keyframe (0 if none)."""
    starts = np.zeros(len(keyframe_xy), np.int64)
    after = np.flatnonzero(gap_after(keyframe_xy, spacing_m)[:-1]) + 1
    starts[after] = after
    return np.maximum.accumulate(starts) if len(starts) else starts


def keyframe_context(
    poses: np.ndarray, match_index: np.ndarray, route_xy: np.ndarray, ranks: np.ndarray, params: LabelParams
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """What a predictor may know at keyframes ``ranks``: (past, route, route_past), ego metres, float32.

    The one definition used by labelling (samples) and by ``predict`` (every keyframe, also those
    without a future). The past stops at a gap in the pose track (:func:`gap_after`): a keyframe after a
    GNSS dropout is given only the keyframes since, as if the drive began there.

    Args:
        poses: (K, 3) every keyframe's UTM x, y (m), yaw (rad).
        match_index: (K,) matched map vertex of each keyframe (:func:`track_along_route`).
        route_xy: (M, 2) the map polyline, UTM.
        ranks: (n,) keyframes to build.

    Returns:
        past (n, P, 2) previous keyframes nearest first; route (n, R, 2) ahead of the matched vertex;
        route_past (n, R, 2) behind it, nearest first — all NaN-padded.
    """
    n, p, r = len(ranks), params.num_past, params.route.points
    past = np.empty((n, p, 2), np.float32)
    route = np.empty((n, r, 2), np.float32)
    route_past = np.empty((n, r, 2), np.float32)
    kxy = poses[:, :2]
    since = segment_start(kxy, params.keyframe_spacing_m)
    for i, rank in enumerate(np.asarray(ranks, np.int64)):
        pose = poses[rank]
        past[i] = _pad(world_to_ego(kxy[max(rank - p, since[rank]) : rank][::-1], pose), p)
        ahead, behind = local_route(route_xy, int(match_index[rank]), pose, r)
        route[i] = _pad(ahead, r)
        route_past[i] = _pad(behind, r)
    return past, route, route_past


def build_labels(
    track: PoseTrack, route_xy: np.ndarray, params: LabelParams = LabelParams(), keyframe_ok: np.ndarray | None = None
) -> SampleLabels:
    """Keyframes of ``track`` and their labels against the map polyline ``route_xy`` (M, 2, UTM).

    A keyframe becomes a sample when it has ``num_future`` future points (counting itself when
    ``include_current``) and ``min_past`` previous keyframes, and ``keyframe_ok`` (K,) bool, when
    given, is True for it (False: no LiDAR scan; such keyframes still give others their past and future).
    A sample whose past or future keyframes span a gap in the pose track (:func:`gap_after`) is dropped
    and counted: its points would not be 2 m apart.
    """
    kf = select_keyframes(track.xy, params.keyframe_spacing_m)
    if keyframe_ok is not None and len(keyframe_ok) != len(kf):
        raise ValueError(f"keyframe_ok has {len(keyframe_ok)} rows for {len(kf)} keyframes")
    poses = track.poses[kf]
    rt = track_along_route(poses[:, :2], route_xy, params.route)
    first_future = 0 if params.include_current else 1
    keep = []
    without_scan = across_gap = 0
    since = segment_start(poses[:, :2], params.keyframe_spacing_m)
    for rank in range(len(kf)):
        if rank < params.min_past:
            continue
        last = rank + first_future + params.num_future  # one past the last future keyframe
        if last > len(kf):
            break
        if keyframe_ok is not None and not keyframe_ok[rank]:
            without_scan += 1
            continue
        if since[last - 1] > max(rank - params.num_past, 0):  # a gap after the first past keyframe
            across_gap += 1
            continue
        keep.append(rank)
    keep_a = np.asarray(keep, dtype=np.int64)
    n, f = len(keep_a), params.num_future
    future = np.empty((n, f, 2), np.float32)
    kxy = poses[:, :2]
    for i, rank in enumerate(keep_a):
        future[i] = world_to_ego(kxy[rank + first_future : rank + first_future + f], poses[rank])
    past, route, route_past = keyframe_context(poses, rt.index, route_xy, keep_a, params)
    stats = {
        "frames": int(len(track)),
        "keyframes": int(len(kf)),
        "samples": int(n),
        "dropped_short_past": int(min(params.min_past, len(kf))),
        "dropped_short_future": int(max(0, len(kf) - params.min_past - n - without_scan - across_gap)),
        "samples_without_scan": without_scan,
        "samples_across_pose_gap": across_gap,
        "route_far_matches": int(rt.far[keep_a].sum()) if n else 0,
        "route_distance_median_m": float(np.median(rt.distance_m[keep_a])) if n else float("nan"),
        "route_distance_max_m": float(np.max(rt.distance_m[keep_a])) if n else float("nan"),
    }
    return SampleLabels(
        track_index=kf[keep_a],
        keyframe_rank=keep_a,
        t_ns=track.t_ns[kf[keep_a]],
        pose=poses[keep_a],
        future=future,
        past=past,
        route=route,
        route_past=route_past,
        route_index=rt.index[keep_a],
        route_distance_m=rt.distance_m[keep_a].astype(np.float32),
        stats=stats,
    )
