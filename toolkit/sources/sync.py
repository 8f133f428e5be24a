"""Pairing LiDAR scans with poses: the pose of the vehicle at each scan's stamp, and in the LiDAR's gaps."""

from __future__ import annotations

import numpy as np

from ..track import PoseTrack

DEFAULT_MAX_GAP_NS = 250_000_000
"""A scan needs poses on both sides within this much time (0.25 s) to be interpolated."""

SCAN_GAP_PERIODS = 1.5
"""Consecutive scans farther apart than this many scan periods (the median spacing) have scans missing between them."""


def poses_at(track: PoseTrack, t_ns: np.ndarray, max_gap_ns: int = DEFAULT_MAX_GAP_NS) -> tuple[PoseTrack, np.ndarray]:
    """The track interpolated at ``t_ns`` (S,): (poses of the usable stamps, their indices into ``t_ns``).

    Position is linear in time, yaw is interpolated along the shorter arc. A stamp is usable when
    it lies between two poses that are at most ``max_gap_ns`` apart (or coincides with a pose).
    ``t_ns`` must strictly increase (a pose track's times do).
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


def stamp_order(t_ns: np.ndarray) -> tuple[np.ndarray, int, int]:
    """(indices (U,) that put the stamps ``t_ns`` (S,) in time order, keeping the first of equal stamps;
    how many stamps are earlier than the one before them; how many repeat an earlier stamp)."""
    t_ns = np.asarray(t_ns, np.int64)
    order = np.argsort(t_ns, kind="stable")
    first = np.concatenate([[True], np.diff(t_ns[order]) > 0]) if len(t_ns) else np.zeros(0, bool)
    return order[first], int(np.count_nonzero(np.diff(t_ns) < 0)), int(np.count_nonzero(~first))


def gap_times(t_ns: np.ndarray, periods: float = SCAN_GAP_PERIODS) -> np.ndarray:
    """Nominal scan times (G,) int64 inside the gaps of the strictly increasing scan stamps ``t_ns`` (S,).

    The scan period is the median spacing; a gap longer than ``periods`` periods gets
    round(gap / period) − 1 times, evenly spaced strictly between its two scans.
    """
    t_ns = np.asarray(t_ns, np.int64)
    if len(t_ns) < 3:
        return np.zeros(0, np.int64)
    dt = np.diff(t_ns)
    period = float(np.median(dt))
    out = [np.zeros(0, np.int64)]
    for i in np.flatnonzero(dt > periods * period):
        m = int(round(dt[i] / period)) - 1
        out.append(t_ns[i] + (dt[i] * np.arange(1, m + 1, dtype=np.int64)) // (m + 1))
    return np.concatenate(out)


def scan_aligned(
    track: PoseTrack, scan_t: np.ndarray, max_gap_ns: int = DEFAULT_MAX_GAP_NS
) -> tuple[PoseTrack, np.ndarray, dict]:
    """One pose per scan, in stamp order, and poses at nominal scan times where scans are missing.

    Scans are put in stamp order (a stamp is when the sweep was taken; message order is only when it
    was logged) and of scans sharing a stamp the first is kept. Inside a gap of the LiDAR longer than
    :data:`SCAN_GAP_PERIODS` periods, poses are interpolated at nominal scan times, so keyframes
    follow the pose track whatever scans are missing. A time needs poses around it (``max_gap_ns``).

    Args:
        track: the recording's pose track.
        scan_t: (S,) int64 scan stamps, ns, in message order.

    Returns:
        (track of N poses with strictly increasing times and ``frame_index`` = the scan, -1 where none;
        (N,) int64 scan indices into ``scan_t``, -1 where no scan; notes for the recording).
    """
    scan_t = np.asarray(scan_t, np.int64)
    order, back, dup = stamp_order(scan_t)
    fill = gap_times(scan_t[order])
    t_all = np.concatenate([scan_t[order], fill])
    scan_all = np.concatenate([order, np.full(len(fill), -1, np.int64)])
    by_time = np.argsort(t_all, kind="stable")
    out, idx = poses_at(track, t_all[by_time], max_gap_ns)
    scans = scan_all[by_time][idx]
    out.frame_index = scans
    notes: dict = {
        "scans_without_pose": int(len(order) - np.count_nonzero(scans >= 0)),
        "scan_pose": f"poses interpolated to each scan stamp (gap ≤ {max_gap_ns / 1e9:g} s)",
    }
    filled = int(np.count_nonzero(scans < 0))
    if filled:
        notes["poses_in_scan_gaps"] = (
            f"{filled} poses interpolated at nominal scan times where the LiDAR has gaps longer than "
            f"{SCAN_GAP_PERIODS:g} scan periods; their keyframes have no scan (keyframes/scan_index -1)"
        )
    if back or dup:
        notes["scan_order"] = (
            f"{back} scans are stamped earlier than the scan before them and are used in stamp order; "
            f"{dup} scans repeat an earlier scan's stamp and are dropped (the first is kept)"
        )
    return out, scans, notes
