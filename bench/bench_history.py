"""Inference cost of trained runs, inputs included: ms per frame at batch 1, one thread, on stored samples.

    .venv/bin/python bench/bench_history.py --data reproduce/test09 --model RUN/checkpoints/last.pt [--model ...]

For each run: ``LearnedPredictor`` on the first ``--frames`` samples of the store, one frame per call (BEV rows
read from the store, the route and past drawn, with ``model.history_frames`` the previous BEVs read and warped),
and the input building alone; the median over interleaved rounds, so every run sees the same load. Prints ms/frame
and the machine; bench/table_d.sh writes it beside Table D.
"""

from __future__ import annotations

import argparse
import platform
import statistics
import time
from pathlib import Path

import numpy as np
import torch

from topotraj.models.predictor import LearnedPredictor, load_model
from topotraj.toolkit.eval.evaluate import load_batch
from topotraj.toolkit.shards.store import ShardStore, find_stores


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", required=True, type=Path, help="a store or a folder of stores (the first is used)")
    ap.add_argument("--model", required=True, action="append", help="a run folder or checkpoint (repeatable)")
    ap.add_argument("--frames", type=int, default=32)
    ap.add_argument("--rounds", type=int, default=3)
    args = ap.parse_args()
    torch.set_num_threads(1)
    store = ShardStore(find_stores(args.data)[0])
    runs = []
    for spec in args.model:
        loaded = load_model(spec)
        runs.append((spec, loaded, LearnedPredictor.from_loaded(loaded, batch_size=1)))
    batch = load_batch(store, runs[0][1].params.num_future).take(np.arange(min(args.frames, len(store))))
    n = len(batch)
    total: dict[str, list[float]] = {s: [] for s, _, _ in runs}
    inputs: dict[str, list[float]] = {s: [] for s, _, _ in runs}
    for _, _, predictor in runs:
        predictor(batch.take(np.arange(2)))  # warm up
    for _ in range(args.rounds):
        for spec, _, predictor in runs:
            t0 = time.perf_counter()
            predictor(batch)
            total[spec].append(1000 * (time.perf_counter() - t0) / n)
            t0 = time.perf_counter()
            for i in range(n):
                predictor._inputs(batch, slice(i, i + 1))
            inputs[spec].append(1000 * (time.perf_counter() - t0) / n)
    print(f"{store.name}: {n} frames, batch 1, {args.rounds} interleaved rounds, median")
    print("| run | model | past channel | history frames | ms/frame (inputs + forward + modes) | of which inputs |")
    print("|---|---|---|---:|---:|---:|")
    for spec, loaded, _ in runs:
        m = loaded.cfg.model
        print(
            f"| {spec} | {m.name} | {m.past_channel} | {m.history_frames} | {statistics.median(total[spec]):.1f} "
            f"| {statistics.median(inputs[spec]):.1f} |"
        )
    print(f"machine: {platform.processor() or platform.machine()}, 1 torch thread, torch {torch.__version__}")


if __name__ == "__main__":
    main()
