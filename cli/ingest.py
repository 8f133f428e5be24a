"""``topotraj ingest`` and ``topotraj label``."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, List, Optional

import typer
from rich.markup import escape
from rich.table import Table

from ._common import console, err_console, fail, finite, positive, require_paths, user_errors
from .progress import fleet_bar, make_progress, recording_bars
from .storage import engine_flag, location, ray_address_flag, storage_option_flag, workers_flag

if TYPE_CHECKING:
    from topotraj.toolkit.ingest import IngestResult
    from topotraj.toolkit.maps.topomap import TopoMap


@user_errors
def ingest_command(
    sources: List[str] = typer.Argument(
        ...,
        help="Recordings: KITTI raw drive folders, reference keyframe CSVs, .mcap, .bag, ROS2 bag folders (also s3://.../x.mcap).",
    ),
    out: str = typer.Option(
        ..., "-o", "--out", help="Output folder or s3://bucket/prefix; one <recording>.zarr store per recording."
    ),
    map_paths: Optional[List[Path]] = typer.Option(
        None,
        "--map",
        help="Topometric map (build-map output or any click file) to label against: once for all recordings, or once per recording in the same order.",
    ),
    overwrite: bool = typer.Option(False, "--overwrite", help="Rebuild stores that are already complete (default: skip them)."),
    keyframe_spacing: float = typer.Option(
        2.0, "--keyframe-spacing", callback=positive, help="Keep a frame every this many metres of travel."
    ),
    include_current: bool = typer.Option(
        True,
        "--include-current/--exclude-current",
        help="Ground truth starts at the current keyframe (reference) or at the next one.",
    ),
    no_calib: bool = typer.Option(
        False, "--no-calib", help="KITTI: ignore calib_imu_to_velo.txt and use the default extrinsics."
    ),
    sensor_height: float = typer.Option(
        1.73, "--sensor-height", callback=finite, help="LiDAR height above the ground in metres (z shift)."
    ),
    lidar_topic: Optional[str] = typer.Option(
        None, "--lidar-topic", help="MCAP/bag: PointCloud2 or raw packet topic (default: found by type)."
    ),
    lidar_model: Optional[str] = typer.Option(
        None, "--lidar-model", help="Raw packets: the LiDAR model where they do not say, e.g. HDL-64E."
    ),
    pose_topic: Optional[str] = typer.Option(None, "--pose-topic", help="MCAP/bag: NavSatFix, Odometry or /tf topic for poses."),
    imu_topic: Optional[str] = typer.Option(None, "--imu-topic", help="MCAP/bag: Imu topic for the heading."),
    frame: Optional[str] = typer.Option(None, "--frame", help="MCAP/bag: vehicle frame (tf child), e.g. base_link."),
    intensity_max: Optional[float] = typer.Option(
        None, "--intensity-max", callback=positive, help="MCAP/bag: sensor intensity that maps to 1.0 (default per sensor)."
    ),
    time_source: str = typer.Option(
        "header",
        "--time-source",
        help="MCAP/bag: time scans and poses by their header stamps (header) or by the recording's log time (log), "
        "for sensors stamped on clocks that do not overlap.",
    ),
    salvage: bool = typer.Option(
        False,
        "--salvage",
        help=(
            "Ingest what is complete of a cut-off or corrupt MCAP, or of a ROS1 bag without a usable index (its "
            "index rebuilt in a temporary copy), instead of refusing it; kept and lost go to the store's notes."
        ),
    ),
    no_lidar: bool = typer.Option(False, "--no-lidar", help="Ingest poses and labels only, skip the LiDAR BEV."),
    workers: int = workers_flag("recordings"),
    engine: str = engine_flag("recordings"),
    ray_address: Optional[str] = ray_address_flag(),
    storage_options: Optional[List[str]] = storage_option_flag(),
    crs: Optional[str] = typer.Option(
        None, "--crs", help="Projected CRS for the poses, e.g. EPSG:32632 (default: the UTM zone of the data)."
    ),
) -> None:
    """Turn recordings into labelled shard stores (zarr v3)."""
    out_loc = location(out, storage_options)
    recordings = [location(s, storage_options) for s in sources]  # s3://... read in place (MCAP) or staged
    if time_source not in ("header", "log"):
        fail(f"--time-source must be header or log (got {time_source!r})")
    map_paths = map_paths or []
    if len(map_paths) not in (0, 1, len(sources)):
        fail(
            f"give --map once (for every recording) or once per recording; got {len(map_paths)} maps for {len(sources)} recordings"
        )
    require_paths(recordings, "a recording: a KITTI raw drive folder, a keyframe CSV, .mcap, .bag or a ROS2 bag folder")
    require_paths(map_paths, "a map (topotraj build-map output) or a click file")
    from topotraj.toolkit.engine import make_engine
    from topotraj.toolkit.ingest import IngestFailure, IngestOptions, IngestResult, ingest_many
    from topotraj.toolkit.labels.samples import LabelParams
    from topotraj.toolkit.maps.build import resolve_crs
    from topotraj.toolkit.maps.io import load_map
    from topotraj.toolkit.sources import SourceOptions

    crs = resolve_crs(crs) if crs else None
    loaded: list[TopoMap | None] = [load_map(m) for m in map_paths]
    maps = loaded * len(sources) if len(loaded) == 1 else (loaded or [None] * len(sources))
    options = IngestOptions(
        labels=LabelParams(keyframe_spacing_m=keyframe_spacing, include_current=include_current),
        overwrite=overwrite,
        lidar=not no_lidar,
        source_options=SourceOptions(
            use_calib=not no_calib,
            sensor_height_m=sensor_height,
            crs=crs,
            lidar_topic=lidar_topic,
            pose_topic=pose_topic,
            imu_topic=imu_topic,
            frame=frame,
            intensity_max=intensity_max,
            salvage=salvage,
            lidar_model=lidar_model,
            time_source=time_source,
        ),
    )
    runner = make_engine(engine, workers, ray_address)
    with make_progress() as bars:
        if runner.name == "ray":  # a cluster's recordings: one bar for all of them
            progress, done = fleet_bar(bars, len(sources))
        else:
            progress, done = recording_bars(bars), None
        outcomes = ingest_many(recordings, out_loc, maps, options, workers, progress, engine=runner, done=done)
    results = [r for r in outcomes if isinstance(r, IngestResult)]
    failures = [r for r in outcomes if isinstance(r, IngestFailure)]
    for f in failures:
        line = f.message if f.source in f.message else f"{f.source}: {f.message}"  # every line names its recording
        err_console.print(f"[bold red]failed:[/] {escape(line)}", highlight=False, soft_wrap=True)
    table = Table(title=f"ingest → {out}")
    for col in ("recording", "store", "frames", "keyframes", "samples", "BEV", "route dist. median (m)", "note"):
        table.add_column(col)
    for r in results:
        s = r.stats
        table.add_row(
            Path(r.source).name,
            r.store.name,
            str(s.get("frames", "")),
            str(s.get("keyframes", "")),
            str(r.samples),
            "yes" if s.get("bev") else "",
            f"{s['route_distance_median_m']:.2f}" if "route_distance_median_m" in s else "",
            _note(r),
        )
    console.print(table)
    from .inspect_cmd import print_verdict

    for o in outcomes:  # one verdict per recording, in the order given
        v = o.verdict or {"usable": False, "reasons": [getattr(o, "message", "it was not ingested")], "hint": None}
        print_verdict(v, Path(o.source).name)
    if failures:
        fail(f"{len(failures)} of {len(sources)} recording(s) failed (listed above); {len(results)} ingested into {out}")


def _note(r: IngestResult) -> str:
    """The summary's note on one recording: skipped, resumed, far route matches."""
    if r.skipped:
        return "skipped: complete (use --overwrite)"
    s, notes = r.stats, []
    if "resumed_at_keyframe" in s:
        notes.append(f"resumed at keyframe {s['resumed_at_keyframe']}")
    if s.get("route_far_matches"):
        notes.append(f"{s['route_far_matches']} route matches > 5 m")
    return "; ".join(notes)


@user_errors
def label_command(
    data: str = typer.Argument(..., help="A store or the output folder of topotraj ingest (or s3://bucket/prefix)."),
    map_path: Path = typer.Option(..., "--map", help="Topometric map to (re)label against."),
    keyframe_spacing: Optional[float] = typer.Option(
        None, "--keyframe-spacing", callback=positive, help="New keyframe spacing in metres (only for stores without LiDAR BEV)."
    ),
    include_current: Optional[bool] = typer.Option(
        None, "--include-current/--exclude-current", help="Ground truth starts at the current keyframe or the next one."
    ),
    storage_options: Optional[List[str]] = storage_option_flag(),
    engine: str = engine_flag(),
    workers: int = workers_flag(),
    ray_address: Optional[str] = ray_address_flag(),
) -> None:
    """Recompute the labels of existing stores from their stored poses (the recordings are not read)."""
    data_loc = location(data, storage_options)
    require_paths([data_loc], "a store or the output folder of topotraj ingest")
    require_paths([map_path], "a map (topotraj build-map output) or a click file")
    from topotraj.toolkit.engine import Job, make_engine
    from topotraj.toolkit.maps.io import load_map
    from topotraj.toolkit.shards.store import find_stores

    from .fleet import StoreFailure, label_job, report_failures, run_jobs

    load_map(map_path)  # a bad map: one line before any store is touched
    stores = find_stores(data_loc)
    if not stores:
        fail(f"{data} holds no shard stores (*.zarr); run topotraj ingest first")
    runner = make_engine(engine, workers, ray_address)
    jobs = [Job(label_job, (p, map_path, keyframe_spacing, include_current), label=str(p)) for p in stores]
    with make_progress() as bars:
        results = run_jobs(runner, jobs, recording_bars(bars))
    for path, n in zip(stores, results):
        if not isinstance(n, StoreFailure):
            console.print(f"{path.name}: {n} samples labelled against {map_path.name}")
    report_failures(results, "labelled in", str(data))
    if sum(n for n in results if isinstance(n, int)) == 0:
        from topotraj.toolkit.shards.store import ShardStore
        from topotraj.toolkit.verdict import require_samples

        from ._common import store_samples

        require_samples(data, [store_samples(ShardStore(p)) for p in stores], "label")
