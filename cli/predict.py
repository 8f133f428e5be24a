"""``topotraj predict``: a trained model (or a baseline) on a recording or store it has never seen."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any, List, Optional

import typer

from topotraj.models.zoo.registry import NONLEARNED, check_predictor
from topotraj.toolkit.errors import StoreError
from topotraj.toolkit.shards.remote import RemotePath

from ._common import IMAGE_CHOICES, console, fail, user_errors
from .progress import make_progress, stage_bars
from .storage import engine_flag, location, ray_address_flag, storage_option_flag, workers_flag

if TYPE_CHECKING:  # torch, zarr and the readers are imported by the command, not by every topotraj start
    from topotraj.models.predictor import NamedPredictor
    from topotraj.toolkit.shards.store import ShardStore
    from topotraj.toolkit.sources import SourceOptions

FORMATS = (".zarr", ".csv", ".json")
"""toolkit.predict.FORMATS, written out so the help and the refusal need not import it (tests/test_cli_startup.py
checks that the two agree)."""


@user_errors
def predict_command(
    source_text: str = typer.Argument(
        ...,
        metavar="SOURCE",
        help="A recording ingest reads (KITTI raw drive, .mcap, .bag, ROS2 bag folder) or a store (*.zarr, also s3://...).",
    ),
    model: str = typer.Option(
        ...,
        "--model",
        help=f"A run folder / checkpoint of topotraj train, pretrained:NAME (shipped), or {' | '.join(NONLEARNED)}.",
    ),
    map_path: Optional[Path] = typer.Option(
        None, "--map", help="Topometric map (build-map output or a click file); for a labelled store its own map is the default."
    ),
    out: Path = typer.Option(
        ...,
        "-o",
        "--out",
        help=f"Predictions file: {' | '.join(FORMATS)} by its suffix; for a folder of stores, a folder (one file per store).",
    ),
    fmt: str = typer.Option(
        "csv", "--format", help=f"For a folder of stores: the files' format, {' | '.join(f[1:] for f in FORMATS)}."
    ),
    export_mcap: Optional[Path] = typer.Option(None, "--export-mcap", help="Also write the predictions as an MCAP for Foxglove."),
    with_lidar: bool = typer.Option(False, "--with-lidar", help="With --export-mcap: add each keyframe's LiDAR scan."),
    image: str = typer.Option("png", "--image", help="With --export-mcap: the BEV image's encoding, png | jpeg."),
    work: Optional[Path] = typer.Option(
        None, "--work", help="Where a recording's store is ingested (default: beside --out); reused when complete."
    ),
    lidar_topic: Optional[str] = typer.Option(
        None, "--lidar-topic", help="MCAP/bag: PointCloud2 topic (default: found by type)."
    ),
    pose_topic: Optional[str] = typer.Option(None, "--pose-topic", help="MCAP/bag: NavSatFix, Odometry or /tf topic for poses."),
    device: str = typer.Option("cpu", "--device", help="For trained models: cpu | cuda."),
    batch_size: int = typer.Option(64, "--batch-size", min=1, help="Keyframes per inference batch."),
    seed: int = typer.Option(0, "--seed", min=0, help="Seed of a generative model's sampling (topotraj-diffusion / -flow)."),
    overrides: Optional[List[str]] = typer.Option(
        None, "--set", help="For a generative model: a sampling setting, e.g. model.sample_steps=2 (repeatable)."
    ),
    storage_options: Optional[List[str]] = storage_option_flag(),
    engine: str = engine_flag(),
    workers: int = workers_flag(),
    ray_address: Optional[str] = ray_address_flag(),
) -> None:
    """Predict the path ahead at every keyframe, also the last ones that have no future yet."""
    source = location(source_text, storage_options)
    if f".{fmt}" not in FORMATS:
        fail(f"--format must be one of {', '.join(f[1:] for f in FORMATS)} (got {fmt!r})")
    folder_out = out.suffix not in FORMATS  # only for a folder of stores, checked below
    if with_lidar and export_mcap is None:
        fail("--with-lidar adds scans to the MCAP export; pass --export-mcap FILE too")
    if image not in IMAGE_CHOICES:
        fail(f"--image must be {' or '.join(IMAGE_CHOICES)} (got {image!r})")
    if not isinstance(source, RemotePath) and not source.exists():
        fail(f"{source} does not exist; pass a recording or a store (*.zarr)")
    if map_path is not None and not map_path.exists():
        fail(f"{map_path} does not exist; pass a map (topotraj build-map output) or a click file")
    check_predictor(model)  # before torch loads
    from topotraj.models.predictor import open_predictor
    from topotraj.toolkit.maps.io import load_map
    from topotraj.toolkit.predict import Sink, header, open_sink, predict_store
    from topotraj.toolkit.shards.layout import STORE_SUFFIX
    from topotraj.toolkit.shards.store import ShardStore, has_metadata
    from topotraj.toolkit.sources import SourceOptions

    predictor = open_predictor(model, device, batch_size, list(overrides or []), seed)
    is_store = source.name.endswith(STORE_SUFFIX) and has_metadata(source)
    if not is_store and (isinstance(source, RemotePath) or source.is_dir()):
        from topotraj.toolkit.shards.store import find_stores

        many = find_stores(source)
        if many:
            if not folder_out or export_mcap is not None:
                fail(
                    f"{source} holds {len(many)} stores: pass -o FOLDER for one predictions file per store (--format picks "
                    "csv, zarr or json), and export MCAP from one store at a time"
                )
            _predict_many(
                many,
                predictor,
                model,
                device,
                batch_size,
                list(overrides or []),
                seed,
                map_path,
                out,
                fmt,
                engine,
                workers,
                ray_address,
            )
            return
    if folder_out:
        fail(f"-o {out}: predictions are written as {', '.join(FORMATS)}; pick one of these suffixes")
    if map_path is None:
        map_path = _store_map(source) if is_store else None
        if map_path is None:
            fail(f"{source}: pass --map MAP (a build-map output or the click file of this drive); predictions follow its route")
    topomap = load_map(map_path)
    if is_store:
        store = ShardStore(source)
    else:
        store = _ingest(
            source,
            work or out.with_name(out.stem + "-store"),
            predictor,
            SourceOptions(lidar_topic=lidar_topic, pose_topic=pose_topic),
        )
    if predictor.learned is not None:
        predictor.learned.check_store(store)
    meta = header(store, topomap, predictor.label, predictor.run)
    total = meta["keyframes"] - meta["keyframes_without_scan"]
    exporter = None
    try:  # all or nothing: a failure anywhere (a full disk, a corrupt chunk, Ctrl-C) leaves neither file
        if export_mcap is not None:
            from topotraj.toolkit.export.recording import ExportSink, StoreExporter

            exporter = StoreExporter(export_mcap, store, with_lidar, image)
        # the MCAP first: sinks close in order, and a failure aborts them all, a closed MCAP included
        sinks: list[Sink] = [ExportSink(exporter, predictor.name)] if exporter is not None else []
        sinks.append(open_sink(out, meta))
        with make_progress() as bars:
            task = bars.add_task(f"predict {predictor.label}", total=total)
            n = predict_store(
                store, topomap, predictor.predict, sinks, batch_size, None, lambda done, _: bars.update(task, completed=done)
            )
    except BaseException:
        if exporter is not None:
            exporter.abort()
        raise
    skipped = meta["keyframes_without_scan"]
    console.print(
        f"{n} keyframes of {store.name} predicted by {predictor.label} → {out}"
        + (f"; {skipped} keyframes without a LiDAR scan skipped" if skipped else "")
    )
    if exporter is not None:
        console.print(f"MCAP for Foxglove: {export_mcap}")


def _store_map(store: Any) -> Path | None:
    from topotraj.toolkit.shards.store import ShardStore

    from .fleet import store_map

    return store_map(ShardStore(store))


def _predict_many(
    stores: list[Any],
    predictor: NamedPredictor,
    model: str,
    device: str,
    batch_size: int,
    sets: list[str],
    seed: int,
    map_path: Path | None,
    out: Path,
    fmt: str,
    engine: str,
    workers: int,
    ray_address: str | None,
) -> None:
    """One predictions file per store in the folder ``out`` (``<store name>.<fmt>``), a job per store on the engine."""
    from topotraj.toolkit.engine import Job, make_engine

    from .fleet import PredictorSpec, StoreFailure, keep_predictors, predict_job, report_failures, run_jobs

    out.mkdir(parents=True, exist_ok=True)
    spec = PredictorSpec((model,), device, batch_size, tuple(sets), seed)
    keep_predictors(spec, [predictor])  # this process's jobs use the one already opened
    jobs = [Job(predict_job, (s, spec, map_path, out / f"{s.name.removesuffix('.zarr')}.{fmt}"), label=str(s)) for s in stores]
    with make_progress() as bars:
        task = bars.add_task(f"predict {model}", total=len(jobs))
        results = run_jobs(make_engine(engine, workers, ray_address), jobs, lambda *_: bars.advance(task))
    for s, r in zip(stores, results):
        if not isinstance(r, StoreFailure):
            n, skipped = r
            console.print(
                f"{n} keyframes of {s.name} predicted → {out / (s.name.removesuffix('.zarr') + '.' + fmt)}"
                + (f"; {skipped} keyframes without a LiDAR scan skipped" if skipped else "")
            )
    report_failures(results, "predicted from", str(out))


def _ingest(source: Any, work: Path, predictor: NamedPredictor, source_options: SourceOptions) -> ShardStore:
    """Ingest ``source`` (BEV, no labels) on the model's grid and keyframe spacing."""
    from topotraj.toolkit.files import remove_made
    from topotraj.toolkit.ingest import IngestOptions, ingest_recording
    from topotraj.toolkit.shards.store import ShardStore

    options = IngestOptions(source_options=source_options)
    if predictor.learned is not None:
        options = IngestOptions(grid=predictor.learned.grid, labels=predictor.learned.params, source_options=source_options)
    made = [d for d in (work, *work.parents) if not d.exists()]
    try:
        with stage_bars(source.name) as progress:
            res = ingest_recording(source, work, None, options, progress)
    except BaseException:
        remove_made(made[::-1])  # the work folders this run made, where nothing (no resumable partial) is in them
        raise
    if not ShardStore(res.store).has_bev and predictor.learned is not None:
        raise StoreError(
            f"{source} has no LiDAR scans; a trained model needs them (pass --lidar-topic if they are on an unusual topic)"
        )
    console.print(f"ingested {source.name} → {res.store}" + (" (complete; reused)" if res.skipped else ""))
    return ShardStore(res.store)
