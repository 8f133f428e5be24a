"""Benchmark: the synthetic LiDAR — scans per second per core, and realism against real KITTI scans.

    .venv/bin/python bench/bench_synth.py [--scans 100] [--realism-scans 36] [--cpu 0] [--no-images]

1. Speed (DESIGN.md target: ≥ 20 scans/s per core). Pinned to one core, thread pools capped at 1.
   - urban: the KITTI-like HDL-64E S2 (64 × 2000 rays) along the real OXTS track of KITTI raw
     2011_10_03_drive_0027 (sequence 00) through a synthetic town laid under it, consecutive 10 Hz frames;
   - rural: the Hesai Pandar64 (64 × 1800 rays) along a drive routed through a generated farm-track network;
   - every-10th-frame variants (1 m → 10 m between scans), where new ground tiles are needed more often.
   Every scan's time includes everything: pose, moving cars, ground tiles that come into range, ray casting,
   the sensor model. World building is timed separately.
2. Realism: BEV statistics (paper grid, SPEC §4) and per-range statistics of synthetic KITTI-like scans
   (several seeds, frames spread along the drive) next to the 6 real HDL-64E scans of
   shared/data/realdata/kitti_raw_2011_10_03_drive_0027_f0-5.
3. BEV previews: docs/img/synth_urban_bev.png, docs/img/synth_rural_bev.png and
   docs/img/synth_vs_real_bev.png (real scan, then synthetic ones of the same drive).
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS", "NUMBA_NUM_THREADS"):
    os.environ[_var] = "1"  # before numpy is imported, so BLAS cannot take a second core

import argparse
import sys
import time
from pathlib import Path

import numpy as np
from machine_info import machine

ROOT = Path(__file__).resolve().parents[1]
SHARED = ROOT.parent / "shared" / "data"
REAL_SCANS = SHARED / "realdata/kitti_raw_2011_10_03_drive_0027_f0-5/2011_10_03/2011_10_03_drive_0027_sync/velodyne_points/data"
SEQ00_OXTS = SHARED / "kitti-oxts/2011_10_03/2011_10_03_drive_0027_sync"
IMG = ROOT / "docs" / "img"


def seq00_track(frames: int):
    from topotraj.toolkit.sources.kitti import KittiRawDrive

    if not SEQ00_OXTS.is_dir():
        sys.exit(f"needs {SEQ00_OXTS} (the project's shared KITTI OXTS)")
    track = KittiRawDrive(SEQ00_OXTS).pose_track()
    return track.subset(np.arange(min(frames, len(track))))


def time_scans(world, track, rig, frames: np.ndarray) -> dict:
    """Render ``frames`` of ``track`` one by one; wall and CPU time per scan (first scan excluded)."""
    from topotraj.toolkit import synth

    sim = synth.LidarSimulator(world, rig)
    states = world.vehicle_states(track)
    origins, rots = synth.lidar_poses(world, track, rig, states)
    t0 = track.t_ns[0]
    warm = frames[0]
    sim.render(origins[warm], rots[warm], (track.t_ns[warm] - t0) * 1e-9, seed=0)  # fills the first mosaic
    wall, cpu, pts = [], [], []
    for i in frames[1:]:
        a, c = time.perf_counter(), time.process_time()
        scan = sim.render(origins[i], rots[i], (track.t_ns[i] - t0) * 1e-9, seed=int(i))
        wall.append(time.perf_counter() - a)
        cpu.append(time.process_time() - c)
        pts.append(len(scan.points))
    w, c = np.array(wall), np.array(cpu)
    return {
        "n": len(w),
        "wall_ms": 1e3 * np.median(w),
        "cpu_ms": 1e3 * np.median(c),
        "mean_cpu_ms": 1e3 * c.mean(),
        "p90_cpu_ms": 1e3 * np.percentile(c, 90),
        "scans_per_s": 1.0 / c.mean(),
        "points": float(np.mean(pts)),
        "rays": sim.n_rays,
    }


def speed(n_scans: int) -> list[tuple[str, dict, float]]:
    from topotraj.toolkit import synth

    rows = []
    track = seq00_track(max(1000, 10 * n_scans + 200))
    a = time.process_time()
    world = synth.world_from_track(track, "urban", seed=0)
    build = time.process_time() - a
    start = 150
    rows.append(
        (
            "urban, HDL-64E, consecutive frames",
            time_scans(world, track, synth.KITTI_RIG, np.arange(start, start + n_scans + 1)),
            build,
        )
    )
    world = synth.world_from_track(track, "urban", seed=0)  # fresh tile cache
    rows.append(
        (
            "urban, HDL-64E, every 10th frame",
            time_scans(world, track, synth.KITTI_RIG, np.arange(start, start + 10 * (n_scans // 2) + 1, 10)),
            build,
        )
    )
    net = synth.rural_network(seed=1)
    drive = synth.route_drive(net, seed=1, length_m=2000.0)
    a = time.process_time()
    world = synth.world_from_network(net, drive, seed=1)
    build = time.process_time() - a
    n = len(drive.track)
    rows.append(
        (
            "rural, Pandar64, consecutive frames",
            time_scans(world, drive.track, synth.RURAL_RIG, np.arange(100, min(n, 100 + n_scans + 1))),
            build,
        )
    )
    world = synth.world_from_network(net, drive, seed=1)
    rows.append(
        (
            "rural, Pandar64, every 10th frame",
            time_scans(world, drive.track, synth.RURAL_RIG, np.arange(100, min(n, 100 + 10 * (n_scans // 2) + 1), 10)),
            build,
        )
    )
    return rows


def realism(n_scans: int, images: bool) -> tuple[list[str], dict, dict, list]:
    from topotraj.toolkit import synth
    from topotraj.toolkit.synth.preview import bev_image, bev_statistics, range_profile

    files = sorted(REAL_SCANS.glob("*.bin"))
    if not files:
        sys.exit(f"needs the real KITTI scans in {REAL_SCANS}")
    real_pts = [np.fromfile(f, "<f4").reshape(-1, 4) for f in files]
    real = [bev_statistics(p) | range_profile(p) for p in real_pts]
    track = seq00_track(4500)
    seeds = (0, 1, 2)
    per_seed = max(1, n_scans // len(seeds))
    synth_stats, previews = [], []
    for seed in seeds:
        world = synth.world_from_track(track, "urban", seed=seed)
        frames = np.linspace(0, len(track) - 1, per_seed + 2).astype(int)[1:-1] + 7 * seed
        sim = synth.LidarSimulator(world)
        for _, scan in sim.render_track(track, frames):
            synth_stats.append(bev_statistics(scan.points) | range_profile(scan.points))
            if len(previews) < 3 and seed == 0:
                previews.append(scan.points)
    keys = list(real[0])

    def agg(rows):
        return {k: (float(np.nanmean([r[k] for r in rows])), float(np.nanstd([r[k] for r in rows]))) for k in keys}

    if images:
        import cv2

        IMG.mkdir(parents=True, exist_ok=True)
        cv2.imwrite(str(IMG / "synth_urban_bev.png"), bev_image(previews[0]))
        # the start of KITTI 00 (the real scans' place) in a synthetic town, next to the real scan
        world = synth.world_from_track(track.subset(np.arange(600)), "urban", seed=0)
        ((_, first),) = synth.LidarSimulator(world).render_track(track.subset(np.arange(600)), np.array([0]))
        strip = np.hstack([bev_image(real_pts[0]), bev_image(first.points), bev_image(previews[1])])
        cv2.imwrite(str(IMG / "synth_vs_real_bev.png"), strip)
        net = synth.rural_network(seed=1)
        drive = synth.route_drive(net, seed=1, length_m=2000.0)
        rworld = synth.world_from_network(net, drive, seed=1)
        # a hedgerow-lined track and open fields with a fence
        frames = np.array([min(1500, len(drive.track) - 1), 700])
        h = synth.RURAL_RIG.lidar_height_m
        rscans = [s.points for _, s in synth.LidarSimulator(rworld, synth.RURAL_RIG).render_track(drive.track, frames)]
        cv2.imwrite(str(IMG / "synth_rural_bev.png"), np.hstack([bev_image(p, sensor_height_m=h) for p in rscans]))
    return keys, agg(real), agg(synth_stats), [len(real), len(synth_stats)]


LABELS = {
    "points": "points per scan",
    "points_in_grid": "points in the BEV grid",
    "occupied_share": "occupied share of BEV cells",
    "points_per_occupied_cell": "points per occupied cell",
    "mean_intensity": "mean intensity (occupied cells)",
    "ground_share": "ground share (z < 0.3 m)",
}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scans", type=int, default=100, help="scans timed per profile (consecutive frames)")
    ap.add_argument("--realism-scans", type=int, default=36, help="synthetic scans in the realism table")
    ap.add_argument("--cpu", type=int, default=None, help="CPU to pin to (default: the first allowed)")
    ap.add_argument("--no-images", action="store_true", help="do not write the BEV preview PNGs")
    args = ap.parse_args()
    allowed = sorted(os.sched_getaffinity(0))
    cpu = allowed[0] if args.cpu is None else args.cpu
    os.sched_setaffinity(0, {cpu})
    print(f"machine: {machine()}; pinned to CPU {cpu}; load average {os.getloadavg()[0]:.2f}")

    print("\n## speed (CPU time per scan on one core; wall in brackets)")
    print("| profile | rays/scan | points/scan | median ms | mean ms | p90 ms | scans/s per core | world build s |")
    print("|---|---:|---:|---:|---:|---:|---:|---:|")
    for name, r, build in speed(args.scans):
        print(
            f"| {name} | {r['rays']:,} | {r['points']:,.0f} | {r['cpu_ms']:.1f} ({r['wall_ms']:.1f}) | "
            f"{r['mean_cpu_ms']:.1f} | {r['p90_cpu_ms']:.1f} | **{r['scans_per_s']:.1f}** | {build:.2f} |"
        )

    keys, real, syn, counts = realism(args.realism_scans, not args.no_images)
    print(f"\n## realism: real KITTI HDL-64E ({counts[0]} scans) vs synthetic KITTI-like ({counts[1]} scans), mean ± sd")
    print("| statistic | real KITTI | synthetic | synthetic / real |")
    print("|---|---:|---:|---:|")
    for k in keys:
        (rm, rs), (sm, ss) = real[k], syn[k]
        if not np.isfinite(rm) and not np.isfinite(sm):
            continue
        label = LABELS.get(k, k.replace("_", " "))
        ratio = sm / rm if np.isfinite(rm) and rm != 0 and np.isfinite(sm) else float("nan")
        print(f"| {label} | {rm:.3f} ± {rs:.3f} | {sm:.3f} ± {ss:.3f} | {ratio:.2f} |")
    if not args.no_images:
        print(f"\nBEV previews written to {IMG.relative_to(ROOT)}/synth_*_bev.png")


if __name__ == "__main__":
    main()
