"""Evaluation over shard stores: predictions, route perturbation, metrics, per recording and overall.

The predictor is any function of an :class:`EvalBatch` returning a :class:`Prediction`; the
non-learned predictors and (later) checkpoints plug in the same way.
"""

from __future__ import annotations

import zlib
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Callable, Literal

import numpy as np

from ..errors import ModelError, StoreError
from ..labels.rasters import join_past_future
from ..labels.route import shift_route_perpendicular, shift_route_x
from ..shards.store import ShardStore, find_stores
from . import metrics
from .prediction import Prediction

PerturbMode = Literal["lateral", "perpendicular"]


@dataclass
class EvalBatch:
    """The fields of N samples (or keyframes) a predictor may read (ego metres; NaN pads).

    Attributes:
        past: (N, P, 2) previous keyframes, nearest first.
        route: (N, R, 2) local route ahead (possibly perturbed).
        route_past: (N, R, 2) local route behind, nearest first (perturbed with ``route``).
        future: (N, F, 2) ground truth — for scoring, never for predicting; None in ``predict``.
        store: the store these rows come from, for predictors that read more (the BEV).
        index: (N,) sample rows in ``store`` (None in ``predict``, which works on keyframes).
        keyframe: (N,) keyframe rows in ``store`` (``keyframes/*`` and ``bev``) of each row.
        route_offset_m: (N,) the lateral offset applied to the route.
    """

    past: np.ndarray
    route: np.ndarray
    route_past: np.ndarray
    future: np.ndarray | None = None
    store: ShardStore | None = None
    index: np.ndarray | None = None
    keyframe: np.ndarray | None = None
    route_offset_m: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.past)

    def take(self, rows: np.ndarray | slice) -> EvalBatch:
        """The batch restricted to ``rows``."""

        def pick(a):
            return None if a is None else a[rows]

        return EvalBatch(
            self.past[rows],
            self.route[rows],
            self.route_past[rows],
            pick(self.future),
            self.store,
            pick(self.index),
            pick(self.keyframe),
            pick(self.route_offset_m),
        )


Predictor = Callable[[EvalBatch], Prediction]


def check_finite(pred: Prediction, batch: EvalBatch, who: str, todo: str) -> Prediction:
    """``pred`` when every mode and probability is finite; else a one-line :class:`ModelError` naming
    ``who`` (the predictor), how many rows failed and the first one (keyframe and store), and ``todo``.
    Metrics of a NaN prediction are NaN, which no table or report may show as a result."""
    finite = np.isfinite(pred.modes).all(axis=(1, 2, 3)) & np.isfinite(pred.probs).all(axis=1)
    if finite.all():
        return pred
    i = int(np.argmin(finite))
    row = f"keyframe {int(batch.keyframe[i])}" if batch.keyframe is not None else f"row {i}"
    if batch.index is not None:
        row = f"sample {int(batch.index[i])} ({row})"
    where = f" of {batch.store.path}" if batch.store is not None else ""
    raise ModelError(
        f"{who} predicted non-finite waypoints or probabilities for {int((~finite).sum())} of {len(finite)} inputs "
        f"(first: {row}{where}); {todo}"
    )


@dataclass(frozen=True)
class EvalConfig:
    levels_m: tuple[float, ...] = (0.0,)
    repeats: int = 3
    variant: metrics.Variant = "paper"
    seed: int = 0
    perturb_mode: PerturbMode = "lateral"
    num_points: int = 10
    ks: tuple[int, ...] = (1, 2, 3, 4, 5)  # minADE_k / HitRate_k for each k up to the predictor's mode count


@dataclass
class RecordingResult:
    """One predictor on one recording.

    Attributes:
        by_level: route offset → one ``{metric: mean}`` per repeat.
        rows: one dict per sample, level and repeat (the per-sample CSV).
        first: the batch and prediction of the first level's first repeat (pictures, MCAP export).
    """

    name: str
    samples: int
    by_level: dict[float, list[dict[str, float]]] = field(default_factory=dict)
    rows: list[dict] = field(default_factory=list)
    first: tuple[EvalBatch, Prediction] | None = None


def load_batch(store: ShardStore, num_points: int) -> EvalBatch:
    """Every labelled sample of ``store`` as one batch."""
    if not store.attrs.get("labelled", "future" in store.group):
        raise StoreError(f"{store.path} has no labels; run topotraj label {store.path.parent} --map MAP first")
    future = store.read("future")[:, :num_points]
    if future.shape[1] < num_points:
        raise StoreError(f"{store.path} stores {future.shape[1]} future points, evaluation needs {num_points}")
    return EvalBatch(
        past=store.read("past"),
        route=store.read("route"),
        route_past=store.read("route_past"),
        future=future,
        store=store,
        index=np.arange(len(future)),
        keyframe=store.read("sample_keyframe"),
    )


def perturb(batch: EvalBatch, offset_m: float, rng: np.random.Generator, mode: PerturbMode) -> EvalBatch:
    """The batch with its route shifted by a random lateral offset, uniform in ±``offset_m``, per sample."""
    n = len(batch)
    if offset_m == 0:
        return replace(batch, route_offset_m=np.zeros(n))
    off = rng.uniform(-offset_m, offset_m, size=n)
    if mode == "lateral":
        route, route_past = shift_route_x(batch.route, off), shift_route_x(batch.route_past, off)
    else:
        route = np.empty_like(batch.route, dtype=np.float64)
        route_past = np.empty_like(batch.route_past, dtype=np.float64)
        for i in range(n):  # the normal differs per vertex; one polyline per sample
            joined = join_past_future(batch.route_past[i], batch.route[i])
            shifted = shift_route_perpendicular(joined, off[i])
            r = batch.route_past.shape[1]
            route_past[i] = shifted[:r][::-1]
            route[i] = shifted[r:]
    return replace(batch, route=route, route_past=route_past, route_offset_m=off)


def _rng(seed: int, store_name: str, level: float, repeat: int) -> np.random.Generator:
    """A generator that depends only on (seed, recording, level, repeat): reruns and subsets agree."""
    key = zlib.crc32(f"{store_name}|{level:.6f}|{repeat}".encode())
    return np.random.default_rng([seed, key])


def evaluate_store(
    store: ShardStore, predictor: Predictor, config: EvalConfig, batch: EvalBatch | None = None
) -> RecordingResult:
    """Score ``predictor`` on every labelled sample of ``store`` at each route offset of ``config``
    (``batch``: the store's samples when already loaded, to share one read among predictors)."""
    batch = batch if batch is not None else load_batch(store, config.num_points)
    res = RecordingResult(name=store.name, samples=len(batch))
    if len(batch) == 0:
        return res
    t_ns = store.read("t_ns")
    for level in config.levels_m:
        repeats = 1 if level == 0 else config.repeats
        res.by_level[level] = []
        for r in range(repeats):
            b = perturb(batch, level, _rng(config.seed, store.name, level, r), config.perturb_mode)
            assert b.future is not None and b.route_offset_m is not None  # labelled samples; perturb sets the offset
            pred = predictor(b)
            if res.first is None:
                res.first = (b, pred)
            rows = metrics.per_sample(pred.modes, pred.probs, b.future, config.variant, config.ks)
            res.by_level[level].append({k: float(np.mean(v)) for k, v in rows.items()})
            for i in range(len(b)):
                row = {
                    "recording": store.name,
                    "sample": i,
                    "t_ns": int(t_ns[i]),
                    "offset_m": level,
                    "repeat": r,
                    "route_offset_m": float(b.route_offset_m[i]),
                }
                row.update({k: float(v[i]) for k, v in rows.items()})
                res.rows.append(row)
    return res


def pooled(results: list[RecordingResult], level: float) -> list[dict[str, float]]:
    """Sample-weighted mean over recordings, per repeat, at ``level``."""
    per_repeat: list[dict[str, float]] = []
    used = [r for r in results if level in r.by_level and r.samples]
    if not used:
        return per_repeat
    repeats = min(len(r.by_level[level]) for r in used)
    total = sum(r.samples for r in used)
    for k in range(repeats):
        keys = used[0].by_level[level][k].keys()
        per_repeat.append({m: sum(r.by_level[level][k][m] * r.samples for r in used) / total for m in keys})
    return per_repeat


def mean_std(per_repeat: list[dict[str, float]]) -> tuple[dict[str, float], dict[str, float]]:
    keys = per_repeat[0].keys()
    mean = {k: float(np.mean([p[k] for p in per_repeat])) for k in keys}
    std = {k: float(np.std([p[k] for p in per_repeat])) for k in keys}
    return mean, std


def find_eval_stores(data: Path, split: list[str] | None) -> list[ShardStore]:
    paths = find_stores(data)
    if not paths:
        raise StoreError(f"{data} holds no shard stores (*.zarr); run topotraj ingest first")
    stores = [ShardStore(p) for p in paths]
    if split:
        wanted = set(split)
        missing = wanted - {s.name for s in stores}
        if missing:
            raise StoreError(
                f"--split names {', '.join(sorted(missing))}, not found in {data}; it holds {', '.join(s.name for s in stores)}"
            )
        stores = [s for s in stores if s.name in wanted]
    return stores
