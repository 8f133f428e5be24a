"""``topotraj eval``: score predictors on shard stores, with route perturbation, side by side."""

from __future__ import annotations

import math
from pathlib import Path
from typing import TYPE_CHECKING, List, Optional, cast

import typer
from rich.table import Table

from topotraj.models.zoo.registry import NONLEARNED, check_predictor

from ._common import IMAGE_CHOICES, console, fail, user_errors
from .progress import make_progress
from .storage import (
    cache_dir_flag,
    cache_size_flag,
    engine_flag,
    location,
    ray_address_flag,
    storage_option_flag,
    workers_flag,
)

if TYPE_CHECKING:  # torch, zarr, matplotlib are imported by the command, not by every topotraj start
    from topotraj.models.predictor import NamedPredictor
    from topotraj.toolkit.engine import Engine
    from topotraj.toolkit.eval.evaluate import EvalConfig, RecordingResult
    from topotraj.toolkit.shards.store import ShardStore

    from .fleet import PredictorSpec, StoreFailure

SELECTIONS = ("worst", "best", "random")
"""toolkit.eval.pictures.SELECTIONS, written out so the help and the refusal need not import it (tests/test_cli_startup.py
checks that the two agree)."""


MAX_OFFSET_M = 50.0
"""Largest route offset accepted: the BEV spans ±32 m sideways, so a larger shift puts the route off the grid."""
MAX_REPEATS = 100


def floats(text: str, flag: str) -> tuple[float, ...]:
    """Comma-separated route offsets in metres, e.g. ``0,1,2,3``: finite, 0 to :data:`MAX_OFFSET_M`."""
    try:
        vals = tuple(float(v) for v in text.split(",") if v.strip())
    except ValueError:
        fail(f"{flag} takes comma-separated metres like 0,1,2,3 (got {text!r})")
    if not vals or not all(math.isfinite(v) and 0 <= v <= MAX_OFFSET_M for v in vals):
        fail(f"{flag} needs one or more offsets between 0 and {MAX_OFFSET_M:g} m (got {text!r})")
    return vals


def level_table(title: str, levels: list[dict]) -> Table:
    """One predictor: a row per route offset, a column per headline metric (mean ± std over repeats)."""
    from topotraj.toolkit.eval.report import HEADLINE

    keys = [k for k in HEADLINE if levels and k in levels[0]["mean"]]
    t = Table(title=title)
    t.add_column("route offset (m)")
    for k in keys:
        t.add_column(k, justify="right")
    for lv in levels:
        t.add_row(_level_name(lv), *(_cell(lv, k) for k in keys))
    return t


def comparison_table(title: str, reports: list[dict]) -> Table:
    """Several predictors: a row per (offset, predictor), the best FDE / minADE₁ / HitRate₁ in bold."""
    from topotraj.toolkit.eval.report import HEADLINE

    keys = [k for k in HEADLINE if any(k in r["metrics"] for r in reports)]
    t = Table(title=title)
    t.add_column("route offset (m)")
    t.add_column("predictor")
    for k in keys:
        t.add_column(k, justify="right")
    offsets = [lv["offset_m"] for lv in reports[0]["perturbation"]]
    for off in offsets:
        rows = [(r["label"], next(lv for lv in r["perturbation"] if lv["offset_m"] == off)) for r in reports]
        best = {
            k: (max if k.startswith("HitRate") else min)(lv["mean"].get(k, float("nan")) for _, lv in rows if k in lv["mean"])
            for k in keys
        }
        for label, lv in rows:
            cells = [
                ("[bold]" if lv["mean"].get(k) == best[k] and len(rows) > 1 else "") + _cell(lv, k) if k in lv["mean"] else ""
                for k in keys
            ]
            t.add_row(_level_name(lv), label, *cells)
    return t


def _level_name(lv: dict) -> str:
    return f"±{lv['offset_m']:g}" + (f" ×{lv['repeats']}" if lv["repeats"] > 1 else "")


def _cell(lv: dict, key: str) -> str:
    m, s = lv["mean"][key], lv["std"].get(key, 0.0)
    return f"{m:.3f}" if lv["repeats"] == 1 else f"{m:.3f} ± {s:.3f}"


@user_errors
def eval_command(
    model: List[str] = typer.Option(
        ...,
        "--model",
        help=f"Predictor: {' | '.join(NONLEARNED)}, a run folder / checkpoint of topotraj train, or pretrained:NAME (shipped). Repeat to compare several.",
    ),
    data_text: str = typer.Option(
        ..., "--data", help="A store or the output folder of topotraj ingest (also s3://bucket/prefix)."
    ),
    split: Optional[List[str]] = typer.Option(
        None, "--split", help="Only these recordings (store names); repeatable or comma-separated."
    ),
    perturb: str = typer.Option(
        "0",
        "--perturb",
        help="Route offsets in metres, comma-separated; each draws a lateral shift uniform in ±offset per sample.",
    ),
    repeats: int = typer.Option(3, "--repeats", help="Repeats (seeds) of each non-zero offset; mean ± std is reported."),
    metric: str = typer.Option(
        "paper", "--metric", help="Aligned-distance variant: paper (bit-for-bit the reference) | aligned (corrected)."
    ),
    perturb_mode: str = typer.Option(
        "lateral", "--perturb-mode", help="lateral: along ego x (reference) | perpendicular: along the route's normal."
    ),
    seed: int = typer.Option(
        0, "--seed", help="Seed of the route perturbation, of --select random and of a generative model's sampling."
    ),
    report: Optional[Path] = typer.Option(
        None,
        "--report",
        help="Write the JSON report here, a per-sample CSV beside it, and the offset plot (PNG) when there is more than one offset.",
    ),
    pictures: Optional[Path] = typer.Option(
        None,
        "--pictures",
        help="Write a picture per chosen sample into this folder (BEV, route, ground truth, every predictor's modes).",
    ),
    samples: int = typer.Option(12, "--samples", help="With --pictures: how many samples."),
    select: str = typer.Option(
        "worst", "--select", help=f"With --pictures: {' | '.join(SELECTIONS)} by the first --model's FDE."
    ),
    export_mcap: Optional[Path] = typer.Option(
        None,
        "--export-mcap",
        help="Write the predictions at the first offset as an MCAP for Foxglove (one file per recording when there are several).",
    ),
    with_lidar: bool = typer.Option(
        False,
        "--with-lidar",
        help="With --export-mcap: add each keyframe's LiDAR scan, read from the recording the store was ingested from.",
    ),
    image: str = typer.Option(
        "png", "--image", help="With --export-mcap: the BEV image's encoding, png (lossless) | jpeg (about 10x smaller)."
    ),
    device: str = typer.Option("cpu", "--device", help="For trained models: cpu | cuda."),
    batch_size: int = typer.Option(64, "--batch-size", min=1, help="For trained models: samples per inference batch."),
    overrides: Optional[List[str]] = typer.Option(
        None,
        "--set",
        help="For topotraj-diffusion / topotraj-flow: a sampling setting, e.g. model.sample_steps=2, model.num_samples=32 (repeatable).",
    ),
    storage_options: Optional[List[str]] = storage_option_flag(),
    cache_dir: Optional[Path] = cache_dir_flag(),
    cache_size: float = cache_size_flag(),
    engine: str = engine_flag(),
    workers: int = workers_flag(),
    ray_address: Optional[str] = ray_address_flag(),
) -> None:
    """Evaluate predictors on labelled stores and print a table per recording and overall."""
    data = location(data_text, storage_options, cache_dir, cache_size)

    if metric not in ("paper", "aligned"):
        fail(f"--metric must be paper or aligned (got {metric!r})")
    if perturb_mode not in ("lateral", "perpendicular"):
        fail(f"--perturb-mode must be lateral or perpendicular (got {perturb_mode!r})")
    if not 1 <= repeats <= MAX_REPEATS:
        fail(f"--repeats must be between 1 and {MAX_REPEATS} (got {repeats})")
    if seed < 0:
        fail(f"--seed must be a non-negative integer (got {seed})")
    for flag, path in (("--report", report), ("--export-mcap", export_mcap)):
        if path is not None and path.is_dir():
            fail(
                f"{flag} {path} is a folder; pass a file name, e.g. {path / ('report.json' if flag == '--report' else 'eval.mcap')}"
            )
    if select not in SELECTIONS:
        fail(f"--select must be one of {', '.join(SELECTIONS)} (got {select!r})")
    if samples < 1:
        fail(f"--samples must be at least 1 (got {samples})")
    if with_lidar and export_mcap is None:
        fail("--with-lidar adds scans to the MCAP export; pass --export-mcap FILE too")
    if image not in IMAGE_CHOICES:
        fail(f"--image must be {' or '.join(IMAGE_CHOICES)} (got {image!r})")
    if isinstance(data, Path) and not data.exists():  # a remote location is checked when it is listed
        fail(f"{data} does not exist; pass a store or the output folder of topotraj ingest")
    for m in model:
        check_predictor(m)  # before torch loads
    from topotraj.models.predictor import open_predictor
    from topotraj.models.zoo.generative import GENERATIVE
    from topotraj.toolkit.eval.evaluate import EvalConfig, PerturbMode, find_eval_stores
    from topotraj.toolkit.eval.metrics import Variant
    from topotraj.toolkit.eval.report import build_report
    from topotraj.toolkit.verdict import require_samples

    from ._common import store_samples

    names = [n for s in split or [] for n in s.split(",") if n]
    config = EvalConfig(
        levels_m=floats(perturb, "--perturb"),
        repeats=repeats,
        variant=cast(Variant, metric),  # checked above
        seed=seed,
        perturb_mode=cast(PerturbMode, perturb_mode),  # checked above
    )
    stores = find_eval_stores(data, names or None)
    require_samples(str(data), [store_samples(s) for s in stores], "eval")
    sets = list(overrides or [])
    predictors = [open_predictor(m, device, batch_size, sets, seed) for m in model]
    if sets and not any(p.name in GENERATIVE for p in predictors):
        fail(
            f"--set {' '.join(sets)} changes how a generative model samples; none of the --model is one ({', '.join(GENERATIVE)})"
        )
    for p in predictors:  # refuse mismatched stores before any work starts
        for s in stores:
            if p.learned is not None:
                p.learned.check_store(s)
    if with_lidar:
        from topotraj.toolkit.export.recording import lidar_source

        for s in stores:
            lidar_source(s)
    from topotraj.toolkit.engine import make_engine

    from .fleet import PredictorSpec, report_failures

    spec = PredictorSpec(tuple(model), device, batch_size, tuple(sets), seed)
    results, stores, failures = run_eval_on(make_engine(engine, workers, ray_address), stores, predictors, config, spec)
    if not stores:
        report_failures(failures, "evaluated from", str(data))
    reports = [build_report(p.name, str(data), results[i], config, p.run, p.label) for i, p in enumerate(predictors)]
    print_reports(reports, metric)
    from topotraj.toolkit.files import remove_made

    written: list[Path] = []
    outputs = [Path(o) for o in (report, pictures, export_mcap) if o is not None]
    missing = sorted({d for o in outputs for d in (o, *o.parents) if not d.exists()}, key=lambda d: len(d.parts))
    try:  # all or nothing: when one output cannot be written, those this run wrote before it are removed
        write_outputs(
            written,
            reports,
            results,
            predictors,
            stores,
            config,
            data,
            metric,
            report,
            pictures,
            samples,
            select,
            seed,
            export_mcap,
            with_lidar,
            image,
        )
    except BaseException:
        for path in written:
            path.unlink(missing_ok=True)
        remove_made(missing)  # and the folders it made for them, where now empty
        raise
    report_failures([*failures, *stores], "evaluated from", str(data))


def write_outputs(
    written: list[Path],
    reports: list[dict],
    results: list[list[RecordingResult]],
    predictors: list[NamedPredictor],
    stores: list[ShardStore],
    config: EvalConfig,
    data: Path,
    metric: str,
    report: Path | None,
    pictures: Path | None,
    samples: int,
    select: str,
    seed: int,
    export_mcap: Path | None,
    with_lidar: bool,
    image: str = "png",
) -> None:
    """The report (JSON, per-sample CSV, offset plot), pictures and MCAP exports eval was asked for;
    each path is added to ``written`` once it is complete."""
    from topotraj.toolkit.eval.pictures import PicturedModel, Selection, write_pictures
    from topotraj.toolkit.eval.plots import offset_plot
    from topotraj.toolkit.eval.report import build_comparison, write_report, write_rows_csv

    if report:
        doc = reports[0] if len(reports) == 1 else build_comparison(reports)
        written.append(write_report(doc, report))
        flat = [r for per in results for r in per]
        labels = [p.label for p, per in zip(predictors, results) for _ in per] if len(predictors) > 1 else None
        csv_path = write_rows_csv(flat, report.with_suffix(".csv"), labels)
        written.append(csv_path)
        console.print(f"report: {report}  per-sample: {csv_path}")
        if len(config.levels_m) > 1:
            png = offset_plot(reports, report.with_name(report.stem + "-offsets.png"), f"{data} — metric {metric}", "--report")
            written.append(png)
            console.print(f"offset plot: {png}")
    if pictures:
        before = set(pictures.glob("*.png")) if pictures.is_dir() else set()
        try:
            drawn = write_pictures(
                pictures,
                stores,
                [PicturedModel(p.label, results[i], p.learned.overlays if p.learned else None) for i, p in enumerate(predictors)],
                samples,
                cast(Selection, select),  # checked against SELECTIONS above
                seed,
            )
        except BaseException:
            written.extend(p for p in pictures.glob("*.png") if p not in before)  # the pictures drawn before the failure
            raise
        written.extend(drawn)
        console.print(
            f"pictures: {len(drawn) - 1} samples ({select} by {predictors[0].label} FDE) and overview.png in {pictures}"
        )
    if export_mcap:
        from topotraj.toolkit.export.recording import export_results

        names = short_names(predictors)
        for path in export_results(
            export_mcap, stores, [(names[i], results[i]) for i in range(len(predictors))], with_lidar, image=image
        ):
            written.append(path)
            console.print(f"MCAP for Foxglove: {path}")


def short_names(predictors: list[NamedPredictor]) -> list[str]:
    """The models' names where they tell the predictors apart (MCAP topics), else the labels."""
    names = [p.name for p in predictors]
    return names if len(set(names)) == len(names) else [p.label for p in predictors]


def run_eval(stores: list[ShardStore], predictors: list[NamedPredictor], config: EvalConfig) -> list[list[RecordingResult]]:
    """results[p][s]: predictor p on store s, in this process; a store that fails raises its error."""
    from topotraj.toolkit.engine.local import LocalEngine
    from topotraj.toolkit.errors import StoreError

    results, _, failures = run_eval_on(LocalEngine(), stores, predictors, config)
    if failures:
        raise StoreError(failures[0].message)
    return results


def run_eval_on(
    engine: Engine,
    stores: list[ShardStore],
    predictors: list[NamedPredictor],
    config: EvalConfig,
    spec: PredictorSpec | None = None,
) -> tuple[list[list[RecordingResult]], list[ShardStore], list[StoreFailure]]:
    """(results[p][s], the stores s that were evaluated, the failures): one job per store on ``engine``, each
    reading its store's samples once for every predictor. ``spec`` opens the predictors in other processes;
    in this one ``predictors`` are used (without a ``spec`` the engine must run jobs in this process). A
    progress bar per predictor counts samples predicted (over every offset and repeat)."""
    from topotraj.toolkit.engine import Job

    from .fleet import PredictorSpec, StoreFailure, detached, eval_job, keep_predictors, run_jobs

    spec = spec or PredictorSpec(tuple(f"in-process:{id(p)}" for p in predictors))
    keep_predictors(spec, predictors)
    per_store = sum(1 if lv == 0 else config.repeats for lv in config.levels_m)
    total = sum(_samples(s) for s in stores) * per_store
    jobs = [Job(eval_job, (s.path, spec, config), label=str(s.path)) for s in stores]
    with make_progress() as bars:
        tasks = [bars.add_task(f"eval {p.label}", total=total) for p in predictors]

        def sink(_: str, k: int, n: int) -> None:
            bars.advance(tasks[k], n)

        out = run_jobs(engine, jobs, sink)
    results: list[list[RecordingResult]] = [[] for _ in predictors]
    ok = []
    for s, r in zip(stores, out):
        if not isinstance(r, StoreFailure):
            ok.append(s)
            for per, res in zip(results, r):
                per.append(detached(res, s))
    return results, ok, [r for r in out if isinstance(r, StoreFailure)]


def _samples(store: ShardStore) -> int:
    return int(store.array("t_ns").shape[0]) if "t_ns" in store.group else 0


def print_reports(reports: list[dict], metric: str) -> None:
    if len(reports) == 1:
        rep = reports[0]
        for rec in rep["recordings"]:
            console.print(
                level_table(f"{rec['name']} — {rec['samples']} samples, {rep['label']}, metric {metric}", rec["perturbation"])
            )
        if len(rep["recordings"]) > 1:
            console.print(
                level_table(f"overall — {rep['samples']} samples, {rep['label']}, metric {metric}", rep["perturbation"])
            )
        return
    names = [rec["name"] for rec in reports[0]["recordings"]]
    for j, name in enumerate(names):
        per = [
            {
                **r,
                "label": r["label"],
                "metrics": r["recordings"][j]["perturbation"][0]["mean"],
                "perturbation": r["recordings"][j]["perturbation"],
            }
            for r in reports
        ]
        console.print(comparison_table(f"{name} — {reports[0]['recordings'][j]['samples']} samples, metric {metric}", per))
    if len(names) > 1:
        console.print(comparison_table(f"overall — {reports[0]['samples']} samples, metric {metric}", reports))
