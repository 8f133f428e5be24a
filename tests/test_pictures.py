"""Evaluation pictures (issue 22): a legend that says which colour is what, a scale bar in metres, panels at a
readable size, ``--select worst`` spread over the drive, and trained models labelled by their run's name."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from conftest import make_lidar_drive, topotraj

from topotraj.toolkit.eval.evaluate import EvalBatch, RecordingResult
from topotraj.toolkit.eval.pictures import MIN_GAP, select_samples
from topotraj.toolkit.eval.prediction import Prediction
from topotraj.toolkit.eval.render import (
    GT,
    PANEL_SCALE,
    PAST,
    PRED,
    ROUTE,
    draw_scale_bar,
    legend,
    legend_items,
    prediction_panel,
    scale_bar_metres,
    with_legend,
)
from topotraj.toolkit.grid import PAPER_GRID, BevGrid
from topotraj.toolkit.ingest import IngestOptions, ingest_recording, load_map

GRID = BevGrid(x_min_m=-12.8, x_max_m=12.8, y_min_m=-6.4, y_max_m=19.2, cell_m=0.32)


def has_colour(img: np.ndarray, bgr: tuple[int, int, int], tol: int = 12) -> bool:
    return bool((np.abs(img.astype(int) - np.array(bgr)).max(axis=-1) <= tol).any())


def test_the_legend_shows_every_colour_it_names():
    items = legend_items(overlays=True, modes=True)
    strip = legend(1600, items)
    assert strip.shape[1] == 1600 and 30 <= strip.shape[0] <= 80  # one row at this width
    for text, colour, _ in items:
        assert has_colour(strip, colour, tol=2), text
    assert [t for t, _, _ in items][:3] == ["route (map)", "ground truth", "past"]
    assert any("heatmaps" in t for t, _, _ in items) and any("road mask" in t for t, _, _ in items)
    assert not any("heatmaps" in t for t, _, _ in legend_items(overlays=False))
    narrow = legend(300, items)  # wraps into rows rather than cutting text off
    assert narrow.shape[0] > 2 * strip.shape[0]
    img = np.zeros((100, 300, 3), np.uint8)
    assert with_legend(img, items).shape == (100 + narrow.shape[0], 300, 3)


def test_the_scale_bar_is_as_long_as_its_label_says():
    assert scale_bar_metres(PAPER_GRID) == 10.0 and scale_bar_metres(GRID) == 5.0
    img = np.zeros((PAPER_GRID.shape[0] * 2, PAPER_GRID.shape[1] * 2, 3), np.uint8)
    x0, y0, x1, y1 = draw_scale_bar(img, PAPER_GRID, scale=2)
    bar = np.flatnonzero((img[y1 - 8, x0:x1] == 255).all(axis=-1))  # the bar's middle row
    assert (
        abs(int(np.ptp(bar)) - 10.0 / PAPER_GRID.cell_m * 2) <= 5
    )  # 10 m at 0.16 m a cell, 2 pixels a cell; end ticks 2 px wide
    assert x1 <= img.shape[1] and y1 <= img.shape[0]


def test_a_panel_is_drawn_at_twice_the_grid_with_its_lines():
    route = np.stack([np.zeros(20), np.linspace(-4, 30, 20)], axis=1)
    future = np.stack([np.linspace(0, 2, 10), np.linspace(2, 20, 10)], axis=1)
    past = np.stack([np.zeros(3), -2.0 * np.arange(3)], axis=1)
    img = prediction_panel(PAPER_GRID, route, route[:0], past, future[None] + 1.0, np.ones(1), future=future)
    assert img.shape == (PAPER_GRID.shape[0] * PANEL_SCALE, PAPER_GRID.shape[1] * PANEL_SCALE, 3)
    for colour in (ROUTE, GT, PAST, PRED):
        assert has_colour(img, colour, tol=2), colour


def _result(fde: np.ndarray) -> RecordingResult:
    n = len(fde)
    empty = np.zeros((n, 2, 2))
    batch = EvalBatch(past=empty, route=empty, route_past=empty)
    return RecordingResult(
        "r", n, rows=[{"FDE": float(v)} for v in fde], first=(batch, Prediction(np.zeros((n, 1, 10, 2)), np.ones((n, 1))))
    )


def test_worst_selection_is_spread_over_the_drive():
    # one bad bend: samples 40-60 are the worst, the worst of all at 50; a second bad place at 150
    rows = np.arange(300)
    fde = 1 + 5 * np.exp(-(((rows - 50) / 8.0) ** 2)) + 3 * np.exp(-(((rows - 150) / 8.0) ** 2)) + 0.001 * (rows % 7)
    chosen = select_samples([_result(fde)], 6, "worst")
    picked = [j for _, j in chosen]
    assert picked[0] == int(np.argmax(fde)) and 150 in picked[:3], picked  # the worst first, the second bad place next
    assert len(set(picked)) == 6
    assert min(abs(a - b) for i, a in enumerate(picked) for b in picked[i + 1 :]) >= MIN_GAP, picked
    # without the gap these were six neighbours of sample 50
    plain = select_samples([_result(fde)], 6, "worst", min_gap=0)
    assert max(j for _, j in plain) - min(j for _, j in plain) < 8
    # a short recording fills up from the ranking rather than drawing fewer pictures
    short = select_samples([_result(fde[:30])], 6, "worst")
    assert len(short) == 6 and len(set(short)) == 6
    # two recordings: the gap is per recording
    two = select_samples([_result(fde[:30]), _result(fde[:30])], 2, "worst")
    assert {i for i, _ in two} == {0, 1}


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    root = tmp_path_factory.mktemp("pictures")
    drive, clicks = make_lidar_drive(root / "rec", length_m=260, seed=3, drive=9300, points=500)
    return ingest_recording(drive, root / "s", load_map(clicks), IngestOptions(grid=GRID)).store


@pytest.mark.integration
def test_eval_pictures_have_the_legend_a_scale_bar_and_spread_samples(store, tmp_path):
    pics = tmp_path / "pics"
    topotraj("eval", "--model", "const-vel", "--model", "route", "--data", store, "--pictures", pics, "--samples", "3")
    drawn = sorted(p for p in pics.glob("0*.png"))
    assert len(drawn) == 3
    h, w = GRID.shape[0] * PANEL_SCALE, GRID.shape[1] * PANEL_SCALE
    rows = [int(p.stem.rsplit("-s", 1)[1]) for p in drawn]
    assert min(abs(a - b) for i, a in enumerate(rows) for b in rows[i + 1 :]) >= MIN_GAP, rows
    for png in drawn:
        img = cv2.imread(str(png))
        assert img.shape[1] == 2 * w + 4 and img.shape[0] > h  # two panels side by side, the legend below
        strip = img[h:]
        for colour in (ROUTE, GT, PAST, PRED):
            assert has_colour(strip, colour, tol=2), (png.name, colour)
        corner = img[h - 40 : h, w - 100 : w]  # the first panel's scale bar, bottom-right
        assert (corner == 255).all(axis=-1).sum() > 5 / GRID.cell_m * PANEL_SCALE
