"""Benchmark of toolkit.eval.metrics: trajectory pairs per second.

Run: ``.venv/bin/python bench/bench_metrics.py [--pairs 100000] [--repeats 5]``

Times ``aligned_distance`` (variants ``paper`` and ``aligned``) and ``summarise`` on synthetic but realistic data:
B ground-truth paths of T = 10 waypoints 2.4 m apart (the KITTI keyframe spacing), starting at the ego origin, on
arcs whose curvature mixes gentle roads with 15 % sharp left/right turns (so some samples take the x-axis branch
and some curves do not increase along the key axis, exercising the slow paths), and predictions = the GT arc with
another curvature plus 0.3 m noise, K = 1 or 3 modes. A "pair" is one (predicted mode, ground truth) pair, so a
K = 3 batch of B samples is 3·B pairs. Prints the best of ``--repeats`` runs and the machine.
"""

from __future__ import annotations

import argparse
import os
import platform
import time
from collections.abc import Callable

import numpy as np
from machine_info import cpu_model

from topotraj.toolkit.eval import metrics

TARGET_PAIRS_PER_S = 200_000


def arcs(curvature: np.ndarray, points: int, spacing_m: float | np.ndarray) -> np.ndarray:
    """Paths from the origin heading +y along circular arcs, ``(..., points, 2)`` metres (x right, y forward)."""
    s = np.arange(points) * spacing_m
    k = curvature[..., None]
    small = np.abs(k) < 1e-9
    ks = np.where(small, 1.0, k)
    x = np.where(small, 0.0, (1.0 - np.cos(k * s)) / ks)
    y = np.where(small, s, np.sin(k * s) / ks)
    return np.stack([-x, y], axis=-1)  # positive curvature turns left (towards -x)


def make_batch(batch: int, modes: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(pred (B, K, 10, 2), probs (B, K), gt (B, 10, 2)) float64, metres."""
    rng = np.random.default_rng(seed)
    curv = rng.normal(0.0, 0.01, batch)
    sharp = rng.random(batch) < 0.15
    curv[sharp] = rng.choice([-1.0, 1.0], sharp.sum()) * rng.uniform(0.05, 0.09, sharp.sum())
    gt = arcs(curv, 10, 2.4)
    pred_curv = curv[:, None] + rng.normal(0.0, 0.01, (batch, modes))
    spacing = 2.4 * rng.uniform(0.9, 1.1, (batch, modes, 1))
    pred = arcs(pred_curv, 10, spacing) + rng.normal(0.0, 0.3, (batch, modes, 10, 2))
    probs = rng.dirichlet(np.ones(modes), batch)
    return pred, probs, gt


def random_walks(batch: int, seed: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """Worst case: GT and prediction both random walks, so nearly every curve folds (the slow exact paths)."""
    rng = np.random.default_rng(seed)
    gt = np.cumsum(rng.normal(0.0, 1.5, (batch, 10, 2)), axis=1)
    return gt[:, None] + rng.normal(0.0, 1.0, (batch, 1, 10, 2)), gt


def loop_pairs_per_s(pred: np.ndarray, gt: np.ndarray, pairs: int = 2000) -> float:
    """The reference's recipe (np.linspace, np.interp, np.linalg.norm per pair, in a Python loop), for scale."""
    t0 = time.perf_counter()
    for b in range(pairs):
        traj, ref = pred[b, 0], gt[b]
        a = 1 if abs(ref[-1, 1]) > abs(ref[-1, 0]) else 0
        v = np.linspace(np.min(ref[:, a]), np.max(ref[:, a]), 20)
        d = np.linalg.norm(
            np.stack([np.interp(v, traj[:, a], traj[:, 1 - a]) - np.interp(v, ref[:, a], ref[:, 1 - a]), v - v], 1),
            axis=1,
        )
        np.mean(d), d[-1], np.max(d)
    return pairs / (time.perf_counter() - t0)


def best_seconds(fn: Callable[[], object], repeats: int) -> float:
    fn()  # warm-up (page faults, caches)
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--pairs", type=int, default=100_000, help="samples B per batch (default 100000)")
    ap.add_argument("--repeats", type=int, default=5, help="timed runs per case; the best is reported")
    args = ap.parse_args(argv)

    print(
        f"machine: {cpu_model()} ({platform.processor() or platform.machine()}) | {platform.platform()} | "
        f"nproc {os.cpu_count()} | python {platform.python_version()} | numpy {np.__version__}"
    )
    print(f"B = {args.pairs}, T = 10, best of {args.repeats}; target >= {TARGET_PAIRS_PER_S:,} pairs/s")
    ok = True
    for modes in (1, 3):
        pred, probs, gt = make_batch(args.pairs, modes)
        key = np.where((np.abs(gt[:, -1, 1]) > np.abs(gt[:, -1, 0]))[:, None, None], pred[..., 1], pred[..., 0])
        unsorted = 1.0 - np.all(np.diff(key, axis=-1) > 0, axis=-1).mean()
        print(f"K = {modes}: {unsorted:.1%} of predicted modes do not strictly increase along the key axis")
        cases: list[tuple[str, Callable[[], object]]] = [
            ("aligned_distance paper", lambda: metrics.aligned_distance(pred, gt, "paper")),
            ("aligned_distance aligned", lambda: metrics.aligned_distance(pred, gt, "aligned")),
            ("summarise paper", lambda: metrics.summarise(pred, probs, gt, "paper")),
            ("summarise aligned", lambda: metrics.summarise(pred, probs, gt, "aligned")),
        ]
        for name, fn in cases:
            sec = best_seconds(fn, args.repeats)
            rate = args.pairs * modes / sec
            ok &= rate >= TARGET_PAIRS_PER_S
            print(f"  {name:<26} K={modes}: {sec * 1e3:8.1f} ms  {rate:>12,.0f} pairs/s")
    pred, gt = random_walks(args.pairs)
    for variant in ("paper", "aligned"):
        sec = best_seconds(lambda: metrics.aligned_distance(pred, gt, variant), args.repeats)
        print(
            f"  worst case (random walks, ~all curves fold), aligned_distance {variant:<7} K=1: "
            f"{sec * 1e3:8.1f} ms  {args.pairs / sec:>12,.0f} pairs/s  (not part of the target)"
        )
    pred, _, gt = make_batch(2000, 1)
    print(f"  for scale: a per-pair Python loop of the reference recipe: {loop_pairs_per_s(pred, gt):>12,.0f} pairs/s")
    print("target met" if ok else "target NOT met")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
