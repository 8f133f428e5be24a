"""Training and inference throughput of the zoo on this machine (or a GPU with --device cuda).

    .venv/bin/python bench/bench_train.py [--profiles lite,paper] [--models topotraj,mtp] [--device cpu|cuda]
    .venv/bin/python bench/bench_train.py --store shards/ --profiles lite     # end to end, loader included

Model step: forward + losses + backward + AdamW step + one-cycle step on batches of the profile's
size, inputs on the paper grid (4 × 300 × 400) drawn at random (cost does not depend on the values).
With ``--store``: the same through ``topotraj train``'s loader (flips, route shifts, masks and heatmaps
drawn per sample, main process) on a real store. Inference: one frame (batch 1), no gradients.
Prints samples/s, ms/frame and the machine; docs/benchmarks.md records them.
"""

from __future__ import annotations

import argparse
import platform
import statistics
import time

import torch

from topotraj.models.config import load_config
from topotraj.models.data import Augment, BlockShuffleSampler, TrajectoryDataset, collate, to_model_input
from topotraj.models.training.engine import TARGETS
from topotraj.models.training.schedule import build_optimizer, build_scheduler
from topotraj.models.zoo import FitData, build_model, count_parameters, fit_buffers
from topotraj.toolkit.grid import BevGrid
from topotraj.toolkit.labels.samples import LabelParams


def machine(device: torch.device) -> str:
    if device.type == "cuda":
        return f"{torch.cuda.get_device_name(device)}, torch {torch.__version__}"
    return f"{platform.processor() or platform.machine()}, {torch.get_num_threads()} torch threads, torch {torch.__version__}"


def random_batch(b: int, grid: BevGrid, params: LabelParams, device: torch.device) -> dict[str, torch.Tensor]:
    h, w = grid.scaled_shape(params.target_scale)
    return {
        "bev": torch.randint(0, 255, (b, 3, *grid.shape), dtype=torch.uint8),
        "route_mask": (torch.rand(b, *grid.shape) > 0.95).to(torch.uint8),
        "heatmap": torch.rand(b, params.num_future, h, w),
        "target_uv": torch.rand(b, params.num_future, 2),
        "future": torch.randn(b, params.num_future, 2).cumsum(1),
        "traj_mask": (torch.rand(b, h, w) > 0.9).to(torch.uint8),
    }


def bench(profile: str, name: str, device: torch.device, steps: int, store: str | None) -> None:
    cfg = load_config(profile, [f"model.name={name}"])
    grid, params = BevGrid(), LabelParams()
    fit = FitData(torch.randn(500, params.num_future, 2).cumsum(1).numpy())
    model, crit = build_model(cfg, grid, params, fit_buffers(cfg, params, fit)[0])
    model.to(device)
    cl = cfg.train.channels_last == "on" or (cfg.train.channels_last == "auto" and device.type == "cuda")
    if cl:
        model = model.to(memory_format=torch.channels_last)
    amp = {"auto": torch.bfloat16 if device.type == "cuda" else None, "bf16": torch.bfloat16, "fp16": torch.float16, "off": None}[
        cfg.train.amp
    ]
    opt = build_optimizer(model, cfg.train)
    sched = build_scheduler(opt, cfg.train, 10_000)
    b = cfg.train.batch_size
    if store:
        ds = TrajectoryDataset([store], Augment(), seed=0)
        sampler = BlockShuffleSampler(ds)
        loader = torch.utils.data.DataLoader(ds, batch_size=b, sampler=sampler, collate_fn=collate)
        batches = iter(loader)
    fixed = random_batch(b, grid, params, device)

    def step() -> int:
        nonlocal batches
        if store:
            try:
                batch = next(batches)
            except StopIteration:
                batches = iter(loader)
                batch = next(batches)
        else:
            batch = fixed
        x = to_model_input(batch, device)
        if cl:
            x = x.contiguous(memory_format=torch.channels_last)
        targets = {k: batch[k].to(device) for k in TARGETS}
        with torch.autocast(device.type, dtype=amp or torch.float32, enabled=amp is not None):
            out = model(x)
        loss = crit(out, targets)["total"]
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), cfg.train.grad_clip)
        opt.step()
        sched.step()
        return len(x)

    def sync():
        if device.type == "cuda":
            torch.cuda.synchronize()

    model.train()
    for _ in range(2):
        step()
    sync()
    times = []
    for _ in range(steps):
        t = time.perf_counter()
        n = step()
        sync()
        times.append(time.perf_counter() - t)
    train_sps = n / statistics.median(times)
    model.eval()
    x1 = to_model_input(random_batch(1, grid, params, device), device)
    if cl:
        x1 = x1.contiguous(memory_format=torch.channels_last)
    inf = []
    with torch.no_grad(), torch.autocast(device.type, dtype=amp or torch.float32, enabled=amp is not None):
        for i in range(12):
            t = time.perf_counter()
            model.modes(model(x1))
            sync()
            if i >= 2:
                inf.append(time.perf_counter() - t)
    where = "loader + model" if store else "model step"
    print(
        f"{profile:>5} {name:<12} {count_parameters(model) / 1e6:6.2f} M params  batch {b:>3}  "
        f"train {train_sps:7.1f} samples/s ({where}, median of {steps})  inference {1000 * statistics.median(inf):6.1f} ms/frame"
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--profiles", default="lite,paper")
    ap.add_argument("--models", default="topotraj")
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--steps", type=int, default=8)
    ap.add_argument("--store", default=None, help="a labelled LiDAR store: time the real loader too")
    a = ap.parse_args()
    device = torch.device(a.device)
    print(f"machine: {machine(device)}")
    for profile in a.profiles.split(","):
        for name in a.models.split(","):
            bench(profile, name, device, a.steps if profile == "lite" or device.type == "cuda" else max(3, a.steps // 3), a.store)


if __name__ == "__main__":
    main()
