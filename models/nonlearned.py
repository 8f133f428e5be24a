"""Non-learned predictors: constant velocity & yaw, and route following (SPEC §6).

Plain numpy over the batch; same :class:`Prediction` type as the learned models. They read only the
sample fields a deployed system would have at that moment: the past keyframes and the local route.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from topotraj.models.zoo.registry import NONLEARNED as NAMES
from topotraj.toolkit.eval.prediction import Prediction


@dataclass(frozen=True)
class WaypointSpacing:
    """Where the predicted waypoints lie along the path: ``start_m + step_m · i`` for i < count.

    The reference constant-velocity model puts them at 2, 4, …, 20 m (start 2 m).
    """

    count: int = 10
    step_m: float = 2.0
    start_m: float = 2.0

    @property
    def distances_m(self) -> np.ndarray:
        return self.start_m + self.step_m * np.arange(self.count)


def constant_velocity(past: np.ndarray, spacing: WaypointSpacing = WaypointSpacing()) -> Prediction:
    """Constant velocity & yaw: heading θ = atan2(dx, dy) of past[0] − past[1], waypoints along θ.

    Args:
        past: (B, P, 2) previous keyframes in ego metres, nearest first (P ≥ 2).
    """
    past = np.asarray(past, np.float64)
    d = past[:, 0] - past[:, 1]
    theta = np.arctan2(d[:, 0], d[:, 1])  # angle from +y (forward), positive to the right
    s = spacing.distances_m
    traj = np.stack([np.sin(theta)[:, None] * s, np.cos(theta)[:, None] * s], axis=-1)
    return Prediction.single(traj)


def project_onto_polyline(poly: np.ndarray, point: np.ndarray) -> float:
    """Arc length (m) along ``poly`` (R, 2) of the point of the polyline nearest to ``point`` (2,)."""
    a, b = poly[:-1], poly[1:]
    ab = b - a
    den = np.einsum("ij,ij->i", ab, ab)
    t = np.clip(np.einsum("ij,ij->i", point - a, ab) / np.where(den > 0, den, 1.0), 0.0, 1.0)
    foot = a + t[:, None] * ab
    i = int(np.argmin(np.hypot(*(foot - point).T)))
    seg = np.sqrt(den)
    return float(seg[:i].sum() + t[i] * seg[i])


def follow_route(route_past: np.ndarray, route: np.ndarray, spacing: WaypointSpacing = WaypointSpacing()) -> Prediction:
    """Follow the local route: from the point of the route nearest the vehicle, waypoints every
    ``step_m`` along it (what the map alone gives, with no LiDAR and no learning).

    Args:
        route_past: (B, R, 2) route behind the matched vertex, nearest first, NaN-padded.
        route: (B, R, 2) route from the matched vertex forward, NaN-padded.
    """
    from topotraj.toolkit.geo import interpolate_at  # here: the CLI lists NONLEARNED at start, without pyproj and cv2
    from topotraj.toolkit.labels.rasters import join_past_future

    out = np.zeros((len(route), spacing.count, 2))
    for b in range(len(route)):  # R ≤ 100 points each; the per-sample work is a projection
        behind = route_past[b][~np.isnan(route_past[b]).any(axis=1)]
        ahead = route[b][~np.isnan(route[b]).any(axis=1)]
        poly = join_past_future(behind, ahead)
        if len(poly) < 2:
            out[b] = np.column_stack([np.zeros(spacing.count), spacing.distances_m])
            continue
        s0 = project_onto_polyline(poly, np.zeros(2))
        s = s0 + spacing.distances_m
        total = float(np.hypot(*np.diff(poly, axis=0).T).sum())
        pts = interpolate_at(poly, np.minimum(s, total))
        beyond = s - total
        if (beyond > 0).any():  # past the end of the map: keep going straight along the last segment
            tail = poly[-1] - poly[-2]
            tail = tail / max(np.hypot(*tail), 1e-9)
            pts = np.where((beyond > 0)[:, None], poly[-1] + beyond[:, None] * tail, pts)
        out[b] = pts
    return Prediction.single(out)


NONLEARNED = NAMES
"""Names the CLI accepts for the non-learned predictors (the registry's table)."""


def predict(
    model: str, past: np.ndarray, route_past: np.ndarray, route: np.ndarray, spacing: WaypointSpacing = WaypointSpacing()
) -> Prediction:
    """Run the non-learned predictor called ``model`` ("const-vel" or "route") on a batch."""
    if model == "const-vel":
        return constant_velocity(past, spacing)
    if model == "route":
        return follow_route(route_past, route, spacing)
    raise ValueError(f"unknown non-learned model {model!r}; choose one of {', '.join(NONLEARNED)}")
