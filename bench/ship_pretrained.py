"""Put a finished training run into the package as a shipped model (``--model pretrained:NAME``).

    .venv/bin/python bench/ship_pretrained.py RUN NAME        # e.g. runs/kitti-sim-lite kitti-sim-lite

Writes ``models/pretrained/NAME/``: ``model.pt`` (a weights-only checkpoint of RUN's ``checkpoints/last.pt``:
nothing is selected on test data), and the run's ``run.json`` and ``config.toml``. The model card
(``MODEL_CARD.md``) and ``card.json`` (the numbers the test checks) are written by hand from ``topotraj eval``
(docs/using-a-model.md, "The shipped model"). Prints the checkpoint's size and SHA-256.
"""

import shutil
import sys
from pathlib import Path

from topotraj.models.shipped import CHECKPOINT, pretrained_root
from topotraj.models.training.checkpoint import export_weights
from topotraj.toolkit.files import sha256_file


def main(run: Path, name: str) -> None:
    dest = pretrained_root() / name
    dest.mkdir(parents=True, exist_ok=True)
    path = export_weights(run / "checkpoints" / "last.pt", dest / CHECKPOINT)
    for f in ("run.json", "config.toml"):
        shutil.copyfile(run / f, dest / f)
    print(f"{path}: {path.stat().st_size / 1e6:.2f} MB, sha256 {sha256_file(path)}")


if __name__ == "__main__":
    main(Path(sys.argv[1]), sys.argv[2])
