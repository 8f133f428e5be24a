"""Evaluation pictures: the paper's figure for chosen samples, one panel per predictor.

Samples are chosen by the first predictor's FDE at the first evaluated route offset (worst first is
what people look at first), at most one per stretch of :data:`MIN_GAP` samples of a recording, so six
pictures are six places rather than six consecutive keyframes of one bend. Each picture is one sample:
BEV, route (blue), ground truth (red) and every predictor's modes (green), with its heatmaps and road
mask where it has them, a scale bar, and a legend below.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Literal

import numpy as np

from ..grid import BevGrid
from ..shards.store import ShardStore
from .evaluate import EvalBatch, RecordingResult
from .render import caption, legend_items, mosaic, prediction_panel, with_legend, write_png

Selection = Literal["worst", "best", "random"]
SELECTIONS = ("worst", "best", "random")
MIN_GAP = 20
"""Chosen samples of one recording are at least this many sample rows apart (keyframes 2 m apart: ~40 m of
road), as long as there are enough of them; the ranking fills up from the rest otherwise."""

Overlays = Callable[[EvalBatch], dict[str, np.ndarray]]
"""EvalBatch → {"heatmap": (N, h, w), "road": (N, h, w)} in [0, 1], for predictors that have them."""


@dataclass
class PicturedModel:
    """One predictor's results to draw: ``results`` in the same store order as the stores given."""

    label: str
    results: list[RecordingResult]
    overlays: Overlays | None = None


def first_level_fde(result: RecordingResult) -> np.ndarray:
    """(N,) FDE of each sample at the first level's first repeat (the rows ``result.first`` holds)."""
    return np.array([row["FDE"] for row in result.rows[: result.samples]], np.float64)


def select_samples(
    results: list[RecordingResult], count: int, how: Selection, seed: int = 0, min_gap: int = MIN_GAP
) -> list[tuple[int, int]]:
    """(result position, sample row) of ``count`` samples over all ``results``: the highest FDE
    (worst), the lowest (best) or uniformly at random (seeded). Worst and best go down the ranking and
    skip a sample closer than ``min_gap`` rows to one already chosen in the same recording (its
    neighbours are nearly the same picture); if that leaves fewer than ``count``, the skipped ones
    fill up in ranking order."""
    fde = [(i, j, v) for i, r in enumerate(results) if r.first is not None for j, v in enumerate(first_level_fde(r))]
    if how == "random":
        rng = np.random.default_rng(seed)
        picked: np.ndarray | list[int] = rng.choice(len(fde), size=min(count, len(fde)), replace=False) if fde else []
        return [(fde[k][0], fde[k][1]) for k in sorted(int(p) for p in picked)]
    order = sorted(fde, key=lambda t: (-t[2] if how == "worst" else t[2]) if np.isfinite(t[2]) else np.inf)
    chosen: list[tuple[int, int]] = []
    skipped: list[tuple[int, int]] = []
    for i, j, _ in order:
        if len(chosen) == count:
            break
        near = any(ci == i and abs(cj - j) < min_gap for ci, cj in chosen)
        (skipped if near else chosen).append((i, j))
    return chosen + skipped[: count - len(chosen)]


def write_pictures(
    out_dir: Path | str,
    stores: list[ShardStore],
    models: list[PicturedModel],
    count: int = 12,
    how: Selection = "worst",
    seed: int = 0,
) -> list[Path]:
    """One PNG per chosen sample (``NN-<recording>-s<sample>.png``, a panel per predictor side by side)
    and ``overview.png`` (the first predictor's panels tiled). Returns the paths written."""
    out_dir = Path(out_dir)
    chosen = select_samples(models[0].results, count, how, seed)
    items = legend_items(any(m.overlays is not None for m in models), _multimodal(models, chosen))
    paths: list[Path] = []
    overview: list[np.ndarray] = []
    for rank, (si, row) in enumerate(chosen):
        store = stores[si]
        grid = BevGrid.from_dict(store.attrs["grid"])
        panels = [_panel(store, grid, m, si, row) for m in models]
        overview.append(panels[0])
        name = f"{rank:02d}-{store.name}-s{row}.png"
        paths.append(write_png(out_dir / name, with_legend(mosaic(panels, columns=len(panels)), items), "--pictures"))
    if overview:
        tiles = mosaic(overview, columns=min(4, len(overview)))
        paths.append(write_png(out_dir / "overview.png", with_legend(tiles, items), "--pictures"))
    return paths


def _multimodal(models: list[PicturedModel], chosen: list[tuple[int, int]]) -> bool:
    """Whether a drawn prediction has several modes (the legend then explains their widths)."""
    firsts = [m.results[si].first for m in models for si in {si for si, _ in chosen}]
    return any(f is not None and f[1].modes.shape[1] > 1 for f in firsts)


def _panel(store: ShardStore, grid: BevGrid, model: PicturedModel, si: int, row: int) -> np.ndarray:
    result = model.results[si]
    assert result.first is not None
    batch, pred = result.first
    one = batch.take(np.array([row]))
    layers = model.overlays(one) if model.overlays is not None else {}
    kf = int(one.keyframe[0]) if one.keyframe is not None else None
    bev = store.array("bev")[kf] if store.has_bev and kf is not None else None
    img = prediction_panel(
        grid,
        one.route[0],
        one.route_past[0],
        one.past[0],
        pred.modes[row],
        pred.probs[row],
        future=one.future[0] if one.future is not None else None,
        bev=bev,
        heatmap=layers["heatmap"][0] if "heatmap" in layers else None,
        road=layers["road"][0] if "road" in layers else None,
        title=f"{store.name} sample {row}",
    )
    r = result.rows[row]
    offset = f", route {r['route_offset_m']:+.2f} m" if r["route_offset_m"] else ""
    return caption(img, [model.label[:48], f"FDE {r['FDE']:.2f} m  minADE1 {r['minADE_1']:.2f} m{offset}"])
