"""Table D of docs/results.md from what bench/table_d.sh wrote: the eval reports, the straight | turning split,
the runs' log.csv. Prints Markdown; nothing is filled in that no report holds (a missing value is "—").

    .venv/bin/python bench/table_d.py --out reproduce      # reads OUT/eval-d/, OUT/runs-d/
    .venv/bin/python bench/table_d.py --out reproduce --eval eval-d1 --runs runs-d-snap
"""

from __future__ import annotations

import argparse
import csv
import json
import re
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from route_reliance import predictor  # noqa: E402  # one rule for naming a run in both tables

SEQS = ("08", "09", "10")


def reports(eval_dir: Path) -> dict[str, dict[str, dict]]:
    """seq → row name → that report's metrics at route offset 0."""
    out: dict[str, dict[str, dict]] = {}
    for seq in SEQS:
        path = eval_dir / f"kitti-{seq}-paper.json"
        if path.exists():
            doc = json.loads(path.read_text())
            out[seq] = {predictor(r["label"]): r["metrics"] for r in doc["reports"]}
    return out


def turns(eval_dir: Path) -> dict[str, dict[str, tuple[str, str]]]:
    """seq → row name → (FDE straight, FDE turning) from bench/route_reliance.py's table; and the counts."""
    out: dict[str, dict[str, tuple[str, str]]] = {}
    for seq in SEQS:
        path = eval_dir / f"turns-{seq}.md"
        if not path.exists():
            continue
        rows = {}
        for line in path.read_text().splitlines():
            cells = [c.strip() for c in line.strip("|").split("|")]
            if len(cells) == 4 and cells[1] == "0":
                rows[cells[0]] = (cells[2], cells[3])
        m = re.search(r"(\d+) samples, (\d+) turning", path.read_text())
        if m:
            rows["__counts__"] = (str(int(m[1]) - int(m[2])), m[2])
        out[seq] = rows
    return out


def training(run: Path) -> str:
    """ "E/E epochs, H h" from log.csv (the seconds column summed: training epochs only, no evaluation)."""
    log = run / "log.csv"
    if not log.exists():
        return "—"
    rows = list(csv.DictReader(log.open()))
    cfg = (run / "config.toml").read_text()
    m = re.search(r"^epochs = (\d+)", cfg, re.M)
    total = m[1] if m else "?"
    return f"{len(rows)}/{total} epochs, {sum(float(r['seconds']) for r in rows) / 3600:.2f} h"


def fmt(metrics: dict | None, key: str) -> str:
    return f"{metrics[key]:.3f}" if metrics and key in metrics else "—"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--eval", default="eval-d", help="folder of the reports under --out (table_d.sh's EVAL)")
    ap.add_argument("--runs", default="runs-d", help="folder of the run folders under --out (table_d.sh's RUNS)")
    args = ap.parse_args()
    ev, runs = args.out / args.eval, args.out / args.runs
    rep, split = reports(ev), turns(ev)
    names = sorted({n for seq in rep.values() for n in seq}, key=lambda n: (n in ("const-vel", "route"), n))
    keys = [("FDE", "FDE (top mode)"), ("minADE_1", "minADE₁"), ("HitRate_1", "HitRate₁"), ("minADE_5", "minADE₅")]
    print("| model | training | " + " | ".join(f"{label} 08 / 09 / 10" for _, label in keys) + " |")
    print("|---|---|" + "---|" * len(keys))
    for n in names:
        train = training(runs / n) if (runs / n).exists() else "(no training)"
        cells = [" / ".join(fmt(rep.get(s, {}).get(n), k) for s in SEQS) for k, _ in keys]
        print(f"| {n} | {train} | " + " | ".join(cells) + " |")
    bar = " \\| "
    counts = " | ".join(
        f"KITTI-{s} ({bar.join(split[s]['__counts__'])})" if "__counts__" in split.get(s, {}) else f"KITTI-{s}" for s in SEQS
    )
    print("\nFDE straight | turning (ground truth ending > 4 m to the side; bench/route_reliance.py):\n")
    print(f"| model | {counts} |")
    print("|---|" + "---|" * len(SEQS))
    for n in names:
        print(f"| {n} | " + " | ".join(bar.join(split.get(s, {}).get(n, ("—", "—"))) for s in SEQS) + " |")


if __name__ == "__main__":
    main()
