"""``topotraj train``: train a model of the zoo on shard stores (resumable; torchrun for several processes)."""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import TYPE_CHECKING, List, Optional

import typer

from topotraj.models.config import PROFILES
from topotraj.models.zoo.registry import MODEL_NAMES, MODELS

from ._common import console, err_console, examples, fail, user_errors
from .storage import cache_dir_flag, cache_size_flag, location, storage_option_flag

if TYPE_CHECKING:  # torch is imported by the commands that need it, not by every topotraj start
    from topotraj.models.training.run import TrainRequest, TrainResult


def train_epilog() -> str:
    """Examples and the models of the registry (the epilog of ``topotraj train --help``; ``\\b``: kept unwrapped)."""
    models = "\n".join(f"  {e.name:<13} {e.description}" for e in MODELS.values())
    return (
        examples(
            "topotraj train --data shards/ --val val_shards/ --out runs/lite",
            "topotraj train --data shards/ --out runs/mtp --model mtp --epochs 30 --set train.threads=1",
            "topotraj train --out runs/lite --resume",
        )
        + "\n\n\b\nModels (--model):\n"
        + models
    )


@user_errors
def train_command(
    data: Optional[List[str]] = typer.Option(
        None,
        "--data",
        help="Training stores or folders of stores, also s3://bucket/prefix (repeatable); with --resume: the run's own.",
    ),
    out: Path = typer.Option(..., "--out", help="Run folder: config, run.json, log.csv, checkpoints/."),
    val: Optional[List[str]] = typer.Option(
        None,
        "--val",
        help="Validation stores or folders (repeatable, also s3://...); best.pt tracks their FDE; with --resume: the run's own.",
    ),
    config: Optional[str] = typer.Option(
        None,
        "--config",
        help=f"A shipped profile ({' | '.join(PROFILES)}) or a TOML file (default lite; with --resume: the run's config.toml).",
    ),
    model: Optional[str] = typer.Option(
        None, "--model", help=f"Model name: {' | '.join(MODEL_NAMES)} (default: the config's, topotraj); listed below."
    ),
    epochs: Optional[int] = typer.Option(None, "--epochs", help="Epochs of the schedule (overrides train.epochs)."),
    until: Optional[int] = typer.Option(
        None, "--until", min=1, help="Stop after this epoch; --resume later continues the same schedule."
    ),
    seed: Optional[int] = typer.Option(
        None, "--seed", min=0, help="Seed of initialisation, sampling and augmentation (train.seed)."
    ),
    resume: bool = typer.Option(
        False,
        "--resume",
        help="Continue the run in --out from checkpoints/last.pt with its own stores and config; flags given change them (named).",
    ),
    overrides: Optional[List[str]] = typer.Option(None, "--set", help="Override a config value: section.key=value (repeatable)."),
    device: Optional[str] = typer.Option(None, "--device", help="cpu | cuda (| cuda:N); default cpu, with --resume the run's."),
    storage_options: Optional[List[str]] = storage_option_flag(),
    cache_dir: Optional[Path] = cache_dir_flag(),
    cache_size: float = cache_size_flag(),
) -> None:
    """Train a model on labelled LiDAR stores; every epoch writes checkpoints/last.pt (and best.pt)."""
    from topotraj.models.config import apply_overrides, config_from_dict, load_config

    sets = list(overrides or [])
    if model:
        sets.append(f"model.name={model}")
    if epochs is not None:
        sets.append(f"train.epochs={epochs}")
    if seed is not None:
        sets.append(f"train.seed={seed}")
    saved = None
    if resume:  # run_folder reads checkpoints (torch): imported only here, so a refusal of a new run stays quick
        from topotraj.models.training.run_folder import read_run

        saved = read_run(out)
    if saved is not None:  # the run's own config, stores and device; a flag given changes them (train checks and names it)
        cfg = (
            load_config(config, sets)
            if config
            else config_from_dict(
                apply_overrides(saved["config"], sets),
                f"the config of {out / 'run.json'}" + (f" with --set {' '.join(sets)}" if sets else ""),
            )
        )
        data = data or [str(s["path"]) for s in saved["stores"]]
        val = val if val else [str(s["path"]) for s in saved.get("val_stores", [])]
        device = device or ("cuda" if str(saved.get("device", "cpu")).startswith("cuda") else "cpu")
    else:
        if not data:
            fail(
                f"--resume: {out} holds no training run (no run.json) to continue; start it with --data STORES"
                if resume
                else "--data is required: the training stores (the output folder of topotraj ingest)"
            )
        cfg = load_config(config or "lite", sets)
    data_locs = [location(d, storage_options, cache_dir, cache_size) for d in data or []]
    val_locs = [location(v, storage_options, cache_dir, cache_size) for v in val or []]
    refuse_no_samples(data_locs)
    from topotraj.models.training.run import TrainingInterrupted, TrainRequest  # torch: after the refusals

    req = TrainRequest(data=data_locs, out=out, cfg=cfg, val=val_locs, resume=resume, device=device or "cpu", until_epoch=until)
    try:
        train_with_bars(req)
    except TrainingInterrupted as e:  # 130 for SIGINT, 143 for SIGTERM, as a shell reports a signal
        fail(str(e), 128 + e.signum if e.signum else 1)


def refuse_no_samples(data_locs: list) -> None:
    """Stop before torch starts where the training stores hold no sample, with the verdict on each."""
    from topotraj.toolkit.shards.store import ShardStore, find_stores
    from topotraj.toolkit.verdict import require_samples

    from ._common import store_samples

    paths = [p for d in data_locs for p in find_stores(d)]
    if paths:
        require_samples(", ".join(str(d) for d in data_locs), [store_samples(ShardStore(p)) for p in paths], "train")


def train_with_bars(req: TrainRequest) -> TrainResult:
    """``train(req)`` with a progress bar per epoch and a line per finished epoch (rank 0 only)."""
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TaskID, TextColumn, TimeElapsedColumn, TimeRemainingColumn

    from topotraj.models.training.run import train

    cfg, out = req.cfg, req.out
    main = int(os.environ.get("RANK", "0")) == 0
    bars = Progress(
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("{task.fields[info]}"),
        TimeElapsedColumn(),
        TimeRemainingColumn(),
        console=err_console,
        transient=False,
        disable=not main,
    )
    task: dict[int, TaskID] = {}

    def on_step(epoch: int, done: int, total: int, info: dict[str, float]) -> None:
        if epoch not in task:
            task[epoch] = bars.add_task(f"epoch {epoch}", total=total, info="")
        loss = f"loss {info['loss']:.4f}" if math.isfinite(info["loss"]) else "loss …"  # the running mean, once synchronised
        bars.update(task[epoch], completed=done, info=f"{loss} · {info['samples_per_s']:.0f} samples/s")

    def on_epoch(epoch: int, row: dict[str, float]) -> None:
        val_txt = "".join(f" · {k[4:]} {row[k]:.3f}" for k in ("val_FDE", "val_minADE_1", "val_HitRate_1") if k in row)
        bars.console.print(
            f"epoch {epoch}/{cfg.train.epochs}: loss {row['loss']:.4f}{val_txt} · "
            f"{row['samples_per_s']:.0f} samples/s · {row['seconds']:.0f} s"
        )

    def on_note(text: str) -> None:
        bars.console.print(text)

    if main:
        console.print(f"train {cfg.model.name} ({cfg.profile} profile) → {out}")
    with bars:
        res = train(req, on_step, on_epoch, on_note)
    if main:
        from rich.markup import escape

        from topotraj.models.training.degenerate import summary

        line = summary(res.degenerate)
        console.print(
            f"[bold red]{escape(line)}[/]" if res.degenerate and res.degenerate["flagged"] else escape(line), highlight=False
        )
        best = f"best val FDE {res.best_fde:.3f} m" if res.best_fde is not None else "no --val: best.pt = lowest training loss"
        console.print(
            f"done: {res.epochs_done} epochs in {out} ({best}); evaluate with: topotraj eval --model {out} --data STORES"
        )
    return res
