"""``topotraj eval``: score a predictor on shard stores, with route perturbation."""

from __future__ import annotations

from pathlib import Path
from typing import List, Optional

import typer
from rich.table import Table

from topotraj.models.nonlearned import NONLEARNED, predict
from topotraj.toolkit.eval.evaluate import EvalBatch, EvalConfig, Predictor, evaluate_store, find_eval_stores
from topotraj.toolkit.eval.report import HEADLINE, build_report, write_report, write_rows_csv

from ._common import console, fail, user_errors
from .progress import make_progress


def _floats(text: str, flag: str) -> tuple[float, ...]:
    try:
        vals = tuple(float(v) for v in text.split(",") if v.strip())
    except ValueError:
        fail(f"{flag} takes comma-separated metres like 0,1,2,3 (got {text!r})")
    if not vals or any(v < 0 for v in vals):
        fail(f"{flag} needs one or more non-negative offsets in metres (got {text!r})")
    return vals


def _table(title: str, levels: list[dict]) -> Table:
    keys = [k for k in HEADLINE if levels and k in levels[0]["mean"]]
    t = Table(title=title)
    t.add_column("route offset (m)")
    for k in keys:
        t.add_column(k, justify="right")
    for lv in levels:
        cells = []
        for k in keys:
            m, s = lv["mean"][k], lv["std"].get(k, 0.0)
            cells.append(f"{m:.3f}" if lv["repeats"] == 1 else f"{m:.3f} ± {s:.3f}")
        t.add_row(f"±{lv['offset_m']:g}" + (f" ×{lv['repeats']}" if lv["repeats"] > 1 else ""), *cells)
    return t


@user_errors
def eval_command(
    model: str = typer.Option(..., "--model", help=f"Predictor: {' | '.join(NONLEARNED)}, or a run folder / checkpoint of topotraj train."),
    data: Path = typer.Option(..., "--data", help="A store or the output folder of topotraj ingest."),
    split: Optional[List[str]] = typer.Option(None, "--split", help="Only these recordings (store names); repeatable or comma-separated."),
    perturb: str = typer.Option("0", "--perturb", help="Route offsets in metres, comma-separated; each draws a lateral shift uniform in ±offset per sample."),
    repeats: int = typer.Option(3, "--repeats", help="Repeats (seeds) of each non-zero offset; mean ± std is reported."),
    metric: str = typer.Option("paper", "--metric", help="Aligned-distance variant: paper (bit-for-bit the reference) | aligned (corrected)."),
    perturb_mode: str = typer.Option("lateral", "--perturb-mode", help="lateral: along ego x (reference) | perpendicular: along the route's normal."),
    seed: int = typer.Option(0, "--seed", help="Seed of the route perturbation."),
    report: Optional[Path] = typer.Option(None, "--report", help="Write the JSON report here (and a per-sample CSV beside it)."),
    device: str = typer.Option("cpu", "--device", help="For trained models: cpu | cuda."),
    batch_size: int = typer.Option(64, "--batch-size", help="For trained models: samples per inference batch."),
) -> None:
    """Evaluate a predictor on labelled stores and print a table per recording and overall."""
    learned = model not in NONLEARNED
    if learned and not Path(model).exists():
        fail(f"--model {model!r} is neither a predictor ({', '.join(NONLEARNED)}) nor an existing run folder or checkpoint")
    if metric not in ("paper", "aligned"):
        fail(f"--metric must be paper or aligned (got {metric!r})")
    if perturb_mode not in ("lateral", "perpendicular"):
        fail(f"--perturb-mode must be lateral or perpendicular (got {perturb_mode!r})")
    if repeats < 1:
        fail(f"--repeats must be at least 1 (got {repeats})")
    names = [n for s in split or [] for n in s.split(",") if n]
    config = EvalConfig(levels_m=_floats(perturb, "--perturb"), repeats=repeats, variant=metric, seed=seed, perturb_mode=perturb_mode)  # type: ignore[arg-type]
    stores = find_eval_stores(data, names or None)

    predictor: Predictor
    model_run = None
    label = model
    if learned:
        predictor, model_run = _learned(Path(model), device, batch_size)
        label = f"{model_run['model']} ({model})"
    else:
        def predictor(b: EvalBatch):
            return predict(model, b.past, b.route_past, b.route)

    results = []
    with make_progress() as bars:
        task = bars.add_task(f"eval {label}", total=len(stores))
        for store in stores:
            results.append(evaluate_store(store, predictor, config))
            bars.advance(task)
    rep = build_report(model_run["model"] if model_run else model, str(data), results, config, model_run)
    model = label
    for rec in rep["recordings"]:
        console.print(_table(f"{rec['name']} — {rec['samples']} samples, {model}, metric {metric}", rec["perturbation"]))
    if len(results) > 1:
        console.print(_table(f"overall — {rep['samples']} samples, {model}, metric {metric}", rep["perturbation"]))
    if report:
        write_report(rep, report)
        csv_path = write_rows_csv(results, report.with_suffix(".csv"))
        console.print(f"report: {report}  per-sample: {csv_path}")


def _learned(path: Path, device: str, batch_size: int) -> tuple[Predictor, dict]:
    """A trained model as a predictor, and what the report says about it."""
    import hashlib
    import json

    from topotraj.models.predictor import LearnedPredictor, load_model
    from topotraj.toolkit.files import sha256_file

    loaded = load_model(path, device)
    run_dir = loaded.checkpoint.parent.parent
    run_json = run_dir / "run.json"
    meta = json.loads(run_json.read_text()) if run_json.exists() else {}
    config = loaded.cfg.to_dict()
    info = {
        "run_dir": str(run_dir), "checkpoint": str(loaded.checkpoint), "checkpoint_sha256": sha256_file(loaded.checkpoint),
        "epoch": loaded.epoch, "model": loaded.name, "profile": loaded.cfg.profile, "config": config,
        "config_sha256": hashlib.sha256(json.dumps(config, sort_keys=True).encode()).hexdigest(),
        "train_stores": meta.get("stores", []), "device": device,
    }
    return LearnedPredictor.from_loaded(loaded, device, batch_size), info
