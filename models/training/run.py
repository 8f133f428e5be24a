"""``train(request)``: what ``topotraj train`` calls, in three parts (the shape of nanoGPT's loop):

- **setup** (:func:`_setup`): stores → dataset, sampler; the model (fitted buffers, or the checkpoint's),
  optimiser, one-cycle schedule, GradScaler; the resumed position (:class:`Book`).
- **the epoch loop** (:func:`train`): ``engine.train_one_epoch`` per epoch, validation, a stop at a step
  boundary on SIGINT / SIGTERM.
- **bookkeeping** (:class:`Book`, :func:`_save_epoch`): best-so-far, checkpoints, log.csv — all of it in
  the checkpoint, so a resume continues every part of the run, best.pt included.

Under torchrun it runs DistributedDataParallel with rank 0 alone writing. The run folder is described
in ``checkpoint.py``; its lock and start / restart / resume rules in ``run_folder.py``.
"""

from __future__ import annotations

import json
import platform
import sys
import time
from contextlib import ExitStack
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np
import torch
import torch.distributed as dist
from torch import nn
from torch.utils.data import DataLoader

from topotraj.models.config import Config, dumps_toml
from topotraj.models.config import check_grid as check_config_grid
from topotraj.models.data import Augment, BlockShuffleSampler, TrajectoryDataset, collate
from topotraj.models.predictor import LearnedPredictor
from topotraj.models.zoo import NEEDS_FIT, FitData, build_model, count_parameters, fit_buffers
from topotraj.toolkit.errors import ConfigError, StoreError, TopotrajError, reason
from topotraj.toolkit.shards.store import find_stores
from topotraj.toolkit.version import TOOL_VERSION

from . import distributed as dist_env
from .checkpoint import RESUME_KEYS, checkpoint_dir, load_checkpoint, save_checkpoint, store_identity, write_json, write_text
from .degenerate import check_model
from .engine import EpochSums, NonFinite, StepSettings, train_one_epoch, validate
from .run_folder import (
    Change,
    check_resume,
    forget_unstarted_run,
    has_checkpoint,
    prepare_run_folder,
    read_log,
    run_lock,
    write_log,
)
from .schedule import build_optimizer, build_scheduler
from .stop import StopRequest, stop_on_signals


class TrainingInterrupted(TopotrajError):
    """SIGINT / SIGTERM (or Ctrl-C): the state at a step boundary was saved; the message says how to resume."""

    def __init__(self, message: str, signum: int | None = None):
        super().__init__(message)
        self.signum = signum


class TrainingDiverged(TopotrajError):
    """A non-finite loss or weight: training stopped, the last good checkpoint is kept."""


@dataclass
class TrainRequest:
    data: list[Path]
    out: Path
    cfg: Config
    val: list[Path] = field(default_factory=list)
    resume: bool = False
    device: str = "cpu"
    until_epoch: int | None = None  # stop after this epoch (a later --resume continues the same schedule)
    command: list[str] = field(default_factory=lambda: list(sys.argv))


@dataclass
class TrainResult:
    run_dir: Path
    epochs_done: int
    best_fde: float | None
    log: list[dict[str, float]]
    degenerate: dict[str, Any] | None = None  # the degenerate-model check (degenerate.check_model), rank 0


EpochCallback = Callable[[int, dict[str, float]], None]
TrainStepCallback = Callable[[int, int, int, dict[str, float]], None]
"""``on_step(epoch, batches_done, batches_total, info)``, epoch counted from 1."""


# -- bookkeeping -----------------------------------------------------------------------------------


@dataclass
class Best:
    """The best epoch so far: by validation FDE with ``--val``, by training loss without."""

    metric: str  # "val_FDE" | "loss"
    value: float | None = None
    epoch: int | None = None

    def update(self, row: dict[str, float], epoch: int) -> bool:
        score = row.get(self.metric)
        if score is None or not np.isfinite(score) or (self.value is not None and score >= self.value):
            return False
        self.value, self.epoch = float(score), epoch
        return True


@dataclass
class Book:
    """Where the run is: epochs completed, steps into the next one (with their loss sums), the best
    epoch, the log rows. Saved in every checkpoint and restored whole on resume."""

    best: Best
    epoch: int = 0
    batches_done: int = 0
    carry: EpochSums | None = None
    log: list[dict[str, float]] = field(default_factory=list)

    def to_state(self) -> dict[str, Any]:
        return {
            "epoch": self.epoch,
            "batches_done": self.batches_done,
            "partial": self.carry.to_state() if self.carry is not None and self.batches_done else None,
            "best": {"metric": self.best.metric, "value": self.best.value, "epoch": self.best.epoch},
            "best_fde": self.best.value if self.best.metric == "val_FDE" else None,
            "log": [dict(r) for r in self.log],
        }

    @classmethod
    def from_state(cls, state: dict[str, Any], metric: str, device: torch.device) -> Book:
        b = state.get("best") or {"metric": metric, "value": state.get("best_fde"), "epoch": None}
        return cls(
            Best(b["metric"], b["value"], b["epoch"]),
            int(state["epoch"]),
            int(state.get("batches_done", 0)),
            EpochSums.from_state(state.get("partial"), device),
            [dict(r) for r in state.get("log", [])],
        )


# -- setup -----------------------------------------------------------------------------------------


def _expand(paths: list[Path], flag: str) -> list[Path]:
    out = [p for s in paths for p in find_stores(s)]
    if paths and not out:
        raise StoreError(f"{flag} {', '.join(map(str, paths))} holds no shard stores (*.zarr); run topotraj ingest first")
    return out


def _amp_dtype(cfg: Config, device: torch.device) -> torch.dtype | None:
    amp = cfg.train.amp
    if amp == "auto":
        amp = "bf16" if device.type == "cuda" else "off"
    return {"bf16": torch.bfloat16, "fp16": torch.float16, "off": None}[amp]


def _channels_last(cfg: Config, device: torch.device) -> bool:
    mode = cfg.train.channels_last
    return device.type == "cuda" if mode == "auto" else mode == "on"


def _device(requested: str, env: dist_env.DistEnv) -> torch.device:
    if requested.startswith("cuda"):
        if not torch.cuda.is_available():
            raise ConfigError("--device cuda was asked for, but torch sees no CUDA GPU here; use --device cpu")
        return torch.device("cuda", env.local_rank if requested == "cuda" else torch.device(requested).index or 0)
    if requested != "cpu":
        raise ConfigError(f"--device {requested!r}: use cpu or cuda")
    return torch.device("cpu")


def _fit_data(ds: TrajectoryDataset, seed: int, flip: bool) -> FitData:
    future = np.concatenate([h.get().read("future")[:, : ds.params.num_future] for h in ds.handles])
    if flip:  # the model sees mirrored drives too: fit the anchors / set on both
        mirrored = future.copy()
        mirrored[..., 0] *= -1
        future = np.concatenate([future, mirrored])
    return FitData(future=future, seed=seed)


def _rng_state(device: torch.device) -> dict:
    state = {"torch": torch.get_rng_state()}
    if device.type == "cuda":
        state["cuda"] = torch.cuda.get_rng_state(device)
    return state


@dataclass
class Data:
    ds: TrajectoryDataset
    train_paths: list[Path]
    val_paths: list[Path]
    meta: dict[str, Any]
    best_metric: str  # what best.pt minimises: "val_FDE", or "loss" without validation samples


def _where(path: Any) -> Any:
    """What tells two stores apart: a local path resolved; a store on object storage (a ``RemotePath``) as it is."""
    return path.resolve() if isinstance(path, Path) else path


def _data(req: TrainRequest, env: dist_env.DistEnv, device: torch.device, note: Callable[[str], None]) -> Data:
    """The stores, checked, as a dataset, and the run.json document that describes the run."""
    cfg = req.cfg
    train_paths, val_paths = _expand(req.data, "--data"), _expand(req.val, "--val")
    if not train_paths:
        raise StoreError("--data names no stores; pass the output folder of topotraj ingest")
    same = sorted({_where(p) for p in train_paths} & {_where(p) for p in val_paths}, key=str)
    if same:
        note(
            f"warning: --val names {', '.join(p.name for p in same)}, which --data trains on too; "
            "its validation scores say nothing about new drives (pass stores of other drives to --val)"
        )
    ds = TrajectoryDataset(
        train_paths,
        Augment(cfg.augment.flip_p, cfg.augment.route_shift_m),
        seed=cfg.train.seed,
        past_channel=cfg.model.past_channel,
        history_frames=cfg.model.history_frames,
    )
    if len(ds) == 0:
        raise StoreError(
            f"the training stores {', '.join(p.name for p in train_paths)} hold no samples; "
            "ingest longer drives (samples need 10 future and 2 past keyframes)"
        )
    check_config_grid(cfg, ds.grid, "the training stores")
    val_samples = 0
    if val_paths:  # labels and BEV present, and the training grid (the dataset refuses mixed grids)
        val_samples = len(TrajectoryDataset(train_paths + val_paths)) - len(ds)
    meta: dict[str, Any] = {
        "tool": "topotraj",
        "tool_version": TOOL_VERSION,
        "command": req.command,
        "config": cfg.to_dict(),
        "model": cfg.model.name,
        "profile": cfg.profile,
        "stores": [store_identity(p) for p in train_paths],
        "val_stores": [store_identity(p) for p in val_paths],
        "samples": len(ds),
        "grid": ds.grid.to_dict(),
        "label_params": ds.params.to_dict(),
        "world_size": env.world_size,
        "device": str(device),
        "seed": cfg.train.seed,
        "torch": torch.__version__,
        "host": {
            "machine": platform.machine(),
            "processor": platform.processor(),
            "cpus": torch.get_num_threads(),
            "python": platform.python_version(),
        },
    }
    if device.type == "cuda":
        meta["host"]["gpu"] = torch.cuda.get_device_name(device)
    return Data(ds, train_paths, val_paths, meta, "val_FDE" if val_samples else "loss")


@dataclass
class Session:
    """Everything the epoch loop uses, built by :func:`_setup`."""

    cfg: Config
    out: Path
    env: dist_env.DistEnv
    device: torch.device
    data: Data
    sampler: BlockShuffleSampler
    steps: int  # per epoch and rank
    model: nn.Module  # DDP-wrapped under torchrun
    core: nn.Module
    criterion: Callable
    optimizer: torch.optim.Optimizer
    scheduler: torch.optim.lr_scheduler.OneCycleLR
    scaler: torch.amp.GradScaler
    settings: StepSettings
    predictor: LearnedPredictor
    buffers: dict[str, np.ndarray]

    def snapshot(self, book: Book) -> dict[str, Any]:
        return {
            "model": self.core.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "scheduler": self.scheduler.state_dict(),
            "scaler": self.scaler.state_dict(),
            **book.to_state(),
            "rng": _rng_state(self.device),
            "buffers": {k: torch.as_tensor(np.asarray(v, np.float32)) for k, v in self.buffers.items()},
            "config": self.cfg.to_dict(),
            "grid": self.data.ds.grid.to_dict(),
            "label_params": self.data.ds.params.to_dict(),
            "model_name": self.cfg.model.name,
            "tool_version": TOOL_VERSION,
        }


def _setup(
    req: TrainRequest,
    env: dist_env.DistEnv,
    device: torch.device,
    data: Data,
    state: dict | None,
    note,
    changes: list[Change] | None = None,
) -> tuple[Session, Book]:
    cfg, ds = req.cfg, data.ds
    if state is not None:
        buffers = {k: v.numpy() for k, v in state.get("buffers", {}).items()}
    else:
        fit = _fit_data(ds, cfg.train.seed, cfg.augment.flip_p > 0) if cfg.model.name in NEEDS_FIT else None
        buffers, fit_note = fit_buffers(cfg, ds.params, fit)
        if fit_note:
            note(f"trajectory set: {fit_note}")
    torch.manual_seed(cfg.train.seed)
    core, criterion = build_model(cfg, ds.grid, ds.params, buffers)
    core.to(device)
    channels_last = _channels_last(cfg, device)
    if channels_last:
        core = core.to(memory_format=torch.channels_last)
    model: nn.Module = core
    if env.enabled:
        model = nn.parallel.DistributedDataParallel(core, device_ids=[device.index] if device.type == "cuda" else None)
    sampler = BlockShuffleSampler(ds, seed=cfg.train.seed, rank=env.rank, world=env.world_size)
    steps = -(-sampler.per_rank // cfg.train.batch_size)
    optimizer = build_optimizer(model, cfg.train)
    scheduler = build_scheduler(optimizer, cfg.train, steps)
    amp_dtype = _amp_dtype(cfg, device)
    scaler = torch.amp.GradScaler(device.type, enabled=amp_dtype == torch.float16)
    book = Book(Best(data.best_metric))
    if state is not None:
        core.load_state_dict(state["model"])
        optimizer.load_state_dict(state["optimizer"])
        scheduler.load_state_dict(state["scheduler"])
        if state.get("scaler"):
            scaler.load_state_dict(state["scaler"])
        book = Book.from_state(state, book.best.metric, device)
        if "log" not in state:  # format 1: the rows are only in log.csv
            book.log = read_log(Path(req.out) / "log.csv", book.epoch)
        torch.set_rng_state(state["rng"]["torch"])
        if device.type == "cuda" and "cuda" in state["rng"]:
            torch.cuda.set_rng_state(state["rng"]["cuda"], device)
        apply_changes(optimizer, scheduler, changes or [])
        note(
            f"resuming {req.out} at epoch {book.epoch + 1}"
            + (f", batch {book.batches_done + 1}" if book.batches_done else "")
            + (f" with {', '.join(map(str, changes))}" if changes else "")
        )
    settings = StepSettings(device, cfg.train.grad_clip, amp_dtype, channels_last)
    predictor = LearnedPredictor(
        core,
        ds.grid,
        ds.params,
        device,
        cfg.train.val_batch_size,
        cfg.model.past_channel,
        amp_dtype,
        channels_last=channels_last,
        history_frames=cfg.model.history_frames,
    )
    session = Session(
        cfg,
        Path(req.out),
        env,
        device,
        data,
        sampler,
        steps,
        model,
        core,
        criterion,
        optimizer,
        scheduler,
        scaler,
        settings,
        predictor,
        buffers,
    )
    return session, book


def apply_changes(
    optimizer: torch.optim.Optimizer, scheduler: torch.optim.lr_scheduler.OneCycleLR, changes: list[Change]
) -> None:
    """What a resume changes in the restored optimiser and schedule: ``train.lr`` scales the one-cycle curve's
    peak, start and end (and the current rate) by new / old, so the schedule goes on at the new height;
    ``train.weight_decay`` replaces the decay. The other changeable values are read from the config each step."""
    for c in changes:
        if c.key == "train.lr":
            ratio = float(c.after) / float(c.before)
            for group in optimizer.param_groups:
                for k in ("lr", "initial_lr", "max_lr", "min_lr"):
                    if k in group:
                        group[k] *= ratio
            scheduler._last_lr = [float(g["lr"]) for g in optimizer.param_groups]  # what get_last_lr() reports
        elif c.key == "train.weight_decay":
            for group in optimizer.param_groups:
                group["weight_decay"] = float(c.after)


def _write_run_files(s: Session, book: Book) -> None:
    """config.toml, run.json, and log.csv as the checkpoint has it (rank 0)."""
    try:
        s.out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise StoreError(f"cannot create {s.out} ({reason(e, 100)}); choose a writable --out folder") from None
    write_text(s.out / "config.toml", dumps_toml(s.cfg.to_dict()))
    write_json(s.out / "run.json", {**s.data.meta, "parameters": count_parameters(s.core)})
    write_log(s.out / "log.csv", book.log)


def _save_epoch(s: Session, book: Book, improved: bool) -> None:
    """best.pt first, then last.pt, then log.csv: a kill between them resumes from the previous last.pt
    and redoes the epoch, which rewrites best.pt with the same state."""
    snap = s.snapshot(book)
    if improved:
        save_checkpoint(snap, checkpoint_dir(s.out) / "best.pt")
    save_checkpoint(snap, checkpoint_dir(s.out) / "last.pt")
    write_log(s.out / "log.csv", book.log)
    _tensorboard(s.out, book.log[-1])


# -- the loop --------------------------------------------------------------------------------------


def _stop_check(stop: StopRequest, env: dist_env.DistEnv) -> Callable[[], bool]:
    """``stop`` as every rank agrees on it (an all-reduce per step under torchrun, so all stop at the same step)."""
    if not env.enabled:
        return lambda: bool(stop)

    def agreed() -> bool:
        flag = torch.tensor([1 if stop else 0], device="cuda" if dist.get_backend() == "nccl" else "cpu")
        dist.all_reduce(flag, op=dist.ReduceOp.MAX)
        return bool(flag.item())

    return agreed


def _interrupted(s: Session, stop: StopRequest, book: Book) -> TrainingInterrupted:
    where = (
        f"in epoch {book.epoch + 1} after {book.batches_done} of {s.steps} batches"
        if book.batches_done
        else f"after epoch {book.epoch}"
    )
    return TrainingInterrupted(
        f"{stop.name or 'interrupted'}: stopped {where} at a step boundary; the state is saved in "
        f"{checkpoint_dir(s.out) / 'last.pt'}; continue with: topotraj train --resume --out {s.out} (same --data/--config)",
        stop.signum,
    )


def _diverged(s: Session, epoch: int, e: NonFinite) -> TrainingDiverged:
    last = checkpoint_dir(s.out) / "last.pt"
    kept = f"the last good checkpoint {last} is kept" if last.exists() else "no checkpoint was written"
    return TrainingDiverged(
        f"epoch {epoch + 1}, step {e.step}: {e.what}; training stopped and {kept}; "
        "lower train.lr or train.grad_clip, or check the stores (topotraj inspect --verify)"
    )


def _run_epochs(s: Session, book: Book, last_epoch: int, stop: StopRequest, on_step, on_epoch) -> None:
    cfg, env = s.cfg, s.env
    should_stop = _stop_check(stop, env)
    for epoch in range(book.epoch, last_epoch):
        s.sampler.set_epoch(epoch, skip=book.batches_done * cfg.train.batch_size)
        loader = DataLoader(
            s.data.ds,
            batch_size=cfg.train.batch_size,
            sampler=s.sampler,
            num_workers=cfg.train.workers,
            collate_fn=collate,
            pin_memory=s.device.type == "cuda",
            persistent_workers=False,
            # its own generator: creating a loader must not draw from the global RNG
            # (dropout's), or a mid-epoch resume would see other masks than one run
            generator=torch.Generator().manual_seed(cfg.train.seed * 100_003 + epoch),
        )
        step_cb = (lambda done, total, info, e=epoch + 1: on_step(e, done, total, info)) if (on_step and env.is_main) else None
        try:
            outcome = train_one_epoch(
                s.model,
                s.criterion,
                loader,
                s.optimizer,
                s.scheduler,
                s.scaler,
                s.settings,
                batches_total=s.steps,
                start=book.batches_done,
                carry=book.carry,
                on_step=step_cb,
                should_stop=should_stop,
            )
        except NonFinite as e:
            raise _diverged(s, epoch, e) from None
        if outcome.stopped:
            book.batches_done, book.carry = outcome.batches_done, outcome.carry
            if env.is_main:
                save_checkpoint(s.snapshot(book), checkpoint_dir(s.out) / "last.pt")
            raise _interrupted(s, stop, book)
        stats = dist_env.mean_over_ranks(outcome.stats, env)
        row: dict[str, float] = {"epoch": epoch + 1, **stats, "lr": float(s.scheduler.get_last_lr()[0])}
        book.epoch, book.batches_done, book.carry = epoch + 1, 0, None
        if env.is_main:
            if s.data.val_paths:
                vt = time.perf_counter()
                row.update(validate(s.predictor, s.data.val_paths, cfg.train.val_metric))
                row["val_seconds"] = time.perf_counter() - vt
            book.log.append(row)
            _save_epoch(s, book, book.best.update(row, epoch + 1))
            if on_epoch:
                on_epoch(epoch + 1, row)
        dist_env.barrier(env)
        if epoch + 1 < last_epoch and should_stop():
            raise _interrupted(s, stop, book)


def train(
    req: TrainRequest,
    on_step: TrainStepCallback | None = None,
    on_epoch: EpochCallback | None = None,
    on_note: Callable[[str], None] | None = None,
) -> TrainResult:
    cfg, out = req.cfg, Path(req.out)
    env = dist_env.init_from_env(torch.device("cuda") if req.device.startswith("cuda") else torch.device("cpu"))
    device = _device(req.device, env)
    if device.type == "cuda":
        torch.cuda.set_device(device)
    note = on_note if (on_note and env.is_main) else (lambda s: None)
    if cfg.train.threads:
        torch.set_num_threads(cfg.train.threads)
    stop = StopRequest()
    # Denormal floats (below 1.2e-38) make x86 float math many times slower. Ablation T3 made them once its heatmap
    # loss stopped falling (epoch 3 on): its training step took 0.84 s with them and 0.54 s flushed to zero
    # (bench/bench_denormal.py: its epoch-7 checkpoint, batch 32, one thread; two threads 0.60 and 0.35 s).
    # Flushing changes only values below 1.2e-38.
    flush = False
    with ExitStack() as stack:
        stack.enter_context(stop_on_signals(stop))
        stack.callback(dist_env.shutdown, env)
        data = _data(req, env, device, note)
        made = not out.exists()
        if env.is_main:
            stack.enter_context(run_lock(out))
            resume, msg = prepare_run_folder(out, req.resume)
            if msg:
                note(msg)
        dist_env.barrier(env)
        if not env.is_main:
            resume = req.resume and has_checkpoint(out)
        state, changes = None, None
        if resume:
            state = load_checkpoint(checkpoint_dir(out) / "last.pt", require=RESUME_KEYS)
            # against the checkpoint's config: the values its weights, optimiser and schedule were made with
            previous = {**json.loads((out / "run.json").read_text()), "config": state["config"]}
            changes = check_resume(previous, data.meta, out)
            if changes:
                data.meta["resumes"] = [
                    *previous.get("resumes", []),
                    {"epoch": int(state["epoch"]), "changed": {c.key: [c.before, c.after] for c in changes}},
                ]
            elif previous.get("resumes"):
                data.meta["resumes"] = previous["resumes"]
        s, book = _setup(req, env, device, data, state, note, changes)
        try:
            if env.is_main:
                _write_run_files(s, book)
            flush = torch.set_flush_denormal(device.type == "cpu")
            _run_epochs(s, book, min(cfg.train.epochs, req.until_epoch or cfg.train.epochs), stop, on_step, on_epoch)
        except TopotrajError:  # a bad store or a divergence before any checkpoint: nothing of the run is kept
            if env.is_main and not resume:
                forget_unstarted_run(out, made)
            raise
        finally:
            if flush:
                torch.set_flush_denormal(False)  # the process's default again: it is global state
        record = _check_degenerate(s) if env.is_main else None
    return TrainResult(out, book.epoch, book.best.value if book.best.metric == "val_FDE" else None, book.log, record)


def _check_degenerate(s: Session) -> dict[str, Any] | None:
    """The degenerate-model check on the last weights (validation stores, else training stores), into run.json."""
    record = check_model(s.predictor, s.data.val_paths or s.data.train_paths)
    write_json(s.out / "run.json", {**s.data.meta, "parameters": count_parameters(s.core), "degenerate": record})
    return record


_TB: dict[Path, object] = {}


def _tensorboard(out: Path, row: dict[str, float]) -> None:
    """TensorBoard scalars when the optional ``tensorboard`` package is installed."""
    try:
        from torch.utils.tensorboard import SummaryWriter
    except ImportError:
        return
    w = _TB.setdefault(out, SummaryWriter(str(out / "tensorboard")))
    for k, v in row.items():
        if k != "epoch":
            w.add_scalar(k, v, int(row["epoch"]))  # type: ignore[attr-defined]
    w.flush()  # type: ignore[attr-defined]
