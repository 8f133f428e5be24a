"""Keyframes: one sample every ≥ 2 m of travel (SPEC §3); stops give no samples."""

from __future__ import annotations

import numpy as np


def select_keyframes(xy: np.ndarray, min_spacing_m: float = 2.0) -> np.ndarray:
    """Indices (K,) of the frames kept when walking a track (N, 2) in metres.

    The first frame is kept; after that a frame is kept when it is at least ``min_spacing_m``
    (straight-line, UTM) from the last kept frame. This reproduces the reference keyframe CSVs.
    """
    xy = np.asarray(xy, np.float64)
    n = len(xy)
    if n == 0:
        return np.zeros(0, dtype=np.int64)
    kept = [0]
    last = xy[0]
    # Sequential by nature (each choice depends on the previous one); vectorise the distance test
    # in blocks so a 5000-frame drive costs a few hundred numpy calls, not 5000 Python iterations.
    i = 1
    limit2 = min_spacing_m * min_spacing_m
    block = 64
    while i < n:
        seg = xy[i : i + block]
        d2 = ((seg - last) ** 2).sum(axis=1)
        hit = np.flatnonzero(d2 >= limit2)
        if len(hit) == 0:
            i += len(seg)
            continue
        j = i + int(hit[0])
        kept.append(j)
        last = xy[j]
        i = j + 1
    return np.asarray(kept, dtype=np.int64)
