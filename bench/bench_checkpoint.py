"""What the checkpoint checksums cost: save and load of a full training checkpoint (model, AdamW moments,
schedule) of each profile, with topotraj's checksummed writer and checking loader against plain
``torch.save`` / ``torch.load``.

    .venv/bin/python bench/bench_checkpoint.py [--profiles lite,paper] [--repeats 3]

Prints seconds per save and load, the file size and the machine.
"""

from __future__ import annotations

import argparse
import platform
import statistics
import tempfile
import time
from pathlib import Path

import torch

from topotraj.models.config import load_config
from topotraj.models.training.checkpoint import MODEL_KEYS, load_checkpoint, save_checkpoint
from topotraj.models.training.schedule import build_optimizer, build_scheduler
from topotraj.models.zoo import build_model, count_parameters
from topotraj.toolkit.grid import BevGrid
from topotraj.toolkit.labels.samples import LabelParams


def training_state(profile: str) -> dict:
    cfg = load_config(profile)
    model, _ = build_model(cfg, BevGrid(), LabelParams())
    opt = build_optimizer(model, cfg.train)
    sched = build_scheduler(opt, cfg.train, 100)
    for p in model.parameters():
        p.grad = torch.randn_like(p) * 1e-3
    opt.step()  # fills the AdamW moments, as after a real step
    sched.step()
    return {
        "model": model.state_dict(),
        "optimizer": opt.state_dict(),
        "scheduler": sched.state_dict(),
        "epoch": 1,
        "config": cfg.to_dict(),
        "grid": BevGrid().to_dict(),
        "label_params": LabelParams().to_dict(),
        "parameters": count_parameters(model),
    }


def seconds(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return statistics.median(times)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--profiles", default="lite,paper")
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    print(f"{platform.processor() or platform.machine()}, {torch.get_num_threads()} torch threads, torch {torch.__version__}")
    with tempfile.TemporaryDirectory() as tmp:
        for profile in args.profiles.split(","):
            state = training_state(profile)
            plain, checked = Path(tmp) / "plain.pt", Path(tmp) / "checked.pt"
            s_plain = seconds(lambda: torch.save(state, plain), args.repeats)
            s_checked = seconds(lambda: save_checkpoint(state, checked), args.repeats)
            l_plain = seconds(lambda: torch.load(plain, weights_only=True), args.repeats)
            l_checked = seconds(lambda: load_checkpoint(checked, require=MODEL_KEYS), args.repeats)
            mb = checked.stat().st_size / 1e6
            print(
                f"{profile}: {state['parameters']:,} parameters, {mb:.1f} MB; save {s_plain:.3f} s plain, "
                f"{s_checked:.3f} s checksummed; load {l_plain:.3f} s plain, {l_checked:.3f} s checked"
            )


if __name__ == "__main__":
    main()
