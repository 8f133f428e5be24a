"""Trajectory metrics: the paper's aligned distance, its corrected twin, and the standard pointwise metrics.

Everything here is a pure, vectorised function over plain numpy arrays (SPEC §8, docs/metrics.md):

- trajectories are ``(..., T, 2)`` arrays of waypoints in metres, ego frame (x = right, y = forward);
- predictions are ``(B, K, T, 2)`` (K modes per sample) or ``(B, T, 2)`` (one mode); ground truth is ``(B, T, 2)``;
- mode probabilities ``(B, K)`` rank the modes ("top k" = the k most probable, ties broken by the lower mode
  index); ``probs=None`` means the modes are already ranked, mode 0 first;
- every metric function returns one value per sample ``(B,)`` (or per sample and mode ``(B, K)``); rates are
  per-sample 0/1 indicators whose mean is the rate. :func:`summarise` averages them into a report.

The *aligned distance* resamples both curves at ``samples`` evenly spaced values of the ground truth's dominant
coordinate and measures the distance across that coordinate. ``variant="paper"`` reproduces the authors' reference
(which calls ``np.interp`` and so silently assumes increasing coordinates) bit for bit, including its output on
curves that do not increase; ``variant="aligned"`` resamples any curve correctly (first crossing along the curve)
and takes FDE at the ground truth's far end whichever way it runs.

One module of ~640 lines on purpose: the resampling kernels, the aligned distance built on them and the metrics
that read it share private array conventions (row-wise curves, rank order), and the two variants stay side by
side where a reader can compare them.
"""

from __future__ import annotations

from typing import Literal, NamedTuple, Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "AlignedDistance",
    "MissKind",
    "Variant",
    "aligned_distance",
    "fde_top",
    "hausdorff",
    "hit_rate_k",
    "min_ade_k",
    "min_ade_pointwise",
    "min_fde_pointwise",
    "miss_rate",
    "per_sample",
    "rank_modes",
    "summarise",
]

Variant = Literal["paper", "aligned"]
MissKind = Literal["endpoint", "max"]
F64 = NDArray[np.float64]

#: Resampling positions of the reference (``interp_l2_distance(..., samples=20)``).
PAPER_SAMPLES = 20
#: Hit / miss threshold of the paper (HitRate_{k,2m}), Argoverse and nuScenes, metres.
DEFAULT_THRESHOLD_M = 2.0
# Rows (sample-mode pairs) per block of the sorted-curve kernel (its temporaries stay near the CPU caches) and per
# outer chunk of aligned_distance (bounds memory to some tens of MB whatever B is).
_BLOCK_ROWS = 4096
_OUTER_ROWS = 131072
_HAUSDORFF_ROWS = 1024
_SLOW_ROWS = 4096  # rows per call of the first-crossing per-key loop


class AlignedDistance(NamedTuple):
    """Aligned-distance statistics per sample and mode, metres, each ``(B, K)`` (or ``(B,)`` for 3-D input)."""

    ade: F64
    """Mean of the ``samples`` resampled distances."""
    fde: F64
    """Distance at the last resampled position (the ground truth's far end along the dominant axis)."""
    max: F64
    """Largest resampled distance (the paper's hit criterion is ``max < 2 m``)."""


# ---------------------------------------------------------------------------------------------------------------
# input handling
# ---------------------------------------------------------------------------------------------------------------


def _as_modes(pred: ArrayLike) -> tuple[NDArray[np.floating], bool]:
    """``pred`` as ``(B, K, T, 2)`` plus whether it came in as ``(B, T, 2)``."""
    p = np.asarray(pred)
    if p.ndim == 3:
        p, squeezed = p[:, None], True
    elif p.ndim == 4:
        squeezed = False
    else:
        raise ValueError(f"predictions must be (B, K, T, 2) or (B, T, 2), got shape {p.shape}")
    if p.shape[-1] != 2 or p.shape[-2] < 1 or p.shape[1] < 1:
        raise ValueError(f"predictions must be (B, K, T, 2) with K, T >= 1, got shape {p.shape}")
    if not (np.issubdtype(p.dtype, np.floating) or np.issubdtype(p.dtype, np.integer)):
        raise ValueError(f"predictions must be real numbers, got dtype {p.dtype}")
    return p, squeezed


def _as_gt(gt: ArrayLike, batch: int) -> NDArray[np.floating]:
    g = np.asarray(gt)
    if g.ndim != 3 or g.shape[-1] != 2 or g.shape[1] < 1:
        raise ValueError(f"ground truth must be (B, T, 2) with T >= 1, got shape {g.shape}")
    if g.shape[0] != batch:
        raise ValueError(f"ground truth has {g.shape[0]} samples but the predictions have {batch}")
    if not (np.issubdtype(g.dtype, np.floating) or np.issubdtype(g.dtype, np.integer)):
        raise ValueError(f"ground truth must be real numbers, got dtype {g.dtype}")
    return g


def _f64(a: object) -> F64:
    """``a`` as a float64 array (rates: booleans become 0.0 / 1.0)."""
    return np.asarray(a, dtype=np.float64)


def _check_variant(variant: str) -> None:
    if variant not in ("paper", "aligned"):
        raise ValueError(f"unknown aligned-distance variant {variant!r}; use 'paper' or 'aligned'")


def _check_k(k: int, modes: int) -> None:
    if not 1 <= k <= modes:
        raise ValueError(f"k = {k} is outside 1..{modes} (the predictions have {modes} mode(s))")


def rank_modes(probs: ArrayLike | None, batch: int, modes: int) -> NDArray[np.intp]:
    """Mode indices from most to least probable, ``(B, K)``.

    ``probs`` is ``(B, K)`` (any real scores; higher ranks first; ties keep the lower mode index first) or
    ``None`` (the modes are already ranked: ``[0, 1, ..., K-1]`` for every sample).
    """
    if probs is None:
        return np.broadcast_to(np.arange(modes, dtype=np.intp), (batch, modes))
    pr = np.asarray(probs, dtype=np.float64)
    if pr.shape != (batch, modes):
        raise ValueError(f"probabilities must be (B, K) = ({batch}, {modes}), got shape {pr.shape}")
    return np.argsort(-pr, axis=1, kind="stable")


def _sorted_by_rank(values: np.ndarray, order: NDArray[np.intp]) -> np.ndarray:
    """``values`` (B, K, ...) with the mode axis put in rank order."""
    idx = order.reshape(order.shape + (1,) * (values.ndim - 2))
    return np.take_along_axis(values, idx, axis=1)


# ---------------------------------------------------------------------------------------------------------------
# row-wise resampling kernels: every row n is one curve, xp (n, L) its key coordinate, fp (n, L) the other one,
# keys (n, S) float64 where to evaluate it; the results are (n, S) float64.
# ---------------------------------------------------------------------------------------------------------------


def _linspace_rows(start: np.ndarray, stop: np.ndarray, num: int) -> F64:
    """``np.linspace(start[n], stop[n], num)`` for every row, bit-identical to the scalar calls, ``(n, num)``.

    Done here rather than by one vectorised ``np.linspace`` because numpy switches *all* rows to its denormal-safe
    formula as soon as one row has a zero step; the per-row choice is what a loop of scalar calls gives. The
    arithmetic runs in the inputs' float type (float32 ground truth gives float32 keys, as in the reference).
    """
    dt = start.dtype if np.issubdtype(start.dtype, np.inexact) else np.dtype(np.float64)
    start = start.astype(dt, copy=False)
    stop = stop.astype(dt, copy=False)
    delta = np.subtract(stop, start, dtype=dt)[:, None]  # (n, 1)
    ramp = np.arange(num, dtype=dt)  # (num,)
    div = num - 1
    if div > 0:
        step = delta / div
        y = ramp * step
        zero = step[:, 0] == 0
        if zero.any():
            y[zero] = (ramp / div) * delta[zero]
    else:
        y = ramp * delta
    y += start[:, None]
    if num > 1:
        y[:, -1] = stop
    return _f64(y)


def _lerp_like_numpy(keys: F64, x0: F64, x1: F64, f0: F64, f1: F64, unused: NDArray[np.bool_] | None = None) -> F64:
    """numpy interp's segment formula: ``slope*(x - x0) + f0``, and its NaN fallbacks, elementwise.

    ``unused`` marks entries whose result the caller overwrites; they skip the (rare, slow) fallback.
    """
    with np.errstate(all="ignore"):  # 0/0 and inf arithmetic are part of the formula (and of its fallbacks)
        slope = f1 - f0
        slope /= x1 - x0
        out = keys - x0
        out *= slope
        out += f0
        bad = np.isnan(out)
        if unused is not None:
            bad &= ~unused
        if bad.any():
            # "If we get nan in one direction, try the other" (compiled_base.c)
            out[bad] = slope[bad] * (keys[bad] - x1[bad]) + f1[bad]
            still = bad & np.isnan(out) & (f0 == f1)
            out[still] = f0[still]
    return out


def _interp_sorted(keys: F64, xp: F64, fp: F64) -> F64:
    """``np.interp(keys[n], xp[n], fp[n])`` for rows whose ``xp`` is non-decreasing (no NaN), bit-identical.

    On a non-decreasing ``xp`` numpy's guessed binary search always lands on ``j`` = the last index with
    ``xp[j] <= key`` (``-1`` below the range), whatever the guess, so ``j`` is a count and needs no search. Rows
    that are not sorted get meaningless values (and no error), so callers may run this on every row and overwrite.
    """
    n, L = xp.shape
    cnt = np.zeros(keys.shape, dtype=np.int8 if L < 127 else np.intp)
    le = np.empty(keys.shape, dtype=bool)
    for i in range(L):
        np.less_equal(xp[:, i : i + 1], keys, out=le)
        cnt += le.view(np.int8) if cnt.dtype == np.int8 else le
    # j = cnt - 1 in -1 .. L-1; gather at j clipped to 0 .. L-1 (so j = -1 reads fp[0] and j = L-1 reads fp[L-1])
    flat = (np.arange(n, dtype=np.intp) * L)[:, None] + np.clip(cnt, 1, L).astype(np.intp)
    flat -= 1
    xpf, fpf = xp.ravel(), fp.ravel()
    x0, f0 = xpf.take(flat), fpf.take(flat)
    np.minimum(flat + 1, (np.arange(1, n + 1, dtype=np.intp) * L - 1)[:, None], out=flat)
    x1, f1 = xpf.take(flat), fpf.take(flat)
    # arr_interp's branches: j == -1 -> fp[0], j == len - 1 (or len) -> fp[-1], xp[j] == key -> fp[j], else segment;
    # with the clipped gather the first three all read f0
    use_f0 = x0 == keys
    use_f0 |= cnt == 0
    use_f0 |= cnt == L
    out = _lerp_like_numpy(keys, x0, x1, f0, f1, use_f0)
    np.copyto(out, f0, where=use_f0)
    nan = np.isnan(keys)
    if nan.any():
        np.copyto(out, keys, where=nan)
    return out


def _interp_rows(keys: F64, xp: F64, fp: F64) -> F64:
    """``np.interp(keys[r], xp[r], fp[r])`` for each row ``r``: what the reference computes on rows whose ``xp``
    is not sorted (np.interp does not check), NaN rows included. A plain loop: it is bit-identical by construction
    and faster per row than a vectorised emulation of numpy's guessed binary search (bench/bench_metrics.py)."""
    out = np.empty(keys.shape, dtype=np.float64)
    for r in range(len(xp)):
        out[r] = np.interp(keys[r], xp[r], fp[r])
    return out


def _interp_first_crossing(keys: F64, xp: F64, fp: F64) -> F64:
    """Point of each polyline at each key coordinate, for any (non-monotone) ``xp``; finite inputs, L >= 2.

    Walking along the curve from its first point, the first *event* wins: a vertex whose coordinate equals the key,
    or a segment whose open coordinate interval contains it (then the segment is linearly interpolated from its
    lower-coordinate end, the formula np.interp uses). A key below (above) every vertex clamps to the first vertex of
    least (greatest) coordinate. On a strictly monotone curve this is exactly ``np.interp`` on the curve ordered by
    increasing coordinate.
    """
    n, L = xp.shape
    out = np.empty(keys.shape, dtype=np.float64)
    for lo in range(0, n, _BLOCK_ROWS):
        sl = slice(lo, lo + _BLOCK_ROWS)
        out[sl] = _first_crossing_block(keys[sl], xp[sl], fp[sl])
    return out


def _first_crossing_block(keys: F64, xp: F64, fp: F64) -> F64:
    n, L = xp.shape
    none = 2 * L - 1  # event codes in arc order: vertex i = 2i, segment i (vertices i, i+1) = 2i + 1
    seg_lo = np.minimum(xp[:, :-1], xp[:, 1:])
    seg_hi = np.maximum(xp[:, :-1], xp[:, 1:])
    event = np.full(keys.shape, none, dtype=np.int8 if none < 127 else np.intp)
    hit = np.empty(keys.shape, dtype=bool)
    inside = np.empty(keys.shape, dtype=bool)
    for i in range(L - 1, -1, -1):  # latest event first, so that the earliest one is written last
        np.equal(xp[:, i : i + 1], keys, out=hit)
        np.copyto(event, 2 * i, where=hit)
        if i:
            np.less(seg_lo[:, i - 1 : i], keys, out=hit)
            np.less(keys, seg_hi[:, i - 1 : i], out=inside)
            hit &= inside
            np.copyto(event, 2 * i - 1, where=hit)
    code = event.astype(np.intp)
    idx = code >> 1  # the vertex, or the segment's first vertex
    missing = code == none
    if missing.any():  # outside the curve's range: clamp to its first vertex of least / greatest coordinate
        beyond = np.where(keys < xp.min(axis=1)[:, None], xp.argmin(axis=1)[:, None], xp.argmax(axis=1)[:, None])
        np.copyto(idx, beyond, where=missing)
    on_segment = (code & 1).astype(bool)
    on_segment &= ~missing
    base = (np.arange(n, dtype=np.intp) * L)[:, None]
    xpf, fpf = xp.ravel(), fp.ravel()
    vertex_value = fpf.take(base + idx)
    if not on_segment.any():
        return _f64(vertex_value)
    seg = np.minimum(idx, L - 2)
    up = (xp[:, :-1] < xp[:, 1:]).ravel().take((np.arange(n, dtype=np.intp) * (L - 1))[:, None] + seg)
    down = ~up
    i_lo = base + seg + down  # the segment's lower-coordinate end: vertex seg, or seg + 1 where it runs down
    i_hi = base + seg + up
    val = _lerp_like_numpy(keys, xpf.take(i_lo), xpf.take(i_hi), fpf.take(i_lo), fpf.take(i_hi), ~on_segment)
    np.copyto(val, vertex_value, where=~on_segment)
    return val


def _resample(keys: F64, xp: F64, fp: F64, reps: int, variant: Variant) -> F64:
    """Read curves at keys: ``xp``, ``fp`` (n, L) with n = b·reps, row r read at ``keys[r // reps]`` (b, S) -> (n, S).

    ``paper``: np.interp's exact output row by row (sorted kernel for the sorted rows, the usual case; the others are
    redone by ``np.interp`` row by row). ``aligned``: first crossing (strictly increasing rows by the sorted kernel, strictly
    decreasing ones by the same kernel read backwards, the others by :func:`_interp_first_crossing`); rows with a
    non-finite value give NaN. The sorted kernel runs in blocks of ``_BLOCK_ROWS`` rows; the slow rows of the whole
    call are collected and handled together, so their per-key loops cost little Python time.
    """
    n, L = xp.shape
    S = keys.shape[1]
    finite = np.asarray(np.isfinite(xp).all(axis=1) & np.isfinite(fp).all(axis=1), dtype=bool)
    finite &= np.isfinite(keys).all(axis=1).repeat(reps)
    if L == 1:  # arr_interp's one-point branch: fp[0] for every key (NaN keys included)
        out = np.repeat(fp, S, axis=1)
        if variant == "aligned":
            out[~finite] = np.nan
        return out
    out = np.empty((n, S), dtype=np.float64)
    with np.errstate(all="ignore"):
        step = max(1, _BLOCK_ROWS // reps) * reps
        for lo in range(0, n, step):
            hi = min(n, lo + step)
            kb = keys[lo // reps : hi // reps]
            out[lo:hi] = _interp_sorted(kb if reps == 1 else np.repeat(kb, reps, axis=0), xp[lo:hi], fp[lo:hi])
        d = xp[:, 1:] - xp[:, :-1]
        if variant == "paper":
            slow = np.flatnonzero(~np.all(d >= 0, axis=1))
            out[slow] = _interp_rows(keys[slow // reps], xp[slow], fp[slow])
            return out
        dec = np.all(d < 0, axis=1)
        other = np.flatnonzero(finite & ~dec & ~np.all(d > 0, axis=1))
        dec = np.flatnonzero(finite & dec)
        if dec.size:  # a strictly decreasing curve is the increasing one read backwards
            x, f = np.ascontiguousarray(xp[dec, ::-1]), np.ascontiguousarray(fp[dec, ::-1])
            out[dec] = _interp_sorted(keys[dec // reps], x, f)
        for lo in range(0, other.size, _SLOW_ROWS):
            rows = other[lo : lo + _SLOW_ROWS]
            out[rows] = _interp_first_crossing(keys[rows // reps], xp[rows], fp[rows])
        out[~finite] = np.nan
    return out


# ---------------------------------------------------------------------------------------------------------------
# aligned distance
# ---------------------------------------------------------------------------------------------------------------


def _aligned_block(p: np.ndarray, g: np.ndarray, variant: Variant, samples: int) -> F64:
    """Resampled distances ``(b, K, S)`` for one block of ``p`` (b, K, Tp, 2) against ``g`` (b, Tg, 2)."""
    b, K, Tp, _ = p.shape
    use_y = np.abs(g[:, -1, 1]) > np.abs(g[:, -1, 0])  # the reference's test on the GT's last point
    uy = use_y[:, None]
    g_key = np.where(uy, g[..., 1], g[..., 0])  # (b, Tg), the GT's dtype: the keys are computed in it
    g_val = np.where(uy, g[..., 0], g[..., 1])
    lo, hi = g_key.min(axis=1), g_key.max(axis=1)
    keys = _linspace_rows(lo, hi, samples)  # (b, S) float64, ascending
    if variant == "aligned":
        # run the keys the way the GT travels, so that the last one (FDE) is at the GT's far end: a GT that ends
        # nearer its least coordinate (a left turn along -x) gets them in descending order
        end = g_key[:, -1].astype(np.float64)
        back = (hi.astype(np.float64) - end) > (end - lo.astype(np.float64))
        keys[back] = keys[back, ::-1]
    p_key = np.where(uy[..., None], p[..., 1], p[..., 0]).astype(np.float64).reshape(b * K, Tp)
    p_val = np.where(uy[..., None], p[..., 0], p[..., 1]).astype(np.float64).reshape(b * K, Tp)
    g_res = _resample(keys, g_key.astype(np.float64), g_val.astype(np.float64), 1, variant)  # (b, S)
    p_res = _resample(keys, p_key, p_val, K, variant).reshape(b, K, samples)
    with np.errstate(all="ignore"):
        lat = p_res - g_res[:, None, :]  # across the dominant axis
        sq = lat * lat
        if not np.isfinite(keys).all():
            # the reference's along-axis component, keys - keys, is 0 except for non-finite keys
            along = keys - keys
            sq += (along * along)[:, None, :]
        return np.sqrt(sq, out=sq)


def aligned_distance(pred: ArrayLike, gt: ArrayLike, variant: Variant = "paper", samples: int = PAPER_SAMPLES) -> AlignedDistance:
    """The paper's aligned distance between predictions and ground truth (SPEC §8), per sample and mode.

    Take the ground truth's last point (x1, y1). If ``|y1| > |x1|`` the key axis is y, else x. Both curves are
    resampled at ``samples`` evenly spaced key values from the ground truth's minimum to its maximum key coordinate;
    at each key, the distance is the difference of the two curves' other coordinate (clamped to a curve's end
    values outside its range). ADE, FDE and MAX are the mean, last and largest of these ``samples`` distances.

    Args:
        pred: ``(B, K, Tp, 2)`` or ``(B, Tp, 2)`` predicted waypoints, metres, ego frame. Tp may differ from Tg.
        gt: ``(B, Tg, 2)`` ground-truth waypoints, metres, ego frame.
        variant: ``"paper"``: ``np.interp`` on the raw curves, bit-for-bit the reference
            ``interp_l2_distance(traj=pred, traj_ref=gt)`` whatever the input (non-increasing curves give the
            reference's values, which are meaningless there; non-finite values give what the reference gives).
            ``"aligned"``: each curve is read at the key coordinate where it *first* reaches it along its own arc
            (see docs/metrics.md), so curves running towards decreasing coordinates (left turns ending sideways,
            predictions folding back) are resampled correctly, and the keys run in the GT's direction of travel
            (descending when the GT ends nearer its least coordinate), so FDE is taken at the GT's far end. Equal
            to ``"paper"`` whenever both curves strictly increase along the key axis; a sample whose prediction
            or ground truth has a non-finite value is NaN.
        samples: number of resampling positions (the reference uses 20).

    Returns:
        :class:`AlignedDistance` of float64 arrays, metres, shape ``(B, K)`` (``(B,)`` for a 3-D ``pred``).
    """
    _check_variant(variant)
    samples = int(samples)
    if samples < 1:
        raise ValueError(f"samples = {samples}: need at least one resampling position")
    p, squeezed = _as_modes(pred)
    B, K = p.shape[:2]
    g = _as_gt(gt, B)
    ade = np.empty((B, K), dtype=np.float64)
    fde = np.empty((B, K), dtype=np.float64)
    mx = np.empty((B, K), dtype=np.float64)
    step = max(1, _OUTER_ROWS // K)
    for lo in range(0, B, step):
        sl = slice(lo, lo + step)
        d = _aligned_block(p[sl], g[sl], variant, samples)  # (b, K, S), rows contiguous
        ade[sl] = d.mean(axis=-1)  # same pairwise summation as np.mean of each 1-D row
        fde[sl] = d[..., -1]
        mx[sl] = d.max(axis=-1)
    if squeezed:
        return AlignedDistance(ade[:, 0], fde[:, 0], mx[:, 0])
    return AlignedDistance(ade, fde, mx)


# ---------------------------------------------------------------------------------------------------------------
# per-sample metrics
# ---------------------------------------------------------------------------------------------------------------


def fde_top(
    pred: ArrayLike, probs: ArrayLike | None, gt: ArrayLike, variant: Variant = "paper", dist: AlignedDistance | None = None
) -> F64:
    """Aligned FDE of the most probable mode, metres, ``(B,)`` (the paper's FDE).

    ``pred`` (B, K, T, 2) or (B, T, 2); ``probs`` (B, K) or None (mode 0 is the top mode); ``gt`` (B, T, 2);
    ``dist``: :func:`aligned_distance` of ``pred`` and ``gt`` when already computed.
    """
    p, _ = _as_modes(pred)
    order = rank_modes(probs, p.shape[0], p.shape[1])
    fde = (dist if dist is not None else aligned_distance(p, gt, variant)).fde
    return np.take_along_axis(fde, order[:, :1], axis=1)[:, 0]


def _min_of_top_k(ranked: np.ndarray, k: int) -> F64:
    """Row-wise minimum over the first ``k`` columns of a (B, K) array in rank order."""
    return _f64(ranked[:, :k].min(axis=1))


def _hit_in_top_k(ranked_max: np.ndarray, k: int, threshold_m: float) -> F64:
    """1.0 where one of the first ``k`` (B, K) rank-ordered maximum distances is below ``threshold_m``."""
    return _f64((ranked_max[:, :k] < threshold_m).any(axis=1))


def min_ade_k(
    pred: ArrayLike,
    probs: ArrayLike | None,
    gt: ArrayLike,
    k: int = 1,
    variant: Variant = "paper",
    dist: AlignedDistance | None = None,
) -> F64:
    """Smallest aligned ADE among the k most probable modes, metres, ``(B,)`` (the paper's minADE_k).
    ``dist``: the aligned distance of ``pred`` and ``gt`` when already computed."""
    p, _ = _as_modes(pred)
    _check_k(k, p.shape[1])
    order = rank_modes(probs, p.shape[0], p.shape[1])
    ade = (dist if dist is not None else aligned_distance(p, gt, variant)).ade
    return _min_of_top_k(_sorted_by_rank(ade, order), k)


def hit_rate_k(
    pred: ArrayLike,
    probs: ArrayLike | None,
    gt: ArrayLike,
    k: int = 1,
    threshold_m: float = DEFAULT_THRESHOLD_M,
    variant: Variant = "paper",
    dist: AlignedDistance | None = None,
) -> F64:
    """1.0 where some mode among the k most probable has aligned MAX < ``threshold_m``, else 0.0; ``(B,)``.

    The mean over samples is the paper's HitRate_{k,2m}. A NaN distance is not a hit (as in the reference).
    ``dist``: the aligned distance of ``pred`` and ``gt`` when already computed.
    """
    p, _ = _as_modes(pred)
    _check_k(k, p.shape[1])
    order = rank_modes(probs, p.shape[0], p.shape[1])
    mx = (dist if dist is not None else aligned_distance(p, gt, variant)).max
    return _hit_in_top_k(_sorted_by_rank(mx, order), k, threshold_m)


def hausdorff(pred: ArrayLike, gt: ArrayLike) -> F64:
    """Symmetric Hausdorff distance between the raw waypoint sets, metres.

    ``max(max_i min_j |p_i - g_j|, max_j min_i |p_i - g_j|)`` for ``pred`` (B, K, Tp, 2) -> ``(B, K)`` or
    ``pred`` (B, Tp, 2) -> ``(B,)``, against ``gt`` (B, Tg, 2). Equal to the reference ``hausdorff_dist`` (two
    scipy ``directed_hausdorff`` calls); NaN in a sample gives NaN.
    """
    p, squeezed = _as_modes(pred)
    B, K, Tp, _ = p.shape
    g = _as_gt(gt, B).astype(np.float64, copy=False)
    out = np.empty((B, K), dtype=np.float64)
    step = max(1, _HAUSDORFF_ROWS // K)
    for lo in range(0, B, step):
        sl = slice(lo, lo + step)
        px = p[sl, :, :, 0].astype(np.float64)  # (b, K, Tp), contiguous copies
        py = p[sl, :, :, 1].astype(np.float64)
        gx = g[sl, None, :, 0]  # (b, 1, Tg)
        gy = g[sl, None, :, 1]
        to_gt = np.full(px.shape, np.inf)  # squared distance of each predicted point to its nearest GT point
        from_gt = np.full(px.shape[:2], -np.inf)  # largest squared distance of a GT point to its nearest prediction
        for j in range(g.shape[1]):  # one GT point at a time keeps the temporaries small (NaN propagates)
            d2 = px - gx[..., j : j + 1]
            d2 *= d2
            dy = py - gy[..., j : j + 1]
            dy *= dy
            d2 += dy  # (b, K, Tp)
            np.minimum(to_gt, d2, out=to_gt)
            np.maximum(from_gt, d2.min(axis=2), out=from_gt)
        # sqrt is monotone, so it can wait until after the min/max
        out[sl] = np.maximum(to_gt.max(axis=2), from_gt)
    np.sqrt(out, out=out)
    return out[:, 0] if squeezed else out


def _pointwise(p: np.ndarray, g: np.ndarray) -> F64:
    """Euclidean distance of corresponding waypoints ``(B, K, T)`` for p (B, K, T, 2), g (B, T, 2)."""
    if p.shape[2] != g.shape[1]:
        raise ValueError(f"pointwise metrics need as many predicted as ground-truth waypoints, got {p.shape[2]} and {g.shape[1]}")
    diff = p.astype(np.float64, copy=False) - g.astype(np.float64, copy=False)[:, None]
    return np.sqrt(diff[..., 0] * diff[..., 0] + diff[..., 1] * diff[..., 1])


def _ranked_pointwise(pred: ArrayLike, probs: ArrayLike | None, gt: ArrayLike, k: int) -> F64:
    p, _ = _as_modes(pred)
    B, K = p.shape[:2]
    _check_k(k, K)
    g = _as_gt(gt, B)
    order = rank_modes(probs, B, K)
    return _pointwise(_sorted_by_rank(p, order[:, :k]), g)  # (B, k, T), rank order


def min_ade_pointwise(pred: ArrayLike, probs: ArrayLike | None, gt: ArrayLike, k: int = 1) -> F64:
    """Standard minADE_k: min over the k most probable modes of the mean waypoint-to-waypoint distance, ``(B,)`` m.

    ``pred`` (B, K, T, 2) or (B, T, 2) and ``gt`` (B, T, 2) must have the same T; waypoint t is compared with t.
    """
    return _f64(_ranked_pointwise(pred, probs, gt, k).mean(axis=2).min(axis=1))


def min_fde_pointwise(pred: ArrayLike, probs: ArrayLike | None, gt: ArrayLike, k: int = 1) -> F64:
    """Standard minFDE_k: min over the k most probable modes of the last waypoint's distance, ``(B,)`` metres."""
    return _f64(_ranked_pointwise(pred, probs, gt, k)[:, :, -1].min(axis=1))


def miss_rate(
    pred: ArrayLike,
    probs: ArrayLike | None,
    gt: ArrayLike,
    k: int = 1,
    threshold_m: float = DEFAULT_THRESHOLD_M,
    kind: MissKind = "endpoint",
) -> F64:
    """Per-sample miss indicator (1.0 = miss) among the k most probable modes, ``(B,)``; its mean is the rate.

    ``kind="endpoint"`` (Argoverse MR): a miss when every top-k mode ends more than ``threshold_m`` from the
    ground truth's last waypoint (minFDE_k > threshold). ``kind="max"`` (nuScenes MissRateTopK): a miss when every
    top-k mode has some waypoint more than ``threshold_m`` from its ground-truth waypoint. A NaN distance is a miss.
    """
    if kind not in ("endpoint", "max"):
        raise ValueError(f"unknown miss-rate kind {kind!r}; use 'endpoint' (Argoverse) or 'max' (nuScenes)")
    return _miss(_ranked_pointwise(pred, probs, gt, k), threshold_m, kind)


def _miss(d: np.ndarray, threshold_m: float, kind: MissKind) -> F64:
    """Miss indicator from pointwise distances ``d`` (B, k, T) of the top-k modes."""
    worst = d[:, :, -1] if kind == "endpoint" else d.max(axis=2)
    return _f64(~(worst.min(axis=1) <= threshold_m))


# ---------------------------------------------------------------------------------------------------------------
# reports
# ---------------------------------------------------------------------------------------------------------------


def per_sample(
    pred_modes: ArrayLike,
    probs: ArrayLike | None,
    gt: ArrayLike,
    variant: Variant,
    ks: Sequence[int] = (1, 2, 3),
    threshold_m: float = DEFAULT_THRESHOLD_M,
) -> dict[str, F64]:
    """Every report quantity per sample (for CSV export), each a float64 ``(B,)`` array.

    Keys, in order: ``FDE``; ``minADE_k`` and ``HitRate_k`` for each k in ``ks`` with k <= K (aligned distance,
    ``variant``); ``Hausdorff`` (top mode); ``minADE_pointwise_k``, ``minFDE_pointwise_k``,
    ``MissRate_endpoint_k``, ``MissRate_max_k`` for the same k. Pointwise keys need prediction and ground truth of
    equal length T and are left out otherwise. The aligned distance is computed once for all modes.

    Args:
        pred_modes: ``(B, K, T, 2)`` (or ``(B, T, 2)`` for K = 1), metres, ego frame.
        probs: ``(B, K)`` mode scores (higher = more probable) or None (modes already ranked).
        gt: ``(B, T, 2)``, metres, ego frame.
        variant: aligned-distance variant, ``"paper"`` or ``"aligned"``; a report must say which one it used.
        ks: mode counts to report.
        threshold_m: hit / miss threshold, metres.
    """
    _check_variant(variant)
    p, _ = _as_modes(pred_modes)
    B, K = p.shape[:2]
    g = _as_gt(gt, B)
    order = rank_modes(probs, B, K)
    kk = sorted({int(k) for k in ks if 1 <= int(k) <= K})
    dist = aligned_distance(p, g, variant)
    top = order[:, 0]
    rows = np.arange(B)

    out: dict[str, F64] = {"FDE": fde_top(p, probs, g, variant, dist)}
    for k in kk:
        out[f"minADE_{k}"] = min_ade_k(p, probs, g, k, variant, dist)
        out[f"HitRate_{k}"] = hit_rate_k(p, probs, g, k, threshold_m, variant, dist)
    out["Hausdorff"] = hausdorff(p[rows, top], g)
    if p.shape[2] == g.shape[1]:
        pw = _sorted_by_rank(_pointwise(p, g), order)  # (B, K, T), rank order
        for k in kk:
            out[f"minADE_pointwise_{k}"] = _min_of_top_k(pw.mean(axis=2), k)
            out[f"minFDE_pointwise_{k}"] = _min_of_top_k(pw[:, :, -1], k)
            out[f"MissRate_endpoint_{k}"] = _miss(pw[:, :k], threshold_m, "endpoint")
            out[f"MissRate_max_{k}"] = _miss(pw[:, :k], threshold_m, "max")
    return out


def summarise(
    pred_modes: ArrayLike,
    probs: ArrayLike | None,
    gt: ArrayLike,
    variant: Variant,
    ks: Sequence[int] = (1, 2, 3),
    threshold_m: float = DEFAULT_THRESHOLD_M,
) -> dict[str, float]:
    """The report: the mean over samples of every :func:`per_sample` quantity (same keys), metres or rates.

    ``FDE`` (top mode), ``minADE_k``, ``HitRate_k`` (k in ``ks``, k <= K), ``Hausdorff`` (top mode), and the
    pointwise ``minADE_pointwise_k``, ``minFDE_pointwise_k``, ``MissRate_endpoint_k``, ``MissRate_max_k``.
    """
    rows = per_sample(pred_modes, probs, gt, variant, ks, threshold_m)
    if rows["FDE"].shape[0] == 0:
        raise ValueError("cannot summarise an empty batch: no samples were given")
    return {key: float(np.mean(v)) for key, v in rows.items()}
