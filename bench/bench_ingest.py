"""End-to-end ingest throughput (recording → labelled LiDAR shards), KITTI raw layout and MCAP.

    .venv/bin/python bench/bench_ingest.py [--frames 1000] [--workers 2]

Writes two recordings of each kind from a generated drive whose Velodyne scans are the six real
124k-point KITTI scans of ../shared/data/realdata (cycled), so BEV content and compression are those
of real data; then times `ingest_many` with the given workers and prints samples/s.
"""

from __future__ import annotations

import argparse
import os
import platform
import shutil
import time
from pathlib import Path

import numpy as np

from topotraj.toolkit.ingest import IngestOptions, ingest_many, load_map
from topotraj.toolkit.sources.kitti import read_velodyne_bin
from topotraj.toolkit.synth.plain_drive import write_plain_drive
from topotraj.toolkit.synth.ros_writers import SensorScan, write_mcap
from topotraj.toolkit.track import PoseTrack

REAL = (
    Path(__file__).resolve().parents[2]
    / "shared"
    / "data"
    / "realdata"
    / "kitti_raw_2011_10_03_drive_0027_f0-5"
    / "2011_10_03"
    / "2011_10_03_drive_0027_sync"
    / "velodyne_points"
    / "data"
)


def real_scans() -> list[np.ndarray]:
    if REAL.is_dir():
        return [read_velodyne_bin(p) for p in sorted(REAL.glob("*.bin"))]
    print("(../shared absent: using uniform random scans, which compress worse than real ones)")
    rng = np.random.default_rng(0)
    return [rng.uniform([-60, -60, -2, 0], [60, 60, 2, 1], (124_000, 4)).astype(np.float32) for _ in range(6)]


def make(root: Path, frames: int, n: int) -> tuple[list[Path], list[Path], list[Path]]:
    scans = real_scans()
    kitti, mcaps, clicks = [], [], []
    for i in range(n):
        drive, click = write_plain_drive(root / f"r{i}", seed=i, length_m=frames * 0.9, drive=9000 + i)
        from topotraj.toolkit.sources.kitti import KittiRawDrive

        track: PoseTrack = KittiRawDrive(drive).pose_track()
        velo = drive / "velodyne_points" / "data"
        velo.mkdir(parents=True, exist_ok=True)
        for k in range(len(track)):
            scans[k % len(scans)].tofile(velo / f"{k:010d}.bin")
        mcap = write_mcap(
            root / f"r{i}" / f"drive{i}.mcap",
            track,
            (SensorScan(int(t), scans[k % len(scans)]) for k, t in enumerate(track.t_ns)),
        )
        kitti.append(drive)
        mcaps.append(mcap)
        clicks.append(click)
    return kitti, mcaps, clicks


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=1000, help="approximate frames per recording")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--root", type=Path, default=Path("/tmp/topotraj-bench-ingest"))
    args = ap.parse_args()
    if not (args.root / "ready").exists():
        shutil.rmtree(args.root, ignore_errors=True)
        make(args.root, args.frames, 2)
        (args.root / "ready").touch()
    kitti = sorted(args.root.glob("r*/2011_09_30/*_sync"))
    mcaps = sorted(args.root.glob("r*/*.mcap"))
    maps = [load_map(p) for p in sorted(args.root.glob("r*/plain_drive_hmi.csv"))]
    for kind, sources in (("KITTI raw", kitti), ("MCAP (ROS 2)", mcaps)):
        out = args.root / f"out-{kind.split()[0].lower()}"
        shutil.rmtree(out, ignore_errors=True)
        t0 = time.perf_counter()
        res = ingest_many(sources, out, maps, IngestOptions(), workers=args.workers)
        dt = time.perf_counter() - t0
        n = sum(r.samples for r in res)
        print(
            f"{kind}: {len(sources)} recordings, {n} labelled samples with BEV in {dt:.1f} s = {n / dt:.0f} samples/s "
            f"({args.workers} workers, incl. process start-up)"
        )
    print(f"machine: {platform.machine()} {os.cpu_count()} cores, python {platform.python_version()}")


if __name__ == "__main__":
    main()
