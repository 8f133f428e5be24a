"""Raw LiDAR packets: decoded points against the driver's own cloud of the same packets, and decode time per scan.

    .venv/bin/python bench/bench_packets.py

For the VLP-16 and Hesai XT32 recordings of ../shared/data/realdata/raw_lidar_packets/ (the nebula driver's test
data) it reads the last scan through the public reader (``open_recording`` → ``read_scans``), moves the driver's
cloud (``<log time>.pcd``) to the same ego frame and prints point counts and nearest-neighbour distances both
ways (decoded → driver: is every decoded point one of the driver's; driver → decoded: is every driver point
decoded), median, 99th percentile and max, by brute force on every point (numpy, blocks of 256). For the Ouster
bag (no ground truth) it prints the scan size and range span. Decode times are the median of 3 reads of every
scan. The figures are in docs/input-handling.md.
"""

from __future__ import annotations

import statistics
import sys
import time
from pathlib import Path

import numpy as np
from machine_info import machine

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from test_lidar_packets import nearest, read_pcd, to_ego  # noqa: E402  (the tests' PCD reader and NN search)

from topotraj.toolkit.sources import open_recording  # noqa: E402

DATA = Path(__file__).resolve().parents[1].parent / "shared/data/realdata/raw_lidar_packets"


def decode_ms(path: Path) -> tuple[float, list]:
    times, scans = [], []
    for _ in range(3):
        with open_recording(path) as rec:
            n = len(rec.scan_times_ns())
            next(rec.read_scans([0]))  # the library import and first pass, not timed
            t = time.perf_counter()
            scans = list(rec.read_scans(np.arange(n)))
            times.append((time.perf_counter() - t) / n * 1e3)
    return statistics.median(times), scans


def stats(d: np.ndarray) -> str:
    return f"median {np.median(d) * 1e3:.4f} mm, p99 {np.percentile(d, 99) * 1e3:.4f} mm, max {d.max() * 1e3:.1f} mm"


def main() -> None:
    print(machine())
    cases = [
        ("VLP-16", "velodyne_vlp16_nebula", "velodyne", lambda g: (g["x"], g["y"], g["z"])),
        ("XT32", "hesai_xt32_nebula", "hesai", lambda g: (g["y"], -g["x"], g["z"])),
    ]  # nebula's Hesai cloud: native frame
    for name, folder, frame, axes in cases:
        root = DATA / folder
        bag = next(p for p in root.iterdir() if p.is_dir())
        ms, scans = decode_ms(bag)
        pts = scans[-1].points[:, :3]
        gt = read_pcd(next(root.glob("*.pcd")))
        truth = to_ego(np.column_stack(axes(gt)), frame)
        print(
            f"{name}: {len(scans)} scans, {ms:.0f} ms per scan decoded; last scan {len(pts)} points, driver {len(truth)} "
            f"({(len(pts) - len(truth)) / len(truth):+.2%})"
        )
        print(f"  decoded → driver: {stats(nearest(pts, truth))}")
        print(f"  driver → decoded: {stats(nearest(truth, pts))}")
    ms, scans = decode_ms(DATA / "ouster_os_512x10" / "512x10_raw.bag")
    xyz = scans[0].points[:, :3] - np.array([0.0, 0.0, 1.73])
    r = np.linalg.norm(xyz, axis=1)
    print(
        f"Ouster OS-0-128 512x10: {len(scans)} scan, {ms:.0f} ms per scan; {len(xyz)} of {512 * 128} pixels with a return, "
        f"range {r.min():.2f}–{r.max():.2f} m"
    )


if __name__ == "__main__":
    main()
