"""The paper's tables from topotraj eval reports: writes the tables block of docs/results.md.

    .venv/bin/python bench/results.py --out reproduce [--doc docs/results.md]

Reads what bench/reproduce.sh leaves in ``--out``: ``eval/kitti-{08,09,10}-{paper,aligned}.json`` (one
comparison report per test sequence and metric variant, route offset 0), ``eval/kitti-{08,09,10}-offsets.json``
(the full model at route offsets 0-3 m), ``eval/rural-{paper,aligned}.json`` when the rural
benchmark ran, and ``runs/<model>/{run.json,log.csv}`` and ``rural/runs/<model>/…`` (epochs and training
time). Replaces everything between ``<!-- tables:begin -->`` and ``<!-- tables:end -->`` in ``--doc``; the prose
around it is kept. A model without a report yet gets a row saying so, never a number, unless ``--doc`` already has
numbers for that row: a run folder holds what one machine trained, and rows made from another folder (an earlier
session, another machine) are kept as they are and listed on stdout, not erased (``--fresh`` erases them).
"""

from __future__ import annotations

import argparse
import csv
import json
import re
from pathlib import Path
from typing import Any, Iterator

SEQUENCES = ("08", "09", "10")
TABLE_A = ("const-vel", "route", "cnn", "covernet", "mtp", "multipath", "topotraj")
TABLE_C = ("heatmap-only", "topotraj-t0", "topotraj-t1", "topotraj-t2", "topotraj-t3", "topotraj")
NAMES = {
    "const-vel": "constant velocity & yaw",
    "route": "route (follow the map)",
    "cnn": "plain CNN regressor (MTP, 1 mode)",
    "covernet": "CoverNet",
    "mtp": "MTP",
    "multipath": "MultiPath",
    "topotraj": "full model",
    "heatmap-only": "heatmap-only",
    "topotraj-t0": "T0 (no road seg., no pos. enc.)",
    "topotraj-t1": "T1 (no road seg.)",
    "topotraj-t2": "T2 (no pos. enc.)",
    "topotraj-t3": "T3 (no decoder)",
}
# The published numbers SPEC.md gives (sections 5 and 8): (FDE, minADE_1, HitRate_1).
PAPER_FULL = {"08": (0.81, 0.39, 0.87), "09": (0.71, 0.29, 0.92), "10": (0.61, 0.25, 0.97), "rural": (1.19, 0.69, 0.85)}
PAPER_OFFSETS_K10 = {0: (0.61, 0.25, 0.97), 1: (0.62, 0.27, 0.95), 2: (0.77, 0.34, 0.92), 3: (1.05, 0.45, 0.85)}
PAPER_ABLATION_K10_FDE = {
    "heatmap-only": 1.63,
    "topotraj-t0": 0.79,
    "topotraj-t1": 0.72,
    "topotraj-t2": 0.66,
    "topotraj-t3": 0.61,
    "topotraj": 0.61,
}
BEGIN, END = "<!-- tables:begin -->", "<!-- tables:end -->"
MISSING = "| no report yet |"
NO_SAMPLES = "(— samples"  # a caption without a report


def missing(line: str) -> bool:
    """A row or caption the reports had nothing for."""
    return MISSING in line or NO_SAMPLES in line


def load_reports(path: Path) -> dict[str, dict[str, Any]]:
    """Row name → its eval report, from a comparison report (or a single report) at ``path``; {} if absent.
    A trained model's row is its run folder's name (``runs/cnn`` is an ``mtp`` with one mode), a baseline's its name."""
    if not path.is_file():
        return {}
    doc = json.loads(path.read_text())
    reports = doc["reports"] if doc.get("kind") == "topotraj-eval-comparison" else [doc]
    return {Path(r["model_run"]["run_dir"]).name if r.get("model_run") else r["model"]: r for r in reports}


def at_offset(report: dict[str, Any], offset: float) -> tuple[dict[str, float], dict[str, float]] | None:
    """(mean, std) of every metric at route offset ``offset``, or None when the report has no such level."""
    for level in report.get("perturbation", []):
        if abs(level["offset_m"] - offset) < 1e-9:
            return level["mean"], level["std"]
    return None


def fmt(x: float | None, digits: int = 2) -> str:
    return "—" if x is None else f"{x:.{digits}f}"


def training(run: Path, report: dict[str, Any] | None = None) -> str:
    """'E/T epochs, H h' of the checkpoint a report evaluated (training time from the run's log.csv up to that
    epoch); without a report, how far the run is."""
    log = run / "log.csv"
    rows = list(csv.DictReader(log.open())) if log.is_file() else []
    if not rows:
        return "not trained yet"
    cfg = json.loads((run / "run.json").read_text()).get("config", {}) if (run / "run.json").is_file() else {}
    total = cfg.get("train", {}).get("epochs", "?")
    epoch = int((report or {}).get("model_run", {}).get("epoch") or rows[-1]["epoch"])
    hours = sum(float(r["seconds"]) for r in rows if int(r["epoch"]) <= epoch) / 3600
    return f"{epoch}/{total} epochs, {hours:.1f} h" + ("" if report else " (training; no report yet)")


def model_rows(
    lines: list[str], reports: dict[str, dict[str, Any]], runs: Path, columns: int
) -> Iterator[tuple[str, str, dict[str, float]]]:
    """(model, training cell, mean metrics at route offset 0) of each Table A model with a report; for the others
    a row with its name, ``MISSING`` across the ``columns`` metric columns and its training goes into ``lines``."""
    for model in TABLE_A:
        trained = "—" if model in ("const-vel", "route") else training(runs / model, reports.get(model))
        level = at_offset(reports[model], 0.0) if model in reports else None
        if level is None:
            lines.append(f"| {NAMES[model]} {MISSING}" + " |" * (columns - 1) + f" {trained} |")
        else:
            yield model, trained, level[0]


def table_a(reports: dict[str, dict[str, dict[str, Any]]], runs: Path, variant: str) -> list[str]:
    lines = []
    for seq in SEQUENCES:
        rep = reports.get(f"kitti-{seq}-{variant}", {})
        n = next(iter(rep.values()))["samples"] if rep else None
        lines += [
            f"**KITTI-{seq}** ({n if n else '—'} samples, metric `{variant}`, route offset 0)",
            "",
            "| model | FDE | minADE₁ | minADE₂ | minADE₃ | HitRate₁ | HitRate₂ | HitRate₃ | training |",
            "|---|---:|---:|---:|---:|---:|---:|---:|---|",
        ]
        for model, trained, m in model_rows(lines, rep, runs, 7):
            cells = [fmt(m.get("FDE"))] + [fmt(m.get(f"minADE_{k}")) for k in (1, 2, 3)]
            cells += [fmt(m.get(f"HitRate_{k}")) for k in (1, 2, 3)]
            lines.append(f"| {NAMES[model]} | " + " | ".join(cells) + f" | {trained} |")
        if variant == "paper":
            f, a, h = PAPER_FULL[seq]
            lines.append(f"| *paper: full model* | *{f:.2f}* | *{a:.2f}* | | | *{h:.2f}* | | | *120 epochs, 4 GPUs* |")
        lines.append("")
    return lines


def table_b(reports: dict[str, dict[str, dict[str, Any]]]) -> list[str]:
    lines = []
    for seq in SEQUENCES:
        rep = reports.get(f"kitti-{seq}-offsets", {}).get("topotraj")
        lines += [
            f"**KITTI-{seq}**, full model, metric `paper`, 3 repeats per non-zero offset (mean ± std)",
            "",
            "| route offset (m) | FDE | minADE₁ | HitRate₁ |"
            + (" paper FDE | paper minADE₁ | paper HitRate₁ |" if seq == "10" else ""),
            "|---:|---:|---:|---:|" + ("---:|---:|---:|" if seq == "10" else ""),
        ]
        for off in (0, 1, 2, 3):
            level = at_offset(rep, off) if rep else None
            if level is None:
                cells = ["no report yet", "", ""]
            else:
                mean, std = level
                cells = [f"{fmt(mean[k])} ± {fmt(std[k])}" for k in ("FDE", "minADE_1", "HitRate_1")]
            paper = " | ".join(f"{x:.2f}" for x in PAPER_OFFSETS_K10[off]) + " |" if seq == "10" else ""
            lines.append(f"| {off} | " + " | ".join(cells) + " |" + (f" {paper}" if paper else ""))
        lines.append("")
    return lines


def table_c(reports: dict[str, dict[str, dict[str, Any]]], runs: Path) -> list[str]:
    rep = reports.get("kitti-10-paper", {})
    lines = [
        "KITTI-10, metric `paper`, route offset 0",
        "",
        "| model | FDE | minADE₁ | HitRate₁ | paper FDE | training |",
        "|---|---:|---:|---:|---:|---|",
    ]
    for model in TABLE_C:
        level = at_offset(rep[model], 0.0) if model in rep else None
        cells = ["no report yet", "", ""] if level is None else [fmt(level[0][k]) for k in ("FDE", "minADE_1", "HitRate_1")]
        lines.append(
            f"| {NAMES[model]} | "
            + " | ".join(cells)
            + f" | {PAPER_ABLATION_K10_FDE[model]:.2f} | {training(runs / model, rep.get(model))} |"
        )
    return lines + [""]


def table_pointwise(reports: dict[str, dict[str, dict[str, Any]]]) -> list[str]:
    lines = [
        "Pointwise (no alignment), route offset 0; miss = end point (or any point) > 2 m from the ground truth",
        "",
        "| sequence | model | minADE₁ | minFDE₁ | miss rate (end) | miss rate (max) | Hausdorff |",
        "|---|---|---:|---:|---:|---:|---:|",
    ]
    for seq in SEQUENCES:
        rep = reports.get(f"kitti-{seq}-paper", {})
        for model in TABLE_A:
            level = at_offset(rep[model], 0.0) if model in rep else None
            if level is None:
                lines.append(f"| KITTI-{seq} | {NAMES[model]} {MISSING} | | | |")
                continue
            m = level[0]
            keys = ("minADE_pointwise_1", "minFDE_pointwise_1", "MissRate_endpoint_1", "MissRate_max_1", "Hausdorff")
            lines.append(f"| KITTI-{seq} | {NAMES[model]} | " + " | ".join(fmt(m.get(k)) for k in keys) + " |")
    return lines + [""]


def table_rural(reports: dict[str, dict[str, dict[str, Any]]], runs: Path) -> list[str]:
    """The rural benchmark: every model of Table A, its numbers under both metric variants, and its training."""
    paper, aligned = reports.get("rural-paper", {}), reports.get("rural-aligned", {})
    n = next(iter(paper.values()))["samples"] if paper else None
    lines = [
        f"Synthetic rural test region ({n if n else '—'} samples), route offset 0; `aligned` in brackets where it differs",
        "",
        "| model | FDE | minADE₁ | minADE₃ | HitRate₁ | HitRate₃ | training |",
        "|---|---:|---:|---:|---:|---:|---|",
    ]
    for model, trained, m in model_rows(lines, paper, runs, 5):
        other = at_offset(aligned[model], 0.0) if model in aligned else None
        cells = []
        for key in ("FDE", "minADE_1", "minADE_3", "HitRate_1", "HitRate_3"):
            ours, alt = fmt(m.get(key)), fmt(other[0].get(key)) if other else "—"
            cells.append(ours if alt in (ours, "—") else f"{ours} ({alt})")
        lines.append(f"| {NAMES[model]} | " + " | ".join(cells) + f" | {trained} |")
    f, a, h = PAPER_FULL["rural"]
    return lines + [
        f"| *paper: full model (their rural set)* | *{f:.2f}* | *{a:.2f}* | | *{h:.2f}* | | *120 epochs, 4 GPUs* |",
        "",
    ]


def row_keys(block: str) -> list[tuple[str, ...] | None]:
    """Where each line of a tables block stands, None for a line that is not a table row or caption: (section
    heading, the caption's first word, and for a row its first cell, and its second where the first names a
    sequence)."""
    keys: list[tuple[str, ...] | None] = []
    heading = caption = ""
    for line in block.splitlines():
        key = None
        if line.startswith("#"):
            heading, caption = line, ""
        elif line.startswith("| "):  # a header row gets a key too; no row is named like a header
            cells = [c.strip() for c in line.strip("|").split("|")]
            key = (heading, caption, *cells[: 2 if cells[0].startswith("KITTI-") else 1])
        elif line and not line.startswith(("|", "<!--")):
            caption = line.split()[0]
            key = (heading, caption)
        keys.append(key)
    return keys


def keep_rows(block: str, previous: str) -> tuple[str, list[str]]:
    """``block`` with each row that has no report taken from ``previous`` where that has numbers for it; the
    pointwise rows still without numbers are left out. Returns the block and where each kept row stands."""
    old = {key: line for key, line in zip(row_keys(previous), previous.splitlines()) if key and not missing(line)}
    lines, kept = [], []
    for key, line in zip(row_keys(block), block.splitlines()):
        if key and missing(line) and key in old:
            line = old[key]
            if len(key) > 2:
                kept.append(" · ".join(part.strip("#* ") for part in key if part))
        if not (MISSING in line and line.startswith("| KITTI-")):
            lines.append(line)
    return "\n".join(lines), kept


def tables(out: Path) -> str:
    ev, runs = out / "eval", out / "runs"
    names = [f"kitti-{s}-{v}" for s in SEQUENCES for v in ("paper", "aligned", "offsets")] + ["rural-paper", "rural-aligned"]
    reports = {n: load_reports(ev / f"{n}.json") for n in names}
    lines = [BEGIN, "", "### Table A — every model per test sequence (paper Table 3)", ""]
    lines += table_a(reports, runs, "paper")
    lines += ["#### The same with the corrected `aligned` metric", ""] + table_a(reports, runs, "aligned")
    lines += ["### Table B — route perturbation (paper Table 2)", ""] + table_b(reports)
    lines += ["### Table C — ablations (paper Table 1)", ""] + table_c(reports, runs)
    lines += ["### Pointwise metrics, for readers of other benchmarks", ""] + table_pointwise(reports)
    lines += ["### Rural", ""] + table_rural(reports, out / "rural" / "runs")
    return "\n".join(lines + [END])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("reproduce"), help="the OUT folder of bench/reproduce.sh")
    ap.add_argument("--doc", type=Path, default=Path("docs/results.md"))
    ap.add_argument("--fresh", action="store_true", help="rows without a report in --out say so, numbers or not")
    args = ap.parse_args()
    block = tables(args.out)
    doc = args.doc.read_text() if args.doc.is_file() else f"# Results\n\n{BEGIN}\n{END}\n"
    if BEGIN not in doc:
        doc += f"\n{BEGIN}\n{END}\n"
    previous = doc[doc.index(BEGIN) : doc.index(END)] if END in doc else ""
    block, kept = keep_rows(block, "" if args.fresh else previous)
    for row in kept:
        print(f"kept from {args.doc} (no report in {args.out}): {row}")
    doc = re.sub(re.escape(BEGIN) + ".*?" + re.escape(END), lambda _: block, doc, flags=re.S)
    args.doc.write_text(doc)
    print(f"{args.doc}: tables from {args.out}/eval")


if __name__ == "__main__":
    main()
