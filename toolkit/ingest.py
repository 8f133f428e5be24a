"""Ingest: one recording (+ optionally a map) → one shard store. Pure orchestration over the stages.

recording ──sources──▶ pose track ──labels──▶ keyframes, samples ──shards──▶ <name>.zarr
"""

from __future__ import annotations

import hashlib
import json
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, cast

import numpy as np
import zarr

from .bev import quantize, rasterize
from .engine.base import Engine, Job, JobLost
from .errors import SourceError, StoreError, TopotrajError
from .files import writing
from .grid import PAPER_GRID, BevGrid
from .labels.keyframes import select_keyframes
from .labels.labelling import keyframe_arrays, label_track
from .labels.samples import LabelParams
from .maps.io import load_map, map_attrs  # noqa: F401  (load_map: also part of this module's API)
from .maps.topomap import TopoMap
from .progress import Progress
from .shards import layout
from .shards.label_writer import write_labels
from .shards.remote import RemotePath, check_bucket, parse_location
from .shards.store import (
    array_for_write,
    begin_store,
    create_array,
    discard_partial,
    finish_store,
    has_metadata,
    is_complete,
    open_group,
    partial_path,
    recover_store,
    store_lock,
    store_path,
    write_arrays,
)
from .sources import Recording, SourceOptions, open_recording
from .sources.facts import recording_facts
from .sources.sync import DEFAULT_MAX_GAP_NS, scan_aligned
from .track import NONFINITE_NOTE, PoseTrack
from .verdict import Verdict, store_facts, verdict
from .version import TOOL_VERSION


@dataclass
class IngestOptions:
    grid: BevGrid = PAPER_GRID
    labels: LabelParams = field(default_factory=LabelParams)
    overwrite: bool = False
    lidar: bool = True  # rasterise the LiDAR into ``bev`` when the recording has one
    source_options: SourceOptions = field(default_factory=SourceOptions)

    def __post_init__(self) -> None:
        self.source_options = SourceOptions.coerce(self.source_options)


@dataclass
class IngestResult:
    source: str
    store: Any  # Path, or a RemotePath for a store on object storage
    samples: int
    skipped: bool
    stats: dict
    verdict: dict | None = None  # usable for training, and why not (toolkit/verdict.py, Verdict.to_dict)


def _stores_attrs(
    track: PoseTrack, info, options: IngestOptions, topomap: TopoMap | None, stats: dict, source_path: Path
) -> dict:
    return {
        "tool_version": TOOL_VERSION,
        "grid": options.grid.to_dict(),
        "label_params": options.labels.to_dict(),
        "crs": track.crs,
        "heading_source": track.heading_source,
        "source": {
            "path": str(source_path),
            "name": info.name,
            "kind": info.kind,
            "files": info.files,
            "notes": info.notes,
            "options": options.source_options.to_dict(),
        },
        "map": map_attrs(topomap),
        "labelled": topomap is not None,
        "stats": stats,
    }


def track_arrays(track: PoseTrack, keyframes: np.ndarray) -> dict[str, np.ndarray]:
    latlon = track.latlon if track.latlon is not None else np.full((len(track), 2), np.nan)
    assert track.frame_index is not None  # PoseTrack fills it in __post_init__
    return {
        "track/t_ns": track.t_ns,
        "track/pose": track.poses,
        "track/latlon": latlon,
        "track/frame_index": track.frame_index,
        **keyframe_arrays(track, keyframes),
    }


def scan_aligned_track(rec, max_gap_ns: int = DEFAULT_MAX_GAP_NS) -> tuple[PoseTrack, np.ndarray]:
    """A pose track without the LiDAR's gaps and the scan of each of its frames (N,), -1 where none.

    The recording's own pairing when it has one (KITTI synced drives: every OXTS frame, paired with the
    scan of its file number), else poses interpolated to each scan stamp and, inside gaps of the LiDAR,
    at nominal scan times (:func:`~topotraj.toolkit.sources.sync.scan_aligned`).
    """
    pair = getattr(rec, "scan_pose_track", None)
    if pair is not None:
        return pair()
    track, scans, notes = scan_aligned(rec.pose_track(), rec.scan_times_ns(), max_gap_ns)
    rec.info.notes.update(notes)
    return track, scans


def scan_arrays(track: PoseTrack, keyframes: np.ndarray, scans: np.ndarray, scan_t: np.ndarray) -> dict[str, np.ndarray]:
    """``keyframes/scan_index`` (K,), -1 for a keyframe without a scan, and ``keyframes/scan_dt_ns`` (K,),
    scan minus keyframe time (0 where there is no scan)."""
    idx = scans[keyframes]
    has = idx >= 0
    dt = np.zeros(len(keyframes), np.int64)
    dt[has] = scan_t[idx[has]] - track.t_ns[keyframes[has]]
    return {"keyframes/scan_index": idx, "keyframes/scan_dt_ns": dt}


def _count_without_scan(has_scan: np.ndarray, stats: dict, notes: dict) -> None:
    """``stats.keyframes_without_scan`` and, where there are any, a recording note on them."""
    stats["keyframes_without_scan"] = missing = int(np.count_nonzero(~has_scan))
    if missing:
        notes["keyframes_without_scan"] = (
            f"{missing} of {len(has_scan)} keyframes have no LiDAR scan: their BEV row is zero, keyframes/scan_index "
            "is -1 and they are no sample (they stay past and future of others)"
        )


def _check_track(source_path: Path, rec, track: PoseTrack, scans: np.ndarray | None) -> None:
    """Refuse a recording with fewer than two usable frames (with a LiDAR: frames with a scan), naming
    non-overlapping scan and pose clocks where that is why; note the non-finite poses dropped."""
    usable = len(track) if scans is None else int(np.count_nonzero(scans >= 0))
    if len(track) < 2 or usable < 2:
        if scans is not None and getattr(rec, "scan_pose_track", None) is None:
            from .sources.ros.summary import clock_mismatch

            scan_t, pose_t = rec.scan_times_ns(), rec.pose_track().t_ns
            span = (int(scan_t.min()), int(scan_t.max())) if len(scan_t) else None
            clocks = clock_mismatch(span, (int(pose_t[0]), int(pose_t[-1]))) if span else None
            if clocks:
                raise SourceError(
                    f"{source_path}: {clocks}; pass --time-source log to time scans and poses by the recording's log "
                    "time, or record the LiDAR and the poses on one clock (use_sim_time for every node or for none), "
                    "or pass --pose-topic with a pose topic stamped on the LiDAR's clock"
                )
        what = "usable poses" if scans is None else "scans with a pose"
        raise StoreError(f"{source_path}: only {min(usable, len(track))} {what}; nothing to ingest")
    if NONFINITE_NOTE in track.meta:
        rec.info.notes.setdefault(NONFINITE_NOTE, track.meta[NONFINITE_NOTE])


def _resume_key(source_path: Path, options: IngestOptions, topomap: TopoMap | None) -> str:
    """What a partial store must have been started with to be resumed."""
    blob = json.dumps(
        {
            "source": str(source_path if isinstance(source_path, RemotePath) else source_path.resolve()),
            "grid": options.grid.to_dict(),
            "labels": options.labels.to_dict(),
            "map": None if topomap is None else topomap.meta.get("sha256"),
            "src": options.source_options.to_dict(),
            "lidar": options.lidar,
            "tool": TOOL_VERSION,
        },
        sort_keys=True,
        default=str,
    )
    return hashlib.sha256(blob.encode()).hexdigest()


def _partial_attrs(part: Any) -> dict[str, Any]:
    """The attributes of the partial store ``part`` (JSON written by ingest or label); {} when it is
    missing or unreadable."""
    if not has_metadata(part):
        return {}
    try:
        return dict(open_group(part, mode="r").attrs)
    except Exception:
        return {}


def _resume_info(attrs: dict[str, Any]) -> dict[str, Any]:
    """The ``resume`` record of a partial store: {key, bev_done}; {} when there is none (a partial left
    by ``topotraj label`` or a finished one has ``resume: null``)."""
    resume = attrs.get("resume") or {}
    return resume if isinstance(resume, dict) else {}


def _open_resumable(final: Any, key: str):
    """(group, BEV rows already written) of a partial store started with the same ``key``, or None."""
    part = partial_path(final)
    resume = _resume_info(_partial_attrs(part))
    if resume.get("key") != key:
        return None
    try:
        g = open_group(part, mode="r+")
    except Exception:
        return None
    return g, int(resume.get("bev_done", 0))


def _settle_partial(final: Any) -> int:
    """After an ingest into ``final`` failed or was interrupted: keep its partial store when a rerun can
    use it (BEV rows to resume from, or a finished store whose rename was cut off), else remove it.
    Returns the BEV rows kept (0: nothing was kept)."""
    done = int(_resume_info(_partial_attrs(partial_path(final))).get("bev_done", 0))
    if done == 0:
        discard_partial(final)
    return done


def write_bev(group, rec, scan_index: np.ndarray, start: int, options: IngestOptions, progress: Progress | None) -> None:
    """Rasterise the scans of every keyframe from row ``start`` on, one shard (64 rows) at a time,
    recording progress after each shard so a killed ingest resumes where it stopped. A keyframe
    without a scan (``scan_index`` −1) gets an all-zero row.

    Compressing and writing a shard runs in a background thread while the next one is rasterised
    (Blosc releases the GIL), so the two overlap on a multi-core machine.
    """
    arr = array_for_write(group, "bev")
    total = len(scan_index)
    step = layout.SAMPLES_PER_SHARD
    start = (start // step) * step

    def store(a: int, b: int, block: np.ndarray) -> None:
        arr[a:b] = block
        group.attrs["resume"] = {**dict(group.attrs).get("resume", {}), "bev_done": b}

    with ThreadPoolExecutor(max_workers=1, thread_name_prefix="bev-writer") as writer:
        pending = None
        for a in range(start, total, step):
            b = min(a + step, total)
            block = np.empty((b - a, 3, *options.grid.shape), np.uint8)
            idx = scan_index[a:b]
            rows = np.flatnonzero(idx >= 0)
            block[idx < 0] = 0
            for j, scan in zip(rows, rec.read_scans(idx[rows]), strict=True):
                block[j] = quantize(rasterize(scan.points, options.grid))  # sources give intensity in [0, 1]
            if pending is not None:
                pending.result()  # one shard in flight at most; re-raises a failed write
            pending = writer.submit(store, a, b, block)
            if progress is not None:
                progress("bev", b, total)
        if pending is not None:
            pending.result()


def ingest_recording(
    source_path: Path | str | RemotePath,
    out_dir: Any,
    topomap: TopoMap | None = None,
    options: IngestOptions | None = None,
    progress: Progress | None = None,
    name: str | None = None,
) -> IngestResult:
    """Read one recording, rasterise its LiDAR (when it has one), label it against ``topomap`` (when
    given) and write its store.

    A complete store of the same name is skipped unless ``options.overwrite``. The store is built
    under a temporary name; a run that fails or is interrupted after rasterising BEV shards leaves that
    partial store behind (and says so in its error), and the next run with the same inputs resumes its
    BEV where it stopped, then renames it into place. A partial with nothing to resume is removed (a
    SIGKILL leaves it, and the next run discards or resumes it).
    """
    options = options or IngestOptions()
    source: Path = parse_location(source_path)  # or a RemotePath (s3://...): named and hashed by its URL alone
    rec = open_recording(source, options.source_options)
    name = name or rec.info.name
    final = store_path(parse_location(out_dir), name)
    with writing(str(final), only_write_errors=True):  # a full disk or read-only -o: one line naming the store
        return _ingest_into(final, source, rec, topomap, options, progress)


def _ingest_into(
    final: Any, source_path: Path, rec: Recording, topomap: TopoMap | None, options: IngestOptions, progress: Progress | None
) -> IngestResult:
    with store_lock(final):  # two ingests into one -o: the second stops at once
        recover_store(final)
        if is_complete(final) and not options.overwrite:
            return IngestResult(str(source_path), final, int(_count(final)), True, {}, _store_verdict(final))
        lidar = options.lidar and rec.has_lidar
        if lidar:
            track, scans = scan_aligned_track(rec)
        else:
            track, scans = rec.pose_track(), None
        _check_track(source_path, rec, track, scans)
        keyframes = select_keyframes(track.xy, options.labels.keyframe_spacing_m)
        stats: dict = {"frames": len(track), "keyframes": int(len(keyframes)), "bev": bool(lidar)}
        arrays = track_arrays(track, keyframes)
        has_scan = None
        if lidar:
            assert scans is not None  # scan_aligned_track ran
            arrays.update(scan_arrays(track, keyframes, scans, rec.scan_times_ns()))
            has_scan = arrays["keyframes/scan_index"] >= 0
            _count_without_scan(has_scan, stats, rec.info.notes)
        labels = None
        if topomap is not None:
            labels = label_track(track, topomap, options.labels, str(source_path), keyframe_ok=has_scan)
            stats.update(labels.stats)
        key = _resume_key(source_path, options, topomap)
        try:
            resumed = _open_resumable(final, key) if lidar else None
            if resumed is not None:
                group, bev_done = resumed
                stats["resumed_at_keyframe"] = bev_done
            else:
                group, bev_done = begin_store(final, overwrite=True), 0
                specs = layout.specs_by_name(options.grid, options.labels)
                write_arrays(group, specs, arrays)
                if labels is not None:
                    write_labels(group, specs, labels, options.grid, options.labels, progress)
                if lidar:
                    create_array(group, specs["bev"], len(keyframes))
                group.attrs["resume"] = {"key": key, "bev_done": 0}  # from here on a rerun resumes
            if lidar:
                write_bev(group, rec, arrays["keyframes/scan_index"], bev_done, options, progress)
            attrs = _stores_attrs(track, rec.info, options, topomap, stats, source_path)
            attrs["resume"] = None
            finish_store(group, final, attrs)
        except BaseException as e:
            kept = _settle_partial(final)
            if kept and isinstance(e, TopotrajError):
                e.args = (
                    f"{e}; the {kept} keyframes of BEV rasterised so far are kept in {partial_path(final).name}, "
                    "and rerunning the same ingest resumes there",
                )
            raise
        try:
            found = recording_facts(
                rec,
                params=options.labels,
                lidar=options.lidar,
                track=track,
                keyframes=len(keyframes),
                labelled=topomap is not None,
                samples=int(stats.get("samples", 0)) if labels is not None else None,
                drops=stats,
            )
            judged = verdict(found)
        except RECORDING_ERRORS as e:  # the store is complete; only its verdict could not be formed
            judged = Verdict(False, [f"it could not be judged ({e})"])
        return IngestResult(str(source_path), final, int(stats.get("samples", 0)), False, stats, judged.to_dict())


def _store_verdict(path: Any) -> dict | None:
    """The verdict on a complete store from its attributes (a skipped store: its recording is not read)."""
    try:
        g = open_group(path, mode="r")
        return verdict(store_facts(dict(g.attrs), _count(path))).to_dict()
    except Exception:  # the verdict is a summary: a store that cannot be read says so when it is used
        return None


def failure_verdict(source: Path | str, options: IngestOptions, error: str) -> dict:
    """The verdict on a recording whose ingest failed: the facts of the recording where it opens (no pose
    source, no LiDAR, raw packets, clocks…), the error itself where none of them explains it."""
    try:
        rec = open_recording(source, options.source_options)
        found = recording_facts(rec, params=options.labels, lidar=options.lidar, error=error)
    except Exception:  # the ingest error is reported already; a recording too broken to judge is judged by it
        return Verdict(False, [error]).to_dict()
    return verdict(found).to_dict()


def _count(path: Any) -> int:
    g = open_group(path, mode="r")
    return int(cast(zarr.Array, g["t_ns"]).shape[0]) if "t_ns" in g else 0


@dataclass
class IngestFailure:
    source: str
    message: str
    verdict: dict | None = None


RECORDING_ERRORS = (TopotrajError, OSError)
"""What fails one recording of a batch, not the batch: bad input, and files that cannot be read or written."""


def _check_sources(sources: list[Path], options: IngestOptions) -> list[IngestFailure | None]:
    """Per source, why it is left out of the batch (it cannot be opened, or an earlier source takes its
    store name), or None. Opens each source, writes nothing."""
    taken: dict[str, Path] = {}
    out: list[IngestFailure | None] = []
    for s in sources:
        try:
            name = open_recording(s, options.source_options).info.name
        except RECORDING_ERRORS as e:
            out.append(IngestFailure(str(s), str(e), Verdict(False, [str(e)]).to_dict()))
            continue
        if name in taken:
            out.append(
                IngestFailure(
                    str(s), f"{taken[name]} and {s} would both be stored as {name}.zarr; ingest them into different -o folders"
                )
            )
        else:
            taken[name] = s
            out.append(None)
    return out


def _ingest_one(source, out_dir, topomap, options, sink) -> IngestResult | IngestFailure:
    """One recording; its errors come back as values so a batch goes on. ``sink(source, stage, done,
    total)`` receives progress: a callback in this process, or a queue's ``put`` wrapper in a worker."""

    def report(stage: str, done: int, total: int) -> None:
        if sink is not None:
            sink(str(source), stage, done, total)

    try:
        return ingest_recording(source, out_dir, topomap, options, report)
    except RECORDING_ERRORS as e:
        return IngestFailure(str(source), str(e), failure_verdict(source, options, str(e)))


INGEST_BASE_BYTES = 320 * 1024**2
"""Memory one ingest needs whatever the recording's length: the imports (~110 MB), one 64-keyframe BEV block
being rasterised and one being written (2 × 23 MB), scan buffers and headroom (docs/benchmarks.md, Ingest memory:
peaks of 150–184 MB for 1–20 km drives)."""

INGEST_BYTES_PER_SCAN = 4 * 1024
"""What an ingest's memory grows by per scan (frame) of the recording: pose track, scan index and per-sample
geometry; measured ~1.5 MB per km (~1.3 KB per 10 Hz frame, docs/benchmarks.md), taken at 3× for headroom."""


def job_memory_bytes(scans: int) -> int:
    """Memory to reserve for ingesting a recording of ``scans`` scans (frames): base + scans × per scan."""
    return INGEST_BASE_BYTES + max(int(scans), 0) * INGEST_BYTES_PER_SCAN


def _scan_count(source: Path, options: IngestOptions) -> int:
    """Scans (or pose frames, without a LiDAR) of a recording; 0 where it cannot be told cheaply."""
    try:
        rec = open_recording(source, options.source_options)
        lidar = getattr(rec, "lidar_topic", None)  # a ROS recording: its LiDAR's message count, from the summary
        if options.lidar and lidar is not None:
            return int(rec.topics[lidar].count)  # type: ignore[attr-defined]
        return len(rec.scan_times_ns()) if rec.has_lidar and options.lidar else len(rec.pose_track())
    except Exception:  # sizing only: the ingest itself reports what is wrong with the recording
        return 0


def _ingest_job(source, out_dir, topomap, options, sink) -> IngestResult | IngestFailure:
    """Engine job: :func:`_ingest_one` (top level, so process and Ray workers can unpickle it)."""
    return _ingest_one(source, out_dir, topomap, options, sink)


def ingest_many(
    sources: list[Path],
    out_dir: Any,
    maps: list[TopoMap | None],
    options: IngestOptions,
    workers: int = 1,
    progress: Callable[[str, str, int, int], None] | None = None,
    engine: Engine | None = None,
    done: Callable[[IngestResult | IngestFailure], None] | None = None,
) -> list[IngestResult | IngestFailure]:
    """Ingest recordings on ``engine`` (default: ``workers`` processes of this machine, in this process
    when 1); one result per source, in order.

    ``maps`` holds one map per source (or None for unlabelled ingest). A recording that cannot be
    opened, takes the store name of an earlier one, fails, or is lost by the engine becomes an
    :class:`IngestFailure` and the others go on. ``progress(source, stage, done, total)`` is called in
    this process as workers advance, ``done(result)`` as each recording ends. Interrupting or killing
    this process ends its workers.
    """
    from .engine.process import ProcessEngine

    engine = engine or ProcessEngine(workers)
    out_dir = parse_location(out_dir)
    if isinstance(out_dir, RemotePath):
        check_bucket(out_dir)  # an unreachable endpoint, a missing bucket, refused credentials: one line, nothing written
    checked = _check_sources(sources, options)
    todo = [i for i, r in enumerate(checked) if r is None]
    sized = engine.name == "ray"  # only Ray schedules by memory; sizing opens each recording once more
    jobs = [
        Job(
            _ingest_job,
            (sources[i], out_dir, maps[i], options),
            label=str(sources[i]),
            memory_bytes=job_memory_bytes(_scan_count(sources[i], options)) if sized else None,
        )
        for i in todo
    ]

    def finished(_: int, result: Any) -> None:
        if done is not None:
            done(_as_outcome(result))

    outcomes = [_as_outcome(r) for r in engine.run(jobs, progress, finished)]
    ingested = dict(zip(todo, outcomes))
    return [ingested[i] if r is None else r for i, r in enumerate(checked)]


def _as_outcome(result: Any) -> IngestResult | IngestFailure:
    """An engine's result as an ingest outcome (a job the engine lost becomes a failure)."""
    if isinstance(result, JobLost):
        return IngestFailure(result.label, f"{result.label}: {result.message}")
    return result
