"""Peak memory of a labelled ingest against the length of the drive.

    .venv/bin/python bench/bench_ingest_memory.py [--km 1 4 8] [--lidar-points 0]

For each length, writes a generated drive (``write_plain_drive``: KITTI raw OXTS and its clicked map;
with ``--lidar-points N`` also uniform random Velodyne scans of N points), then ingests it with its map
in a fresh child process and prints that child's peak resident set size (``ru_maxrss``), next to its
size right after the imports. Label rasters are 0.28 MB per sample (2 m keyframes), so a toolkit that
holds them all grows by ~140 MB per km; one that writes them a shard at a time does not.
"""

from __future__ import annotations

import argparse
import os
import platform
import shutil
import subprocess
import sys
import time
from pathlib import Path

CHILD = """
import resource, sys, time
from pathlib import Path
from topotraj.toolkit.ingest import IngestOptions, ingest_recording, load_map
base = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
t0 = time.perf_counter()
res = ingest_recording(Path(sys.argv[1]), Path(sys.argv[2]), load_map(Path(sys.argv[3])), IngestOptions(lidar=sys.argv[4] == "1"))
dt = time.perf_counter() - t0
print(res.samples, base, resource.getrusage(resource.RUSAGE_SELF).ru_maxrss, f"{dt:.1f}")
"""


def write_drive(root: Path, km: float, points: int) -> tuple[Path, Path]:
    """A plain drive of ``km`` kilometres under ``root`` (cached) and its clicks CSV."""
    import numpy as np

    from topotraj.toolkit.synth.plain_drive import write_plain_drive

    if not (root / "ready").exists():
        shutil.rmtree(root, ignore_errors=True)
        drive, clicks = write_plain_drive(root, seed=7, length_m=km * 1000, drive=7000 + int(km * 10))
        if points:
            velo = drive / "velodyne_points" / "data"
            velo.mkdir(parents=True, exist_ok=True)
            rng = np.random.default_rng(0)
            for i in range(len(list((drive / "oxts" / "data").glob("*.txt")))):
                rng.uniform([-40, -40, -3.5, 0], [40, 40, 2, 1], (points, 4)).astype("<f4").tofile(velo / f"{i:010d}.bin")
        (root / "ready").touch()
    return next(root.glob("*/*_sync")), root / "plain_drive_hmi.csv"


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--km", type=float, nargs="+", default=[1.0, 4.0, 8.0], help="drive lengths")
    ap.add_argument("--lidar-points", type=int, default=0, help="points per generated scan (0: no LiDAR)")
    ap.add_argument("--root", type=Path, default=Path("/tmp/topotraj-bench-ingest-memory"))
    args = ap.parse_args()
    print("km  samples  MB after imports  peak MB  peak - imports MB  ingest s")
    for km in args.km:
        drive, clicks = write_drive(args.root / f"{km:g}km-{args.lidar_points}", km, args.lidar_points)
        out = args.root / "out"
        shutil.rmtree(out, ignore_errors=True)
        lidar = "1" if args.lidar_points else "0"
        run = subprocess.run(
            [sys.executable, "-c", CHILD, str(drive), str(out), str(clicks), lidar], capture_output=True, text=True, check=True
        )
        samples, base_kb, peak_kb, secs = run.stdout.split()
        print(
            f"{km:<3g} {samples:>7}  {int(base_kb) / 1024:16.0f}  {int(peak_kb) / 1024:7.0f}  "
            f"{(int(peak_kb) - int(base_kb)) / 1024:17.0f}  {secs:>8}"
        )
    print(
        f"machine: {platform.machine()} {os.cpu_count()} cores, {platform.platform()}, python {platform.python_version()}, "
        f"{time.strftime('%Y-%m-%d')}"
    )


if __name__ == "__main__":
    main()
