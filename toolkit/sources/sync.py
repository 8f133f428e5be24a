"""Pairing LiDAR scans with poses: the pose of the vehicle at each scan's stamp."""

from __future__ import annotations

import numpy as np

from ..track import PoseTrack

DEFAULT_MAX_GAP_NS = 250_000_000
"""A scan needs poses on both sides within this much time (0.25 s) to be interpolated."""


def poses_at(track: PoseTrack, t_ns: np.ndarray, max_gap_ns: int = DEFAULT_MAX_GAP_NS) -> tuple[PoseTrack, np.ndarray]:
    """The track interpolated at ``t_ns`` (S,): (poses of the usable stamps, their indices into ``t_ns``).

    Position is linear in time, yaw is interpolated along the shorter arc. A stamp is usable when
    it lies between two poses that are at most ``max_gap_ns`` apart (or coincides with a pose).
    """
    t_ns = np.asarray(t_ns, np.int64)
    tt = track.t_ns
    hi = np.searchsorted(tt, t_ns, side="left")
    exact = (hi < len(tt)) & (tt[np.minimum(hi, len(tt) - 1)] == t_ns)
    lo = np.clip(hi - 1, 0, len(tt) - 1)
    hi_c = np.clip(hi, 0, len(tt) - 1)
    inside = (hi > 0) & (hi < len(tt)) & ((tt[hi_c] - tt[lo]) <= max_gap_ns)
    ok = exact | inside
    idx = np.flatnonzero(ok)
    lo, hi_c, exact = lo[idx], hi_c[idx], exact[idx]
    lo = np.where(exact, hi_c, lo)
    span = (tt[hi_c] - tt[lo]).astype(np.float64)
    w = np.where(span > 0, (t_ns[idx] - tt[lo]) / np.where(span > 0, span, 1.0), 0.0)
    xy = track.xy[lo] + w[:, None] * (track.xy[hi_c] - track.xy[lo])
    dyaw = np.angle(np.exp(1j * (track.yaw_rad[hi_c] - track.yaw_rad[lo])))
    yaw = track.yaw_rad[lo] + w * dyaw
    latlon = None
    if track.latlon is not None:
        latlon = track.latlon[lo] + w[:, None] * (track.latlon[hi_c] - track.latlon[lo])
    out = PoseTrack(
        t_ns=t_ns[idx],
        xy=xy,
        yaw_rad=yaw,
        crs=track.crs,
        heading_source=track.heading_source,
        latlon=latlon,
        alt_m=None if track.alt_m is None else track.alt_m[lo],
        frame_index=idx.astype(np.int64),
        source=track.source,
        meta=dict(track.meta),
    )
    return out, idx
