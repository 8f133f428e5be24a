"""``topotraj predict``: a trained model (or a baseline) on a recording or store it has never seen."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any, List, Optional

import typer

from topotraj.models.nonlearned import NONLEARNED
from topotraj.toolkit.errors import StoreError
from topotraj.toolkit.ingest import IngestOptions, ingest_recording
from topotraj.toolkit.maps.io import load_map
from topotraj.toolkit.predict import FORMATS, header, open_sink, predict_store
from topotraj.toolkit.shards.layout import STORE_SUFFIX
from topotraj.toolkit.shards.remote import RemotePath
from topotraj.toolkit.shards.store import ShardStore, has_metadata
from topotraj.toolkit.sources import SourceOptions

from ._common import console, fail, user_errors
from .progress import make_progress, stage_bars
from .storage import location, storage_option_flag

if TYPE_CHECKING:  # torch is imported by the commands that need it, not by every topotraj start
    from topotraj.models.predictor import NamedPredictor


@user_errors
def predict_command(
    source_text: str = typer.Argument(
        ...,
        metavar="SOURCE",
        help="A recording ingest reads (KITTI raw drive, .mcap, .bag, ROS2 bag folder) or a store (*.zarr, also s3://...).",
    ),
    model: str = typer.Option(..., "--model", help=f"A run folder / checkpoint of topotraj train, or {' | '.join(NONLEARNED)}."),
    map_path: Optional[Path] = typer.Option(
        None, "--map", help="Topometric map (build-map output or a click file); for a labelled store its own map is the default."
    ),
    out: Path = typer.Option(..., "-o", "--out", help=f"Predictions file: {' | '.join(FORMATS)} by its suffix."),
    export_mcap: Optional[Path] = typer.Option(None, "--export-mcap", help="Also write the predictions as an MCAP for Foxglove."),
    with_lidar: bool = typer.Option(False, "--with-lidar", help="With --export-mcap: add each keyframe's LiDAR scan."),
    work: Optional[Path] = typer.Option(
        None, "--work", help="Where a recording's store is ingested (default: beside --out); reused when complete."
    ),
    lidar_topic: Optional[str] = typer.Option(
        None, "--lidar-topic", help="MCAP/bag: PointCloud2 topic (default: found by type)."
    ),
    pose_topic: Optional[str] = typer.Option(None, "--pose-topic", help="MCAP/bag: NavSatFix, Odometry or /tf topic for poses."),
    device: str = typer.Option("cpu", "--device", help="For trained models: cpu | cuda."),
    batch_size: int = typer.Option(64, "--batch-size", min=1, help="Keyframes per inference batch."),
    storage_options: Optional[List[str]] = storage_option_flag(),
) -> None:
    """Predict the path ahead at every keyframe, also the last ones that have no future yet."""
    from topotraj.models.predictor import open_predictor

    source = location(source_text, storage_options)

    if out.suffix not in FORMATS:
        fail(f"-o {out}: predictions are written as {', '.join(FORMATS)}; pick one of these suffixes")
    if with_lidar and export_mcap is None:
        fail("--with-lidar adds scans to the MCAP export; pass --export-mcap FILE too")
    if not isinstance(source, RemotePath) and not source.exists():
        fail(f"{source} does not exist; pass a recording or a store (*.zarr)")
    predictor = open_predictor(model, device, batch_size)
    is_store = source.name.endswith(STORE_SUFFIX) and has_metadata(source)
    if map_path is None:
        map_path = _store_map(source) if is_store else None
        if map_path is None:
            fail(f"{source}: pass --map MAP (a build-map output or the click file of this drive); predictions follow its route")
    topomap = load_map(map_path)
    if isinstance(source, RemotePath) and not is_store:
        fail(f"{source} is no shard store; recordings are read from a local or shared file system for now")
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
    exporter = None
    if export_mcap is not None:
        from topotraj.toolkit.export.recording import StoreExporter

        exporter = StoreExporter(export_mcap, store, with_lidar)
    meta = header(store, topomap, predictor.label, predictor.run)
    sink = open_sink(out, meta)
    total = meta["keyframes"] - meta["keyframes_without_scan"]
    try:
        with make_progress() as bars:
            task = bars.add_task(f"predict {predictor.label}", total=total)
            on_chunk = (lambda b, p: exporter.write(b, {predictor.name: p})) if exporter else None
            n = predict_store(
                store, topomap, predictor.predict, [sink], batch_size, on_chunk, lambda done, _: bars.update(task, completed=done)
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
        exporter.close()
        console.print(f"MCAP for Foxglove: {export_mcap}")


def _store_map(store: Any) -> Path | None:
    attrs = ShardStore(store).attrs.get("map") or {}
    path = Path(attrs.get("path", "")) if attrs.get("path") else None
    return path if path is not None and path.exists() else None


def _ingest(source: Any, work: Path, predictor: NamedPredictor, source_options: SourceOptions) -> ShardStore:
    """Ingest ``source`` (BEV, no labels) on the model's grid and keyframe spacing."""
    options = IngestOptions(source_options=source_options)
    if predictor.learned is not None:
        options = IngestOptions(grid=predictor.learned.grid, labels=predictor.learned.params, source_options=source_options)
    with stage_bars(source.name) as progress:
        res = ingest_recording(source, work, None, options, progress)
    if not ShardStore(res.store).has_bev and predictor.learned is not None:
        raise StoreError(
            f"{source} has no LiDAR scans; a trained model needs them (pass --lidar-topic if they are on an unusual topic)"
        )
    console.print(f"ingested {source.name} → {res.store}" + (" (complete; reused)" if res.skipped else ""))
    return ShardStore(res.store)
