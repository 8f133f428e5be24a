"""``topotraj inspect PATH``: what a store, a map or a recording holds, and whether it is valid."""

from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING, List, Optional

import typer
from rich.markup import escape
from rich.table import Table

from topotraj.schemas import errors as schema_errors
from topotraj.toolkit.errors import StoreError
from topotraj.toolkit.shards.remote import RemotePath

from ._common import console, err_console, fail, user_errors
from .storage import location, storage_option_flag

if TYPE_CHECKING:  # numpy, zarr and the readers are imported by the functions that use them
    import numpy as np

    from topotraj.toolkit.shards.store import ShardStore


def _span(t_ns: np.ndarray) -> str:
    import numpy as np

    if len(t_ns) == 0:
        return "empty"
    start = str(np.datetime64(int(t_ns[0]), "ns"))[:23]
    return f"{start} + {(t_ns[-1] - t_ns[0]) / 1e9:.1f} s"


def verify_problems(path: Path) -> bool:
    """``--verify``: read every chunk of every array; one red line per problem. True when intact."""
    from topotraj.toolkit.shards.verify import verify_store

    problems = verify_store(path)
    for p in problems:
        console.print(f"[red]verify:[/] {escape(f'{path}: {p}')}", soft_wrap=True)
    if not problems:
        console.print(f"verify: {escape(str(path))}: every chunk of every array read back intact")
    return not problems


def _integrity(store: ShardStore) -> str:
    from topotraj.toolkit.shards.verify import has_checksums

    if all(has_checksums(store.array(n).zarr_array) for n in store.names()) and store.checked:
        return "crc32c on every chunk and shard index; every chunk stored"
    return "[yellow]no chunk checksums[/] (written before topotraj checked them; still readable — re-ingest to add them)"


def _store_verdict(attrs: dict, samples: int) -> str:
    """ "usable for training: yes" or "… no, because …" from a store's attributes."""
    from topotraj.toolkit.verdict import store_facts, verdict

    return verdict(store_facts(attrs, samples)).line()


def inspect_store(path: Path) -> bool:
    from topotraj.toolkit.shards.store import ShardStore

    store = ShardStore(path)
    for note in store.notes:
        console.print(f"[yellow]note:[/] {escape(note)}")
    a = store.attrs
    problems = schema_errors("shard", a)
    t = Table(title=f"store {store.path}", show_header=False)
    t.add_column("field", style="bold")
    t.add_column("value")
    stats = a.get("stats", {})
    t.add_row("schema", f"{a['schema']['name']} v{a['schema']['version']} — " + ("valid" if not problems else "[red]INVALID[/]"))
    t.add_row("source", escape(f"{a['source']['kind']}: {a['source']['path']}"))
    t.add_row("time span", _span(store.read("track/t_ns")))
    t.add_row(
        "frames / keyframes / samples",
        f"{stats.get('frames')} / {stats.get('keyframes')} / {len(store) if a.get('labelled') else 'not labelled'}",
    )
    t.add_row("crs, heading", f"{a['crs']}, {a['heading_source']}")
    g = a["grid"]
    t.add_row(
        "grid",
        f"x [{g['x_min_m']}, {g['x_max_m']}] y [{g['y_min_m']}, {g['y_max_m']}] z [{g['z_min_m']}, {g['z_max_m']}] m, cell {g['cell_m']} m",
    )
    if a.get("map"):
        m = a["map"]
        t.add_row("map", escape(f"{m['path']} ({m['vertices']} vertices, {m['crs']}, sha256 {m['sha256'][:12]}…)"))
        if "route_distance_median_m" in stats:
            t.add_row(
                "route match",
                f"median {stats['route_distance_median_m']:.2f} m, max {stats['route_distance_max_m']:.2f} m, {stats.get('route_far_matches', 0)} > 5 m",
            )
    t.add_row("LiDAR BEV", "yes" if store.has_bev else "no")
    t.add_row("training", escape(_store_verdict(a, len(store) if a.get("labelled") else 0)))
    t.add_row("integrity", _integrity(store))
    t.add_row("notes", escape(json.dumps(a["source"].get("notes", {}))))
    t.add_row("tool version", a.get("tool_version", "?"))
    console.print(t)
    arrays = Table(title="arrays")
    for col in ("name", "shape", "dtype", "chunks", "shards"):
        arrays.add_column(col)
    for name in store.names():
        arr = store.array(name)
        arrays.add_row(name, str(arr.shape), str(arr.dtype), str(arr.chunks), str(arr.shards))
    console.print(arrays)
    for p in problems:
        console.print(f"[red]schema:[/] {escape(p)}")
    return not problems


def inspect_map(path: Path) -> bool:
    from topotraj.toolkit.maps._common import parse_json
    from topotraj.toolkit.maps.io import read_map

    doc = parse_json(path.read_bytes(), path, "rebuild it with topotraj build-map")
    problems = schema_errors("map", doc)
    m = read_map(path)
    lat0, lon0, lat1, lon1 = m.bbox_latlon()
    console.print(
        f"map {escape(str(path))}: {len(m)} vertices over {m.length_m / 1000:.3f} km, {m.crs}, spacing ≤ {m.spacing_m} m; "
        f"lat {lat0:.6f}…{lat1:.6f}, lon {lon0:.6f}…{lon1:.6f}; from "
        + escape(", ".join(f"{s['path']} ({s['format']})" for s in m.sources))
        + (" — valid" if not problems else " — [red]INVALID[/]")
    )
    for p in problems:
        console.print(f"[red]schema:[/] {escape(p)}")
    return not problems


def _when(t_ns: int | None) -> str:
    """ "2015-05-21 19:11:38.039 (1432235498.039089918 s)"; "-" for none."""
    import numpy as np

    if t_ns is None:
        return "-"
    return f"{str(np.datetime64(int(t_ns), 'ns')).replace('T', ' ')[:23]} ({int(t_ns) // 10**9}.{int(t_ns) % 10**9:09d} s)"


def _size(n: int) -> str:
    for unit in ("B", "KiB", "MiB", "GiB"):
        if n < 1024 or unit == "GiB":
            return f"{n} B" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1024  # type: ignore[assignment]
    return f"{n} B"  # pragma: no cover - the loop returns


def _header(rows: list[tuple[str, str]]) -> None:
    """The key: value block at the top of a recording's summary (as ``ros2 bag info`` / ``mcap info``)."""
    width = max(len(k) for k, _ in rows) + 1
    for key, value in rows:
        console.print(escape(f"{key + ':':<{width}} {value}"), soft_wrap=True, highlight=False)


def print_verdict(v: dict, name: str | None = None) -> None:
    """The verdict line (green yes, red no) of a recording; ``name`` prefixes it (ingest: one per recording)."""
    from topotraj.toolkit.verdict import Verdict

    line = Verdict(**v).line()
    style = "green" if v["usable"] else "red"
    head = f"{name}: " if name else ""
    console.print(f"[bold {style}]{escape(head + line)}[/]", soft_wrap=True, highlight=False)


def inspect_recording(path: Path, as_json: bool = False, lidar_model: str | None = None) -> bool:
    """Print what a recording holds and the training verdict; False (exit 1) where part of it is lost (a
    cut-off or corrupt MCAP). ``as_json``: the summary as one JSON object instead."""
    import numpy as np

    from topotraj.toolkit.sources import SourceOptions, open_recording
    from topotraj.toolkit.sources.facts import recording_facts
    from topotraj.toolkit.verdict import verdict

    rec = open_recording(path, SourceOptions(salvage=True))  # shown as far as it is readable
    if rec.info.kind.startswith(("mcap", "rosbag")):
        return inspect_ros(path, as_json, lidar_model)
    track = rec.pose_track()
    scans = rec.scan_times_ns()
    found = verdict(recording_facts(rec, track=track)).to_dict()
    first = next(rec.read_scans(np.array([0]))) if len(scans) else None
    if as_json:
        blob = {
            "path": str(path),
            "format": rec.info.kind,
            "poses": len(track),
            **({"start_ns": int(track.t_ns[0]), "end_ns": int(track.t_ns[-1])} if len(track) else {}),
            "crs": track.crs,
            "heading_source": track.heading_source,
            "scans": len(scans),
            "first_scan_points": None if first is None else len(first.points),
            "notes": rec.info.notes,
            "verdict": found,
        }
        typer.echo(json.dumps(blob, indent=2, default=str))
        return True
    size = sum(int(f.get("bytes", 0)) for f in rec.info.files)
    _header(
        [
            ("path", str(path)),
            ("format", rec.info.kind),
            ("duration", f"{(track.t_ns[-1] - track.t_ns[0]) / 1e9:.1f} s" if len(track) else "-"),
            ("start", _when(int(track.t_ns[0]) if len(track) else None)),
            ("end", _when(int(track.t_ns[-1]) if len(track) else None)),
            ("size", f"{_size(size)} in {len(rec.info.files)} files" if size else "-"),
        ]
    )
    console.print(
        f"recording {escape(str(path))} ({rec.info.kind}): {len(track)} poses, {_span(track.t_ns)}, {track.crs}, "
        f"heading from {track.heading_source}; {len(scans)} LiDAR scans"
    )
    if first is not None:
        console.print(f"first scan: {len(first.points)} points (ego frame x, y, z, intensity)")
    console.print(escape(json.dumps(rec.info.notes)))
    print_verdict(found)
    return True


def _seconds(value: float | None, digits: int) -> str:
    """A duration in seconds, or "-" where there is none (a topic without messages)."""
    return "-" if value is None else f"{value:.{digits}f}"


def _ros_title(info: dict, name: str) -> str:
    """ "mcap-ros2 x.mcap: 11 messages over 1.0 s", "… 0 messages, no topics" for a file without any."""
    head = f"{info['format']} {name}: {info['message_count']} messages"
    if not info["topics"]:
        return head + ", no topics"
    return head + ("" if info["duration_s"] is None else f" over {info['duration_s']:.1f} s")


def _ros_notes(info: dict) -> list[str]:
    """One line each for how the recording was read and what ingest chose (from the summary's notes)."""
    notes = info.get("notes", {})
    lines = [f"index: {notes['index']}"] if notes.get("index") else []
    if notes.get("damage"):
        lost = " — ingest refuses it; --salvage ingests the complete messages" if notes.get("salvaged") else ""
        lines.append(f"damaged: {notes['damage']}{lost}")
    lines += [f"{role}: {text}" for role, text in notes.get("topic_choices", {}).items()]
    lines += [f"{key}: {notes[key]}" for key in ("metadata", "counts", "clocks", "packets") if notes.get(key)]
    intensity = (info.get("scan") or {}).get("intensity") or {}
    if intensity.get("scale"):
        lines.append(f"intensity: {intensity['scale']}")
    return lines


USE_NAMES = {"lidar": "LiDAR", "pose": "poses", "imu": "IMU (heading)", "tf": "tf (poses)", "tf_static": "tf_static (extrinsics)"}
"""The summary's ``uses`` keys as the topic table names them."""


def topic_uses(info: dict) -> dict[str, str]:
    """Topic → what ingest would use it for (LiDAR, poses, IMU, tf, tf_static) or why it is unused."""
    from topotraj.toolkit.verdict import LASERSCAN, raw_packet_reason

    out: dict[str, list[str]] = {}
    for key, topic in info["uses"].items():
        if topic and not (key == "tf" and info["uses"].get("pose") == topic):
            out.setdefault(topic, []).append(USE_NAMES[key])
    uses = {t: ", ".join(v) for t, v in out.items()}
    for t in info["topics"]:
        if t["topic"] in uses:
            continue
        packets = raw_packet_reason(t["type"] or "")
        if packets:
            uses[t["topic"]] = "unused: raw packets, " + packets.split("; ")[-1]
        elif t["type"] == LASERSCAN:
            uses[t["topic"]] = "unused: a 2-D laser scan"
        else:
            uses[t["topic"]] = "unused"
    return uses


def _scan_line(scan: dict) -> str:
    """The LiDAR in one line: topic, scans, layout of the first one, points kept, extrinsics, extent."""
    if scan.get("topic") is None or "error" in scan and "fields" not in scan:
        return "none — " + str(scan.get("error", "no LiDAR topic"))
    parts = [f"{scan['topic']}: {scan['count']} scans" + (f" over {scan['duration_s']:.1f} s" if scan.get("duration_s") else "")]
    if "fields" in scan:
        parts.append(
            f"first: frame {scan['frame_id']}, {scan['height']}×{scan['width']}, point_step {scan['point_step']}, "
            f"fields {' '.join(f['name'] + ':' + f['datatype'] for f in scan['fields'])}; "
            f"{scan['points_in_message']} points, {scan['points_kept']} kept"
        )
        ext = scan.get("extrinsics") or {}
        if ext:
            parts.append(
                f"extrinsics {ext.get('applied', ext.get('source'))}, vehicle frame {ext.get('vehicle_frame')}, "
                f"z shift {ext.get('z_shift_m')} m"
            )
        box = scan.get("ego_extent_m")
        if box:
            parts.append(f"ego extent min {box['min']} max {box['max']} m")
    if scan.get("error"):
        parts.append(f"error: {scan['error']}")
    return "; ".join(parts)


def _pose_line(pose: dict) -> str:
    if pose.get("topic") is None:
        return "none — " + str(pose.get("error", ""))
    return (
        f"{pose['topic']} ({pose['kind']}): {pose['count']} poses over {pose['duration_s']:.1f} s, {pose['crs']}, "
        f"heading from {pose['heading_source']}, vehicle frame {pose['vehicle_frame']}"
    )


def inspect_ros(path: Path, as_json: bool = False, lidar_model: str | None = None) -> bool:
    """An MCAP file or ROS bag: a header (path, format, duration, start, end, size), the table of topics
    (type, count, rate, what ingest uses it for), how it was read, the LiDAR and the pose, and the verdict."""
    from topotraj.toolkit.sources.ros.summary import summarize_recording

    info = summarize_recording(path, salvage=True, lidar_model=lidar_model)
    if as_json:
        typer.echo(json.dumps(info, indent=2, default=str))
        return not info["notes"].get("salvaged")
    _header(
        [
            ("path", str(path)),
            ("format", info["format"]),
            ("duration", "-" if info["duration_s"] is None else f"{info['duration_s']:.3f} s"),
            ("start", _when(info["start_ns"])),
            ("end", _when(info["end_ns"])),
            ("size", f"{_size(info['size_bytes'])} in {len(info['files'])} files"),
            ("messages", str(info["message_count"])),
        ]
    )
    t = Table(title=escape(_ros_title(info, path.name)))
    for col in ("topic", "type", "count", "rate (Hz)", "span (s)", "ingest uses it for"):
        t.add_column(col)
    uses = topic_uses(info)
    for topic in info["topics"]:
        rate = topic.get("rate_hz")
        t.add_row(
            escape(topic["topic"]),
            escape(topic["type"] or "no schema"),
            str(topic["count"]),
            "-" if rate is None else f"{rate:.1f}",
            _seconds(topic["duration_s"], 2),
            escape(uses.get(topic["topic"], "")),
        )
    for topic, skipped in (info["notes"].get("skipped_topics") or {}).items():
        t.add_row(escape(topic), escape(skipped["type"]), str(skipped["count"]), "-", "-", "skipped: definition unreadable")
    console.print(t)
    for line in _ros_notes(info):
        console.print(escape(line), soft_wrap=True)  # one line each, however long
    for skipped in (info["notes"].get("skipped_topics") or {}).values():
        console.print(escape(f"skipped: {skipped['reason']}"), soft_wrap=True)
    console.print(f"[bold]scan:[/] {escape(_scan_line(info['scan']))}", soft_wrap=True, highlight=False)
    console.print(f"[bold]pose:[/] {escape(_pose_line(info['pose']))}", soft_wrap=True, highlight=False)
    print_verdict(info["verdict"])
    return not info["notes"].get("salvaged")


def is_run_folder(path: Path) -> bool:
    return path.is_dir() and ((path / "run.json").is_file() or (path / "checkpoints").is_dir())


def inspect_run(path: Path, verify: bool) -> bool:
    """A run folder of ``topotraj train``: what it holds; with ``verify``, one verdict per file."""
    from topotraj.models.training.verify import verify_run

    try:
        meta = json.loads((path / "run.json").read_text())
        meta = meta if isinstance(meta, dict) else {}
    except (OSError, ValueError):  # missing or damaged: --verify says which
        meta = {}
    console.print(
        escape(f"run {path}: model {meta.get('model', '?')} ({meta.get('profile', '?')} profile), ")
        + escape(
            f"{len(meta.get('stores', []))} training stores, {meta.get('samples', '?')} samples, world size {meta.get('world_size', '?')}"
        )
    )
    if not verify:
        console.print("pass --verify to read every checkpoint back and check its checksums", soft_wrap=True)
        return True
    verdicts = verify_run(path)
    for v in verdicts:
        style = "" if v.ok else "[red]"
        console.print(f"{style}verify:{'[/]' if style else ''} {escape(f'{v.path.relative_to(path)}: {v.text}')}", soft_wrap=True)
    return all(v.ok for v in verdicts)


def write_preview(store_path: Path, out: Path, count: int) -> Path:
    """A PNG of ``count`` samples spread over the store: BEV, route (blue), ground truth (red), past (grey)."""
    import numpy as np

    from topotraj.toolkit.eval.render import mosaic, sample_panel, write_png
    from topotraj.toolkit.grid import BevGrid
    from topotraj.toolkit.shards.store import ShardStore

    store = ShardStore(store_path)
    if not store.attrs.get("labelled") and not store.has_bev:
        fail(f"{store_path} has neither labels nor a BEV to draw; ingest it with --map or from a LiDAR recording")
    grid = BevGrid.from_dict(store.attrs["grid"])
    labelled = bool(store.attrs.get("labelled"))
    n = len(store) if labelled else int(store.array("bev").shape[0])
    rows = np.unique(np.linspace(0, n - 1, min(count, n)).astype(int))
    panels = []
    empty = np.full((0, 2), np.nan)
    for i in rows:
        k = int(store.array("sample_keyframe")[i]) if labelled else int(i)
        bev = store.array("bev")[k] if store.has_bev else None
        geo = {name: store.array(name)[i] for name in ("route", "route_past", "future", "past")} if labelled else {}
        panels.append(
            sample_panel(
                grid,
                geo.get("route", empty),
                geo.get("route_past", empty),
                geo.get("future", empty),
                geo.get("past", empty),
                bev=bev,
                title=f"{store.name} #{i}",
            )
        )
    return write_png(out, mosaic(panels, columns=min(3, len(panels))), "--preview")


@user_errors
def inspect_command(
    path_text: str = typer.Argument(
        ...,
        metavar="PATH",
        help="A shard store (or a folder of them, also s3://bucket/prefix), a map file, a recording or a train run folder.",
    ),
    preview: Optional[Path] = typer.Option(
        None, "--preview", help="Stores: write a PNG of a few samples (BEV, route blue, ground truth red, past grey)."
    ),
    samples: int = typer.Option(6, "--samples", min=1, help="How many samples the preview shows."),
    verify: bool = typer.Option(
        False,
        "--verify",
        help="Stores: read every chunk of every array and check checksums, shapes, dtypes and attributes. "
        "Run folders: every checkpoint's checksums and weights, run.json, config.toml, log.csv.",
    ),
    as_json: bool = typer.Option(
        False, "--json", help="Recordings: print the summary (topics, LiDAR, pose, notes, verdict) as one JSON object."
    ),
    storage_options: Optional[List[str]] = storage_option_flag(),
    lidar_model: Optional[str] = typer.Option(
        None, "--lidar-model", help="Recordings of raw packets: the LiDAR model, e.g. HDL-64E."
    ),
) -> None:
    """Summarise a store, a map, a recording or a run folder and validate it (its schema; --verify: every byte)."""
    path = location(path_text, storage_options)
    if isinstance(path, RemotePath):
        from topotraj.toolkit.shards.store import find_stores as find_remote_stores

        ok = True
        for p in find_remote_stores(path):
            try:
                ok &= inspect_store(p)
            except StoreError as e:  # e.g. an unfinished store: says to rerun its ingest
                err_console.print(f"[bold red]error:[/] {escape(str(e))}", highlight=False, soft_wrap=True)
                ok = False
                continue
            if verify:
                ok &= verify_problems(p)
        if not ok:
            raise typer.Exit(1)
        return
    if not path.exists():
        fail(f"{path} does not exist")
    from topotraj.toolkit.shards.layout import PARTIAL_SUFFIX
    from topotraj.toolkit.shards.store import describe_partial, find_stores

    ok = True
    if path.name.endswith(PARTIAL_SUFFIX) and path.is_dir():
        fail(describe_partial(path))
    recording = not (
        is_run_folder(path)
        or (path.suffix in (".geojson", ".json") and path.is_file())
        or (path / "zarr.json").is_file()
        or (path.is_dir() and any(path.glob("*.zarr*")))
    )
    if as_json and not recording:
        fail(f"--json prints the summary of a recording; {path} is a store, a map or a run folder")
    if is_run_folder(path):
        ok = inspect_run(path, verify)
    elif path.suffix in (".geojson", ".json") and path.is_file():
        ok = inspect_map(path)
    elif (path / "zarr.json").is_file() or (path.is_dir() and any(path.glob("*.zarr*"))):
        stores = find_stores(path)
        for part in sorted(path.glob(f"*{PARTIAL_SUFFIX}")) if path.is_dir() else []:
            console.print(f"[yellow]note:[/] {escape(describe_partial(part))}", soft_wrap=True)
        for p in stores:
            try:
                ok &= inspect_store(p)
            except StoreError as e:
                err_console.print(f"[bold red]error:[/] {escape(str(e))}", highlight=False, soft_wrap=True)
                ok = False
            if verify:
                ok &= verify_problems(p)
        if preview is not None and stores:
            for p in stores:
                out = preview if len(stores) == 1 else preview.with_name(f"{preview.stem}-{p.name[:-5]}{preview.suffix}")
                console.print(f"preview: {write_preview(p, out, samples)}")
    else:
        ok = inspect_recording(path, as_json, lidar_model)
    if not ok:
        raise typer.Exit(1)
