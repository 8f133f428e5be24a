"""The models shipped inside the package: ``--model pretrained:NAME`` (torch-free, so the CLI checks the name at start).

Each lives in ``models/pretrained/NAME/``: ``model.pt`` (a weights-only topotraj checkpoint: weights, buffers,
config, grid and label parameters, with its checksums, as ``checkpoint.export_weights`` writes it), the run's
``run.json`` and ``config.toml``, and ``MODEL_CARD.md`` (data, epochs, metrics, limits). ``load_model`` reads the
checkpoint like any other, checksums included. docs/using-a-model.md says how each was trained.
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path

from topotraj.toolkit.errors import StoreError

PREFIX = "pretrained:"
CHECKPOINT = "model.pt"


def pretrained_root() -> Path:
    return Path(str(resources.files("topotraj.models").joinpath("pretrained")))


def pretrained_names() -> list[str]:
    """The names ``pretrained:NAME`` accepts (folders that hold a checkpoint)."""
    root = pretrained_root()
    return sorted(p.name for p in root.iterdir() if (p / CHECKPOINT).is_file()) if root.is_dir() else []


def is_pretrained(spec: str) -> bool:
    return str(spec).startswith(PREFIX)


def pretrained_checkpoint(spec: str) -> Path:
    """``pretrained:NAME`` → the shipped checkpoint file; an unknown name is one line listing the shipped ones."""
    name = str(spec)[len(PREFIX) :]
    path = pretrained_root() / name / CHECKPOINT
    if not name or "/" in name or not path.is_file():
        names = ", ".join(PREFIX + n for n in pretrained_names()) or "none"
        raise StoreError(f"--model {spec!r}: no such shipped model; this topotraj ships {names}")
    return path
