"""``topotraj demo``: the whole pipeline on an embedded default, with no data to download."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import typer

from topotraj.models.nonlearned import predict
from topotraj.toolkit.eval.evaluate import EvalBatch, EvalConfig, evaluate_store, load_batch
from topotraj.toolkit.eval.render import mosaic, sample_panel, write_png
from topotraj.toolkit.eval.report import build_report, write_report, write_rows_csv
from topotraj.toolkit.grid import BevGrid
from topotraj.toolkit.ingest import IngestOptions, ingest_recording, load_map
from topotraj.toolkit.maps.build import build_map
from topotraj.toolkit.maps.io import write_map
from topotraj.toolkit.shards.store import ShardStore
from topotraj.toolkit.synth.synthesise import SynthRequest, synthesise

from ._common import console, user_errors
from .evaluate import _table
from .progress import stage_bars

DEMO_MODELS = ("const-vel", "route")


@user_errors
def demo_command(
    out: Path = typer.Option(Path("demo-output"), "--out", help="Folder for everything the demo writes."),
    seed: int = typer.Option(0, "--seed", help="Seed of the generated world, drive, LiDAR noise and clicks."),
    length_m: float = typer.Option(500.0, "--length-m", help="Length of the generated drive in metres."),
) -> None:
    """Synthesise a LiDAR drive and its clicked map, then build-map → ingest → eval, writing reports and pictures."""
    out.mkdir(parents=True, exist_ok=True)
    console.rule("[bold]topotraj demo")
    with stage_bars("synth") as progress:
        paths = synthesise(SynthRequest(out=out / "recording", formats=("kitti",), length_m=length_m, seed=seed,
                                        keyframes_only=True, name="demo"), progress)
    drive = paths["kitti"]
    console.print(f"1. synth: a KITTI raw drive with ray-cast HDL-64E scans [bold]{drive.name}[/] and clicks {paths['hmi_csv'].name}")
    map_path = write_map(build_map([paths["hmi_csv"]], spacing_m=2.0), out / "map.geojson")
    console.print(f"2. build-map → {map_path}")
    with stage_bars("ingest") as progress:
        res = ingest_recording(drive, out / "shards", load_map(map_path), IngestOptions(overwrite=True), progress)
    console.print(f"3. ingest → {res.store} ({res.samples} samples with LiDAR BEV)")
    store = ShardStore(res.store)
    config = EvalConfig(levels_m=(0.0, 1.0), repeats=3, variant="paper", seed=seed)
    for model in DEMO_MODELS:
        result = evaluate_store(store, lambda b, m=model: predict(m, b.past, b.route_past, b.route), config)
        rep = build_report(model, str(out / "shards"), [result], config)
        write_report(rep, out / f"report-{model}.json")
        write_rows_csv([result], out / f"report-{model}.csv")
        console.print(_table(f"4. eval {model} — {rep['samples']} samples, metric paper", rep["perturbation"]))
    png = write_png(out / "samples.png", _picture(store))
    console.print(f"5. BEV, route (blue), ground truth (red) and both predictions for six samples → {png}")
    console.print(f"   reports → {out}/report-*.json; learned models come with topotraj train (next release)")


def _picture(store: ShardStore, count: int = 6) -> np.ndarray:
    grid = BevGrid.from_dict(store.attrs["grid"])
    batch = load_batch(store, 10)
    # half where the ground truth bends most (at least 10 samples apart), half spread along the drive
    curvy: list[int] = []
    for i in np.argsort(-np.abs(batch.future[:, -1, 0])):
        if all(abs(int(i) - j) >= 10 for j in curvy):
            curvy.append(int(i))
        if len(curvy) == count // 2:
            break
    spread = np.linspace(0, len(batch) - 1, count - len(curvy)).astype(int).tolist()
    rows = np.array(sorted(set(spread + curvy)))
    sub = EvalBatch(past=batch.past[rows], route=batch.route[rows], route_past=batch.route_past[rows], future=batch.future[rows])
    preds = {m: predict(m, sub.past, sub.route_past, sub.route).modes[:, 0] for m in DEMO_MODELS}
    keyframes = store.read("sample_keyframe")[rows]
    panels = [
        sample_panel(grid, sub.route[i], sub.route_past[i], sub.future[i], sub.past[i],
                     bev=store.array("bev")[int(keyframes[i])] if store.has_bev else None,
                     predictions={m: preds[m][i] for m in DEMO_MODELS}, title=f"sample {r}")
        for i, r in enumerate(rows)
    ]
    return mosaic(panels)
