"""What denormal floats cost a trained model's training step, with and without flushing them to zero.

    .venv/bin/python bench/bench_denormal.py --store reproduce/train reproduce/runs/topotraj-t3/checkpoints/last.pt

Forward + losses + backward (no optimiser step) on one real batch of ``--batch`` samples of the store, ``--steps``
times, at ``--threads`` torch threads, first as torch leaves it and then with ``torch.set_flush_denormal(True)``
(what ``topotraj train`` sets on CPU). Unlike bench_train.py the weights and inputs are real: denormals come from
the values, so random ones do not show them. Prints the median seconds per step and the machine.
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch
from bench_train import machine  # bench/ is on sys.path when a script in it runs

from topotraj.models.data import TrajectoryDataset, collate, to_model_input
from topotraj.models.predictor import load_model
from topotraj.models.training.engine import TARGETS
from topotraj.models.zoo import build_model


def step_seconds(checkpoint: str, batch: dict[str, torch.Tensor], steps: int) -> float:
    loaded = load_model(checkpoint)
    _, criterion = build_model(loaded.cfg, loaded.grid, loaded.params)
    model = loaded.model.train().to(memory_format=torch.channels_last)
    x = to_model_input(batch).contiguous(memory_format=torch.channels_last)
    targets = {k: batch[k] for k in TARGETS}
    times = []
    for _ in range(steps + 1):  # the first step warms up
        t = time.perf_counter()
        criterion(model(x), targets)["total"].backward()
        model.zero_grad(set_to_none=True)
        times.append(time.perf_counter() - t)
    return statistics.median(times[1:])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("checkpoints", nargs="+")
    ap.add_argument("--store", required=True, help="a labelled LiDAR store, or a folder of them")
    ap.add_argument("--batch", type=int, default=32)
    ap.add_argument("--first", type=int, default=1000, help="index of the batch's first sample")
    ap.add_argument("--steps", type=int, default=4)
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    ds = TrajectoryDataset([args.store])
    batch = collate(ds.__getitems__(list(range(args.first, args.first + args.batch))))
    print(f"machine: {machine(torch.device('cpu'))}")
    for checkpoint in args.checkpoints:
        cost = {}
        for flush in (False, True):
            torch.set_flush_denormal(flush)
            cost[flush] = step_seconds(checkpoint, batch, args.steps)
        torch.set_flush_denormal(False)
        print(f"{checkpoint}: {cost[False]:.2f} s a step as is, {cost[True]:.2f} s with denormals flushed (batch {args.batch})")


if __name__ == "__main__":
    main()
