"""How much a model leans on the route where the road turns: FDE per route offset, straight vs turning samples.

    .venv/bin/python bench/route_reliance.py --csv report.csv --data STORE_OR_FOLDER [--turn-m 4]

Reads the per-sample CSV of a ``topotraj eval --perturb 0,5,10,20 --report report.json`` run (or any eval CSV:
at offset 0 alone it compares models at the turns) and the stores it evaluated; a sample "turns" when its ground
truth ends more than ``--turn-m`` metres to the side (|x| of the last future point, ego frame). Prints, per
predictor and offset, the mean FDE of straight and of turning samples and their counts. A model that reads the road
from the LiDAR keeps its FDE on straight samples as the route moves away; on turning samples the route is what says
which way, so there the FDE shows how much the model follows it.
"""

from __future__ import annotations

import argparse
import csv
from collections import defaultdict
from pathlib import Path

import numpy as np

from topotraj.toolkit.shards.store import ShardStore, find_stores


def turning(data: Path, turn_m: float) -> dict[tuple[str, int], bool]:
    """(recording, sample) → True where the ground truth ends more than ``turn_m`` to the side."""
    out = {}
    for path in find_stores(data):
        store = ShardStore(path)
        future = store.read("future")  # (N, F, 2) ego metres; NaN pads short rows
        last = np.array([row[~np.isnan(row[:, 0])][-1] for row in future])
        for i, x in enumerate(last[:, 0]):
            out[(store.name, i)] = bool(abs(x) > turn_m)
    return out


def predictor(name: str) -> str:
    """A CSV ``model`` cell as a row name: a baseline's name, a trained model's run name ("topotraj (cnn,
    last.pt)" → "cnn"; the older form "mtp (runs/cnn/checkpoints/last.pt)" → "cnn"), so two runs of one
    architecture stay apart."""
    if " (" not in name or not name.endswith(")"):
        return name
    inner = name[name.index(" (") + 2 : -1]
    if ", " in inner:  # eval's label: "ARCH (RUN NAME, CHECKPOINT FILE)"
        return inner.split(", ")[0]
    checkpoint = Path(inner)
    return checkpoint.parent.parent.name if checkpoint.parent.name == "checkpoints" else name.split(" (")[0]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--csv", required=True, type=Path, help="per-sample CSV of topotraj eval --report")
    ap.add_argument("--data", required=True, type=Path, help="the stores that eval read")
    ap.add_argument("--turn-m", type=float, default=4.0)
    args = ap.parse_args()
    turns = turning(args.data, args.turn_m)
    fde: dict[tuple[str, float, bool], list[float]] = defaultdict(list)
    for row in csv.DictReader(args.csv.open()):
        turn = turns[(row["recording"], int(row["sample"]))]
        fde[(predictor(row["model"]), float(row["offset_m"]), turn)].append(float(row["FDE"]))
    n_turn = sum(turns.values())
    print(f"{args.csv}: {len(turns)} samples, {n_turn} turning (|x_end| > {args.turn_m:g} m)")
    print("| predictor | route offset ± (m) | FDE straight | FDE turning |")
    print("|---|---:|---:|---:|")
    for model, offset in sorted({(m, o) for m, o, _ in fde}, key=lambda k: (k[0], k[1])):
        s, t = fde[(model, offset, False)], fde[(model, offset, True)]
        print(
            f"| {model} | {offset:g} | {np.mean(s):.2f} | {np.mean(t):.2f} |"
            if t
            else f"| {model} | {offset:g} | {np.mean(s):.2f} | — |"
        )


if __name__ == "__main__":
    main()
