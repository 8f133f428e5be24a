"""Loader throughput: shard samples → batch tensors, with augmentation, on one core.

    .venv/bin/python bench/bench_loader.py [--samples-dir /tmp/topotraj-bench] [--history 0,2]

Builds (once, cached) a LiDAR store from a generated drive whose scans are real 124k-point KITTI scans, then
times TrajectoryDataset + BlockShuffleSampler + collate in the main process (num_workers=0, one
torch thread), with flips and route shifts on. Prints samples/s and the machine. ``--history 0,2``: the same with
``model.history_frames`` 0 and 2 (the previous BEVs warped in), epoch by epoch in turn so both see the same load.
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))


def build(root: Path, frames: int) -> Path:
    """A LiDAR store whose scans are the six real KITTI scans, cycled (see bench_ingest.py)."""
    from bench_ingest import make

    from topotraj.toolkit.ingest import IngestOptions, ingest_recording, load_map

    stores = list((root / "s").glob("*.zarr"))
    if stores:
        return stores[0]
    kitti, _, clicks = make(root / "rec", frames, 1)
    t0 = time.perf_counter()
    res = ingest_recording(kitti[0], root / "s", load_map(clicks[0]), IngestOptions())
    dt = time.perf_counter() - t0
    print(f"built {res.store.name}: {res.samples} samples in {dt:.1f} s")
    return res.store


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--samples-dir", type=Path, default=Path("/tmp/topotraj-bench-loader"))
    ap.add_argument("--frames", type=int, default=2400)
    ap.add_argument("--batch", type=int, default=64)
    ap.add_argument("--history", default="0", help="history_frames values to compare, comma-separated (e.g. 0,2)")
    args = ap.parse_args()
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {0})
    torch.set_num_threads(1)
    from topotraj.models.data import Augment, BlockShuffleSampler, TrajectoryDataset, collate

    store = build(args.samples_dir, args.frames)
    frames = [int(v) for v in args.history.split(",")]
    runs = []
    for n_hist in frames:
        ds = TrajectoryDataset([store], augment=Augment(), seed=0, history_frames=n_hist)
        sampler = BlockShuffleSampler(ds, seed=0)
        loader = torch.utils.data.DataLoader(ds, batch_size=args.batch, sampler=sampler, collate_fn=collate, num_workers=0)
        runs.append((n_hist, sampler, loader))
    for epoch in range(3):
        for n_hist, sampler, loader in runs:
            sampler.set_epoch(epoch)
            t0 = time.perf_counter()
            n = 0
            for batch in loader:
                n += len(batch["index"])
            dt = time.perf_counter() - t0
            print(
                f"epoch {epoch}, history_frames {n_hist}: {n} samples in {dt:.2f} s = {n / dt:.0f} samples/s per core "
                f"(flip p=0.5, route shift ±1.5625 m, batch {args.batch})"
            )
    print(
        f"machine: {platform.machine()} {platform.processor() or ''} {os.cpu_count()} cores, python {platform.python_version()}, torch {torch.__version__}"
    )


if __name__ == "__main__":
    main()
