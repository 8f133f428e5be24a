"""Inference cost of the generative decoders against the full model: ms per frame, backbone once, head K × steps.

    .venv/bin/python bench/bench_generative.py [--profile lite] [--batch 1,16] [--rounds 5] [--threads 1] [--device cpu]

For each batch size: the full model (``topotraj``) end to end; ``topotraj-diffusion`` / ``topotraj-flow`` split
into their forward (backbone + road head + condition tokens, run once per frame) and their sampling + clustering
(the denoiser runs ``num_samples × sample_steps`` times per frame) for several (K, steps, start) settings. Inputs are
random on the paper grid (4 × 300 × 400; cost does not depend on the values), no gradients, the profile's memory
format; each figure is the median over interleaved rounds. Prints ms/frame and the machine; docs/benchmarks.md
records them.
"""

from __future__ import annotations

import argparse
import platform
import statistics
import time
from dataclasses import replace
from typing import Callable

import torch

from topotraj.models.config import load_config
from topotraj.models.zoo import FitData, build_model, count_parameters, fit_buffers
from topotraj.models.zoo.generative import GenerativeTrajNet
from topotraj.toolkit.grid import BevGrid
from topotraj.toolkit.labels.samples import LabelParams

SETTINGS: list[tuple[int, int, str]] = [
    (20, 4, "noise"),
    (20, 2, "noise"),
    (20, 1, "noise"),
    (10, 4, "noise"),
    (20, 2, "anchors"),
]
"""(num_samples K, sample_steps, sample_start) measured for each generative model."""


def machine(device: torch.device) -> str:
    if device.type == "cuda":
        return f"{torch.cuda.get_device_name(device)}, torch {torch.__version__}"
    return f"{platform.processor() or platform.machine()}, {torch.get_num_threads()} torch threads, torch {torch.__version__}"


def build(profile: str, name: str, device: torch.device):
    cfg = load_config(profile, [f"model.name={name}"])
    grid, params = BevGrid(), LabelParams()
    fit = FitData(torch.randn(500, params.num_future, 2).cumsum(1).numpy())
    model, _ = build_model(cfg, grid, params, fit_buffers(cfg, params, fit)[0])
    model.to(device).eval()
    if cfg.train.channels_last == "on" or (cfg.train.channels_last == "auto" and device.type == "cuda"):
        model = model.to(memory_format=torch.channels_last)
    return model, cfg, grid


def timed(fn: Callable[[], object], device: torch.device) -> float:
    if device.type == "cuda":
        torch.cuda.synchronize(device)
    t0 = time.perf_counter()
    fn()
    if device.type == "cuda":
        torch.cuda.synchronize(device)
    return time.perf_counter() - t0


@torch.no_grad()
def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--profile", default="lite")
    ap.add_argument("--batch", default="1,16", help="Batch sizes, comma-separated.")
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--threads", type=int, default=0, help="torch threads (0: torch's default).")
    ap.add_argument("--device", default="cpu")
    args = ap.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    device = torch.device(args.device)
    torch.manual_seed(0)
    full, cfg, grid = build(args.profile, "topotraj", device)
    gens = {n: build(args.profile, n, device)[0] for n in ("topotraj-diffusion", "topotraj-flow")}
    print(f"machine: {machine(device)}; profile {args.profile}; {args.rounds} interleaved rounds, median")
    print(
        f"parameters: topotraj {count_parameters(full) / 1e6:.2f} M, "
        + ", ".join(f"{n} {count_parameters(m) / 1e6:.2f} M" for n, m in gens.items())
    )
    for b in (int(s) for s in args.batch.split(",")):
        x = torch.rand(b, 4, *grid.shape, device=device)
        if cfg.train.channels_last == "on" or (cfg.train.channels_last == "auto" and device.type == "cuda"):
            x = x.contiguous(memory_format=torch.channels_last)
        jobs: dict[str, Callable[[], object]] = {"topotraj (whole model)": lambda: full.modes(full(x))}
        for n, m in gens.items():
            assert isinstance(m, GenerativeTrajNet)
            out = m(x)
            jobs[f"{n} forward (backbone + condition, once)"] = lambda m=m: m(x)
            for k, steps, start in SETTINGS:

                def head(m=m, out=out, k=k, steps=steps, start=start):
                    m.sampling = replace(m.sampling, num_samples=k, steps=steps, start=start)
                    return m.modes(out)

                jobs[f"{n} head K={k} steps={steps} {start}"] = head
        for fn in jobs.values():  # warm-up
            fn()
        times: dict[str, list[float]] = {k: [] for k in jobs}
        for _ in range(args.rounds):
            for k, fn in jobs.items():
                times[k].append(timed(fn, device))
        print(f"\nbatch {b}: ms per frame")
        for k, ts in times.items():
            print(f"  {k:<52} {1e3 * statistics.median(ts) / b:8.2f}")


if __name__ == "__main__":
    main()
