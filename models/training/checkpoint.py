"""The run folder and its checkpoints.

    RUN_DIR/config.toml           the resolved configuration
    RUN_DIR/run.json              tool version, command, stores + hashes, grid, label parameters, model, world size, device, seed
    RUN_DIR/log.csv               one row per epoch: losses, validation metrics, lr, samples/s, seconds
    RUN_DIR/checkpoints/last.pt   written atomically after every epoch (and on Ctrl-C)
    RUN_DIR/checkpoints/best.pt   the epoch with the lowest validation FDE (lowest training loss without --val)

A checkpoint is a dict with ``model`` (state_dict), ``optimizer``, ``scheduler``, ``epoch`` (epochs
completed), ``batches_done`` (within the next epoch, after an interruption), ``rng`` (torch CPU/CUDA
states), ``buffers`` (fitted anchors / trajectory set), ``config``, ``grid``, ``label_params``,
``model_name``, ``best_fde`` and ``format`` = "topotraj-checkpoint". Only tensors and plain Python
values, so it loads with ``torch.load(weights_only=True)``.
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path
from typing import Any

import torch

from topotraj.toolkit.errors import ConfigError, StoreError, reason
from topotraj.toolkit.grid import BevGrid
from topotraj.toolkit.shards.store import metadata_bytes

FORMAT = "topotraj-checkpoint"
FORMAT_VERSION = 1


def checkpoint_dir(run_dir: Path) -> Path:
    return Path(run_dir) / "checkpoints"


def store_identity(path: Path) -> dict[str, Any]:
    """A store's name, path and the SHA-256 of its metadata (sources, map, labels: what defines its content)."""
    return {"name": path.name, "path": str(path), "sha256": hashlib.sha256(metadata_bytes(path)).hexdigest()}


def save_checkpoint(state: dict[str, Any], path: Path) -> None:
    """Atomic: write beside the target, then rename (an interrupted save never leaves half a file)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    torch.save({"format": FORMAT, "format_version": FORMAT_VERSION, **state}, tmp)
    os.replace(tmp, path)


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


def load_checkpoint(path: Path, map_location: str | torch.device = "cpu") -> dict[str, Any]:
    """Read and check a checkpoint; a corrupt or foreign file is one clear error."""
    path = resolve_checkpoint(path)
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
    if state.get("format_version", 0) > FORMAT_VERSION:
        raise StoreError(
            f"{path} has checkpoint format {state['format_version']}, this topotraj reads ≤ {FORMAT_VERSION}; upgrade topotraj"
        )
    return state


def check_grid(checkpoint_grid: dict, data_grid: BevGrid, where: str) -> None:
    """Refuse data whose grid differs from the one a model was trained on, naming the numbers."""
    diff = [f"{k} {m:g} (model) vs {d:g} (data)" for k, m, d in data_grid.differences(checkpoint_grid)]
    if diff:
        raise ConfigError(f"{where}: the model was trained on another BEV grid: {', '.join(diff)}; ingest with the model's grid")


def write_json(path: Path, doc: dict) -> None:
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    tmp.write_text(json.dumps(doc, indent=2) + "\n")
    os.replace(tmp, path)
