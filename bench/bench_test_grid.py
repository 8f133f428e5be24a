"""What one training test costs on the paper grid and on the tests' small grid (docs/testing.md).

    .venv/bin/python bench/bench_test_grid.py [WORK_FOLDER]

On one generated 190 m LiDAR drive (tests/conftest.py's ``make_lidar_drive``, as test_training's stores): ingest,
``topotraj train --model topotraj --epochs 1`` and ``topotraj eval --perturb 0,1 --repeats 2`` in this process, once on
the paper grid (400 × 300 at 0.16 m) and once on the 160 × 120 grid at 0.32 m the training tests use. Prints the CPU
seconds of each step (one thread: CPU time is what a loaded shared machine changes least) and the machine.
"""

from __future__ import annotations

import os

os.environ["OMP_NUM_THREADS"] = "1"

import platform
import sys
import tempfile
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from conftest import make_lidar_drive, topotraj  # the tests' own helpers

from topotraj.toolkit.grid import PAPER_GRID, BevGrid
from topotraj.toolkit.ingest import IngestOptions, ingest_recording, load_map

SMALL = BevGrid(x_min_m=-25.6, y_min_m=-12.8, x_max_m=25.6, y_max_m=25.6, cell_m=0.32)
SMALL_SETS = [f"grid.{k}={getattr(SMALL, k)}" for k in ("x_min_m", "y_min_m", "x_max_m", "y_max_m", "cell_m")]


def main(root: Path) -> None:
    torch.set_num_threads(1)
    print(
        f"{platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, load {os.getloadavg()[0]:.1f}, torch {torch.__version__}"
    )
    drive, clicks = make_lidar_drive(root / "rec", length_m=190, seed=3, drive=9103)
    for name, grid, extra in (("paper", PAPER_GRID, []), ("small", SMALL, SMALL_SETS)):
        t0, w0 = time.process_time(), time.perf_counter()
        store = ingest_recording(drive, root / name, load_map(clicks), IngestOptions(grid=grid)).store
        t1 = time.process_time()
        sets = sum((["--set", s] for s in ["train.batch_size=16", "train.val_batch_size=32", *extra]), [])
        run = root / f"run-{name}"
        topotraj("train", "--data", store, "--val", store, "--out", run, "--model", "topotraj", "--epochs", "1", *sets)
        t2 = time.process_time()
        topotraj("eval", "--model", run, "--data", store, "--perturb", "0,1", "--repeats", "2")
        t3 = time.process_time()
        print(
            f"{name}: grid {grid.shape}, CPU s: ingest {t1 - t0:.1f}, train 1 epoch {t2 - t1:.1f}, eval {t3 - t2:.1f} "
            f"(wall {time.perf_counter() - w0:.0f} s)",
            flush=True,
        )


if __name__ == "__main__":
    with tempfile.TemporaryDirectory() as tmp:
        main(Path(sys.argv[1]) if len(sys.argv) > 1 else Path(tmp))
