"""``topotraj demo``: the whole product on an embedded default, with no data to download.

Two synthetic LiDAR drives through different generated towns, each with its clicked map: train
``lite`` briefly on the first, then evaluate it against the baselines on the second (which it has
never seen), with reports, pictures, the route-offset plot and an MCAP for Foxglove.
"""

from __future__ import annotations

import shutil
import time
from pathlib import Path
from typing import TYPE_CHECKING, Optional

import typer
from rich.table import Table

from ._common import console, fail, positive, user_errors
from .evaluate import comparison_table, run_eval, short_names
from .progress import stage_bars
from .train import train_with_bars

if TYPE_CHECKING:  # torch is imported by the commands that need it, not by every topotraj start
    from topotraj.models.predictor import NamedPredictor

DEMO_SETTINGS = ("model.past_channel=true",)
"""What the demo changes in the lite profile: the past keyframes as a fifth input channel. On one
short training drive that is what lets a few minutes of CPU training beat constant velocity clearly
(docs/training.md has the measurements); ``--paper-input`` trains on BEV + route only, as the paper."""


@user_errors
def demo_command(
    out: Path = typer.Option(Path("demo-output"), "--out", help="Folder for everything the demo writes."),
    seed: int = typer.Option(
        1,
        "--seed",
        min=0,
        help="Seed of the training world and drive; the test drive uses seed + 2 (another town of the same kind).",
    ),
    length_m: float = typer.Option(
        1200.0, "--length-m", callback=positive, help="Length of the generated training drive in metres."
    ),
    test_length_m: float = typer.Option(
        600.0, "--test-length-m", callback=positive, help="Length of the generated test drive in metres."
    ),
    epochs: int = typer.Option(16, "--epochs", min=1, help="Epochs of lite training (a few minutes on two CPU cores)."),
    paper_input: bool = typer.Option(False, "--paper-input", help="Train on BEV + route only (no past channel), as the paper."),
    device: str = typer.Option("cpu", "--device", help="cpu | cuda."),
    pictures: int = typer.Option(
        6, "--pictures", min=0, help="How many test samples to draw (worst by the trained model's FDE)."
    ),
    overwrite: bool = typer.Option(
        False, "--overwrite", help="Retrain from scratch instead of continuing the run an earlier demo left."
    ),
    model: Optional[str] = typer.Option(
        None,
        "--model",
        help="Evaluate this trained model instead of training one (e.g. pretrained:kitti-sim-lite, or a run folder): no training drive.",
    ),
) -> None:
    """Synthesise a training and a test drive with their clicked maps, build-map → ingest → train lite →
    eval against const-vel and route (route offsets 0 and 1 m) → reports, pictures, plot and MCAP."""
    from topotraj.models.config import load_config
    from topotraj.models.nonlearned import NONLEARNED
    from topotraj.models.predictor import open_predictor
    from topotraj.models.training.run import TrainRequest
    from topotraj.models.zoo.registry import check_predictor
    from topotraj.toolkit.eval.evaluate import EvalConfig, find_eval_stores
    from topotraj.toolkit.eval.pictures import PicturedModel, write_pictures
    from topotraj.toolkit.eval.plots import offset_plot
    from topotraj.toolkit.eval.report import build_report, write_report, write_rows_csv
    from topotraj.toolkit.export.recording import export_results

    if model:
        check_predictor(model)
        if model in NONLEARNED:
            fail(f"--model {model}: the demo compares a trained model with {' and '.join(NONLEARNED)}; pass a trained one")
    started = time.perf_counter()
    out.mkdir(parents=True, exist_ok=True)
    console.rule("[bold]topotraj demo")
    stores = {}
    roles = (("train", seed, length_m), ("test", seed + 2, test_length_m))
    for role, s, length in roles[1:] if model else roles:
        stores[role] = _drive(out, role, s, length)
    if model:
        console.print(f"3. no training: the trained model is {model}")
        predictors: list[NamedPredictor] = [open_predictor(model, device)]
    else:
        console.print(
            f"3. train lite ({epochs} epochs{'' if paper_input else ', past keyframes as a 5th channel'}) on the train drive"
        )
        run = out / "run"
        cfg = load_config("lite", [f"train.epochs={epochs}", f"train.seed={seed}", *([] if paper_input else DEMO_SETTINGS)])
        if overwrite and run.exists():
            shutil.rmtree(run)
        # a run left by an earlier demo continues (or, when complete, is reused) as topotraj train --resume would
        train_with_bars(
            TrainRequest(
                data=[stores["train"]],
                out=run,
                cfg=cfg,
                device=device,
                resume=(run / "checkpoints" / "last.pt").exists(),
                command=["topotraj", "demo", "--out", str(out)],
            )
        )
        # last.pt: nothing was selected on the test drive
        predictors = [open_predictor(str(run / "checkpoints" / "last.pt"), device)]
        predictors[0].label = f"{predictors[0].name} (lite, {epochs} epochs)"
    predictors += [open_predictor(m) for m in NONLEARNED]
    config = EvalConfig(levels_m=(0.0, 1.0), repeats=3, variant="paper", seed=seed)
    test = find_eval_stores(stores["test"], None)
    results = run_eval(test, predictors, config)
    reports = []
    for p, res in zip(predictors, results):
        rep = build_report(p.name, str(stores["test"]), res, config, p.run, p.label)
        write_report(rep, out / f"report-{p.name}.json")
        write_rows_csv(res, out / f"report-{p.name}.csv")
        reports.append(rep)
    console.print(f"4. eval on the test drive ({reports[0]['samples']} samples it has never seen) → {out}/report-*.json")
    console.print(comparison_table(f"test drive — {reports[0]['samples']} samples, metric paper", reports))
    plot = offset_plot(reports, out / "offsets.png", "demo test drive — metric paper")
    drawn = write_pictures(
        out / "pictures",
        test,
        [PicturedModel(p.label, r, p.learned.overlays if p.learned else None) for p, r in zip(predictors, results)],
        pictures,
        "worst",
        seed,
    )
    mcap = export_results(out / "predictions.mcap", test, list(zip(short_names(predictors), results)))
    console.print(
        f"5. offset plot → {plot}; the {len(drawn) - 1} worst test samples → {out / 'pictures'}; "
        f"Foxglove → {mcap[0]} (open it in Foxglove: File → Open local file)"
    )
    _verdict(reports, time.perf_counter() - started)


def _drive(out: Path, role: str, seed: int, length_m: float) -> Path:
    """Synthesise one drive with its clicks, build its map and ingest it; returns the store folder."""
    from topotraj.toolkit.ingest import IngestOptions, ingest_recording
    from topotraj.toolkit.maps.build import build_map
    from topotraj.toolkit.maps.io import load_map, write_map
    from topotraj.toolkit.synth.synthesise import SynthRequest, synthesise

    step = 1 if role == "train" else 2
    with stage_bars(f"synth {role}") as progress:
        paths = synthesise(
            SynthRequest(
                out=out / f"{role}-recording",
                formats=("kitti",),
                length_m=length_m,
                seed=seed,
                keyframes_only=True,
                name=f"demo-{role}",
                drive=step,
            ),
            progress,
        )
    map_path = write_map(build_map([paths["hmi_csv"]], spacing_m=2.0), out / f"{role}-map.geojson")
    with stage_bars(f"ingest {role}") as progress:
        res = ingest_recording(paths["kitti"], out / f"{role}-shards", load_map(map_path), IngestOptions(), progress)
    console.print(
        f"{step}. {role}: {length_m:.0f} m synthetic drive (seed {seed}, ray-cast HDL-64E) + its clicks → "
        f"{map_path.name} → {res.samples} samples with LiDAR BEV in {res.store.parent}"
    )
    return res.store.parent


def _verdict(reports: list[dict], seconds: float) -> None:
    learned, baselines = reports[0], reports[1:]
    t = Table(title="verdict on the test drive (route offset 0 m | ±1 m)")
    for col in ("predictor", "FDE (m)", "minADE₁ (m)", "HitRate₁"):
        t.add_column(col, justify="left" if col == "predictor" else "right")
    for r in reports:
        lv = {lv["offset_m"]: lv["mean"] for lv in r["perturbation"]}
        t.add_row(r["label"], *(f"{lv[0.0][k]:.3f} | {lv[1.0][k]:.3f}" for k in ("FDE", "minADE_1", "HitRate_1")))
    console.print(t)
    beats = all(learned["metrics"]["FDE"] < b["metrics"]["FDE"] for b in baselines)
    margin = min(b["metrics"]["FDE"] for b in baselines) / max(learned["metrics"]["FDE"], 1e-9)
    console.print(
        (
            "[bold green]the trained model beats both baselines"
            if beats
            else "[bold red]the trained model does NOT beat both baselines"
        )
        + f"[/] (best baseline FDE / model FDE = {margin:.2f}); demo took {seconds / 60:.1f} min"
    )
