"""The run folder and its checkpoints.

    RUN_DIR/config.toml           the resolved configuration
    RUN_DIR/run.json              tool version, command, stores + hashes, grid, label parameters, model, world size, device, seed
    RUN_DIR/log.csv               one row per completed epoch, rewritten from last.pt's ``log`` after every epoch
    RUN_DIR/checkpoints/last.pt   written atomically after every epoch and when a signal stops the run
    RUN_DIR/checkpoints/best.pt   the epoch with the lowest validation FDE (lowest training loss without --val)
    RUN_DIR.lock                  held (flock) while ``topotraj train`` writes the folder

A checkpoint is a dict with ``model`` (state_dict), ``optimizer``, ``scheduler``, ``scaler``, ``epoch``
(epochs completed), ``batches_done`` (steps within the next epoch, after a stop) and ``partial`` (that
epoch's running loss sums), ``rng`` (torch CPU/CUDA states), ``buffers`` (fitted anchors / trajectory
set), ``config``, ``grid``, ``label_params``, ``model_name``, ``best`` (metric, value, epoch),
``best_fde``, ``log`` (the rows of log.csv), ``format`` = "topotraj-checkpoint", ``format_version`` and
``checksums``: the SHA-256 of every tensor's bytes (by its path in the dict, e.g. ``model/head.weight``)
and of the other values, checked on every load. Only tensors and plain Python values, so it loads with
``torch.load(weights_only=True)``.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
from pathlib import Path
from typing import Any, Iterator

import torch

from topotraj.toolkit.errors import ConfigError, StoreError, reason
from topotraj.toolkit.grid import BevGrid
from topotraj.toolkit.shards.store import metadata_bytes

FORMAT = "topotraj-checkpoint"
FORMAT_VERSION = 2  # 2: checksums, scaler, best, log, partial; 1 (no checksums) still loads
TMP_MARK = ".tmp-"

# What each use of a checkpoint reads; a file that lacks one is refused naming it.
MODEL_KEYS = ("model", "config", "grid", "label_params")
RESUME_KEYS = (*MODEL_KEYS, "optimizer", "scheduler", "epoch", "rng")


def checkpoint_dir(run_dir: Path) -> Path:
    return Path(run_dir) / "checkpoints"


def store_identity(path: Path) -> dict[str, Any]:
    """A store's name, path and the SHA-256 of its metadata (sources, map, labels: what defines its content)."""
    return {"name": path.name, "path": str(path), "sha256": hashlib.sha256(metadata_bytes(path)).hexdigest()}


# -- checksums -------------------------------------------------------------------------------------


def _leaves(obj: Any, path: str = "") -> Iterator[tuple[str, Any]]:
    """(path, value) of every tensor and plain value in nested dicts / lists, in a fixed order."""
    if isinstance(obj, dict):
        for k in sorted(obj, key=str):
            yield from _leaves(obj[k], f"{path}/{k}" if path else str(k))
    elif isinstance(obj, (list, tuple)):
        for i, v in enumerate(obj):
            yield from _leaves(v, f"{path}/{i}")
    else:
        yield path, obj


def tensor_digest(t: torch.Tensor) -> str:
    """SHA-256 of a tensor's dtype, shape and bytes (any dtype, any device)."""
    flat = t.detach().reshape(-1).contiguous().cpu()
    h = hashlib.sha256(f"{flat.dtype}{tuple(t.shape)}".encode())
    h.update(flat.view(torch.uint8).numpy().tobytes() if flat.numel() else b"")
    return h.hexdigest()


def checksums(state: dict[str, Any]) -> dict[str, str]:
    """One digest per tensor, by path, and ``"values"`` over every other value (epoch, config, best, …)."""
    sums: dict[str, str] = {}
    plain: list[tuple[str, Any]] = []
    for path, v in _leaves({k: v for k, v in state.items() if k != "checksums"}):
        if isinstance(v, torch.Tensor):
            sums[path] = tensor_digest(v)
        else:
            plain.append((path, v))
    sums["values"] = hashlib.sha256(json.dumps(plain, default=repr).encode()).hexdigest()
    return sums


def checksum_problems(state: dict[str, Any]) -> list[str]:
    """What fails its stored checksum (empty: intact); ``["no checksums"]`` for format-1 files."""
    stored = state.get("checksums")
    if not isinstance(stored, dict):
        return ["no checksums"]
    now = checksums(state)
    bad = [p for p in sorted(set(stored) | set(now)) if stored.get(p) != now.get(p)]
    return [("the plain values (epoch, config, …)" if p == "values" else f"tensor {p}") for p in bad]


def nonfinite_tensors(tensors: dict[str, torch.Tensor]) -> list[str]:
    """Names of floating-point tensors holding NaN or ±inf."""
    return [
        k for k, t in tensors.items() if isinstance(t, torch.Tensor) and t.is_floating_point() and not bool(t.isfinite().all())
    ]


# -- writing and reading -------------------------------------------------------------------------------


def _tmp_path(path: Path) -> Path:
    return path.with_name(f".{path.name}{TMP_MARK}{os.getpid()}")


def save_checkpoint(state: dict[str, Any], path: Path) -> None:
    """Atomic and checksummed: write beside the target, then rename, so an interrupted or failed save
    (a kill, a full disk) never leaves half a file; the temporary file is removed on failure."""
    doc = {"format": FORMAT, "format_version": FORMAT_VERSION, **state}
    doc["checksums"] = checksums(doc)
    tmp = _tmp_path(path)
    failure = None
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        torch.save(doc, tmp)
        os.replace(tmp, path)
    except (OSError, RuntimeError) as e:  # torch's zip writer reports a full disk as RuntimeError
        failure = reason(e, 120)
    if failure is not None:  # outside the except block: its traceback (holding torch's open writer) is gone
        tmp.unlink(missing_ok=True)
        raise StoreError(
            f"cannot write checkpoint {path} ({failure}{_free_space(path.parent)}); the previous checkpoint is "
            "kept; free space on that disk or choose a writable --out, then rerun with --resume"
        )


def _free_space(folder: Path) -> str:
    """ ", N KiB free on that disk" (torch's zip writer does not say the disk is full), or nothing."""
    try:
        return f", {shutil.disk_usage(folder).free // 1024} KiB free on that disk"
    except OSError:
        return ""


def remove_temporaries(run_dir: Path) -> list[Path]:
    """Delete the ``.NAME.tmp-PID`` files a killed run left in ``run_dir`` and its checkpoints (call with
    the run folder's lock held: no other writer can be using them)."""
    gone = []
    for folder in (Path(run_dir), checkpoint_dir(run_dir)):
        for f in folder.glob(f".*{TMP_MARK}*") if folder.is_dir() else []:
            f.unlink(missing_ok=True)
            gone.append(f)
    return gone


def resolve_checkpoint(path: Path) -> Path:
    """A run folder (its best checkpoint) or a checkpoint file."""
    path = Path(path)
    if path.is_dir():
        for name in ("best.pt", "last.pt"):
            if (checkpoint_dir(path) / name).exists():
                return checkpoint_dir(path) / name
        raise StoreError(f"{path} holds no checkpoints/best.pt or last.pt; is it a topotraj train run folder?")
    if not path.exists():
        raise StoreError(f"{path} does not exist; pass a run folder of topotraj train or a checkpoint .pt")
    return path


def read_checkpoint(path: Path, map_location: str | torch.device = "cpu") -> dict[str, Any]:
    """The checkpoint dict, with its format checked; no checksum or key check (see :func:`load_checkpoint`)."""
    try:
        state = torch.load(path, map_location=map_location, weights_only=True)
    except Exception as e:  # torch raises many types for a damaged or non-torch file
        raise StoreError(
            f"{path} is not a readable checkpoint ({reason(e, 120)}); "
            "it may be truncated or from another tool; retrain or pass another file"
        ) from None
    if not isinstance(state, dict) or state.get("format") != FORMAT:
        raise StoreError(
            f"{path} is a torch file but not a topotraj checkpoint (no format marker); "
            "pass a checkpoint written by topotraj train"
        )
    version = state.get("format_version", 0)
    if not isinstance(version, int) or version > FORMAT_VERSION:
        raise StoreError(f"{path} has checkpoint format {version!r}, this topotraj reads ≤ {FORMAT_VERSION}; upgrade topotraj")
    return state


def load_checkpoint(
    path: Path, map_location: str | torch.device = "cpu", require: tuple[str, ...] = MODEL_KEYS
) -> dict[str, Any]:
    """Read and check a checkpoint: format, the keys ``require`` names, every checksum, finite weights.
    A damaged, foreign, incomplete or diverged file is one clear :class:`StoreError`."""
    path = resolve_checkpoint(path)
    state = read_checkpoint(path, map_location)
    missing = [k for k in require if k not in state]
    if missing:
        raise StoreError(
            f"{path} is a topotraj checkpoint without {', '.join(missing)}; it was written by a damaged "
            "or foreign tool; use another checkpoint or retrain"
        )
    problems = checksum_problems(state)
    if problems and problems != ["no checksums"]:
        raise StoreError(
            f"{path} is damaged: {problems[0]} fails its checksum"
            + (f" (and {len(problems) - 1} more)" if len(problems) > 1 else "")
            + "; use the other checkpoint of the run (best.pt / last.pt) or retrain"
        )
    bad = nonfinite_tensors(state["model"]) if isinstance(state["model"], dict) else []
    if bad:
        raise StoreError(
            f"{path} holds non-finite weights ({len(bad)} tensors with NaN or inf, first {bad[0]}): "
            "its training diverged; use an earlier checkpoint or retrain with a lower train.lr"
        )
    return state


WEIGHT_KEYS = (*MODEL_KEYS, "buffers", "epoch", "model_name", "tool_version", "best")
"""What a weights-only checkpoint keeps: all that ``load_model`` reads, and the epoch it was taken at."""


def export_weights(src: Path, dst: Path) -> Path:
    """A run's checkpoint (checked on reading) → a weights-only one at ``dst``: weights, fitted buffers, config,
    grid, label parameters and epoch, without the optimiser, schedule, RNG state and log (a third of the size;
    it cannot be resumed, only used). Written atomically and checksummed like every checkpoint."""
    state = load_checkpoint(src)
    save_checkpoint({k: state[k] for k in WEIGHT_KEYS if k in state}, Path(dst))
    return Path(dst)


def check_grid(checkpoint_grid: dict, data_grid: BevGrid, where: str) -> None:
    """Refuse data whose grid differs from the one a model was trained on, naming the numbers."""
    diff = [f"{k} {m:g} (model) vs {d:g} (data)" for k, m, d in data_grid.differences(checkpoint_grid)]
    if diff:
        raise ConfigError(f"{where}: the model was trained on another BEV grid: {', '.join(diff)}; ingest with the model's grid")


def write_json(path: Path, doc: dict) -> None:
    write_text(path, json.dumps(doc, indent=2) + "\n")


def write_text(path: Path, text: str) -> None:
    """Atomic text write into the run folder; a failure is one line and leaves no temporary file."""
    tmp = _tmp_path(path)
    try:
        tmp.write_text(text)
        os.replace(tmp, path)
    except OSError as e:
        tmp.unlink(missing_ok=True)
        raise StoreError(f"cannot write {path} ({reason(e, 120)}); free space on that disk or choose a writable --out") from None
