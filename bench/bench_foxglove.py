"""Benchmark: the Foxglove MCAP export, JSON (Foxglove JSON Schemas, bytes as base64) vs protobuf (Foxglove's
official protobuf schemas, bytes as bytes): bytes per frame and write time per frame, with and without LiDAR.

    .venv/bin/python bench/bench_foxglove.py [STORE] [--frames 120] [--repeats 3]

STORE: a shard store made with LiDAR whose recording is still there (its scans are re-read, as
``eval --export-mcap --with-lidar`` does). Without one, a 120 m drive is synthesised (``topotraj synth``,
keyframes only) and ingested into a temporary folder first (a few minutes). Frames are the store's samples:
BEV, route, past, ground truth, and the ground truth again as a one-mode "prediction", so every topic of an
eval export is there. Each encoding writes the same frames ``--repeats`` times; the best time is reported.
"""

from __future__ import annotations

import argparse
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from topotraj.toolkit.export.foxglove import ExportFrame, FoxgloveExport
from topotraj.toolkit.labels.rasters import join_past_future
from topotraj.toolkit.shards.store import ShardStore, find_stores
from topotraj.toolkit.sources import open_recording


def make_store(tmp: Path) -> Path:
    topotraj = [sys.executable, "-m", "topotraj.cli.app"]
    subprocess.run([*topotraj, "synth", "--out", str(tmp), "--length-m", "120", "--keyframes", "--seed", "1"], check=True)
    drive = next((tmp / "kitti").glob("*/*_sync"))
    subprocess.run(
        [*topotraj, "ingest", str(drive), "--map", str(tmp / "clicks" / "synth_hmi.csv"), "-o", str(tmp / "s")], check=True
    )
    return find_stores(tmp / "s")[0]


def frames_of(store: ShardStore, n: int, with_lidar: bool) -> list[ExportFrame]:
    kf = store.read("sample_keyframe")[:n]
    t_ns, poses, bev = store.read("keyframes/t_ns"), store.read("keyframes/pose"), store.array("bev")
    route, route_past, future, past = (store.array(a) for a in ("route", "route_past", "future", "past"))
    points = None
    if with_lidar:
        src = store.attrs["source"]
        rec = open_recording(src["path"], src.get("options"))
        points = [s.points for s in rec.read_scans(store.read("keyframes/scan_index")[kf])]
    out = []
    for i, k in enumerate(kf):
        fut = np.asarray(future[i])
        out.append(
            ExportFrame(
                t_ns=int(t_ns[k]),
                pose=poses[k],
                route=join_past_future(np.asarray(route_past[i]), np.asarray(route[i])),
                predictions={"truth": (fut[None], np.ones(1, np.float32))},
                bev=np.asarray(bev[int(k)]),
                future=fut,
                past=np.asarray(past[i]),
                points=points[i] if points is not None else None,
                label=f"sample {i}",
            )
        )
    return out


def write(path: Path, frames: list[ExportFrame], encoding: str, crs: str) -> float:
    t0 = time.perf_counter()
    with FoxgloveExport(path, encoding=encoding, crs=crs) as ex:
        for fr in frames:
            ex.write(fr)
    return time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("store", nargs="?", type=Path)
    ap.add_argument("--frames", type=int, default=120)
    ap.add_argument("--repeats", type=int, default=3)
    a = ap.parse_args()
    with tempfile.TemporaryDirectory(prefix="bench-foxglove-") as tmp:
        store = ShardStore(a.store if a.store is not None else make_store(Path(tmp)))
        crs = str(store.attrs["crs"])
        print(
            f"store {store.path}: {len(store)} samples; machine: {platform.machine()}, {os.cpu_count()} CPUs, Python {platform.python_version()}"
        )
        for with_lidar in (False, True):
            frames = frames_of(store, a.frames, with_lidar)
            pts = np.mean([len(f.points) for f in frames]) if with_lidar else 0
            for enc in ("json", "protobuf"):
                path = Path(tmp) / f"{enc}-{with_lidar}.mcap"
                best = min(write(path, frames, enc, crs) for _ in range(a.repeats))
                size = path.stat().st_size
                print(
                    f"{'with LiDAR' if with_lidar else 'no LiDAR  '} ({pts:7.0f} points/frame) {enc:8s}: "
                    f"{size / len(frames) / 1024:8.1f} KiB/frame, {1000 * best / len(frames):6.1f} ms/frame "
                    f"({len(frames)} frames, {size / 2**20:.1f} MiB, best of {a.repeats})"
                )


if __name__ == "__main__":
    main()
