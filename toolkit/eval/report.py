"""The evaluation report: JSON (``schemas/eval-report.schema.json``) and a per-sample CSV."""

from __future__ import annotations

import csv
import datetime as _dt
import math
from pathlib import Path

from ..files import atomic_write_text, discard, dumps_json, temporary_name, writing
from ..version import TOOL_VERSION
from .evaluate import EvalConfig, RecordingResult, mean_std, pooled

REPORT_SCHEMA_VERSION = 1
HEADLINE = ("FDE", "minADE_1", "HitRate_1", "minADE_2", "HitRate_2", "minADE_3", "HitRate_3", "Hausdorff")
"""The paper's report keys, in table order (the _2/_3 keys exist only for multimodal predictors)."""


def _perturbation(results: list[RecordingResult], config: EvalConfig) -> list[dict]:
    out = []
    for level in config.levels_m:
        reps = pooled(results, level)
        if not reps:
            continue
        mean, std = mean_std(reps)
        out.append({"offset_m": float(level), "repeats": len(reps), "mean": mean, "std": std})
    return out


def build_report(
    model: str,
    data: str,
    results: list[RecordingResult],
    config: EvalConfig,
    model_run: dict | None = None,
    label: str | None = None,
) -> dict:
    """The report dict. ``metrics`` are at the unperturbed level (or the first level given).
    ``model_run``: for a trained model, its run folder, checkpoint, epoch, config and data hashes;
    ``label``: the name shown in tables and plots (default: ``model``)."""
    perturbation = _perturbation(results, config)
    base = next((p for p in perturbation if p["offset_m"] == 0.0), perturbation[0] if perturbation else None)
    recordings = []
    for r in results:
        levels = []
        for level, reps in r.by_level.items():
            mean, std = mean_std(reps)
            levels.append({"offset_m": float(level), "repeats": len(reps), "mean": mean, "std": std})
        recordings.append({"name": r.name, "samples": r.samples, "perturbation": levels})
    report = {
        "kind": "topotraj-eval-report",
        "schema_version": REPORT_SCHEMA_VERSION,
        "tool_version": TOOL_VERSION,
        "created": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        "model": model,
        "label": label or model,
        "data": data,
        "metric_variant": config.variant,
        "seed": config.seed,
        "perturb_mode": config.perturb_mode,
        "samples": sum(r.samples for r in results),
        "metrics": base["mean"] if base else {},
        "perturbation": perturbation,
        "recordings": recordings,
    }
    if model_run is not None:
        report["model_run"] = model_run
    return report


def build_comparison(reports: list[dict]) -> dict:
    """Several predictors' reports on the same data as one document (``eval-comparison`` schema)."""
    first = reports[0]
    return {
        "kind": "topotraj-eval-comparison",
        "schema_version": 1,
        "tool_version": TOOL_VERSION,
        "created": first["created"],
        "data": first["data"],
        "metric_variant": first["metric_variant"],
        "models": [r["label"] for r in reports],
        "reports": reports,
    }


def write_report(report: dict, path: Path | str) -> Path:
    """The report as strict JSON (a non-finite number would be ``null``, never a ``NaN`` token), written
    atomically; a full disk or read-only folder is one :class:`OutputError` and leaves nothing."""
    return atomic_write_text(path, dumps_json(report, indent=2) + "\n", "--report")


def _cell(v: object) -> object:
    """A CSV value: a number that is not finite (a metric a baseline cannot give) is an empty cell, CSV's
    missing value (as ``null`` is JSON's)."""
    return "" if isinstance(v, float) and not math.isfinite(v) else v


def write_rows_csv(results: list[RecordingResult], path: Path | str, models: list[str] | None = None) -> Path:
    """One line per sample, level and repeat, with every per-sample metric; with ``models`` (one name
    per result) a leading ``model`` column tells the predictors apart."""
    path = Path(path)
    if models is None:
        rows = [row for r in results for row in r.rows]
    else:
        rows = [{"model": m, **row} for m, r in zip(models, results) for row in r.rows]
    keys: list[str] = []
    for row in rows:
        keys.extend(k for k in row if k not in keys)
    tmp = temporary_name(path)
    try:
        with writing(path, "--report"):
            with open(tmp, "w", newline="") as f:
                w = csv.DictWriter(f, fieldnames=keys)
                w.writeheader()
                w.writerows({k: _cell(v) for k, v in row.items()} for row in rows)
            tmp.replace(path)
    except BaseException:
        discard(tmp)
        raise
    return path
